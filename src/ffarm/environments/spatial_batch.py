"""Rows of spatial environments stepped by one compiled call: the single ``FreeFloatingArm3D-v0`` is one row, the
vector environment ``num_envs``; both run this same code, so a row and a single environment seeded alike are equal
bit for bit.

The step kernel (:func:`step_serial`, :func:`step_parallel`) clips each active row's action, advances its state one
control period (:mod:`ffarm.physics.spatial.kernels`: RK4 and the projection), keeps the state before the period if
the new one is not finite, measures the end-effector and the momentum, and writes the row's observation (the Dict's
entries in :func:`observation_sizes`' order), its termination code and the reward terms of the environment's rule
(:class:`ffarm.environments.spatial.FreeFloatingArm3DEnv`, Rewards).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np
from numba import njit, prange

from ffarm.physics.dispatch import kernel_for
from ffarm.physics.layout import NON_FINITE, NOT_DONE, RUNAWAY, TRACKING_BOUND
from ffarm.physics.spatial import kernels
from ffarm.physics.spatial.params import SpatialPlantParams
from ffarm.tasks.spatial import SpatialTrajectory

# cfg: the settings every row shares.
CFG_MAX_VOLTAGE, CFG_DT, CFG_SUBSTEPS, CFG_MAX_RATE, CFG_MAX_CURRENT = 0, 1, 2, 3, 4
CFG_MAX_ERROR, CFG_ERROR_WEIGHT, CFG_VOLTAGE_WEIGHT, CFG_MAX_STEPS = 5, 6, 7, 8
CFG_KEYS = "max_voltage dt substeps max_rate max_current max_tracking_error error_weight voltage_weight max_steps"
# aux row: the step's numbers, the momentum (p, L about the origin), then the voltages (n).
AUX_ERROR, AUX_TRACK, AUX_VOLT, AUX_END, AUX_CLIPPED, AUX_MOMENTUM, AUX_VOLTAGE = 0, 1, 2, 3, 4, 5, 11
# The step's return values.
STEP_OK, STEP_BAD_ACTION, STEP_SHORT_TABLE = 0, 1, 2


def observation_sizes(n: int) -> dict[str, int]:
    """The keys of the Dict observation and their sizes, for ``n`` joints (the docstring table's order,
    and the order of an observation row)."""
    return {
        "ee_pos": 3,
        "ee_vel": 3,
        "target_pos": 3,
        "target_vel": 3,
        "target_acc": 3,
        "base_pos": 3,
        "base_quat": 4,
        "base_vel": 3,
        "base_ang_vel": 3,
        "joint_pos": n,
        "joint_vel": n,
        "torque": n,
        "time": 1,
    }


def info_values(aux: np.ndarray, n: int) -> dict[str, np.ndarray]:
    """The info entries of an aux row (1-D) or rows (2-D), as views of it, but ``time`` and
    ``termination_code``: ``voltage``, ``action_clipped``, ``tracking_error``, ``momentum``, ``reward_*``."""
    return {
        "voltage": aux[..., AUX_VOLTAGE : AUX_VOLTAGE + n],
        "action_clipped": aux[..., AUX_CLIPPED] != 0.0,
        "tracking_error": aux[..., AUX_ERROR],
        "momentum": aux[..., AUX_MOMENTUM : AUX_MOMENTUM + 6],
        "reward_tracking": aux[..., AUX_TRACK],
        "reward_voltage": aux[..., AUX_VOLT],
        "reward_termination": aux[..., AUX_END],
    }


def observation_slices(n: int) -> list[tuple[str, slice]]:
    """Each key's columns in an observation row."""
    out, start = [], 0
    for key, size in observation_sizes(n).items():
        out.append((key, slice(start, start + size)))
        start += size
    return out


@njit(cache=True, error_model="numpy")
def _observe(P, s, n, k, table, dt, work, measured, obs, aux):
    """Row ``obs`` (29 + 3n, :func:`observation_sizes`' order) of state ``s`` at step ``k``, and the tracking
    error and the momentum into ``aux``; returns the error (m)."""
    nq = 7 + n
    kernels._invariants(P, s, n, work, measured)
    for r in range(6):
        obs[r] = measured[r]  # ee_pos, ee_vel
        aux[AUX_MOMENTUM + r] = measured[6 + r]
    for r in range(9):
        obs[6 + r] = table[k, r]  # target_pos, target_vel, target_acc
    for r in range(7):
        obs[15 + r] = s[r]  # base_pos, base_quat
    for r in range(6):
        obs[22 + r] = s[nq + r]  # base_vel, base_ang_vel
    t = kernels.BODY * (n + 1)
    torque = P[t + kernels.GEAR] * P[t + kernels.K_TAU]
    for j in range(n):
        obs[28 + j] = s[7 + j]
        obs[28 + n + j] = s[nq + 6 + j]
        obs[28 + 2 * n + j] = torque * s[nq + 6 + n + j]  # tau = N k_tau i
    obs[28 + 3 * n] = k * dt
    e0, e1, e2 = measured[0] - table[k, 0], measured[1] - table[k, 1], measured[2] - table[k, 2]
    error = math.sqrt(e0 * e0 + e1 * e1 + e2 * e2)
    aux[AUX_ERROR] = error
    return error


@njit(cache=True, error_model="numpy")
def _step_rows(P, S, steps, actions, active, table, cfg, obs, aux, codes, first, last):
    n = actions.shape[1]
    nq, nv = 7 + n, 6 + n
    m = S.shape[1]
    work = kernels._work(n)
    new, u, measured = np.empty(m), np.empty(n), np.empty(kernels.MEASURE)
    v_max, max_rate, max_current = cfg[CFG_MAX_VOLTAGE], cfg[CFG_MAX_RATE], cfg[CFG_MAX_CURRENT]
    max_error = cfg[CFG_MAX_ERROR]
    for i in range(first, last):
        if not active[i]:
            continue
        squares, clipped = 0.0, 0.0
        for k in range(n):
            a = min(max(actions[i, k], -1.0), 1.0)
            if abs(actions[i, k]) > 1.0:
                clipped = 1.0
            squares += a * a
            u[k] = a * v_max
            aux[i, AUX_VOLTAGE + k] = u[k]
        kernels._advance(P[i], S[i], u, n, cfg[CFG_DT], int(cfg[CFG_SUBSTEPS]), True, work, new)
        code = NOT_DONE
        for r in range(m):
            if not math.isfinite(new[r]):
                code = NON_FINITE  # the state before the period is kept
        if code == NOT_DONE:
            for r in range(m):
                S[i, r] = new[r]
            for r in range(nq + 3, nq + nv):  # base angular rates and joint rates
                if abs(S[i, r]) > max_rate:
                    code = RUNAWAY
            for r in range(nq + nv, m):
                if abs(S[i, r]) > max_current:
                    code = RUNAWAY
        steps[i] += 1
        error = _observe(P[i], S[i], n, steps[i], table, cfg[CFG_DT], work, measured, obs[i], aux[i])
        if code == NOT_DONE and error > max_error:
            code = TRACKING_BOUND
        codes[i] = code
        aux[i, AUX_CLIPPED] = clipped
        aux[i, AUX_TRACK] = -cfg[CFG_ERROR_WEIGHT] * min(error, max_error)
        aux[i, AUX_VOLT] = -cfg[CFG_VOLTAGE_WEIGHT] * squares
        # A termination charges every period left at the worst reward a period can pay: failing never pays.
        worst = cfg[CFG_ERROR_WEIGHT] * max_error + n * cfg[CFG_VOLTAGE_WEIGHT]
        aux[i, AUX_END] = -worst * max(cfg[CFG_MAX_STEPS] - steps[i], 0.0) if code != NOT_DONE else 0.0


@njit(cache=True, error_model="numpy")
def _check(steps, actions, active, n_table):
    """The status of a step before any work: a non-finite action, or a table too short for ``k + 1``."""
    for i in range(steps.shape[0]):
        if active[i]:
            for k in range(actions.shape[1]):
                if not math.isfinite(actions[i, k]):
                    return STEP_BAD_ACTION
            if steps[i] + 1 >= n_table:
                return STEP_SHORT_TABLE
    return STEP_OK


@njit(cache=True, error_model="numpy")
def step_serial(P, S, steps, actions, active, table, cfg, obs, aux, codes, n_threads=1):
    """One control period of the active rows, in this thread (see :func:`step_parallel`)."""
    status = _check(steps, actions, active, table.shape[0])
    if status == STEP_OK:
        _step_rows(P, S, steps, actions, active, table, cfg, obs, aux, codes, 0, S.shape[0])
    return status


@njit(cache=True, error_model="numpy", parallel=True)
def step_parallel(P, S, steps, actions, active, table, cfg, obs, aux, codes, n_threads):
    """One control period of the rows where ``active``: ``S`` (N, 13 + 3n) and ``steps`` (N,) in place, their
    ``obs`` (N, 29 + 3n), ``aux`` (N, 11 + n) and ``codes`` rows written; ``actions`` (N, n) normalized, ``table``
    (T, 9) the target ``(x_d, dx_d, ddx_d)`` at ``k dt``, ``P`` (N, .) each row's packed parameters. Returns
    :data:`STEP_OK`, or, touching nothing, :data:`STEP_BAD_ACTION` or :data:`STEP_SHORT_TABLE`. The rows are
    split into ``n_threads`` chunks, one per numba thread."""
    status = _check(steps, actions, active, table.shape[0])
    if status == STEP_OK:
        rows = S.shape[0]
        chunks = max(1, min(n_threads, rows))
        for c in prange(chunks):
            first, last = rows * c // chunks, rows * (c + 1) // chunks
            _step_rows(P, S, steps, actions, active, table, cfg, obs, aux, codes, first, last)
    return status


@njit(cache=True, error_model="numpy")
def observe_rows(P, S, steps, rows, table, dt, obs, aux):
    """The observation, tracking error and momentum of the given rows at their steps (after a reset); their
    other aux entries zeroed."""
    n = (S.shape[1] - 13) // 3
    work = kernels._work(n)
    measured = np.empty(kernels.MEASURE)
    for i in rows:
        for r in range(aux.shape[1]):
            aux[i, r] = 0.0
        _observe(P[i], S[i], n, steps[i], table, dt, work, measured, obs[i], aux[i])


class SpatialBatch:
    """``num`` rows of one spatial environment's settings, each with its own parameters.

    ``P`` (num, .) packed parameters (:func:`ffarm.physics.spatial.kernels.pack_params`), ``S`` (num, 13 + 3n)
    states, ``steps`` (num,) periods since each row's reset; after a step or reset ``obs`` (each row's
    observation, :func:`observation_slices`), ``aux`` (error, rewards, clipped flag, momentum, voltages) and
    ``codes`` hold each row's outputs. ``table[k]`` is ``(x_d, dx_d, ddx_d)`` at ``k dt``, extended as rows pass its end.
    """

    def __init__(
        self,
        params: SpatialPlantParams | Sequence[SpatialPlantParams],
        num: int,
        trajectory: SpatialTrajectory,
        cfg: dict[str, float],
    ) -> None:
        rows = [params] * num if isinstance(params, SpatialPlantParams) else list(params)
        if len(rows) != num:
            raise ValueError(f"true_params must be one SpatialPlantParams or {num} of them, got {len(rows)}")
        self.n = rows[0].n_joints
        self.P = np.stack([kernels.pack_params(p) for p in rows])
        self.S = np.zeros((num, 13 + 3 * self.n))
        self.steps = np.zeros(num, dtype=np.int64)
        self.trajectory, self.dt = trajectory, cfg["dt"]
        self.cfg = np.array([cfg[key] for key in CFG_KEYS.split()], dtype=float)
        self.table = self._targets(int(cfg["max_steps"]) + 2)
        self.obs = np.zeros((num, 29 + 3 * self.n))
        self.aux = np.zeros((num, AUX_VOLTAGE + self.n))
        self.codes = np.zeros(num, dtype=np.int8)
        self._active = np.ones(num, dtype=np.bool_)
        self._kernel = kernel_for(num, step_serial, step_parallel)
        import numba

        self._threads = numba.get_num_threads()

    def _targets(self, length: int) -> np.ndarray:
        return np.concatenate(self.trajectory(np.arange(length) * self.dt), axis=-1)

    def reset_rows(self, rows: np.ndarray, states: np.ndarray) -> None:
        """Rows ``rows`` at ``states`` (len(rows), 13 + 3n), step 0, observed."""
        self.S[rows] = states
        self.steps[rows] = 0
        self.codes[rows] = NOT_DONE
        observe_rows(
            self.P, self.S, self.steps, np.asarray(rows, dtype=np.int64), self.table, self.dt, self.obs, self.aux
        )

    def step(self, actions: np.ndarray, active: np.ndarray | None = None) -> int:
        """One period of the rows where ``active`` (all by default) under normalized ``actions`` (num, n):
        :data:`STEP_OK`, or :data:`STEP_BAD_ACTION` (a non-finite action of an active row; nothing done)."""
        args: tuple[Any, ...] = (self.P, self.S, self.steps, actions, self._active if active is None else active)
        status = self._kernel(*args, self.table, self.cfg, self.obs, self.aux, self.codes, self._threads)
        if status == STEP_SHORT_TABLE:  # a row without a time limit ran past the horizon
            self.table = self._targets(2 * len(self.table))
            return self.step(actions, active)
        return int(status)
