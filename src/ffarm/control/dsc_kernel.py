"""The DSC's control period compiled with numba: (4)-(9), (12)-(13) and (15) in scalar code, one environment at a time.

:mod:`ffarm.control.dsc` keeps the readable numpy reference (``DSCController(...,
backend="numpy")``); this module computes the same quantities, formula by formula, for a
batch of environments in one call, updating the controller's state arrays in place. A numpy
control period of one environment is some 150 operations on tiny arrays (about 0.3 ms of
interpreter and dispatch overhead); here it is a few hundred floating-point operations and 25
transcendental calls (about half a microsecond), so a user's single-environment loop is no
longer bounded by the controller. ``tests/test_dsc_kernel.py`` checks it against the reference
over whole episodes to 1e-10 (measured: 1e-13 over the paper's 120 s run).

What one call does for each environment ``i`` (row ``i`` of every array):

* episode start: a start when the controller has not seen the environment since
  :meth:`~ffarm.control.policy.Policy.reset`, when its clock went back, or when
  ``episode_start[i]``; then the weights ``W_k`` and residual estimates ``eps_hat_k`` restart
  at zero and the filters at the first virtual controls;
* the nominal ``B0 = H*``, ``J0 = J*``, ``V0 = V*`` at the measured ``(g, dg)``
  (:func:`_generalized`, the closed form of :func:`ffarm.physics.plant.generalized`);
* the control law (4)-(9) with the filters (5), (8) discretized exactly for a held input,
  the damped inverse of ``J0``, the RBF compensators, and the adaptation (12)-(13) with its two
  implicit parts (see :meth:`ffarm.control.dsc.DSCController._adapt`);
* the normalized action ``u / max_voltage`` as ``float32``, a non-finite entry replaced by 0
  and counted (never expected: the count is returned).

Constants travel in one flat ``float64`` vector (:func:`pack`, offsets ``_P_*``); observations
as one row of :data:`WIDTH` numbers per environment, the columns of :data:`OBS_KEYS` in order.
"""

from __future__ import annotations

import itertools
import math
from typing import Any

import numpy as np
from numba import njit, prange

from ffarm.physics.layout import OBSERVATION_KEYS
from ffarm.physics.nominal import NominalModel

# The observation keys the DSC reads, in the column order of its gathered rows.
OBS_KEYS = (
    "ee_pos",
    "ee_vel",
    "target_pos",
    "target_vel",
    "base_pose",
    "base_vel",
    "joint_pos",
    "joint_vel",
    "joint_acc",
    "torque",
    "torque_rate",
    "time",
)
_STARTS = dict(zip(OBS_KEYS, itertools.accumulate((OBSERVATION_KEYS[k] for k in OBS_KEYS), initial=0)))
WIDTH = sum(OBSERVATION_KEYS[k] for k in OBS_KEYS)
_X, _DX, _XD, _DXD = _STARTS["ee_pos"], _STARTS["ee_vel"], _STARTS["target_pos"], _STARTS["target_vel"]
_BASE_POSE, _BASE_VEL = _STARTS["base_pose"], _STARTS["base_vel"]
_Q, _DQ, _DDQ = _STARTS["joint_pos"], _STARTS["joint_vel"], _STARTS["joint_acc"]
_TAU, _DTAU, _TIME = _STARTS["torque"], _STARTS["torque_rate"], _STARTS["time"]

NODES = 7  # RBF nodes per network, centres j * (1, ..., 1), j = -3..3 (Section 5)
# Rows of the signals array (n, len(SIGNALS), 2): errors, filter errors, virtual controls, voltage (V).
SIGNALS = ("z1", "z2", "z3", "y2", "y3", "qbar", "taubar", "u")
SCHEDULES = ("exp", "power", "constant")  # codes 0, 1, 2 of delta(t) in (15)

# Offsets of the constants vector (see pack).
(_P_K1, _P_K2, _P_K3, _P_RHO1, _P_RHO2, _P_RHO3, _P_SCHEDULE, _P_DECAY, _P_EPS_FLOOR, _P_NEURAL, _P_WIDTH2,
 _P_THRESHOLD, _P_DAMPING, _P_R, _P_KTAU, _P_L, _P_KE, _P_DT, _P_VMAX, _P_MTOT, _P_D0, _P_D1, _P_D2,
 _P_C00, _P_C01, _P_C02, _P_C11, _P_C12, _P_C22, _P_I0, _P_I1, _P_I2, _P_E0, _P_E1, _P_E2,
 _P_RATES) = range(36)  # fmt: skip
N_CONSTANTS = _P_RATES + 12  # then per network k: dt/beta, dt alpha/beta, dt/mu, dt nu/mu of (12)-(13)


def pack(model: NominalModel, gains: Any, options: Any, rates: tuple[tuple[float, ...], ...]) -> np.ndarray:
    """The constants vector of the kernels: gains, options, nominal motor, nominal robot, rates.

    ``gains`` and ``options`` are the controller's :class:`~ffarm.control.dsc.DSCGains` and
    :class:`~ffarm.control.dsc.DSCOptions` (not imported here: that module imports this one);
    ``rates`` its per-network adaptation rates.

    The robot enters through the constants of :mod:`ffarm.physics.plant`'s closed form: with the
    lever arms ``L[i, k]`` (point i = ``r0 + sum_k L[i, k] e(psi_k)``; link 1 ``(b0, a1, 0)``,
    link 2 ``(b0, a1 + b1, a2)``, end-effector ``(b0, a1 + b1, a2 + b2)``), ``D_k = sum_i m_i
    L_ik`` and ``C_kl = sum_i m_i L_ik L_il`` over the three bodies, the inertias ``I_k`` and
    the end-effector's lever arms ``E_k``.
    """
    m, g, o = model.motor, gains, options
    out = np.array([
        g.k1, g.k2, g.k3, g.rho1, g.rho2, g.rho3, SCHEDULES.index(o.schedule), o.decay, o.eps_floor, float(o.neural),
        o.rbf_width**2, o.singular_threshold, o.max_damping, m.R, m.k_tau, m.L, m.k_e, model.dt, model.max_voltage,
        *_robot_constants(model), *itertools.chain.from_iterable(rates),
    ], dtype=np.float64)  # fmt: skip
    assert out.shape == (N_CONSTANTS,)
    return out


def _robot_constants(model: NominalModel) -> list[float]:
    """The robot's entries of the constants vector, from ``_P_MTOT`` to ``_P_E2`` (see :func:`pack`)."""
    p = model.robot
    levers = np.array([[0.0, 0.0, 0.0], [p.b0, p.a1, 0.0], [p.b0, p.a1 + p.b1, p.a2]])
    masses = np.array([p.m0, p.m1, p.m2])
    d = masses @ levers
    c = levers.T @ (masses[:, None] * levers)
    return [masses.sum(), *d, c[0, 0], c[0, 1], c[0, 2], c[1, 1], c[1, 2], c[2, 2], p.I0, p.I1, p.I2,
            p.b0, p.a1 + p.b1, p.a2 + p.b2]  # fmt: skip


def model_constants(model: NominalModel) -> np.ndarray:
    """A constants vector holding only the nominal robot (what :func:`generalized` reads; the rest zero)."""
    out = np.zeros(N_CONSTANTS)
    out[_P_MTOT : _P_E2 + 1] = _robot_constants(model)
    return out


@njit(cache=True, error_model="numpy")
def generalized(p: np.ndarray, g: np.ndarray, dg: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(B0, J0, V0)`` of :func:`ffarm.physics.plant.generalized` for rows ``g``, ``dg`` (n, 5):
    ``(n, 2, 2)``, ``(n, 2, 2)``, ``(n, 2)``, compiled (``p`` from :func:`model_constants` or :func:`pack`)."""
    n = g.shape[0]
    b0, j0, v0 = np.empty((n, 2, 2)), np.empty((n, 2, 2)), np.empty((n, 2))
    for i in range(n):
        (b0[i, 0, 0], b0[i, 0, 1], b0[i, 1, 0], b0[i, 1, 1], j0[i, 0, 0], j0[i, 0, 1], j0[i, 1, 0], j0[i, 1, 1],
         v0[i, 0], v0[i, 1]) = _generalized(p, g[i, 2], g[i, 3], g[i, 4], dg[i, 2], dg[i, 3], dg[i, 4])  # fmt: skip
    return b0, j0, v0


# ----------------------------------------------------------------------------------------------
# Building blocks (each the scalar form of a numpy function of ffarm.control or ffarm.physics).


@njit(cache=True, error_model="numpy")
def _generalized(p: np.ndarray, th0: float, q1: float, q2: float, dth0: float, dq1: float, dq2: float):
    """``(H*, J*, V*)`` of :func:`ffarm.physics.plant.generalized` at the nominal constants: 10 scalars.

    In the segment angles ``psi = (th0 + pi/2, phi1, phi2)`` the mass matrix has the blocks
    ``H_bb = [[m_tot I, R_0], [R_0^T, N_00]]``, ``H_bm = [[R_1, R_2], [N_01, N_02]]``,
    ``H_mm = N[1:, 1:]``, where ``R_j = sum_{k >= j} D_k e'(psi_k)`` and ``N = S^T M_psi S``
    with ``M_psi,kl = C_kl cos(psi_k - psi_l) + I_k delta_kl`` (the translation of the base
    does not enter). ``H_bb`` is solved by eliminating the translation first: ``z = (y - R_0 .
    X / m_tot) / (N_00 - |R_0|^2 / m_tot)``, ``x = (X - R_0 z) / m_tot``; the denominator is
    the base's barycentric inertia, positive. Then ``H* = H_mm - H_bm^T H_bb^-1 H_bm``,
    ``J* = J_m - J_b H_bb^-1 H_bm`` and ``V* = c_m - H_bm^T H_bb^-1 c_b`` (2).
    """
    psi0 = th0 + 0.5 * math.pi
    psi1 = psi0 + q1
    psi2 = psi1 + q2
    c0, s0, c1, s1, c2, s2 = (
        math.cos(psi0),
        math.sin(psi0),
        math.cos(psi1),
        math.sin(psi1),
        math.cos(psi2),
        math.sin(psi2),
    )
    mt, d0, d1, d2 = p[_P_MTOT], p[_P_D0], p[_P_D1], p[_P_D2]
    k00, k01, k02, k11, k12, k22 = p[_P_C00], p[_P_C01], p[_P_C02], p[_P_C11], p[_P_C12], p[_P_C22]
    # M_psi (symmetric) and N = S^T M_psi S: N_ij sums M_psi over k >= i, l >= j.
    m00 = k00 + p[_P_I0]
    m11 = k11 + p[_P_I1]
    m22 = k22 + p[_P_I2]
    m01 = k01 * (c0 * c1 + s0 * s1)
    m02 = k02 * (c0 * c2 + s0 * s2)
    m12 = k12 * (c1 * c2 + s1 * s2)
    n22 = m22
    n12 = m12 + m22
    n11 = m11 + 2.0 * m12 + m22
    n02 = m02 + m12 + m22
    n01 = m01 + m02 + m11 + 2.0 * m12 + m22
    n00 = m00 + m11 + m22 + 2.0 * (m01 + m02 + m12)
    # R_j = sum_{k >= j} D_k e'(psi_k), e' = (-sin, cos).
    r2x, r2y = -d2 * s2, d2 * c2
    r1x, r1y = r2x - d1 * s1, r2y + d1 * c1
    r0x, r0y = r1x - d0 * s0, r1y + d0 * c0
    # Coriolis: c_r = -sum_k D_k dpsi_k^2 e_k; c_psi,k = sum_l C_kl sin(psi_k - psi_l) dpsi_l^2; c_th = S^T c_psi.
    dpsi1 = dth0 + dq1
    dpsi2 = dpsi1 + dq2
    w0, w1, w2 = dth0 * dth0, dpsi1 * dpsi1, dpsi2 * dpsi2
    crx = -(d0 * w0 * c0 + d1 * w1 * c1 + d2 * w2 * c2)
    cry = -(d0 * w0 * s0 + d1 * w1 * s1 + d2 * w2 * s2)
    s01, s02, s12 = s0 * c1 - c0 * s1, s0 * c2 - c0 * s2, s1 * c2 - c1 * s2  # sin(psi_k - psi_l)
    cp0 = k01 * s01 * w1 + k02 * s02 * w2
    cp1 = -k01 * s01 * w0 + k12 * s12 * w2
    cp2 = -k02 * s02 * w0 - k12 * s12 * w1
    cm2 = cp2
    cm1 = cp1 + cp2
    cth = cp0 + cp1 + cp2
    # End-effector Jacobian: dx/dpsi_k = E_k e'(psi_k); the columns of S sum them over k >= j.
    e0, e1, e2 = p[_P_E0], p[_P_E1], p[_P_E2]
    j2x, j2y = -e2 * s2, e2 * c2
    j1x, j1y = j2x - e1 * s1, j2y + e1 * c1
    j0x, j0y = j1x - e0 * s0, j1y + e0 * c0
    # H_bb^-1 applied to the columns (R_1, N_01), (R_2, N_02), (c_r, c_th).
    schur = n00 - (r0x * r0x + r0y * r0y) / mt
    za = (n01 - (r0x * r1x + r0y * r1y) / mt) / schur
    xa, ya = (r1x - r0x * za) / mt, (r1y - r0y * za) / mt
    zb = (n02 - (r0x * r2x + r0y * r2y) / mt) / schur
    xb, yb = (r2x - r0x * zb) / mt, (r2y - r0y * zb) / mt
    zc = (cth - (r0x * crx + r0y * cry) / mt) / schur
    xc, yc = (crx - r0x * zc) / mt, (cry - r0y * zc) / mt
    b00 = n11 - (r1x * xa + r1y * ya + n01 * za)
    b01 = n12 - (r1x * xb + r1y * yb + n01 * zb)
    b10 = n12 - (r2x * xa + r2y * ya + n02 * za)
    b11 = n22 - (r2x * xb + r2y * yb + n02 * zb)
    jj00 = j1x - (xa + j0x * za)
    jj01 = j2x - (xb + j0x * zb)
    jj10 = j1y - (ya + j0y * za)
    jj11 = j2y - (yb + j0y * zb)
    v0 = cm1 - (r1x * xc + r1y * yc + n01 * zc)
    v1 = cm2 - (r2x * xc + r2y * yc + n02 * zc)
    return b00, b01, b10, b11, jj00, jj01, jj10, jj11, v0, v1


@njit(cache=True, error_model="numpy")
def _damped_solve(a: float, b: float, c: float, d: float, v0: float, v1: float, threshold: float, max_damping: float):
    """:func:`ffarm.control.linalg.damped_solve` for one ``J = [[a, b], [c, d]]``: ``J^T (J J^T + lambda^2 I)^-1 v``."""
    fro2 = a * a + b * b + c * c + d * d
    det = a * d - b * c
    sigma_max2 = 0.5 * (fro2 + math.sqrt(max(fro2 * fro2 - 4.0 * det * det, 0.0)))
    sigma_min2 = det * det / max(sigma_max2, 1e-300)
    lam2 = max_damping**2 * min(max(1.0 - sigma_min2 / threshold**2, 0.0), 1.0)
    p, r, q = a * a + b * b + lam2, a * c + b * d, c * c + d * d + lam2
    det_m = det * det + lam2 * (fro2 + lam2)
    w0, w1 = (q * v0 - r * v1) / det_m, (p * v1 - r * v0) / det_m
    return a * w0 + c * w1, b * w0 + d * w1


@njit(cache=True, error_model="numpy")
def _basis(theta: np.ndarray, row: np.ndarray, first: int, second: int, third: int, width2: float) -> None:
    """``theta[j] = exp(-||r - c_j 1|| / width^2)`` (Section 5) for ``r`` the 2-vectors at columns
    ``first``, ``second`` and (if ``third >= 0``) ``third`` of ``row``; centres ``c_j = j - 3``."""
    for j in range(NODES):
        c = j - 0.5 * (NODES - 1)
        a0, a1, b0, b1 = row[first] - c, row[first + 1] - c, row[second] - c, row[second + 1] - c
        ss = a0 * a0 + a1 * a1 + b0 * b0 + b1 * b1
        if third >= 0:
            c0, c1 = row[third] - c, row[third + 1] - c
            ss += c0 * c0 + c1 * c1
        theta[j] = math.exp(-math.sqrt(ss) / width2)


@njit(cache=True, error_model="numpy")
def _weighted(w: np.ndarray, theta: np.ndarray):
    """``W^T Theta`` (2 scalars) of one network of one environment."""
    x0, x1 = 0.0, 0.0
    for j in range(NODES):
        x0 += w[j, 0] * theta[j]
        x1 += w[j, 1] * theta[j]
    return x0, x1


@njit(cache=True, error_model="numpy")
def _adapt(
    w: np.ndarray,
    e: np.ndarray,
    theta: np.ndarray,
    p: np.ndarray,
    net: int,
    sigma0: float,
    sigma1: float,
    z0: float,
    z1: float,
    xi0: float,
    xi1: float,
    coupling: float,
) -> None:
    """One sample of (12)/(13) for one network: :meth:`ffarm.control.dsc.DSCController._adapt`.

    Implicit leakage ``W+ = (W + dt/beta Theta sigma^T) / (1 + dt alpha ||z||^2 / beta)`` (same
    for ``eps_hat``); with ``coupling`` ``c``, ``sigma`` is taken at the updated estimate,
    ``sigma+ = (sigma - c (Xi_leak - Xi_hat)) / (1 + c G)``.
    """
    rate_w, leak_rate_w = p[_P_RATES + 4 * net], p[_P_RATES + 4 * net + 1]
    rate_e, leak_rate_e = p[_P_RATES + 4 * net + 2], p[_P_RATES + 4 * net + 3]
    zz = z0 * z0 + z1 * z1
    leak_w = 1.0 + leak_rate_w * zz
    leak_e = 1.0 + leak_rate_e * zz
    if coupling != 0.0:
        wt0, wt1 = _weighted(w, theta)
        tt = 0.0
        for j in range(NODES):
            tt += theta[j] * theta[j]
        leak_only0 = wt0 / leak_w + e[0] / leak_e
        leak_only1 = wt1 / leak_w + e[1] / leak_e
        gain = rate_w * tt / leak_w + rate_e / leak_e
        sigma0 = (sigma0 - coupling * (leak_only0 - xi0)) / (1.0 + coupling * gain)
        sigma1 = (sigma1 - coupling * (leak_only1 - xi1)) / (1.0 + coupling * gain)
    for j in range(NODES):
        w[j, 0] = (w[j, 0] + rate_w * theta[j] * sigma0) / leak_w
        w[j, 1] = (w[j, 1] + rate_w * theta[j] * sigma1) / leak_w
    e[0] = (e[0] + rate_e * sigma0) / leak_e
    e[1] = (e[1] + rate_e * sigma1) / leak_e


# ----------------------------------------------------------------------------------------------
# One control period of one environment, and the drivers over a batch.


@njit(cache=True, error_model="numpy")
def _period(
    i: int,
    obs: np.ndarray,
    episode_start: np.ndarray,
    started: np.ndarray,
    last_time: np.ndarray,
    p: np.ndarray,
    W: np.ndarray,
    eps_hat: np.ndarray,
    qf: np.ndarray,
    tauf: np.ndarray,
    eps: np.ndarray,
    theta: np.ndarray,
    sig: np.ndarray,
    action: np.ndarray,
) -> int:
    """Environment ``i``'s voltage, state update and action (see the module docstring); 1 if the action was not finite."""
    row = obs[i]
    t = row[_TIME]
    start = (not started[i]) or t < last_time[i] or episode_start[i]
    started[i] = True
    last_time[i] = t
    if start:
        for k in range(3):
            eps_hat[k, i, 0] = 0.0
            eps_hat[k, i, 1] = 0.0
            for j in range(NODES):
                W[k, i, j, 0] = 0.0
                W[k, i, j, 1] = 0.0
    k1, k2, k3, rho1, dt = p[_P_K1], p[_P_K2], p[_P_K3], p[_P_RHO1], p[_P_DT]
    neural = p[_P_NEURAL] != 0.0
    width2 = p[_P_WIDTH2]

    # Filter gains eps_i = max(rho_i delta(t), eps_floor) (15), Remark 4.
    schedule, decay = p[_P_SCHEDULE], p[_P_DECAY]
    delta = math.exp(-decay * t) if schedule == 0.0 else ((1.0 + t) ** (-decay) if schedule == 1.0 else 1.0)
    eps2 = max(p[_P_RHO2] * delta, p[_P_EPS_FLOOR])
    eps3 = max(p[_P_RHO3] * delta, p[_P_EPS_FLOOR])
    # Filters (5), (8) under a held input: the state moves by a fraction 1 - e^{-dt/eps} of its distance to the input.
    a2 = -math.expm1(-dt / eps2)
    a3 = -math.expm1(-dt / eps3)
    b00, b01, b10, b11, j00, j01, j10, j11, v0, v1 = _generalized(
        p, row[_BASE_POSE + 2], row[_Q], row[_Q + 1], row[_BASE_VEL + 2], row[_DQ], row[_DQ + 1]
    )
    x0, x1, dx0, dx1 = row[_X], row[_X + 1], row[_DX], row[_DX + 1]
    xd0, xd1, dxd0, dxd1 = row[_XD], row[_XD + 1], row[_DXD], row[_DXD + 1]
    dq0, dq1, tau0, tau1 = row[_DQ], row[_DQ + 1], row[_TAU], row[_TAU + 1]

    # Step 1: task-space error and the virtual control for dq.
    z10, z11 = x0 - xd0, x1 - xd1
    xi10, xi11 = 0.0, 0.0
    if neural:
        _basis(theta[i, 0], row, _Q, _DQ, -1, width2)
        xi10, xi11 = _weighted(W[0, i], theta[i, 0])
        xi10, xi11 = xi10 + eps_hat[0, i, 0], xi11 + eps_hat[0, i, 1]
    qbar0, qbar1 = _damped_solve(
        j00, j01, j10, j11, -k1 * z10 + dxd0 - xi10, -k1 * z11 + dxd1 - xi11, p[_P_THRESHOLD], p[_P_DAMPING]
    )  # (4)
    if start:  # dq_f(0) = qbar(0)  (5)
        qf[i, 0], qf[i, 1] = qbar0, qbar1
    qf0, qf1 = qf[i, 0], qf[i, 1]
    ddqf0, ddqf1 = (qbar0 - qf0) * (a2 / dt), (qbar1 - qf1) * (a2 / dt)  # slope of dq_f over the sample (5)
    y20, y21 = qf0 - qbar0, qf1 - qbar1

    # Step 2: joint-rate error and the virtual control for tau.
    z20, z21 = dq0 - qf0, dq1 - qf1
    sh0 = j00 * dq0 + j01 * dq1 + xi10 - dxd0 + k1 * z10  # (7)
    sh1 = j10 * dq0 + j11 * dq1 + xi11 - dxd1 + k1 * z11
    xi20, xi21 = 0.0, 0.0
    if neural:
        _basis(theta[i, 1], row, _Q, _DQ, _DDQ, width2)
        xi20, xi21 = _weighted(W[1, i], theta[i, 1])
        xi20, xi21 = xi20 + eps_hat[1, i, 0], xi21 + eps_hat[1, i, 1]
    jy0, jy1 = j00 * y20 + j01 * y21, j10 * y20 + j11 * y21  # J0 y2
    in0 = (
        -k2 * z20
        - (j00 * z10 + j10 * z11)
        + rho1 * (j00 * jy0 + j10 * jy1)
        - rho1 * (j00 * sh0 + j10 * sh1)
        - xi20
        + ddqf0
    )
    in1 = (
        -k2 * z21
        - (j01 * z10 + j11 * z11)
        + rho1 * (j01 * jy0 + j11 * jy1)
        - rho1 * (j01 * sh0 + j11 * sh1)
        - xi21
        + ddqf1
    )
    taubar0, taubar1 = v0 + (b00 * in0 + b01 * in1), v1 + (b10 * in0 + b11 * in1)  # (6)
    if start:  # tau_f(0) = taubar(0)  (8)
        tauf[i, 0], tauf[i, 1] = taubar0, taubar1
    tf0, tf1 = tauf[i, 0], tauf[i, 1]
    dtauf0, dtauf1 = (taubar0 - tf0) * (a3 / dt), (taubar1 - tf1) * (a3 / dt)  # slope of tau_f over the sample (8)
    y30, y31 = tf0 - taubar0, tf1 - taubar1

    # Step 3: torque error and the armature voltage.
    z30, z31 = tau0 - tf0, tau1 - tf1
    xi30, xi31 = 0.0, 0.0
    if neural:
        _basis(theta[i, 2], row, _TAU, _DTAU, _DQ, width2)
        xi30, xi31 = _weighted(W[2, i], theta[i, 2])
        xi30, xi31 = xi30 + eps_hat[2, i, 0], xi31 + eps_hat[2, i, 1]
    det = b00 * b11 - b01 * b10  # B0^-1 z2, B0 symmetric positive definite
    bz0, bz1 = (b11 * z20 - b01 * z21) / det, (b00 * z21 - b10 * z20) / det
    r_ohm, k_tau, ind, k_e = p[_P_R], p[_P_KTAU], p[_P_L], p[_P_KE]
    u0 = r_ohm / k_tau * tau0 + k_e * dq0 + ind / k_tau * (-xi30 - k3 * z30 - bz0 + dtauf0)  # (9)
    u1 = r_ohm / k_tau * tau1 + k_e * dq1 + ind / k_tau * (-xi31 - k3 * z31 - bz1 + dtauf1)

    # Adaptation (12)-(13), with the measured sliding variable s = dx - dx_d + k1 z1.
    if neural:
        s0, s1 = dx0 - dxd0 + k1 * z10, dx1 - dxd1 + k1 * z11
        _adapt(
            W[0, i],
            eps_hat[0, i],
            theta[i, 0],
            p,
            0,
            z10 + 2.0 * rho1 * (s0 - jy0),
            z11 + 2.0 * rho1 * (s1 - jy1),
            z10,
            z11,
            xi10,
            xi11,
            2.0 * rho1,
        )  # (12)
        _adapt(W[1, i], eps_hat[1, i], theta[i, 1], p, 1, z20, z21, z20, z21, xi20, xi21, 0.0)  # (13)
        _adapt(W[2, i], eps_hat[2, i], theta[i, 2], p, 2, z30, z31, z30, z31, xi30, xi31, 0.0)  # (13)

    # Advance the filters to the next sample (exact for the held inputs qbar, taubar).
    qf[i, 0] = qf0 + a2 * (qbar0 - qf0)
    qf[i, 1] = qf1 + a2 * (qbar1 - qf1)
    tauf[i, 0] = tf0 + a3 * (taubar0 - tf0)
    tauf[i, 1] = tf1 + a3 * (taubar1 - tf1)
    eps[i, 0], eps[i, 1] = eps2, eps3
    out = sig[i]
    out[0, 0], out[0, 1], out[1, 0], out[1, 1], out[2, 0], out[2, 1] = z10, z11, z20, z21, z30, z31
    out[3, 0], out[3, 1], out[4, 0], out[4, 1] = y20, y21, y30, y31
    out[5, 0], out[5, 1], out[6, 0], out[6, 1], out[7, 0], out[7, 1] = qbar0, qbar1, taubar0, taubar1, u0, u1
    # The normalized action; a non-finite entry (never expected) becomes 0 volts, as in Policy.predict.
    vmax = p[_P_VMAX]
    a0, a1 = u0 / vmax, u1 / vmax
    bad = 0
    if not (math.isfinite(a0) and math.isfinite(a1)):
        bad = 1
        a0 = a0 if math.isfinite(a0) else 0.0
        a1 = a1 if math.isfinite(a1) else 0.0
    action[i, 0] = a0
    action[i, 1] = a1
    return bad


@njit(cache=True, error_model="numpy")
def step_serial(obs, episode_start, started, last_time, p, W, eps_hat, qf, tauf, eps, theta, sig, action) -> int:
    """One control period of every environment (rows of ``obs``), one after the other; returns the count of non-finite actions."""
    bad = 0
    for i in range(obs.shape[0]):
        bad += _period(i, obs, episode_start, started, last_time, p, W, eps_hat, qf, tauf, eps, theta, sig, action)
    return bad


@njit(cache=True, error_model="numpy", parallel=True)
def step_parallel(obs, episode_start, started, last_time, p, W, eps_hat, qf, tauf, eps, theta, sig, action) -> int:
    """:func:`step_serial` with the environments shared among numba's threads (bit-identical results)."""
    bad = 0
    for i in prange(obs.shape[0]):
        bad += _period(i, obs, episode_start, started, last_time, p, W, eps_hat, qf, tauf, eps, theta, sig, action)
    return bad
