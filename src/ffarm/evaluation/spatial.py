"""Episodes on ``FreeFloatingArm3D-v0`` (the ``spatial`` extra): the spatial counterpart of the planar loop.

:func:`spatial_rollout` runs one policy on one ``FreeFloatingArm3DEnv(**env_kwargs)`` from
``reset(seed)``: a shipped spatial controller by name (:data:`ffarm.control.spatial.SPATIAL_CONTROLLERS`,
on the nominal model only; what ``ffarm check-task`` runs) or any policy a ``build(env) -> (policy,
env)`` makes (what :func:`ffarm.evaluation.rollout.rollout` hands over for spatial arguments,
:func:`ffarm.environments.registration.is_spatial_kwargs`). It samples the true state, the
end-effector and the target at every control period (the environment keeps the state finite; its
observation holds the true kinematics: it has no sensor model), and the applied voltages;
:meth:`SpatialEpisode.signals` gives the metrics' samples.

:func:`spatial_rollout_batch` runs the episodes of many seeds as the rows of one
:class:`~ffarm.environments.spatial_vector.FreeFloatingArm3DVectorEnv` (autoreset disabled, row ``i`` seeded
``seeds[i]``: the single environment's episode bit for bit, its draws included) under a policy that takes batches
(the spatial controllers, one compiled call for every row): the same samples, taken from the same observation row
of the same kernel, so each episode equals :func:`spatial_rollout`'s of its seed bit for bit
(tests/test_spatial_batched.py). A finished row gets a zero action until every row has finished; its samples stop
where its episode ended.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from ffarm.control.policy import MissingObservation
from ffarm.environments.spatial_batch import observation_slices
from ffarm.evaluation.metrics import EpisodeSignals
from ffarm.evaluation.run_control import CANNOT_RUN, BatchProgress, CannotRun, EpisodeTimeout, cut_reason, time_limit
from ffarm.physics.layout import REASONS
from ffarm.physics.spatial.params import SpatialPlantParams

# The observation's entries sampled (end-effector, target, qpos, qvel), in the order SpatialEpisode splits them.
SAMPLED: tuple[str, ...] = ("ee_pos", "ee_vel", "target_pos", "target_vel", "base_pos", "base_quat", "joint_pos")
SAMPLED += ("base_vel", "base_ang_vel", "joint_vel")
# Arguments of a spatial environment that make reset(seed) draw something (the others are deterministic).
SPATIAL_DRAWS = ("param_spread", "joint_angle_noise")


@dataclass(frozen=True)
class SpatialEpisode:
    """One spatial episode, sampled at ``t_0 .. t_N``: ``qpos`` the true positions ``(N + 1, 7 + n)``,
    ``qvel`` ``(N + 1, 6 + n)``, ``ee_pos``, ``ee_vel``, ``target``, ``target_vel`` (m, m/s,
    ``(N + 1, 3)``); per period ``voltage`` (V, applied, ``(N, n)``), ``clipped`` (``(N,)``) and
    ``rewards`` (``(N,)``, of the env the policy acts on); ``params``: the episode's true parameters at reset (before a payload);
    ``failed``: terminated before the horizon (``reason`` why, else None); ``horizon_steps``: the
    configured episode length (periods); ``dt`` (s), ``max_voltage`` (V) and ``max_tracking_error`` (m)
    the environment's."""

    qpos: np.ndarray
    qvel: np.ndarray
    ee_pos: np.ndarray
    ee_vel: np.ndarray
    target: np.ndarray
    target_vel: np.ndarray
    voltage: np.ndarray
    clipped: np.ndarray
    rewards: np.ndarray
    params: SpatialPlantParams
    failed: bool
    reason: str | None
    horizon_steps: int
    dt: float
    max_voltage: float
    max_tracking_error: float

    @property
    def time(self) -> np.ndarray:
        """The sample times ``t_k = k dt`` (s), ``(N + 1,)``."""
        return np.arange(len(self.qpos)) * self.dt

    @property
    def error(self) -> np.ndarray:
        """The tracking error ``||x - x_d||`` per sample (m)."""
        return np.linalg.norm(self.ee_pos - self.target, axis=1)

    @property
    def mean_error(self) -> float:
        """Mean tracking error over the samples (m)."""
        return float(np.mean(self.error))

    @property
    def horizon(self) -> float:
        """The configured episode length (s)."""
        return self.horizon_steps * self.dt

    def signals(self) -> EpisodeSignals:
        """The metrics' samples (a motor is saturated in a period when its voltage is at ``max_voltage``)."""
        return EpisodeSignals(
            dt=self.dt,
            position_error=self.error,
            velocity_error=np.linalg.norm(self.ee_vel - self.target_vel, axis=1),
            voltage=self.voltage,
            saturated=np.abs(self.voltage) >= self.max_voltage,
            rewards=self.rewards,
            failed=self.failed,
            termination_reason=self.reason,
            horizon_steps=self.horizon_steps,
            error_bound=self.max_tracking_error,
            voltage_bound=self.max_voltage,
        )


def is_spatial_stochastic(env_kwargs: Mapping[str, Any]) -> bool:
    """Whether ``reset(seed)`` of a spatial environment draws anything: a spread, joint noise or a random payload."""
    from ffarm.physics.payload import PayloadSpec

    payload = PayloadSpec.of(env_kwargs.get("payload"))
    return any(env_kwargs.get(key, 0.0) for key in SPATIAL_DRAWS) or (payload is not None and payload.random)


def spatial_rollout(
    policy: str | Callable[[Any], tuple[Any, Any]],
    env_kwargs: Mapping[str, Any],
    seed: int,
    *,
    deterministic: bool = True,
    progress: Callable[[float], None] | None = None,
    timeout: float | None = None,
) -> SpatialEpisode:
    """Run ``policy`` on ``FreeFloatingArm3DEnv(**env_kwargs)`` from ``reset(seed=seed)`` to the end of the
    episode: a spatial controller's name (default gains) or a ``build(env) -> (policy, env)``. ``progress`` is
    told the episode's fraction once, at its end; an episode over ``timeout`` s of wall time, or whose policy
    exits, fails there (:mod:`ffarm.evaluation.run_control`). A ``build`` that raises
    :class:`~ffarm.control.policy.MissingObservation` (a planar policy: it cannot act here) gives an episode that
    fails unstepped, its reason :data:`~ffarm.evaluation.run_control.CANNOT_RUN` and the error, as on the planar robot."""
    from ffarm.control.spatial import make_spatial_baseline
    from ffarm.environments.spatial import FreeFloatingArm3DEnv

    core = FreeFloatingArm3DEnv(**dict(env_kwargs))
    columns = sampled_columns(core.n)
    samples, voltage, clipped, rewards = [], [], [], []

    def sample() -> None:
        samples.append(core.batch.obs[0, columns])  # the true state and kinematics, as the kernel observed them

    try:
        controller, env = (make_spatial_baseline(policy, core), core) if isinstance(policy, str) else policy(core)
    except MissingObservation as err:
        core.reset(seed=seed)
        sample()
        core.close()
        if progress is not None:
            progress(1.0)
        empty = np.zeros((0, core.n))
        return make_spatial_episode(
            core, np.array(samples), empty, np.zeros(0, dtype=bool), np.zeros(0), core.plant.params, True,
            f"{CANNOT_RUN}: {err}",
        )  # fmt: skip
    reset = getattr(controller, "reset", None)
    if callable(reset):
        reset()
    obs, _ = env.reset(seed=seed)
    params = core.plant.params
    sample()
    terminated = truncated = False
    reason = None
    try:
        with time_limit(timeout):
            first = True
            while not (terminated or truncated):
                action, _ = controller.predict(obs, episode_start=np.array([first]), deterministic=deterministic)
                obs, reward, terminated, truncated, info = env.step(action)
                first = False
                voltage.append(info["voltage"])
                clipped.append(bool(info["action_clipped"]))
                rewards.append(float(reward))
                sample()
    except (EpisodeTimeout, SystemExit, KeyboardInterrupt) as err:
        if (cut := cut_reason(err)) is None:
            raise  # a Ctrl-C or SIGTERM: the run stops
        terminated, reason = True, cut
    finally:
        env.close()
    if progress is not None:
        progress(1.0)
    return make_spatial_episode(
        core,
        np.array(samples),
        np.array(voltage, dtype=float).reshape(-1, core.n),
        np.array(clipped, dtype=bool),
        np.array(rewards, dtype=float),
        params,
        bool(terminated),
        (reason or core.termination_reason) if terminated else None,
    )


def sampled_columns(n: int) -> np.ndarray:
    """The columns of an observation row that a :class:`SpatialEpisode` samples (:data:`SAMPLED`), for ``n`` joints."""
    where = dict(observation_slices(n))
    return np.concatenate([np.arange(where[key].start, where[key].stop) for key in SAMPLED])


def make_spatial_episode(
    env: Any,
    samples: np.ndarray,
    voltage: np.ndarray,
    clipped: np.ndarray,
    rewards: np.ndarray,
    params: SpatialPlantParams,
    failed: bool,
    reason: str | None,
) -> SpatialEpisode:
    """The episode of ``samples`` (its observation rows' :func:`sampled_columns`, ``(N + 1, .)``) on ``env``
    (a ``FreeFloatingArm3DEnv``: its ``n``, ``dt``, ``max_steps`` and bounds)."""
    n = env.n
    part = lambda first, last: np.ascontiguousarray(samples[:, first:last])  # noqa: E731
    return SpatialEpisode(
        qpos=part(12, 19 + n),
        qvel=part(19 + n, 25 + 2 * n),
        ee_pos=part(0, 3),
        ee_vel=part(3, 6),
        target=part(6, 9),
        target_vel=part(9, 12),
        voltage=voltage,
        clipped=clipped,
        rewards=rewards,
        params=params,
        failed=failed,
        reason=reason,
        horizon_steps=env.max_steps,
        dt=env.dt,
        max_voltage=env.max_voltage,
        max_tracking_error=env.max_tracking_error,
    )


def spatial_rollout_batch(
    policy: Any,
    env_kwargs: Mapping[str, Any],
    seeds: Sequence[int],
    *,
    deterministic: bool = True,
    progress: Callable[[float], None] | None = None,
    timeout: float | None = None,
) -> list[SpatialEpisode]:
    """The episodes of ``seeds`` on ``FreeFloatingArm3DVectorEnv(len(seeds), **env_kwargs)`` as one batch under
    ``policy`` (its ``predict`` takes the batched Dict observation; module docstring), one per seed, in order.
    ``progress`` is told the episodes' fractions (in total ``len(seeds)``); ``timeout`` (s of wall time) is the
    whole batch's, and a timeout or a policy's exit fails the rows still running with the reason, as
    :func:`spatial_rollout` does."""
    from ffarm.environments.spatial_vector import FreeFloatingArm3DVectorEnv

    rows = len(seeds)
    venv = FreeFloatingArm3DVectorEnv(rows, autoreset_mode="disabled", **dict(env_kwargs))
    n, horizon, columns = venv.n, venv.max_steps, sampled_columns(venv.n)
    reset = getattr(policy, "reset", None)
    if callable(reset):
        reset()
    obs, _ = venv.reset(seed=[int(seed) for seed in seeds])
    params = [plant.params for plant in venv.plants]
    samples = np.empty((horizon + 1, rows, len(columns)))
    samples[0] = venv.batch.obs[:, columns]
    voltage, rewards = np.zeros((horizon, rows, n)), np.zeros((horizon, rows))
    clipped = np.zeros((horizon, rows), dtype=bool)
    steps, running = np.zeros(rows, dtype=np.int64), np.ones(rows, dtype=bool)
    reasons: list[str | None] = [None] * rows
    bar = BatchProgress(progress, rows, horizon)
    if isinstance(policy, CannotRun):  # every row ends unstepped, as spatial_rollout's episode of such a policy
        running[:], reasons = False, [policy.reason] * rows
    try:
        with time_limit(timeout):
            for k in range(horizon if running.any() else 0):
                action, _ = policy.predict(obs, episode_start=np.full(rows, k == 0), deterministic=deterministic)
                obs, reward, terminated, truncated, info = venv.step(np.where(running[:, None], action, 0.0))
                live = np.flatnonzero(running)
                voltage[k, live], clipped[k, live] = info["voltage"][live], info["action_clipped"][live]
                rewards[k, live], samples[k + 1, live] = reward[live], venv.batch.obs[live][:, columns]
                steps[live] += 1
                for i in np.flatnonzero(running & terminated):
                    reasons[i] = REASONS[int(info["termination_code"][i])]
                running &= ~(terminated | truncated)
                bar.update(k + 1, running, steps)
                if not running.any():
                    break
    except (EpisodeTimeout, SystemExit, KeyboardInterrupt) as err:
        if (cut := cut_reason(err)) is None:
            raise  # a Ctrl-C or SIGTERM: the run stops
        for i in np.flatnonzero(running):
            reasons[i] = cut
    finally:
        venv.close()
    bar.finish()
    return [
        make_spatial_episode(
            venv.template,
            samples[: m + 1, i],
            voltage[:m, i],
            clipped[:m, i],
            rewards[:m, i],
            params[i],
            reasons[i] is not None,
            reasons[i],
        )
        for i, m in enumerate(steps)
    ]
