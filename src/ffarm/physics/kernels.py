"""Compiled kernels of the plant: the environments' hot path, in numba.

:mod:`ffarm.physics.plant` is the readable, batched numpy reference (controllers and tests use
it); :mod:`ffarm.physics.lanes` computes the same quantities with scalar lane code; this module
drives that code over a batch: one control period of every active row (the step kernels,
serial and multithreaded), the observation and info rows in the layout of
:mod:`ffarm.physics.layout`, and the same lane code on plain states for tests and for anyone who
wants the plant fast. ``tests/test_kernels.py`` checks every kernel against the numpy reference
to 1e-12.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

from ffarm.physics.lanes import (
    _A1,
    _A2,
    _B0,
    _B1,
    _B2,
    _BUFFER,
    _I0,
    _I1,
    _I2,
    _KTAU,
    _L,
    _M0,
    _M1,
    _M2,
    _R_A00,
    _R_A11,
    _R_A22,
    _R_BAD,
    _R_D0,
    _R_D1,
    _R_D2,
    _R_EE,
    _R_INV_L,
    _R_INV_M,
    _R_K01,
    _R_K02,
    _R_K1,
    _R_K12,
    _R_LEV1,
    _R_LEV2,
    _R_MOM,
    _R_S,
    _R_U,
    LANES,
    N_PARAMS,
    _advance,
    _derivative,
    _kinematics,
    _rk4,
    set_drive,
)
from ffarm.physics.lanes import PARAM_NAMES as PARAM_NAMES  # re-exported: the packed layout's names
from ffarm.physics.lanes import pack_params as pack_params  # re-exported
from ffarm.physics.layout import (
    AUX_CLIPPED,
    AUX_DISTURBANCE,
    AUX_ERROR,
    AUX_MOMENTUM,
    AUX_REWARD_TERMINATION,
    AUX_REWARD_TRACKING,
    AUX_REWARD_VOLTAGE,
    AUX_SATURATED,
    AUX_TIME,
    AUX_VOLTAGE,
    CFG_CURRENT_LIMIT,
    CFG_DRIVE_SUPPLY,
    CFG_DT,
    CFG_ERROR_WEIGHT,
    CFG_MAX_CURRENT,
    CFG_MAX_ERROR,
    CFG_MAX_RATE,
    CFG_MAX_STEPS,
    CFG_MAX_VOLTAGE,
    CFG_OBS_NOISE,
    CFG_SUBSTEPS,
    CFG_VOLTAGE_WEIGHT,
    NON_FINITE,
    NOT_DONE,
    OBS_BASE_POSE,
    OBS_BASE_VEL,
    OBS_EE_POS,
    OBS_JOINT_ACC,
    OBS_JOINT_POS,
    OBS_JOINT_VEL,
    OBS_TARGET,
    OBS_TIME,
    OBS_TORQUE,
    OBS_TORQUE_RATE,
    RUNAWAY,
    TRACKING_BOUND,
)
from ffarm.physics.plant import IDEAL_DRIVE, N_STATE, Drive

# Return values of step_serial / step_parallel.
STEP_OK, STEP_BAD_ACTION, STEP_SHORT_TABLE = 0, 1, 2


# ----------------------------------------------------------------------------------------------
# Between the batch arrays (one row per environment) and the lanes of a buffer.


@njit(cache=True, error_model="numpy")
def _gather(P: np.ndarray, S: np.ndarray, i: int, j: int, u0: float, u1: float, b: np.ndarray) -> None:
    """Load environment ``i``'s parameters, constants, state and held voltage ``(u0, u1)`` into lane ``j``.

    ``D_k = sum_i m_i L_ik`` over the links' lever arms (link 1: ``(b0, a1, 0)``, link 2:
    ``(b0, a1 + b1, a2)``), ``K_kl = C_kl - D_k D_l / m_tot`` with ``C_kl = sum_i m_i L_ik L_il``,
    the diagonal ``A_kk = K_kk + I_k``, and the end-effector's lever arms ``a1 + b1``, ``a2 + b2``.
    """
    W = LANES
    for r in range(N_PARAMS):
        b[r * W + j] = P[i, r]
    b0, a1, a2, m1, m2 = P[i, _B0], P[i, _A1], P[i, _A2], P[i, _M1], P[i, _M2]
    l1 = a1 + P[i, _B1]
    m_tot = P[i, _M0] + m1 + m2
    d0 = (m1 + m2) * b0
    d1 = m1 * a1 + m2 * l1
    d2 = m2 * a2
    b[_R_INV_M * W + j] = 1.0 / m_tot
    b[_R_D0 * W + j] = d0
    b[_R_D1 * W + j] = d1
    b[_R_D2 * W + j] = d2
    b[_R_K01 * W + j] = b0 * d1 - d0 * d1 / m_tot
    b[_R_K02 * W + j] = b0 * d2 - d0 * d2 / m_tot
    b[_R_K12 * W + j] = l1 * d2 - d1 * d2 / m_tot
    b[_R_A00 * W + j] = b0 * d0 - d0 * d0 / m_tot + P[i, _I0]
    b[_R_A11 * W + j] = m1 * a1 * a1 + m2 * l1 * l1 - d1 * d1 / m_tot + P[i, _I1]
    b[_R_A22 * W + j] = m2 * a2 * a2 - d2 * d2 / m_tot + P[i, _I2]
    b[_R_INV_L * W + j] = 1.0 / P[i, _L]
    b[_R_LEV1 * W + j] = l1
    b[_R_LEV2 * W + j] = a2 + P[i, _B2]
    b[_R_U * W + j] = u0
    b[(_R_U + 1) * W + j] = u1
    for r in range(N_STATE):
        b[(_R_S + r) * W + j] = S[i, r]


@njit(cache=True, error_model="numpy")
def _observe(b: np.ndarray) -> None:
    """Lane quantities an observation needs, at the state rows: the derivative under the held
    voltage (rows ``_R_K1``: joint accelerations, current rates), end-effector, momentum."""
    _derivative(b, _R_S, _R_K1)
    _kinematics(b, True)


@njit(cache=True, error_model="numpy")
def _write_observation(
    b: np.ndarray,
    j: int,
    k: int,
    targets: np.ndarray,
    dt: float,
    sigma: float,
    noise: np.ndarray,
    e: int,
    obs: np.ndarray,
    aux: np.ndarray,
    i: int,
) -> float:
    """Lane ``j`` (after :func:`_observe`), environment ``e`` at step ``k``, into rows ``obs[i]`` and ``aux[i]``.

    The joint accelerations and the torque rate are those of the state derivative under the
    voltage held over the last period (docs/model.md, sampling note 3); the torque rate is zero at ``k = 0``.
    ``sigma * noise[e]`` (20 numbers) is added to the sensor entries. Writes and returns the
    (noisy, as measured) tracking error ``||x - x_d||`` (m), and the momentum and time.
    """
    W = LANES
    for r in range(4):
        obs[i, OBS_EE_POS + r] = b[(_R_EE + r) * W + j]  # ee_pos, ee_vel
    for r in range(6):
        obs[i, OBS_TARGET + r] = targets[k, r]  # target_pos, target_vel, target_acc
    for r in range(3):
        obs[i, OBS_BASE_POSE + r] = b[(_R_S + r) * W + j]
        obs[i, OBS_BASE_VEL + r] = b[(_R_S + 5 + r) * W + j]
    for r in range(2):
        obs[i, OBS_JOINT_POS + r] = b[(_R_S + 3 + r) * W + j]
        obs[i, OBS_JOINT_VEL + r] = b[(_R_S + 8 + r) * W + j]
        obs[i, OBS_JOINT_ACC + r] = b[(_R_K1 + 8 + r) * W + j]
        obs[i, OBS_TORQUE + r] = b[_KTAU * W + j] * b[(_R_S + 10 + r) * W + j]
        obs[i, OBS_TORQUE_RATE + r] = b[_KTAU * W + j] * b[(_R_K1 + 10 + r) * W + j] if k > 0 else 0.0
    obs[i, OBS_TIME] = k * dt
    aux[i, AUX_TIME] = k * dt
    if sigma > 0.0:
        for r in range(4):  # the noise order of layout.MEASURED_KEYS
            obs[i, OBS_EE_POS + r] += sigma * noise[e, r]
        for r in range(OBS_TIME - OBS_BASE_POSE):
            obs[i, OBS_BASE_POSE + r] += sigma * noise[e, 4 + r]
    ex, ey = obs[i, OBS_EE_POS] - obs[i, OBS_TARGET], obs[i, OBS_EE_POS + 1] - obs[i, OBS_TARGET + 1]
    error = math.sqrt(ex * ex + ey * ey)
    aux[i, AUX_ERROR] = error
    for r in range(3):
        aux[i, AUX_MOMENTUM + r] = b[(_R_MOM + r) * W + j]
    return error


@njit(cache=True, error_model="numpy")
def _step_lanes(
    P,
    S,
    U,
    steps,
    actions,
    active,
    targets,
    disturbances,
    cfg,
    noise,
    obs,
    aux,
    codes,
    first: int,
    last: int,
    b: np.ndarray,
) -> None:
    """One control period of rows ``first .. last - 1``, LANES at a time, in buffer ``b``."""
    W = LANES
    n_table = targets.shape[0]
    v_max = cfg[CFG_MAX_VOLTAGE]
    dt = cfg[CFG_DT]
    max_rate, max_current, max_error = cfg[CFG_MAX_RATE], cfg[CFG_MAX_CURRENT], cfg[CFG_MAX_ERROR]
    set_drive(b, cfg[CFG_CURRENT_LIMIT], cfg[CFG_DRIVE_SUPPLY])
    for start in range(first, last, W):
        m = min(W, last - start)
        for j in range(W):
            i = start + j if j < m else start  # spare lanes repeat a row; their results are dropped
            k = steps[i] if steps[i] + 1 < n_table else 0  # rows not stepped may be past the tables
            a0 = min(max(actions[i, 0], -1.0), 1.0)
            a1 = min(max(actions[i, 1], -1.0), 1.0)
            _gather(P, S, i, j, a0 * v_max + disturbances[k, 0], a1 * v_max + disturbances[k, 1], b)
        _advance(b, dt, int(cfg[CFG_SUBSTEPS]))
        _observe(b)
        for j in range(m):
            i = start + j
            if not active[i]:
                codes[i] = NOT_DONE
                continue
            k = steps[i] + 1
            steps[i] = k
            for r in range(N_STATE):
                S[i, r] = b[(_R_S + r) * W + j]
            U[i, 0] = b[_R_U * W + j]
            U[i, 1] = b[(_R_U + 1) * W + j]
            code = NOT_DONE
            if b[_R_BAD * W + j] != 0.0:
                code = NON_FINITE
            elif (
                abs(S[i, 7]) > max_rate
                or abs(S[i, 8]) > max_rate
                or abs(S[i, 9]) > max_rate
                or abs(S[i, 10]) > max_current
                or abs(S[i, 11]) > max_current
            ):
                code = RUNAWAY
            else:
                ex, ey = b[_R_EE * W + j] - targets[k, 0], b[(_R_EE + 1) * W + j] - targets[k, 1]
                if math.sqrt(ex * ex + ey * ey) > max_error:
                    code = TRACKING_BOUND
            codes[i] = code
            error = _write_observation(b, j, k, targets, dt, cfg[CFG_OBS_NOISE], noise, i, obs, aux, i)
            a0 = min(max(actions[i, 0], -1.0), 1.0)
            a1 = min(max(actions[i, 1], -1.0), 1.0)
            aux[i, AUX_REWARD_TRACKING] = -cfg[CFG_ERROR_WEIGHT] * min(error, max_error)
            aux[i, AUX_REWARD_VOLTAGE] = -cfg[CFG_VOLTAGE_WEIGHT] * (a0 * a0 + a1 * a1)
            # A termination charges every period left in the horizon at the worst reward a
            # period can pay (error at the bound, both motors at full voltage): failing never pays.
            rest = max(cfg[CFG_MAX_STEPS] - k, 0.0) if code != NOT_DONE else 0.0
            aux[i, AUX_REWARD_TERMINATION] = -(cfg[CFG_ERROR_WEIGHT] * max_error + 2.0 * cfg[CFG_VOLTAGE_WEIGHT]) * rest
            aux[i, AUX_VOLTAGE] = a0 * v_max
            aux[i, AUX_VOLTAGE + 1] = a1 * v_max
            aux[i, AUX_DISTURBANCE] = disturbances[k - 1, 0]
            aux[i, AUX_DISTURBANCE + 1] = disturbances[k - 1, 1]
            aux[i, AUX_SATURATED] = 1.0 if abs(actions[i, 0]) >= 1.0 else 0.0
            aux[i, AUX_SATURATED + 1] = 1.0 if abs(actions[i, 1]) >= 1.0 else 0.0
            aux[i, AUX_CLIPPED] = 1.0 if (abs(actions[i, 0]) > 1.0 or abs(actions[i, 1]) > 1.0) else 0.0


@njit(cache=True)
def _check(steps: np.ndarray, actions: np.ndarray, active: np.ndarray, n_table: int) -> int:
    """Status of a batch step before any work: a bad action, or tables too short for ``k + 1``."""
    for i in range(steps.shape[0]):
        if active[i]:
            if not (math.isfinite(actions[i, 0]) and math.isfinite(actions[i, 1])):
                return STEP_BAD_ACTION
            if steps[i] + 1 >= n_table:
                return STEP_SHORT_TABLE
    return STEP_OK


# ----------------------------------------------------------------------------------------------
# Batch entry points. The step is compiled twice around the same lane code: in the calling
# thread (one or a few environments, where a parallel launch costs more than the work) and
# split among numba's threads (thousands), each thread with its own buffer.


@njit(cache=True, error_model="numpy")
def step_serial(
    P, S, U, steps, actions, active, targets, disturbances, cfg, noise, obs, aux, codes, n_threads: int = 1
) -> int:
    """Advance the active rows of a batch by one control period in this thread (see :func:`step_parallel`;
    ``n_threads`` is ignored)."""
    status = _check(steps, actions, active, targets.shape[0])
    if status == STEP_OK:
        b = np.empty(_BUFFER)
        _step_lanes(
            P, S, U, steps, actions, active, targets, disturbances, cfg, noise, obs, aux, codes, 0, S.shape[0], b
        )
    return status


@njit(cache=True, error_model="numpy", parallel=True)
def step_parallel(
    P, S, U, steps, actions, active, targets, disturbances, cfg, noise, obs, aux, codes, n_threads: int
) -> int:
    """Advance the active rows of a batch by one control period, rows shared among numba's threads.

    ``P`` (N, 15) parameters, ``S`` (N, 12) states, ``U`` (N, 2) voltages of the last period
    (V), ``steps`` (N,) step counters and ``actions`` (N, 2) normalized actions are inputs;
    only rows where ``active`` (N,) is true are advanced: ``S``, ``U``, ``steps`` in place, and
    their ``obs`` (N, 27), ``aux`` (N, 14) and ``codes`` (N,) rows written (other rows of
    ``obs`` and ``aux`` are left as they were, their codes set to :data:`NOT_DONE`).
    ``targets`` (T, 6) is ``(x_d, dx_d, ddx_d)`` and ``disturbances`` (T, 2) the voltage
    disturbance (V), both at times ``k dt``; ``cfg`` the :data:`N_CONFIG` settings, ``noise``
    (N, 20) standard normal draws (read only if the noise level is positive). Returns
    :data:`STEP_OK`, or, touching nothing, :data:`STEP_BAD_ACTION` (an action of an active row
    is NaN or infinite) or :data:`STEP_SHORT_TABLE` (a step counter reached the tables' end).
    ``n_threads``: how many chunks to split the rows into, ``numba.get_num_threads()`` (passed
    in because reading it here would keep numba from caching the function).
    """
    status = _check(steps, actions, active, targets.shape[0])
    if status == STEP_OK:
        n = S.shape[0]
        n_groups = (n + LANES - 1) // LANES
        n_chunks = max(1, min(n_threads, n_groups))
        for c in prange(n_chunks):  # contiguous, whole lane groups per thread
            b = np.empty(_BUFFER)
            first = (n_groups * c // n_chunks) * LANES
            last = min(n, (n_groups * (c + 1) // n_chunks) * LANES)
            _step_lanes(
                P, S, U, steps, actions, active, targets, disturbances, cfg, noise, obs, aux, codes, first, last, b
            )
    return status


@njit(cache=True, error_model="numpy")
def step_members(
    P, S, U, steps, actions, active, targets, disturbances, cfg, noise, obs, aux, codes, first, last
) -> int:
    """:func:`step_serial` of a batch whose rows run several configurations (a mixture's members) in
    contiguous ranges: rows ``first[k] .. last[k] - 1`` with member ``k``'s tables ``targets[k]`` (M, T, 6),
    ``disturbances[k]`` (M, T, 2) and settings ``cfg[k]`` (M, N_CONFIG); each row computed as
    :func:`step_serial` computes it alone. The status of the first range that refuses, touching nothing."""
    for k in range(first.shape[0]):
        a, z = first[k], last[k]
        status = _check(steps[a:z], actions[a:z], active[a:z], targets.shape[1])
        if status != STEP_OK:
            return status
    b = np.empty(_BUFFER)
    for k in range(first.shape[0]):
        if first[k] < last[k]:
            _step_lanes(
                P, S, U, steps, actions, active, targets[k], disturbances[k], cfg[k], noise, obs, aux, codes,
                first[k], last[k], b,
            )  # fmt: skip
    return STEP_OK


@njit(cache=True, error_model="numpy")
def observe(P, S, U, steps, rows, targets, cfg, noise, obs, aux) -> None:
    """The observations of environments ``rows`` at their step counters, into ``obs[r]`` and ``aux[r]``
    (``r``-th of ``rows``; ``aux``'s error, momentum and time) (``obs`` and ``aux`` are ``(len(rows), .)``)."""
    b = np.empty(_BUFFER)
    set_drive(b, cfg[CFG_CURRENT_LIMIT], cfg[CFG_DRIVE_SUPPLY])
    for start in range(0, rows.shape[0], LANES):
        m = min(LANES, rows.shape[0] - start)
        for j in range(LANES):
            i = rows[start + j] if j < m else rows[start]
            _gather(P, S, i, j, U[i, 0], U[i, 1], b)
        _observe(b)
        for j in range(m):
            e = rows[start + j]
            _write_observation(b, j, steps[e], targets, cfg[CFG_DT], cfg[CFG_OBS_NOISE], noise, e, obs, aux, start + j)


# ----------------------------------------------------------------------------------------------
# The lane code on plain states, for tests and for anyone who wants the plant fast.


@njit(cache=True, error_model="numpy")
def _states(
    P: np.ndarray,
    S: np.ndarray,
    voltage: np.ndarray,
    dt: float,
    substeps: int,
    mode: int,
    current_limit: float,
    supply: float,
) -> np.ndarray:
    out = np.empty_like(S)
    b = np.empty(_BUFFER)
    set_drive(b, current_limit, supply)
    n = S.shape[0]
    for start in range(0, n, LANES):
        m = min(LANES, n - start)
        for j in range(LANES):
            i = start + j if j < m else start
            _gather(P, S, i, j, voltage[i, 0], voltage[i, 1], b)
        if mode == 0:
            _derivative(b, _R_S, _R_K1)
        elif mode == 1:
            _rk4(b, dt, substeps)
        else:
            _advance(b, dt, substeps)
        row = _R_K1 if mode == 0 else _R_S
        for j in range(m):
            for r in range(N_STATE):
                out[start + j, r] = b[(row + r) * LANES + j]
    return out


def state_derivative(P: np.ndarray, S: np.ndarray, voltage: np.ndarray, drive: Drive = IDEAL_DRIVE) -> np.ndarray:
    """``ds/dt`` (N, 12) for parameters ``P`` (N, 15), states ``S`` (N, 12), voltages (N, 2) (V) through ``drive``."""
    return _states(P, S, voltage, 0.0, 1, 0, drive.current_limit, drive.supply)


def rk4_step(
    P: np.ndarray, S: np.ndarray, voltage: np.ndarray, dt: float, substeps: int, drive: Drive = IDEAL_DRIVE
) -> np.ndarray:
    """States (N, 12) after ``dt`` (s) of ``substeps`` RK4 steps under held voltages (N, 2) (V): :func:`ffarm.physics.plant.rk4_step`."""
    return _states(P, S, voltage, dt, substeps, 1, drive.current_limit, drive.supply)


def step_states(
    P: np.ndarray, S: np.ndarray, voltage: np.ndarray, dt: float, substeps: int, drive: Drive = IDEAL_DRIVE
) -> np.ndarray:
    """The environment's integrator on states (N, 12): :func:`ffarm.physics.plant.step` (RK4 + projection)."""
    return _states(P, S, voltage, dt, substeps, 2, drive.current_limit, drive.supply)
