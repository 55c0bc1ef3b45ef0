"""The batched episode loop: one policy, one scenario, many seeds, as the rows of one vector env.

:func:`rollout_batch` runs the episodes of ``seeds`` as the rows of one
:class:`ffarm.environments.vector.FreeFloatingArmVectorEnv` (autoreset disabled; row ``i`` is
seeded ``seeds[i]``, which reproduces ``FreeFloatingArmEnv.reset(seed=seeds[i])`` bit for bit)
and records per row exactly what :func:`ffarm.evaluation.rollout.rollout` records: the same
:class:`~ffarm.evaluation.rollout.Episode` (built by the same
:func:`~ffarm.evaluation.rollout.make_episode`; on a mixture, each row's member from the
reset's ``info["member"]``), the same failure handling (a row whose action
is NaN or infinite ends as a failure with :data:`~ffarm.evaluation.rollout.NON_FINITE_ACTION`
while the others go on; an action that is not numbers of the right shape, e.g. ``None``, ends
every running row with ``rollout``'s "invalid action: ..." reason, see
:func:`~ffarm.evaluation.rollout.action_array`). A finished row gets a zero action, and the policy keeps seeing its
last observation, until every row has finished; its samples stop where its episode ended.
``tests/test_batched.py`` checks every metric and series against ``rollout`` to 1e-9 (SB3 models: docs/protocol.md).

## Which policies run batched (:func:`batched_policy`)

A policy runs batched when it *takes batches*, i.e. its ``predict`` treats the rows of a
batched observation as independent environments (:func:`takes_batches`): ffarm's controllers
(:class:`ffarm.control.Policy`), Stable-Baselines3 models and policies (run through
:class:`ffarm.evaluation.inference.BatchedSB3`: one forward for the batch, whose actions differ
from one-row actions by float32 rounding, within
:data:`~ffarm.evaluation.inference.ACTION_TOLERANCE`), and any object with a true ``batched`` attribute. And when
every wrapper between it and the environment (a ``policy.toml``'s ``[[wrappers]]``, the flat
adapter of an SB3 model) offers ``batched_policy(agent, num_envs)``: given a batched policy
acting on the wrapper's outside, a batched policy acting on the env inside the wrapper, with
the wrapper's own arithmetic (``FlatObservation``, ``ActionRepeat`` and ``ResidualWrapper`` do;
a wrapper may return ``None`` to decline). Anything else (a user's single-observation policy, a
wrapper without that method) runs episode by episode through ``rollout``, with the same numbers.

What the batched loop does not do: ``probe`` (per-policy arrays each period; use ``rollout``).
A stochastic policy (``deterministic=False``) draws its noise for the whole batch, so its
episodes are not those of ``rollout``.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any, cast

import gymnasium as gym
import numpy as np

from ffarm.control.policy import MissingObservation
from ffarm.environments.config import SHARED_KEYS, EnvConfig, MixtureMember
from ffarm.environments.registration import is_spatial_kwargs
from ffarm.environments.vector import FreeFloatingArmVectorEnv
from ffarm.evaluation.inference import BatchedSB3, is_sb3
from ffarm.evaluation.rollout import (
    NON_FINITE_ACTION,
    Build,
    Episode,
    InvalidAction,
    Progress,
    SupportsPredict,
    action_array,
    make_env,
    make_episode,
    rollout,
    spatial_episode,
    target_rows,
    true_kinematics,
)
from ffarm.evaluation.run_control import CANNOT_RUN, BatchProgress, CannotRun, EpisodeTimeout, cut_reason, time_limit
from ffarm.evaluation.spatial import spatial_rollout_batch
from ffarm.physics.kernels import PARAM_NAMES
from ffarm.physics.layout import REASONS

KINEMATIC_KEYS = ("ee_pos", "ee_vel", "target_pos", "target_vel")  # x, dx, x_d, dx_d: what the metrics need
_B0, _A1, _B1, _A2, _B2 = (PARAM_NAMES.index(name) for name in ("b0", "a1", "b1", "a2", "b2"))  # columns of ArmBatch.P


def takes_batches(policy: Any) -> bool:
    """Whether ``policy.predict`` takes a batch of observations, rows independent (module docstring).

    An explicit ``batched`` attribute decides; otherwise ffarm controllers and SB3 models and policies do.
    """
    flag = getattr(policy, "batched", None)
    if flag is not None:
        return flag is True
    from ffarm.control import Policy

    return isinstance(policy, Policy) or is_sb3(policy)


def batched_policy(policy: SupportsPredict, env: gym.Env, base: gym.Env, num_envs: int) -> SupportsPredict | None:
    """``policy`` (acting on ``env``, ``base`` inside wrappers) as a policy acting on batches of
    ``num_envs`` rows of ``base``'s Dict observation, or ``None`` when it cannot run batched (module docstring)."""
    if not takes_batches(policy):
        return None
    if is_sb3(policy):
        policy = BatchedSB3(policy)
    chain = []  # the wrappers, outermost first
    while env is not base:
        if not isinstance(env, gym.Wrapper):
            return None  # not a chain of wrappers around base
        chain.append(env)
        env = env.env
    for wrapper in chain:
        make = getattr(wrapper, "batched_policy", None)
        wrapped: SupportsPredict | None = make(policy, num_envs) if callable(make) else None
        if wrapped is None:
            return None
        policy = wrapped
    return policy


def build_batched(build: Build, env_kwargs: Mapping[str, Any], num_envs: int) -> SupportsPredict | None:
    """The batched form (:func:`batched_policy`) of the policy that ``build`` makes on a fresh
    ``FreeFloatingArmEnv(**env_kwargs)`` (``build`` as for :func:`ffarm.evaluation.rollout.rollout`), or ``None``
    (:class:`CannotRun` when the policy cannot act on that observation). On spatial arguments the same on
    ``FreeFloatingArm3DEnv``: the spatial controllers, or an SB3 model behind
    :class:`ffarm.learning.spatial.SpatialResidualWrapper` (which offers ``batched_policy``)."""
    base = make_env(env_kwargs)
    try:
        policy, env = build(base)
    except MissingObservation as err:
        return CannotRun(f"{CANNOT_RUN}: {err}")
    return batched_policy(policy, env, base, num_envs)


class _Samples:
    """Per-row sample buffers of a batch: ``(periods + 1, n, ...)`` arrays, filled row by row as rows run."""

    def __init__(self, venv: FreeFloatingArmVectorEnv, record: Sequence[str], configuration: bool = False) -> None:
        n, horizon = venv.num_envs, venv.max_steps
        space = venv.single_observation_space
        assert isinstance(space, gym.spaces.Dict)
        spaces = space.spaces
        unknown = [key for key in record if key not in spaces]
        if unknown:
            raise ValueError(f"record: unknown observation key(s) {unknown}; allowed: {list(spaces)}")
        self.venv, self.record = venv, tuple(record)
        self.kinematics = np.empty((horizon + 1, n, 8))
        self.observed = {key: np.empty((horizon + 1, n, *(spaces[key].shape or ()))) for key in self.record}
        self.voltage = np.empty((horizon, n, 2))
        self.saturated = np.empty((horizon, n, 2), dtype=bool)
        self.rewards = np.empty((horizon, n))
        self.configuration = np.empty((horizon + 1, n, 5)) if configuration else None  # true g, for replays
        self.robots: list[Any] = [None] * n  # with configuration: each row's robot at its last sample

    def _targets(self, index: np.ndarray) -> np.ndarray:
        """``(x_d, dx_d)`` of ``index``'s rows now: each (member, time) pair evaluated once, as
        :func:`~ffarm.evaluation.rollout.target_rows` (the same scalar calls, so the same numbers)."""
        sim, out = self.venv.sim, np.empty((len(index), 4))
        times = sim.steps[index] * self.venv.dt
        members = getattr(sim, "member", None)  # a mixture's rows run their members' trajectories
        for mine in [slice(None)] if members is None else [members[index] == m for m in np.unique(members[index])]:
            trajectory = sim.config_of(int(index[mine][0])).trajectory
            now = times[mine]
            if now.min() == now.max():  # the usual case: the rows run in step
                out[mine] = target_rows([trajectory], now[:1])
            else:
                distinct, inverse = np.unique(now, return_inverse=True)
                out[mine] = target_rows([trajectory] * len(distinct), distinct)[inverse.reshape(-1)]
        return out

    def sample(self, k: int, rows: np.ndarray | slice, obs: dict[str, np.ndarray]) -> None:
        """Sample ``t_k`` of ``rows`` (true kinematics unless observed, as ``rollout``)."""
        venv = self.venv
        if not venv.config.true_kinematics_observed:
            # The end-effector levers (b0, a1 + b1, a2 + b2) of plant.ee_lever, from the packed true parameters
            # (the combined plant's after a payload's grasp): the same sums of the same numbers.
            sim, index = venv.sim, np.arange(venv.num_envs)[rows]
            P = sim.P[index]
            levers = np.stack((P[:, _B0], P[:, _A1] + P[:, _B1], P[:, _A2] + P[:, _B2]), axis=1)
            self.kinematics[k, index] = true_kinematics(levers, sim.S[index], self._targets(index))
        else:
            self.kinematics[k, rows] = np.concatenate([obs[key][rows] for key in KINEMATIC_KEYS], axis=-1)
        for key in self.record:
            self.observed[key][k, rows] = obs[key][rows]
        if self.configuration is not None:
            self.configuration[k, rows] = venv.sim.S[rows, :5]

    def finish(self, rows: np.ndarray) -> None:
        """Rows whose episode ends at their last sample: with ``configuration``, keep their robot now
        (a finished row is still simulated, and a payload's grasp would change its robot later)."""
        if self.configuration is not None:
            for i in rows:
                self.robots[i] = self.venv.sim.params[i].robot


def _batch_action(action: Any, n: int) -> np.ndarray:
    """A batch's action as ``(n, 2)`` float64 (:func:`~ffarm.evaluation.rollout.action_array`); a
    wrong shape of ``n`` rows is reported per row, with the message ``rollout`` gives for one."""
    try:
        return action_array(action, (n, 2))
    except InvalidAction:
        if isinstance(action, (list, tuple, np.ndarray)) and len(action) == n:
            action_array(action[0], (2,))  # raises a row's own message, e.g. shape (3,), expected (2,)
        raise


def rollout_batch(
    policy: SupportsPredict,
    env_kwargs: Mapping[str, Any],
    seeds: Sequence[int],
    *,
    record: Sequence[str] = (),
    deterministic: bool = True,
    progress: Progress | None = None,
    timeout: float | None = None,
    configuration: bool = False,
    members: Sequence[int] | None = None,
) -> list[Episode]:
    """Run the episodes of ``seeds`` on ``FreeFloatingArmEnv(**env_kwargs)`` as one batch (module docstring).

    ``policy`` acts on batches of ``len(seeds)`` rows of the Dict observation (e.g. from
    :func:`build_batched`); it is reset (if it has ``reset()``), then called as
    ``policy.predict(obs, state=..., episode_start=..., deterministic=deterministic)`` once per
    control period until every row has finished. ``record``, the returned episodes (one per
    seed, in order) and ``progress`` (fractions of episodes, in total ``len(seeds)``) are as for
    :func:`ffarm.evaluation.rollout.rollout`; so is ``timeout``, here of the whole batch (its rows
    run together), and a policy raising ``SystemExit``: the rows still running fail, with the reason.
    Spatial arguments run on the spatial vector env (:func:`ffarm.evaluation.spatial.spatial_rollout_batch`;
    no ``record``, ``members`` or ``configuration`` there).
    ``configuration``: also record each row's true configuration and final robot
    (:attr:`Episode.configuration`, :attr:`Episode.robot`). ``members`` (a mixture only): each
    row's member, drawn by none (the vector env's ``options["member"]``; :func:`merged_scenarios`).
    """
    seeds = [int(s) for s in seeds]
    if not seeds:
        raise ValueError("seeds must hold at least one seed")
    if is_spatial_kwargs(env_kwargs):  # a spatial episode has no replay: configuration is not sampled
        if record or members is not None:
            raise ValueError("record and members are for the planar environment; a spatial batch takes neither")
        runs = spatial_rollout_batch(
            policy, env_kwargs, seeds, deterministic=deterministic, progress=progress, timeout=timeout
        )
        return [spatial_episode(run) for run in runs]
    n = len(seeds)
    venv = FreeFloatingArmVectorEnv(num_envs=n, autoreset_mode="disabled", **env_kwargs)
    horizon = venv.max_steps
    samples = _Samples(venv, record, configuration)
    steps = np.zeros(n, dtype=np.int64)  # periods run per row (whose samples are all written)
    running, terminated = np.ones(n, dtype=bool), np.zeros(n, dtype=bool)
    reasons: list[str | None] = [None] * n
    names: list[str | None] = [None] * n
    state, start, k = None, np.ones(n, dtype=bool), 0
    bar = BatchProgress(progress, n, horizon)
    try:
        with time_limit(timeout):
            reset = getattr(policy, "reset", None)
            if callable(reset):
                reset()
            options = None if members is None else {"member": np.asarray(members, dtype=np.int64)}
            obs, info = venv.reset(seed=list[int | None](seeds), options=options)
            if "member" in info:  # each row's member's name on a mixture (rollout's Episode.member)
                mixture = cast(Sequence[MixtureMember], venv.config.mixture)  # resolved by EnvConfig
                names = [mixture[j].name for j in info["member"]]
            seen = obs  # what the policy sees: the rows' observations, a finished row's last one
            samples.sample(0, slice(None), seen)
            if isinstance(policy, CannotRun):  # every row ends unstepped, as rollout's episode of such a policy
                terminated[:], reasons, running[:] = True, [policy.reason] * n, False
                samples.finish(np.arange(n))
            while running.any():
                action, state = policy.predict(seen, state=state, episode_start=start, deterministic=deterministic)
                start = np.zeros(n, dtype=bool)
                invalid: str | None
                try:
                    action = _batch_action(action, n)
                except InvalidAction as err:  # as rollout: every running row ends unstepped, as a failure
                    action, invalid = np.zeros((n, 2)), str(err)
                else:
                    invalid = None
                bad = running & (~np.all(np.isfinite(action), axis=1) if invalid is None else True)
                for i in np.flatnonzero(bad):  # as rollout's recorder: the episode ends unstepped, as a failure
                    terminated[i], reasons[i] = True, invalid or NON_FINITE_ACTION
                samples.finish(np.flatnonzero(bad))
                running &= ~bad
                every = bool(running.all())
                if not (every or running.any()):
                    break
                obs, rewards, term, trunc, info = venv.step(
                    action if every else np.where(running[:, None], action, 0.0)
                )
                rows = slice(None) if every else np.flatnonzero(running)
                samples.voltage[k, rows] = info["voltage"][rows]
                samples.saturated[k, rows] = info["saturated"][rows]
                samples.rewards[k, rows] = rewards[rows]
                k += 1
                if not every:  # new arrays (the policy may keep the previous ones), finished rows as they were
                    obs = {
                        key: np.where(running.reshape(-1, *[1] * (value.ndim - 1)), value, seen[key])
                        for key, value in obs.items()
                    }
                seen = obs
                samples.sample(k, rows, seen)
                steps[rows] = k  # after the samples: a row cut short by a timeout keeps whole periods only
                ended = term | trunc
                if ended.any():
                    for i in np.flatnonzero(running & term):
                        terminated[i], reasons[i] = True, REASONS[int(info["termination_code"][i])]
                    samples.finish(np.flatnonzero(running & ended))
                    running &= ~ended
                bar.update(k, running, steps)
                if not running.any():
                    break
    except (EpisodeTimeout, SystemExit, KeyboardInterrupt) as err:
        if (reason := cut_reason(err)) is None:
            raise  # a Ctrl-C or SIGTERM: the run stops
        for i in np.flatnonzero(running):  # as rollout: the rows still running fail here, with the reason
            terminated[i], reasons[i] = True, reason
        samples.finish(np.flatnonzero(running))
    finally:
        venv.close()
    bar.finish()
    episodes = [
        make_episode(
            venv.config,
            horizon,
            samples.kinematics[: m + 1, i],
            samples.voltage[:m, i],
            samples.saturated[:m, i],
            samples.rewards[:m, i],
            {key: value[: m + 1, i] for key, value in samples.observed.items()},
            {},
            bool(terminated[i]),
            reasons[i],
            names[i],
        )
        for i, m in enumerate(steps)
    ]
    if samples.configuration is not None:
        for row, episode in enumerate(episodes):
            episode.configuration = samples.configuration[: int(steps[row]) + 1, row].copy()
            episode.robot = samples.robots[row]
    return episodes


def batch_key(env_kwargs: Mapping[str, Any]) -> str | None:
    """What the environments of several scenarios must agree on to run as the rows of one batch
    (:func:`merged_scenarios`): the settings every member of a mixture shares, and whether the
    observation holds the true kinematics (the metrics' samples are taken alike); ``None`` for a
    mixture, which shares its batch with no other scenario, or a spatial scenario (a batch of its own seeds)."""
    if is_spatial_kwargs(env_kwargs):
        return None
    config = EnvConfig(**env_kwargs)
    if config.mixture is not None:
        return None
    return repr((tuple(getattr(config, key) for key in SHARED_KEYS), config.true_kinematics_observed))


def merged_scenarios(scenarios: Sequence[Mapping[str, Any]]) -> dict[str, Any]:
    """One mixture environment whose members are the environments of ``scenarios`` (their
    arguments, of one :func:`batch_key`), in order: reset with each row's member named
    (``rollout_batch(..., members=...)``), row ``i`` runs exactly the episode of its scenario's own
    environment seeded alike, and ``ffarm score`` runs several scenarios of a policy as one batch."""
    keys = {batch_key(kwargs) for kwargs in scenarios}
    if None in keys or len(keys) != 1:
        raise ValueError("scenarios merged into one batch must be no mixtures, with one batch_key")
    shared = {key: value for key, value in scenarios[0].items() if key in SHARED_KEYS}
    return {**shared, "mixture": [{"weight": 1.0, "name": str(k), **kwargs} for k, kwargs in enumerate(scenarios)]}


def run_episodes(build: Build, env_kwargs: Mapping[str, Any], seeds: Sequence[int]) -> list[Episode]:
    """The episodes of ``seeds`` (``build`` as for :func:`ffarm.evaluation.rollout.rollout`): one
    batch when the policy can run batched, else one by one through ``rollout``; the same numbers either way."""
    policy = build_batched(build, env_kwargs, len(seeds))
    if policy is None:
        return [rollout(build, env_kwargs, seed) for seed in seeds]
    return rollout_batch(policy, env_kwargs, seeds)


__all__ = [
    "batch_key",
    "batched_policy",
    "build_batched",
    "merged_scenarios",
    "rollout_batch",
    "run_episodes",
    "takes_batches",
]
