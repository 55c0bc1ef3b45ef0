"""The spatial controllers' laws (:mod:`ffarm.control.spatial`) compiled (numba), a loop over the rows of a batch.

Why compiled: a law is some forty small linear-algebra operations per row; as numpy over the rows, their
per-call overhead cost about 200 us per decision of one environment (four times its step) and 18 us per row at 50
rows (measured; compiled: 60 to 100 us, most of it the Python of ``predict``, and 8 us). Each function here takes the stacked generalized quantities (``J*``, ``H*``, ``c*``, ``a0`` of
:func:`ffarm.physics.spatial.generalized.generalized_rows`, or of the MuJoCo reference row by row) and the
measured rows, and returns every row's torque (or, for the DSC, voltage). The equations are the module
docstring's of :mod:`ffarm.control.spatial`; the arrays must be C-contiguous float64 (the caller's job).
tests/test_spatial_generalized.py checks :func:`pinv` against the SVD form of the rule and, closed loop, the
kernel path against the MuJoCo one and the vector env's rows against single envs; tests/test_spatial_control.py
the laws' tracking and the DSC against the planar one.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit


@njit(cache=True, error_model="numpy")
def cholesky(a):
    """``a``'s lower Cholesky factor in place (its upper part left as it was); False if ``a`` is not positive
    definite (a pivot <= 0), with ``a`` then partly overwritten."""
    m = a.shape[0]
    for j in range(m):
        d = a[j, j]
        for k in range(j):
            d -= a[j, k] * a[j, k]
        if not d > 0.0:
            return False
        d = math.sqrt(d)
        a[j, j] = d
        for i in range(j + 1, m):
            t = a[i, j]
            for k in range(j):
                t -= a[i, k] * a[j, k]
            a[i, j] = t / d
    return True


@njit(cache=True, error_model="numpy")
def cholesky_solve(factor, x):
    """``x`` in place of the solution of ``A y = x`` given ``A``'s lower factor (:func:`cholesky`)."""
    m = factor.shape[0]
    for i in range(m):
        t = x[i]
        for k in range(i):
            t -= factor[i, k] * x[k]
        x[i] = t / factor[i, i]
    for i in range(m - 1, -1, -1):
        t = x[i]
        for k in range(i + 1, m):
            t -= factor[k, i] * x[k]
        x[i] = t / factor[i, i]


@njit(cache=True, error_model="numpy")
def solve_spd(a, b):
    """``a^-1 b`` for a symmetric positive definite ``a`` (the inertia ``H*``), by Cholesky."""
    factor, x = a.copy(), b.copy()
    cholesky(factor)
    cholesky_solve(factor, x)
    return x


@njit(cache=True, error_model="numpy")
def pinv(j, threshold, max_damping):
    """``J# = J^T (J J^T + lambda^2 I)^-1`` of one ``j`` (3 x n) through its smaller Gram matrix ``G``
    (:func:`ffarm.control.spatial.damped_pinv`). ``lambda = 0`` exactly when ``sigma_min >= threshold``, that is
    when ``G - threshold^2 I`` is positive definite: a Cholesky attempt decides it, and only below the threshold is
    ``sigma_min^2`` computed (``G``'s smallest eigenvalue)."""
    wide = j.shape[1] >= j.shape[0]
    gram = j @ j.T if wide else j.T @ j
    k = gram.shape[0]
    trial = gram.copy()
    for i in range(k):
        trial[i, i] -= threshold**2
    lam2 = 0.0
    if not cholesky(trial):
        sigma_min = math.sqrt(max(np.linalg.eigvalsh(gram)[0], 0.0))
        lam2 = max_damping**2 * min(max(1.0 - (sigma_min / threshold) ** 2, 0.0), 1.0)
    for i in range(k):
        gram[i, i] += lam2
    cholesky(gram)  # positive definite: sigma_min >= threshold > 0, or lambda > 0
    rhs = np.ascontiguousarray(j.T) if wide else j.copy()  # a column of J (wide) or of J^T per row of rhs
    for col in range(rhs.shape[0]):
        cholesky_solve(gram, rhs[col])
    return rhs if wide else np.ascontiguousarray(rhs.T)  # G symmetric: (G^-1 J)^T = J^T G^-1


@njit(cache=True, error_model="numpy")
def pinv_rows(j, threshold, max_damping):
    """:func:`pinv` of each row of ``j`` (rows, 3, n)."""
    out = np.empty((j.shape[0], j.shape[2], j.shape[1]))
    for r in range(j.shape[0]):
        out[r] = pinv(j[r], threshold, max_damping)
    return out


@njit(cache=True, error_model="numpy")
def computed_torque(J, H, c, a0, e, de, acc, dq, kp, kd, d_null, threshold, max_damping):
    """``tau_d = H* J# (ddx_d - kd de - kp e - a0) + c* - d_null N dq`` of each row."""
    tau = np.empty(dq.shape)
    for r in range(dq.shape[0]):
        j, p = J[r], pinv(J[r], threshold, max_damping)
        null = dq[r] - p @ (j @ dq[r])
        tau[r] = H[r] @ (p @ (acc[r] - kd * de[r] - kp * e[r] - a0[r])) + c[r] - d_null * null
    return tau


@njit(cache=True, error_model="numpy")
def transpose_jacobian(J, e, de, dq, kp, kd, d_null, threshold, max_damping):
    """``tau_d = -J*^T (kp e + kd de) - d_null N dq`` of each row."""
    tau = np.empty(dq.shape)
    for r in range(dq.shape[0]):
        j = J[r]
        null = dq[r] - pinv(j, threshold, max_damping) @ (j @ dq[r])
        tau[r] = -(j.T @ (kp * e[r] + kd * de[r])) - d_null * null
    return tau


@njit(cache=True, error_model="numpy")
def dsc(J, H, c, z1, vd, dq, tau, a2, a3, start, qf, tauf, gains, motor, dt):
    """The DSC (4)-(9) of each row: its voltages; the filter states ``qf``, ``tauf`` (rows, n) advanced in place.

    ``a2``, ``a3`` (rows): the filters' ``1 - e^{-dt/eps}``; ``start`` (rows): the rows that start an episode;
    ``gains = (k1, k2, k3, gamma3, rho1, d_null, singular_threshold, max_damping)``; ``motor = (R0/K0, Ke0, L0/K0)``."""
    k1, k2, k3, gamma3, rho1, d_null, threshold, max_damping = gains
    r_k, k_e, l_k = motor
    u = np.empty(dq.shape)
    for r in range(dq.shape[0]):
        j, h, w = J[r], H[r], dq[r]
        p = pinv(j, threshold, max_damping)
        qbar = p @ (vd[r] - k1 * z1[r])  # (4)
        if start[r]:
            qf[r] = qbar  # dq_f(0) = qbar(0)  (5)
        ddqf, y2, z2 = (qbar - qf[r]) * (a2[r] / dt), qf[r] - qbar, w - qf[r]
        s_hat = j @ w - vd[r] + k1 * z1[r]  # (7)
        null = w - p @ (j @ w)
        inner = -k2 * z2 + j.T @ (-z1[r] + rho1 * (j @ y2) - rho1 * s_hat) + ddqf
        taubar = c[r] + h @ inner - d_null * null  # (6), plus the null-space damping
        if start[r]:
            tauf[r] = taubar  # tau_f(0) = taubar(0)  (8)
        dtauf, z3 = (taubar - tauf[r]) * (a3[r] / dt), tau[r] - tauf[r]
        u[r] = r_k * tau[r] + k_e * w + l_k * (-k3 * z3 - solve_spd(h, z2) / gamma3 + dtauf)  # (9)
        qf[r] += a2[r] * (qbar - qf[r])
        tauf[r] += a3[r] * (taubar - tauf[r])
    return u
