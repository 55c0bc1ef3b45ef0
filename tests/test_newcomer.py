"""The issue's newcomer items: ``python -m ffarm``, the zoo
command's folder and time, a progress bar of whole episodes, the tune README's time as the
terminal's, ``ffarm train --help``, and the README's documented default episode time limit.
(The current folder's ``module:attribute`` policies: tests/test_run_control.py.)"""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import pytest

from ffarm import __version__, cli

ROOT = Path(__file__).resolve().parents[1]
README = (ROOT / "README.md").read_text()
LEARNING = (ROOT / "docs" / "learning.md").read_text()  # the zoo command
SCORING = (ROOT / "docs" / "scoring.md").read_text()  # the episode time limit


def test_python_dash_m_ffarm_is_the_command():
    run = subprocess.run([sys.executable, "-m", "ffarm", "--version"], capture_output=True, text=True, check=True)
    assert run.stdout.strip() == f"ffarm {__version__}"


def test_the_zoo_command_writes_under_a_git_ignored_folder_and_says_its_time():
    command = LEARNING[LEARNING.index("python -m rl_zoo3.train") :]
    command = command[: command.index("```")]
    folder = re.search(r"--log-folder (\S+)", command)[1]
    assert f"{folder.split('/')[0]}/" in (ROOT / ".gitignore").read_text().split()
    import yaml

    steps = yaml.safe_load((ROOT / "baselines/zoo/ppo.yml").read_text())["FreeFloatingArm-v0"]["n_timesteps"]
    quick = int(re.search(r"-n (\d+)", command)[1])
    assert steps == 1e6 and "1M steps" in LEARNING and quick * 50 == steps and "runs a fiftieth of it" in LEARNING


def test_the_tune_readme_reports_the_terminals_wall_time(tmp_path, capsys):
    pytest.importorskip("optuna")
    out = tmp_path / "t"
    assert (
        cli.main(
            [
                "tune",
                "computed-torque",
                "--trials",
                "2",
                "--seeds",
                "10000",
                "--validation-seeds",
                "20000",
                "--duration",
                "0.5",
                "--no-progress",
                "--no-plots",
                "--out",
                str(out),
            ]
        )
        == 0
    )
    terminal = re.search(r"; (\d+) s of wall time running trials, as the README says", capsys.readouterr().out)
    readme = re.search(r"in all, (\d+) s of wall time running trials\.", (out / "README.md").read_text())
    assert terminal and readme and terminal[1] == readme[1]


def test_train_help_says_what_it_trains(capsys):
    with pytest.raises(SystemExit):
        cli.main(["--help"])
    help_text = " ".join(capsys.readouterr().out.split())
    assert (
        "train an RL policy with Stable-Baselines3: a residual on a base controller (default dsc), or with --base none from scratch"
        in help_text
    )


def test_the_docs_give_the_default_episode_time_limit():
    from ffarm.evaluation.run_control import DEFAULT_EPISODE_TIMEOUT

    assert f"`--episode-timeout` (default {DEFAULT_EPISODE_TIMEOUT:g} s of wall time;" in " ".join(SCORING.split())
