"""Residual RL on the spatial robot (``FreeFloatingArm3D-v0``): a voltage residual on a spatial controller.

:class:`SpatialResidualWrapper` is the planar :class:`ffarm.learning.residual.ResidualWrapper`'s voltage
residual on ``n`` joints: a base controller of :data:`ffarm.control.spatial.SPATIAL_CONTROLLERS` (by default
the spatial DSC, on the nominal plant only) and an agent's action ``a`` in ``[-1, 1]^n``::

    u = clip(u_base(obs) + scale * fade(t) * a, -max_voltage, max_voltage)      (V)

(the environment applies the clip), or, with ``target = "velocity"``, ``a`` in ``[-1, 1]^3`` shifts the task-space
velocity reference the base sees, ``dx_d + scale * fade(t) * a`` (m/s), as the planar wrapper's velocity residual:
the spatial laws end in a torque loop (``k3``, ``k_torque``) that fights a voltage added after them within tens of
milliseconds, a shifted reference they follow instead. With ``a = 0`` the environment receives the base's own
actions, bit for bit. The agent sees the flat view of the Dict observation (:func:`spatial_flat`: every entry in
the observation space's key order, ``float32``; 50 numbers for 7 joints), then optionally (voltage only) the
base's clipped normalized voltage (``n`` numbers) and the time feature ``exp(-t / 1 s)``. Training-only reward
terms, ``fade_out`` and ``info`` keys are the planar wrapper's.

:class:`SpatialResidualSB3VecEnv` is the same residual on ``N`` rows of one compiled batch, the base batched too:
the native SB3 ``VecEnv`` of ``ffarm train`` on spatial scenarios, over
:class:`~ffarm.environments.spatial_vector.FreeFloatingArm3DVectorEnv` (whose rows draw ``param_spread``,
``base_spin`` and ``payload`` per episode as the single environment does).
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from gymnasium.vector import AutoresetMode
from stable_baselines3.common.vec_env.base_vec_env import VecEnvIndices, VecEnvStepReturn

from ffarm.control.policy import other_robot
from ffarm.environments.spatial_vector import FreeFloatingArm3DVectorEnv
from ffarm.environments.wrappers import BatchedAgent, starts
from ffarm.files import Kwargs
from ffarm.learning.residual import (
    TARGETS,
    TIME_FEATURE_SCALE,
    UNITS,
    _check_fade_out,
    _check_scale,
    fade,
    reward_weights,
    shaping_terms,
    shifted_reference,
)
from ffarm.learning.sb3 import BatchVecEnv

SPATIAL_DEFAULT_SCALE = {"voltage": 20.0, "velocity": 0.2}  # V, m/s
TASK_SIZE = 3  # the task space: a velocity residual's action


def check_spatial_run(base: str | None, vec_env: str, action_repeat: int) -> None:
    """A ``ValueError`` for what ``ffarm train`` cannot train on a spatial scenario: a base without a spatial
    controller (or none: no training from scratch yet), and on the native batch an action repeat."""
    from ffarm.control.spatial import SPATIAL_CONTROLLERS

    if base not in SPATIAL_CONTROLLERS:
        raise ValueError(
            f"--base {'none' if base is None else repr(base)} cannot train on a spatial scenario; "
            f"the spatial residual runs on: {', '.join(SPATIAL_CONTROLLERS)}"
        )
    if vec_env == "native" and action_repeat != 1:
        raise ValueError(f"hyperparameter action_repeat must be 1 on the native spatial batch, got {action_repeat}")


def spatial_flat(obs: dict[str, np.ndarray], keys: tuple[str, ...]) -> np.ndarray:
    """The flat ``float32`` view of a spatial Dict observation, single or batched (a leading axis): the
    entries of ``keys`` concatenated (Gymnasium's ``spaces.flatten`` order for the space's own keys)."""
    return np.concatenate([np.asarray(obs[key], dtype=np.float64) for key in keys], axis=-1).astype(np.float32)


def spatial_agent_observation(
    obs: dict[str, np.ndarray], keys: tuple[str, ...], base_action: np.ndarray, include_base: bool, include_time: bool
) -> np.ndarray:
    """The agent's observation (module docstring), single or batched."""
    parts = [spatial_flat(obs, keys)]
    if include_base:
        parts.append(np.clip(base_action, -1.0, 1.0).astype(np.float32))
    if include_time:
        parts.append(np.exp(-np.asarray(obs["time"], dtype=float) / TIME_FEATURE_SCALE).astype(np.float32))
    return np.concatenate(parts, axis=-1)


class SpatialResidualWrapper(gym.Wrapper, gym.utils.RecordConstructorArgs):
    """A voltage residual on a spatial controller (module docstring).

    Arguments: ``env`` a ``FreeFloatingArm3D-v0`` environment with its Dict observation; ``base`` a name of
    :data:`ffarm.control.spatial.SPATIAL_CONTROLLERS` (default ``"dsc"``) built on ``env.unwrapped``'s nominal
    plant with ``base_kwargs`` over its gains; ``target`` ``"voltage"`` (default) or ``"velocity"``; ``scale``
    what a unit action adds (V, default 20; m/s, default 0.2); ``include_base_action`` (default: True for a
    voltage residual; a velocity residual cannot), ``include_time``, ``fade_out``, ``residual_penalty``,
    ``log_error_weight``, ``log_error_scale`` as in :class:`ffarm.learning.residual.ResidualWrapper`."""

    def __init__(
        self,
        env: gym.Env,
        base: str = "dsc",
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
        from ffarm.control.spatial import SPATIAL_CONTROLLERS, make_spatial_baseline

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
        core: Any = env.unwrapped
        if hasattr(core, "nominal_model"):  # the planar robot: ResidualWrapper runs there
            raise other_robot("SpatialResidualWrapper", spatial=True)
        if not isinstance(env.observation_space, spaces.Dict) or not hasattr(core, "nominal_plant"):
            raise TypeError(f"env must be a FreeFloatingArm3D-v0 environment with its Dict observation, got {env!r}")
        if target not in TARGETS:
            raise ValueError(f"target must be one of {TARGETS}, got {target!r}")
        if not isinstance(base, str) or base not in SPATIAL_CONTROLLERS:
            raise ValueError(f"base must be one of the spatial controllers {sorted(SPATIAL_CONTROLLERS)}, got {base!r}")
        include_base_action = target == "voltage" if include_base_action is None else include_base_action
        for name, flag in (("include_base_action", include_base_action), ("include_time", include_time)):
            if not isinstance(flag, (bool, np.bool_)):
                raise ValueError(f"{name} must be true or false, got {flag!r}")
        if include_base_action and target == "velocity":
            raise ValueError(
                "include_base_action needs target='voltage': under a velocity residual the base's command "
                "depends on the agent's action"
            )
        self.target, self.base_name = target, base
        self.scale = _check_scale(SPATIAL_DEFAULT_SCALE[target] if scale is None else scale, UNITS[target])
        self.fade_out = _check_fade_out(fade_out)
        self.residual_penalty, self.log_error_weight, self.log_error_scale = reward_weights(
            residual_penalty, log_error_weight, log_error_scale
        )
        self.include_base_action, self.include_time = bool(include_base_action), bool(include_time)
        self.max_voltage, self.n = float(core.max_voltage), int(core.n)
        self.base_kwargs = dict(base_kwargs or {})
        self.base = make_spatial_baseline(base, core, **self.base_kwargs)  # ValueError naming unknown gains
        self.keys = tuple(env.observation_space.spaces)
        size = spaces.flatdim(env.observation_space) + self.n * self.include_base_action + self.include_time
        self.observation_space = spaces.Box(-np.inf, np.inf, shape=(size,), dtype=np.float32)
        self.action_size = self.n if target == "voltage" else TASK_SIZE
        self.action_space = spaces.Box(-1.0, 1.0, shape=(self.action_size,), dtype=np.float32)
        self._obs: dict[str, np.ndarray] = {}
        self._start = True
        self._base_action = np.zeros(self.n)

    def _query_base(self, obs: dict[str, np.ndarray]) -> np.ndarray:
        action, _ = self.base.predict(obs, episode_start=np.array([self._start]), deterministic=True)
        return np.asarray(action, dtype=np.float64).reshape(self.n)  # the env gets exactly this

    def command(
        self, obs: dict[str, np.ndarray], a: np.ndarray, base_action: np.ndarray, query: Any
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(command, base action, residual)`` for the clipped agent action ``a`` on ``obs``, single or batched:
        ``base_action`` (the base's on ``obs``) plus the voltage residual, or the base (``query``) on the shifted
        reference; the one rule of this wrapper, :class:`SpatialResidualSB3VecEnv` and :class:`SpatialResidualAgent`."""
        t = np.asarray(obs["time"], dtype=float)[..., 0]
        residual = self.scale * np.asarray(fade(t, self.fade_out))[..., None] * a  # V or m/s
        if self.target == "voltage":
            return base_action + residual / self.max_voltage, base_action, residual
        base = query(shifted_reference(obs, residual))
        return base, base, residual

    def _observe(self, obs: dict[str, np.ndarray], start: bool) -> np.ndarray:
        """Keep ``obs``; a voltage residual queries the base on it now (once per observation)."""
        self._obs, self._start = obs, start
        if self.target == "voltage":
            self._base_action = self._query_base(obs)
        return spatial_agent_observation(obs, self.keys, self._base_action, self.include_base_action, self.include_time)

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        obs, info = self.env.reset(seed=seed, options=options)
        self.base.reset()
        return self._observe(obs, start=True), info

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        a = np.asarray(action, dtype=np.float64)
        if a.shape != (self.action_size,) or not np.all(np.isfinite(a)):
            raise ValueError(f"action must be {self.action_size} finite numbers, got {action!r}")
        a = np.clip(a, -1.0, 1.0)
        command, self._base_action, residual = self.command(self._obs, a, self._base_action, self._query_base)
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

    def batched_policy(self, agent: Any, num_envs: int) -> SpatialResidualAgent:
        """``agent`` (on this wrapper's observations) with this residual over batches of the Dict observation:
        what ``ffarm score`` runs on a spatial vector env (:func:`ffarm.evaluation.batched.batched_policy`)."""
        return SpatialResidualAgent(self, agent, num_envs)


class SpatialResidualAgent(BatchedAgent):
    """:meth:`SpatialResidualWrapper.batched_policy`: the wrapper's arithmetic over a batch, as a policy on the
    environment inside it, its base one batched controller of ``num_envs`` rows (each row's numbers those of the
    wrapper on one environment, ``tests/test_spatial_training.py``)."""

    def __init__(self, wrapper: SpatialResidualWrapper, agent: Any, num_envs: int) -> None:
        from ffarm.control.spatial import make_spatial_baseline

        super().__init__(agent, (wrapper.action_size,))
        self.wrapper = wrapper
        core: Any = wrapper.env.unwrapped
        self.base = make_spatial_baseline(wrapper.base_name, core, n_envs=num_envs, **wrapper.base_kwargs)

    def reset(self) -> None:
        super().reset()
        self.base.reset()

    def predict(
        self,
        observation: dict[str, np.ndarray],
        state: Any = None,
        episode_start: Any = None,
        deterministic: bool = True,
    ) -> tuple[np.ndarray, None]:
        w, start = self.wrapper, starts(observation, episode_start)
        # a velocity residual's agent sees no base action (the wrapper refuses include_base_action there)
        base_action = self._query_base(observation, start) if w.target == "voltage" else np.zeros((len(start), w.n))
        agent_obs = spatial_agent_observation(observation, w.keys, base_action, w.include_base_action, w.include_time)
        a = self.ask_finite(agent_obs, start, deterministic)
        command, _, _ = w.command(observation, np.clip(a, -1.0, 1.0), base_action, lambda o: self._query_base(o, start))
        return command, None

    def _query_base(self, observation: dict[str, np.ndarray], start: np.ndarray) -> np.ndarray:
        action, _ = self.base.predict(observation, episode_start=start, deterministic=True)
        return np.asarray(action, dtype=np.float64)


def make_spatial_vector(n_envs: int, **kwargs: Any) -> FreeFloatingArm3DVectorEnv:
    """The ``SAME_STEP`` batch of ``n_envs`` spatial environments of ``kwargs`` (a scenario's and overrides)."""
    return FreeFloatingArm3DVectorEnv(n_envs, autoreset_mode=AutoresetMode.SAME_STEP, **kwargs)


class SpatialResidualSB3VecEnv(BatchVecEnv):
    """SB3 ``VecEnv`` of :class:`SpatialResidualWrapper` agents on one batch (``venv``, a
    :class:`FreeFloatingArm3DVectorEnv` in ``SAME_STEP`` mode), the base one batched controller: the rows are a
    ``DummyVecEnv`` of ``SpatialResidualWrapper(FreeFloatingArm3DEnv)``'s (``tests/test_spatial_training.py``)
    but for ``terminal_observation``, which carries the base's command of the period before the last (the
    batched base cannot be queried for one row without advancing the others). Seeds given to ``seed(s)``
    apply at the next ``reset()``, row ``i`` getting ``s + i``, as for ``DummyVecEnv``."""

    def __init__(self, venv: FreeFloatingArm3DVectorEnv, base: str = "dsc", **wrapper_kwargs: Any) -> None:
        from ffarm.control.spatial import make_spatial_baseline

        if not isinstance(venv, FreeFloatingArm3DVectorEnv) or venv.autoreset_mode is not AutoresetMode.SAME_STEP:
            raise TypeError(f"venv must be a FreeFloatingArm3DVectorEnv in SAME_STEP autoreset mode, got {venv!r}")
        self.venv = venv
        self.wrapper = SpatialResidualWrapper(venv.template, base=base, **wrapper_kwargs)  # checks; never stepped
        super().__init__(venv.num_envs, self.wrapper.observation_space, self.wrapper.action_space)
        self.base = make_spatial_baseline(base, venv, n_envs=venv.num_envs, **(wrapper_kwargs.get("base_kwargs") or {}))
        self._actions = np.zeros((venv.num_envs, self.wrapper.action_size))
        self._obs: dict[str, np.ndarray] = {}
        self._start = np.ones(venv.num_envs, dtype=bool)
        self._base_action = np.zeros((venv.num_envs, venv.n))

    def _query_base(self, obs: dict[str, np.ndarray]) -> np.ndarray:
        action, _ = self.base.predict(obs, episode_start=self._start, deterministic=True)
        return np.asarray(action, dtype=np.float64)

    def _observe(self, obs: dict[str, np.ndarray], start: np.ndarray) -> np.ndarray:
        w = self.wrapper
        self._obs, self._start = obs, start
        if w.target == "voltage":
            self._base_action = self._query_base(obs)
        return spatial_agent_observation(obs, w.keys, self._base_action, w.include_base_action, w.include_time)

    def reset(self) -> np.ndarray:
        obs = self._reset_venv()
        self.base.reset()
        return self._observe(obs, np.ones(self.num_envs, dtype=bool))

    def step_wait(self) -> VecEnvStepReturn:
        w, n = self.wrapper, self.num_envs
        actions = np.asarray(self._actions, dtype=np.float64)
        if actions.shape != (n, w.action_size) or not np.all(np.isfinite(actions)):
            raise ValueError(f"actions must be finite, of shape ({n}, {w.action_size}), got {actions!r}")
        a = np.clip(actions, -1.0, 1.0)
        command, self._base_action, _ = w.command(self._obs, a, self._base_action, self._query_base)
        last_base = self._base_action
        obs, reward, terminated, truncated, info = self.venv.step(command)
        done = terminated | truncated
        # A finished row's info holds its next episode's reset values; its last step's are in final_info.
        error = info["tracking_error"]
        if done.any():
            error = np.where(done, info["final_info"]["tracking_error"], error)
        penalty, log_error = shaping_terms(a, error, w.residual_penalty, w.log_error_weight, w.log_error_scale)
        infos: list[dict[str, Any]] = [{} for _ in range(n)]
        for i in np.flatnonzero(done):
            final = {key: value[None] for key, value in info["final_obs"][i].items()}
            infos[i]["terminal_observation"] = spatial_agent_observation(
                final, w.keys, last_base[i : i + 1], w.include_base_action, w.include_time
            )[0]
            infos[i]["TimeLimit.truncated"] = bool(truncated[i] and not terminated[i])
        observation = self._observe(obs, done)
        return observation, (reward - penalty - log_error).astype(np.float32), done, infos

    def get_attr(self, attr_name: str, indices: VecEnvIndices = None) -> list[Any]:
        return [getattr(self.wrapper, attr_name)] * self._count(indices)


__all__ = [
    "check_spatial_run",
    "SpatialResidualAgent",
    "SpatialResidualSB3VecEnv",
    "SpatialResidualWrapper",
    "make_spatial_vector",
    "spatial_flat",
]
