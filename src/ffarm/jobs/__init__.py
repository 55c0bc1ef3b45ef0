"""The one job runner of ``ffarm score``, ``ffarm tune`` and ``ffarm train --seeds``: what runs where, when, resumed how.

A :class:`Job` is one call of a top-level function under a key (a batch of episodes of
``ffarm score``, a trial or a reference's episodes of ``ffarm tune``, one run of a training
sweep). :meth:`Runner.run` runs jobs and hands each one's :class:`Done` (its key, and its value
or error) to the caller as it finishes, in finishing order; what a job computes, and what is
done with its result, is the caller's.

## Where jobs run

* ``serial``: in this process, one after the other (a job can then report its progress to the
  bar by a plain callback).
* ``processes``: ``workers`` spawned processes (:class:`concurrent.futures.ProcessPoolExecutor`),
  on this machine's disk. A worker ignores SIGINT (the parent stops the run and ends it) and
  ends as soon as its parent is gone, e.g. SIGKILLed (:func:`ffarm.jobs.executors._exit_with`): a killed run leaves no
  process behind.
* ``ray``: one Ray task per job of :attr:`Job.cpus` CPUs (a local Ray for the run, or the cluster
  at ``address``: :func:`ffarm.cluster.ray_session`), tracked by :class:`RayTasks`; a task is
  not retried (``max_retries=0``): a job that fails, or whose worker dies, is reported with its key.

At most ``limit`` jobs are in flight (serial: 1; processes: ``workers``; Ray: ``workers``, or
``None``: all, and Ray starts those for which the cluster has CPUs). Jobs are taken from the
iterable lazily, as slots free up, so a caller can decide the next job from the results so far
(``ffarm tune`` asks Optuna for a trial only when one can start).

## Resuming: the one rule

A job has a key, and a finished job's result is written atomically (:func:`ffarm.files.atomic_write`)
where its key says; a rerun skips the keys whose result exists and matches (:func:`resume`),
and runs the others. What "matches" means is the caller's ``stored(key)``: for ``ffarm score``
an episode's record whose ``config_hash`` (policy, scenario, seed, ffarm code) is the task's
(:meth:`ffarm.scoring.store.EpisodeTask.stored`); for ``ffarm train --seeds`` a run's
``metadata.json`` that says ``finished`` for the same command (:mod:`ffarm.learning.sweep`);
for ``ffarm tune`` the references' ``reference.json`` entry of the same key, and the trials that
Optuna's ``study.db`` holds as COMPLETE (a trial is told to the study as its job finishes).
An interrupted job leaves no result, so its rerun runs it again (a training run from its newest
checkpoint).

## Progress and interrupts

One progress bar (:class:`Progress`, tqdm on stderr) counts the jobs' sizes (episodes, agent steps,
trials): a job's share moves as it reports how much of it is done, absolute, in its own unit
(``report(done)``, through a queue from processes and Ray tasks, looked at every
:data:`PROGRESS_INTERVAL` s), and counts whole once it finished.

While a :class:`Runner` is open (its ``with`` block), SIGINT raises ``KeyboardInterrupt`` and
SIGTERM :class:`Terminated` (:func:`interrupts`). Such an interrupt, or any exception that the
caller's ``on_done`` raises, stops the jobs in flight: Ray tasks are interrupted (``KeyboardInterrupt`` in the task), given ``grace`` s, and
killed; worker processes are terminated. The results of the jobs finished before are the
caller's already (written by then), those that ended within the grace are handed to
``on_done`` too (a training run that caught the interrupt and saved a checkpoint), and the
exception propagates: the rerun resumes (above). A process started ignoring SIGINT (a
background job of a non-interactive shell, ``ffarm ... &``) keeps ignoring it, as Python does; it
stops on SIGTERM.

## Why this loop, not joblib or Ray alone

``joblib.Parallel`` (also with its Ray backend, ``ray.util.joblib``) was weighed and not used:
it ends every job at the first error (a sweep's failed run must not stop the others), gives
every job the same resources (a sweep's run takes ``--threads`` CPUs), cannot give a running
job a grace to save a checkpoint before it is killed, and has no channel for a running job's
progress (one would be needed beside it anyway). Ray alone, also on one machine, would make Ray
a dependency of every install and start a Ray (seconds, and its object store) for every
10-second score. So this package keeps a small loop over the standard library's process pool
and Ray's core API (``ray.wait``, ``ray.cancel``; Ray's own helpers: :class:`RayTasks`). Its
cost is one ``wait`` per finished job or per :data:`PROGRESS_INTERVAL`, nothing beside jobs
that run episodes or training for seconds; what a job computes is the same on every executor,
so its numbers are too (tests/test_ray.py compares Ray's scores with the local ones).
"""

from __future__ import annotations

import itertools
import os
import sys
from collections.abc import Callable, Hashable, Iterable, Iterator, Sequence
from contextlib import ExitStack
from dataclasses import dataclass, field
from typing import Any, TypeVar

from tqdm.auto import tqdm

from ffarm.cluster import ray_session
from ffarm.jobs.executors import Done, Job, Processes, RayExecutor, RayTasks, Report, Serial, return_freed_arrays
from ffarm.jobs.signals import GUARDED, SIGNALLED, Terminated, ignore_interrupts, interrupts

__all__ = [
    "EXECUTORS",
    "GUARDED",
    "SIGNALLED",
    "Done",
    "Job",
    "Progress",
    "RayTasks",
    "Report",
    "Runner",
    "Terminated",
    "ignore_interrupts",
    "interrupts",
    "return_freed_arrays",
    "resume",
]
K = TypeVar("K", bound=Hashable)
PROGRESS_INTERVAL = 0.2  # s between two looks at the jobs' progress reports
EXECUTORS = ("serial", "processes", "ray")


def resume(keys: Sequence[K], stored: Callable[[K], tuple[str, Any]]) -> tuple[dict[K, Any], list[K], dict[str, int]]:
    """The resume rule (module docstring): ``stored(key)`` is ``("done", result)`` when the key's
    result exists and matches, else ``(why, None)``; returns the done keys' results, the keys to
    run (in order) and how many of them are not done for each ``why`` (e.g. ``missing``, ``changed``)."""
    done: dict[K, Any] = {}
    todo: list[K] = []
    why: dict[str, int] = {}
    for key in keys:
        status, result = stored(key)
        if status == "done":
            done[key] = result
        else:
            todo.append(key)
            why[status] = why.get(status, 0) + 1
    return done, todo, why


# ----------------------------------------------------------------------------------------------
# Progress
class Progress:
    """The progress bar: whole sizes of finished jobs (and of earlier runs: ``initial``), plus what running ones reported.

    ``whole``: show whole units (episodes), else the sum as it is (trials, with ``bar_format``)."""

    def __init__(
        self,
        total: float,
        initial: float = 0,
        *,
        desc: str,
        unit: str,
        enabled: bool = True,
        bar_format: str | None = None,
        whole: bool = True,
    ) -> None:
        self.bar = tqdm(
            total=total,
            initial=initial,
            disable=not enabled,
            unit=unit,
            desc=desc,
            file=sys.stderr,
            dynamic_ncols=True,
            bar_format=bar_format,
        )
        self.total, self.done, self.whole = total, float(initial), whole
        self.running: dict[Hashable, float] = {}  # key -> how much of it is done
        self.finished: set[Hashable] = set()

    def _show(self) -> None:  # a sum, not increments: it ends at the total exactly
        n = min(self.done + sum(self.running.values()), self.total)
        self.bar.n = int(n + 1e-9) if self.whole else n
        self.bar.update(0)  # redraws at most every mininterval

    def advance(self, key: Hashable, done: float) -> None:
        """Job ``key`` has ``done`` of its size done."""
        if key not in self.finished:  # a report can arrive after its job's result
            self.running[key] = done
            self._show()

    def finish(self, key: Hashable, size: float) -> None:
        """Job ``key``, of ``size``, has ended."""
        self.running.pop(key, None)
        self.finished.add(key)
        self.done += size
        self._show()

    def close(self) -> None:
        self.bar.close()


# ----------------------------------------------------------------------------------------------
@dataclass
class Runner:
    """Where jobs run: ``executor`` of :data:`EXECUTORS`, with ``workers`` processes or Ray tasks in
    flight (Ray: ``None`` is no limit), on the Ray cluster at ``address`` (``None``: a local Ray
    for the ``with`` block). Use it as a context manager: it starts and ends the pool or Ray."""

    executor: str = "serial"
    workers: int | None = None
    address: str | None = None
    ray: Any = field(default=None, init=False)  # the ray module, within the with block on Ray
    _stack: ExitStack = field(default_factory=ExitStack, init=False)
    _backend: Serial | Processes | RayExecutor | None = field(default=None, init=False)
    _indices: Iterator[int] = field(default_factory=itertools.count, init=False)

    def __post_init__(self) -> None:
        if self.executor not in EXECUTORS:
            raise ValueError(f"executor must be one of {', '.join(EXECUTORS)}, got {self.executor!r}")
        if self.workers is not None and self.workers < 1:
            raise ValueError(f"workers must be None or at least 1, got {self.workers!r}")

    def __enter__(self) -> Runner:
        """Start Ray (``ConnectionError`` when no cluster answers at ``address``) or the process pool; until
        :meth:`__exit__`, SIGINT and SIGTERM raise (:func:`interrupts`)."""
        try:
            self._stack.enter_context(interrupts())  # also while Ray starts: a SIGTERM then still shuts it down
            if self.executor == "ray":
                self.ray = self._stack.enter_context(ray_session(self.address))
                self._backend = RayExecutor(self.ray)
                self._stack.callback(self._backend.close)
            elif self.executor == "processes":
                self._backend = Processes(self.workers or os.cpu_count() or 1)
                self._stack.callback(self._backend.close)
            else:
                self._backend = Serial()
        except BaseException:
            self._stack.close()
            raise
        return self

    def __exit__(self, *exc: object) -> None:
        self._backend = None
        self._stack.close()

    @property
    def limit(self) -> int | None:
        """Jobs in flight at most: 1 serially, else ``workers`` (Ray: ``None``, all)."""
        if self.executor == "processes":
            return self.workers or os.cpu_count() or 1
        return 1 if self.executor == "serial" else self.workers

    def cpus(self) -> int:
        """The CPUs the jobs can use: this machine's, or the Ray cluster's."""
        if self.ray is not None:
            return max(1, int(self.ray.cluster_resources().get("CPU", 1)))
        return os.cpu_count() or 1

    def put(self, value: Any) -> Any:
        """``value`` as a job's argument: in Ray's object store once (``ray.put``) for many jobs, else itself."""
        return value if self.ray is None else self.ray.put(value)

    def run(
        self,
        jobs: Iterable[Job[K]],
        on_done: Callable[[Done[K]], None],
        progress: Progress | None = None,
        grace: float = 0.0,
        limit: int | None = None,
    ) -> None:
        """Run ``jobs`` (at most ``limit`` in flight, default :attr:`limit`), calling ``on_done`` with each
        one's :class:`Done` as it finishes (its error does not stop the others: ``on_done`` decides),
        then ``progress.finish``. On an interrupt or an exception the jobs in flight are stopped
        (module docstring), those that returned within ``grace`` s handed to ``on_done``, and it propagates."""
        backend = self._backend
        if backend is None:
            raise RuntimeError("a Runner runs jobs only within its with block")
        limit = limit or self.limit
        running: dict[int, Job[K]] = {}
        pending = iter(jobs)

        def report(index: int, done: float) -> None:
            if progress is not None and index in running:
                progress.advance(running[index].key, min(done, running[index].size))

        def end(index: int, value: Any, error: BaseException | None) -> None:
            job = running.pop(index)
            on_done(Done(job.key, value, error))
            if progress is not None:
                progress.finish(job.key, job.size)

        backend.on_report = report
        with interrupts():
            try:
                while True:
                    while limit is None or len(running) < limit:
                        job = next(pending, None)
                        if job is None:
                            break
                        index = next(self._indices)  # unique: a late report never names another job
                        running[index] = job
                        backend.submit(index, job)
                    if not running:
                        return
                    for finished in backend.wait(PROGRESS_INTERVAL):
                        end(*finished)
            except BaseException:
                for index, value, error in backend.cancel(grace):
                    if error is None and index in running:
                        end(index, value, None)
                raise

    def map(self, jobs: Sequence[Job[K]]) -> list[Any]:
        """The values of ``jobs``, in order; the first error raised (the others stopped)."""
        values: dict[K, Any] = {}

        def keep(done: Done[K]) -> None:
            if done.error is not None:
                raise done.error
            values[done.key] = done.value

        self.run(jobs, keep)
        return [values[job.key] for job in jobs]
