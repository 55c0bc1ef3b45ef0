"""``ffarm tune`` and ``ffarm train --seeds`` under SIGKILL, as tests/test_score_faults.py does for
``ffarm score``: killed at seeded random points, then resumed; the study equals the uninterrupted
one (the same trials, parameters and values), a sweep's runs are all finished (those the kills did
not reach equal to the uninterrupted sweep's), and nothing the runs started is left running."""

from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from processes import assert_all_gone, descendants, needs_proc

ROOT = Path(__file__).resolve().parents[1]
FFARM = [sys.executable, "-m", "ffarm"]


def kill_and_check(run: subprocess.Popen, grace: float = 20.0) -> None:
    below = descendants(run.pid)
    run.kill()
    run.wait()
    assert_all_gone(below, grace)


def killed_then_resumed(
    args: list[str], out: Path, seed: int, kills: int = 3
) -> tuple[float, subprocess.CompletedProcess]:
    """Run ``ffarm ARGS --out OUT`` whole in OUT/whole, then in OUT/killed killed ``kills`` times at seeded
    points of the whole run's wall time, then once to the end; that final run's result."""
    start = time.monotonic()
    subprocess.run([*FFARM, *args, "--out", str(out / "whole")], cwd=ROOT, check=True, capture_output=True)
    wall = time.monotonic() - start
    for delay in np.random.default_rng(seed).uniform(0.3, 0.95, size=kills) * wall:
        run = subprocess.Popen(
            [*FFARM, *args, "--out", str(out / "killed")],
            cwd=ROOT,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )
        time.sleep(delay)
        if run.poll() is None:
            kill_and_check(run)
    return wall, subprocess.run([*FFARM, *args, "--out", str(out / "killed")], cwd=ROOT, capture_output=True, text=True)


@needs_proc
def test_a_study_killed_at_random_points_then_resumed_is_the_uninterrupted_study(tmp_path):
    optuna = pytest.importorskip("optuna")
    args = [
        "tune",
        "computed-torque",
        "--trials",
        "14",
        "--seeds",
        "10000-10001",
        "--validation-seeds",
        "20000",
        "--duration",
        "0.5",
        "--no-progress",
        "--no-plots",
    ]
    _, final = killed_then_resumed(args, tmp_path, seed=23)
    assert final.returncode == 0, final.stderr

    def complete(folder: str) -> list[tuple[dict, float]]:
        study = optuna.load_study(study_name="ffarm-tune", storage=f"sqlite:///{tmp_path / folder / 'study.db'}")
        return [(t.params, t.value) for t in study.trials if t.state == optuna.trial.TrialState.COMPLETE]

    assert complete("killed") == complete("whole") and len(complete("whole")) == 14
    whole, killed = (json.loads((tmp_path / f / "tune.json").read_text()) for f in ("whole", "killed"))
    for which in ("best", "untuned"):  # the same parameters and scores (trial numbers shift by the re-asked ones)
        same = lambda r: (r["parameters"], r["training"], r["validation"]["score"], r["validation"]["n_failed"])  # noqa: E731
        assert same(killed[which]) == same(whole[which])


@needs_proc
def test_a_sweep_killed_at_random_points_then_resumed_finishes_every_run(tmp_path):
    pytest.importorskip("stable_baselines3")
    tiny = [
        "learning_starts=100",
        "batch_size=64",
        "buffer_size=5000",
        "eval_freq=100000",
        "n_eval_episodes=1",
        "checkpoint_freq=100",
        "policy_kwargs.net_arch=[32,32]",
        "env.duration=1.0",
        "actor_burn_in=0",
    ]
    args = [
        "train",
        "--seeds",
        "0-2",
        "--timesteps",
        "300",
        "--no-progress",
        *(w for item in tiny for w in ("--set", item)),
    ]
    _, final = killed_then_resumed(args, tmp_path, seed=5)
    assert final.returncode == 0, final.stderr
    for seed in range(3):
        whole, killed = (
            json.loads((tmp_path / f / f"seed-{seed}" / "metadata.json").read_text()) for f in ("whole", "killed")
        )
        assert killed["status"] == "finished" and killed["timesteps"] == whole["timesteps"] == 300
        assert (tmp_path / "killed" / f"seed-{seed}" / "model.zip").is_file()
        if [s["from_timestep"] for s in killed["segments"]] == [
            0
        ]:  # trained in one go (the kills missed it): the same model
            same = lambda e: {k: v for k, v in e.items() if k not in ("wall_time", "elapsed")}  # noqa: E731
            assert same(killed["final_evaluation"]) == same(whole["final_evaluation"])


def test_a_trial_killed_while_it_was_asked_is_asked_again_as_the_uninterrupted_study(tmp_path):
    """A run killed inside ``study.ask`` leaves a RUNNING trial with only some of its parameters: the next run
    fails it and lets its slot's seeded sampler ask all of them again (enqueuing the part would fix those and
    sample the rest otherwise), so the study goes on as the uninterrupted one."""
    optuna = pytest.importorskip("optuna")
    from ffarm import cli

    args = ["tune", "computed-torque", "--seeds", "10000-10001", "--validation-seeds", "20000", "--duration", "0.3"]
    args += ["--no-progress", "--no-plots"]
    assert cli.main([*args, "--trials", "4", "--out", str(tmp_path / "whole")]) == 0
    assert cli.main([*args, "--trials", "2", "--out", str(tmp_path / "killed")]) == 0
    storage = f"sqlite:///{tmp_path / 'killed' / 'study.db'}"
    study = optuna.load_study(study_name="ffarm-tune", storage=storage)
    study.ask().suggest_float("kp", 1.6, 160.0, log=True)  # the kill: one parameter of three sampled
    assert cli.main([*args, "--trials", "4", "--out", str(tmp_path / "killed")]) == 0

    def complete(folder: str) -> list[tuple[dict, float]]:
        study = optuna.load_study(study_name="ffarm-tune", storage=f"sqlite:///{tmp_path / folder / 'study.db'}")
        return [(t.params, t.value) for t in study.trials if t.state == optuna.trial.TrialState.COMPLETE]

    assert len(complete("whole")) == 4 and complete("killed") == complete("whole")
