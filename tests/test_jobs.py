"""The job runner (:mod:`ffarm.jobs`): the resume rule, a failing job reported with its key, the
limit of jobs in flight, the interrupt rule (finished results kept, running jobs stopped, no
process left) and the one progress bar; serially, in worker processes and on Ray.

The jobs are functions of the standard library or of ffarm (``math.sqrt``, ``time.sleep``,
:func:`ffarm.files.atomic_write`): worker processes and Ray workers import them as they are.
"""

from __future__ import annotations

import math
import os
import platform
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from processes import assert_all_gone, command_lines, descendants, needs_proc

from ffarm.files import atomic_write
from ffarm.jobs import Done, Job, Progress, Runner, Terminated, resume
from ffarm.scoring.pipeline import BAR_FORMAT

LOCAL = ("serial", "processes")


def write_jobs(folder: Path, keys: list[int]) -> list[Job[int]]:
    """One job per key that writes its result file, atomically: the key squared."""
    return [Job(key, atomic_write, (folder / f"{key}.txt", str(key * key).encode())) for key in keys]


def stored(folder: Path):
    def look(key: int) -> tuple[str, str | None]:
        try:
            text = (folder / f"{key}.txt").read_text()
        except FileNotFoundError:
            return "missing", None
        return ("done", text) if text == str(key * key) else ("changed", None)

    return look


def collect(runner: Runner, jobs: list[Job[int]], **options) -> dict:
    done: dict = {}
    runner.run(jobs, lambda d: done.__setitem__(d.key, d), **options)
    return done


@pytest.mark.parametrize("executor", LOCAL)
def test_a_rerun_runs_only_the_keys_whose_result_is_missing_or_does_not_match(executor, tmp_path):
    keys = list(range(6))
    (tmp_path / "0.txt").write_text("0")
    (tmp_path / "1.txt").write_text("1")
    (tmp_path / "2.txt").write_text("5")  # another job's result: it does not match
    done, todo, why = resume(keys, stored(tmp_path))
    assert done == {0: "0", 1: "1"} and todo == [2, 3, 4, 5] and why == {"changed": 1, "missing": 3}
    before = {key: (tmp_path / f"{key}.txt").stat().st_mtime_ns for key in (0, 1)}
    with Runner(executor, 2) as runner:
        finished = collect(runner, write_jobs(tmp_path, todo))
    assert sorted(finished) == todo and all(d.error is None for d in finished.values())
    done, todo, why = resume(keys, stored(tmp_path))
    assert todo == [] and why == {} and done == {key: str(key * key) for key in keys}
    assert {key: (tmp_path / f"{key}.txt").stat().st_mtime_ns for key in (0, 1)} == before  # not rewritten
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(f"{key}.txt" for key in keys)  # no temporary file


@pytest.mark.parametrize("executor", LOCAL)
def test_a_failing_job_is_reported_with_its_key_and_the_others_go_on(executor):
    jobs = [Job(name, math.sqrt, (x,)) for name, x in (("four", 4.0), ("minus one", -1.0), ("nine", 9.0))]
    with Runner(executor, 2) as runner:
        done = collect(runner, jobs)
        assert {key: d.value for key, d in done.items()} == {"four": 2.0, "minus one": None, "nine": 3.0}
        assert isinstance(done["minus one"].error, ValueError) and "math domain error" in str(done["minus one"].cause)
        with pytest.raises(ValueError, match="math domain error"):
            runner.map(jobs)  # map raises the first error
        assert runner.map([jobs[2], jobs[0]]) == [3.0, 2.0]  # in the order asked


@pytest.mark.parametrize("executor", LOCAL)
def test_jobs_are_taken_as_slots_free_up_and_at_most_limit_run(executor):
    taken, ended = [], []

    def jobs():
        for key in range(5):
            taken.append(len(taken) - len(ended))  # jobs in flight when this one is taken
            yield Job(key, time.sleep, (0.05,))

    with Runner(executor, 2) as runner:
        runner.run(jobs(), lambda d: ended.append(d.key))
    assert sorted(ended) == list(range(5)) and max(taken) == runner.limit - 1 == (0 if executor == "serial" else 1)


@needs_proc
def test_an_exception_in_on_done_stops_the_running_jobs_and_keeps_the_finished_results(tmp_path):
    jobs = [*write_jobs(tmp_path, [0]), Job(1, time.sleep, (600.0,)), Job(2, time.sleep, (600.0,))]

    workers: dict[int, int] = {}  # pid -> start time

    def stop(done: Done[int]) -> None:  # the pool's workers (not multiprocessing's resource tracker, which stays)
        workers.update((pid, t) for pid, t in descendants(os.getpid()).items() if "spawn_main" in _command(pid))
        raise KeyboardInterrupt  # as a Ctrl-C once the first job's result is in

    start = time.monotonic()
    with Runner("processes", 3) as runner, pytest.raises(KeyboardInterrupt):
        runner.run(jobs, stop)
    assert len(workers) >= 2
    assert time.monotonic() - start < 60  # the sleeping jobs were stopped, not waited for
    assert (tmp_path / "0.txt").read_text() == "0"  # the finished job's result is kept
    assert_all_gone(workers)


@pytest.mark.parametrize("executor", LOCAL)
@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM])
def test_sigint_and_sigterm_stop_the_run_and_restore_the_handlers(executor, signum, tmp_path):
    if signal.getsignal(signum) is signal.SIG_IGN:
        pytest.skip("this process ignores the signal (a background job), as the runner then does")
    before = signal.getsignal(signal.SIGINT), signal.getsignal(signal.SIGTERM)
    jobs = [*write_jobs(tmp_path, [0]), Job(1, time.sleep, (600.0,))]
    seen: list[int] = []

    def on_done(done: Done[int]) -> None:  # the signal comes once the first result is in
        seen.append(done.key)
        threading.Timer(0.3, os.kill, (os.getpid(), signum)).start()

    expected = Terminated if signum == signal.SIGTERM else KeyboardInterrupt
    with Runner(executor, 2) as runner, pytest.raises(expected) as raised:
        runner.run(jobs, on_done)
    assert isinstance(raised.value, Terminated) == (signum == signal.SIGTERM)
    assert seen == [0] and (tmp_path / "0.txt").read_text() == "0"
    assert (signal.getsignal(signal.SIGINT), signal.getsignal(signal.SIGTERM)) == before


def test_bad_runner_arguments_are_named():
    with pytest.raises(ValueError, match="executor must be one of serial, processes, ray, got 'threads'"):
        Runner("threads")
    with pytest.raises(ValueError, match="workers must be None or at least 1, got 0"):
        Runner("processes", 0)
    with pytest.raises(RuntimeError, match="within its with block"):
        Runner().run([], lambda done: None)


def _command(pid: int) -> str:
    return " ".join(command_lines({pid: 0}))


# ----------------------------------------------------------------------------------------------
# The progress bar
def test_the_progress_bar_counts_reports_of_running_jobs_and_whole_finished_ones():
    assert "{n}/" in BAR_FORMAT  # ffarm score's bar shows whole episodes
    bar = Progress(7, 2, desc="test", unit="episode", enabled=False)
    bar.advance(0, 0.1)
    bar.advance(1, 0.7)
    bar.advance(0, 0.3)  # reports are how much is done so far: job 0 has 0.3 done
    assert bar.bar.n == 3 and isinstance(bar.bar.n, int)  # 2 + 0.3 + 0.7: one whole episode more
    bar.finish(0, 3)  # job 0 (3 episodes) ended: counts 3, whatever it reported
    bar.advance(0, 0.5)  # a report that arrives after its job's result is ignored
    assert bar.bar.n == 5  # whole episodes: job 1's 0.7 reported is not one yet
    bar.finish(1, 2)
    assert bar.bar.n == 7  # exactly the total
    trials = Progress(4, 1, desc="test", unit="trial", enabled=False, whole=False)
    trials.advance(7, 0.25)
    assert trials.bar.n == 1.25
    trials.close()
    bar.close()


def test_the_runner_moves_the_bar_as_jobs_report_and_end():
    bar = Progress(10, 0, desc="test", unit="step", enabled=False)
    seen: list[float] = []

    def watch(done: Done[str]) -> None:
        seen.append(bar.bar.n)

    jobs = [Job("a", _reporting, (4.0,), size=4, reports=True), Job("b", _reporting, (6.0,), size=6, reports=True)]
    with Runner("serial") as runner:
        runner.run(jobs, watch, bar)
    assert seen == [4, 10]  # job a reported all of its 4 steps (and past them: capped), then b its 6
    assert bar.bar.n == 10


def _reporting(size: float, report) -> float:
    report(size / 2)
    report(size * 2)  # past its size: the bar takes the job's size
    return size


# ----------------------------------------------------------------------------------------------
# Ray (the module's 2-CPU Ray)
@pytest.mark.xdist_group("ray")
def test_on_ray_a_failing_job_is_reported_with_its_key_and_its_cause(ray_module, tmp_path):
    jobs = [Job(name, math.sqrt, (x,)) for name, x in (("four", 4.0), ("minus one", -1.0), ("nine", 9.0))]
    with Runner("ray") as runner:  # joins the running Ray, leaves it running
        done = collect(runner, jobs)
        assert runner.cpus() == 2 and runner.limit is None
        finished = collect(runner, write_jobs(tmp_path, [0, 1]))
        assert runner.map([Job("stored", len, (runner.put([1, 2, 3]),))]) == [3]  # an ObjectRef argument resolved
    assert {key: d.value for key, d in done.items()} == {"four": 2.0, "minus one": None, "nine": 3.0}
    assert isinstance(done["minus one"].error, ray_module.exceptions.RayTaskError)
    assert isinstance(done["minus one"].cause, ValueError) and "math domain error" in str(done["minus one"].cause)
    assert sorted(finished) == [0, 1] and resume([0, 1], stored(tmp_path))[1] == []
    assert ray_module.is_initialized()


@pytest.mark.xdist_group("ray")
def test_on_ray_an_interrupt_kills_the_running_tasks_and_keeps_the_finished_results(ray_module, tmp_path):
    jobs = [*write_jobs(tmp_path, [0]), Job(1, time.sleep, (600.0,))]

    def stop(done: Done[int]) -> None:
        raise KeyboardInterrupt

    start = time.monotonic()
    with Runner("ray") as runner, pytest.raises(KeyboardInterrupt):
        runner.run(jobs, stop, grace=0.5)
    assert time.monotonic() - start < 60 and (tmp_path / "0.txt").read_text() == "0"
    assert _cpus_free(ray_module)  # the sleeping task was killed


@pytest.mark.xdist_group("ray")
def test_on_ray_a_job_that_reports_progress_keeps_its_cpu(ray_module):
    """A task blocked in ``ray.get`` lends its CPUs to Ray, which starts another task on them: a report that
    waited for the queue would run more tasks than the CPUs at once (4 sweep runs on 2 CPUs, seen in a sweep)."""

    def reporting_while_busy(size: float, report) -> tuple[float, float]:  # local: Ray ships it by value
        start = time.time()
        for step in range(int(size)):
            report(step)
            time.sleep(0.002)
        return start, time.time()

    jobs = [Job(key, reporting_while_busy, (500.0,), reports=True) for key in range(4)]
    with Runner("ray") as runner:
        spans = runner.map(jobs)
    at_once = max(sum(start <= moment < end for start, end in spans) for moment, _ in spans)
    assert at_once == 2  # the module's Ray has 2 CPUs, each job asks for 1


def _cpus_free(ray, deadline: float = 30.0) -> bool:
    """Whether both CPUs come free within ``deadline`` s (a killed task's worker takes a moment to go)."""
    end = time.monotonic() + deadline
    while time.monotonic() < end:
        if ray.available_resources().get("CPU", 0) >= 2:
            return True
        time.sleep(0.2)
    return False


def kept_after_frees() -> float:
    """MiB still resident after 200 MiB in 2-MiB arrays are freed but the newest, in a process whose first
    large block (8 MiB) was freed before: left alone, glibc's malloc then takes such arrays from its heap."""

    def resident() -> int:
        return next(int(line.split()[1]) * 1024 for line in open("/proc/self/status") if line.startswith("VmRSS"))

    np.ones(8 << 20, dtype=np.uint8)
    before = resident()
    blocks = [np.ones(2 << 20, dtype=np.uint8) for _ in range(100)]
    newest = blocks[-1]
    del blocks  # on the heap, the newest block pins what lies below it
    kept = (resident() - before) / 2**20
    del newest
    return kept


@needs_proc
@pytest.mark.skipif(platform.libc_ver()[0] != "glibc", reason="glibc's malloc")
def test_a_worker_process_gives_freed_arrays_back_to_the_system():
    """ffarm score's workers (return_freed_arrays in the job runner's worker): of 200 freed MiB, 199 go back,
    where a process left to glibc's defaults keeps them resident behind the one block still in use."""
    alone = subprocess.run(
        [sys.executable, "-c", "import test_jobs; print(test_jobs.kept_after_frees())"],
        cwd=Path(__file__).parent,
        capture_output=True,
        text=True,
        check=True,
    )
    assert float(alone.stdout) > 150  # MiB: the premise, glibc's behaviour
    with Runner("processes", workers=1) as runner:
        done: list[Done[str]] = []
        runner.run([Job("frees", kept_after_frees)], done.append)
    assert done[0].error is None and done[0].value < 20  # MiB: the block in use, and some slack
