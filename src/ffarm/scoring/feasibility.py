"""The reach check of a scenario along the shipped controllers' runs (``ffarm check-task``).

Where the shoulder is depends on how the base moves, and that depends on the controller; a
scenario is called feasible when the target stays within the arm's reach, with the margin of
:mod:`ffarm.tasks.feasibility`, over the whole horizon along the runs of the shipped
:data:`CHECK_POLICIES` (the DSC and computed torque), on seed 0 of a deterministic scenario and
on :data:`CHECK_SEEDS` seeds of a randomized one; where a policy cannot act on the scenario's
observation (the DSC on positions only), :data:`OUTPUT_FEEDBACK` runs in its place. Each run is
:func:`ffarm.evaluation.rollout.rollout` (the loop of every number of ffarm), whose episode holds
the target; a wrapper samples the true state. A mixture is feasible when every member is: each
member is checked as a scenario of its own (:meth:`ffarm.environments.registration.Scenario.members`).

A spatial scenario (``track = "spatial"``) is checked along the runs of the spatial controllers of
the same names (:data:`ffarm.control.spatial.SPATIAL_CONTROLLERS`: ``dsc``, ``computed-torque``,
``transpose-jacobian``), each :func:`ffarm.evaluation.spatial.spatial_rollout`, with the spatial
reach (:func:`ffarm.tasks.feasibility.spatial_reach_margin`) and, for the motors, the joint rates:
a run is feasible only if every joint rate stays within :data:`RATE_FRACTION` of the true motors'
no-load rate at the full voltage, ``max_voltage / (N k_e)`` (beyond it the motor cannot drive
the joint, only brake it). The share of control periods whose voltage was clipped is reported.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np

from ffarm.control.policy import MissingObservation
from ffarm.environments.arm import FreeFloatingArmEnv
from ffarm.environments.registration import Scenario
from ffarm.evaluation.rollout import SupportsPredict, make_env, rollout
from ffarm.evaluation.seeds import is_stochastic
from ffarm.policies.sources import PolicySource, resolve_policy
from ffarm.tasks.feasibility import Feasibility, reach_margin, spatial_reach_margin

CHECK_POLICIES = ("dsc", "computed-torque")
RATE_FRACTION = 0.95  # a spatial run's joint rates must stay within this fraction of the no-load rate
CHECK_SEEDS = 5  # seeds 0 .. 4 of a randomized scenario
OUTPUT_FEEDBACK = "dsc-observer"  # runs instead of a policy that needs what the observation lacks (velocities)


class _StateTap(gym.Wrapper):
    """Samples the episode's true geometry at reset, and the true generalized positions at every
    control period (the environment keeps its state finite)."""

    def reset(self, **kwargs: Any):
        obs, info = self.env.reset(**kwargs)
        core = self.env.unwrapped
        assert isinstance(core, FreeFloatingArmEnv)  # the planar scenarios' env
        self.robot = core.plant_params.robot  # drawn at reset on a randomized scenario
        self.g: list[np.ndarray] = [core.state[:5]]
        return obs, info

    def step(self, action):
        result = self.env.step(action)
        self.g.append(self.env.unwrapped.state[:5])
        return result


@dataclass(frozen=True)
class RunCheck:
    """One (policy, seed) run's check; ``failed``: the episode terminated early (the check covers
    only the periods it ran, which :meth:`describe` says); ``member``: the mixture member run ("": none)."""

    policy: str
    seed: int
    result: Feasibility
    failed: bool
    horizon: float  # s
    member: str = ""
    rate_ratio: float | None = None  # spatial: the peak joint rate over the no-load rate
    clipped: float | None = None  # spatial: the share of control periods whose voltage was clipped

    def describe(self) -> str:
        ran = "" if not self.failed else f" (episode failed at t = {self.result.time[-1]:.2f} of {self.horizon:.2f} s)"
        motor = ""
        if self.rate_ratio is not None:
            motor = f"; peak joint rate {self.rate_ratio:.0%} of no-load, voltage clipped {self.clipped:.1%} of periods"
        return (
            f"{self.member + ': ' if self.member else ''}{self.policy}, seed {self.seed}: "
            f"{self.result.summary()}{motor}{ran}"
        )

    @property
    def feasible(self) -> bool:
        rates = self.rate_ratio is None or self.rate_ratio <= RATE_FRACTION
        return self.result.feasible and not self.failed and rates


def check_spatial_run(policy: str, env_kwargs: Mapping[str, Any], seed: int) -> RunCheck:
    """Run the spatial controller ``policy`` on ``FreeFloatingArm3DEnv(**env_kwargs)`` from ``reset(seed=seed)``
    and check the reach and the joint rates (module docstring)."""
    from ffarm.evaluation.spatial import spatial_rollout

    episode = spatial_rollout(policy, env_kwargs, seed)
    result = spatial_reach_margin(episode.params.robot, episode.qpos, episode.target, episode.time)
    motor = episode.params.motor
    no_load = episode.max_voltage / (motor.gear * motor.k_e)  # rad/s at the joint
    rates = float(np.max(np.abs(episode.qvel[:, 6:]))) / no_load
    clipped = float(np.mean(episode.clipped)) if episode.clipped.size else 0.0
    return RunCheck(policy, seed, result, episode.failed, episode.horizon, rate_ratio=rates, clipped=clipped)


def check_run(source: PolicySource, env_kwargs: Mapping[str, Any], seed: int) -> RunCheck:
    """Run ``source`` on ``FreeFloatingArmEnv(**env_kwargs)`` from ``reset(seed=seed)`` and check the reach."""
    taps: list[_StateTap] = []

    def build(env: gym.Env) -> tuple[SupportsPredict, gym.Env]:
        taps.append(_StateTap(env))
        return source.build(taps[-1])

    episode = rollout(build, env_kwargs, seed)
    tap = taps[0]
    assert episode.signals.horizon_steps is not None  # rollout sets the configured horizon
    result = reach_margin(tap.robot, np.array(tap.g), episode.target_pos, episode.time)
    return RunCheck(
        source.name, seed, result, episode.signals.failed, episode.signals.horizon_steps * episode.signals.dt
    )


def check_seeds(env_kwargs: Mapping[str, Any], seeds: Sequence[int] | None = None) -> list[int]:
    """``seeds``, or seed 0 of a deterministic scenario and 0 .. :data:`CHECK_SEEDS` - 1 of a randomized one."""
    if seeds is not None:
        return list(seeds)
    return list(range(CHECK_SEEDS)) if is_stochastic(dict(env_kwargs)) else [0]


def check_scenario(
    scenario: Scenario, policies: Sequence[str] = CHECK_POLICIES, seeds: Sequence[int] | None = None
) -> list[RunCheck]:
    """The reach check of every (policy, seed) run on ``scenario`` (:func:`check_seeds`), of every
    member of a mixture; a policy that cannot act on the scenario's observation is replaced by
    :data:`OUTPUT_FEEDBACK`; a spatial scenario's runs are the spatial controllers' (module docstring)."""
    if scenario.spatial:
        from ffarm.control.spatial import SPATIAL_CONTROLLERS

        unknown = [name for name in policies if name not in SPATIAL_CONTROLLERS]
        if unknown:
            raise ValueError(
                f"policies {unknown} have no spatial controller; a spatial scenario takes {', '.join(SPATIAL_CONTROLLERS)}"
            )
        return [
            check_spatial_run(name, scenario.kwargs, seed)
            for name in dict.fromkeys(policies)
            for seed in check_seeds(scenario.kwargs, seeds)
        ]
    members = scenario.members()
    checks = []
    for part in members or [scenario]:
        sources: list[PolicySource] = []
        for name in policies:
            source = resolve_policy(name)
            try:
                source.build(make_env(part.kwargs))
            except MissingObservation:
                source = resolve_policy(OUTPUT_FEEDBACK)
            if source.name not in [s.name for s in sources]:
                sources.append(source)
        checks += [
            dataclasses.replace(check_run(source, part.kwargs, seed), member=part.name if members else "")
            for source in sources
            for seed in check_seeds(part.kwargs, seeds)
        ]
    return checks
