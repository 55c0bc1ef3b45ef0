"""The native vector environment of the spatial robot: ``num_envs`` copies of ``FreeFloatingArm3D-v0`` in one batch.

``gym.make_vec("FreeFloatingArm3D-v0", num_envs=N, vectorization_mode="vector_entry_point")`` advances every
sub-environment with one call of the compiled step (:mod:`ffarm.environments.spatial_batch`, over numba's threads
for large ``N``): no Python loop over environments on the step path. The keyword arguments are the single
environment's (:class:`~ffarm.environments.spatial.FreeFloatingArm3DEnv`), except that ``true_params`` may also be
a sequence of ``num_envs`` parameter sets, one per row (e.g. a spread of masses).

Equivalence with single environments: sub-environment ``i`` reset with seed ``s_i`` (``reset(seed=s)`` gives
``s_i = s + i``, or pass a list) has its own ``numpy.random.Generator``, seeded as ``FreeFloatingArm3DEnv.reset(seed=s_i)``
seeds ``np_random``, and draws its start offsets from it alike; a row runs the very code a single environment runs
(a one-row batch), so its observations, rewards, terminations and infos are those of ``SyncVectorEnv`` over single
environments with the same seeds and actions, bit for bit (tests/test_spatial_vector_env.py, over episodes with
terminations and autoresets).

Autoreset (Gymnasium 1.x), ``metadata["autoreset_mode"]``, as :mod:`ffarm.environments.vector`: ``NEXT_STEP``
(default, as ``SyncVectorEnv``), ``SAME_STEP`` (``info["final_obs"]`` and ``info["final_info"]``) or ``DISABLED``
(``reset(options={"reset_mask": mask})``). Infos have Gymnasium's vector layout, an array per key and its mask
``info["_key"]``; after a step every mask is True. No array returned is written again by a later call.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium.utils import seeding
from gymnasium.vector import AutoresetMode
from gymnasium.vector.utils import batch_space

from ffarm.checks import number
from ffarm.environments.batch import actions_array
from ffarm.environments.spatial import FreeFloatingArm3DEnv, check_params, observation
from ffarm.environments.spatial_batch import STEP_BAD_ACTION, SpatialBatch, info_values, observation_slices
from ffarm.environments.vector import _autoreset_mode, reset_mask, reset_seeds, sub_generator
from ffarm.physics.layout import NOT_DONE
from ffarm.physics.spatial.params import SpatialPlantParams


class FreeFloatingArm3DVectorEnv(gym.vector.VectorEnv):
    """``num_envs`` spatial sub-environments configured by the keyword arguments of
    :class:`~ffarm.environments.spatial.FreeFloatingArm3DEnv` (its template, ``self.template``, holds the
    nominal model: ``nominal_params``, ``nominal_plant``). Observations are the single environment's Dict with a
    leading batch axis; actions ``(num_envs, n_joints)``. ``max_episode_steps`` truncates earlier than
    ``duration`` (``gym.make_vec`` passes the id's registered 2000; None or -1: ``duration`` only); a termination
    is charged to ``duration``'s horizon, as in the single environment. The single environment's per-episode
    draws of the plant and start, ``base_spin``, ``param_spread`` and ``payload``, are refused (not batched yet)."""

    metadata = {"autoreset_mode": AutoresetMode.NEXT_STEP, "render_modes": []}

    def __init__(
        self,
        num_envs: int = 1,
        autoreset_mode: AutoresetMode | str = AutoresetMode.NEXT_STEP,
        max_episode_steps: int | None = None,
        **kwargs: Any,
    ) -> None:
        if isinstance(num_envs, bool) or not isinstance(num_envs, (int, np.integer)) or num_envs < 1:
            raise ValueError(f"num_envs must be a positive integer, got {num_envs!r}")
        if kwargs.get("render_mode") is not None:
            raise ValueError("the vector environment does not render; make a single environment to render")
        kwargs.pop("render_mode", None)
        drawn = [key for key in ("base_spin", "param_spread", "payload") if np.any(kwargs.get(key) or 0.0)]
        if drawn:  # the single environment's per-episode plant and start are not batched yet
            raise ValueError(
                f"the vector environment does not take {', '.join(drawn)} yet; use "
                "gym.make_vec(..., vectorization_mode='sync') of single environments"
            )
        self.num_envs = int(num_envs)
        self.autoreset_mode = _autoreset_mode(autoreset_mode)
        self.metadata = {**self.metadata, "autoreset_mode": self.autoreset_mode}
        rows = kwargs.pop("true_params", "true")
        if isinstance(rows, Sequence) and not isinstance(rows, str):
            if len(rows) != self.num_envs:
                raise ValueError(f"true_params must be one parameter set or {self.num_envs}, got {len(rows)}")
            self.template = FreeFloatingArm3DEnv(true_params=rows[0], **kwargs)
            params = [check_params(p, self.template.n, f"true_params[{i}]") for i, p in enumerate(rows)]
        else:
            self.template = FreeFloatingArm3DEnv(true_params=rows, **kwargs)
            params = [self.template.true_params] * self.num_envs
        t = self.template
        self.n, self.dt, self.max_voltage = t.n, t.dt, t.max_voltage  # the controllers' (make_spatial_baseline)
        self.max_steps = t.max_steps
        if max_episode_steps is not None and max_episode_steps != -1:
            limit = int(number("max_episode_steps", max_episode_steps, low=1, integer=True))
            self.max_steps = min(self.max_steps, limit)
        self.single_observation_space = t.observation_space
        self.single_action_space = t.action_space
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self.batch = SpatialBatch(params, self.num_envs, t.trajectory, t.settings())
        self._slices = observation_slices(self.n)
        self.true_params: list[SpatialPlantParams] = params
        self._rngs: list[np.random.Generator | None] = [None] * self.num_envs
        self._autoreset = np.zeros(self.num_envs, dtype=np.bool_)

    @property
    def nominal_params(self) -> SpatialPlantParams:
        return self.template.nominal_params

    @property
    def nominal_plant(self) -> Any:
        """The nominal model's plant (:attr:`FreeFloatingArm3DEnv.nominal_plant`): all a controller may use."""
        return self.template.nominal_plant

    def sub_rng(self, i: int) -> np.random.Generator:
        """Sub-environment ``i``'s generator (created unseeded on first use, as ``gym.Env.np_random``)."""
        return sub_generator(self._rngs, i)

    def reset(self, *, seed: int | list[int | None] | None = None, options: dict | None = None):
        """Reset all sub-environments, or those of ``options["reset_mask"]``; an int ``seed`` seeds row ``i``
        with ``seed + i``, a list gives each row its own (None: keep drawing from its generator)."""
        seeds = reset_seeds(seed, self.num_envs)
        options = {} if options is None else dict(options)
        mask = reset_mask(options, self.num_envs)
        if options:
            raise ValueError(f"reset takes no options but reset_mask, got {sorted(options)}")
        super().reset(seed=seed if isinstance(seed, int) else None)
        rows = np.flatnonzero(mask)
        for i in rows:
            if seeds[i] is not None:
                self._rngs[i], _ = seeding.np_random(seeds[i])
        self._reset_rows(rows)
        self._autoreset[rows] = False
        return self._observation(), self._info(mask.copy())

    def _reset_rows(self, rows: np.ndarray) -> None:
        t = self.template
        noise = t.joint_angle_noise
        states = [
            t.plant.state(t.initial_joint_pos + self.sub_rng(int(i)).uniform(-noise, noise, self.n)) for i in rows
        ]
        self.batch.reset_rows(rows, np.array(states).reshape(len(rows), -1))

    def step(self, actions: np.ndarray):
        """Advance every sub-environment by one control period (see the module's autoreset notes)."""
        actions = actions_array(actions, (self.num_envs, self.n), "actions")
        resetting = self._autoreset if self.autoreset_mode is AutoresetMode.NEXT_STEP else np.zeros(self.num_envs, bool)
        b = self.batch
        if b.step(actions, ~resetting) == STEP_BAD_ACTION:
            raise ValueError("actions must be finite normalized voltages in every row stepped")
        codes = np.where(resetting, NOT_DONE, b.codes)
        terminated = codes != NOT_DONE
        truncated = ~resetting & ~terminated & (b.steps >= self.max_steps)
        done = terminated | truncated
        step_info = info_values(b.aux, self.n)
        rewards = step_info["reward_tracking"] + step_info["reward_voltage"] + step_info["reward_termination"]
        rewards[resetting] = 0.0
        extra: dict[str, Any] = {}
        if self.autoreset_mode is AutoresetMode.SAME_STEP:
            if done.any():
                last, last_info = self._observation(), self._info(done.copy(), codes)
                final_obs = np.full(self.num_envs, None, dtype=object)
                for i in np.flatnonzero(done):
                    final_obs[i] = {key: value[i] for key, value in last.items()}
                extra = {"final_obs": final_obs, "_final_obs": done.copy()}
                extra.update({"final_info": last_info, "_final_info": done.copy()})
            resetting = done
        rows = np.flatnonzero(resetting)
        if len(rows):
            self._reset_rows(rows)
            codes = np.where(resetting, NOT_DONE, codes)
        self._autoreset = done if self.autoreset_mode is AutoresetMode.NEXT_STEP else np.zeros(self.num_envs, bool)
        info = self._info(np.ones(self.num_envs, dtype=np.bool_), codes)
        info.update(extra)
        return self._observation(), rewards, terminated, truncated, info

    def _observation(self) -> dict[str, np.ndarray]:
        return observation(self.batch.obs, self._slices)

    def _info(self, mask: np.ndarray, codes: np.ndarray | None = None) -> dict[str, Any]:
        """Gymnasium's vector info of the batch's rows, every key masked by ``mask`` (other rows zero)."""
        values: dict[str, np.ndarray] = info_values(np.where(mask[:, None], self.batch.aux, 0.0), self.n)
        values["time"] = np.where(mask, self.batch.steps * self.dt, 0.0)
        codes = self.batch.codes if codes is None else codes
        values["termination_code"] = np.where(mask, codes, NOT_DONE).astype(np.int64)
        info: dict[str, Any] = {}
        for key, value in values.items():
            info[key], info[f"_{key}"] = value, mask
        return info
