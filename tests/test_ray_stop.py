"""Ray tasks in flight (:class:`ffarm.jobs.RayTasks`, under the job runner of ``ffarm score``, ``tune``
and ``train --seeds`` on Ray), and SIGINT to a Ray run: the run cancels its tasks, stops the Ray it
started, leaves no process behind, exits 130, and its rerun resumes.

The helper's tests share the module's 2-CPU Ray (``ray_module``); the SIGINT tests start
``ffarm`` in a subprocess, which starts (and stops) a local Ray of its own: one at a time
(``xdist_group("ray")``). The deadlines are generous: they test that a run stops, not how fast.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

import pytest
from processes import alive, assert_all_gone, command_lines, descendants, needs_proc, running
from test_ray import TINY, episode_files, records, short_scenario  # noqa: F401  (short_scenario: a fixture)

from ffarm.files import data_dir
from ffarm.jobs import Done, RayTasks

ROOT = Path(__file__).resolve().parents[1]
FFARM = [sys.executable, "-c", "import sys; from ffarm.cli import main; sys.exit(main())"]
STOP_DEADLINE = 60.0  # s from SIGINT to the exit of the run
START_DEADLINE = 300.0  # s for a run to reach the point where it is interrupted (Ray's start-up is slow under load)


def _remotes(ray):
    """The remote functions and actor of the helper's tests (defined here, so pickled by value)."""

    @ray.remote(num_cpus=0)
    class Gate:
        """Tasks wait at the gate until the test opens it for their key."""

        def __init__(self) -> None:
            import asyncio

            self.events = {}
            self.asyncio = asyncio

        async def wait(self, key) -> None:
            await self.events.setdefault(key, self.asyncio.Event()).wait()

        async def open(self, key) -> None:
            self.events.setdefault(key, self.asyncio.Event()).set()

    @ray.remote(num_cpus=1)
    def gated(gate, key):
        import ray

        ray.get(gate.wait.remote(key))
        return 2 * key

    @ray.remote(num_cpus=1)
    def square(key):
        if key == 3:
            raise ValueError("three is not squared")
        return key * key

    @ray.remote(num_cpus=1, max_retries=0)
    def busy(pid_file, obliging):
        """Computes until interrupted; returns ``"interrupted"`` when ``obliging``, else ignores interrupts."""
        import os
        import signal

        # a pytest-xdist worker may ignore SIGINT, and Ray's workers inherit it
        signal.signal(signal.SIGINT, signal.default_int_handler)
        with open(pid_file, "w") as file:
            file.write(str(os.getpid()))
        while True:
            try:
                while True:
                    sum(range(1000))
            except KeyboardInterrupt:
                if obliging:
                    return "interrupted"

    return Gate, gated, square, busy


@pytest.fixture(scope="module")
def remotes(ray_module):
    return _remotes(ray_module)


def wait_until(condition: Callable[[], bool], what: str, deadline: float = START_DEADLINE) -> None:
    end = time.monotonic() + deadline
    while not condition():
        assert time.monotonic() < end, f"gave up waiting for {what}"
        time.sleep(0.1)


# ----------------------------------------------------------------------------------------------
# RayTasks
@pytest.mark.xdist_group("ray")
def test_results_come_in_the_order_the_tasks_finish_with_their_keys(ray_module, remotes):
    Gate, gated, _, _ = remotes
    gate = Gate.remote()
    tasks = RayTasks(ray_module)
    for key in (1, 2, 3):
        tasks.add(key, gated.remote(gate, key))
    assert tasks.wait(timeout=0.1) == []  # none can finish before the gate opens: the wait returns empty-handed
    for key in (3, 1, 2):  # only the task let through can finish
        gate.open.remote(key)
        assert tasks.wait() == [Done(key, 2 * key, None)]
    assert tasks.wait() == [] and len(tasks) == 0


@pytest.mark.xdist_group("ray")
def test_a_failed_task_stops_only_itself(ray_module, remotes):
    _, _, square, _ = remotes
    tasks = RayTasks(ray_module)
    for key in range(6):
        tasks.add(key, square.remote(key))
    finished = [done for _ in range(6) for done in tasks.wait()]
    assert sorted(done.key for done in finished) == list(range(6))
    for key, value, error in finished:
        if key == 3:
            assert value is None and isinstance(error, ValueError) and "three is not squared" in str(error)
        else:
            assert (value, error) == (key * key, None)


@needs_proc
@pytest.mark.xdist_group("ray")
def test_cancel_interrupts_the_tasks_then_kills_those_that_do_not_stop(ray_module, remotes, tmp_path):
    Gate, gated, _, busy = remotes
    tasks = RayTasks(ray_module)
    refs = {
        "obliging": busy.remote(str(tmp_path / "obliging"), True),
        "stubborn": busy.remote(str(tmp_path / "stubborn"), False),
    }
    for key, ref in refs.items():
        tasks.add(key, ref)
    wait_until(lambda: all((tmp_path / key).is_file() and (tmp_path / key).read_text() for key in refs), "both tasks")
    stubborn = running([int((tmp_path / "stubborn").read_text())])  # its worker process
    refs["queued"] = gated.remote(Gate.remote(), 0)  # both CPUs are taken: it waits for one
    tasks.add("queued", refs["queued"])
    ended = {done.key: done for done in tasks.cancel(grace=10.0)}
    assert len(tasks) == 0 and set(ended) == {"obliging", "queued"}
    assert ended["obliging"] == Done("obliging", "interrupted", None)  # it caught the interrupt and returned
    assert isinstance(ended["queued"].error, ray_module.exceptions.TaskCancelledError)  # it never started
    with pytest.raises((ray_module.exceptions.TaskCancelledError, ray_module.exceptions.WorkerCrashedError)):
        ray_module.get(refs["stubborn"], timeout=60)  # it ignored the interrupt: killed after the grace
    wait_until(lambda: not alive(stubborn), "the stubborn task's worker to die", 60)


# ----------------------------------------------------------------------------------------------
# SIGINT to a Ray run started by ffarm
def interrupt(
    args: list[str], log: Path, ready: Callable[[subprocess.Popen], bool], what: str, *, to_group: bool
) -> str:
    """Run ``ffarm ARGS`` (SIGINT handled, whatever this process does with it), wait until
    ``ready(run)``, send SIGINT (to its process group: Ctrl-C in a terminal; else to it alone:
    ``kill -INT``); assert that it exits 130 and that no process it started is left. Its output."""
    with log.open("w") as file:
        run = subprocess.Popen(
            [*FFARM, *args],
            cwd=ROOT,
            stdout=file,
            stderr=subprocess.STDOUT,
            start_new_session=to_group,
            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
        )
    try:
        wait_until(lambda: run.poll() is not None or ready(run), what)
        assert run.poll() is None, f"the run ended before it was interrupted:\n{log.read_text()}"
        below = descendants(run.pid)
        (os.killpg if to_group else os.kill)(run.pid, signal.SIGINT)
        assert run.wait(timeout=STOP_DEADLINE) == 130, log.read_text()
    finally:
        if run.poll() is None:
            run.kill()
            run.wait()
    assert_all_gone(below)
    return log.read_text()


@needs_proc
@pytest.mark.xdist_group("ray")
def test_sigint_stops_a_ray_sweep_and_the_rerun_resumes_it(short_scenario, tmp_path):  # noqa: F811  (the fixture)
    pytest.importorskip("ray")
    pytest.importorskip("stable_baselines3")
    out = tmp_path / "sweep"
    args = [
        "train",
        "--scenario",
        short_scenario,
        "--timesteps",
        "1500",
        "--out",
        str(out),
        "--no-progress",
        "--seeds",
        "0-1",
        "--backend",
        "ray",
        *(word for item in TINY for word in ("--set", item)),
    ]
    runs = [out / f"seed-{seed}" for seed in (0, 1)]

    def training(run: subprocess.Popen) -> bool:  # both runs past their first checkpoint
        return all(any((folder / "work" / "checkpoints").glob("model_*_steps.zip")) for folder in runs)

    log = interrupt(args, tmp_path / "log", training, "both runs' first checkpoint", to_group=False)
    assert "ffarm train: interrupted; the finished runs are kept" in log
    stopped = [json.loads((folder / "metadata.json").read_text()) for folder in runs]
    assert [meta["status"] for meta in stopped] == ["interrupted"] * 2  # each saved a checkpoint when cancelled
    assert [row["status"] for row in json.loads((out / "sweep.json").read_text())["runs"]] == ["interrupted"] * 2
    rerun = subprocess.run([*FFARM, *args], cwd=ROOT, capture_output=True, text=True, timeout=1800)
    assert rerun.returncode == 0, rerun.stderr
    for folder, before in zip(runs, stopped):
        after = json.loads((folder / "metadata.json").read_text())
        assert after["status"] == "finished" and after["timesteps"] == 1500 and (folder / "model.zip").is_file()
        # from where it stopped
        assert after["segments"][-1]["from_timestep"] == before["segments"][-1]["to_timestep"] > 0


@needs_proc
@pytest.mark.xdist_group("ray")
def test_ctrl_c_stops_ray_scoring_and_the_rerun_gives_the_uninterrupted_results(tmp_path):
    pytest.importorskip("ray")
    text = (data_dir("envs") / "uncertain.toml").read_text().replace('id = "FreeFloatingArmUncertain-v0"', 'id = ""')
    for name, duration in (("brief", 2.0), ("long", 2000.0)):
        (tmp_path / f"{name}.toml").write_text(text.replace("duration = 30.0", f"duration = {duration}"))
    suite = [
        "score",
        "--no-progress",
        "--no-plots",
        "--policies",
        "dsc",
        "--seeds",
        "0",
        "--scenarios",
        f"{tmp_path / 'brief.toml'},{tmp_path / 'long.toml'}",
    ]
    out = tmp_path / "ray"
    scoring = [*suite, "--backend", "ray", "--out", str(out)]

    def long_batch_running(run: subprocess.Popen) -> bool:  # the brief episode is written, the long one's task runs
        return any((out / "episodes").glob("*brief*.json")) and any(
            line.startswith("ray::compute_remote") for line in command_lines(descendants(run.pid))
        )

    log = interrupt(scoring, tmp_path / "log", long_batch_running, "the long batch", to_group=True)
    assert "ffarm score: interrupted; finished episodes are kept" in log
    kept = episode_files(out)
    assert kept and all("brief" in name for name in kept)
    rerun = subprocess.run([*FFARM, *scoring], cwd=ROOT, capture_output=True, text=True, timeout=900)
    assert rerun.returncode == 0, rerun.stderr
    assert "resuming: 1 of 2 episodes already done" in rerun.stderr
    assert {name: episode_files(out)[name] for name in kept} == kept  # not rewritten
    local = subprocess.run(
        [*FFARM, *suite, "--workers", "1", "--out", str(tmp_path / "local")],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=900,
    )
    assert local.returncode == 0, local.stderr
    assert records(out) == records(tmp_path / "local") and len(records(out)) == 2
