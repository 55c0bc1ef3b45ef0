"""Stable-Baselines3 on the native vector environment: :class:`FreeFloatingArmSB3VecEnv`.

SB3 algorithms take a ``stable_baselines3.common.vec_env.VecEnv``. This adapter presents a
:class:`ffarm.vector_env.FreeFloatingArmVectorEnv` as one, so SB3 trains on batches of
thousands of environments without a Python loop over them::

    from stable_baselines3 import PPO
    from ffarm.sb3 import make_sb3_vec_env

    venv = make_sb3_vec_env("FreeFloatingArm-v0", n_envs=64)
    PPO("MlpPolicy", venv).learn(100_000)

It follows SB3's ``VecEnv`` contract as ``DummyVecEnv`` implements it for single Gymnasium
environments:

* observations are the flat ``float32`` view of :func:`ffarm.wrappers.flatten_observation`
  (``FlatObservation``'s 26 features), rewards ``float32``, ``dones = terminated | truncated``;
* a finished environment is reset within the same step (the vector env runs in Gymnasium's
  ``SAME_STEP`` autoreset mode): the returned observation is the new episode's first, and
  its info holds ``"terminal_observation"`` (the flat last observation of the episode) and
  ``"TimeLimit.truncated"`` (True when the episode ended by the time limit and not by a
  termination, which off-policy algorithms use to bootstrap);
* seeds given with ``seed(s)`` apply at the next ``reset()``, environment ``i`` getting
  ``s + i``, exactly as for ``DummyVecEnv``: the adapter then reproduces ``DummyVecEnv`` of
  ``FlatObservation(gym.make(env_id))`` environments step for step (``tests/test_vector_env.py``).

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

from ffarm.vector_env import FreeFloatingArmVectorEnv
from ffarm.wrappers import FLAT_SIZE, flatten_observation


class FreeFloatingArmSB3VecEnv(VecEnv):
    """An SB3 ``VecEnv`` over ``venv``, a :class:`FreeFloatingArmVectorEnv` in ``SAME_STEP`` autoreset mode.

    ``info_keys``: keys of the single environment's step info to copy into each
    environment's info dict (costs a Python loop over environments per step).
    """

    def __init__(self, venv: FreeFloatingArmVectorEnv, info_keys: Sequence[str] = ()) -> None:
        if not isinstance(venv, FreeFloatingArmVectorEnv):
            raise TypeError(f"venv must be a FreeFloatingArmVectorEnv, got {type(venv).__name__}")
        if venv.autoreset_mode is not AutoresetMode.SAME_STEP:
            raise ValueError(f"venv must use autoreset_mode SAME_STEP (SB3 resets within the step), got {venv.autoreset_mode}")
        self.venv = venv
        self.info_keys = tuple(info_keys)
        observation_space = spaces.Box(-np.inf, np.inf, shape=(FLAT_SIZE,), dtype=np.float32)
        super().__init__(venv.num_envs, observation_space, venv.single_action_space)
        self._actions = np.zeros((venv.num_envs, 2))

    # ------------------------------------------------------------------------------------------
    def reset(self) -> np.ndarray:
        if any(self._options):
            raise ValueError("FreeFloatingArmSB3VecEnv does not take reset options")
        seeds = None if all(s is None for s in self._seeds) else list(self._seeds)
        obs, _ = self.venv.reset(seed=seeds)
        self.reset_infos = [{} for _ in range(self.num_envs)]
        self._reset_seeds()
        self._reset_options()
        return flatten_observation(obs)

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = np.asarray(actions)

    def step_wait(self) -> VecEnvStepReturn:
        obs, rewards, terminated, truncated, info = self.venv.step(self._actions)
        dones = terminated | truncated
        infos: list[dict[str, Any]] = [{} for _ in range(self.num_envs)]
        for key in self.info_keys:
            if key in info:
                for i in np.flatnonzero(info[f"_{key}"]):
                    infos[i][key] = info[key][i]
        for i in np.flatnonzero(dones):
            infos[i]["terminal_observation"] = flatten_observation(info["final_obs"][i])
            infos[i]["TimeLimit.truncated"] = bool(truncated[i] and not terminated[i])
            for key in self.info_keys:  # the finished episode's last step, not the new one's reset
                infos[i][key] = info["final_info"][key][i]
        return flatten_observation(obs), rewards.astype(np.float32), dones, infos

    def close(self) -> None:
        self.venv.close()

    # ------------------------------------------------------------------------------------------
    # Attribute access: every sub-environment shares the single environment's configuration.
    def _count(self, indices: VecEnvIndices) -> int:
        return len(self._get_indices(indices))

    def get_attr(self, attr_name: str, indices: VecEnvIndices = None) -> list[Any]:
        return [getattr(self.venv.single_env, attr_name)] * self._count(indices)

    def set_attr(self, attr_name: str, value: Any, indices: VecEnvIndices = None) -> None:
        raise NotImplementedError("the sub-environments share one configuration; build a new vector env to change it")

    def env_method(self, method_name: str, *method_args: Any, indices: VecEnvIndices = None, **method_kwargs: Any) -> list[Any]:
        raise NotImplementedError("the sub-environments are rows of one batch, not objects with methods")

    def env_is_wrapped(self, wrapper_class: type[gym.Wrapper], indices: VecEnvIndices = None) -> list[bool]:
        return [False] * self._count(indices)


def make_sb3_vec_env(env_id: str = "FreeFloatingArm-v0", n_envs: int = 1, info_keys: Sequence[str] = (),
                     **kwargs: Any) -> FreeFloatingArmSB3VecEnv:
    """An SB3 ``VecEnv`` of ``n_envs`` environments of the registered ``env_id`` (``kwargs`` override its spec)."""
    venv = gym.make_vec(env_id, num_envs=n_envs, vectorization_mode="vector_entry_point",
                        autoreset_mode=AutoresetMode.SAME_STEP, **kwargs)
    return FreeFloatingArmSB3VecEnv(venv.unwrapped, info_keys)
