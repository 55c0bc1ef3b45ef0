"""The native vector environment: ``num_envs`` copies of ``FreeFloatingArm`` in one batch.

``gym.make_vec("FreeFloatingArm-v0", num_envs=N, vectorization_mode="vector_entry_point")``
(every scenario of ``envs/`` registers this class as its ``vector_entry_point``) advances all
sub-environments with one call of the compiled kernel, over numba's threads for large ``N``:
no Python loop over environments on the step path.

Equivalence with single environments: sub-environment ``i`` reset with seed ``s_i`` (``reset(seed=s)``
gives ``s_i = s + i``, or pass a list) has its own ``numpy.random.Generator``, seeded exactly as
``FreeFloatingArmEnv.reset(seed=s_i)`` seeds ``np_random``, and draws from it in the same order
(parameter factors, initial joint offsets, observation noise): its observations, rewards,
terminations and infos are those of a single environment with the same seed and actions
(``tests/test_vector_env.py`` checks it over full episodes). On a mixture
(:mod:`ffarm.environments.mixture`) each row draws its member from its generator at each of its
resets, first, and ``info["member"]`` is every row's member (its index in ``config.mixture``).

Autoreset (Gymnasium 1.x, https://farama.org/Vector-Autoreset-Mode), ``metadata["autoreset_mode"]``:

* ``NEXT_STEP`` (default, as ``SyncVectorEnv``): the step after a sub-environment terminated
  or truncated resets it instead of stepping it; its action is ignored and it returns the
  reset observation, reward 0, ``terminated = truncated = False`` and the reset info.
* ``SAME_STEP``: a finished sub-environment is reset within the step that finished it; the
  step returns the reset observation, ``info["final_obs"]`` (object array, the last
  observation where ``info["_final_obs"]``) and ``info["final_info"]``.
* ``DISABLED``: nothing is reset automatically; call ``reset(options={"reset_mask": mask})``.

Infos have Gymnasium's vector layout: an array per key with a boolean mask ``info["_key"]``
(the same arrays and masks ``SyncVectorEnv`` builds from the single environments' infos). Every
key is there after every step and reset, one dtype and shape each, all numbers
(``termination_code``: ``int64``, ``ffarm.TERMINATION_REASONS``);
after a step every mask is True (a row reset by the autoreset returns its reset's info,
whose step quantities are zero), after a masked reset only the rows reset. No array returned (observations, rewards, flags,
infos) is written again by a later ``step`` or ``reset``: it is the caller's to keep.

Limitation: with ``obs_noise > 0`` each sub-environment's noise is drawn from its own generator
(20 numbers per step, as a single environment draws them), a Python loop over environments
that costs about a microsecond per environment and step (measured at N = 4096: 0.5 M instead of
1.3 M environment steps per second). The shipped scenarios have no observation noise.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium.utils import seeding
from gymnasium.vector import AutoresetMode
from gymnasium.vector.utils import batch_space

from ffarm.checks import number
from ffarm.environments.arm import check_reset_options
from ffarm.environments.batch import actions_array
from ffarm.environments.config import EnvConfig
from ffarm.environments.mixture import MixtureBatch, make_batch
from ffarm.environments.outputs import (
    action_space,
    check_observation_format,
    info_values,
    make_observation,
    observation_space,
)
from ffarm.physics import layout


def _autoreset_mode(value: AutoresetMode | str) -> AutoresetMode:
    """An :class:`AutoresetMode` from itself, its value (``"NextStep"``) or its name (``"next_step"``)."""
    for mode in AutoresetMode:
        if value is mode or value == mode.value or (isinstance(value, str) and value.upper() == mode.name):
            return mode
    raise ValueError(f"autoreset_mode must be one of {[m.name.lower() for m in AutoresetMode]}, got {value!r}")


def reset_seeds(seed: int | list[int | None] | None, n: int) -> list[int | None]:
    """Each of ``n`` sub-environments' seed: an int ``s`` gives row ``i`` ``s + i``, a list its own, None none."""
    seeds: list[int | None] = (
        [None] * n if seed is None else [seed + i for i in range(n)] if isinstance(seed, int) else list(seed)
    )
    if len(seeds) != n:
        raise ValueError(f"reset takes {n} seeds (one per sub-environment), got {len(seeds)}")
    return seeds


def reset_mask(options: dict, n: int) -> np.ndarray:
    """``options["reset_mask"]`` (popped) checked, or all ``n`` rows."""
    mask = options.pop("reset_mask", None)
    if mask is None:
        return np.ones(n, dtype=np.bool_)
    if not (isinstance(mask, np.ndarray) and mask.dtype == np.bool_ and mask.shape == (n,) and mask.any()):
        raise ValueError(f"options['reset_mask'] must be a boolean array of shape ({n},) with a True, got {mask!r}")
    return mask


def sub_generator(rngs: list[np.random.Generator | None], i: int) -> np.random.Generator:
    """Row ``i``'s generator in ``rngs``, created unseeded on first use (as ``gym.Env.np_random``)."""
    rng = rngs[i]
    if rng is None:
        rng, _ = seeding.np_random()
        rngs[i] = rng
    return rng


class FreeFloatingArmVectorEnv(gym.vector.VectorEnv):
    """``num_envs`` sub-environments configured by the keyword arguments of
    :class:`~ffarm.environments.arm.FreeFloatingArmEnv` (an :class:`EnvConfig`, ``self.config``).

    Observations are the single environment's Dict with a leading batch axis (``float64``
    arrays ``(num_envs, size)``); actions ``(num_envs, 2)`` in ``[-1, 1]``. ``nominal_model``
    is the configuration's; ``observation_format="flat"`` makes them the single env's flat
    ``float32`` Box, batched (``(num_envs, 25)``). ``autoreset_mode`` is an
    :class:`AutoresetMode`, its value or its name (``"same_step"``).
    ``max_episode_steps`` truncates earlier than ``duration`` (the shorter wins; None or -1: no
    limit but ``duration``, as for ``gym.make``). ``gym.make_vec`` passes the id's registered one
    (3000 for the shipped ids), as ``gym.make``'s ``TimeLimit`` truncates a single env there, so
    a longer ``duration`` needs ``max_episode_steps=round(duration / dt)`` with it.
    """

    metadata = {"autoreset_mode": AutoresetMode.NEXT_STEP, "render_modes": []}

    def __init__(
        self,
        num_envs: int = 1,
        autoreset_mode: AutoresetMode | str = AutoresetMode.NEXT_STEP,
        max_episode_steps: int | None = None,
        observation_format: str = "dict",
        **kwargs: Any,
    ) -> None:
        if isinstance(num_envs, bool) or not isinstance(num_envs, (int, np.integer)) or num_envs < 1:
            raise ValueError(f"num_envs must be a positive integer, got {num_envs!r}")
        if kwargs.get("render_mode") is not None:
            raise ValueError("the vector environment does not render; make a single environment to render")
        self.autoreset_mode = _autoreset_mode(autoreset_mode)
        self.observation_format = check_observation_format(observation_format)
        self.metadata = {**self.metadata, "autoreset_mode": self.autoreset_mode}
        kwargs.pop("render_mode", None)
        self.config = EnvConfig(**kwargs)
        self.num_envs = int(num_envs)
        self.max_steps = self.config.max_steps
        if max_episode_steps is not None and max_episode_steps != -1:
            self.max_steps = min(
                self.max_steps, int(number("max_episode_steps", max_episode_steps, low=1, integer=True))
            )
        self.nominal_model = self.config.nominal_model
        self.single_observation_space = observation_space(self.config.observation_keys, self.observation_format)
        self.single_action_space = action_space()
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self.sim = make_batch(self.config, self.num_envs)
        self.sim.set_max_steps(self.max_steps)  # the termination charge runs to this horizon
        self._noisy = any(c.obs_noise for c in self.config.members)  # steps draw from the generators
        self._rngs: list[np.random.Generator | None] = [None] * self.num_envs
        self._obs = np.zeros((self.num_envs, layout.OBS_SIZE))
        self._autoreset = np.zeros(self.num_envs, dtype=np.bool_)

    @property
    def dt(self) -> float:
        """Control period (s)."""
        return self.config.dt

    def sub_rng(self, i: int) -> np.random.Generator:
        """Sub-environment ``i``'s generator (created unseeded on first use, as ``gym.Env.np_random``)."""
        return sub_generator(self._rngs, i)

    # ------------------------------------------------------------------------------------------
    def reset(self, *, seed: int | list[int | None] | None = None, options: dict | None = None):
        """Reset all sub-environments, or those of ``options["reset_mask"]``.

        ``seed``: an int ``s`` seeds sub-environment ``i`` with ``s + i``; a list gives each
        its seed (None: keep drawing from its generator). ``options["state"]``: start states,
        ``(12,)`` for all or ``(num_envs, 12)``. ``options["member"]`` (a mixture only): each
        sub-environment's member, ``(num_envs,)`` indices into ``config.mixture``; a row given its
        member draws none, and runs exactly the episode of its member's own environment seeded alike.
        """
        n = self.num_envs
        seeds = reset_seeds(seed, n)
        options = {} if options is None else dict(options)
        mask = reset_mask(options, n)
        states: list[np.ndarray | None] = [None] * n
        if "state" in options:
            value = options.pop("state")
            try:
                given = np.asarray(value)
            except (TypeError, ValueError):  # a ragged list: refused below with the single env's message
                given = np.asarray(value, dtype=object)
            shared = given.ndim == 1
            given = np.broadcast_to(given, (n, *given.shape[-1:])) if shared else given
            if given.ndim != 2 or given.shape[0] != n:
                raise ValueError(f"options['state'] must be a 12-vector or ({n}, 12), got shape {given.shape}")
            states = [
                check_reset_options(
                    {"state": s}, self.config, "options['state']" if shared else f"options['state'][{i}]"
                )
                for i, s in enumerate(given)
            ]
        members = self._members(options.pop("member")) if "member" in options else None
        check_reset_options(options, self.config)  # anything left is unknown
        super().reset(seed=seed if isinstance(seed, int) else None)  # after the checks: a refused reset changes nothing
        rows = np.flatnonzero(mask)
        for i in rows:
            if seeds[i] is not None:
                self._rngs[i], _ = seeding.np_random(seeds[i])
        rngs = [self.sub_rng(int(i)) for i in rows]
        if members is None:
            obs, aux = self.sim.reset_rows(rows, rngs, [states[i] for i in rows])
        else:
            assert isinstance(self.sim, MixtureBatch)  # _members refuses the option off a mixture
            obs, aux = self.sim.reset_rows(rows, rngs, [states[i] for i in rows], members[rows])
        self._obs = self._obs.copy()  # the rows returned before stay as they were: they are the caller's
        self._obs[rows] = obs
        self._autoreset[rows] = False
        full_aux = np.zeros((n, layout.AUX_SIZE))
        full_aux[rows] = aux
        return self._observation(self._obs), self._info(full_aux, np.zeros(n, dtype=np.int8), mask.copy())

    def step(self, actions: np.ndarray):
        """Advance every sub-environment by one control period (see the module's autoreset notes)."""
        actions = actions_array(actions, (self.num_envs, 2), "actions")
        resetting = self._autoreset if self.autoreset_mode is AutoresetMode.NEXT_STEP else np.zeros(self.num_envs, bool)
        rngs = [self.sub_rng(i) for i in range(self.num_envs)] if self._noisy else ()
        obs, aux, codes = self.sim.step(actions, rngs, ~resetting)
        terminated = codes != layout.NOT_DONE
        truncated = ~resetting & ~terminated & (self.sim.steps >= self.max_steps)
        done = terminated | truncated
        rewards = (
            aux[:, layout.AUX_REWARD_TRACKING]
            + aux[:, layout.AUX_REWARD_VOLTAGE]
            + aux[:, layout.AUX_REWARD_TERMINATION]
        )
        rewards[resetting] = 0.0
        extra: dict[str, Any] = {}
        if self.autoreset_mode is AutoresetMode.SAME_STEP:
            if done.any():
                final_obs = np.full(self.num_envs, None, dtype=object)
                for i in np.flatnonzero(done):
                    final_obs[i] = self._observation(obs[i].copy())
                extra = {
                    "final_obs": final_obs,
                    "_final_obs": done.copy(),  # before the resets overwrite rows
                    "final_info": self._info(aux.copy(), codes, done.copy()),
                    "_final_info": done.copy(),
                }
            resetting = done
        rows = np.flatnonzero(resetting)
        if len(rows):
            obs[rows], aux[rows] = self.sim.reset_rows(rows, [self.sub_rng(int(i)) for i in rows])
            codes = np.where(resetting, layout.NOT_DONE, codes)  # a row reset returns its reset's info
        self._autoreset = done if self.autoreset_mode is AutoresetMode.NEXT_STEP else np.zeros(self.num_envs, bool)
        self._obs = obs
        info = self._info(aux, codes, np.ones(self.num_envs, dtype=np.bool_))
        info.update(extra)
        return self._observation(obs), rewards, terminated, truncated, info

    def _members(self, value: Any) -> np.ndarray:
        """``options["member"]`` checked: ``(num_envs,)`` member indices of this mixture."""
        mixture = self.config.mixture
        if mixture is None:
            raise ValueError("options['member'] picks each row's member of a mixture; this environment has no mixture")
        members = np.asarray(value)
        if members.shape != (self.num_envs,) or not np.issubdtype(members.dtype, np.integer):
            raise ValueError(
                f"options['member'] must be {self.num_envs} integer member indices (one per sub-environment), got {value!r:.80}"
            )
        if members.min() < 0 or members.max() >= len(mixture):
            raise ValueError(f"options['member'] indices must be in [0, {len(mixture) - 1}], got {value!r:.80}")
        return members.astype(np.int64)

    def _observation(self, obs: np.ndarray) -> dict[str, np.ndarray] | np.ndarray:
        return make_observation(obs, self.config.observation_keys, self.observation_format)

    def _info(self, aux: np.ndarray, codes: np.ndarray, mask: np.ndarray) -> dict[str, Any]:
        """Gymnasium's vector info from the kernel's aux rows ``aux`` (each call gets its own: the keys
        are views of it) and termination codes, every key in the rows of ``mask``; the other rows
        hold zeros, as ``SyncVectorEnv`` leaves them."""
        rows = np.flatnonzero(~mask)
        if rows.size:
            aux[rows] = 0.0
        values: dict[str, np.ndarray] = info_values(aux)
        values["termination_code"] = np.where(mask, codes, layout.NOT_DONE).astype(np.int64)
        info: dict[str, Any] = {}
        for key, value in values.items():
            info[key], info[f"_{key}"] = value, mask
        if self.config.mixture is not None:  # each row's member, read before a same-step reset draws the next
            assert isinstance(self.sim, MixtureBatch)  # make_batch's for a mixture
            info["member"] = np.where(mask, self.sim.member, 0)
            info["_member"] = mask
        return info
