"""``ffarm score`` under faults: SIGKILL (workers die with their run; a killed and resumed run
gives the uninterrupted run's numbers), damaged episode files, unwritable output folders, broken
policies and missing optional packages; and a printed leaderboard that fits the terminal.

Processes are found through ``/proc`` (tests/processes.py).
"""

from __future__ import annotations

import errno
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from processes import assert_all_gone, command_lines, descendants, needs_proc

from ffarm import cli
from ffarm.scoring import store

HERE = __name__
ROOT = Path(__file__).resolve().parents[1]
SCORE = [
    sys.executable,
    "-c",
    "import sys; from ffarm.cli import main; sys.exit(main())",
    "score",
    "--no-progress",
    "--no-plots",
]


def kill_and_check(run: subprocess.Popen, grace: float = 20.0) -> None:
    """SIGKILL ``run`` and assert that no process it started survives ``grace`` seconds (generous: a
    leaked process never ends, a slow one under a loaded machine does)."""
    below = descendants(run.pid)
    run.kill()
    run.wait()
    assert_all_gone(below, grace)


def episode_metrics(out: Path) -> list[tuple]:
    data = json.loads((out / "results.json").read_text())
    return [
        (e["policy"], e["scenario"], e["seed"], e["metrics"], e["steps"], e["termination_reason"])
        for e in data["episodes"]
    ]


# ----------------------------------------------------------------------------------------------
# SIGKILL
@needs_proc
def test_the_workers_of_a_killed_run_die_with_it(tmp_path):
    args = [
        *SCORE,
        "--out",
        str(tmp_path / "out"),
        "--workers",
        "2",
        "--policies",
        "dsc,zero",
        "--scenarios",
        "uncertain",
        "--seeds",
        "0-3",
        "--duration",
        "600",
    ]

    def workers() -> int:
        """Spawned workers running now. The run first prepares its policies in one spawned process
        (ffarm.cli.score), then scores in a pool of two: two at once are the pool's."""
        return sum("spawn_main" in line for line in command_lines(descendants(run.pid)))

    run = subprocess.Popen(args, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 120
        while workers() < 2 and run.poll() is None and time.monotonic() < deadline:
            time.sleep(0.1)
        time.sleep(2.0)  # the workers import ffarm and start their batches (600-s episodes: far from done)
        assert run.poll() is None and workers() == 2
        kill_and_check(run)
    finally:
        if run.poll() is None:
            run.kill()


@needs_proc
def test_a_run_killed_at_random_points_then_resumed_gives_the_uninterrupted_results(tmp_path):
    args = [
        "--workers",
        "2",
        "--policies",
        "dsc,zero",
        "--scenarios",
        "uncertain,paper-disturbed",
        "--seeds",
        "0-2",
        "--duration",
        "2",
    ]
    start = time.monotonic()
    subprocess.run([*SCORE, "--out", str(tmp_path / "whole"), *args], cwd=ROOT, check=True, capture_output=True)
    wall = time.monotonic() - start  # the kills fall within a run's wall time on this machine
    rng = np.random.default_rng(12)
    out = tmp_path / "killed"
    for delay in rng.uniform(0.2, 0.9, size=3) * wall:
        run = subprocess.Popen(
            [*SCORE, "--out", str(out), *args], cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL
        )
        time.sleep(delay)
        if run.poll() is None:
            kill_and_check(run)
    final = subprocess.run([*SCORE, "--out", str(out), *args], cwd=ROOT, capture_output=True, text=True)
    assert final.returncode == 0, final.stderr
    assert episode_metrics(out) == episode_metrics(tmp_path / "whole")


# ----------------------------------------------------------------------------------------------
# Damaged episode files
class ConstantPolicy:
    def __init__(self, action=(0.1, -0.1)) -> None:
        self.action = np.array(action)

    def predict(self, observation, state=None, episode_start=None, deterministic=True):
        return self.action.copy(), state


CONSTANT = ConstantPolicy()


def score(tmp_path: Path, *args: str, out: str = "out") -> int:
    return cli.main(["score", "--out", str(tmp_path / out), "--no-progress", "--workers", "1", *args])


def test_damaged_episode_files_are_recomputed_and_said_so(tmp_path, capsys):
    pytest.importorskip("matplotlib")  # the plots read every series back
    args = ["--policies", f"{HERE}:CONSTANT", "--scenarios", "uncertain", "--seeds", "0-4", "--duration", "0.3"]
    assert score(tmp_path, *args) == 0
    first = episode_metrics(tmp_path / "out")
    episodes = tmp_path / "out" / "episodes"
    name = lambda policy, seed: episodes / f"{policy}__uncertain__{seed}"  # noqa: E731
    own, ref = f"{HERE}_CONSTANT", "dsc"
    npz = name(own, 0).with_suffix(".npz")
    npz.write_bytes(npz.read_bytes()[:40])  # a truncated series beside a valid record
    name(own, 1).with_suffix(".json").write_text("[]")
    record = json.loads(name(own, 2).with_suffix(".json").read_text())
    del record["metrics"]
    name(own, 2).with_suffix(".json").write_text(json.dumps(record))
    text = name(ref, 3).with_suffix(".json").read_text()
    name(ref, 3).with_suffix(".json").write_text(text[: len(text) // 2])  # a truncated record
    np.savez(name(ref, 4).with_suffix(".npz"), time=np.zeros(3))  # loads, but lacks keys
    capsys.readouterr()
    assert score(tmp_path, *args) == 0
    err = capsys.readouterr().err
    assert "resuming: 5 of 10 episodes already done" in err
    assert "recomputing 5 episode(s) whose files are unreadable or incomplete" in err and "changed" not in err
    assert episode_metrics(tmp_path / "out") == first
    assert score(tmp_path, *args) == 0  # and whole again
    assert "10 of 10 episodes already done" in capsys.readouterr().err


def test_stored_tells_missing_changed_and_unreadable_files_apart(tmp_path):
    from ffarm.policies.sources import resolve_policy

    kwargs = {"duration": 0.1}
    task = store.EpisodeTask(resolve_policy("zero"), "paper", kwargs, 0, 1, str(tmp_path), store.code_fingerprint())
    assert task.stored() == ("missing", None)
    record = store.execute(task)
    assert task.stored() == ("done", record)
    other = store.EpisodeTask(
        resolve_policy("zero"), "paper", {"duration": 0.2}, 0, 1, str(tmp_path), store.code_fingerprint()
    )
    assert other.stored() == ("changed", None)  # another horizon, the same file name
    task.record_path.write_text(json.dumps({**record.to_json(), "steps": "ten"}))
    assert task.stored() == ("unreadable", None)


# ----------------------------------------------------------------------------------------------
# Output folders that cannot be written, policy files that cannot be imported
def test_an_output_folder_that_cannot_be_written_is_a_clear_error(tmp_path, capsys, monkeypatch):
    from ffarm import files

    out = tmp_path / "out"
    mkstemp = files.tempfile.mkstemp

    def read_only(*args, dir=None, **kwargs):  # as on a read-only mount (root ignores chmod)
        if dir is not None and Path(dir).is_relative_to(out):
            raise OSError(errno.EROFS, "Read-only file system")
        return mkstemp(*args, dir=dir, **kwargs)

    monkeypatch.setattr(files.tempfile, "mkstemp", read_only)
    assert score(tmp_path, "--policies", "zero", "--scenarios", "paper", "--duration", "0.2") == 2
    err = capsys.readouterr().err
    assert f"ffarm score: error: --out {out}: cannot write {out / '.ffarm-out.json'}: Read-only file system" in err
    assert "Traceback" not in err


@pytest.mark.skipif(not hasattr(os, "geteuid") or os.geteuid() == 0, reason="root writes into read-only folders")
def test_a_read_only_output_folder_is_a_clear_error(tmp_path, capsys):
    out = tmp_path / "out"
    out.mkdir()
    out.chmod(0o555)
    try:
        assert score(tmp_path, "--policies", "zero", "--scenarios", "paper", "--duration", "0.2") == 2
    finally:
        out.chmod(0o755)
    err = capsys.readouterr().err
    assert "ffarm score: error: --out" in err and "cannot write" in err and "Traceback" not in err


def test_a_full_disk_is_a_clear_error_and_keeps_the_finished_episodes(tmp_path, capsys, monkeypatch):
    write_bytes = Path.write_bytes
    full = {"after": 3}  # files written before the disk is full: the folder's marker, one episode's two

    def filling(self, data):
        if self.is_relative_to(tmp_path / "out"):
            if full["after"] == 0:
                raise OSError(errno.ENOSPC, "No space left on device")
            full["after"] -= 1
        return write_bytes(self, data)

    monkeypatch.setattr(Path, "write_bytes", filling)
    assert (
        score(tmp_path, "--policies", "zero,dsc-no-nn", "--scenarios", "paper", "--duration", "0.2", "--no-plots") == 1
    )
    err = capsys.readouterr().err
    assert "ffarm score: error: cannot write" in err and "No space left on device" in err and "Traceback" not in err
    assert "rerun to resume" in err
    done = sorted(p.name for p in (tmp_path / "out" / "episodes").iterdir())
    assert len(done) == 2 and done[0].endswith(".json") and done[1].endswith(".npz")  # one whole episode, no temporary


def test_a_policy_file_whose_wrapper_module_is_missing_is_a_clear_error(tmp_path, capsys):
    folder = tmp_path / "broken"
    folder.mkdir()
    (folder / "policy.toml").write_text(
        f'loader = "{HERE}:constant_factory"\n[[wrappers]]\ntarget = "no_such_module_xyz:Wrapper"\n'
    )
    assert score(tmp_path, "--policies", str(folder), "--scenarios", "paper", "--duration", "0.2") == 2
    err = capsys.readouterr().err
    assert f"policy file {folder / 'policy.toml'}: cannot import the wrapper 'no_such_module_xyz:Wrapper'" in err
    assert "No module named 'no_such_module_xyz'" in err and "Traceback" not in err


def constant_factory(env, directory: Path) -> ConstantPolicy:
    return ConstantPolicy()


# ----------------------------------------------------------------------------------------------
# Policies whose actions are not numbers of the right shape
class BadAfter:
    """Zero actions for ``steps`` periods, then ``bad`` (one observation at a time)."""

    def __init__(self, bad, steps: int = 10) -> None:
        self.bad, self.steps, self.k = bad, steps, 0

    def reset(self) -> None:
        self.k = 0

    def predict(self, observation, state=None, episode_start=None, deterministic=True):
        self.k += 1
        return (np.zeros(2) if self.k <= self.steps else self.bad), state


RETURNS_NONE, RETURNS_TEXT, WRONG_SHAPE = BadAfter(None), BadAfter("full ahead"), BadAfter(np.zeros(3))
RETURNS_COMPLEX = BadAfter(np.array([0.5 + 1j, 0.0]))


def test_invalid_actions_fail_their_episodes_and_the_run_goes_on(tmp_path):
    bad = ["RETURNS_NONE", "RETURNS_TEXT", "WRONG_SHAPE", "RETURNS_COMPLEX"]
    names = ",".join(f"{HERE}:{name}" for name in bad)
    assert (
        score(
            tmp_path,
            "--policies",
            f"{names},zero",
            "--scenarios",
            "paper-spread",
            "--seeds",
            "0",
            "--duration",
            "0.5",
            "--no-plots",
        )
        == 0
    )
    data = json.loads((tmp_path / "out" / "results.json").read_text())
    episodes = {e["policy"].split(":")[-1]: e for e in data["episodes"]}
    reasons = {name: episodes[name]["termination_reason"] for name in bad}
    assert reasons == {
        "RETURNS_NONE": "invalid action: Python objects (NoneType None), not real numbers",
        "RETURNS_TEXT": "invalid action: strings (str 'full ahead'), not real numbers",
        "WRONG_SHAPE": "invalid action: shape (3,), expected (2,)",
        "RETURNS_COMPLEX": "invalid action: complex numbers (ndarray array([0.5+1.j, 0. +0.j])), not real numbers",
    }
    for name in bad:  # scored as a failure at the 10th period, like a NaN action
        assert episodes[name]["steps"] == 10 and episodes[name]["metrics"]["failed"] is True
        assert episodes[name]["metrics"]["p_pos"] > episodes["zero"]["metrics"]["p_pos"]
    ranking = data["tracks"]["state"]["unconstrained"]
    assert {row["policy"].split(":")[-1] for row in ranking[-4:]} == set(bad)  # they rank last


# ----------------------------------------------------------------------------------------------
# SB3 model files: the algorithm from the file
@pytest.mark.parametrize("algorithm", ["PPO", "A2C", "SAC", "TD3", "DDPG", "DQN"])
def test_the_algorithm_of_an_sb3_model_file_is_detected(tmp_path, algorithm):
    sb3 = pytest.importorskip("stable_baselines3")
    from ffarm.policies.sources import detect_algorithm

    cls = getattr(sb3, algorithm)
    env = "CartPole-v1" if algorithm == "DQN" else "Pendulum-v1"
    kwargs = {"n_steps": 8, "batch_size": 8} if algorithm in ("PPO", "A2C") else {"buffer_size": 10}
    if algorithm == "A2C":
        del kwargs["batch_size"]
    cls("MlpPolicy", env, device="cpu", **kwargs).save(tmp_path / "model.zip")
    assert detect_algorithm(tmp_path / "model.zip") == algorithm


def test_shipped_ppo_and_sac_model_files_are_detected(capsys, tmp_path):
    pytest.importorskip("stable_baselines3")
    from ffarm.policies.sources import detect_algorithm, resolve_policy

    # its policy class is SB3's common one
    assert detect_algorithm(ROOT / "baselines" / "residual-mix" / "model.zip") == "PPO"
    assert detect_algorithm(ROOT / "baselines" / "archive" / "residual-sac" / "model.zip") == "SAC"
    assert resolve_policy(str(ROOT / "baselines" / "residual-mix" / "model.zip")).algorithm == "PPO"
    # Alone, the zip lacks its residual wrappers: a clear error saying so, not an unknown algorithm.
    assert (
        score(
            tmp_path,
            "--policies",
            str(ROOT / "baselines" / "residual-mix" / "model.zip"),
            "--scenarios",
            "paper",
            "--duration",
            "0.2",
        )
        == 2
    )
    err = capsys.readouterr().err
    assert "give a policy.toml with its wrappers" in err and "COMMON" not in err


# ----------------------------------------------------------------------------------------------
# Without the optional packages; the terminal's width
WITHOUT = """
import sys

class Missing:  # as if not installed: importing it raises ModuleNotFoundError (sys.modules[name] = None
    def find_spec(self, name, path=None, target=None):  # would break scipy's checks for torch arrays)
        if name.partition(".")[0] in {modules!r}:
            raise ModuleNotFoundError(f"No module named {{name!r}}", name=name)

sys.meta_path.insert(0, Missing())
from ffarm.cli import main
sys.exit(main(["score", "--out", {out!r}, "--no-progress", "--workers", "1", "--scenarios", "paper", "--duration", "0.2", *{args!r}]))
"""


def run_without(modules: list[str], out: Path, *args: str) -> subprocess.CompletedProcess:
    code = WITHOUT.format(modules=modules, out=str(out), args=list(args))
    return subprocess.run(
        [sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, env={**os.environ, "COLUMNS": "200"}
    )


def test_without_torch_the_learned_policies_are_skipped_and_asked_for_by_name_a_clear_error(tmp_path):
    from ffarm.policies.sources import registered_policies

    learned = [name for name, path in registered_policies().items() if 'model = "' in path.read_text()]
    assert learned  # the shipped SB3 policies
    done = run_without(["torch"], tmp_path / "out")
    assert done.returncode == 0, done.stderr
    assert f"skipping the learned policies {', '.join(learned)}: they need stable-baselines3 and torch" in done.stderr
    assert "install them with pip install 'ffarm[rl]'" in done.stderr
    policies = [p["name"] for p in json.loads((tmp_path / "out" / "results.json").read_text())["policies"]]
    assert "dsc" in policies and not set(learned) & set(policies)
    by_name = run_without(["torch"], tmp_path / "out", "--policies", learned[0])
    assert by_name.returncode == 2
    assert f"error: policy {learned[0]!r} needs stable-baselines3 and torch" in by_name.stderr
    assert "pip install 'ffarm[rl]'" in by_name.stderr and "Traceback" not in by_name.stderr


def test_without_matplotlib_the_run_says_it_wrote_no_plots(tmp_path):
    done = run_without(["matplotlib"], tmp_path / "out", "--policies", "zero")
    assert done.returncode == 0, done.stderr
    assert "warning: no plots" in done.stderr
    wrote = done.stdout[done.stdout.index("wrote") :]
    assert "leaderboard.md" in wrote and ".png" not in wrote
    assert not list((tmp_path / "out").glob("*.png"))


def test_the_printed_leaderboard_fits_the_terminal(tmp_path, capsys, monkeypatch):
    args = [
        "--policies",
        "dsc-conventional,computed-torque,zero,dsc-no-nn",
        "--scenarios",
        "paper,uncertain,tumbling,paper-disturbed",
        "--seeds",
        "0-1",
        "--duration",
        "0.3",
        "--no-plots",
    ]
    monkeypatch.setenv("COLUMNS", "80")
    assert score(tmp_path, *args) == 0
    narrow = capsys.readouterr().out
    # Every line fits but a lone file path longer than the terminal (pytest's temporary folders can be).
    assert all(len(line) <= 80 for line in narrow.splitlines() if " " in line.strip()), narrow
    assert "computed-torque" in narrow and "P(better)" in narrow and "leaderboard.md" in narrow
    monkeypatch.setenv("COLUMNS", "250")
    assert score(tmp_path, *args) == 0
    wide = capsys.readouterr().out
    assert "paper-disturbed" in wide and max(map(len, wide.splitlines())) > 80  # the whole table, where it fits
    board = (tmp_path / "out" / "leaderboard.md").read_text()
    assert "| Rank | Policy | uncertain | tumbling | paper-disturbed | paper case (unranked) |" in board  # every column


def test_a_long_policy_name_is_cut_to_fit():
    from ffarm.scoring.report import format_table

    table = format_table(["Rank", "Policy", "Score"], [["1", "a" * 100, "1.00"]], width=40)
    assert max(map(len, table.splitlines())) <= 40 and "aaa…" in table


def test_with_worker_processes_the_driver_loads_no_model_and_no_torch(tmp_path):
    """The policies are resolved, checked and built once in a child process (ffarm.cli.score._prepare), and their
    episodes run in the workers: the driver, which holds every record for the report, stays without torch
    (about 190 MB) and the compiled kernels; a broken policy still fails before any episode runs."""
    code = (
        "import sys; from ffarm.cli import main; "
        f"rc = main(['score', '--out', {str(tmp_path / 'out')!r}, '--no-progress', '--no-plots', '--workers', '2', "
        "'--policies', 'residual-mix,zero', '--scenarios', 'uncertain', '--seeds', '0-1', '--duration', '0.5']); "
        "print(rc, 'torch' in sys.modules)"
    )
    done = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True)
    assert done.stdout.split()[-2:] == ["0", "False"], done.stderr
    policies = [p["name"] for p in json.loads((tmp_path / "out" / "results.json").read_text())["policies"]]
    assert {"residual-mix", "zero", "dsc"} <= set(policies)
    broken = tmp_path / "broken"
    broken.mkdir()
    (broken / "policy.toml").write_text('loader = "broken_factory:make"\n')
    (tmp_path / "broken_factory.py").write_text("def make(env, directory):\n    raise RuntimeError('no gains here')\n")
    run = subprocess.run(  # from tmp_path, whose broken_factory module the loader imports
        [
            *SCORE,
            "--out",
            str(tmp_path / "out2"),
            "--workers",
            "2",
            "--policies",
            str(broken),
            "--scenarios",
            "uncertain",
        ],
        cwd=tmp_path,
        capture_output=True,
        text=True,
    )
    assert run.returncode == 2, run.stderr
    assert "cannot be built: RuntimeError: no gains here" in run.stderr and "Traceback" not in run.stderr, run.stderr
    assert not list((tmp_path / "out2").glob("episodes/*"))
