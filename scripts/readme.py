#!/usr/bin/env python
"""``python scripts/readme.py [--check]``: write (or check) the README's generated blocks from the shipped files.

- ``<!-- leaderboard:start -->`` ... ``<!-- leaderboard:end -->``: :func:`ffarm.scoring.leaderboard.readme_block`
  of ``baselines/leaderboard/leaderboard.json``;
- ``<!-- tuning:start -->`` ... ``<!-- tuning:end -->``: :func:`ffarm.tuning.report.studies_table` of the
  shipped tuned controllers' ``baselines/*/tune.json``.

With ``--check`` nothing is written: exit 1, naming the stale blocks, if the README differs
(``tests/test_readme.py`` runs it). Run it after ``ffarm score --out baselines/leaderboard`` or after
shipping a tuned folder.
"""

import json
import sys
from collections.abc import Callable
from pathlib import Path

from ffarm.scoring.leaderboard import Leaderboard, readme_block
from ffarm.tuning.report import studies_table

ROOT = Path(__file__).resolve().parents[1]


def _leaderboard() -> str:
    data = json.loads((ROOT / "baselines" / "leaderboard" / "leaderboard.json").read_text())
    return readme_block(Leaderboard.from_json(data))


def _tuning() -> str:
    summaries = {}
    for path in sorted((ROOT / "baselines").glob("*/tune.json")):
        summary = json.loads(path.read_text())
        if "controller" in summary["baseline"]:  # the classical studies; an RL study has its own README section
            summaries[path.parent.name] = summary
    return studies_table(summaries)


BLOCKS: dict[str, Callable[[], str]] = {"leaderboard": _leaderboard, "tuning": _tuning}


def main(argv: list[str]) -> int:
    readme = ROOT / "README.md"
    text = original = readme.read_text()
    for name, render in BLOCKS.items():
        start, end = f"<!-- {name}:start -->", f"<!-- {name}:end -->"
        if start not in text or end not in text:
            print(f"{readme}: no {start} ... {end} block to fill", file=sys.stderr)
            return 2
        head, rest = text.split(start, 1)
        _, tail = rest.split(end, 1)
        text = f"{head}{start}\n{render()}\n{end}{tail}"
    if "--check" in argv:
        if text != original:
            print(f"{readme}: generated blocks are stale; run python scripts/readme.py", file=sys.stderr)
            return 1
        return 0
    readme.write_text(text)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
