"""``ffarm score --backend ray``: the batches of a scoring run as Ray tasks, written by the driver.

:func:`run_on_ray` runs the same batches as the local worker pool
(:func:`ffarm.scoring.pipeline.batches`), each as one Ray task of one CPU that *computes*
its episodes (:func:`ffarm.scoring.store.compute_batch`) and returns them; the driver
writes each episode's files (:func:`ffarm.scoring.store.write_episode`, atomically) as
its task finishes. So a worker on another node never needs the driver's disk, and the numbers
are those of the local backend (the same code on the same batches). A task run one episode at
a time that fails returns the episodes it finished before the failure with the error, which
the driver writes before raising it, as the local backend keeps them.

Progress: every task reports ``(batch number, episodes)`` to a :class:`ray.util.queue.Queue`
(an actor) every :data:`~ffarm.evaluation.rollout.PROGRESS_PERIODS` control periods; the
driver drains it into the same progress bar as the local pool. An exception or Ctrl-C in the
driver kills the tasks not finished (:meth:`ffarm.cluster.RayTasks.cancel`, no grace: a
batch returns nothing until it ends); the finished batches are on disk, and a rerun resumes
them (:mod:`ffarm.scoring.store`). ``max_in_flight`` (``--workers``) caps the batches
submitted at once (default: all, and Ray runs as many as the cluster has CPUs).

A task first checks that its node runs the driver's ffarm source
(:func:`~ffarm.scoring.store.code_fingerprint`): a node with another ffarm would write
numbers under the wrong hash. Policy files (``.zip``, ``policy.toml`` folders, modules) are
read by the workers at the driver's paths: on a cluster, they must be installed or on a
shared filesystem there (the shipped baselines always are).
"""

from __future__ import annotations

import socket
from collections.abc import Sequence
from contextlib import ExitStack
from typing import Any, Protocol

from ffarm.cluster import RayTasks, ray_session
from ffarm.evaluation.errors import EvaluationError, UsageError
from ffarm.scoring.records import StoredEpisode
from ffarm.scoring.store import EpisodeTask, Finished, code_fingerprint, compute_batch, write_episode

PROGRESS_INTERVAL = 0.2  # s between two looks at the tasks' progress reports


class Bar(Protocol):
    """The progress bar of :mod:`ffarm.scoring.pipeline`, in episodes."""

    def advance(self, number: int, episodes: float) -> None: ...  # batch ``number`` ran this many more episodes

    def finish(self, number: int, size: int) -> None: ...  # batch ``number`` (``size`` episodes) is written


def compute_remote(
    number: int, tasks: Sequence[EpisodeTask], queue: Any
) -> tuple[list[Finished], EvaluationError | None]:
    """The body of one Ray task: batch ``number``'s finished episodes, and the error that stopped it (or ``None``)."""
    if code_fingerprint() != tasks[0].code:
        return [], EvaluationError(
            f"node {socket.gethostname()} runs another ffarm source than the driver; "
            "install the same ffarm on every node of the cluster"
        )
    finished: list[Finished] = []
    try:
        for item in compute_batch(tasks, lambda episodes: queue.put_nowait((number, episodes))):
            finished.append(item)
    except EvaluationError as err:
        return finished, err
    return finished, None


def run_on_ray(
    tasks: Sequence[EpisodeTask],
    jobs: list[list[int]],
    records: dict[int, StoredEpisode],
    bar: Bar,
    address: str | None = None,
    max_in_flight: int | None = None,
) -> None:
    """Run the batches ``jobs`` (indices into ``tasks``) on Ray, joining the cluster at ``address``
    (:func:`ffarm.cluster.ray_session`; ``None`` starts a local Ray for the run), writing each
    episode as its task finishes and adding its record to ``records``.

    Raises :class:`UsageError` when no cluster answers at ``address``, :class:`EvaluationError`
    when an episode raises or a task dies.
    """
    with ExitStack() as stack:
        try:
            ray = stack.enter_context(ray_session(address))
        except ConnectionError as err:
            raise UsageError(str(err)) from None
        _run(ray, tasks, jobs, records, bar, max_in_flight)


def _run(
    ray: Any,
    tasks: Sequence[EpisodeTask],
    jobs: list[list[int]],
    records: dict[int, StoredEpisode],
    bar: Bar,
    max_in_flight: int | None,
) -> None:
    from ray.util.queue import Queue

    queue = Queue(actor_options={"num_cpus": 0})
    remote = ray.remote(num_cpus=1)(compute_remote)
    running: RayTasks[int] = RayTasks(ray, max_in_flight)

    def submit(number: int) -> Any:
        return remote.remote(number, [tasks[i] for i in jobs[number]], queue)

    def drain() -> None:
        for number, episodes in queue.get_nowait_batch(queue.qsize()):
            bar.advance(number, episodes)

    try:  # the batches in order: longest first, as sorted by the caller
        for number, result, died in running.as_completed(range(len(jobs)), submit, PROGRESS_INTERVAL, drain):
            if died is not None:
                raise EvaluationError(
                    f"a Ray task died ({type(died).__name__}: {died}); is the same ffarm installed on every node?"
                ) from None
            finished, error = result
            records.update((jobs[number][k], write_episode(*item)) for k, item in enumerate(finished))
            if error is not None:
                raise error
            bar.finish(number, len(jobs[number]))
    except BaseException:
        running.cancel()  # no grace: a batch's episodes come back only with its result
        raise
    finally:
        queue.shutdown()
