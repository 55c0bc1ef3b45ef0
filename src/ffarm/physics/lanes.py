"""The plant's lane code in numba: one control period of up to four environments per SIMD instruction.

:mod:`ffarm.physics.plant` is the readable, batched numpy reference (controllers and tests use it);
this module computes the same quantities with scalar code compiled by numba, so that one
control period of one environment (4 RK4 substeps by default, 16 evaluations of the state derivative,
the projection onto the invariants, the observation) costs about a microsecond instead of a
millisecond of numpy calls on tiny arrays. ``tests/test_kernels.py`` checks every kernel
against :mod:`ffarm.physics.plant` to 1e-12.

How the derivative is solved (no 5x5 factorization). In the segment angles
``psi = (th0 + pi/2, phi1, phi2)`` (see :mod:`ffarm.physics.plant`) the base's translational rows of
(1) read ``m_tot ddr0 + sum_k D_k (e'(psi_k) ddpsi_k - dpsi_k^2 e(psi_k)) = 0``: no external
force, so the centre of mass does not accelerate. Eliminating ``ddr0`` from the rotational
rows leaves a 3x3 symmetric positive definite system with the *barycentric* constants
``K_kl = C_kl - D_k D_l / m_tot``::

    A(psi) ddpsi = Q_psi - b,   A_kl = K_kl cos(psi_k - psi_l) + I_k delta_kl,
                                b_k  = sum_l K_kl sin(psi_k - psi_l) dpsi_l^2,

where ``Q_psi = S^-T (0, tau1, tau2) = (-tau1, tau1 - tau2, tau2)`` (each joint torque turns
its outer body and reacts on the inner one). ``A`` depends only on the joint angles. It is
solved in closed form with its adjugate (Cramer's rule, fine for a well-conditioned 3x3), then
``ddth = S^-1 ddpsi`` and ``ddr0`` follows from the translational rows. This is the same
elimination as the Schur complement ``H*`` of docs/model.md, carried out in the coordinates where
the coefficients are constant. A control period is :func:`ffarm.physics.plant.step`: RK4 under the
held voltage, then the projection onto the conserved momentum and centre-of-mass motion.

How it is made fast: environments are processed in *lanes* of :data:`LANES`, every quantity
stored as a row of ``LANES`` numbers in one flat per-thread buffer at offsets known when numba
compiles (``_R_*`` below). Each formula is then a loop over the lanes that LLVM turns into SIMD
instructions, four environments per instruction. Two things make that possible: the
``numpy`` error model (a Python ``ZeroDivisionError`` check would block it) and
:func:`_sincos`, a sine and cosine in plain arithmetic (Cody-Waite reduction by pi/2 in three
parts, Taylor polynomials to degree 17/18 on ``[-pi/4, pi/4]``: within 1-2 ulp of the C
library for ``|x| < 1e6`` rad), since a call to the C library cannot be vectorized. The same
lane code serves one environment (in lane 0) and thousands, so the single and the vector
environment compute bit-identical results.

Parameters travel as a flat ``float64`` vector of :data:`PARAM_NAMES` (one row per
environment, since the ``uncertain`` scenario draws the true parameters per episode). Every
kernel is compiled with ``cache=True``: the first import on a machine compiles (seconds, see
``ffarm bench``), later imports load the cached machine code.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
from numba import njit

from ffarm.physics.plant import N_STATE, MotorParams, PlantParams, RobotParams

PARAM_NAMES = tuple(f.name for f in dataclasses.fields(RobotParams)) + tuple(
    f.name for f in dataclasses.fields(MotorParams)
)
N_PARAMS = len(PARAM_NAMES)
(_B0, _A1, _B1, _A2, _B2, _M0, _M1, _M2, _I0, _I1, _I2, _KTAU, _L, _R, _KE) = range(N_PARAMS)

# Environments per lane group: four float64 lanes fill one 256-bit SIMD register.
LANES = 4
# Rows of the lane buffer (each LANES numbers): the 15 parameters, derived constants
# (see _gather), the held voltage, the state, its copy before the step, the RK4 stage state and
# slopes, the invariants, the end-effector (x, y, dx, dy), a "state not finite" flag and the
# drive's current limit (A) and supply (V) (:func:`set_drive`; infinite: the ideal drive).
(_R_INV_M, _R_D0, _R_D1, _R_D2, _R_K01, _R_K02, _R_K12, _R_A00, _R_A11, _R_A22, _R_INV_L, _R_LEV1, _R_LEV2) = range(
    N_PARAMS, N_PARAMS + 13
)
_R_U = N_PARAMS + 13
_R_S = _R_U + 2
_R_PREV = _R_S + N_STATE
_R_Y = _R_PREV + N_STATE
_R_K1 = _R_Y + N_STATE
_R_K2 = _R_K1 + N_STATE
_R_K3 = _R_K2 + N_STATE
_R_K4 = _R_K3 + N_STATE
_R_MOM = _R_K4 + N_STATE
_R_COM = _R_MOM + 3
_R_EE = _R_COM + 2
_R_BAD = _R_EE + 4
_R_ILIM = _R_BAD + 1
_R_VSUP = _R_ILIM + 1
_BUFFER = (_R_VSUP + 1) * LANES

_HALF_PI = 0.5 * math.pi
_TWO_OVER_PI = 2.0 / math.pi
# pi/2 = _PIO2_1 + _PIO2_2 + _PIO2_3 to 1e-37; the first two have 33 significant bits, so
# k * _PIO2_1 and k * _PIO2_2 are exact for |k| < 2^20.
_PIO2_1 = float.fromhex("0x1.921fb544p+0")
_PIO2_2 = float.fromhex("0x1.0b4611a6p-34")
_PIO2_3 = float.fromhex("0x1.3198a2e037073p-69")


def pack_params(p: PlantParams) -> np.ndarray:
    """The flat parameter vector (``float64``, :data:`PARAM_NAMES` order) of ``p``."""
    return np.array([getattr(p.robot if i < 11 else p.motor, n) for i, n in enumerate(PARAM_NAMES)])


# ----------------------------------------------------------------------------------------------
# Lane code: every function loops over the LANES environments of one buffer.


@njit(cache=True, error_model="numpy")
def _sincos(x: float) -> tuple[float, float]:
    """``(sin x, cos x)`` in arithmetic only, so that loops calling it vectorize (see the module docstring)."""
    k = math.floor(x * _TWO_OVER_PI + 0.5)
    r = ((x - k * _PIO2_1) - k * _PIO2_2) - k * _PIO2_3  # x - k pi/2, in [-pi/4, pi/4]
    r2 = r * r
    sin_r = r * (
        1.0
        + r2
        * (
            -1.0 / 6.0
            + r2
            * (
                1.0 / 120.0
                + r2
                * (
                    -1.0 / 5040.0
                    + r2
                    * (
                        1.0 / 362880.0
                        + r2
                        * (
                            -1.0 / 39916800.0
                            + r2 * (1.0 / 6227020800.0 + r2 * (-1.0 / 1307674368000.0 + r2 / 355687428096000.0))
                        )
                    )
                )
            )
        )
    )
    cos_r = 1.0 + r2 * (
        -0.5
        + r2
        * (
            1.0 / 24.0
            + r2
            * (
                -1.0 / 720.0
                + r2
                * (
                    1.0 / 40320.0
                    + r2
                    * (
                        -1.0 / 3628800.0
                        + r2
                        * (
                            1.0 / 479001600.0
                            + r2 * (-1.0 / 87178291200.0 + r2 * (1.0 / 20922789888000.0 - r2 / 6402373705728000.0))
                        )
                    )
                )
            )
        )
    )
    # Quadrant k mod 4 from the fraction of k / 4 (exact in binary): sin(r + k pi/2), cos(r + k pi/2).
    quarter = k * 0.25 - math.floor(k * 0.25)
    odd = quarter == 0.25 or quarter == 0.75
    s = cos_r if odd else sin_r
    c = sin_r if odd else cos_r
    s_sign = -1.0 if quarter >= 0.5 else 1.0
    c_sign = -1.0 if (quarter == 0.25 or quarter == 0.5) else 1.0
    return s * s_sign, c * c_sign


@njit(cache=True, error_model="numpy")
def _derivative(b: np.ndarray, rs: int, ro: int) -> None:
    """Rows ``ro..ro+11`` = ``ds/dt`` at the state in rows ``rs..rs+11`` under the held voltage: (1) and (3)."""
    W = LANES
    for j in range(W):
        psi0 = b[(rs + 2) * W + j] + _HALF_PI
        psi1 = psi0 + b[(rs + 3) * W + j]
        psi2 = psi1 + b[(rs + 4) * W + j]
        s0, c0 = _sincos(psi0)
        s1, c1 = _sincos(psi1)
        s2, c2 = _sincos(psi2)
        # cos and sin of psi_k - psi_l from the absolute ones, as plant.mass_matrix does.
        c10, s10 = c1 * c0 + s1 * s0, s1 * c0 - c1 * s0
        c20, s20 = c2 * c0 + s2 * s0, s2 * c0 - c2 * s0
        c21, s21 = c2 * c1 + s2 * s1, s2 * c1 - c2 * s1
        dpsi0 = b[(rs + 7) * W + j]
        dq1 = b[(rs + 8) * W + j]
        dq2 = b[(rs + 9) * W + j]
        dpsi1 = dpsi0 + dq1
        dpsi2 = dpsi1 + dq2
        w0, w1, w2 = dpsi0 * dpsi0, dpsi1 * dpsi1, dpsi2 * dpsi2
        k01, k02, k12 = b[_R_K01 * W + j], b[_R_K02 * W + j], b[_R_K12 * W + j]
        i1, i2 = b[(rs + 10) * W + j], b[(rs + 11) * W + j]
        tau1 = b[_KTAU * W + j] * i1
        tau2 = b[_KTAU * W + j] * i2
        # Right-hand side Q_psi - b.
        r0 = -tau1 + k01 * s10 * w1 + k02 * s20 * w2
        r1 = tau1 - tau2 - k01 * s10 * w0 + k12 * s21 * w2
        r2 = tau2 - k02 * s20 * w0 - k12 * s21 * w1
        a00, a11, a22 = b[_R_A00 * W + j], b[_R_A11 * W + j], b[_R_A22 * W + j]
        a01, a02, a12 = k01 * c10, k02 * c20, k12 * c21
        # Adjugate of the symmetric A.
        m00 = a11 * a22 - a12 * a12
        m01 = a02 * a12 - a01 * a22
        m02 = a01 * a12 - a02 * a11
        m11 = a00 * a22 - a02 * a02
        m12 = a01 * a02 - a00 * a12
        m22 = a00 * a11 - a01 * a01
        inv_det = 1.0 / (a00 * m00 + a01 * m01 + a02 * m02)
        x0 = (m00 * r0 + m01 * r1 + m02 * r2) * inv_det
        x1 = (m01 * r0 + m11 * r1 + m12 * r2) * inv_det
        x2 = (m02 * r0 + m12 * r1 + m22 * r2) * inv_det
        d0, d1, d2, inv_m = b[_R_D0 * W + j], b[_R_D1 * W + j], b[_R_D2 * W + j], b[_R_INV_M * W + j]
        b[ro * W + j] = b[(rs + 5) * W + j]
        b[(ro + 1) * W + j] = b[(rs + 6) * W + j]
        b[(ro + 2) * W + j] = dpsi0
        b[(ro + 3) * W + j] = dq1
        b[(ro + 4) * W + j] = dq2
        b[(ro + 5) * W + j] = inv_m * (d0 * (s0 * x0 + w0 * c0) + d1 * (s1 * x1 + w1 * c1) + d2 * (s2 * x2 + w2 * c2))
        b[(ro + 6) * W + j] = inv_m * (d0 * (w0 * s0 - c0 * x0) + d1 * (w1 * s1 - c1 * x1) + d2 * (w2 * s2 - c2 * x2))
        b[(ro + 7) * W + j] = x0
        b[(ro + 8) * W + j] = x1 - x0
        b[(ro + 9) * W + j] = x2 - x1
        r_ohm, k_e, inv_l = b[_R * W + j], b[_KE * W + j], b[_R_INV_L * W + j]
        # The drive (plant.drive_voltage): u - k_e dq within +-R i_lim, then within the supply.
        # With the ideal drive (both infinite) every min and max returns u itself.
        window, supply = r_ohm * b[_R_ILIM * W + j], b[_R_VSUP * W + j]
        emf1, emf2 = k_e * dq1, k_e * dq2
        u1 = min(max(min(max(b[_R_U * W + j], emf1 - window), emf1 + window), -supply), supply)
        u2 = min(max(min(max(b[(_R_U + 1) * W + j], emf2 - window), emf2 + window), -supply), supply)
        b[(ro + 10) * W + j] = (u1 - r_ohm * i1 - emf1) * inv_l
        b[(ro + 11) * W + j] = (u2 - r_ohm * i2 - emf2) * inv_l


@njit(cache=True, error_model="numpy")
def set_drive(b: np.ndarray, current_limit: float, supply: float) -> None:
    """The drive rows of every lane: current limit (A) and supply (V); ``inf``, ``inf`` is the ideal drive."""
    for j in range(LANES):
        b[_R_ILIM * LANES + j] = current_limit
        b[_R_VSUP * LANES + j] = supply


@njit(cache=True, error_model="numpy")
def _rk4(b: np.ndarray, dt: float, substeps: int) -> None:
    """Advance the state rows by ``dt`` (s): ``substeps`` classical RK4 steps, voltage held (ZOH)."""
    n = N_STATE * LANES
    s, y, k1, k2, k3, k4 = _R_S * LANES, _R_Y * LANES, _R_K1 * LANES, _R_K2 * LANES, _R_K3 * LANES, _R_K4 * LANES
    h = dt / substeps
    for _ in range(substeps):
        _derivative(b, _R_S, _R_K1)
        for j in range(n):
            b[y + j] = b[s + j] + 0.5 * h * b[k1 + j]
        _derivative(b, _R_Y, _R_K2)
        for j in range(n):
            b[y + j] = b[s + j] + 0.5 * h * b[k2 + j]
        _derivative(b, _R_Y, _R_K3)
        for j in range(n):
            b[y + j] = b[s + j] + h * b[k3 + j]
        _derivative(b, _R_Y, _R_K4)
        for j in range(n):
            b[s + j] = b[s + j] + (h / 6.0) * (b[k1 + j] + 2.0 * b[k2 + j] + 2.0 * b[k3 + j] + b[k4 + j])


@njit(cache=True, error_model="numpy")
def _kinematics(b: np.ndarray, momentum: bool) -> None:
    """From the state rows: end-effector ``(x, y, dx, dy)`` rows (m, m/s) and, if ``momentum``,
    the momentum rows (linear kg m/s, angular about the origin kg m^2/s, body by body) and
    the centre of mass rows (m)."""
    W = LANES
    for j in range(W):
        x0, y0, th0, q1, q2 = (
            b[_R_S * W + j],
            b[(_R_S + 1) * W + j],
            b[(_R_S + 2) * W + j],
            b[(_R_S + 3) * W + j],
            b[(_R_S + 4) * W + j],
        )
        vx0, vy0, dpsi0 = b[(_R_S + 5) * W + j], b[(_R_S + 6) * W + j], b[(_R_S + 7) * W + j]
        dpsi1 = dpsi0 + b[(_R_S + 8) * W + j]
        dpsi2 = dpsi1 + b[(_R_S + 9) * W + j]
        psi0 = th0 + _HALF_PI
        psi1 = psi0 + q1
        psi2 = psi1 + q2
        s0, c0 = _sincos(psi0)
        s1, c1 = _sincos(psi1)
        s2, c2 = _sincos(psi2)
        b0, l1, l2 = b[_B0 * W + j], b[_R_LEV1 * W + j], b[_R_LEV2 * W + j]
        b[_R_EE * W + j] = x0 + b0 * c0 + l1 * c1 + l2 * c2
        b[(_R_EE + 1) * W + j] = y0 + b0 * s0 + l1 * s1 + l2 * s2
        b[(_R_EE + 2) * W + j] = vx0 - b0 * s0 * dpsi0 - l1 * s1 * dpsi1 - l2 * s2 * dpsi2
        b[(_R_EE + 3) * W + j] = vy0 + b0 * c0 * dpsi0 + l1 * c1 * dpsi1 + l2 * c2 * dpsi2
        if momentum:
            a1, a2 = b[_A1 * W + j], b[_A2 * W + j]
            m0, m1, m2 = b[_M0 * W + j], b[_M1 * W + j], b[_M2 * W + j]
            # Joint 1, then each link's centre of mass: position and velocity.
            jx, jy = x0 + b0 * c0, y0 + b0 * s0
            jvx, jvy = vx0 - b0 * s0 * dpsi0, vy0 + b0 * c0 * dpsi0
            x1, y1 = jx + a1 * c1, jy + a1 * s1
            vx1, vy1 = jvx - a1 * s1 * dpsi1, jvy + a1 * c1 * dpsi1
            x2, y2 = jx + l1 * c1 + a2 * c2, jy + l1 * s1 + a2 * s2
            vx2, vy2 = jvx - l1 * s1 * dpsi1 - a2 * s2 * dpsi2, jvy + l1 * c1 * dpsi1 + a2 * c2 * dpsi2
            b[_R_MOM * W + j] = m0 * vx0 + m1 * vx1 + m2 * vx2
            b[(_R_MOM + 1) * W + j] = m0 * vy0 + m1 * vy1 + m2 * vy2
            b[(_R_MOM + 2) * W + j] = (
                m0 * (x0 * vy0 - y0 * vx0)
                + m1 * (x1 * vy1 - y1 * vx1)
                + m2 * (x2 * vy2 - y2 * vx2)
                + b[_I0 * W + j] * dpsi0
                + b[_I1 * W + j] * dpsi1
                + b[_I2 * W + j] * dpsi2
            )
            inv_m = b[_R_INV_M * W + j]
            b[_R_COM * W + j] = (m0 * x0 + m1 * x1 + m2 * x2) * inv_m
            b[(_R_COM + 1) * W + j] = (m0 * y0 + m1 * y1 + m2 * y2) * inv_m


@njit(cache=True, error_model="numpy")
def _project(b: np.ndarray, dt: float) -> None:
    """Put the state rows back on the invariants of the momentum and centre-of-mass rows, ``dt`` later.

    The kernel's form of :func:`ffarm.physics.plant.project_invariants`: with no external force the
    momentum ``p`` is constant and the centre of mass moves by ``dt p / m_tot``. Shift the base
    so the centre of mass ``r0 + sum_k D_k e_k / m_tot`` is there, then choose the base
    velocity so the momentum is exact. Eliminating ``dr0`` from the base rows of
    ``M dg = (p, p_th0)`` (with ``p_th0 = L - r0 x p``) leaves one equation for the base rate,
    ``sum_kl A_kl dpsi_l = p_th0 - E . p / m_tot`` with ``E = sum_k D_k e'(psi_k)`` and the
    matrix ``A`` of :func:`_derivative`; then ``dr0 = (p - sum_k D_k e'_k dpsi_k) / m_tot``.
    """
    W = LANES
    for j in range(W):
        psi0 = b[(_R_S + 2) * W + j] + _HALF_PI
        psi1 = psi0 + b[(_R_S + 3) * W + j]
        psi2 = psi1 + b[(_R_S + 4) * W + j]
        s0, c0 = _sincos(psi0)
        s1, c1 = _sincos(psi1)
        s2, c2 = _sincos(psi2)
        d0, d1, d2, inv_m = b[_R_D0 * W + j], b[_R_D1 * W + j], b[_R_D2 * W + j], b[_R_INV_M * W + j]
        px, py, ang = b[_R_MOM * W + j], b[(_R_MOM + 1) * W + j], b[(_R_MOM + 2) * W + j]
        ex = -(d0 * s0 + d1 * s1 + d2 * s2)  # E = sum_k D_k e'(psi_k)
        ey = d0 * c0 + d1 * c1 + d2 * c2
        x0 = b[_R_COM * W + j] + dt * px * inv_m - ey * inv_m  # r0 = com - sum_k D_k e_k / m_tot
        y0 = b[(_R_COM + 1) * W + j] + dt * py * inv_m + ex * inv_m
        p_th0 = ang - (x0 * py - y0 * px)
        a00, a11, a22 = b[_R_A00 * W + j], b[_R_A11 * W + j], b[_R_A22 * W + j]
        a01 = b[_R_K01 * W + j] * (c1 * c0 + s1 * s0)
        a02 = b[_R_K02 * W + j] * (c2 * c0 + s2 * s0)
        a12 = b[_R_K12 * W + j] * (c2 * c1 + s2 * s1)
        sig1 = b[(_R_S + 8) * W + j]  # dpsi_l - dth0
        sig2 = sig1 + b[(_R_S + 9) * W + j]
        dth0 = (p_th0 - (ex * px + ey * py) * inv_m - sig1 * (a01 + a11 + a12) - sig2 * (a02 + a12 + a22)) / (
            a00 + a11 + a22 + 2.0 * (a01 + a02 + a12)
        )
        dpsi1 = dth0 + sig1
        dpsi2 = dth0 + sig2
        b[_R_S * W + j] = x0
        b[(_R_S + 1) * W + j] = y0
        b[(_R_S + 5) * W + j] = (px + d0 * s0 * dth0 + d1 * s1 * dpsi1 + d2 * s2 * dpsi2) * inv_m
        b[(_R_S + 6) * W + j] = (py - d0 * c0 * dth0 - d1 * c1 * dpsi1 - d2 * c2 * dpsi2) * inv_m
        b[(_R_S + 7) * W + j] = dth0


@njit(cache=True, error_model="numpy")
def _advance(b: np.ndarray, dt: float, substeps: int) -> None:
    """One control period of the lanes (:func:`ffarm.physics.plant.step`), reverting any lane whose state
    stops being finite to its state before the period (flag row ``_R_BAD`` set to 1)."""
    W = LANES
    n = N_STATE * W
    for j in range(n):
        b[_R_PREV * W + j] = b[_R_S * W + j]
    _kinematics(b, True)  # momentum and centre of mass at the start
    _rk4(b, dt, substeps)
    _project(b, dt)
    for j in range(W):
        bad = 0.0
        for r in range(N_STATE):
            if not math.isfinite(b[(_R_S + r) * W + j]):
                bad = 1.0
        b[_R_BAD * W + j] = bad
    for j in range(n):
        if b[_R_BAD * W + j % W] != 0.0:
            b[_R_S * W + j] = b[_R_PREV * W + j]  # keep the observation finite; the episode ends here
