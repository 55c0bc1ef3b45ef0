"""No hang, no silent exit (ffarm.evaluation.run_control): a stuck policy fails its episodes at
``--episode-timeout``; SIGINT or SIGTERM to ``ffarm score`` ends it and every worker within 5 s,
exit 130 or 143 and one line; a policy raising ``SystemExit`` or ``KeyboardInterrupt`` fails its
episode with the reason; a module that exits or raises at import is a one-line error, exit 2."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from processes import alive, descendants, needs_proc

from ffarm import cli

ROOT = Path(__file__).resolve().parents[1]
POLICIES = '''
import sys, time
import numpy as np

class Stuck:
    """A predict that never returns."""
    def __init__(self, env, batched=False):
        self.batched = batched
    def predict(self, obs, state=None, episode_start=None, deterministic=True):
        while True:
            time.sleep(0.01)

def stuck_batched(env):
    return Stuck(env, batched=True)

class Exits:
    def __init__(self, env):
        self.calls = 0
    def predict(self, obs, state=None, episode_start=None, deterministic=True):
        self.calls += 1
        if self.calls == 3:
            raise SystemExit(0)
        return np.zeros(2), None

class Interrupts(Exits):
    def predict(self, obs, state=None, episode_start=None, deterministic=True):
        raise KeyboardInterrupt("from the policy")

class ExitsWhenBuilt:
    def __init__(self, env):
        sys.exit(4)
'''
SCORE = ["score", "--no-progress", "--no-plots", "--scenarios", "uncertain", "--seeds", "0-1", "--duration", "1"]


@pytest.fixture
def folder(tmp_path, monkeypatch):
    """The current folder holds the test's policies (``my_policies``), importable as ``ffarm score`` finds them."""
    (tmp_path / "my_policies.py").write_text(POLICIES)
    (tmp_path / "exits_at_import.py").write_text("import sys\nsys.exit(3)\n")
    (tmp_path / "raises_at_import.py").write_text("raise RuntimeError('no GPU here')\n")
    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr(sys, "path", [p for p in sys.path if p not in ("", str(tmp_path))])
    yield tmp_path
    for name in ("my_policies", "exits_at_import", "raises_at_import"):
        sys.modules.pop(name, None)


def records(out: Path, policy: str) -> list[dict]:
    return [e for e in json.loads((out / "results.json").read_text())["episodes"] if e["policy"] == policy]


@pytest.mark.parametrize("target", ["my_policies:Stuck", "my_policies:stuck_batched"])
@pytest.mark.parametrize("workers", ["1", "2"])
def test_a_stuck_policy_fails_its_episodes_at_the_time_limit(folder, target, workers):
    start = time.monotonic()
    assert cli.main([*SCORE, "--policies", target, "--episode-timeout", "4", "--workers", workers, "--out", "o"]) == 0
    assert time.monotonic() - start < 60
    episodes = records(folder / "o", target)
    assert [e["seed"] for e in episodes] == [0, 1]
    for episode in episodes:
        assert episode["metrics"]["failed"]
        assert episode["termination_reason"] == "timed out: over the --episode-timeout of 4 s of wall time"
    assert all(not e["metrics"]["failed"] for e in records(folder / "o", "dsc"))  # the reference ran as ever


@pytest.mark.parametrize(
    ("target", "reason"),
    [
        ("my_policies:Exits", "policy raised SystemExit(0)"),
        ("my_policies:Interrupts", "policy raised KeyboardInterrupt('from the policy')"),
    ],
)
def test_a_policy_raising_systemexit_or_keyboardinterrupt_fails_its_episode_with_the_reason(folder, target, reason):
    """The issue: SystemExit(0) in predict made ffarm score exit 0 with no message and no results."""
    assert cli.main([*SCORE, "--policies", target, "--workers", "1", "--out", "o"]) == 0
    episodes = records(folder / "o", target)
    assert len(episodes) == 2 and all(e["metrics"]["failed"] and e["termination_reason"] == reason for e in episodes)


@pytest.mark.parametrize(
    ("target", "message"),
    [
        ("exits_at_import:X", "cannot import 'exits_at_import:X': SystemExit: 3"),
        ("raises_at_import:X", "cannot import 'raises_at_import:X': RuntimeError: no GPU here"),
        ("my_policies:ExitsWhenBuilt", "policy 'my_policies:ExitsWhenBuilt' cannot be built: SystemExit: 4"),
    ],
)
def test_a_module_that_exits_or_raises_is_a_one_line_error(folder, capsys, target, message):
    assert cli.main([*SCORE, "--policies", target, "--workers", "1", "--out", "o"]) == 2
    err = capsys.readouterr().err
    assert f"ffarm score: error: {message}\n" in err and "Traceback" not in err


def test_the_current_folder_is_importable_as_the_readme_says(folder):
    """The README's own-controller example with my_module.py in the current folder, run as the console script."""
    (folder / "my_module.py").write_text(
        "import numpy as np\nclass MyController:\n    def __init__(self, env): pass\n"
        "    def predict(self, obs, state=None, episode_start=None, deterministic=True):\n"
        "        return np.zeros(2), None\n"
    )
    ffarm = Path(sys.executable).with_name("ffarm")
    run = subprocess.run(
        [str(ffarm), *SCORE, "--policies", "dsc,my_module:MyController", "--workers", "2", "--out", "o"],
        cwd=folder,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert run.returncode == 0, run.stderr
    assert len(records(folder / "o", "my_module:MyController")) == 2


@needs_proc
@pytest.mark.parametrize(
    ("signum", "status", "word"), [(signal.SIGINT, 130, "interrupted"), (signal.SIGTERM, 143, "terminated")]
)
@pytest.mark.parametrize("workers", ["1", "2"])
def test_a_signal_stops_a_run_stuck_in_a_policy_and_every_worker_within_5_s(folder, signum, status, word, workers):
    """The issue: kill -INT with --workers 2 left a stuck run going (> 20 s) and printed a worker's traceback."""
    run = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "ffarm",
            *SCORE,
            "--seeds",
            "0-3",
            "--policies",
            "my_policies:Stuck",
            "--episode-timeout",
            "0",
            "--workers",
            workers,
            "--out",
            "o",
        ],
        cwd=folder,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )
    try:
        deadline = time.monotonic() + 120
        while not (folder / "o" / "episodes").is_dir() or (workers == "2" and len(descendants(run.pid)) < 2):
            assert run.poll() is None and time.monotonic() < deadline, (
                run.stderr.read() if run.poll() is not None else ""
            )
            time.sleep(0.2)
        time.sleep(4.0)  # the episodes run (the workers import ffarm first); Stuck's never end
        below = descendants(run.pid)
        sent = time.monotonic()
        run.send_signal(signum)
        assert run.wait(timeout=10) == status
        err = run.stderr.read()
        while alive(below) and time.monotonic() < sent + 5:
            time.sleep(0.1)
        assert time.monotonic() - sent < 5 and not alive(below)
        assert "Traceback" not in err and err.strip().splitlines()[-1].startswith(f"ffarm score: {word}; finished")
        assert sum(1 for line in err.splitlines() if word in line) == 1
    finally:
        if run.poll() is None:
            run.kill()
            run.wait()
