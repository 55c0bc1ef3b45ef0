"""The policy protocol every controller follows: SB3's ``predict`` over a batch of environments.

Every policy acts like a Stable-Baselines3 model: ``predict(observation, state=None,
episode_start=None, deterministic=True) -> (action, None)`` takes the environment's ``Dict``
observation, unbatched (each value of shape ``(k,)``, action ``(2,)``) or batched (each value
``(n_envs, k)``, action ``(n_envs, 2)``), and returns the *normalized* action ``u /
max_voltage`` as ``float32``, not clipped (the environment clips). One object serves
``n_envs`` environments, vectorized (with numpy; the DSC by default with a compiled kernel,
:mod:`ffarm.control.dsc_kernel`). A controller uses only the observation and the
:class:`~ffarm.physics.nominal.NominalModel` (``env.unwrapped.nominal_model``), never the true plant.
"""

from __future__ import annotations

import itertools
from collections.abc import Mapping
from typing import Any

import numpy as np

from ffarm.environments.sensors import VELOCITY_KEYS
from ffarm.physics.layout import OBSERVATION_KEYS
from ffarm.physics.nominal import NominalModel


class MissingObservation(ValueError):
    """A policy reads observation keys that an environment does not give (:meth:`Policy.check_observation_space`).

    ``ffarm score`` scores such a (policy, scenario) pair as failed episodes (:mod:`ffarm.evaluation.rollout`).
    """


def other_robot(what: str, spatial: bool) -> MissingObservation:
    """The error of ``what``, made for the spatial robot (``spatial``) or the planar one, built on the other's
    environment: it cannot act there, and ``ffarm score`` scores the pair as "cannot run"."""
    robots = ("FreeFloatingArm3D-v0", "FreeFloatingArm-v0")
    mine, other = robots if spatial else robots[::-1]
    return MissingObservation(f"{what} acts on {mine}, not on the observation of {other}")


def missing_keys_message(what: str, missing: list[str]) -> str:
    """The error of ``what`` (a policy) reading the absent observation keys ``missing``, with the way out for velocities."""
    text = f"{what} reads the observation key(s) {missing}, which this environment does not observe"
    if set(missing) & set(VELOCITY_KEYS):
        text += (
            "; it needs measured velocities: on a positions-only observation (observation='positions', "
            "FreeFloatingArmNoVelocity-v0) use the 'dsc-observer' baseline, the DSC fed by a velocity observer"
        )
    return text


class Policy:
    """Base class: SB3-style ``predict`` over a batch of ``n_envs`` environments.

    Subclasses implement ``_voltage(obs, start) -> volts (n, 2)`` on batched float64 arrays
    (``obs[key]`` of shape ``(n, k)``, for the keys of :attr:`observation_keys`, which must
    include ``"time"``), where ``start`` marks the environments whose episode begins at this
    observation (their internal state must be re-initialized), and ``_reset_envs(mask)``.

    An environment's episode is taken to (re)start when ``episode_start`` is true for it, at
    the first call after :meth:`reset` or construction, or when its observed ``time`` is
    smaller than at the previous call (a new episode that nobody announced).
    """

    observation_keys: tuple[str, ...] = ("time",)

    def __init__(self, model: NominalModel, n_envs: int = 1) -> None:
        if not isinstance(model, NominalModel):
            raise TypeError(f"model must be a NominalModel (env.unwrapped.nominal_model), got {type(model).__name__}")
        if isinstance(n_envs, bool) or not isinstance(n_envs, (int, np.integer)) or n_envs < 1:
            raise ValueError(f"n_envs must be a positive integer, got {n_envs!r}")
        self.model = model
        self.dt = float(model.dt)
        # Columns of each observation key in the gathered rows (see _gather).
        starts = itertools.accumulate((OBSERVATION_KEYS[k] for k in self.observation_keys), initial=0)
        self._columns = {k: slice(a, a + OBSERVATION_KEYS[k]) for k, a in zip(self.observation_keys, starts)}
        self._width = sum(OBSERVATION_KEYS[k] for k in self.observation_keys)
        self.n_envs = int(n_envs)
        # Count of actions replaced because they came out non-finite (never expected; see _act).
        self.nonfinite_actions = 0
        self._allocate(self.n_envs)

    # -- state management --------------------------------------------------------------------
    def _allocate(self, n: int) -> None:
        self.n_envs = n
        self._started = np.zeros(n, dtype=bool)
        self._last_time = np.full(n, -np.inf)

    def _reset_envs(self, mask: np.ndarray) -> None:
        """Re-initialize the internal state of the environments in ``mask`` (subclasses extend)."""

    def check_observation_space(self, space: Any) -> None:
        """:class:`MissingObservation` naming the keys of :attr:`observation_keys` that the ``Dict``
        observation ``space`` (an environment's ``observation_space``) lacks; nothing if it has them all."""
        keys = getattr(space, "spaces", None)
        if not isinstance(keys, Mapping):
            raise TypeError(
                f"{type(self).__name__} acts on the env's Dict observation, got the observation space {space}; "
                "a FlatObservation-wrapped env cannot drive this controller"
            )
        missing = [key for key in self.observation_keys if key not in keys]
        if missing:
            raise MissingObservation(missing_keys_message(type(self).__name__, missing))

    def reset(self) -> None:
        """Forget every environment's episode (call before a new episode in a plain loop)."""
        self._started[:] = False
        self._last_time[:] = -np.inf

    # -- the SB3 interface -------------------------------------------------------------------
    def predict(
        self,
        observation: dict[str, np.ndarray],
        state: Any = None,
        episode_start: np.ndarray | None = None,
        deterministic: bool = True,
    ) -> tuple[np.ndarray, None]:
        """The normalized action for ``observation`` (see the module docstring); ``state`` is unused."""
        rows, batched = self._gather(observation)
        n = rows.shape[0]
        if episode_start is not None:
            episode_start = np.asarray(episode_start, dtype=bool).reshape(-1)
            if episode_start.shape != (n,):
                raise ValueError(f"episode_start must have {n} entries, got shape {episode_start.shape}")
        if n != self.n_envs:
            # A batch of another size is only acceptable when every environment starts afresh.
            fresh = not self._started.any() or (episode_start is not None and episode_start.all())
            if not fresh:
                raise ValueError(
                    f"observation holds {n} environments but this policy tracks {self.n_envs} "
                    "mid-episode; build it with n_envs={n} or reset() it first"
                )
            self._allocate(n)
        action = self._act(rows, episode_start)
        return (action if batched else action[0]), None

    def _gather(self, observation: dict[str, np.ndarray]) -> tuple[np.ndarray, bool]:
        """The :attr:`observation_keys` of ``observation`` side by side: ``float64`` rows ``(n, width)``.

        One ``np.concatenate`` instead of a conversion per key: at one environment the
        per-call overhead is what a user's loop pays.
        """
        if not isinstance(observation, dict):
            raise TypeError(
                f"observation must be the env's Dict observation, got {type(observation).__name__}; "
                "a FlatObservation-wrapped env cannot drive this controller"
            )
        try:
            values = [observation[key] for key in self.observation_keys]
        except KeyError:
            missing = [k for k in self.observation_keys if k not in observation]
            raise KeyError(
                f"observation lacks the key(s) {missing}: {missing_keys_message(type(self).__name__, missing)}"
            ) from None
        batched = np.ndim(observation["time"]) == 2
        try:
            rows = np.concatenate(values, axis=-1, dtype=np.float64)
        except (ValueError, TypeError):
            rows = None
        if rows is not None and not batched:
            rows = rows[None]
        if rows is None or rows.ndim != 2 or rows.shape[1] != self._width:
            sizes = ", ".join(f"{k} {OBSERVATION_KEYS[k]}" for k in self.observation_keys)
            raise ValueError(
                f"observation values must be float arrays of shape (k,) or (n_envs, k) with k: {sizes}; "
                f"got shapes {[np.shape(v) for v in values]}"
            )
        return rows, batched

    def _act(self, rows: np.ndarray, episode_start: np.ndarray | None) -> np.ndarray:
        """``float32`` normalized actions ``(n, 2)`` for gathered observation rows: detect starts, then :meth:`_voltage`.

        Subclasses may replace this whole step by a compiled one (:class:`~ffarm.control.dsc.DSCController`).
        """
        obs = {key: rows[:, sl] for key, sl in self._columns.items()}
        t = obs["time"][:, 0]
        start = ~self._started | (t < self._last_time)
        if episode_start is not None:
            start |= episode_start
        if start.any():
            self._reset_envs(start)
        volts = self._voltage(obs, start)
        self._started[:] = True
        self._last_time[:] = t
        action = volts / self.model.max_voltage
        if not np.all(np.isfinite(action)):
            # Defensive only: the damped inverse and the implicit updates keep every signal
            # finite on the shipped scenarios (tests check this counter stays 0). An env
            # rejects non-finite actions, so fall back to zero volts rather than crash a sweep.
            bad = ~np.isfinite(action)
            self.nonfinite_actions += int(bad.any(axis=-1).sum())
            action = np.where(bad, 0.0, action)
        return action.astype(np.float32)

    def _voltage(self, obs: dict[str, np.ndarray], start: np.ndarray) -> np.ndarray:
        raise NotImplementedError


class ZeroPolicy(Policy):
    """No voltage: the arm coasts (a floor every controller should beat)."""

    def _voltage(self, obs: dict[str, np.ndarray], start: np.ndarray) -> np.ndarray:
        return np.zeros((obs["time"].shape[0], 2))


def coordinates(obs: dict[str, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """Measured ``g = (base pose, q)`` and ``dg`` from the observation."""
    g = np.concatenate([obs["base_pose"], obs["joint_pos"]], axis=-1)
    dg = np.concatenate([obs["base_vel"], obs["joint_vel"]], axis=-1)
    return g, dg
