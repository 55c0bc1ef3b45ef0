"""The typed records of a scoring run: an episode, a (policy, scenario) cell, a policy's row over scenarios.

An episode file (:mod:`ffarm.scoring.store`) is read into a :class:`StoredEpisode` once, where it
is read (:meth:`ffarm.scoring.store.EpisodeTask.stored`), and ``results.json`` into typed records
once (:meth:`ffarm.scoring.report.ScoreResult.from_json`); the ranking, the tables, the plots, the
tuning objective and the seed report then use attributes, so that a misspelt field is an error
of the type checker, not a ``KeyError`` three modules away.

Frozen dataclasses of the standard library, not msgspec Structs or pydantic models: records of
a dozen fields need no dependency. They go to JSON through :func:`dataclasses.asdict` (the
field order is the key order of the files, as earlier releases wrote them) and come back
through an explicit ``from_json`` that checks every field and raises :class:`RecordError`
naming the file and the field; the store then recomputes the episode (its "unreadable" path).
A metric's value stays a mapping from the names of :data:`ffarm.evaluation.metrics.METRIC_KEYS`
to numbers: the metrics are data (the files list them), not a schema of their own.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import asdict, dataclass, fields
from typing import Any

from ffarm.evaluation import metrics
from ffarm.evaluation.rollout import CANNOT_RUN
from ffarm.files import Json, Kwargs

MetricValue = float | None  # a metric of one episode: a number (``failed`` a bool), ``None`` when unknown


class RecordError(ValueError):
    """A record that is not what ffarm writes: the message names the file (or what was read) and the field."""


def _get(data: Mapping[str, Any], key: str, kinds: type | tuple[type, ...], where: str, optional: bool = False) -> Any:
    """``data[key]``, checked to be of ``kinds`` (``optional``: ``None`` allowed); :class:`RecordError` otherwise."""
    if key not in data:
        raise RecordError(f"{where}: no field {key!r}")
    value = data[key]
    if value is None and optional:
        return None
    wrong_bool = isinstance(value, bool) and bool not in (kinds if isinstance(kinds, tuple) else (kinds,))
    if not isinstance(value, kinds) or wrong_bool:
        names = kinds.__name__ if isinstance(kinds, type) else " or ".join(k.__name__ for k in kinds)
        raise RecordError(f"{where}: field {key!r} must be {names}{' or null' if optional else ''}, got {value!r:.80}")
    return value


def _object(data: Any, where: str) -> Mapping[str, Any]:
    if not isinstance(data, Mapping):
        raise RecordError(f"{where}: expected a JSON object, got {type(data).__name__}")
    return data


NUMBER = (int, float)


def _metrics(data: Any, where: str) -> dict[str, MetricValue]:
    """An episode's metrics: every key of :data:`~ffarm.evaluation.metrics.METRIC_KEYS`, a number (or bool) or null."""
    values = _object(data, f"{where}, field 'metrics'")
    missing = [k for k in metrics.METRIC_KEYS if k not in values]
    if missing:
        raise RecordError(f"{where}: field 'metrics' lacks {', '.join(missing)}")
    for key, value in values.items():
        if value is not None and not isinstance(value, NUMBER):
            raise RecordError(f"{where}: metric {key!r} must be a number or null, got {value!r:.80}")
    return dict(values)


@dataclass(frozen=True, kw_only=True)
class EpisodeRecord:
    """One episode as ``results.json`` lists it: ``member`` only on a mixture (the member the episode
    drew; no key elsewhere), ``duration`` in s, ``termination_reason`` ``None`` for a survivor."""

    policy: str
    scenario: str
    member: str | None = None
    seed: int
    metrics: dict[str, MetricValue]
    steps: int
    duration: float
    termination_reason: str | None

    @property
    def cannot_run(self) -> bool:
        """Whether the policy cannot act on the scenario (built for it, it lacked an observation key)."""
        return (self.termination_reason or "").startswith(CANNOT_RUN)

    def number(self, metric: str) -> float:
        """A metric every episode has (``p_pos``, ``energy``; not ``failed`` or ``settling_time``) as a float."""
        value = self.metrics[metric]
        if value is None:
            raise RecordError(f"{self.policy} on {self.scenario}, seed {self.seed}: metric {metric!r} is null")
        return float(value)

    def to_json(self) -> Json:
        """The record's fields as a JSON object, without ``member`` off a mixture (the layout of earlier releases)."""
        data = {f.name: getattr(self, f.name) for f in fields(EpisodeRecord)}
        if self.member is None:
            del data["member"]
        return data

    @classmethod
    def parse(cls, data: Any, where: str) -> Kwargs:
        """The checked keyword arguments of :class:`EpisodeRecord` in ``data``; ``where`` names it in errors."""
        data = _object(data, where)
        return {
            "policy": _get(data, "policy", str, where),
            "scenario": _get(data, "scenario", str, where),
            "member": _get(data, "member", str, where) if "member" in data else None,
            "seed": _get(data, "seed", int, where),
            "metrics": _metrics(_get(data, "metrics", dict, where), where),
            "steps": _get(data, "steps", int, where),
            "duration": _get(data, "duration", NUMBER, where),
            "termination_reason": _get(data, "termination_reason", str, where, optional=True),
        }

    @classmethod
    def from_json(cls, data: Any, where: str = "episode record") -> EpisodeRecord:
        """The record of :meth:`to_json`'s object ``data``; :class:`RecordError` naming ``where`` and the field."""
        return cls(**cls.parse(data, where))


@dataclass(frozen=True, kw_only=True)
class StoredEpisode(EpisodeRecord):
    """An episode file (``DIR/episodes/<policy>__<scenario>__<seed>.json``): the record, then the hash of
    everything its numbers depend on and that configuration (:mod:`ffarm.scoring.store`), its share of
    its batch's wall time (s) and the batch's size."""

    config_hash: str
    config: Json  # the policy, scenario, environment, seed and code it ran: JSON, only hashed and shown
    wall_time: float
    batch_size: int

    def to_json(self) -> Json:
        return {
            **super().to_json(),
            **{k: getattr(self, k) for k in ("config_hash", "config", "wall_time", "batch_size")},
        }

    def episode(self) -> EpisodeRecord:
        """The record without what only the file keeps (as ``results.json`` lists it)."""
        return EpisodeRecord(**{f.name: getattr(self, f.name) for f in fields(EpisodeRecord)})

    @classmethod
    def from_json(cls, data: Any, where: str = "episode file") -> StoredEpisode:
        """An episode file's content; :class:`RecordError` naming ``where`` and the field. A file of an earlier
        release without ``wall_time`` or ``batch_size`` (not in its hash) reads as ``nan`` and 1."""
        record = cls.parse(data, where)
        data = _object(data, where)
        return cls(
            **record,
            config_hash=_get(data, "config_hash", str, where),
            config=dict(_get(data, "config", dict, where)) if "config" in data else {},
            wall_time=_get(data, "wall_time", NUMBER, where) if "wall_time" in data else math.nan,
            batch_size=_get(data, "batch_size", int, where) if "batch_size" in data else 1,
        )


@dataclass(frozen=True)
class Stat:
    """A metric over a cell's episodes (:func:`ffarm.evaluation.metrics.summarize`): ``mean``, ``ci95`` (the
    Student-t half width; ``None`` below two values), ``n`` (the episodes with a value) and, for the errors
    (:data:`~ffarm.evaluation.metrics.ERROR_METRICS`), ``cvar10`` (the mean of the worst 10%)."""

    mean: float | None
    ci95: float | None
    n: int
    cvar10: float | None = None

    def to_json(self, with_cvar: bool) -> Json:
        data = asdict(self)
        if not with_cvar:
            del data["cvar10"]
        return data

    @classmethod
    def from_json(cls, data: Any, where: str) -> Stat:
        data = _object(data, where)
        return cls(
            _get(data, "mean", NUMBER, where, optional=True),
            _get(data, "ci95", NUMBER, where, optional=True),
            _get(data, "n", int, where),
            _get(data, "cvar10", NUMBER, where, optional=True) if "cvar10" in data else None,
        )


@dataclass(frozen=True)
class Estimate:
    """A point value and its 95% stratified-bootstrap interval (``None``: no variance, one episode)."""

    value: float
    ci95: tuple[float, float] | None

    @classmethod
    def of(cls, data: Any, where: str = "estimate") -> Estimate | None:
        """The estimate of ``{"value", "ci95"}`` (``None`` for ``None``); :class:`RecordError` naming ``where``."""
        if data is None:
            return None
        data = _object(data, where)
        value = _get(data, "value", NUMBER, where)
        ci95 = _get(data, "ci95", list, where, optional=True)
        if ci95 is not None and (len(ci95) != 2 or not all(isinstance(x, NUMBER) for x in ci95)):
            raise RecordError(f"{where}: field 'ci95' must be [low, high] or null, got {ci95!r:.80}")
        return cls(value, None if ci95 is None else (ci95[0], ci95[1]))

    def to_json(self) -> Json:
        return {"value": self.value, "ci95": None if self.ci95 is None else list(self.ci95)}

    def text(self, fmt: Callable[[float], str]) -> str:
        """``value [low, high]``, each number by ``fmt``; just the value without an interval."""
        if self.ci95 is None:
            return fmt(self.value)
        return f"{fmt(self.value)} [{fmt(self.ci95[0])}, {fmt(self.ci95[1])}]"


def _estimate_json(estimate: Estimate | None) -> Json | None:
    return None if estimate is None else estimate.to_json()


@dataclass(frozen=True, kw_only=True)
class Cell:
    """A policy on a scenario (``results.json``'s ``aggregates``): its episodes and failures, ``metrics`` (per
    metric a :class:`Stat`), ``runs`` (false where it cannot act on the scenario), ``normalized_p_pos`` (the IQM
    over seeds of its ``p_pos`` over the reference's; ``None`` where it cannot run), ``improvement_probability``
    (``None`` also for the scenario's reference) and ``rank`` in the scenario (:mod:`ffarm.scoring.ranking`)."""

    policy: str
    scenario: str
    n_episodes: int
    n_failed: int
    failure_rate: float
    metrics: dict[str, Stat]
    runs: bool
    normalized_p_pos: Estimate | None
    improvement_probability: Estimate | None
    rank: int = 0  # 0 until the scenario's cells are ranked

    def mean(self, metric: str) -> float | None:
        """The mean of ``metric`` over the cell's episodes (``None`` when none has a value)."""
        return self.metrics[metric].mean

    @property
    def failure_time(self) -> float:
        """Mean ``failure_time`` (s) of the failed episodes; 0 without failures (the key is then not needed)."""
        return self.metrics["failure_time"].mean or 0.0

    def to_json(self) -> Json:
        return {
            **{f.name: getattr(self, f.name) for f in fields(self)},
            "metrics": {k: s.to_json(k in metrics.ERROR_METRICS) for k, s in self.metrics.items()},
            "normalized_p_pos": _estimate_json(self.normalized_p_pos),
            "improvement_probability": _estimate_json(self.improvement_probability),
        }

    @classmethod
    def from_json(cls, data: Any, where: str = "aggregate") -> Cell:
        data = _object(data, where)
        stats = _object(_get(data, "metrics", dict, where), f"{where}, field 'metrics'")
        return cls(
            policy=_get(data, "policy", str, where),
            scenario=_get(data, "scenario", str, where),
            n_episodes=_get(data, "n_episodes", int, where),
            n_failed=_get(data, "n_failed", int, where),
            failure_rate=_get(data, "failure_rate", NUMBER, where),
            metrics={k: Stat.from_json(v, f"{where}, metric {k!r}") for k, v in stats.items()},
            runs=_get(data, "runs", bool, where),
            normalized_p_pos=Estimate.of(data.get("normalized_p_pos"), f"{where}, field 'normalized_p_pos'"),
            improvement_probability=Estimate.of(
                data.get("improvement_probability"), f"{where}, field 'improvement_probability'"
            ),
            rank=_get(data, "rank", int, where),
        )


@dataclass(frozen=True, kw_only=True)
class PolicyRow:
    """A policy over the scenarios of a ranking (:func:`ffarm.scoring.ranking.aggregate_results`): ``rank``
    (``None`` where it cannot run on every scenario, with ``normalized_p_pos`` and ``improvement_probability``),
    ``coverage`` (scenarios it runs on, scenarios), failures (``failure_rate`` the mean over scenarios) and
    ``mean_failure_time`` (s; ``None`` without failures)."""

    rank: int | None = None
    policy: str
    normalized_p_pos: Estimate | None
    improvement_probability: Estimate | None
    coverage: tuple[int, int]
    failure_rate: float
    n_failed: int
    n_episodes: int
    mean_failure_time: float | None

    def to_json(self) -> Json:
        return {
            **asdict(self),
            "normalized_p_pos": _estimate_json(self.normalized_p_pos),
            "improvement_probability": _estimate_json(self.improvement_probability),
            "coverage": list(self.coverage),
        }
