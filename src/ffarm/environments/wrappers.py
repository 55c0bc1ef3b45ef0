"""Wrappers: the flat, RL-friendly observation view and the action repeat, and their batched forms.

Each wrapper's ``batched_policy(agent, num_envs)`` turns a policy acting on the wrapper's
outside into one acting on the env inside it, over a batch of ``num_envs`` rows (the rows of a
:class:`ffarm.environments.vector.FreeFloatingArmVectorEnv`), with exactly the wrapper's
arithmetic: the batched scoring loop (:mod:`ffarm.evaluation.batched`) runs a ``policy.toml``'s
chain this way. ``agent`` must take batches (SB3's ``predict`` on ``(n, ...)`` observations,
``episode_start`` an ``(n,)`` mask); the result does too, resets ``agent`` with its own
``reset()``, and keeps ``agent``'s recurrent state between calls.
"""

from __future__ import annotations

from typing import Any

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


def _angles(obs: dict[str, np.ndarray]) -> np.ndarray:
    return np.concatenate([obs["base_pose"][..., 2:3], obs["joint_pos"]], axis=-1)  # th0, q1, q2


# Per feature: the observation keys it is computed from, and how.
FEATURE_SOURCES: dict[str, tuple[tuple[str, ...], Any]] = {
    "ee_error": (("ee_pos", "target_pos"), lambda obs: obs["ee_pos"] - obs["target_pos"]),
    "ee_vel_error": (("ee_vel", "target_vel"), lambda obs: obs["ee_vel"] - obs["target_vel"]),
    "sin_angles": (("base_pose", "joint_pos"), lambda obs: np.sin(_angles(obs))),
    "cos_angles": (("base_pose", "joint_pos"), lambda obs: np.cos(_angles(obs))),
    **{
        key: ((key,), lambda obs, key=key: obs[key])
        for key in ("target_pos", "target_vel", "base_vel", "joint_vel", "joint_acc", "torque", "torque_rate")
    },
}


def flat_features(keys: Any) -> tuple[tuple[str, int, float], ...]:
    """The features of :data:`FLAT_FEATURES` that observation ``keys`` give: all 25 numbers of the
    full observation, 14 of ``observation="positions"`` (no velocity features)."""
    return tuple(f for f in FLAT_FEATURES if all(key in keys for key in FEATURE_SOURCES[f[0]][0]))


def flat_size(space: spaces.Dict) -> int:
    """The length of the flat view of a ``Dict`` observation space (:func:`flat_features`)."""
    return sum(n for _, n, _ in flat_features(space.spaces))


def flatten_observation(obs: dict[str, np.ndarray]) -> np.ndarray:
    """The features of :data:`FLAT_FEATURES` that a ``FreeFloatingArm`` observation (batched or
    not) gives (:func:`flat_features`), in order."""
    parts = [scale * FEATURE_SOURCES[name][1](obs) for name, _, scale in flat_features(obs)]
    return np.concatenate(parts, axis=-1).astype(np.float32)


class FlatObservation(gym.ObservationWrapper, gym.utils.RecordConstructorArgs):
    """A flat ``float32`` observation that SB3's ``MlpPolicy`` trains on directly.

    Features, in order (each scaled to be of order one; see :data:`FLAT_FEATURES`): tracking
    error, velocity error, target position and velocity, sin and cos of ``(th0, q1, q2)``, base
    velocity, joint rates, joint accelerations, torques, torque rates: 25 numbers. On a
    positions-only observation (``observation="positions"``) the features it lacks are left out:
    14 numbers. The Dict observation stays available to wrappers below this one.
    """

    def __init__(self, env: gym.Env) -> None:
        gym.utils.RecordConstructorArgs.__init__(self)
        gym.ObservationWrapper.__init__(self, env)
        assert isinstance(env.observation_space, spaces.Dict)  # a FreeFloatingArm env's
        self.observation_space = spaces.Box(
            -np.inf, np.inf, shape=(flat_size(env.observation_space),), dtype=np.float32
        )

    def observation(self, observation: dict[str, np.ndarray]) -> np.ndarray:
        return flatten_observation(observation)

    def batched_policy(self, agent: Any, num_envs: int) -> BatchedAgent:
        """``agent`` (on flat observations) over batches of the Dict observation (module docstring)."""
        return FlattenedAgent(agent, action_shape(self))


def check_repeat(repeat: Any) -> int:
    """``repeat`` as an int: a positive integer number of control periods per agent step, else ``ValueError``."""
    if isinstance(repeat, bool) or not isinstance(repeat, (int, np.integer)) or repeat < 1:
        raise ValueError(f"repeat must be a positive integer number of steps, got {repeat!r}")
    return int(repeat)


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
        self.repeat = check_repeat(repeat)
        gym.utils.RecordConstructorArgs.__init__(self, repeat=repeat)
        gym.Wrapper.__init__(self, env)

    def step(self, action):
        total, infos = 0.0, []
        for _ in range(self.repeat):
            obs, reward, terminated, truncated, info = self.env.step(action)
            total += float(reward)
            infos.append(info)
            if terminated or truncated:
                break
        return obs, total, terminated, truncated, {**info, "step_infos": infos}

    def batched_policy(self, agent: Any, num_envs: int) -> BatchedAgent:
        """``agent`` asked every ``repeat`` control periods of each row, its action held in between (module docstring)."""
        return RepeatedAgent(agent, action_shape(self), self.repeat)


def action_shape(env: gym.Env) -> tuple[int, ...]:
    """The shape of one action of ``env`` (Gymnasium types a space's shape as optional; a Box has one)."""
    shape = env.action_space.shape
    assert shape is not None
    return shape


def batch_rows(observation: Any) -> int:
    """The number of rows of a batched observation (an array or a Dict of arrays)."""
    leaf = next(iter(observation.values())) if isinstance(observation, dict) else observation
    return int(np.shape(leaf)[0])


class BatchedAgent:
    """A batched policy around ``agent`` (module docstring): subclasses define ``predict``.

    ``action_shape``: the shape of one row's action of ``agent``. ``batched = True`` marks it
    as taking batches (:func:`ffarm.evaluation.batched.takes_batches`).
    """

    batched = True

    def __init__(self, agent: Any, action_shape: tuple[int, ...]) -> None:
        self.agent = agent
        self.action_shape = tuple(action_shape)
        self._state: Any = None

    def reset(self) -> None:
        self._state = None
        if callable(getattr(self.agent, "reset", None)):
            self.agent.reset()

    def ask(self, observation: Any, episode_start: np.ndarray, deterministic: bool) -> np.ndarray:
        """``agent``'s actions ``(n, *action_shape)`` in ``float64``, as the episode loop casts an agent's action."""
        action, self._state = self.agent.predict(
            observation, state=self._state, episode_start=episode_start, deterministic=deterministic
        )
        return np.asarray(action, dtype=np.float64).reshape(len(episode_start), *self.action_shape)

    def ask_finite(self, observation: Any, episode_start: np.ndarray, deterministic: bool) -> np.ndarray:
        """:meth:`ask`, a ``ValueError`` naming the rows whose action is NaN or infinite (a residual adds the
        action to its base's: such a row is the agent's fault, which the episode loop could not tell)."""
        a = self.ask(observation, episode_start, deterministic)
        if not np.all(np.isfinite(a)):
            rows = np.flatnonzero(~np.all(np.isfinite(a), axis=1)).tolist()
            raise ValueError(f"action must be finite, got {a[rows].tolist()} in row(s) {rows}")
        return a


def starts(observation: Any, episode_start: Any) -> np.ndarray:
    """``episode_start`` as an ``(n,)`` boolean mask (all false when not given)."""
    n = batch_rows(observation)
    return np.zeros(n, dtype=bool) if episode_start is None else np.asarray(episode_start, dtype=bool).reshape(n)


class FlattenedAgent(BatchedAgent):
    """:meth:`FlatObservation.batched_policy`: ``agent`` on :func:`flatten_observation` of each row."""

    def predict(
        self,
        observation: dict[str, np.ndarray],
        state: Any = None,
        episode_start: Any = None,
        deterministic: bool = True,
    ) -> tuple[np.ndarray, None]:
        return self.ask(flatten_observation(observation), starts(observation, episode_start), deterministic), None


class RepeatedAgent(BatchedAgent):
    """:meth:`ActionRepeat.batched_policy`: ``agent`` decides at a row's periods ``0, repeat,
    2 repeat, ...`` since its episode start and the row holds that action in between.

    Rows whose episodes start together (as in :func:`ffarm.evaluation.batched.rollout_batch`)
    decide together; otherwise ``agent`` is asked for the whole batch whenever a row decides and
    only the deciding rows take the new action.
    """

    def __init__(self, agent: Any, action_shape: tuple[int, ...], repeat: int) -> None:
        super().__init__(agent, action_shape)
        self.repeat = repeat
        self._age: np.ndarray | None = None  # periods since each row's last episode start
        self._held: np.ndarray | None = None

    def reset(self) -> None:
        super().reset()
        self._age = self._held = None

    def predict(
        self, observation: Any, state: Any = None, episode_start: Any = None, deterministic: bool = True
    ) -> tuple[np.ndarray, None]:
        start = starts(observation, episode_start)
        if self._age is None or len(self._age) != len(start):
            self._age, self._held, start = np.zeros(len(start), dtype=np.int64), None, np.ones(len(start), dtype=bool)
        self._age[start] = 0
        decide = self._age % self.repeat == 0
        if decide.any():
            action = self.ask(observation, start, deterministic)
            self._held = (
                action
                if self._held is None
                else np.where(decide.reshape(-1, *[1] * len(self.action_shape)), action, self._held)
            )
        self._age += 1
        assert self._held is not None  # set at every row's first decision
        return self._held.copy(), None


__all__ = [
    "FEATURE_SOURCES",
    "FLAT_FEATURES",
    "FLAT_SIZE",
    "ActionRepeat",
    "BatchedAgent",
    "FlatObservation",
    "FlattenedAgent",
    "RepeatedAgent",
    "action_shape",
    "batch_rows",
    "flat_features",
    "flat_size",
    "flatten_observation",
    "starts",
]
