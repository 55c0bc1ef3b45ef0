"""The errors of a scoring run, one per exit status of ``ffarm score``, and the duplicate check."""

from __future__ import annotations

from collections.abc import Iterable


class UsageError(Exception):
    """A bad argument: unknown policy or scenario, bad seeds, missing model file (exit status 2)."""


class EvaluationError(Exception):
    """An episode raised (exit status 1)."""


def check_unique(what: str, labels: Iterable[str]) -> None:
    """Raise :class:`UsageError` for the first label given more than once."""
    seen: set[str] = set()
    for label in labels:
        if label in seen:
            raise UsageError(f"{what} {label!r} given more than once")
        seen.add(label)
