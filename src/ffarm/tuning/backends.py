"""Where a study's evaluations run: here, one after another (``local``), or as Ray tasks (``ray``).

Each evaluation is one job of the job runner (:mod:`ffarm.jobs`). Both backends run the same top-level functions (:mod:`ffarm.tuning.objective`) on the same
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
(:mod:`ffarm.jobs`); the SQLite file stays on the driver's machine.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import Any

from ffarm.cluster import check_backend
from ffarm.evaluation.errors import UsageError
from ffarm.jobs import Job, Runner


def run_all(runner: Runner, calls: list[tuple[Callable[..., Any], tuple[Any, ...]]]) -> list[Any]:
    """The results of ``calls`` (``(fn, args)``), in order, run side by side on ``runner``; the first error raised."""
    return runner.map([Job(i, fn, args) for i, (fn, args) in enumerate(calls)])


@contextmanager
def open_backend(name: str, address: str | None = None, jobs: int | None = None) -> Iterator[Runner]:
    """The job runner of backend ``name`` for the ``with`` block: ``local`` runs trials one after another in this
    process; ``ray`` starts a local Ray (no ``address``) or joins a cluster, with ``jobs`` trials in flight
    (default: the cluster's CPUs). ``ConnectionError`` when no cluster answers at ``address``."""
    try:
        check_backend(name, address)
    except ValueError as err:
        raise UsageError(str(err)) from None
    if name == "local":
        if jobs is not None:
            raise UsageError("--jobs applies to --backend ray; the local backend runs trials one after another")
        with Runner("serial") as runner:
            yield runner
        return
    if jobs is not None and jobs < 1:
        raise UsageError(f"--jobs must be at least 1, got {jobs}")
    with Runner("ray", jobs, address) as runner:
        if runner.workers is None:
            runner.workers = runner.cpus()
        yield runner
