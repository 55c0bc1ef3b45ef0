"""Rows of spatial environments stepped by one compiled call: the single ``FreeFloatingArm3D-v0`` is one row, the
vector environment ``num_envs``; both run this same code, so a row and a single environment seeded alike are equal
bit for bit.

The step kernel (:func:`step_serial`, :func:`step_parallel`) clips each active row's action, advances its state one
control period (:mod:`ffarm.physics.spatial.kernels`: RK4 and the projection), keeps the state before the period if
the new one is not finite, measures the end-effector and the momentum, and writes the termination code and the
reward terms of the environment's rule (:class:`ffarm.environments.spatial.FreeFloatingArm3DEnv`, Rewards).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from numba import njit, prange

from ffarm.physics.dispatch import kernel_for
from ffarm.physics.layout import NON_FINITE, NOT_DONE, RUNAWAY, TRACKING_BOUND
from ffarm.physics.spatial import kernels
from ffarm.physics.spatial.params import SpatialPlantParams
from ffarm.tasks.spatial import Circle3D

# cfg: the settings every row shares.
CFG_MAX_VOLTAGE, CFG_DT, CFG_SUBSTEPS, CFG_MAX_RATE, CFG_MAX_CURRENT = 0, 1, 2, 3, 4
CFG_MAX_ERROR, CFG_ERROR_WEIGHT, CFG_VOLTAGE_WEIGHT, CFG_MAX_STEPS = 5, 6, 7, 8
CFG_KEYS = "max_voltage dt substeps max_rate max_current max_tracking_error error_weight voltage_weight max_steps"
# aux row: the step's numbers, then the voltages (n) and the torques (n).
AUX_ERROR, AUX_TRACK, AUX_VOLT, AUX_END, AUX_CLIPPED, AUX_VOLTAGE = 0, 1, 2, 3, 4, 5


@njit(cache=True, error_model="numpy")
def _step_rows(P, S, steps, actions, active, targets, cfg, measured, aux, codes, first, last):
    n = actions.shape[1]
    nq, nv = 7 + n, 6 + n
    m = S.shape[1]
    work = kernels._work(n)
    new = np.empty(m)
    u = np.empty(n)
    v_max, max_rate, max_current, max_error = (
        cfg[CFG_MAX_VOLTAGE],
        cfg[CFG_MAX_RATE],
        cfg[CFG_MAX_CURRENT],
        cfg[CFG_MAX_ERROR],
    )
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
        kernels._invariants(P[i], S[i], n, work, measured[i])
        _torques(P[i], S[i], n, aux[i])
        error = _error(measured[i], targets[i])
        if code == NOT_DONE and error > max_error:
            code = TRACKING_BOUND
        codes[i] = code
        aux[i, AUX_ERROR] = error
        aux[i, AUX_CLIPPED] = clipped
        aux[i, AUX_TRACK] = -cfg[CFG_ERROR_WEIGHT] * min(error, max_error)
        aux[i, AUX_VOLT] = -cfg[CFG_VOLTAGE_WEIGHT] * squares
        # A termination charges every period left at the worst reward a period can pay: failing never pays.
        worst = cfg[CFG_ERROR_WEIGHT] * max_error + n * cfg[CFG_VOLTAGE_WEIGHT]
        aux[i, AUX_END] = -worst * max(cfg[CFG_MAX_STEPS] - steps[i], 0.0) if code != NOT_DONE else 0.0


@njit(cache=True, error_model="numpy")
def _torques(P, s, n, row):
    """``tau = N k_tau i`` into the aux row's last ``n`` entries."""
    t = kernels.BODY * (n + 1)
    torque = P[t + kernels.GEAR] * P[t + kernels.K_TAU]
    for k in range(n):
        row[AUX_VOLTAGE + n + k] = torque * s[7 + n + 6 + n + k]


@njit(cache=True, error_model="numpy")
def step_serial(P, S, steps, actions, active, targets, cfg, measured, aux, codes, n_threads=1):
    """One control period of the active rows, in this thread (see :func:`step_parallel`)."""
    _step_rows(P, S, steps, actions, active, targets, cfg, measured, aux, codes, 0, S.shape[0])


@njit(cache=True, error_model="numpy", parallel=True)
def step_parallel(P, S, steps, actions, active, targets, cfg, measured, aux, codes, n_threads):
    """One control period of the rows where ``active``: ``S`` (N, 13 + 3n) and ``steps`` (N,) in place, their
    ``measured`` (N, 15: :func:`ffarm.physics.spatial.kernels.measure_state`), ``aux`` (N, 5 + 2n) and ``codes``
    rows written; ``actions`` (N, n) normalized, ``targets`` (N, 3) each row's target after the period, ``P``
    (N, .) each row's packed parameters. The rows are split into ``n_threads`` chunks, one per numba thread."""
    rows = S.shape[0]
    chunks = max(1, min(n_threads, rows))
    for c in prange(chunks):
        _step_rows(
            P,
            S,
            steps,
            actions,
            active,
            targets,
            cfg,
            measured,
            aux,
            codes,
            rows * c // chunks,
            rows * (c + 1) // chunks,
        )


@njit(cache=True, error_model="numpy")
def measure_rows(P, S, rows, target, measured, aux):
    """``measured``, the torques and the tracking error to ``target`` (3) in ``aux`` of the given rows (after a
    reset); their other aux entries zeroed."""
    n = (S.shape[1] - 13) // 3
    work = kernels._work(n)
    for i in rows:
        kernels._invariants(P[i], S[i], n, work, measured[i])
        for r in range(aux.shape[1]):
            aux[i, r] = 0.0
        _torques(P[i], S[i], n, aux[i])
        aux[i, AUX_ERROR] = _error(measured[i], target)


@njit(cache=True, error_model="numpy")
def _error(measured, target):
    """``||x - x_d||`` (m) of the end-effector ``measured[:3]``."""
    e0, e1, e2 = measured[0] - target[0], measured[1] - target[1], measured[2] - target[2]
    return math.sqrt(e0 * e0 + e1 * e1 + e2 * e2)


class SpatialBatch:
    """``num`` rows of one spatial environment's settings, each with its own parameters.

    ``P`` (num, .) packed parameters (:func:`ffarm.physics.spatial.kernels.pack_params`), ``S`` (num, 13 + 3n)
    states, ``steps`` (num,) periods since each row's reset; after a step or reset ``measured`` (tip position and
    velocity, momentum, centre of mass), ``aux`` (error, rewards, clipped flag, voltages, torques) and ``codes``
    hold each row's outputs. ``targets[k]`` is ``(x_d, dx_d, ddx_d)`` at ``k dt``, a table over the horizon.
    """

    def __init__(
        self,
        params: SpatialPlantParams | Sequence[SpatialPlantParams],
        num: int,
        trajectory: Circle3D,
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
        self.cfg = np.zeros(9)
        for index, key in enumerate(CFG_KEYS.split()):
            self.cfg[index] = cfg[key]
        self.table = np.concatenate(trajectory(np.arange(int(cfg["max_steps"]) + 2) * self.dt), axis=-1)
        self.measured = np.zeros((num, kernels.MEASURE))
        self.aux = np.zeros((num, AUX_VOLTAGE + 2 * self.n))
        self.codes = np.zeros(num, dtype=np.int8)
        self._active = np.ones(num, dtype=np.bool_)
        self._kernel = kernel_for(num, step_serial, step_parallel)
        import numba

        self._threads = numba.get_num_threads()

    def targets(self, k: np.ndarray) -> np.ndarray:
        """``(x_d, dx_d, ddx_d)`` (len(k), 9) at steps ``k``: the table, or the trajectory past its end."""
        if k.size and k.max() < len(self.table):
            return self.table[k]
        return np.concatenate(self.trajectory(k * self.dt), axis=-1)

    def reset_rows(self, rows: np.ndarray, states: np.ndarray) -> None:
        """Rows ``rows`` at ``states`` (len(rows), 13 + 3n), step 0, measured."""
        self.S[rows] = states
        self.steps[rows] = 0
        self.codes[rows] = NOT_DONE
        measure_rows(self.P, self.S, np.asarray(rows, dtype=np.int64), self.table[0], self.measured, self.aux)

    def step(self, actions: np.ndarray, active: np.ndarray | None = None) -> np.ndarray:
        """One period of the rows where ``active`` (all by default) under normalized ``actions`` (num, n);
        returns each row's target after it (num, 9)."""
        active = self._active if active is None else active
        targets = self.targets(self.steps + active)
        self._kernel(
            self.P,
            self.S,
            self.steps,
            actions,
            active,
            targets,
            self.cfg,
            self.measured,
            self.aux,
            self.codes,
            self._threads,
        )
        return targets
