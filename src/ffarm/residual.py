"""Residual reinforcement learning on top of a model-based controller.

:class:`ResidualWrapper` runs a *base* policy (by default the paper's adaptive DSC,
``make_baseline("dsc", ...)``) inside a ``FreeFloatingArm`` environment and lets an agent add a
bounded voltage to the base's::

    u = clip(u_base + scale * a, -max_voltage, max_voltage)      (V)

with ``a`` in ``[-1, 1]^2`` the agent's action and ``scale`` the residual's authority (V). The
agent's observation is the RL-friendly flat view of :func:`ffarm.wrappers.flatten_observation`
(26 numbers), optionally followed by the base's normalized voltage ``clip(u_base /
max_voltage, -1, 1)`` (2 numbers). With ``a = 0`` the environment sees exactly the actions the
base policy would have sent on its own, so its episode is the base controller's, bit for bit.

The base policy is reset with the environment and sees every Dict observation once, in order,
as when it drives the environment alone; it keeps its own (adaptive) state.

``info`` of ``step`` adds ``base_voltage`` (V, the base's command before clipping) and
``residual_voltage`` (V, ``scale * clip(a, -1, 1)``); the environment's ``voltage`` remains the
voltage actually applied (after the clip). ``reset``'s info is the environment's.

The reward is the environment's plus two optional training-only terms (both 0 by default;
scoring uses the episode's metrics, never the reward):

* ``-residual_penalty * ||clip(a, -1, 1)||^2`` (``info["reward_residual"]``) keeps the residual
  at zero wherever it does not clearly help;
* ``-log_error_weight * log(1 + ||x - x_d|| / log_error_scale)`` (``info["reward_log_error"]``)
  makes millimetre errors in steady state visible to the critic next to the metre-sized
  errors of the first transient: without it, a residual that spoils the steady-state tracking
  costs less reward than the critic's approximation error, and a learned residual drifts.

Scoring a trained residual policy only needs this wrapper in its ``policy.toml``::

    [[wrappers]]
    target = "ffarm.residual:ResidualWrapper"
    kwargs = { base = "dsc", scale = 10.0, include_base_action = true }
"""

from __future__ import annotations

import math
from typing import Any, Protocol

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from ffarm.wrappers import FLAT_SIZE, flatten_observation

BASE_ACTION_SIZE = 2


class BasePolicy(Protocol):
    """What a base policy must offer: SB3's ``predict`` on the Dict observation, returning the
    normalized action ``u / max_voltage`` (like :func:`ffarm.controllers.make_baseline`'s)."""

    def predict(self, observation: Any, state: Any = None, episode_start: Any = None,
                deterministic: bool = True) -> tuple[np.ndarray, Any]: ...  # fmt: skip


def _check_weight(name: str, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)) \
            or not (math.isfinite(value) and value >= 0.0):
        raise ValueError(f"{name} must be a non-negative number, got {value!r}")
    return float(value)


def _check_scale(scale: Any) -> float:
    if isinstance(scale, bool) or not isinstance(scale, (int, float, np.integer, np.floating)):
        raise ValueError(f"scale must be a number of volts, got {scale!r}")
    if not (math.isfinite(scale) and scale > 0.0):
        raise ValueError(f"scale must be a positive finite number of volts, got {scale!r}")
    return float(scale)


class ResidualWrapper(gym.Wrapper, gym.utils.RecordConstructorArgs):
    """An agent's residual voltage on top of a base policy (see the module docstring).

    Arguments:
        env: a ``FreeFloatingArm`` environment with the ``Dict`` observation (possibly wrapped;
            ``env.unwrapped`` must offer ``nominal_model`` and ``max_voltage``).
        base: the name of a shipped baseline (:data:`ffarm.controllers.BASELINE_NAMES`, default
            ``"dsc"``), built on ``env.unwrapped.nominal_model``; or any object with SB3's
            ``predict`` returning normalized actions (and optionally ``reset()``).
        scale: the residual's authority (V): a unit action adds ``scale`` volts. Default 20 V.
        include_base_action: append the base's clipped normalized voltage to the observation.
        base_kwargs: overrides of the named baseline's gains or options (``make_baseline``).
        residual_penalty: reward weight of ``||a||^2`` (per step, dimensionless; default 0).
        log_error_weight: reward weight of ``log(1 + ||x - x_d|| / log_error_scale)`` (per step; default 0).
        log_error_scale: the error (m) where the logarithmic term bends (default 0.01 m).

    Spaces: actions ``Box(-1, 1, (2,), float32)`` (clipped; NaN or infinite raise
    ``ValueError``); observations ``Box(-inf, inf, (26 or 28,), float32)``.
    """

    def __init__(
        self,
        env: gym.Env,
        base: str | BasePolicy = "dsc",
        scale: float = 20.0,
        include_base_action: bool = True,
        base_kwargs: dict[str, Any] | None = None,
        residual_penalty: float = 0.0,
        log_error_weight: float = 0.0,
        log_error_scale: float = 0.01,
    ) -> None:
        gym.utils.RecordConstructorArgs.__init__(
            self, base=base, scale=scale, include_base_action=include_base_action, base_kwargs=base_kwargs,
            residual_penalty=residual_penalty, log_error_weight=log_error_weight, log_error_scale=log_error_scale,
        )
        gym.Wrapper.__init__(self, env)
        core = env.unwrapped
        if not isinstance(env.observation_space, spaces.Dict) or not hasattr(core, "nominal_model"):
            raise TypeError(
                "env must be a FreeFloatingArm environment with its Dict observation (not FlatObservation-wrapped), "
                f"got {env!r} with observation space {env.observation_space}"
            )
        if not isinstance(include_base_action, (bool, np.bool_)):
            raise ValueError(f"include_base_action must be true or false, got {include_base_action!r}")
        self.scale = _check_scale(scale)
        self.residual_penalty = _check_weight("residual_penalty", residual_penalty)
        self.log_error_weight = _check_weight("log_error_weight", log_error_weight)
        self.log_error_scale = _check_weight("log_error_scale", log_error_scale)
        if self.log_error_scale == 0.0:
            raise ValueError("log_error_scale must be a positive length (m), got 0")
        self.max_voltage = float(core.max_voltage)
        self.include_base_action = bool(include_base_action)
        if isinstance(base, str):
            from ffarm.controllers import make_baseline

            self.base = make_baseline(base, core.nominal_model, **(base_kwargs or {}))
            self.base_name = base
        elif hasattr(base, "predict"):
            if base_kwargs:
                raise ValueError("base_kwargs applies only to a named base policy, not to a policy object")
            self.base = base
            self.base_name = type(base).__name__
        else:
            raise ValueError(f"base must be a baseline name or an object with predict(), got {base!r}")
        size = FLAT_SIZE + (BASE_ACTION_SIZE if self.include_base_action else 0)
        self.observation_space = spaces.Box(-np.inf, np.inf, shape=(size,), dtype=np.float32)
        self.action_space = spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32)
        self._base_action = np.zeros(2)  # normalized base command for the current observation

    # ------------------------------------------------------------------------------------------
    @property
    def base_action(self) -> np.ndarray:
        """The base policy's normalized command ``u_base / max_voltage`` for the current observation (unclipped)."""
        return self._base_action.copy()

    def _observe(self, obs: dict[str, np.ndarray], start: bool) -> np.ndarray:
        """Query the base policy on ``obs`` (once per observation) and build the flat observation."""
        action, _ = self.base.predict(obs, episode_start=np.array([start]), deterministic=True)
        # float64 of the base's own output: with a zero residual the env gets exactly this action.
        self._base_action = np.asarray(action, dtype=np.float64).reshape(2)
        flat = flatten_observation(obs)
        if not self.include_base_action:
            return flat
        return np.concatenate([flat, np.clip(self._base_action, -1.0, 1.0).astype(np.float32)])

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict[str, Any]]:
        obs, info = self.env.reset(seed=seed, options=options)
        if callable(getattr(self.base, "reset", None)):
            self.base.reset()
        return self._observe(obs, start=True), info

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        a = np.asarray(action, dtype=np.float64)
        if a.shape != (2,):
            raise ValueError(f"action must have shape (2,), got {a.shape}")
        if not np.all(np.isfinite(a)):
            raise ValueError(f"action must be finite, got {action!r}")
        a = np.clip(a, -1.0, 1.0)
        residual = self.scale * a  # V
        base_voltage = self._base_action * self.max_voltage
        # Normalized units throughout: a zero residual leaves the base's action untouched. The
        # environment applies the clip to [-1, 1] (and reports it in info["action_clipped"]).
        obs, reward, terminated, truncated, info = self.env.step(self._base_action + residual / self.max_voltage)
        penalty = self.residual_penalty * float(a @ a)
        log_error = self.log_error_weight * math.log1p(info["tracking_error"] / self.log_error_scale)
        info = {**info, "base_voltage": base_voltage, "residual_voltage": residual,
                "reward_residual": -penalty, "reward_log_error": -log_error}  # fmt: skip
        return self._observe(obs, start=False), float(reward) - penalty - log_error, terminated, truncated, info
