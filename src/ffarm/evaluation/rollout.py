"""The one episode loop: run a policy on a fresh environment and record what the metrics need.

:func:`rollout` is used by ``ffarm score``, by the paper reproduction and by the training
evaluations, so that every number of ffarm comes from the same loop and the same signals
(:class:`ffarm.evaluation.metrics.EpisodeSignals`). A recording wrapper sits innermost, right
on :class:`ffarm.environments.arm.FreeFloatingArmEnv`, and samples every control period even
when the policy acts through further wrappers (a residual, an action repeat, the flat view).
:func:`make_episode` turns the samples into an :class:`Episode`, for this loop and for the batched
one of :mod:`ffarm.evaluation.batched` (``ffarm score``'s, which gives the same numbers).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any, Protocol

import gymnasium as gym
import numpy as np

from ffarm.control.policy import MissingObservation
from ffarm.environments.arm import FreeFloatingArmEnv
from ffarm.environments.batch import real_array
from ffarm.environments.config import EnvConfig
from ffarm.environments.registration import is_spatial_kwargs
from ffarm.evaluation.metrics import EpisodeSignals
from ffarm.evaluation.run_control import CANNOT_RUN, PROGRESS_PERIODS, EpisodeTimeout, cut_reason, time_limit
from ffarm.evaluation.spatial import SpatialEpisode, spatial_rollout
from ffarm.physics import plant
from ffarm.physics.layout import REASONS

NON_FINITE_ACTION = "non-finite action"  # the termination reason of an episode whose action had a NaN or infinity
INVALID_ACTION = (
    "invalid action"  # the start of the termination reason of an episode whose action is not numbers of the right shape
)


class InvalidAction(ValueError):
    """A policy's action that is not real numbers of the action's shape; the message is the termination reason."""


def action_array(action: Any, shape: tuple[int, ...]) -> np.ndarray:
    """``action`` as float64 numbers of ``shape`` (any array of as many real numbers is reshaped,
    e.g. SB3's ``(1, 2)``), or :class:`InvalidAction` saying what it is: ``None``, a string,
    complex numbers, the wrong number of numbers. :func:`rollout` and the batched loop end the
    episode as a failure with that reason, as for a NaN action, and the scoring run goes on."""
    try:
        array = real_array(action)  # the environment's own check (complex numbers would lose their imaginary part)
    except (TypeError, ValueError) as err:
        raise InvalidAction(f"{INVALID_ACTION}: {err}, not real numbers") from None
    if array.size != math.prod(shape):
        raise InvalidAction(f"{INVALID_ACTION}: shape {array.shape}, expected {shape}")
    return array.reshape(shape)


class SupportsPredict(Protocol):
    """What a policy needs: Stable-Baselines3's ``predict`` (a ``reset()`` is called before each episode if it has one)."""

    def predict(
        self, observation: Any, state: Any = None, episode_start: Any = None, deterministic: bool = True
    ) -> tuple[np.ndarray, Any]: ...


Build = Callable[[gym.Env], tuple[SupportsPredict, gym.Env]]
Probe = Callable[[Any], Mapping[str, Any]]
Progress = Callable[[float], None]  # told fractions of episodes as they run


@dataclass
class Episode:
    """One episode's record.

    ``signals``: the metrics' input. ``observed``: per key of ``record``, the raw ``Dict``
    observation of the innermost env at ``t_0 .. t_N``, ``(N + 1, size)`` (noisy if the scenario
    has sensor noise). ``probed``: per key returned by ``probe``, one row per control period,
    ``(N, ...)`` (empty if no period ran). ``ee_pos``, ``target_pos``: true end-effector and
    desired positions (m), ``(N + 1, 2)``. ``member``: on a mixture, the name of the member the
    episode drew (``config.mixture[info["member"]].name`` of the reset); ``None`` on any other scenario.
    ``configuration``: the true ``g = (x0, y0, th0, q1, q2)`` at ``t_0 .. t_N``, ``(N + 1, 5)``, and
    ``robot``: the episode's true robot at its end (the combined one after a payload's grasp), both
    only when the batched loop is asked for them (:func:`ffarm.evaluation.batched.rollout_batch`'s
    ``configuration``, for the report's replays); ``None`` otherwise.
    """

    signals: EpisodeSignals
    observed: dict[str, np.ndarray]
    probed: dict[str, np.ndarray]
    ee_pos: np.ndarray
    target_pos: np.ndarray
    member: str | None = None
    configuration: np.ndarray | None = None
    robot: Any = None

    @property
    def time(self) -> np.ndarray:
        """The sample times ``t_k = k dt`` (s), ``(N + 1,)``."""
        return np.arange(self.signals.steps + 1) * self.signals.dt


class _Recorder(gym.Wrapper):
    """Innermost wrapper: samples the kinematics, the applied voltages, the rewards and the
    observation keys of ``record`` at every control period, and calls ``on_period`` after each.

    The kinematics are the observation's ``ee_pos``, ``ee_vel``, ``target_pos``, ``target_vel``
    when it holds the true ones (``EnvConfig.true_kinematics_observed``: no sensor noise, no
    delay, velocities observed), and are recomputed from the true state otherwise: metrics
    measure the robot, not its sensors. A non-finite action ends the episode as a
    failure (:data:`NON_FINITE_ACTION`) instead of raising, so that a controller that blows up
    numerically is scored like one that diverges (:func:`rollout` does the same for an action
    that is not numbers of the right shape, :func:`action_array`).
    """

    def __init__(self, env: gym.Env, record: Sequence[str]) -> None:
        super().__init__(env)
        space = env.observation_space
        assert isinstance(space, gym.spaces.Dict)  # ffarm's Dict observation, before any wrapper
        keys = list(space.spaces)
        unknown = [key for key in record if key not in keys]
        if unknown:
            raise ValueError(f"record: unknown observation key(s) {unknown}; allowed: {keys}")
        self.record = tuple(record)
        self.on_period: Callable[[], None] | None = None

    def core(self) -> FreeFloatingArmEnv:
        """The environment inside every wrapper (a planar ffarm env)."""
        base = self.env.unwrapped
        assert isinstance(base, FreeFloatingArmEnv)
        return base

    def _sample(self, obs: dict[str, np.ndarray]) -> None:
        base = self.core()
        if not base.config.true_kinematics_observed:
            row = true_kinematics(
                plant.ee_lever(base.plant_params.robot)[None],
                base.state[None],
                target_rows([base.trajectory], np.array([base.time])),
            )[0]
        else:
            row = np.concatenate((obs["ee_pos"], obs["ee_vel"], obs["target_pos"], obs["target_vel"]))
        self.kinematics.append(row)  # a copy: the env may reuse its buffers
        for key in self.record:
            self.observed[key].append(np.array(obs[key], dtype=float))

    def reset(self, **kwargs: Any):
        obs, info = self.env.reset(**kwargs)
        self.member: str | None = self.core().scenario  # None but on a mixture
        self.kinematics: list[np.ndarray] = []  # per sample: x, dx, x_d, dx_d (8)
        self.observed: dict[str, list[np.ndarray]] = {key: [] for key in self.record}
        self.voltage: list[np.ndarray] = []
        self.saturated: list[np.ndarray] = []
        self.rewards: list[float] = []
        self.termination_reason: str | None = None
        self._last_obs = obs
        self._sample(obs)
        return obs, info

    def step(self, action):
        if not np.all(np.isfinite(action)):
            self.termination_reason = NON_FINITE_ACTION
            return self._last_obs, 0.0, True, False, {"termination_reason": self.termination_reason}
        obs, reward, terminated, truncated, info = self.env.step(action)
        self._last_obs = obs
        self.voltage.append(np.array(info["voltage"], dtype=float))
        self.saturated.append(np.array(info["saturated"], dtype=bool))
        self.rewards.append(float(reward))
        self.termination_reason = REASONS[int(info["termination_code"])]  # the records keep the reason's text
        self._sample(obs)
        if self.on_period is not None:
            self.on_period()
        return obs, reward, terminated, truncated, info

    def cut(self, seed: int, reason: str) -> None:
        """End the episode here as a failure with ``reason`` (an interrupted step's samples are dropped: every
        list as long as the periods completed), resetting from ``seed`` first if it never was."""
        if not hasattr(self, "kinematics"):
            self.reset(seed=seed)
        n = min(
            len(self.voltage),
            len(self.saturated),
            len(self.rewards),
            len(self.kinematics) - 1,
            *(len(rows) - 1 for rows in self.observed.values()),
        )
        del self.voltage[n:], self.saturated[n:], self.rewards[n:], self.kinematics[n + 1 :]
        for rows in self.observed.values():
            del rows[n + 1 :]
        self.termination_reason = reason

    def episode(self, terminated: bool, probed: dict[str, list[np.ndarray]]) -> Episode:
        base = self.core()
        return make_episode(
            base.config,
            base.max_steps,
            self.kinematics,
            self.voltage,
            self.saturated,
            self.rewards,
            self.observed,
            probed,
            terminated,
            self.termination_reason,
            self.member,
        )


def true_kinematics(levers: np.ndarray, states: np.ndarray, targets: np.ndarray) -> np.ndarray:
    """``(x, dx, x_d, dx_d)``, shape ``(m, 8)``, of ``m`` true states ``s = (g, dg, i)`` ``(m, 12)``
    with their end-effector lever arms ``(m, 3)`` (:func:`ffarm.physics.plant.ee_lever`) and targets
    ``(x_d, dx_d)`` ``(m, 4)``: what the metrics measure when the observation does not hold them
    (noise, delay, no velocities). Written out element by element, so that a row's numbers do not
    depend on the rows beside it (the per-episode and the batched loops share it)."""
    psi0 = np.pi / 2 + states[:, 2]  # absolute angles of the base's +y axis and the two links
    psi1 = psi0 + states[:, 3]
    psi2 = psi1 + states[:, 4]
    w0 = states[:, 7]
    w1 = w0 + states[:, 8]
    w2 = w1 + states[:, 9]
    c0, c1, c2, s0, s1, s2 = np.cos(psi0), np.cos(psi1), np.cos(psi2), np.sin(psi0), np.sin(psi1), np.sin(psi2)
    l0, l1, l2 = levers[:, 0], levers[:, 1], levers[:, 2]
    return np.stack(
        (
            states[:, 0] + (l0 * c0 + l1 * c1 + l2 * c2),
            states[:, 1] + (l0 * s0 + l1 * s1 + l2 * s2),
            states[:, 5] - (l0 * w0 * s0 + l1 * w1 * s1 + l2 * w2 * s2),
            states[:, 6] + (l0 * w0 * c0 + l1 * w1 * c1 + l2 * w2 * c2),
            targets[:, 0],
            targets[:, 1],
            targets[:, 2],
            targets[:, 3],
        ),
        axis=1,
    )


def target_rows(trajectories: Sequence[Any], times: np.ndarray) -> np.ndarray:
    """``(x_d, dx_d)`` ``(m, 4)`` of each row's trajectory at its time (s), each distinct pair evaluated once."""
    out = np.empty((len(times), 4))
    done: dict[tuple[int, float], np.ndarray] = {}
    for i, (trajectory, time) in enumerate(zip(trajectories, times)):
        key = (id(trajectory), float(time))
        if key not in done:
            pos, vel, _ = trajectory(float(time))
            done[key] = np.concatenate((pos, vel))
        out[i] = done[key]
    return out


def make_episode(
    config: EnvConfig,
    horizon_steps: int,
    kinematics: Sequence[np.ndarray] | np.ndarray,
    voltage: Sequence[np.ndarray] | np.ndarray,
    saturated: Sequence[np.ndarray] | np.ndarray,
    rewards: Sequence[float] | np.ndarray,
    observed: Mapping[str, Sequence[np.ndarray] | np.ndarray],
    probed: Mapping[str, Sequence[np.ndarray]],
    terminated: bool,
    termination_reason: str | None,
    member: str | None = None,
) -> Episode:
    """The :class:`Episode` of one run's samples (the per-episode and the batched loops share it).

    ``kinematics``: per sample ``t_0 .. t_N``, ``(x, dx, x_d, dx_d)`` (8); ``voltage`` (V) and
    ``saturated``: per period, ``(N, 2)``; ``rewards`` ``(N,)``; ``observed``, ``probed``: per
    key, the rows of :attr:`Episode.observed` and :attr:`Episode.probed`; ``horizon_steps``:
    the configured episode length in periods; ``termination_reason`` counts only if ``terminated``;
    ``member``: :attr:`Episode.member`.
    """
    n, k = len(voltage), np.array(kinematics, dtype=float).reshape(-1, 8)
    signals = EpisodeSignals(
        dt=config.dt,
        position_error=np.linalg.norm(k[:, 0:2] - k[:, 4:6], axis=1),
        velocity_error=np.linalg.norm(k[:, 2:4] - k[:, 6:8], axis=1),
        voltage=np.array(voltage, dtype=float).reshape(n, 2),
        saturated=np.array(saturated, dtype=bool).reshape(n, 2),
        rewards=np.array(rewards, dtype=float).reshape(n),
        failed=bool(terminated),
        termination_reason=termination_reason if terminated else None,
        horizon_steps=int(horizon_steps),
        error_bound=config.max_tracking_error,
        voltage_bound=config.max_voltage,
    )
    stack = lambda rows: {key: np.array(values) for key, values in rows.items()}  # noqa: E731
    return Episode(signals, stack(observed), stack(probed), ee_pos=k[:, 0:2], target_pos=k[:, 4:6], member=member)


def spatial_episode(run: SpatialEpisode) -> Episode:
    """A spatial episode as the scoring's :class:`Episode` (no observed or probed series)."""
    return Episode(run.signals(), {}, {}, ee_pos=run.ee_pos, target_pos=run.target)


def make_env(env_kwargs: Mapping[str, Any]) -> gym.Env:
    """The scenario's environment, built from exactly its spec arguments (not from the registry,
    where a user's spec may share a shipped scenario's id, and without Gymnasium's default wrappers):
    ``FreeFloatingArm3DEnv`` on spatial arguments (:func:`ffarm.environments.registration.is_spatial_kwargs`)."""
    if is_spatial_kwargs(env_kwargs):
        from ffarm.environments.spatial import FreeFloatingArm3DEnv

        return FreeFloatingArm3DEnv(**env_kwargs)
    return FreeFloatingArmEnv(**env_kwargs)


def rollout(
    build: Build,
    env_kwargs: Mapping[str, Any],
    seed: int,
    *,
    record: Sequence[str] = (),
    probe: Probe | None = None,
    deterministic: bool = True,
    progress: Progress | None = None,
    timeout: float | None = None,
) -> Episode:
    """Run one episode on ``FreeFloatingArmEnv(**env_kwargs)`` from ``reset(seed=seed)``.

    ``build(env)`` gets the innermost (recording) env and returns ``(policy, env_the_policy_acts_on)``:
    that env wrapped further, or the env itself. The policy is reset (if it has ``reset()``),
    then ``policy.predict(obs, state=..., episode_start=..., deterministic=deterministic)``
    acts until the episode is terminated or truncated. ``record``: observation keys to keep
    (:attr:`Episode.observed`). ``probe(policy)``, if given, is called after every control
    period of the innermost env (once per period also under an action repeat) and returns
    arrays to stack into :attr:`Episode.probed` (e.g. the DSC's ``w_norms``). ``progress(episodes)``,
    if given, is told every :data:`PROGRESS_PERIODS` control periods the fraction of the episode's
    horizon run since its last call; the calls of an episode add up to 1.

    A policy that cannot act on the environment's observation (``build`` raises
    :class:`~ffarm.control.policy.MissingObservation`, e.g. the DSC on a positions-only one)
    fails the episode unstepped, its reason :data:`CANNOT_RUN` and the error: scored as a
    failure at ``t = 0`` (the whole horizon at the bounds), never above a policy that runs there.
    An episode over ``timeout`` s of wall time, or whose policy raises ``SystemExit`` or
    ``KeyboardInterrupt``, fails there with the reason (:mod:`ffarm.evaluation.run_control`).

    Spatial arguments (:func:`ffarm.environments.registration.is_spatial_kwargs`) run on
    ``FreeFloatingArm3DEnv`` through :func:`ffarm.evaluation.spatial.spatial_rollout` (no ``record``
    or ``probe`` there; ``progress`` is told once, at the end).
    """
    if is_spatial_kwargs(env_kwargs):
        if record or probe is not None:
            raise ValueError("record and probe are for the planar environment; a spatial episode takes neither")
        run = spatial_rollout(build, env_kwargs, seed, deterministic=deterministic, progress=progress, timeout=timeout)
        return spatial_episode(run)
    recorder = _Recorder(make_env(env_kwargs), record)
    try:
        policy, env = build(recorder)
    except MissingObservation as err:
        recorder.reset(seed=seed)
        recorder.termination_reason = f"{CANNOT_RUN}: {err}"
        recorder.close()
        if progress is not None:
            progress(1.0)
        return recorder.episode(True, {})
    probed: dict[str, list[np.ndarray]] = {}
    horizon = recorder.core().max_steps
    reported = 0  # periods reported to progress

    def on_period() -> None:
        nonlocal reported
        if probe is not None:
            values = probe(policy)
            if probed and set(values) != set(probed):
                raise ValueError(f"probe returned keys {sorted(values)}, earlier {sorted(probed)}")
            for key, value in values.items():
                probed.setdefault(key, []).append(np.array(value))  # a copy: policies update their arrays in place
        if progress is not None and len(recorder.voltage) - reported >= PROGRESS_PERIODS:
            progress((len(recorder.voltage) - reported) / horizon)
            reported = len(recorder.voltage)

    recorder.on_period = on_period if probe is not None or progress is not None else None
    terminated = False
    try:
        with time_limit(timeout):
            reset = getattr(policy, "reset", None)
            if callable(reset):  # the controllers' internal state (SB3 models have none)
                reset()
            obs, _ = env.reset(seed=seed)
            state, first, truncated = None, True, False
            shape = env.action_space.shape
            assert shape is not None  # a Box
            while not (terminated or truncated):
                action, state = policy.predict(
                    obs, state=state, episode_start=np.array([first]), deterministic=deterministic
                )
                try:
                    action = action_array(action, shape)
                except InvalidAction as err:  # the episode ends unstepped, as a failure, as for a NaN action
                    recorder.termination_reason, terminated = str(err), True
                    break
                obs, _, terminated, truncated, _ = env.step(action)
                first = False
    except (EpisodeTimeout, SystemExit, KeyboardInterrupt) as err:
        if (reason := cut_reason(err)) is None:
            raise  # a Ctrl-C or SIGTERM: the run stops
        recorder.cut(seed, reason)
        terminated = True
    finally:
        env.close()
    if progress is not None:
        progress((horizon - reported) / horizon)  # the rest, also of an episode that ended early
    return recorder.episode(bool(terminated), probed)
