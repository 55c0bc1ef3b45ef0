"""Episodes on ``FreeFloatingArm3D-v0`` (the ``spatial`` extra): the spatial counterpart of the planar loop.

:func:`spatial_rollout` runs one policy on one ``FreeFloatingArm3DEnv(**env_kwargs)`` from
``reset(seed)``: a shipped spatial controller by name (:data:`ffarm.control.spatial.SPATIAL_CONTROLLERS`,
on the nominal model only; what ``ffarm check-task`` runs) or any policy a ``build(env) -> (policy,
env)`` makes (what :func:`ffarm.evaluation.rollout.rollout` hands over for spatial arguments,
:func:`ffarm.environments.registration.is_spatial_kwargs`). It samples the true state, the
end-effector and the target at every control period (the environment keeps the state finite; its
observation holds the true kinematics: it has no sensor model), and the applied voltages;
:meth:`SpatialEpisode.signals` gives the metrics' samples.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from ffarm.evaluation.metrics import EpisodeSignals
from ffarm.evaluation.run_control import EpisodeTimeout, exit_reason, policy_exit, time_limit
from ffarm.physics.spatial.params import SpatialPlantParams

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
    exits, fails there (:mod:`ffarm.evaluation.run_control`)."""
    from ffarm.control.spatial import make_spatial_baseline
    from ffarm.environments.spatial import FreeFloatingArm3DEnv

    core = FreeFloatingArm3DEnv(**dict(env_kwargs))
    if isinstance(policy, str):
        controller, env = make_spatial_baseline(policy, core), core
    else:
        controller, env = policy(core)
    reset = getattr(controller, "reset", None)
    if callable(reset):
        reset()
    samples: list[list[np.ndarray]] = [[] for _ in range(6)]
    voltage, clipped, rewards = [], [], []

    def sample() -> None:
        q, v, _ = core.plant.split(core.state)
        ee_pos, ee_vel = core.plant.tip(core.state)
        target_pos, target_vel, _ = core.trajectory(core.time)
        for rows, value in zip(samples, (q, v, ee_pos, ee_vel, target_pos, target_vel), strict=True):
            rows.append(np.array(value))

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
        if not (isinstance(err, EpisodeTimeout) or policy_exit(err)):
            raise
        terminated, reason = True, str(err) if isinstance(err, EpisodeTimeout) else exit_reason(err)
    finally:
        env.close()
    if progress is not None:
        progress(1.0)
    qpos, qvel, ee_pos, ee_vel, target, target_vel = (np.array(rows) for rows in samples)
    return SpatialEpisode(
        qpos=qpos,
        qvel=qvel,
        ee_pos=ee_pos,
        ee_vel=ee_vel,
        target=target,
        target_vel=target_vel,
        voltage=np.array(voltage, dtype=float).reshape(-1, core.n),
        clipped=np.array(clipped, dtype=bool),
        rewards=np.array(rewards, dtype=float),
        params=params,
        failed=bool(terminated),
        reason=(reason or core.termination_reason) if terminated else None,
        horizon_steps=core.max_steps,
        dt=core.dt,
        max_voltage=core.max_voltage,
        max_tracking_error=core.max_tracking_error,
    )
