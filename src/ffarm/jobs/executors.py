"""Where jobs run: in this process, in spawned worker processes, or as Ray tasks (:mod:`ffarm.jobs` says how and why).

Each executor runs :class:`Job` s by index and returns ``(index, value, error)`` as they end, and
passes the ``(index, done)`` progress reports of the running ones to its ``on_report``.
"""

from __future__ import annotations

import ctypes
import multiprocessing
import multiprocessing.connection
import os
import threading
from collections.abc import Callable, Hashable
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from dataclasses import dataclass
from queue import Empty
from typing import Any, Generic, NamedTuple, TypeVar

from ffarm.jobs.signals import ignore_interrupts

K = TypeVar("K", bound=Hashable)
Report = Callable[[float], None]  # told how much of a job is done (absolute, in the job's unit)


@dataclass(frozen=True)
class Job(Generic[K]):
    """One call ``fn(*args)`` under ``key``; with ``reports``, ``fn(*args, report)`` (:data:`Report`).

    ``fn`` is a top-level function (processes and Ray tasks import it); ``size`` is its share of
    the progress bar; ``cpus`` the CPUs its Ray task takes."""

    key: K
    fn: Callable[..., Any]
    args: tuple[Any, ...] = ()
    size: float = 1.0
    cpus: int = 1
    reports: bool = False


class Done(NamedTuple, Generic[K]):
    """A finished job: its ``key``, and its return ``value`` or the ``error`` it raised (on Ray: the
    ``RayError`` of ``ray.get``: ``RayTaskError`` when the task raised, else it was cancelled or its worker died)."""

    key: K
    value: Any
    error: BaseException | None

    @property
    def cause(self) -> BaseException | None:
        """The exception the job raised (a ``RayTaskError``'s ``cause``), or ``None``."""
        return getattr(self.error, "cause", None) or self.error


Finished = tuple[int, Any, BaseException | None]
OnReport = Callable[[int, float], None]


class Serial:
    """Runs each job when it is waited for, in this process."""

    def __init__(self) -> None:
        self.calls: dict[int, Job[Any]] = {}
        self.on_report: OnReport = lambda index, done: None

    def submit(self, index: int, job: Job[Any]) -> None:
        self.calls[index] = job

    def wait(self, timeout: float) -> list[Finished]:
        index = next(iter(self.calls))
        job = self.calls.pop(index)
        report = [lambda done: self.on_report(index, done)] if job.reports else []
        try:
            return [(index, job.fn(*job.args, *report), None)]
        except Exception as err:  # a job's failure; an interrupt stops the run
            return [(index, None, err)]

    def cancel(self, grace: float) -> list[Finished]:
        self.calls.clear()
        return []


_progress_queue: Any = None  # a worker process's queue to the parent's progress bar
M_MMAP_THRESHOLD = -3  # glibc's malloc.h
MMAP_THRESHOLD = 1024 * 1024  # bytes: a batch's arrays (megabytes) above, LLVM's many smaller blocks below


def return_freed_arrays() -> None:
    """Have glibc's ``malloc`` serve every block of :data:`MMAP_THRESHOLD` bytes or more from its own
    mapping, given back to the system when freed (no-op off glibc).

    glibc starts at 128 KiB, but raises the threshold each time such a block is freed (up to
    32 MiB): a long-lived process then takes its large numpy arrays from the heap, where what is
    freed stays resident among blocks still in use. The worker processes of ``ffarm score`` grew
    batch after batch to about twice what their imports take that way; setting the threshold
    turns its raising off. At 1 MiB rather than 128 KiB, so that the kernels' first compile (LLVM's
    blocks of a few hundred KiB) does not pay a mapping per block.
    """
    try:
        libc = ctypes.CDLL("libc.so.6")
    except OSError:  # not glibc
        return
    mallopt = getattr(libc, "mallopt", None)
    if mallopt is not None:
        mallopt(M_MMAP_THRESHOLD, MMAP_THRESHOLD)


def _init_worker(queue: Any) -> None:
    global _progress_queue
    _progress_queue = queue
    return_freed_arrays()
    ignore_interrupts()  # a Ctrl-C reaches the process group: the parent stops the run, and ends this worker
    parent = multiprocessing.parent_process()
    if parent is not None:
        threading.Thread(target=_exit_with, args=(parent.sentinel,), daemon=True, name="ffarm-parent-watch").start()


def _exit_with(sentinel: int) -> None:
    """End this worker process as soon as its parent is gone (e.g. SIGKILLed: no shutdown reaches the pool).

    ``sentinel`` is the spawned process's end of a pipe from its parent (multiprocessing's
    ``parent_process().sentinel``), readable once the parent has died: no polling, on every OS
    (unlike Linux's ``PR_SET_PDEATHSIG``, which also fires when the *thread* that started the
    worker ends, and needs ctypes). Finished jobs' results are on disk already; the running
    one's, written atomically, are simply absent, so a rerun resumes.
    """
    multiprocessing.connection.wait([sentinel])
    os._exit(1)


def _call_in_worker(index: int, fn: Callable[..., Any], args: tuple[Any, ...], reports: bool) -> Any:
    queue = _progress_queue
    return fn(*args, lambda done: queue.put((index, done))) if reports else fn(*args)


class Processes:
    """Jobs in ``workers`` spawned processes (the pool started at the first job, and again after a :meth:`cancel`)."""

    def __init__(self, workers: int) -> None:
        self.workers = workers
        self.context = multiprocessing.get_context("spawn")
        self.queue = self.context.Queue()
        self.pool: ProcessPoolExecutor | None = None
        self.futures: dict[Future[Any], int] = {}
        self.on_report: OnReport = lambda index, done: None

    def submit(self, index: int, job: Job[Any]) -> None:
        if self.pool is None:
            self.pool = ProcessPoolExecutor(
                max_workers=self.workers, mp_context=self.context, initializer=_init_worker, initargs=(self.queue,)
            )
        self.futures[self.pool.submit(_call_in_worker, index, job.fn, job.args, job.reports)] = index

    def wait(self, timeout: float) -> list[Finished]:
        ended, _ = wait(self.futures, timeout=timeout, return_when=FIRST_COMPLETED)
        self._drain()
        finished: list[Finished] = []
        for future in ended:
            index = self.futures.pop(future)
            error = future.exception()
            finished.append((index, None if error else future.result(), error))
        return finished

    def _drain(self) -> None:
        while True:
            try:
                index, done = self.queue.get_nowait()
            except Empty:
                return
            self.on_report(index, done)

    def cancel(self, grace: float) -> list[Finished]:
        """End the workers now: shutting the pool down would wait for their jobs, forever for a stuck one.
        ``_processes`` is private; Python 3.14's ``terminate_workers()`` does the same."""
        for future in self.futures:
            future.cancel()
        self.futures.clear()
        if self.pool is not None:
            for process in list((getattr(self.pool, "_processes", None) or {}).values()):
                process.terminate()
            self.close()
        return []

    def close(self) -> None:
        if self.pool is not None:
            self.pool.shutdown(wait=True, cancel_futures=True)
            self.pool = None


def _call_in_ray(index: int, fn: Callable[..., Any], reports: bool, queue: Any, *args: Any) -> Any:
    """The body of a job's Ray task; ``args`` as the task's own, so that Ray resolves ObjectRefs among them.

    A report is sent to the queue's actor without waiting for it (``Queue.put_nowait`` would ``ray.get`` its
    reply): a task blocked in ``ray.get`` lends its CPUs to Ray, which starts a pending task on them and does
    not take them back, so every report would let one more task run than there are CPUs. Unwaited calls
    from one task reach the actor in order; the queue is unbounded, so none is refused."""
    if not reports:
        return fn(*args)
    return fn(*args, lambda done: queue.actor.put_nowait.remote((index, done)))


class RayExecutor:
    """Jobs as Ray tasks, on the ``ray`` module of a :func:`ffarm.cluster.ray_session`."""

    def __init__(self, ray: Any) -> None:
        from ray.util.queue import Queue

        self.ray = ray
        self.queue = Queue(actor_options={"num_cpus": 0})
        self.remote = ray.remote(_call_in_ray)
        self.tasks: RayTasks[int] = RayTasks(ray)
        self.on_report: OnReport = lambda index, done: None

    def submit(self, index: int, job: Job[Any]) -> None:
        name = getattr(job.fn, "__name__", "job")  # the worker's process title: ray::NAME
        options = self.remote.options(num_cpus=job.cpus, max_retries=0, name=name)
        self.tasks.add(index, options.remote(index, job.fn, job.reports, self.queue, *job.args))

    def wait(self, timeout: float) -> list[Finished]:
        done = self.tasks.wait(timeout)
        for index, progress in self.queue.get_nowait_batch(self.queue.qsize()):
            self.on_report(index, progress)
        return [(d.key, d.value, d.error) for d in done]

    def cancel(self, grace: float) -> list[Finished]:
        return [(d.key, d.value, d.error) for d in self.tasks.cancel(grace)]

    def close(self) -> None:
        self.queue.shutdown()


class RayTasks(Generic[K]):
    """Ray tasks in flight by key (``ray``: the ``ray`` module of a :func:`ray_session`).

    :meth:`wait` returns each one's result or Ray error as it finishes, and :meth:`cancel` ends the
    rest: ``ray.cancel`` raises ``KeyboardInterrupt`` in a running task (``train`` then saves a
    checkpoint), and after a short ``grace`` ``ray.cancel(force=True)`` kills the workers of those
    still running: an interrupt reaches a task only when it runs Python code and its worker
    handles SIGINT. Ray's own helpers were weighed and not used: ``ray.util.as_completed`` and
    ``map_unordered`` yield bare results (not which task), do not return to the caller on a
    timeout, end at the first failed task and cannot cancel; ``ray.util.ActorPool`` keeps actors
    alive (their tasks cannot be interrupted, only the actor killed) and gives every task the same
    resources, where a sweep's runs ask for ``--threads`` CPUs each. ``ray.wait`` keeps its default
    ``fetch_local=True``: a task counts as finished once its result is on the driver, which gets it next.
    """

    def __init__(self, ray: Any) -> None:
        self.ray = ray
        self._running: dict[Any, K] = {}  # ObjectRef -> key

    def __len__(self) -> int:
        return len(self._running)

    def add(self, key: K, ref: Any) -> None:
        """Track the task of ObjectRef ``ref`` under ``key``."""
        self._running[ref] = key

    def wait(self, timeout: float | None = None) -> list[Done[K]]:
        """The task that finishes first, within ``timeout`` s (``None``: however long it takes);
        ``[]`` when none did, or none is in flight. Ctrl-C interrupts the wait."""
        if not self._running:
            return []
        ready, _ = self.ray.wait(list(self._running), num_returns=1, timeout=timeout)
        return [self._collect(ref) for ref in ready]

    def cancel(self, grace: float = 0.0) -> list[Done[K]]:
        """End every task in flight: with a ``grace`` (s), interrupt them (``ray.cancel``: a
        ``KeyboardInterrupt`` in a running task) and wait for them that long; then kill the workers
        of those still running (``force=True``). Returns the :class:`Done` of the tasks that ended
        within the grace: a value when a task caught the interrupt and returned (e.g. a training
        run that saved its checkpoint). A second Ctrl-C during the grace kills them at once."""
        ended: list[Done[K]] = []
        try:
            if grace > 0 and self._running:
                refs = list(self._running)
                for ref in refs:
                    self.ray.cancel(ref)
                ready, _ = self.ray.wait(refs, num_returns=len(refs), timeout=grace)
                ended = [self._collect(ref) for ref in ready]
        finally:
            for ref in self._running:
                self.ray.cancel(ref, force=True)
            self._running.clear()
        return ended

    def _collect(self, ref: Any) -> Done[K]:
        key = self._running.pop(ref)
        try:
            return Done(key, self.ray.get(ref), None)
        except self.ray.exceptions.RayError as err:
            return Done(key, None, err)
