#!/usr/bin/env python
"""``python scripts/readme.py [--check]``: write (or check) the generated blocks of the README and docs/.

- README.md, ``<!-- leaderboard:start -->`` ... ``<!-- leaderboard:end -->``:
  :func:`ffarm.scoring.leaderboard.readme_block` of ``baselines/leaderboard/leaderboard.json``;
- docs/tuning.md, ``<!-- tuning:start -->`` ... ``<!-- tuning:end -->``: :func:`ffarm.tuning.report.studies_table`
  of the shipped tuned controllers' ``baselines/*/tune.json``;
- README.md, ``<!-- speed:start -->`` ... ``<!-- speed:end -->``: ``docs/bench-leaderboard.md``, the output of
  ``ffarm bench --leaderboard --out docs/bench-leaderboard.md`` (the whole board's time, episodes/s per policy).

With ``--check`` nothing is written: exit 1, naming the stale files, if a file differs
(``tests/test_readme.py`` runs it). Run it after ``ffarm score --out baselines/leaderboard`` or after
shipping a tuned folder, or ``ffarm bench --leaderboard --out docs/bench-leaderboard.md``.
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
        if "controller" in summary["baseline"]:  # the classical studies; an RL study has its own section
            summaries[path.parent.name] = summary
    return studies_table(summaries, folders="../baselines")  # linked from docs/


def _speed() -> str:
    return (ROOT / "docs" / "bench-leaderboard.md").read_text().strip()


# (file, block name) -> what fills the block
BLOCKS: dict[tuple[str, str], Callable[[], str]] = {
    ("README.md", "leaderboard"): _leaderboard,
    ("docs/tuning.md", "tuning"): _tuning,
    ("README.md", "speed"): _speed,
}


def main(argv: list[str]) -> int:
    texts = {name: (ROOT / name).read_text() for name, _ in BLOCKS}
    originals = dict(texts)
    for (name, block), render in BLOCKS.items():
        start, end = f"<!-- {block}:start -->", f"<!-- {block}:end -->"
        if start not in texts[name] or end not in texts[name]:
            print(f"{name}: no {start} ... {end} block to fill", file=sys.stderr)
            return 2
        head, rest = texts[name].split(start, 1)
        _, tail = rest.split(end, 1)
        texts[name] = f"{head}{start}\n{render()}\n{end}{tail}"
    stale = [name for name in texts if texts[name] != originals[name]]
    if "--check" in argv:
        if stale:
            print(f"{', '.join(stale)}: generated blocks are stale; run python scripts/readme.py", file=sys.stderr)
            return 1
        return 0
    for name in stale:
        (ROOT / name).write_text(texts[name])
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
