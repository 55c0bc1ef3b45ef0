"""The tuning objective: a parameter set's leaderboard score on the tuning seeds, from the batched evaluator.

A trial runs the controller with its parameters (or, for an RL study, the policy folder its
training wrote: :func:`evaluate_policy`) on every scenario of an :class:`EvalTask`,
all seeds of a scenario as one batch (:func:`ffarm.evaluation.batched.run_episodes`, the loop
``ffarm score`` runs), and computes each episode's metrics with
:func:`ffarm.evaluation.metrics.episode_metrics`, the function behind the records ``ffarm
score`` writes: a failed episode is scored at the bounds (the whole horizon at the 3-m error
bound, :meth:`~ffarm.evaluation.metrics.EpisodeSignals.scored`), worse than any survivor.

Its value is the leaderboard's aggregate, computed by the leaderboard's own function
(:func:`ffarm.scoring.ranking.aggregate_results`): per episode ``p_pos`` over the scenario's
reference's ``p_pos`` on the same scenario and seed, the IQM over each scenario's seeds, the mean
over scenarios (lower is better). Each scenario's reference is the one ``ffarm score`` normalises
it by: the policy its spec names (``reference``, e.g. ``dsc-observer`` on ``no-velocity``, where
the DSC has no velocities to run on), else ``dsc`` (:attr:`EvalTask.references`). The references'
episodes (:func:`reference_records`: each reference on the scenarios it normalises) are run once
per study and passed to every trial. Beside the value, a trial reports its failed
episodes and its energy over the reference's on each scenario: the study makes "no failed
episode" and "within the leaderboard's energy budget" constraints (:mod:`ffarm.tuning.study` says why).

Every function here is a top-level function of picklable arguments, so that a Ray worker runs
exactly what the local backend runs (:mod:`ffarm.tuning.backends`).
"""

from __future__ import annotations

import functools
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

import gymnasium as gym

from ffarm.control import configured_policy
from ffarm.evaluation.batched import run_episodes
from ffarm.evaluation.metrics import episode_metrics
from ffarm.evaluation.rollout import Build, SupportsPredict
from ffarm.files import Json
from ffarm.policies.sources import resolve_policy
from ffarm.scoring.ranking import DEFAULT_REFERENCE, RankingSettings, aggregate_results
from ffarm.scoring.records import EpisodeRecord
from ffarm.scoring.tracks import energy_ratios

TUNED = "tuned"  # the policy name of a trial's episodes in its records


@dataclass(frozen=True)
class EvalTask:
    """What one evaluation runs: ``scenarios`` (name -> environment arguments, ``duration`` override
    applied), ``seeds`` (every seed on every scenario) and ``references`` (scenario -> the policy
    that normalises its scores, as its spec names it; a scenario left out: ``dsc``)."""

    scenarios: Mapping[str, Mapping[str, Any]]
    seeds: tuple[int, ...]
    references: Mapping[str, str] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if not set(self.references) <= set(self.scenarios) or not all(self.references.values()):
            raise ValueError(
                f"references must map scenarios of the task ({', '.join(self.scenarios)}) to policy names, "
                f"got {dict(self.references)!r}"
            )

    @property
    def episodes(self) -> int:
        return len(self.scenarios) * len(self.seeds)

    def reference_for(self, scenario: str) -> str:
        return self.references.get(scenario, DEFAULT_REFERENCE)

    def reference_map(self) -> dict[str, str]:
        """Every scenario's reference policy, in the scenarios' order."""
        return {scenario: self.reference_for(scenario) for scenario in self.scenarios}

    def reference_policies(self) -> list[str]:
        """The distinct reference policies, in the order of the scenarios they first normalise."""
        return list(dict.fromkeys(self.reference_map().values()))

    def ranking(self) -> RankingSettings:
        """``ffarm score``'s ranking of these scenarios; the point value of the aggregate does not depend on
        the bootstrap, so one resample keeps it cheap."""
        return RankingSettings(scenario_references=self.reference_map(), n_resamples=1)


def _configured(controller: str, parameters: Mapping[str, Any], env: gym.Env) -> tuple[SupportsPredict, gym.Env]:
    return configured_policy(env, controller=controller, **parameters), env


def configured_build(controller: str, parameters: Mapping[str, Any]) -> Build:
    """The ``build`` of a controller kind with exactly ``parameters``, as a tuned ``policy.toml`` loads it
    (:func:`ffarm.control.configured_policy`); picklable."""
    return functools.partial(_configured, controller, dict(parameters))


def episode_records(build: Build, name: str, task: EvalTask) -> list[EpisodeRecord]:
    """The records of ``build``'s episodes on ``task`` (policy ``name``), as ``ffarm score`` lists them."""
    records = []
    for scenario, env_kwargs in task.scenarios.items():
        for seed, episode in zip(task.seeds, run_episodes(build, env_kwargs, task.seeds)):
            signals = episode.signals
            records.append(
                EpisodeRecord(
                    policy=name,
                    scenario=scenario,
                    seed=seed,
                    metrics=episode_metrics(signals),
                    steps=signals.steps,
                    duration=signals.duration,
                    termination_reason=signals.termination_reason,
                )
            )
    return records


def reference_records(task: EvalTask, policy: str | None = None) -> list[EpisodeRecord]:
    """The episode records of each reference policy of ``task`` (only ``policy``, when given), built as
    ``ffarm score`` builds it, on the scenarios it normalises."""
    records = []
    for name in task.reference_policies() if policy is None else [policy]:
        scenarios = {s: kwargs for s, kwargs in task.scenarios.items() if task.reference_for(s) == name}
        if not scenarios:
            raise ValueError(f"{name!r} is the reference of no scenario of the task ({task.reference_map()})")
        records += episode_records(resolve_policy(name).build, name, EvalTask(scenarios, task.seeds))
    return records


def summarize(records: list[EpisodeRecord], reference: list[EpisodeRecord], task: EvalTask) -> Json:
    """The leaderboard's numbers for ``records`` (policy :data:`TUNED`) against ``reference`` (the records of
    each scenario's reference on ``task``): ``score`` (the aggregate normalised ``p_pos``), ``per_scenario``
    (its IQM per scenario), ``n_failed``, ``n_episodes``, ``mean_p_pos`` (m s, per scenario) and
    ``energy_ratio`` (per scenario, the median energy over the reference's on the same seeds:
    :func:`ffarm.scoring.tracks.energy_ratio`): JSON, the trial's Optuna attribute."""
    # Only the tuned policy is ranked: a reference ran only the scenarios it normalises, and a
    # policy's score depends on its own episodes and its references' alone, not on the others ranked.
    aggregates, (row,) = aggregate_results([*records, *reference], [TUNED], list(task.scenarios), task.ranking())
    mine = [a for a in aggregates if a.policy == TUNED]
    if row.normalized_p_pos is None or any(a.normalized_p_pos is None for a in mine):
        blocked = [a.scenario for a in mine if not a.runs]
        raise ValueError(f"the tuned policy cannot act on scenario(s) {blocked}: it has no score there")
    return {
        "score": row.normalized_p_pos.value,
        "n_failed": row.n_failed,
        "n_episodes": row.n_episodes,
        "per_scenario": {a.scenario: a.normalized_p_pos.value for a in mine if a.normalized_p_pos is not None},
        "mean_p_pos": {a.scenario: a.mean("p_pos") for a in mine},
        "energy_ratio": energy_ratios([*records, *reference], TUNED, task.reference_map()),
    }


def evaluate(controller: str, parameters: Mapping[str, Any], task: EvalTask, reference: list[EpisodeRecord]) -> Json:
    """One trial: :func:`summarize` of the controller's episodes with ``parameters`` on ``task``,
    plus ``wall_seconds``, the evaluation's wall time (s)."""
    return _evaluate(lambda: configured_build(controller, parameters), task, reference)


def evaluate_policy(spec: str, task: EvalTask, reference: list[EpisodeRecord]) -> Json:
    """:func:`evaluate` of any ``ffarm score --policies`` item ``spec`` (e.g. the folder an RL trial trained),
    built as ``ffarm score`` builds it (:func:`ffarm.policies.sources.resolve_policy`)."""
    return _evaluate(lambda: resolve_policy(spec).build, task, reference)


def _evaluate(build: Callable[[], Build], task: EvalTask, reference: list[EpisodeRecord]) -> Json:
    start = time.perf_counter()  # the policy's loading counts too
    records = episode_records(build(), TUNED, task)
    return {**summarize(records, reference, task), "wall_seconds": time.perf_counter() - start}
