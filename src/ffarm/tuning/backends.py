"""Where a study's evaluations run: here, one after another (``local``), or as Ray tasks (``ray``).

Both backends run the same top-level functions (:mod:`ffarm.tuning.objective`) on the same
arguments, so a trial's value does not depend on the backend (tested); only the wall time does.

## Why Optuna ask-and-tell around Ray tasks, not Ray Tune's ``OptunaSearch``

The driver process owns the Optuna study (``DIR/study.db``, SQLite) and asks it for trials;
each trial's evaluation, one batch of episodes per scenario, is a Ray task of one CPU; at most
``slots`` are in flight, and each result is told to the study as soon as its task finishes
(:func:`ray.wait` with ``num_returns=1``). Ray Tune with ``OptunaSearch`` was considered and
not used:

* **One source of truth.** Tune keeps its own experiment state (trial directories, a
  searcher checkpoint with a pickled in-memory Optuna study) beside ours; resuming would then go
  through ``Tuner.restore`` and its rules rather than the SQLite study that the local backend
  resumes from. With ask-and-tell, a killed study resumes the same way on both backends, and
  nothing but ``study.db`` holds the trials.
* **Nothing to gain from Tune's extras.** Our trials report one final number (no intermediate
  results, so no schedulers or early stopping), need no checkpoints and run in seconds;
  Tune's per-trial actors, result logging and trial directories would be overhead.
* **The same sampler settings.** The sampler is made by :mod:`ffarm.tuning.study` in both
  cases (seeded, constraint-aware TPE or CMA-ES), not re-created by Tune's wrapper.

Ray workers import ffarm, so every node of a cluster needs the same ffarm installed
(:mod:`ffarm.cluster`); the SQLite file stays on the driver's machine.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import Any

from ffarm.cluster import RayTasks, check_backend, ray_session
from ffarm.evaluation.errors import UsageError


class LocalBackend:
    """Runs each submitted call when it is waited for, in this process: one slot."""

    slots = 1

    def __init__(self) -> None:
        self._calls: dict[int, tuple[Callable[..., Any], tuple[Any, ...]]] = {}

    def put(self, value: Any) -> Any:
        return value

    def submit(self, fn: Callable[..., Any], *args: Any) -> int:
        handle = len(self._calls)
        self._calls[handle] = (fn, args)
        return handle

    def wait(self) -> tuple[Any, Any]:
        """``(handle, result)`` of the first call submitted and not yet waited for (run now)."""
        handle = next(iter(self._calls))
        fn, args = self._calls.pop(handle)
        return handle, fn(*args)

    def cancel(self) -> None:
        """Drop every call not yet waited for."""
        self._calls.clear()


class RayBackend:
    """Ray tasks of one CPU each; ``slots`` in flight (default: the cluster's CPUs), tracked by
    :class:`ffarm.cluster.RayTasks`."""

    def __init__(self, ray: Any, slots: int | None = None) -> None:
        self.ray = ray
        self.slots = slots if slots is not None else max(1, int(ray.cluster_resources().get("CPU", 1)))
        self._remote: dict[Callable[..., Any], Any] = {}
        self._tasks: RayTasks[Any] = RayTasks(ray)

    def put(self, value: Any) -> Any:
        return self.ray.put(value)

    def submit(self, fn: Callable[..., Any], *args: Any) -> Any:
        if fn not in self._remote:
            # a deterministic failure would fail again
            self._remote[fn] = self.ray.remote(num_cpus=1, max_retries=0)(fn)
        ref = self._remote[fn].remote(*args)
        self._tasks.add(ref, ref)
        return ref

    def wait(self) -> tuple[Any, Any]:
        """``(handle, result)`` of the first task in flight to finish; its error (a ``RayError``) if it failed."""
        (done,) = self._tasks.wait()
        if done.error is not None:
            raise done.error
        return done.key, done.value

    def cancel(self) -> None:
        """Kill every task in flight."""
        self._tasks.cancel()  # no grace: a trial's evaluation keeps nothing when interrupted


def run_all(backend: LocalBackend | RayBackend, calls: list[tuple[Callable[..., Any], tuple[Any, ...]]]) -> list[Any]:
    """The results of ``calls`` (``(fn, args)``), in order, run side by side on ``backend`` (with
    nothing else in flight: its waits and cancel cover every call submitted to it)."""
    handles = [backend.submit(fn, *args) for fn, args in calls]
    results: dict[Any, Any] = {}
    try:
        while len(results) < len(handles):
            handle, result = backend.wait()
            results[handle] = result
    finally:
        backend.cancel()
    return [results[h] for h in handles]


@contextmanager
def open_backend(name: str, address: str | None = None, jobs: int | None = None) -> Iterator[LocalBackend | RayBackend]:
    """The backend ``name`` for the ``with`` block: ``ray`` starts a local Ray (no ``address``) or joins a
    cluster (:func:`ffarm.cluster.ray_session`), with ``jobs`` trials in flight."""
    try:
        check_backend(name, address)
    except ValueError as err:
        raise UsageError(str(err)) from None
    if name == "local":
        if jobs is not None:
            raise UsageError("--jobs applies to --backend ray; the local backend runs trials one after another")
        yield LocalBackend()
        return
    if jobs is not None and jobs < 1:
        raise UsageError(f"--jobs must be at least 1, got {jobs}")
    with ray_session(address) as ray:
        yield RayBackend(ray, jobs)
