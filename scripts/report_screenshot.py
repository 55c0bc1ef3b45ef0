"""Screenshot the report's index for the README: docs/report-index.png (headless Chromium, Playwright).

    python scripts/report_screenshot.py baselines/leaderboard   # after ffarm score --out baselines/leaderboard

The folder needs a built report (``ffarm report DIR``, or ``ffarm report DIR --no-replays``:
the index needs no replay).
"""

import sys
from pathlib import Path

from playwright.sync_api import sync_playwright

CHROMIUM = "/usr/bin/chromium"
ARGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--no-first-run",
]


def main(results_dir: str = "baselines/leaderboard", out: str = "docs/report-index.png") -> int:
    index = Path(results_dir).resolve() / "report" / "index.html"
    if not index.is_file():
        print(f"no {index}: run ffarm report {results_dir} first", file=sys.stderr)
        return 2
    with sync_playwright() as playwright:
        browser = playwright.chromium.launch(executable_path=CHROMIUM, args=ARGS)
        page = browser.new_page(viewport={"width": 1280, "height": 900})
        page.goto(index.as_uri())
        page.screenshot(path=out)
        browser.close()
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main(*sys.argv[1:]))
