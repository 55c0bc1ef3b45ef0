#!/usr/bin/env python
"""``python scripts/readme.py``: write the README's headline from the shipped ``baselines/leaderboard/leaderboard.json``.

The block between ``<!-- leaderboard:start -->`` and ``<!-- leaderboard:end -->`` is
:func:`ffarm.evaluation.leaderboard.readme_block` of the shipped leaderboard; ``tests/test_readme.py``
fails when it is stale. Run it after ``ffarm score --out baselines/leaderboard``.
"""

import json
import sys
from pathlib import Path

from ffarm.evaluation.leaderboard import Leaderboard, readme_block

ROOT = Path(__file__).resolve().parents[1]
START, END = "<!-- leaderboard:start -->", "<!-- leaderboard:end -->"


def main() -> int:
    readme = ROOT / "README.md"
    text = readme.read_text()
    if START not in text or END not in text:
        print(f"{readme}: no {START} ... {END} block to fill", file=sys.stderr)
        return 2
    data = json.loads((ROOT / "baselines" / "leaderboard" / "leaderboard.json").read_text())
    head, rest = text.split(START, 1)
    _, tail = rest.split(END, 1)
    readme.write_text(f"{head}{START}\n{readme_block(Leaderboard.from_json(data))}\n{END}{tail}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
