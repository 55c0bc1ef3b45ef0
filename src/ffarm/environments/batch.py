"""The simulation core shared by the single and the vector environment.

:class:`ArmBatch` holds the arrays of ``n`` copies of one :class:`~ffarm.environments.config.EnvConfig` (true
parameters per copy, states, held voltages, step counters) and advances them all with one
call of the compiled kernel (:mod:`ffarm.physics.kernels`): dynamics, observation, reward and
termination exist once, for batches. :class:`ffarm.environments.arm.FreeFloatingArmEnv` is a batch of one;
:class:`ffarm.environments.vector.FreeFloatingArmVectorEnv` a batch of ``num_envs``.

Randomness stays per copy: every copy draws from its own ``numpy.random.Generator`` in the
order a single environment does (parameter factors, initial joint offsets, then observation
noise), so copy ``i`` seeded with ``s_i`` reproduces a single environment seeded with ``s_i``.
A payload (``payload``) is drawn from a generator spawned from the copy's (``Generator.spawn``,
which leaves the copy's own stream as it was, so a payload changes no other draw) and grasped
at the start of the period its capture time falls in (:mod:`ffarm.physics.payload`), before the
kernel advances the row: the row's plant becomes the combined one, its velocities those after
the impact.
The sensor stage (quantisation, delay: :mod:`ffarm.environments.sensors`) runs here too, per
copy, after the kernel; with ideal sensors it is skipped.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, cast

import numba
import numpy as np

from ffarm.environments.config import EnvConfig
from ffarm.environments.sensors import Sensors
from ffarm.physics import kernels, layout, plant
from ffarm.physics.dispatch import PARALLEL_MIN, kernel_for
from ffarm.physics.payload import Payload, capture
from ffarm.tasks.trajectories import Trajectory

_KINDS = {
    "b": "booleans",
    "c": "complex numbers",
    "O": "Python objects",
    "U": "strings",
    "S": "bytes",
    "M": "datetimes",
    "m": "timedeltas",
    "V": "structured values",
}  # numpy dtype kinds an action may not be


def real_array(value: Any) -> np.ndarray:
    """``value`` as a float64 array if it holds real numbers (float or integer dtype: a list, a
    tensor), else ``TypeError`` (booleans, complex numbers, strings, dicts, None, other objects)
    or ``ValueError`` (a ragged list) whose message says what it holds instead."""
    try:
        array = np.asarray(value)
    except (TypeError, ValueError) as err:  # a ragged list, an object numpy cannot convert
        raise ValueError(f"{_short(value)} ({err})") from None
    if array.dtype.kind not in "iuf":
        raise TypeError(f"{_KINDS.get(array.dtype.kind, str(array.dtype))} ({type(value).__name__} {_short(value)})")
    return array.astype(np.float64, order="C", copy=False)  # keeps the shape, even () of a scalar


def actions_array(value: Any, shape: tuple[int, ...], name: str) -> np.ndarray:
    """``value`` as a float64 array of ``shape`` (:func:`real_array`), else an error naming ``name``
    and what is allowed: ``TypeError`` for what is not real numbers, ``ValueError`` for a ragged
    list or the wrong shape. Finiteness is checked by the step."""
    allowed = f"real numbers of shape {shape} (normalized voltages in [-1, 1])"
    try:
        array = real_array(value)
    except TypeError as err:
        raise TypeError(f"{name} must be {allowed}, got {err}") from None
    except ValueError as err:
        raise ValueError(f"{name} must be {allowed}, got {err}") from None
    if array.shape != shape:
        raise ValueError(f"{name} must be {allowed}, got shape {array.shape}")
    return array


def _short(value: Any, length: int = 60) -> str:
    text = repr(value)
    return text if len(text) <= length else text[: length - 3] + "..."


class ArmBatch:
    """``n`` copies of the environment configured by ``config``.

    Public arrays (row ``i`` is copy ``i``): ``P`` (n, 15) true parameters of the episode
    (:data:`ffarm.physics.kernels.PARAM_NAMES`), ``S`` (n, 12) states ``(g, dg, i)``, ``U`` (n, 2)
    voltage applied over the last period including the disturbance (V), ``steps`` (n,) control
    periods since reset. ``params`` is the list of the episode's :class:`PlantParams` (the
    combined plant once the payload is grasped), ``payloads`` that of its payloads (None: none).

    ``share``: another batch of ``n`` rows whose row arrays (``P``, ``S``, ``U``, ``steps``,
    ``params``, ``payloads``, ``noise``) this one uses instead of its own: the members of a mixture
    (:class:`ffarm.environments.mixture.MixtureBatch`) each write only the rows they run, so
    the shared arrays always hold every row's values.
    """

    def __init__(self, config: EnvConfig, n: int, share: ArmBatch | None = None) -> None:
        self.config = config
        self.n = n
        true_params, spec = config.true_params, config.payload
        assert isinstance(true_params, plant.PlantParams) and not isinstance(spec, dict)  # as EnvConfig converts them
        self._packed = kernels.pack_params(true_params)  # the configured plant, unperturbed
        self._start = plant.initial_state(np.array(config.initial_config))  # the configured start, at rest
        self.P = np.tile(self._packed, (n, 1))
        self.params: list[plant.PlantParams] = [true_params] * n
        self.S = np.tile(self._start, (n, 1))
        self.U = np.zeros((n, 2))
        self.steps = np.zeros(n, dtype=np.int64)
        self.cfg = np.array([float(getattr(config, key)) for key in layout.CONFIG_KEYS])
        self.noise = np.zeros((n, layout.NOISE_SIZE))
        self.sensors = None if config.ideal_sensors else Sensors(config.encoder_resolution, config.measurement_delay, n)
        self._all = np.ones(n, dtype=np.bool_)
        self.payloads: list[Payload | None] = [None] * n
        self._grasp = np.zeros(n, dtype=np.bool_)  # rows whose payload is still to be grasped
        self._grasp_step = -1 if spec is None else spec.capture_step(config.dt)
        self._fixed_payload = None if spec is None or spec.random else spec.draw(None)
        self._threads = numba.get_num_threads() if n >= PARALLEL_MIN else 1
        self._step_kernel = kernel_for(n, kernels.step_serial, kernels.step_parallel)
        self._tabulate(config.max_steps + 2)
        if share is not None:
            self.P, self.S, self.U, self.steps = share.P, share.S, share.U, share.steps
            self.params, self.payloads, self.noise = share.params, share.payloads, share.noise
            self._step_kernel = share._step_kernel  # one timing of the two kernels for all

    def config_of(self, i: int) -> EnvConfig:
        """The configuration row ``i`` runs (a mixture's batch answers with the row's member)."""
        return self.config

    def set_max_steps(self, max_steps: int) -> None:
        """Charge a termination up to ``max_steps`` periods (a vector env's ``max_episode_steps``)."""
        self.cfg[layout.CFG_MAX_STEPS] = max_steps

    def _tabulate(self, length: int) -> None:
        """Tabulate ``x_d``, its derivatives and the disturbance at ``t = k dt``, ``k < length``.

        The clock is discrete, so the kernel looks these up instead of calling Python per step.
        """
        t = np.arange(length) * self.config.dt
        pos, vel, acc = cast(Trajectory, self.config.trajectory)(t)  # resolved from its spec by EnvConfig
        self.targets = np.ascontiguousarray(np.concatenate([pos, vel, acc], axis=-1), dtype=np.float64)
        fn = self.config.disturbance_fn
        self.disturbances = np.zeros((length, 2)) if fn is None else np.ascontiguousarray(fn(t), dtype=np.float64)

    def _draw_noise(self, rows: Sequence[int] | np.ndarray, rngs: Sequence[np.random.Generator]) -> None:
        # One draw of 20 numbers gives the same stream as the former per-key draws, in key order.
        if self.config.obs_noise:
            for i, rng in zip(rows, rngs):
                rng.standard_normal(out=self.noise[i])

    # ------------------------------------------------------------------------------------------
    def reset_rows(
        self, rows: np.ndarray, rngs: Sequence[np.random.Generator], states: Sequence[np.ndarray | None] | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """Start new episodes in ``rows``, drawing from ``rngs`` (one generator per row).

        ``states[j]``, if given and not None, is a 12-vector start for ``rows[j]``, validated by
        :meth:`ffarm.environments.config.EnvConfig.start_state` (the environments' reset options
        are; a state outside those bounds may give non-finite observations).
        Returns the observation rows ``(len(rows), 27)`` and auxiliary rows ``(len(rows), 14)``
        (tracking error, momentum and time filled, the rest zero).
        """
        config = self.config
        rows = np.asarray(rows, dtype=np.int64)
        # Rows drawing nothing are set in one go (a vector env resets thousands per second); the
        # others draw from their own generator in the single env's order: parameters, then joint offsets.
        self.P[rows] = self._packed
        self.S[rows] = self._start
        true_params, spec = config.true_params, config.payload
        assert isinstance(true_params, plant.PlantParams) and not isinstance(spec, dict)  # as EnvConfig converts them
        for i in rows:
            self.params[i] = true_params
            self.payloads[i] = self._fixed_payload  # or drawn below
        draws = config.stochastic  # a deterministic configuration leaves the generators alone
        spin = []
        per_row = states is not None or config.param_spread or draws or config.base_spin
        for j, (i, rng) in enumerate(zip(rows, rngs) if per_row else ()):
            state = None if states is None else states[j]
            if config.param_spread:
                self.params[i] = true_params.perturbed(config.param_spread, rng)
                self.P[i] = kernels.pack_params(self.params[i])
            if spec is not None and spec.random:  # from a child generator: every other draw is as without a payload
                self.payloads[i] = spec.draw(rng.spawn(1)[0])
            if state is not None:
                self.S[i] = state
                continue
            if draws:
                self.S[i, 3:5] += rng.uniform(-config.joint_angle_noise, config.joint_angle_noise, size=2)
            if config.base_spin:
                self.S[i, 7] = config.base_spin
                spin.append(i)
        if spin:
            self._zero_linear_momentum(np.array(spin))
        self.U[rows] = 0.0
        self.steps[rows] = 0
        if spec is not None:
            self._grasp[rows] = [self._payload(i).mass > 0.0 for i in rows]
        self._draw_noise(rows, rngs)
        obs = np.empty((len(rows), layout.OBS_SIZE))
        aux = np.zeros((len(rows), layout.AUX_SIZE))
        kernels.observe(self.P, self.S, self.U, self.steps, rows, self.targets, self.cfg, self.noise, obs, aux)
        if self.sensors is not None:
            self.sensors.reset(rows, obs)
        return obs, aux

    def _payload(self, i: int | np.integer) -> Payload:
        """Row ``i``'s payload, of a configuration with one (every row has a payload then)."""
        payload = self.payloads[i]
        assert payload is not None
        return payload

    def _zero_linear_momentum(self, rows: np.ndarray) -> None:
        """Choose the base's linear velocity of ``rows`` so that the total linear momentum is zero."""
        robots = {id(self.params[i].robot): self.params[i].robot for i in rows}
        for robot in robots.values():  # at reset only: the numpy reference, batched per plant
            same = np.array([i for i in rows if self.params[i].robot is robot])
            g, dg = self.S[same, :5], self.S[same, 5:10]
            m = plant.mass_matrix(robot, g)
            self.S[same, 5:7] = -np.linalg.solve(m[:, :2, :2], (m[:, :2, 2:] @ dg[:, 2:, None]))[..., 0]

    def _capture(self, actions: np.ndarray, active: np.ndarray) -> None:
        """Grasp the payloads of the active rows whose capture step has come (one numpy call per row,
        once per episode): the combined plant and the velocities after the impact."""
        rows = np.flatnonzero(self._grasp & active & (self.steps >= self._grasp_step))
        if not rows.size:
            return
        if not np.all(np.isfinite(actions[active])):  # a refused step changes nothing
            self._refuse(actions)
        for i in rows:
            robot, self.S[i] = capture(self.params[i].robot, self._payload(i), self.S[i])
            self.params[i] = plant.PlantParams(robot, self.params[i].motor)
            self.P[i] = kernels.pack_params(self.params[i])
        self._grasp[rows] = False

    def _refuse(self, actions: np.ndarray) -> None:
        raise ValueError(f"action must be finite, got {actions if self.n > 1 else actions[0]!r}")

    def _step_rows(
        self, rows: np.ndarray, actions: np.ndarray, obs: np.ndarray, aux: np.ndarray, codes: np.ndarray
    ) -> int:
        """The step kernel on ``rows`` only, gathered into a compact batch and scattered back (each
        row's numbers are those of a whole-batch step: the kernel computes every row alike); on a
        contiguous range of rows (a merged batch's scenario), in place on views of it, with no copy
        (the kernel checks the actions and tables before it writes anything: a refused step changes nothing)."""
        m = len(rows)
        contiguous = m > 0 and rows[-1] - rows[0] + 1 == m
        index = slice(int(rows[0]), int(rows[-1]) + 1) if contiguous else rows
        P, S, U, steps = self.P[index], self.S[index], self.U[index], self.steps[index]  # views, or copies
        if contiguous:
            o, a, c = obs[index], aux[index], codes[index]
        else:
            o, a, c = np.empty((m, layout.OBS_SIZE)), np.empty((m, layout.AUX_SIZE)), np.empty(m, dtype=np.int8)
        kernel = self._step_kernel if m >= PARALLEL_MIN else kernels.step_serial
        noise = self.noise[index] if self.config.obs_noise else self.noise[:m]  # read only with noise
        codes[:] = layout.NOT_DONE  # the rows not stepped; the kernel writes the stepped rows' codes
        status = kernel(
            P,
            S,
            U,
            steps,
            actions[index],
            np.ones(m, dtype=np.bool_),
            self.targets,
            self.disturbances,
            self.cfg,
            noise,
            o,
            a,
            c,
            self._threads,
        )
        if status == kernels.STEP_OK and not contiguous:
            self.S[rows], self.U[rows], self.steps[rows] = S, U, steps
            obs[rows], aux[rows], codes[rows] = o, a, c
        return status

    def before_kernel(self, actions: np.ndarray, rngs: Sequence[np.random.Generator], active: np.ndarray) -> None:
        """What a step does to the ``active`` rows before the kernel: the observation noise's draws, a
        payload's grasp (``actions`` checked finite first: a refused step changes nothing)."""
        if self.config.obs_noise:
            if not np.all(np.isfinite(actions[active])):  # before drawing: a refused step changes nothing
                self._refuse(actions)
            rows = np.flatnonzero(active)
            self._draw_noise(rows, [rngs[int(i)] for i in rows])
        if self._grasp_step >= 0 and self._grasp.any():
            self._capture(actions, active)

    def after_kernel(self, obs: np.ndarray, active: np.ndarray) -> None:
        """What a step does to the ``active`` rows' observations after the kernel: the sensor stage."""
        if self.sensors is not None:
            self.sensors.observe(obs, np.flatnonzero(active), self.steps)

    def step(
        self,
        actions: np.ndarray,
        rngs: Sequence[np.random.Generator],
        active: np.ndarray | None = None,
        out: tuple[np.ndarray, np.ndarray] | None = None,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Advance the ``active`` rows (all by default) by one control period under normalized ``actions`` (n, 2).

        Returns fresh arrays ``obs`` (n, 27), ``aux`` (n, 14) and termination codes (n,)
        (:data:`ffarm.physics.layout.REASONS`); rows not active are left uninitialized in ``obs`` and ``aux`` (the
        caller fills them; ``out``: arrays ``(obs, aux)`` to write the active rows into instead,
        the others left as they are), their codes :data:`~ffarm.physics.layout.NOT_DONE` and their
        random generators untouched. Raises, changing nothing,
        ``ValueError`` on a NaN or infinite action of an active row and the errors of
        :func:`actions_array` on anything but real numbers of shape ``(n, 2)``.
        """
        actions = actions_array(actions, (self.n, 2), "actions")
        active = self._all if active is None else active
        self.before_kernel(actions, rngs, active)
        obs, aux = (np.empty((self.n, layout.OBS_SIZE)), np.empty((self.n, layout.AUX_SIZE))) if out is None else out
        codes = np.empty(self.n, dtype=np.int8)
        # The kernel computes every row and keeps the active ones; when most rows rest (a mixture's
        # member batch runs only its own rows), it runs on those rows alone, gathered.
        few = np.flatnonzero(active) if active is not self._all and 2 * np.count_nonzero(active) < self.n else None
        while True:
            if few is None:
                status = self._step_kernel(
                    self.P,
                    self.S,
                    self.U,
                    self.steps,
                    actions,
                    active,
                    self.targets,
                    self.disturbances,
                    self.cfg,
                    self.noise,
                    obs,
                    aux,
                    codes,
                    self._threads,
                )
            else:
                status = self._step_rows(few, actions, obs, aux, codes)
            if status == kernels.STEP_OK:
                self.after_kernel(obs, active)
                return obs, aux, codes
            if status == kernels.STEP_BAD_ACTION:
                self._refuse(actions)
            self._tabulate(2 * len(self.targets))  # stepping past the tables (beyond truncation)
