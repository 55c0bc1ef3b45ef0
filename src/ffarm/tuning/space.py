"""A ``[search]`` table as Optuna distributions, checked before any episode runs: a baseline's gains, or RL hyperparameters.

A baseline config (``baselines/<name>.toml``, :mod:`ffarm.control.registry`) may declare the
ranges ``ffarm tune`` searches, one inline table per numeric parameter::

    [search]
    k1 = { low = 0.1, high = 10.0, log = true }   # log-uniform on [0.1, 10]
    kd = { low = 1.0, high = 40.0 }               # uniform (log = false is the default)

Each range becomes an ``optuna.distributions.FloatDistribution(low, high, log=log)``.
:func:`search_space` refuses, with a message naming the config and the parameter: a key that
is not a parameter of the controller, a parameter that is not a real number (``neural``,
``schedule``: structural options, which define other baselines), a table with other keys than
``low``, ``high``, ``log``, bounds that are not finite numbers or with ``low >= high``, a log
range with ``low <= 0``, a bound the controller refuses (e.g. a gain Theorem 1 needs positive,
through the parameter dataclass's own check), and a range that leaves out the config's own
value (the study's first trial is the untuned config, so it must lie in the space).

A hyperparameter table of ``baselines/hyperparams.toml`` (``[residual.ppo]``,
:mod:`ffarm.learning.hyperparams`) may have a ``search`` sub-table for ``ffarm tune rl:<algo>``
(:func:`rl_search_space`), with the same ranges, plus ``{ choices = [...] }`` (an
``optuna.distributions.CategoricalDistribution`` of numbers, strings or booleans); a range on
an integer hyperparameter (``n_epochs = 10``) is an ``IntDistribution`` and needs integer
bounds. Beside the checks above, it refuses a key the table does not set (trial 0 runs the
table as it stands, so a searched hyperparameter must have a value there), ``n_timesteps``
(the study's budget, ``--timesteps``), a sub-table or list, empty or repeated choices, and a
bound or choice ``ffarm train`` refuses (through :func:`ffarm.learning.hyperparams.make_plan`,
the caller's ``accept``).
"""

from __future__ import annotations

import dataclasses
import functools
import math
from collections.abc import Callable, Mapping
from typing import Any

from optuna.distributions import (
    BaseDistribution,
    CategoricalDistribution,
    FloatDistribution,
    IntDistribution,
    distribution_to_json,
)

from ffarm.checks import known_keys
from ffarm.control import BaselineConfig
from ffarm.files import Json

RANGE_KEYS = ("low", "high", "log")
CHOICES = "choices"
BUDGET_KEYS = ("n_timesteps",)  # an RL study's budget (--timesteps), never searched


class SearchSpaceError(ValueError):
    """A ``[search]`` table that cannot be searched (the message names the config and the parameter)."""


def _real(value: Any) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool)


def _check_accepted(config: BaselineConfig, name: str, value: float, where: str) -> None:
    """Build the parameter dataclass holding ``name`` with ``value`` (the config's other values), so
    that its own check (e.g. "must be positive") speaks now rather than in a trial."""
    merged = config.parameters()
    for cls in config.kind.parameters:
        fields = {f.name for f in dataclasses.fields(cls)}
        if name in fields:
            try:
                cls(**{key: merged[key] for key in fields if key in merged} | {name: value})
            except (TypeError, ValueError) as err:
                raise SearchSpaceError(f"{where}: {value!r} is not accepted by the controller: {err}") from None


def parse_range(config: BaselineConfig, name: str, table: Any) -> FloatDistribution:
    """One ``[search]`` entry of ``config`` as a distribution (module docstring for the checks)."""
    where = f"baseline config {config.path or config.name}: {config.search_table} {name}"
    default = config.parameters()[name]
    if not _real(default):
        raise SearchSpaceError(
            f"{where}: only real-valued parameters can be searched; {name} is "
            f"{type(default).__name__} {default!r} (a structural option)"
        )
    accept = lambda value: _check_accepted(config, name, value, where)  # noqa: E731
    return parse_table(where, table, float(default), accept, choices=False)  # type: ignore[return-value]


def parse_table(
    where: str, table: Any, default: Any, accept: Callable[[Any], None], *, choices: bool
) -> BaseDistribution:
    """A range table (``choices``: or a ``{ choices = [...] }`` table) holding ``default``, each bound
    or choice passed to ``accept`` (which raises :class:`SearchSpaceError`); an integer ``default``
    gives an integer range (module docstring)."""
    form = "{ low = ..., high = ..., log = true|false }" + (" or { choices = [...] }" if choices else "")
    if not isinstance(table, dict):
        raise SearchSpaceError(f"{where} must be a table {form}, got {table!r}")
    if choices and CHOICES in table:
        return _choices(where, table, default, accept)
    try:
        known_keys(where, table, RANGE_KEYS + ((CHOICES,) if choices else ()))
    except ValueError as err:
        raise SearchSpaceError(str(err)) from None
    missing = [key for key in ("low", "high") if key not in table]
    if missing:
        raise SearchSpaceError(f"{where}: needs {' and '.join(missing)}")
    if not _real(default):
        raise SearchSpaceError(
            f"{where}: a range needs a number; the value is {type(default).__name__} {default!r} "
            "(give { choices = [...] })"
        )
    low, high, log = table["low"], table["high"], table.get("log", False)
    for key, value in (("low", low), ("high", high)):
        if not (_real(value) and math.isfinite(value)):
            raise SearchSpaceError(f"{where}: {key} must be a finite number, got {value!r}")
    integer = isinstance(default, int)
    if integer and not (isinstance(low, int) and isinstance(high, int)):
        raise SearchSpaceError(
            f"{where}: the value {default!r} is an integer, so low and high must be integers, "
            f"got low = {low!r}, high = {high!r}"
        )
    if not isinstance(log, bool):
        raise SearchSpaceError(f"{where}: log must be true or false, got {log!r}")
    if not low < high:
        raise SearchSpaceError(f"{where}: low must be below high, got low = {low!r}, high = {high!r}")
    if log and low <= 0:
        raise SearchSpaceError(f"{where}: a log range needs low > 0, got low = {low!r}")
    for value in (low, high):
        accept(value if integer else float(value))
    if not low <= default <= high:
        raise SearchSpaceError(
            f"{where}: the range [{low!r}, {high!r}] leaves out the config's own value "
            f"{default!r}, which the study evaluates first"
        )
    return IntDistribution(low, high, log=log) if integer else FloatDistribution(float(low), float(high), log=log)


def _choices(where: str, table: Json, default: Any, accept: Callable[[Any], None]) -> CategoricalDistribution:
    try:
        known_keys(where, table, (CHOICES,))
    except ValueError as err:
        raise SearchSpaceError(f"{err} (a choices table has nothing else)") from None
    values = table[CHOICES]
    if not isinstance(values, list) or not values:
        raise SearchSpaceError(f"{where}: choices must be a non-empty list, got {values!r}")
    for value in values:
        if not isinstance(value, (bool, int, float, str)) or (isinstance(value, float) and not math.isfinite(value)):
            raise SearchSpaceError(f"{where}: a choice must be a finite number, a string or a boolean, got {value!r}")
    if len({(type(v), v) for v in values}) < len(values):
        raise SearchSpaceError(f"{where}: choices repeat a value: {values!r}")
    if not any(v == default and isinstance(v, bool) == isinstance(default, bool) for v in values):
        raise SearchSpaceError(
            f"{where}: the choices {values!r} leave out the config's own value {default!r}, "
            "which the study evaluates first"
        )
    for value in values:
        accept(value)
    return CategoricalDistribution(values)


def search_space(config: BaselineConfig) -> dict[str, FloatDistribution]:
    """The distributions of ``config.search``, in the table's order; :class:`SearchSpaceError` if it is empty or bad."""
    if not config.search:
        raise SearchSpaceError(
            f"baseline {config.name!r} has no {config.search_table} table: nothing to tune "
            f"(add one to {config.path or 'its config'}, see ffarm.tuning.space)"
        )
    known = config.kind.names()
    unknown = sorted(set(config.search) - known)
    if unknown:  # load_baseline_config checks this too; a config built in code may not have been loaded
        raise SearchSpaceError(
            f"baseline {config.name!r} ({config.controller}): {config.search_table} has no parameter(s) {unknown}; "
            f"allowed: {', '.join(sorted(known))}"
        )
    return {name: parse_range(config, name, table) for name, table in config.search.items()}


def space_json(space: Mapping[str, BaseDistribution]) -> dict[str, str]:
    """The space as JSON strings (Optuna's own encoding): what a resumed study compares."""
    return {name: distribution_to_json(distribution) for name, distribution in space.items()}


def rl_search_space(
    where: str, table: Mapping[str, Any], search: Mapping[str, Any], accept: Callable[[str, Any], None]
) -> dict[str, BaseDistribution]:
    """The distributions of the ``search`` sub-table ``search`` of the hyperparameter table ``table``
    (named ``where``, e.g. ``baselines/hyperparams.toml: [residual.ppo.search]``), in its order;
    ``accept(name, value)`` raises :class:`SearchSpaceError` for a value ``ffarm train`` refuses."""
    if not search:
        raise SearchSpaceError(
            f"{where}: no such table, or it is empty: nothing to tune (see ffarm.tuning.space for its ranges)"
        )
    space: dict[str, BaseDistribution] = {}
    for name, entry in search.items():
        at = f"{where} {name}"
        if name in BUDGET_KEYS:
            raise SearchSpaceError(f"{at}: {name} is the study's budget (--timesteps), the same for every trial")
        if name not in table:
            settable = ", ".join(k for k, v in table.items() if not isinstance(v, (dict, list)))
            raise SearchSpaceError(
                f"{at}: no hyperparameter {name!r} in the table (trial 0 runs the table's own "
                f"values, so a searched hyperparameter must be set there); it sets {settable}"
            )
        default = table[name]
        if isinstance(default, (dict, list)):
            raise SearchSpaceError(f"{at}: only a number, string or boolean can be searched; {name} is {default!r}")
        space[name] = parse_table(at, entry, default, functools.partial(accept, name), choices=True)
    return space
