"""The README's numbers come from the shipped files: its generated blocks are regenerated, never typed."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

from ffarm.scoring.leaderboard import RANKED, Leaderboard

ROOT = Path(__file__).resolve().parents[1]


def test_the_readme_blocks_are_the_shipped_files_and_the_headline_is_on_the_first_screen():
    run = subprocess.run(
        [sys.executable, str(ROOT / "scripts" / "readme.py"), "--check"], capture_output=True, text=True
    )
    assert run.returncode == 0, run.stderr  # the leaderboard and tuning blocks equal what the shipped files give
    leaderboard = Leaderboard.from_json(
        json.loads((ROOT / "baselines" / "leaderboard" / "leaderboard.json").read_text())
    )
    first = (ROOT / "README.md").read_text().splitlines()[:40]
    best = leaderboard.board("state").best
    assert best is not None and best.status == RANKED
    assert any(line.startswith("- state track") and f" is {best.policy}" in line for line in first)
    assert any(line.startswith("| 1 | ") for line in first)  # the state track's table starts on the first screen
