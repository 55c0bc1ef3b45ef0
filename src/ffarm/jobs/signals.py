"""Signals while jobs run: SIGINT raises ``KeyboardInterrupt``, SIGTERM :class:`Terminated` (:func:`interrupts`);
worker processes leave SIGINT to their parent (:func:`ignore_interrupts`). The rule: :mod:`ffarm.jobs`."""

from __future__ import annotations

import signal
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any


class Terminated(KeyboardInterrupt):
    """SIGTERM, raised as an interrupt (:func:`interrupts`)."""


SIGNALLED = threading.Event()  # set by a real SIGINT or SIGTERM
GUARDED = threading.Event()  # set while signals are told from a job's own KeyboardInterrupt


def _main_thread() -> bool:
    return threading.current_thread() is threading.main_thread()


@contextmanager
def interrupts() -> Iterator[None]:
    """For the ``with`` block (in the main thread): SIGINT raises ``KeyboardInterrupt`` and SIGTERM
    :class:`Terminated`, both marked (:data:`SIGNALLED`), so that a policy's own is told from them."""
    if not _main_thread() or GUARDED.is_set():  # no signals here, or an outer block handles them
        yield
        return

    def on_signal(signum: int, frame: Any) -> None:
        SIGNALLED.set()
        raise Terminated() if signum == signal.SIGTERM else KeyboardInterrupt()

    SIGNALLED.clear()
    GUARDED.set()
    previous = {}
    for signum in (signal.SIGINT, signal.SIGTERM):
        if signal.getsignal(signum) is not signal.SIG_IGN:  # a background job's ignored SIGINT stays ignored
            previous[signum] = signal.signal(signum, on_signal)
    try:
        yield
    finally:
        GUARDED.clear()
        for signum, handler in previous.items():
            signal.signal(signum, handler)


def ignore_interrupts() -> None:
    """In a worker process: SIGINT (a Ctrl-C reaches the whole process group) is the parent's to handle."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    GUARDED.set()  # so a KeyboardInterrupt here is the job's own
