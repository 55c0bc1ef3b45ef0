"""Run control of a scoring run: the per-episode wall-clock limit, signals, and policy code that exits.

* **Episode time limit.** :func:`time_limit` raises :class:`EpisodeTimeout` in the episode's
  process once it has run ``seconds`` of wall time (``SIGALRM``, so also inside a ``predict``
  that never returns, as long as it runs Python code). The episode loops end the episode as a
  failure whose reason is :data:`TIMED_OUT` and the limit; the run goes on. The rows of a batch
  run together, so each has run the batch's wall time: the batch has the limit. Without
  ``SIGALRM`` (Windows) or outside a process's main thread there is no limit.
* **Policy code that exits.** ``SystemExit`` or ``KeyboardInterrupt`` raised by a policy (not
  by a Ctrl-C: :func:`ffarm.jobs.interrupts` tells them apart; outside it every ``KeyboardInterrupt`` is
  taken for a Ctrl-C) fails the episode with :func:`exit_reason` (:func:`policy_error`).
* **Signals.** :func:`ffarm.jobs.interrupts` makes SIGINT raise ``KeyboardInterrupt`` and SIGTERM
  :class:`Terminated` (one, so that ``ffarm score`` exits 130 or 143 with one line); worker
  processes ignore SIGINT (:func:`ffarm.jobs.ignore_interrupts`): the parent ends them. All three are the
  job runner's (:mod:`ffarm.jobs`, the one interrupt rule of score, tune and train).
"""

from __future__ import annotations

import signal
import threading
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import Any

import numpy as np

from ffarm.jobs import GUARDED, SIGNALLED

PROGRESS_PERIODS = 100  # control periods between two progress reports of an episode or a batch

CANNOT_RUN = (
    "cannot run"  # the start of the termination reason of a policy that cannot act on the scenario's observation
)
TIMED_OUT = "timed out"  # the start of the termination reason of an episode over its wall-clock limit
POLICY_EXIT = (
    "policy raised"  # the start of the termination reason of a policy that raised SystemExit or KeyboardInterrupt
)
DEFAULT_EPISODE_TIMEOUT = 600.0  # s of wall time per episode (per batch of episodes run together)


class EpisodeTimeout(BaseException):
    """An episode (or batch) ran past its wall-clock limit; a ``BaseException``, so that a policy's
    ``except Exception`` does not swallow it. The message is the termination reason."""


def _main_thread() -> bool:
    return threading.current_thread() is threading.main_thread()


@contextmanager
def time_limit(seconds: float | None) -> Iterator[None]:
    """Raise :class:`EpisodeTimeout` in the ``with`` block after ``seconds`` of wall time (``None``: no limit)."""
    if seconds is None or not hasattr(signal, "setitimer") or not _main_thread():
        yield
        return

    def expire(signum: int, frame: Any) -> None:
        raise EpisodeTimeout(f"{TIMED_OUT}: over the --episode-timeout of {seconds:g} s of wall time")

    previous = signal.signal(signal.SIGALRM, expire)
    signal.setitimer(signal.ITIMER_REAL, seconds)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, previous)


def policy_exit(err: BaseException) -> bool:
    """Whether ``err`` is a ``SystemExit`` or a ``KeyboardInterrupt`` that policy code raised (not a signal's)."""
    return isinstance(err, SystemExit) or (
        isinstance(err, KeyboardInterrupt) and GUARDED.is_set() and not SIGNALLED.is_set()
    )


def policy_error(err: BaseException) -> bool:
    """Whether ``err``, raised while a policy was built or ran, is the policy's failure: any ``Exception``,
    or :func:`policy_exit`; not a Ctrl-C, a SIGTERM or the episode's time limit."""
    return isinstance(err, Exception) or policy_exit(err)


def exit_reason(err: BaseException) -> str:
    """The termination reason of an episode whose policy raised ``err`` (:func:`policy_exit`)."""
    return f"{POLICY_EXIT} {type(err).__name__}({', '.join(map(repr, err.args))})"


def cut_reason(err: BaseException) -> str | None:
    """Why an episode (or a batch's running rows) stops at ``err``: its time limit (:class:`EpisodeTimeout`) or a
    policy's exit (:func:`policy_exit`, :func:`exit_reason`); ``None`` for a Ctrl-C or SIGTERM, which stops the run
    (the caller re-raises)."""
    if isinstance(err, EpisodeTimeout):
        return str(err)
    return exit_reason(err) if policy_exit(err) else None


class CannotRun:
    """The batched form of a policy that cannot act on the environment (its ``build`` raised
    :class:`~ffarm.control.policy.MissingObservation`): the batched loops (:mod:`ffarm.evaluation.batched`, the
    spatial one) end every row unstepped, a failure with ``reason`` (:data:`CANNOT_RUN` and the error), in one
    reset of the batch: what :func:`~ffarm.evaluation.rollout.rollout` records for each episode alone."""

    batched = True

    def __init__(self, reason: str) -> None:
        self.reason = reason

    def predict(
        self, observation: Any, state: Any = None, episode_start: Any = None, deterministic: bool = True
    ) -> Any:
        raise TypeError(f"this policy cannot act here ({self.reason}); rollout_batch runs no step of it")


class BatchProgress:
    """A batch's progress told to ``progress`` (``None``: nothing told) in episodes, ``rows`` in total: every
    :data:`PROGRESS_PERIODS` periods the rows' periods run since the last report, a finished row counting whole
    (:meth:`update`), and at the end whatever is left (:meth:`finish`); the batched loops' one rule."""

    def __init__(self, progress: Callable[[float], None] | None, rows: int, horizon: int) -> None:
        self.progress, self.rows, self.horizon, self.credited = progress, rows, horizon, 0.0

    def update(self, k: int, running: np.ndarray, steps: np.ndarray) -> None:
        """After period ``k`` (1-based), ``running`` the rows still running and ``steps`` each row's periods run."""
        if self.progress is not None and k % PROGRESS_PERIODS == 0:
            done = float(np.sum(np.where(running, steps, self.horizon))) / self.horizon
            self.progress(done - self.credited)
            self.credited = done

    def finish(self) -> None:
        if self.progress is not None and self.credited < self.rows:
            self.progress(self.rows - self.credited)
