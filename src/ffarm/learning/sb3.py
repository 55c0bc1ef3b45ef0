"""Stable-Baselines3 on the native vector environment: :class:`FreeFloatingArmSB3VecEnv`.

SB3 algorithms take a ``stable_baselines3.common.vec_env.VecEnv``. This adapter presents a
:class:`ffarm.environments.vector.FreeFloatingArmVectorEnv` as one, so SB3 trains on batches of
thousands of environments without a Python loop over them::

    from stable_baselines3 import PPO
    from ffarm.learning.sb3 import make_sb3_vec_env

    venv = make_sb3_vec_env("FreeFloatingArm-v0", n_envs=64)
    PPO("MlpPolicy", venv).learn(100_000)

It follows SB3's ``VecEnv`` contract as ``DummyVecEnv`` implements it for single Gymnasium
environments:

* observations are the flat ``float32`` view of :func:`ffarm.environments.wrappers.flatten_observation`
  (``FlatObservation``'s 25 features; 14 on a positions-only observation), rewards ``float32``,
  ``dones = terminated | truncated``;
* a finished environment is reset within the same step (the vector env runs in Gymnasium's
  ``SAME_STEP`` autoreset mode): the returned observation is the new episode's first, and
  its info holds ``"terminal_observation"`` (the flat last observation of the episode) and
  ``"TimeLimit.truncated"`` (True when the episode ended by the time limit and not by a
  termination, which off-policy algorithms use to bootstrap);
* seeds given with ``seed(s)`` apply at the next ``reset()``, environment ``i`` getting
  ``s + i``, exactly as for ``DummyVecEnv``: the adapter then reproduces ``DummyVecEnv`` of
  ``FlatObservation(gym.make(env_id))`` environments step for step (``tests/test_vector_env.py``).

``repeat > 1`` holds each action for ``repeat`` control periods, as
``ActionRepeat(FlatObservation(env), repeat)`` does (rewards summed over the periods), except
that an episode which ends within a held action starts its next episode at once and runs zero
voltage until the agent step ends (a batch steps all its rows together). ``log_error_weight``
subtracts the training-only term ``w log(1 + ||x - x_d|| / log_error_scale)`` per period, as the
residual wrapper's does (:func:`ffarm.learning.residual.shaping_terms`).

Per-environment infos are otherwise empty dicts, since building a full info dict per
environment and step would be the Python loop the adapter exists to avoid; ``info_keys``
copies chosen keys of the single environment's info (e.g. ``("tracking_error",)``) into every
info dict, at that cost. SB3's ``VecMonitor`` adds episode statistics as usual.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from gymnasium.vector import AutoresetMode
from stable_baselines3.common.vec_env.base_vec_env import VecEnv, VecEnvIndices, VecEnvStepReturn

from ffarm.environments.vector import FreeFloatingArmVectorEnv
from ffarm.environments.wrappers import check_repeat, flat_size, flatten_observation


def _check_batch(venv: Any) -> FreeFloatingArmVectorEnv:
    """``venv`` if it is a :class:`FreeFloatingArmVectorEnv` in ``SAME_STEP`` autoreset mode, else an error."""
    if not isinstance(venv, FreeFloatingArmVectorEnv):
        raise TypeError(f"venv must be a FreeFloatingArmVectorEnv, got {type(venv).__name__}")
    if venv.autoreset_mode is not AutoresetMode.SAME_STEP:
        raise ValueError(
            f"venv must use autoreset_mode SAME_STEP (SB3 resets within the step), got {venv.autoreset_mode}"
        )
    return venv


class BatchVecEnv(VecEnv):
    """What the SB3 ``VecEnv``'s over one batch (``self.venv``, a Gymnasium vector env) share: the seeds of
    ``seed()`` applied at the next reset, the held actions, and attribute access (one configuration)."""

    venv: Any
    _actions: np.ndarray

    def _reset_venv(self) -> dict[str, np.ndarray]:
        """Reset the vector env with the seeds given to ``seed()``; its Dict observation."""
        if any(self._options):
            raise ValueError(f"{type(self).__name__} does not take reset options")
        seeds = None if all(s is None for s in self._seeds) else list(self._seeds)
        obs, _ = self.venv.reset(seed=seeds)
        self.reset_infos = [{} for _ in range(self.num_envs)]
        self._reset_seeds()
        self._reset_options()
        return obs

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = np.asarray(actions)

    def close(self) -> None:
        self.venv.close()

    # ------------------------------------------------------------------------------------------
    # Attribute access: every sub-environment shares the vector environment's configuration.
    def _count(self, indices: VecEnvIndices) -> int:
        return len(list(self._get_indices(indices)))  # SB3 types the indices Iterable

    def get_attr(self, attr_name: str, indices: VecEnvIndices = None) -> list[Any]:
        return [getattr(self.venv, attr_name)] * self._count(indices)

    def set_attr(self, attr_name: str, value: Any, indices: VecEnvIndices = None) -> None:
        raise NotImplementedError("the sub-environments share one configuration; build a new vector env to change it")

    def env_method(
        self, method_name: str, *method_args: Any, indices: VecEnvIndices = None, **method_kwargs: Any
    ) -> list[Any]:
        raise NotImplementedError("the sub-environments are rows of one batch, not objects with methods")

    def env_is_wrapped(self, wrapper_class: type[gym.Wrapper], indices: VecEnvIndices = None) -> list[bool]:
        return [False] * self._count(indices)


class FreeFloatingArmSB3VecEnv(BatchVecEnv):
    """An SB3 ``VecEnv`` over ``venv``, a :class:`FreeFloatingArmVectorEnv` in ``SAME_STEP`` autoreset mode.

    ``info_keys``: keys of the single environment's step info to copy into each
    environment's info dict (costs a Python loop over environments per step). ``repeat``:
    control periods per agent step; ``log_error_weight``, ``log_error_scale`` (m): the
    training-only reward term (module docstring).
    """

    def __init__(
        self,
        venv: gym.vector.VectorEnv,
        info_keys: Sequence[str] = (),
        repeat: int = 1,
        log_error_weight: float = 0.0,
        log_error_scale: float = 0.01,
    ) -> None:
        venv = _check_batch(venv)
        self.venv = venv
        self.info_keys = tuple(info_keys)
        self.repeat = check_repeat(repeat)  # ActionRepeat's check
        if not (log_error_weight >= 0 and log_error_scale > 0):
            raise ValueError(
                f"log_error_weight must be >= 0 and log_error_scale > 0 (m), got {log_error_weight!r}, "
                f"{log_error_scale!r}"
            )
        self.log_error_weight, self.log_error_scale = float(log_error_weight), float(log_error_scale)
        assert isinstance(venv.single_observation_space, spaces.Dict)  # the default observation_format
        observation_space = spaces.Box(
            -np.inf, np.inf, shape=(flat_size(venv.single_observation_space),), dtype=np.float32
        )
        super().__init__(venv.num_envs, observation_space, venv.single_action_space)
        self._actions = np.zeros((venv.num_envs, 2))

    # ------------------------------------------------------------------------------------------
    def reset(self) -> np.ndarray:
        return flatten_observation(self._reset_venv())

    def step_wait(self) -> VecEnvStepReturn:
        actions = np.asarray(self._actions, dtype=np.float64)
        acting = np.ones(self.num_envs, dtype=bool)  # rows still in the episode this agent step began in
        rewards = np.zeros(self.num_envs, dtype=np.float32)
        infos: list[dict[str, Any]] = [{} for _ in range(self.num_envs)]
        for _ in range(self.repeat):
            obs, reward, terminated, truncated, info = self.venv.step(np.where(acting[:, None], actions, 0.0))
            ended = (terminated | truncated) & acting
            if self.log_error_weight:
                from ffarm.learning.residual import shaping_terms

                done = terminated | truncated  # a finished row's last step is in final_info
                error = (
                    np.where(done, info["final_info"]["tracking_error"], info["tracking_error"])
                    if done.any()
                    else info["tracking_error"]
                )
                reward = reward - shaping_terms(actions, error, 0.0, self.log_error_weight, self.log_error_scale)[1]
            rewards += np.where(acting, reward, 0.0)
            infos = [
                row if act else kept
                for row, act, kept in zip(self._infos(terminated, truncated, info, ended), acting, infos)
            ]
            acting &= ~ended
            if not acting.any():
                break
        return flatten_observation(obs), rewards, ~acting, infos

    def _infos(
        self, terminated: np.ndarray, truncated: np.ndarray, info: dict[str, Any], ended: np.ndarray
    ) -> list[dict[str, Any]]:
        """One period's SB3 info dicts: ``info_keys``, and for the ``ended`` rows the terminal
        observation and whether the time limit (not a termination) ended the episode."""
        infos: list[dict[str, Any]] = [{} for _ in range(self.num_envs)]
        for key in self.info_keys:
            if key in info:
                for i in np.flatnonzero(info[f"_{key}"]):
                    infos[i][key] = info[key][i]
        for i in np.flatnonzero(ended):
            infos[i]["terminal_observation"] = flatten_observation(info["final_obs"][i])
            infos[i]["TimeLimit.truncated"] = bool(truncated[i] and not terminated[i])
            for key in self.info_keys:  # the finished episode's last step, not the new one's reset
                infos[i][key] = info["final_info"][key][i]
        return infos


def make_sb3_vec_env(
    env_id: str = "FreeFloatingArm-v0", n_envs: int = 1, info_keys: Sequence[str] = (), **kwargs: Any
) -> FreeFloatingArmSB3VecEnv:
    """An SB3 ``VecEnv`` of ``n_envs`` environments of the registered ``env_id`` (``kwargs`` override its spec)."""
    venv = gym.make_vec(
        env_id,
        num_envs=n_envs,
        vectorization_mode="vector_entry_point",
        autoreset_mode=AutoresetMode.SAME_STEP,
        **kwargs,
    )
    return FreeFloatingArmSB3VecEnv(venv.unwrapped, info_keys)


class ResidualSB3VecEnv(FreeFloatingArmSB3VecEnv):
    """SB3 ``VecEnv`` of residual agents on one batch: ``DummyVecEnv`` of
    ``ActionRepeat(ResidualWrapper(env, base, ...), repeat)`` environments (voltage or
    velocity residual), without the Python loop over them.

    ``venv`` is a :class:`FreeFloatingArmVectorEnv` in ``SAME_STEP`` autoreset mode; the base
    policy is one batched ``make_baseline(base, venv.nominal_model, n_envs=num_envs)``;
    ``wrapper_kwargs`` are :class:`ffarm.learning.residual.ResidualWrapper`'s (checked by it) and
    ``repeat`` is :class:`ffarm.environments.wrappers.ActionRepeat`'s. Observations, rewards and dones are
    those of the ``DummyVecEnv`` (``tests/test_vector_env.py``), with two differences, both at
    the end of an episode:

    * an episode that ends within a held action (a termination, or a horizon that is not a
      multiple of ``repeat``) starts its next episode at once, and that episode's first
      periods until the agent step ends run the base controller alone;
    * ``terminal_observation`` carries the base's command of the period before the last
      (the batched base cannot be queried for one row without advancing all the others).
    """

    def __init__(self, venv: gym.vector.VectorEnv, base: str = "dsc", repeat: int = 1, **wrapper_kwargs: Any) -> None:
        from ffarm.control import make_baseline
        from ffarm.environments.arm import FreeFloatingArmEnv
        from ffarm.learning.residual import ResidualWrapper

        if not isinstance(base, str):
            raise ValueError(f"base must be the name of a shipped baseline (a batched controller), got {base!r}")
        venv = _check_batch(venv)
        # One env of the batch's configuration, wrapped as a DummyVecEnv's would be: the wrappers
        # validate their arguments and define the agent's spaces (it is never stepped). Built
        # before VecEnv.__init__, which reads render_mode through get_attr, i.e. the wrapper.
        env = FreeFloatingArmEnv.from_config(venv.config)
        self.wrapper = ResidualWrapper(env, base=base, **wrapper_kwargs)
        super().__init__(venv, repeat=repeat)  # checks repeat
        self.observation_space = self.wrapper.observation_space
        self.base = make_baseline(
            base, venv.nominal_model, n_envs=venv.num_envs, **(wrapper_kwargs.get("base_kwargs") or {})
        )
        self._base_action = np.zeros((venv.num_envs, 2))
        self._obs: dict[str, np.ndarray] = {}
        self._start = np.ones(venv.num_envs, dtype=bool)

    def _query_base(self, obs: dict[str, np.ndarray]) -> np.ndarray:
        action, _ = self.base.predict(obs, episode_start=self._start, deterministic=True)
        return np.asarray(action, dtype=np.float64)

    def _observe(self, obs: dict[str, np.ndarray], start: np.ndarray) -> np.ndarray:
        from ffarm.learning.residual import agent_observation

        self._obs, self._start = obs, start
        if self.wrapper.target == "voltage":
            self._base_action = self._query_base(obs)
        return agent_observation(obs, self._base_action, self.wrapper.include_base_action, self.wrapper.include_time)

    # ------------------------------------------------------------------------------------------
    def reset(self) -> np.ndarray:
        obs = self._reset_venv()
        self.base.reset()
        return self._observe(obs, np.ones(self.num_envs, dtype=bool))

    def step_wait(self) -> VecEnvStepReturn:
        from ffarm.learning.residual import agent_observation, fade, shaping_terms, shifted_reference

        w, n = self.wrapper, self.num_envs
        actions = np.asarray(self._actions, dtype=np.float64)  # as the single wrapper takes them
        if actions.shape != (n, 2) or not np.all(np.isfinite(actions)):
            raise ValueError(f"actions must be finite, of shape ({n}, 2), got {actions!r}")
        a = np.clip(actions, -1.0, 1.0)
        acting = np.ones(n, dtype=bool)  # rows still in the episode this agent step began in
        rewards = np.zeros(n)
        infos: list[dict[str, Any]] = [{} for _ in range(n)]
        for _ in range(self.repeat):
            residual = np.where(acting[:, None], w.scale * fade(self._obs["time"][:, 0], w.fade_out)[:, None] * a, 0.0)
            last_base = self._base_action
            if w.target == "voltage":
                command = last_base + residual / w.max_voltage
            else:
                self._base_action = command = self._query_base(shifted_reference(self._obs, residual))
            obs, reward, terminated, truncated, info = self.venv.step(command)
            done = terminated | truncated
            # A finished row's info holds its next episode's reset values; its last step's are in final_info.
            error = (
                np.where(done, info["final_info"]["tracking_error"], info["tracking_error"])
                if done.any()
                else info["tracking_error"]
            )
            penalty, log_error = shaping_terms(a, error, w.residual_penalty, w.log_error_weight, w.log_error_scale)
            rewards += np.where(acting, reward - penalty - log_error, 0.0)
            for i in np.flatnonzero(done & acting):
                final = {key: value[None] for key, value in info["final_obs"][i].items()}
                infos[i]["terminal_observation"] = agent_observation(
                    final, last_base[i : i + 1], w.include_base_action, w.include_time
                )[0]
                infos[i]["TimeLimit.truncated"] = bool(truncated[i] and not terminated[i])
            acting &= ~done
            observation = self._observe(obs, done)
            if not acting.any():
                break
        dones = np.array(["terminal_observation" in info for info in infos])
        return observation, rewards.astype(np.float32), dones, infos

    def get_attr(self, attr_name: str, indices: VecEnvIndices = None) -> list[Any]:
        return [getattr(self.wrapper, attr_name)] * self._count(indices)


__all__ = ["BatchVecEnv", "FreeFloatingArmSB3VecEnv", "ResidualSB3VecEnv", "make_sb3_vec_env"]
