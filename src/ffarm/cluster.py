"""Ray sessions for the ``--backend ray`` options of ``ffarm score``, ``ffarm tune`` and ``ffarm train``.

Ray (``pip install 'ffarm[ray]'``) is the scale-out engine: the local backend (worker
processes on this machine) is the default and needs no Ray. :func:`ray_session` either starts a
local Ray for the duration of a command (no ``address``) and shuts it down after, or joins a
running cluster (``address="auto"``, or ``"ray://host:port"`` through Ray Client) and leaves it
running. Every node of a cluster needs the same ffarm installed (its workers import it).

A ``host:port`` address is first probed with one TCP connection (:data:`PROBE_TIMEOUT`), so
that a wrong address fails in seconds with :class:`ConnectionError` naming it: ``ray.init``
itself retries an unreachable GCS for minutes and then exits the process.

## Tasks in flight, and Ctrl-C

:class:`RayTasks` is the one loop of the three: it submits tasks by the caller's key (at most
``limit`` in flight), yields each one's result or Ray error as it finishes, waking every
``timeout`` s so that the caller's progress bar moves, and :meth:`RayTasks.cancel` ends the
rest: ``ray.cancel`` raises ``KeyboardInterrupt`` in a running task (``train`` then saves a
checkpoint), and after a short ``grace`` ``ray.cancel(force=True)`` kills the workers of those
still running: an interrupt reaches a task only when it runs Python code and its worker
handles SIGINT. Ray's own helpers were weighed and not used: ``ray.util.as_completed`` and
``map_unordered`` yield bare results (not which task), do not return to the caller on a
timeout, end at the first failed task and cannot cancel; ``ray.util.ActorPool`` keeps actors
alive (their tasks cannot be interrupted, only the actor killed) and gives every task the same
resources, where a sweep's runs ask for ``--threads`` CPUs each. ``ray.wait`` keeps its default
``fetch_local=True``: a task counts as finished once its result is on the driver, which gets
it next; the tasks' progress reports go through a ``ray.util.queue.Queue`` of the caller's.

A process started ignoring SIGINT (a job put in the background by a non-interactive shell,
``ffarm ... &``) keeps ignoring it, as Python itself does (the shell's way of keeping Ctrl-C
in the terminal away from background jobs); such a run stops on SIGTERM.
"""

from __future__ import annotations

import enum
import importlib
import socket
from collections.abc import Callable, Iterable, Iterator
from contextlib import contextmanager
from typing import Any, Generic, NamedTuple, TypeVar

RAY_EXTRA = "pip install 'ffarm[ray]'"
BACKENDS = ("local", "ray")  # the --backend choices: this machine (no Ray needed), or Ray
PROBE_TIMEOUT = 5.0  # s to open a TCP connection to a cluster's address

K = TypeVar("K")


class _End(enum.Enum):
    """The end of the keys in :meth:`RayTasks.as_completed`; an enum member, so that ``is not`` narrows the type."""

    END = enum.auto()


def require_ray() -> Any:
    """The ``ray`` module, or ``ImportError`` saying how to install it."""
    try:
        return importlib.import_module("ray")
    except ImportError as err:
        raise ImportError(
            f"the ray backend needs Ray ({type(err).__name__}: {err}); install it with {RAY_EXTRA}"
        ) from None


def check_address(address: str | None) -> str | None:
    """``address`` if it is ``None``, ``"auto"``, ``"local"``, ``host:port`` or ``ray://host:port``, else ``ValueError``."""
    if address is None or address in ("auto", "local"):
        return address
    host, sep, port = address.removeprefix("ray://").rpartition(":")
    if not (sep and host and port.isdigit()):
        raise ValueError(f"--address must be auto, host:port or ray://host:port, got {address!r}")
    return address


def check_backend(backend: str, address: str | None) -> None:
    """``ValueError`` for a ``--backend`` not in :data:`BACKENDS`, an ``address`` without the ray
    backend, or a malformed address (:func:`check_address`)."""
    if backend not in BACKENDS:
        raise ValueError(f"--backend must be one of {', '.join(BACKENDS)}, got {backend!r}")
    if backend != "ray" and address is not None:
        raise ValueError("--address needs --backend ray")
    check_address(address)


def _probe(address: str) -> None:
    """``ConnectionError`` naming ``address`` (``host:port`` or ``ray://host:port``) when nothing listens there."""
    host, _, port = address.removeprefix("ray://").rpartition(":")
    try:
        socket.create_connection((host.strip("[]"), int(port)), timeout=PROBE_TIMEOUT).close()
    except OSError as err:
        raise ConnectionError(f"--address {address}: no Ray cluster answers there ({err})") from None


@contextmanager
def ray_session(address: str | None = None, num_cpus: int | None = None) -> Iterator[Any]:
    """A running Ray for the ``with`` block; yields the ``ray`` module.

    ``address=None`` starts a local Ray with ``num_cpus`` CPUs (default: all) and shuts it down
    at the end, also on an error or Ctrl-C; an address joins that cluster (``num_cpus`` must be
    ``None``: a cluster's resources are its own) and only disconnects. A Ray already
    initialised in this process (e.g. by a test) is used as it is and left running. Raises
    ``ImportError`` without Ray (:func:`require_ray`), ``ValueError`` for a malformed address
    and ``ConnectionError`` when no cluster answers at it.
    """
    ray = require_ray()
    address = check_address(address)
    if address not in (None, "auto", "local"):
        _probe(address)  # also when a Ray runs already: an address given must answer
    if ray.is_initialized():
        yield ray
        return
    if address is not None and num_cpus is not None:
        raise ValueError("num_cpus applies to a local Ray only, not with an address")
    try:
        try:
            ray.init(
                address=address,
                num_cpus=num_cpus,
                include_dashboard=False,
                log_to_driver=False,
                configure_logging=False,
            )
        except SystemExit as err:  # what ray.init does when the GCS at a listening address never answers
            raise ConnectionError(f"--address {address}: Ray could not connect (exit status {err.code})") from None
        except (ray.exceptions.RayError, RuntimeError, OSError) as err:  # e.g. a foreign or dying Ray at auto
            where = "a local Ray could not start" if address is None else f"--address {address}: Ray could not connect"
            raise ConnectionError(f"{where} ({type(err).__name__}: {err})") from None
        yield ray
    finally:  # also after a Ctrl-C within ray.init, which may have started processes already
        ray.shutdown()


class Done(NamedTuple, Generic[K]):
    """A finished Ray task: the caller's ``key``, and its return ``value`` or the Ray ``error``
    that ``ray.get`` raised (the task raised: ``RayTaskError``; it was cancelled or its worker died)."""

    key: K
    value: Any
    error: Exception | None


class RayTasks(Generic[K]):
    """Ray tasks in flight by key, at most ``limit`` (``None``: no limit; Ray queues the tasks for
    which the cluster has no free resources). ``ray``: the ``ray`` module (:func:`ray_session`)."""

    def __init__(self, ray: Any, limit: int | None = None) -> None:
        if limit is not None and limit < 1:
            raise ValueError(f"limit must be None or at least 1, got {limit!r}")
        self.ray, self.limit = ray, limit
        self._running: dict[Any, K] = {}  # ObjectRef -> key

    def __len__(self) -> int:
        return len(self._running)

    def add(self, key: K, ref: Any) -> None:
        """Track the task of ObjectRef ``ref`` under ``key`` (the caller keeps to ``limit``)."""
        self._running[ref] = key

    def wait(self, timeout: float | None = None) -> list[Done[K]]:
        """The task that finishes first, within ``timeout`` s (``None``: however long it takes);
        ``[]`` when none did, or none is in flight. Ctrl-C interrupts the wait."""
        if not self._running:
            return []
        ready, _ = self.ray.wait(list(self._running), num_returns=1, timeout=timeout)
        return [self._collect(ref) for ref in ready]

    def as_completed(
        self,
        keys: Iterable[K],
        submit: Callable[[K], Any],
        timeout: float | None = None,
        tick: Callable[[], None] = lambda: None,
    ) -> Iterator[Done[K]]:
        """Submit ``submit(key)`` (an ObjectRef) for each of ``keys`` in order, at most ``limit`` in
        flight, and yield each task's :class:`Done` as it finishes (in finishing order); ``tick()``
        after every wait, so at least every ``timeout`` s. A task's error does not stop the others.
        On an exception (or Ctrl-C) the tasks stay in flight for the caller's :meth:`cancel`."""
        pending = iter(keys)
        while True:
            while (self.limit is None or len(self._running) < self.limit) and (
                key := next(pending, _End.END)
            ) is not _End.END:
                self.add(key, submit(key))
            if not self._running:
                return
            done = self.wait(timeout)
            tick()
            yield from done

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
