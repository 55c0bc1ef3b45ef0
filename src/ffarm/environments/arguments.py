"""The environment's arguments, as a table: one row per argument, made from its one definition.

The configuration's arguments are the fields of :class:`~ffarm.environments.config.EnvConfig` (type,
default, and ``unit`` and ``meaning`` in ``field.metadata``); the shell's own two (``render_mode``,
``observation_format``: how it renders and returns, not what it simulates) are :data:`SHELL_ARGUMENTS`.
:func:`env_arguments` lists them in the order of :class:`~ffarm.environments.arm.FreeFloatingArmEnv`'s
signature and checks that signature against them (names, defaults and types), so neither can drift;
:func:`markdown_table` is the Arguments table of the environment's docstring and of
``docs/environment.md`` (``scripts/env_docs.py`` writes both; ``tests/test_env.py`` checks them).
"""

from __future__ import annotations

import dataclasses
import inspect
import json
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

from ffarm.environments.arm import FreeFloatingArmEnv
from ffarm.environments.config import EnvConfig


@dataclass(frozen=True)
class Argument:
    """One argument of the environment: ``name``, ``type`` (its annotation), ``default``, ``unit``
    (``"-"``: none) and a one-line ``meaning``."""

    name: str
    type: str
    default: Any
    unit: str
    meaning: str


SHELL_ARGUMENTS = (
    Argument(
        "render_mode",
        "str | None",
        None,
        "-",
        '"rgb_array" (numpy frames) or "human" (a window; needs the render extra)',
    ),
    Argument(
        "observation_format",
        "str",
        "dict",
        "-",
        '"dict" (the Observation Space\'s Dict) or "flat" (FlatObservation\'s float32 Box of 25 numbers, 14 with '
        "positions)",
    ),
)


def config_arguments() -> tuple[Argument, ...]:
    """The arguments :class:`EnvConfig` holds, from its fields."""
    return tuple(
        Argument(f.name, str(f.type), f.default, f.metadata["unit"], f.metadata["meaning"])
        for f in dataclasses.fields(EnvConfig)
        if f.init
    )


def env_arguments(function: Callable[..., Any] | None = None) -> tuple[Argument, ...]:
    """The arguments of ``function`` (by default ``FreeFloatingArmEnv.__init__``) in its order, each its
    :data:`SHELL_ARGUMENTS` or :class:`EnvConfig` definition; ``ValueError`` naming what differs if the
    signature does not take exactly these, with the same defaults and types."""
    function = FreeFloatingArmEnv.__init__ if function is None else function
    known = {a.name: a for a in (*SHELL_ARGUMENTS, *config_arguments())}
    params = [p for p in inspect.signature(function).parameters.values() if p.name != "self"]
    names = [p.name for p in params]
    if sorted(names) != sorted(known):
        raise ValueError(
            f"the signature of {function.__qualname__} must take the environment's arguments: it lacks "
            f"{sorted(set(known) - set(names))} and has {sorted(set(names) - set(known))} besides"
        )
    for p in params:
        argument = known[p.name]
        if p.default != argument.default or str(p.annotation) != argument.type:
            raise ValueError(
                f"{function.__qualname__}({p.name}: {p.annotation} = {p.default!r}) differs from its definition "
                f"({argument.type} = {argument.default!r}: EnvConfig's field or SHELL_ARGUMENTS)"
            )
    return tuple(known[name] for name in names)


def markdown_table(arguments: Sequence[Argument]) -> str:
    """The Markdown table of ``arguments``: name, type, default, unit and meaning."""
    rows = ["| Argument | Type | Default | Unit | Meaning |", "|----------|------|---------|------|---------|"]
    for a in arguments:
        default = json.dumps(a.default) if isinstance(a.default, str) else repr(a.default)
        rows.append(f"| {a.name} | {a.type.replace(' | ', ' or ')} | {default} | {a.unit} | {a.meaning} |")
    return "\n".join(rows)


__all__ = ["SHELL_ARGUMENTS", "Argument", "config_arguments", "env_arguments", "markdown_table"]
