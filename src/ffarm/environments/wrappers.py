"""Wrappers: the flat, RL-friendly observation view."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
from gymnasium import spaces

# (feature, size, scale): feature = scale * quantity, so that typical values are O(1).
FLAT_FEATURES = (
    ("ee_error", 2, 1.0),  # x - x_d (m)
    ("ee_vel_error", 2, 1.0),  # dx - dx_d (m/s)
    ("target_pos", 2, 1.0),  # x_d (m)
    ("target_vel", 2, 1.0),  # dx_d (m/s)
    ("sin_angles", 3, 1.0),  # sin(th0, q1, q2)
    ("cos_angles", 3, 1.0),  # cos(th0, q1, q2)
    ("base_vel", 3, 1.0),  # (m/s, m/s, rad/s)
    ("joint_vel", 2, 0.5),  # (rad/s)
    ("joint_acc", 2, 0.05),  # (rad/s^2)
    ("torque", 2, 0.05),  # (N m)
    ("torque_rate", 2, 0.005),  # (N m/s)
)
FLAT_SIZE = sum(n for _, n, _ in FLAT_FEATURES)


def flatten_observation(obs: dict[str, np.ndarray]) -> np.ndarray:
    """The features of :data:`FLAT_FEATURES` from a ``FreeFloatingArm`` observation (batched or not)."""
    angles = np.concatenate([obs["base_pose"][..., 2:3], obs["joint_pos"]], axis=-1)
    raw = {
        "ee_error": obs["ee_pos"] - obs["target_pos"],
        "ee_vel_error": obs["ee_vel"] - obs["target_vel"],
        "target_pos": obs["target_pos"],
        "target_vel": obs["target_vel"],
        "sin_angles": np.sin(angles),
        "cos_angles": np.cos(angles),
        "base_vel": obs["base_vel"],
        "joint_vel": obs["joint_vel"],
        "joint_acc": obs["joint_acc"],
        "torque": obs["torque"],
        "torque_rate": obs["torque_rate"],
    }
    return np.concatenate([scale * raw[name] for name, _, scale in FLAT_FEATURES], axis=-1).astype(np.float32)


class FlatObservation(gym.ObservationWrapper, gym.utils.RecordConstructorArgs):
    """A flat ``float32`` observation that SB3's ``MlpPolicy`` trains on directly.

    Features, in order (each scaled to be of order one; see :data:`FLAT_FEATURES`): tracking
    error, velocity error, target position and velocity, sin and cos of ``(th0, q1, q2)``, base
    velocity, joint rates, joint accelerations, torques, torque rates: 25 numbers. The Dict
    observation stays available to wrappers below this one.
    """

    def __init__(self, env: gym.Env) -> None:
        gym.utils.RecordConstructorArgs.__init__(self)
        gym.ObservationWrapper.__init__(self, env)
        self.observation_space = spaces.Box(-np.inf, np.inf, shape=(FLAT_SIZE,), dtype=np.float32)

    def observation(self, observation: dict[str, np.ndarray]) -> np.ndarray:
        return flatten_observation(observation)


class ActionRepeat(gym.Wrapper, gym.utils.RecordConstructorArgs):
    """Hold the agent's action for ``repeat`` steps of the wrapped environment (frame skip).

    One ``step`` advances ``repeat`` control periods (fewer if the episode ends first) and
    returns the last observation, the *sum* of the rewards and the last info, to which
    ``step_infos`` adds the info of every period (for per-period metrics such as ``p_pos``). Wrapped around
    :class:`ffarm.learning.residual.ResidualWrapper`, the base controller still runs every period while
    the agent decides at ``1 / (repeat dt)``: credit for a residual spreads over fewer, longer
    decisions. Gymnasium's own frame skip (``MaxAndSkipObservation``) is Atari's (a max over
    frames), hence this wrapper.
    """

    def __init__(self, env: gym.Env, repeat: int = 1) -> None:
        if isinstance(repeat, bool) or not isinstance(repeat, (int, np.integer)) or repeat < 1:
            raise ValueError(f"repeat must be a positive integer number of steps, got {repeat!r}")
        gym.utils.RecordConstructorArgs.__init__(self, repeat=repeat)
        gym.Wrapper.__init__(self, env)
        self.repeat = int(repeat)

    def step(self, action):
        total, infos = 0.0, []
        for _ in range(self.repeat):
            obs, reward, terminated, truncated, info = self.env.step(action)
            total += float(reward)
            infos.append(info)
            if terminated or truncated:
                break
        return obs, total, terminated, truncated, {**info, "step_infos": infos}

__all__ = ["FLAT_FEATURES", "FLAT_SIZE", "ActionRepeat", "FlatObservation", "flatten_observation"]
