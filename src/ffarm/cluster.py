"""Ray sessions for the ``--backend ray`` options of ``ffarm score``, ``ffarm tune`` and ``ffarm train``.

Ray (``pip install 'ffarm[ray]'``) is the scale-out engine: the local backend (worker
processes on this machine) is the default and needs no Ray. :func:`ray_session` either starts a
local Ray for the duration of a command (no ``address``) and shuts it down after, or joins a
running cluster (``address="auto"``, or ``"ray://host:port"`` through Ray Client) and leaves it
running. Every node of a cluster needs the same ffarm installed (its workers import it).

A ``host:port`` address is first probed with one TCP connection (:data:`PROBE_TIMEOUT`), so
that a wrong address fails in seconds with :class:`ConnectionError` naming it: ``ray.init``
itself retries an unreachable GCS for minutes and then exits the process.

The jobs that run on it, and how they are stopped: :mod:`ffarm.jobs`.
"""

from __future__ import annotations

import importlib
import socket
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

RAY_EXTRA = "pip install 'ffarm[ray]'"
BACKENDS = ("local", "ray")  # the --backend choices: this machine (no Ray needed), or Ray
PROBE_TIMEOUT = 5.0  # s to open a TCP connection to a cluster's address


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
