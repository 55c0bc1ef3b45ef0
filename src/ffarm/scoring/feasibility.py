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
from ffarm.tasks.feasibility import Feasibility, reach_margin

CHECK_POLICIES = ("dsc", "computed-torque")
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

    def describe(self) -> str:
        ran = "" if not self.failed else f" (episode failed at t = {self.result.time[-1]:.2f} of {self.horizon:.2f} s)"
        return (
            f"{self.member + ': ' if self.member else ''}{self.policy}, seed {self.seed}: {self.result.summary()}{ran}"
        )

    @property
    def feasible(self) -> bool:
        return self.result.feasible and not self.failed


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
    :data:`OUTPUT_FEEDBACK`."""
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
