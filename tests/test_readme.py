"""The README's numbers come from the shipped leaderboard: its headline block is regenerated, never typed."""

from __future__ import annotations

import json
from pathlib import Path

from ffarm.evaluation.leaderboard import RANKED, Leaderboard, readme_block

ROOT = Path(__file__).resolve().parents[1]


def test_the_readme_headline_is_the_shipped_leaderboards_and_within_its_first_40_lines():
    leaderboard = Leaderboard.from_json(json.loads((ROOT / "baselines" / "leaderboard" / "leaderboard.json").read_text()))
    readme = (ROOT / "README.md").read_text()
    block = readme_block(leaderboard)
    assert block in readme, "README.md's leaderboard block is stale: run `python scripts/readme.py`"
    first = readme.splitlines()[:40]
    best = leaderboard.board("state").best
    assert best is not None and best.status == RANKED
    assert any(line.startswith("- state track") and f" is {best.policy}" in line for line in first)
    assert any(line.startswith("| 1 | ") for line in first)  # the state track's table starts on the first screen
