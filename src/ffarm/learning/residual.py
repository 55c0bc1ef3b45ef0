"""Residual reinforcement learning on top of a model-based controller.

:class:`ResidualWrapper` runs a *base* policy (by default the paper's adaptive DSC,
``make_baseline("dsc", ...)``) inside a ``FreeFloatingArm`` environment and lets an agent
correct it with an action ``a`` in ``[-1, 1]^2``, in one of two places (``target``):

* ``"voltage"`` (the default): a bounded voltage on top of the base's command::

      u = clip(u_base(obs) + scale * a, -max_voltage, max_voltage)      (V)

* ``"velocity"``: a shift of the task-space velocity reference the base controller sees::

      u = u_base(obs with x_d' -> x_d' + scale * a)                      (scale in m/s)

  The position reference ``x_d`` (hence the tracking error and every metric) is untouched.
  The base then tracks the shifted reference as part of its own command. An adaptive base
  does not fight this kind of residual, whereas it fights a voltage that drives the arm
  faster than its own command: the DSC's network 1 learns that extra speed as a kinematic
  uncertainty and cancels it (``baselines/archive/residual-sac/README.md`` has the measurements).

With ``a = 0`` the environment sees exactly the actions the base policy would have sent on its
own, so its episode is the base controller's, bit for bit.

The agent's observation is the RL-friendly flat view of
:func:`ffarm.environments.wrappers.flatten_observation` (25 numbers of the full observation; on a
positions-only one, ``observation="positions"``, the features it gives), optionally followed by the base's
normalized voltage ``clip(u_base / max_voltage, -1, 1)`` (2 numbers; voltage residual only,
since a velocity residual changes the base's command) and by the time feature ``exp(-t / 1 s)``
(1 number).

``fade_out = (t_full, t_zero)`` (s) makes the authority a function of the episode's time:
``scale`` until ``t_full``, falling linearly to 0 at ``t_zero`` and 0 after. The residual then
shapes the first transient and leaves the steady state to the base controller. The time
feature tells the agent where it is in that window.

The base policy is reset with the environment and sees every Dict observation once, in order,
as when it drives the environment alone; it keeps its own (adaptive) state.

``info`` of ``step`` adds ``base_voltage`` (V, the base's command before clipping) and
``residual_voltage`` (V) or ``residual_velocity`` (m/s), ``scale * fade(t) * clip(a, -1, 1)``;
the environment's ``voltage`` remains the voltage actually applied (after the clip).
``reset``'s info is the environment's.

The reward is the environment's plus two optional training-only terms (both 0 by default;
scoring uses the episode's metrics, never the reward):

* ``-residual_penalty * ||clip(a, -1, 1)||^2`` (``info["reward_residual"]``) keeps the residual
  at zero wherever it does not clearly help;
* ``-log_error_weight * log(1 + ||x - x_d|| / log_error_scale)`` (``info["reward_log_error"]``)
  makes millimetre errors in steady state visible to the critic next to the metre-sized
  errors of the first transient.

Scoring a trained residual policy only needs this wrapper in its ``policy.toml``::

    [[wrappers]]
    target = "ffarm.learning.residual:ResidualWrapper"
    kwargs = { base = "dsc", target = "velocity", scale = 0.5, include_time = true }
"""

from __future__ import annotations

import math
from typing import Any, Protocol, overload

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from ffarm.control.policy import MissingObservation, missing_keys_message, other_robot
from ffarm.environments.wrappers import BatchedAgent, action_shape, flat_size, flatten_observation, starts
from ffarm.files import Kwargs

BASE_ACTION_SIZE = 2
TARGETS = ("voltage", "velocity")
DEFAULT_SCALE = {"voltage": 20.0, "velocity": 0.5}  # V, m/s
UNITS = {"voltage": "V", "velocity": "m/s"}
TIME_FEATURE_SCALE = 1.0  # s: the time feature is exp(-t / TIME_FEATURE_SCALE)


class BasePolicy(Protocol):
    """What a base policy must offer: SB3's ``predict`` on the Dict observation, returning the
    normalized action ``u / max_voltage`` (like :func:`ffarm.control.make_baseline`'s)."""

    def predict(
        self, observation: Any, state: Any = None, episode_start: Any = None, deterministic: bool = True
    ) -> tuple[np.ndarray, Any]: ...


def _check_weight(name: str, value: Any) -> float:
    if (
        isinstance(value, bool)
        or not isinstance(value, (int, float, np.integer, np.floating))
        or not (math.isfinite(value) and value >= 0.0)
    ):
        raise ValueError(f"{name} must be a non-negative number, got {value!r}")
    return float(value)


def _check_scale(scale: Any, unit: str) -> float:
    if (
        isinstance(scale, bool)
        or not isinstance(scale, (int, float, np.integer, np.floating))
        or not (math.isfinite(scale) and scale > 0.0)
    ):
        raise ValueError(f"scale must be a positive finite number ({unit}), got {scale!r}")
    return float(scale)


def reward_weights(residual_penalty: Any, log_error_weight: Any, log_error_scale: Any) -> tuple[float, float, float]:
    """The training-only reward terms' weights and scale (m), checked (:func:`shaping_terms`)."""
    scale = _check_weight("log_error_scale", log_error_scale)
    if scale == 0.0:
        raise ValueError("log_error_scale must be a positive length (m), got 0")
    return (
        _check_weight("residual_penalty", residual_penalty),
        _check_weight("log_error_weight", log_error_weight),
        scale,
    )


def _check_fade_out(fade_out: Any) -> tuple[float, float] | None:
    if fade_out is None:
        return None
    try:
        t_full, t_zero = (float(t) for t in fade_out)
    except (TypeError, ValueError):
        raise ValueError(f"fade_out must be None or two times (t_full, t_zero) in s, got {fade_out!r}") from None
    if not (math.isfinite(t_zero) and 0.0 <= t_full < t_zero):
        raise ValueError(f"fade_out must satisfy 0 <= t_full < t_zero < inf (s), got {fade_out!r}")
    return t_full, t_zero


@overload
def fade(t: float, fade_out: tuple[float, float] | None) -> float: ...
@overload
def fade(t: np.ndarray, fade_out: tuple[float, float] | None) -> np.ndarray: ...
def fade(t: float | np.ndarray, fade_out: tuple[float, float] | None) -> float | np.ndarray:
    """The residual's authority at time(s) ``t`` (s) as a fraction of ``scale`` (see the module docstring)."""
    if fade_out is None:
        return np.ones_like(t) if isinstance(t, np.ndarray) else 1.0
    t_full, t_zero = fade_out
    value = np.clip((t_zero - np.asarray(t, dtype=float)) / (t_zero - t_full), 0.0, 1.0)
    return value if isinstance(t, np.ndarray) else float(value)


def agent_observation(
    obs: dict[str, np.ndarray], base_action: np.ndarray, include_base_action: bool, include_time: bool
) -> np.ndarray:
    """The agent's ``float32`` observation (see the module docstring) from the env's Dict
    observation and the base's normalized command, single ``(2,)`` or batched ``(n, 2)``."""
    parts = [flatten_observation(obs)]
    if include_base_action:
        parts.append(np.clip(base_action, -1.0, 1.0).astype(np.float32))
    if include_time:
        parts.append(np.exp(-np.asarray(obs["time"], dtype=float) / TIME_FEATURE_SCALE).astype(np.float32))
    return np.concatenate(parts, axis=-1)


def shifted_reference(obs: dict[str, np.ndarray], shift: np.ndarray) -> dict[str, np.ndarray]:
    """``obs`` with the task-space velocity reference moved by ``shift`` (m/s): what the base sees
    under a velocity residual."""
    return {**obs, "target_vel": obs["target_vel"] + shift}


def shaping_terms(
    a: np.ndarray,
    tracking_error: float | np.ndarray,
    residual_penalty: float,
    log_error_weight: float,
    log_error_scale: float,
) -> tuple[Any, Any]:
    """The training-only reward terms ``(residual_penalty ||a||^2, log_error_weight log(1 + e /
    log_error_scale))`` (both subtracted from the reward), single or batched."""
    return (
        residual_penalty * np.sum(a * a, axis=-1),
        log_error_weight * np.log1p(np.asarray(tracking_error) / log_error_scale),
    )


class ResidualWrapper(gym.Wrapper, gym.utils.RecordConstructorArgs):
    """An agent's residual on top of a base policy: a voltage or a velocity-reference shift (see the module docstring).

    Arguments:
        env: a ``FreeFloatingArm`` environment with the ``Dict`` observation (possibly wrapped;
            ``env.unwrapped`` must offer ``nominal_model`` and ``max_voltage``).
        base: the name of a shipped baseline (:data:`ffarm.control.BASELINE_NAMES`, default
            ``"dsc"``), built on ``env.unwrapped.nominal_model``; or any object with SB3's
            ``predict`` returning normalized actions (and optionally ``reset()``).
        target: ``"voltage"`` (default) or ``"velocity"``: where the residual acts.
        scale: the residual's authority: a unit action adds ``scale`` V (voltage; default 20)
            or ``scale`` m/s to the velocity reference (velocity; default 0.5).
        include_base_action: append the base's clipped normalized voltage to the observation
            (default: True for a voltage residual; a velocity residual cannot).
        include_time: append the time feature ``exp(-t / 1 s)`` to the observation.
        fade_out: ``(t_full, t_zero)`` (s): the authority fades linearly from ``scale`` at
            ``t_full`` to 0 at ``t_zero`` (default None: ``scale`` throughout).
        base_kwargs: overrides of the named baseline's gains or options (``make_baseline``).
        residual_penalty: reward weight of ``||a||^2`` (per step, dimensionless; default 0).
        log_error_weight: reward weight of ``log(1 + ||x - x_d|| / log_error_scale)`` (per step; default 0).
        log_error_scale: the error (m) where the logarithmic term bends (default 0.01 m).

    Spaces: actions ``Box(-1, 1, (2,), float32)`` (clipped; NaN or infinite raise
    ``ValueError``); observations ``Box(-inf, inf, (F + 2 include_base_action + include_time,), float32)``
    with ``F`` the flat view's size (:func:`ffarm.environments.wrappers.flat_size`: 25 for the full
    observation). The base must act on the env's observation: :class:`MissingObservation` (the
    base's message) for one that reads keys the env does not observe, e.g. the DSC on a
    positions-only observation, where ``base="dsc-observer"`` runs.
    """

    def __init__(
        self,
        env: gym.Env,
        base: str | BasePolicy = "dsc",
        target: str = "voltage",
        scale: float | None = None,
        include_base_action: bool | None = None,
        include_time: bool = False,
        fade_out: tuple[float, float] | None = None,
        base_kwargs: Kwargs | None = None,
        residual_penalty: float = 0.0,
        log_error_weight: float = 0.0,
        log_error_scale: float = 0.01,
    ) -> None:
        gym.utils.RecordConstructorArgs.__init__(
            self,
            base=base,
            target=target,
            scale=scale,
            include_base_action=include_base_action,
            include_time=include_time,
            fade_out=fade_out,
            base_kwargs=base_kwargs,
            residual_penalty=residual_penalty,
            log_error_weight=log_error_weight,
            log_error_scale=log_error_scale,
        )
        gym.Wrapper.__init__(self, env)
        core: Any = env.unwrapped  # any env offering nominal_model and max_voltage (class docstring)
        if hasattr(core, "nominal_plant"):  # FreeFloatingArm3D-v0: ffarm.learning.spatial's wrapper runs there
            raise other_robot("ResidualWrapper", spatial=False)
        if not isinstance(env.observation_space, spaces.Dict) or not hasattr(core, "nominal_model"):
            raise TypeError(
                "env must be a FreeFloatingArm environment with its Dict observation (not FlatObservation-wrapped), "
                f"got {env!r} with observation space {env.observation_space}"
            )
        if target not in TARGETS:
            raise ValueError(f"target must be one of {TARGETS}, got {target!r}")
        needed = ("time", "target_vel") if target == "velocity" else ("time",)  # the fade, the shifted reference
        missing = [key for key in needed if key not in env.observation_space.spaces]
        if missing:
            raise MissingObservation(missing_keys_message("ResidualWrapper", missing))
        self.target = target
        if include_base_action is None:
            include_base_action = target == "voltage"
        for name, flag in (("include_base_action", include_base_action), ("include_time", include_time)):
            if not isinstance(flag, (bool, np.bool_)):
                raise ValueError(f"{name} must be true or false, got {flag!r}")
        if include_base_action and target == "velocity":
            raise ValueError(
                "include_base_action needs target='voltage': under a velocity residual the base's "
                "command depends on the agent's action"
            )
        self.scale = _check_scale(DEFAULT_SCALE[target] if scale is None else scale, UNITS[target])
        self.fade_out = _check_fade_out(fade_out)
        self.residual_penalty, self.log_error_weight, self.log_error_scale = reward_weights(
            residual_penalty, log_error_weight, log_error_scale
        )
        self.max_voltage = float(core.max_voltage)
        self.include_base_action = bool(include_base_action)
        self.include_time = bool(include_time)
        if isinstance(base, str):
            from ffarm.control import make_baseline

            self.base: BasePolicy = make_baseline(base, core.nominal_model, **(base_kwargs or {}))
            self.base_name = base
        elif hasattr(base, "predict"):
            if base_kwargs:
                raise ValueError("base_kwargs applies only to a named base policy, not to a policy object")
            self.base = base
            self.base_name = type(base).__name__
        else:
            raise ValueError(f"base must be a baseline name or an object with predict(), got {base!r}")
        check = getattr(self.base, "check_observation_space", None)
        if callable(check):  # a base that needs rates the env does not observe (the DSC on positions only)
            check(env.observation_space)
        size = (
            flat_size(env.observation_space) + (BASE_ACTION_SIZE if self.include_base_action else 0) + self.include_time
        )
        self.observation_space = spaces.Box(-np.inf, np.inf, shape=(size,), dtype=np.float32)
        self.action_space = spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32)
        self._obs: dict[str, np.ndarray] = {}  # the current Dict observation
        self._start = True  # the current observation begins an episode
        self._base_action = np.zeros(2)  # voltage residual: the base's normalized command for it

    # ------------------------------------------------------------------------------------------
    @property
    def base_action(self) -> np.ndarray:
        """Voltage residual: the base policy's normalized command ``u_base / max_voltage`` for the
        current observation (unclipped); velocity residual: its last command."""
        return self._base_action.copy()

    def _query_base(self, obs: dict[str, np.ndarray]) -> np.ndarray:
        action, _ = self.base.predict(obs, episode_start=np.array([self._start]), deterministic=True)
        # float64 of the base's own output: with a zero residual the env gets exactly this action.
        return np.asarray(action, dtype=np.float64).reshape(2)

    def _observe(self, obs: dict[str, np.ndarray], start: bool) -> np.ndarray:
        """Keep ``obs``; a voltage residual queries the base on it now (once per observation)."""
        self._obs, self._start = obs, start
        if self.target == "voltage":
            self._base_action = self._query_base(obs)
        return agent_observation(obs, self._base_action, self.include_base_action, self.include_time)

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        obs, info = self.env.reset(seed=seed, options=options)
        reset = getattr(self.base, "reset", None)  # optional (BasePolicy)
        if callable(reset):
            reset()
        return self._observe(obs, start=True), info

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        a = np.asarray(action, dtype=np.float64)
        if a.shape != (2,):
            raise ValueError(f"action must have shape (2,), got {a.shape}")
        if not np.all(np.isfinite(a)):
            raise ValueError(f"action must be finite, got {action!r}")
        a = np.clip(a, -1.0, 1.0)
        residual = self.scale * fade(float(self._obs["time"][0]), self.fade_out) * a  # V or m/s
        if self.target == "voltage":
            # Normalized units throughout: a zero residual leaves the base's action untouched. The
            # environment applies the clip to [-1, 1] (and reports it in info["action_clipped"]).
            command = self._base_action + residual / self.max_voltage
        else:
            self._base_action = self._query_base(shifted_reference(self._obs, residual))
            command = self._base_action
        base_voltage = self._base_action * self.max_voltage
        obs, reward, terminated, truncated, info = self.env.step(command)
        penalty, log_error = (
            float(v)
            for v in shaping_terms(
                a, info["tracking_error"], self.residual_penalty, self.log_error_weight, self.log_error_scale
            )
        )
        info = {
            **info,
            "base_voltage": base_voltage,
            f"residual_{self.target}": residual,
            "reward_residual": -penalty,
            "reward_log_error": -log_error,
        }
        return self._observe(obs, start=False), float(reward) - penalty - log_error, terminated, truncated, info

    # ------------------------------------------------------------------------------------------
    def batched_policy(self, agent: Any, num_envs: int) -> ResidualAgent | None:
        """``agent`` (on this wrapper's observations) with this residual over batches of the Dict
        observation (see :mod:`ffarm.environments.wrappers`); ``None`` if the base policy does not
        take batches (:func:`ffarm.evaluation.batched.takes_batches`)."""
        from ffarm.evaluation.batched import takes_batches

        if not takes_batches(self.base):
            return None
        return ResidualAgent(self, agent)


class ResidualAgent(BatchedAgent):
    """:meth:`ResidualWrapper.batched_policy`: the wrapper's ``reset``/``step`` arithmetic, row by
    row over a batch, as a policy on the env inside the wrapper (the batched counterpart of
    :class:`ffarm.learning.sb3.ResidualSB3VecEnv`, for evaluation).

    Per call (one control period): a voltage residual queries the base on the observation; the
    agent's observation is built and the agent asked; its action, checked finite and clipped, is
    turned into the residual ``scale * fade(t) * a``; the command is the base's plus the
    residual (voltage) or the base's on the shifted reference (velocity). The base is the
    wrapper's own (reset with this policy) and sees every observation once, as in the wrapper.
    """

    def __init__(self, wrapper: ResidualWrapper, agent: Any) -> None:
        super().__init__(agent, action_shape(wrapper))
        self.wrapper = wrapper
        self.base = wrapper.base
        self._base_action: np.ndarray | None = None

    def reset(self) -> None:
        super().reset()
        self._base_action = None
        reset = getattr(self.base, "reset", None)  # optional (BasePolicy)
        if callable(reset):
            reset()

    def _query_base(self, obs: dict[str, np.ndarray], start: np.ndarray) -> np.ndarray:
        action, _ = self.base.predict(obs, episode_start=start, deterministic=True)
        # as ResidualWrapper._query_base
        return np.asarray(action, dtype=np.float64).reshape(len(start), BASE_ACTION_SIZE)

    def predict(
        self,
        observation: dict[str, np.ndarray],
        state: Any = None,
        episode_start: Any = None,
        deterministic: bool = True,
    ) -> tuple[np.ndarray, None]:
        w, start = self.wrapper, starts(observation, episode_start)
        if w.target == "voltage":
            self._base_action = self._query_base(observation, start)
        elif self._base_action is None:
            self._base_action = np.zeros((len(start), BASE_ACTION_SIZE))
        agent_obs = agent_observation(observation, self._base_action, w.include_base_action, w.include_time)
        a = self.ask_finite(agent_obs, start, deterministic)
        a = np.clip(a, -1.0, 1.0)
        # V or m/s
        residual = w.scale * fade(np.asarray(observation["time"], dtype=float)[:, 0], w.fade_out)[:, None] * a
        if w.target == "voltage":
            return self._base_action + residual / w.max_voltage, None
        self._base_action = self._query_base(shifted_reference(observation, residual), start)
        return self._base_action, None
