"""One episode of a spatial controller on ``FreeFloatingArm3D-v0`` (the ``spatial`` extra): what ``ffarm
check-task`` and the spatial measurements read.

The planar loop (:func:`ffarm.evaluation.rollout.rollout`) runs the planar environment only;
:func:`spatial_rollout` is its spatial counterpart for the shipped spatial controllers
(:data:`ffarm.control.spatial.SPATIAL_CONTROLLERS`, by name, on the nominal model only), on one
single environment. It samples the true state at every control period (the environment keeps it
finite), the target, the tracking error, and whether the action was clipped.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from ffarm.physics.spatial.params import SpatialPlantParams

# Arguments of a spatial environment that make reset(seed) draw something (the others are deterministic).
SPATIAL_DRAWS = ("param_spread", "joint_angle_noise")


@dataclass(frozen=True)
class SpatialEpisode:
    """One spatial episode, sampled at ``t_0 .. t_N``: ``time`` (s, ``(N + 1,)``), ``qpos`` the true
    positions ``(N + 1, 7 + n)``, ``qvel`` ``(N + 1, 6 + n)``, ``target`` and ``ee_pos`` (m,
    ``(N + 1, 3)``), ``error`` (m, ``(N + 1,)``); ``clipped`` per period ``(N,)``; ``params``: the
    episode's true parameters at reset (before a payload); ``failed``: terminated before the
    horizon (``reason`` why, else None); ``horizon`` (s): the configured episode length."""

    time: np.ndarray
    qpos: np.ndarray
    qvel: np.ndarray
    target: np.ndarray
    ee_pos: np.ndarray
    error: np.ndarray
    clipped: np.ndarray
    params: SpatialPlantParams
    failed: bool
    reason: str | None
    horizon: float
    max_voltage: float

    @property
    def mean_error(self) -> float:
        """Mean tracking error over the samples (m)."""
        return float(np.mean(self.error))


def is_spatial_stochastic(env_kwargs: Mapping[str, Any]) -> bool:
    """Whether ``reset(seed)`` of a spatial environment draws anything: a spread, joint noise or a random payload."""
    from ffarm.physics.payload import PayloadSpec

    payload = PayloadSpec.of(env_kwargs.get("payload"))
    return any(env_kwargs.get(key, 0.0) for key in SPATIAL_DRAWS) or (payload is not None and payload.random)


def spatial_rollout(policy: str, env_kwargs: Mapping[str, Any], seed: int) -> SpatialEpisode:
    """Run the spatial controller ``policy`` (default gains) on ``FreeFloatingArm3DEnv(**env_kwargs)``
    from ``reset(seed=seed)`` to the end of the episode."""
    from ffarm.control.spatial import make_spatial_baseline
    from ffarm.environments.spatial import FreeFloatingArm3DEnv

    env = FreeFloatingArm3DEnv(**env_kwargs)
    controller = make_spatial_baseline(policy, env)
    obs, info = env.reset(seed=seed)
    params = env.plant.params
    qpos, qvel, target, ee, error, clipped = [], [], [], [], [], []

    def sample(info: dict[str, Any]) -> None:
        q, v, _ = env.plant.split(env.state)
        qpos.append(q.copy())
        qvel.append(v.copy())
        target.append(obs["target_pos"])
        ee.append(obs["ee_pos"])
        error.append(info["tracking_error"])

    sample(info)
    terminated = truncated = False
    while not (terminated or truncated):
        action, _ = controller.predict(obs, deterministic=True)
        obs, _, terminated, truncated, info = env.step(action)
        clipped.append(bool(info["action_clipped"]))
        sample(info)
    env.close()
    steps = len(clipped)
    return SpatialEpisode(
        time=np.arange(steps + 1) * env.dt,
        qpos=np.array(qpos),
        qvel=np.array(qvel),
        target=np.array(target),
        ee_pos=np.array(ee),
        error=np.array(error),
        clipped=np.array(clipped),
        params=params,
        failed=bool(terminated),
        reason=env.termination_reason if terminated else None,
        horizon=env.max_steps * env.dt,
        max_voltage=env.max_voltage,
    )
