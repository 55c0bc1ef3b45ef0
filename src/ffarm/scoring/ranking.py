"""The leaderboard's ranking: per (policy, scenario) aggregates and scores, per-scenario ranks, a ranking over scenarios.

## The normalised score

An episode's score is its ``p_pos`` divided by the reference policy's (``dsc`` by default,
:class:`RankingSettings`; a scenario of another track's reference, or whose spec names its own
``reference``, is normalised by that one, e.g. ``dsc-observer`` on ``no-velocity``, where the
DSC has no velocities to run on) on the same scenario and seed: paired, so the seed's
difficulty cancels; 1 is "as good as the reference", lower is better. A failed episode scores
the whole horizon at the error bound (:mod:`ffarm.evaluation.metrics`: 90 m s on a 30-s
scenario), worse than any survivor. Every policy must have run exactly the reference's seeds on
every scenario. An episode of a policy that *cannot run* on the scenario (it lacked an
observation key when built for it: :attr:`~ffarm.scoring.records.EpisodeRecord.cannot_run`) is not a score: the cell has none, and a
policy with such a cell has no aggregate over those scenarios (its ``coverage`` says where it runs).

## The ranking over scenarios

Policies are ranked by their *aggregate normalised score*, lower first: the mean over
scenarios (each scenario weighs the same, however many seeds it has) of the interquartile
mean over the scenario's seeds (:func:`ffarm.evaluation.statistics.iqm`). Its 95%
interval is the stratified-bootstrap percentile interval (seeds resampled within each scenario,
:data:`~ffarm.evaluation.statistics.N_RESAMPLES` resamples, a fixed seed; a scenario of one
seed has no variance). Beside it, the probability of improvement over the reference
(:func:`~ffarm.evaluation.statistics.paired_improvement`: the share of seeds it wins on, ties
within :data:`~ffarm.evaluation.statistics.TIE_TOLERANCE` counting half), averaged over
scenarios, with its interval from the same resamples; ``None`` for the reference itself.
Scores within the tie tolerance, and equal scores (policies failing the same episodes score the
same), are ordered by failure rate (mean over scenarios), then by mean failure time (later
first); tied keys share a rank (:func:`rank_rows`). The leaderboard ranks each track this way
over its own scenarios, within its energy budget (:mod:`ffarm.scoring.leaderboard`).

Why the IQM within each scenario and not the IQM of the pooled distribution "a scenario
uniformly, then a seed" (:func:`~ffarm.evaluation.statistics.pooled_iqm`, rliable's practice
over many tasks): the pooled IQM cuts about a quarter of the scenarios at each end. It drops
the worst scenario of every policy (a controller 2.3 times worse than the DSC on one scenario
would pay nothing), and when a scenario lies in a tail for both of two policies it discards it
whole, so that a 0.16% difference on one scenario decides between them against a clear
difference on another (``tests/test_ranking.py`` has such a case). The IQM within a scenario is
still robust to a few outlying seeds, and no scenario is dropped. The price of that
robustness: failures on fewer than a quarter of a scenario's seeds are mostly cut
from the score (they shift it only through the quantiles); the failure rate beside it shows them.

## The per-scenario ranks

In each scenario, policies are ordered by failure rate (fewer failed episodes first), then by
mean ``p_pos`` (smaller first), then by the mean failure time of their failed episodes (later
first); equal keys share a rank.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from typing import cast

import numpy as np

from ffarm.evaluation import metrics
from ffarm.evaluation.statistics import (
    BOOTSTRAP_SEED,
    CONFIDENCE,
    N_RESAMPLES,
    TIE_TOLERANCE,
    bootstrap_strata,
    iqm,
    paired_improvement,
    percentile_interval,
)
from ffarm.files import Json
from ffarm.scoring.records import Cell, EpisodeRecord, Estimate, MetricValue, PolicyRow, Stat

RANKING_METRIC = "p_pos"
DEFAULT_REFERENCE = "dsc"
RANKING_RULE = (
    f"overall by the mean over scenarios of the IQM over seeds of {RANKING_METRIC} / the reference's "
    f"{RANKING_METRIC} on the same seed (lower first), then failure rate, then later failures; per scenario by (failure rate, "
    f"mean {RANKING_METRIC}, later failures)"
)


@dataclass(frozen=True)
class RankingSettings:
    """The reference policy (its name in the run), the scenarios with their own reference, and
    the bootstrap: resamples and RNG seed."""

    reference: str = DEFAULT_REFERENCE
    n_resamples: int = N_RESAMPLES
    seed: int = BOOTSTRAP_SEED
    scenario_references: Mapping[str, str] = field(default_factory=dict)  # scenario -> its reference policy

    def __post_init__(self) -> None:
        if not self.reference or not all(self.scenario_references.values()):
            raise ValueError("reference must name a policy of the run")
        if self.n_resamples < 1:
            raise ValueError(f"n_resamples must be at least 1, got {self.n_resamples}")

    def reference_for(self, scenario: str) -> str:
        """The policy whose ``p_pos`` normalises the scores on ``scenario``."""
        return self.scenario_references.get(scenario, self.reference)

    def references(self) -> list[str]:
        """Every reference policy of the run, the default first."""
        return list(dict.fromkeys([self.reference, *self.scenario_references.values()]))

    def to_json(self) -> Json:
        return {
            "rule": RANKING_RULE,
            "reference": self.reference,
            "scenario_references": dict(self.scenario_references),
            "statistic": "mean over scenarios of the IQM over seeds",
            "interval": f"{CONFIDENCE:.0%} stratified bootstrap, percentile",
            "n_resamples": self.n_resamples,
            "bootstrap_seed": self.seed,
        }

    @classmethod
    def from_json(cls, data: Json) -> RankingSettings:
        """The settings of :meth:`to_json`'s object (its ``rule``, ``statistic`` and ``interval`` are text)."""
        return cls(data["reference"], data["n_resamples"], data["bootstrap_seed"], dict(data["scenario_references"]))


def _rank_by(keys: Mapping[str, tuple[float, float, float]]) -> dict[str, int]:
    """Competition ranking (1, 2, 2, 4): equal keys share the best rank."""
    return {name: 1 + sum(other < key for other in keys.values()) for name, key in keys.items()}


def rank_rows(rows: Sequence[PolicyRow]) -> dict[str, int]:
    """Ranks of leaderboard rows (with a score) by ``(score, failure rate, -failure time)``: a policy's rank is 1 + the number of policies
    that beat it, by a score lower beyond the tie tolerance (:data:`~ffarm.evaluation.statistics.TIE_TOLERANCE`,
    relative), or by a tied score and fewer, then later, failures (e.g. policies failing the same
    episodes, every failure scoring the bound). Equal keys, and scores within the tolerance with
    equal failures, share a rank."""

    def beats(q: tuple[float, float, float], p: tuple[float, float, float]) -> bool:
        if q[0] < p[0] * (1 - TIE_TOLERANCE):
            return True
        return abs(q[0] - p[0]) <= TIE_TOLERANCE * p[0] and q[1:] < p[1:]

    keys = {row.policy: (_score(row), row.failure_rate, -(row.mean_failure_time or 0.0)) for row in rows}
    return {name: 1 + sum(beats(other, key) for other in keys.values()) for name, key in keys.items()}


def _score(row: PolicyRow) -> float:
    if row.normalized_p_pos is None:
        raise ValueError(f"policy {row.policy!r} has no score to rank (it cannot run on every scenario)")
    return row.normalized_p_pos.value


def _estimate(value: float, resampled: np.ndarray, seeds: int | None = None) -> Estimate:
    """The value and its interval ``(low, high)``, or ``None`` when a single seed leaves no variance."""
    low, high = percentile_interval(resampled, CONFIDENCE)
    return Estimate(float(value), None if seeds == 1 else (low, high))


def _normalized_iqm(data: np.ndarray) -> np.ndarray:
    return cast(np.ndarray, iqm(data[..., 0, :] / data[..., 1, :]))  # an array: data has resample axes


def _improvement(data: np.ndarray) -> np.ndarray:
    return cast(np.ndarray, paired_improvement(data[..., 0, :], data[..., 1, :]))


def _paired(
    cells: dict[tuple[str, str], dict[int, Mapping[str, MetricValue]]], policy: str, scenario: str, reference: str
) -> np.ndarray:
    """``(2, n)``: the policy's and the reference's ``p_pos`` over the reference's seeds of ``scenario``."""
    mine, ref = cells[policy, scenario], cells.get((reference, scenario))
    if not ref:
        raise ValueError(
            f"the reference policy {reference!r} has no episode on scenario {scenario!r}: the normalised "
            "score divides by its p_pos on the same seed (ffarm score adds it to every run)"
        )
    if set(mine) != set(ref):
        raise ValueError(
            f"policy {policy!r} ran seeds {sorted(mine)} on scenario {scenario!r}, the reference "
            f"{reference!r} ran {sorted(ref)}: the scores are paired by seed"
        )
    data = np.array(
        [[cells[name, scenario][seed][RANKING_METRIC] for seed in sorted(ref)] for name in (policy, reference)],
        dtype=float,
    )
    if not (np.all(np.isfinite(data)) and np.all(data[1] > 0)):
        raise ValueError(
            f"{RANKING_METRIC} on scenario {scenario!r} must be finite (and the reference's positive) to "
            f"normalise, got {policy!r}: {data[0].tolist()}, {reference!r}: {data[1].tolist()}"
        )
    return data


def aggregate_results(
    records: Sequence[EpisodeRecord],
    policies: Sequence[str],
    scenarios: Sequence[str],
    settings: RankingSettings = RankingSettings(),
) -> tuple[list[Cell], list[PolicyRow]]:
    """``(aggregates, leaderboard)`` of episode records: see the module docstring for the rule.

    ``aggregates``: one :class:`~ffarm.scoring.records.Cell` per (policy, scenario) with episodes, in policy
    then scenario order, ``runs`` false where the policy cannot act on the scenario
    (:attr:`~ffarm.scoring.records.EpisodeRecord.cannot_run`). ``leaderboard``: one
    :class:`~ffarm.scoring.records.PolicyRow` per policy, best first. A policy that cannot run on a
    scenario is not ranked: ``rank``, ``normalized_p_pos`` and ``improvement_probability`` are ``None``
    and it comes last.
    """
    cells: dict[tuple[str, str], dict[int, Mapping[str, MetricValue]]] = {}
    blocked: set[tuple[str, str]] = set()
    for r in records:
        seeds = cells.setdefault((r.policy, r.scenario), {})
        if r.seed in seeds:
            raise ValueError(f"two episodes of policy {r.policy!r} on scenario {r.scenario!r} with seed {r.seed}")
        seeds[r.seed] = r.metrics
        if r.cannot_run:
            blocked.add((r.policy, r.scenario))
    run = [s for s in scenarios if any((p, s) in cells for p in policies)]
    aggregates: list[Cell] = []
    scores: dict[str, tuple[tuple[np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray], list[int]]] = {}
    for policy in policies:
        present = [s for s in run if (policy, s) in cells]
        if not present:
            continue
        if present != run:
            raise ValueError(f"policy {policy!r} has no episode on scenario(s) {sorted(set(run) - set(present))}")
        ran = [i for i, s in enumerate(run) if (policy, s) not in blocked]
        strata = [_paired(cells, policy, run[i], settings.reference_for(run[i])) for i in ran]
        norm = bootstrap_strata(strata, _normalized_iqm, settings.n_resamples, settings.seed, ran)
        better = bootstrap_strata(strata, _improvement, settings.n_resamples, settings.seed, ran)
        compared = [k for k, i in enumerate(ran) if settings.reference_for(run[i]) != policy]  # not against itself
        scores[policy] = (norm, (better[0][compared], better[1][compared]), ran)
        for i, scenario in enumerate(run):
            episodes = [cells[policy, scenario][seed] for seed in sorted(cells[policy, scenario])]
            n_failed = sum(bool(m["failed"]) for m in episodes)
            k = ran.index(i) if i in ran else None
            aggregates.append(
                Cell(
                    policy=policy,
                    scenario=scenario,
                    n_episodes=len(episodes),
                    n_failed=n_failed,
                    failure_rate=n_failed / len(episodes),
                    metrics={key: Stat(**stat) for key, stat in metrics.aggregate(episodes).items()},
                    runs=k is not None,
                    normalized_p_pos=None if k is None else _estimate(norm[0][k], norm[1][k], len(episodes)),
                    improvement_probability=None
                    if k is None or k not in compared
                    else _estimate(better[0][k], better[1][k], len(episodes)),
                )
            )
    for scenario in run:
        here = [i for i, a in enumerate(aggregates) if a.scenario == scenario]
        keys = {
            aggregates[i].policy: (
                aggregates[i].failure_rate,
                _or_inf(aggregates[i].mean(RANKING_METRIC)),
                -aggregates[i].failure_time,
            )
            for i in here
        }
        ranks = _rank_by(keys)
        for i in here:
            aggregates[i] = replace(aggregates[i], rank=ranks[aggregates[i].policy])
    rows = []
    for policy, ((norm_point, norm_samples), (better_point, better_samples), ran) in scores.items():
        mine = [a for a in aggregates if a.policy == policy]
        covered = len(ran) == len(run)
        rows.append(
            PolicyRow(
                policy=policy,
                normalized_p_pos=_estimate(np.mean(norm_point), np.mean(norm_samples, axis=0)) if covered else None,
                improvement_probability=_estimate(np.mean(better_point), np.mean(better_samples, axis=0))
                if covered and len(better_point)
                else None,
                coverage=(len(ran), len(run)),
                failure_rate=float(np.mean([a.failure_rate for a in mine])),
                n_failed=sum(a.n_failed for a in mine),
                n_episodes=sum(a.n_episodes for a in mine),
                mean_failure_time=float(np.mean(times))
                if (times := [a.failure_time for a in mine if a.n_failed])
                else None,
            )
        )
    overall = rank_rows([row for row in rows if row.normalized_p_pos is not None])
    rows.sort(key=lambda row: (overall.get(row.policy, len(rows) + 1), policies.index(row.policy)))
    return aggregates, [replace(row, rank=overall.get(row.policy)) for row in rows]


def _or_inf(value: float | None) -> float:
    return math.inf if value is None else value
