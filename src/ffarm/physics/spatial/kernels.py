"""Compiled (numba) dynamics of the spatial plant: one control period of the state ``s = (qpos, qvel, i)`` in one call.

Why hand-written, when :class:`ffarm.physics.spatial.plant.SpatialPlant` has MuJoCo: MuJoCo's own
integrator cannot carry the DC motor, whose current obeys ``L di/dt = u - R i - k_e N dq`` (3), a
gyrator coupling to the joint rate that MuJoCo's actuator dynamics cannot express; so the plant
integrates (1) and (3) together by RK4 around ``mj_forward``, and the Python around those 16 calls
per period (plus the projection and the measurements) bounds the rate at about a tenth of
MuJoCo's own ``Pusher-v5``. Here the whole period is one compiled call, and a batch of rows (the
vector environment) another, each row with its own parameters.

The algorithms are Featherstone's ("Rigid Body Dynamics Algorithms", 2008), in absolute
coordinates: every spatial vector ``(angular; linear)`` is expressed in the inertial frame at
its origin, so a body's spatial inertia is ``(m, h = m c, I_o)`` (mass, first moment, rotational
inertia about the origin) and the composite inertia of a subtree is a plain sum. Joint ``k``'s
motion subspace is ``S_k = (z_k; p_k x z_k)`` (axis ``z_k`` through ``p_k``); the free base's six
columns map MuJoCo's ``(v0, w0)`` (inertial linear velocity, base-frame angular velocity):
``S_0 = [[0, R0], [1, [p0]x R0]]``, whose rate adds ``(0; v0 x w)`` to the base's acceleration.

* ``M`` by the composite-rigid-body algorithm: ``M_ab = S_a . (I^c_{body(b)} S_b)`` for
  ``a <= b``, plus the motors' reflected inertia (armature) on the joints' diagonal;
* ``c`` by the recursive Newton-Euler algorithm at zero acceleration (5.3 there):
  ``a_k = a_{k-1} + V_k x S_k dq_k``, ``f_k = I_k a_k + V_k x* I_k V_k``, ``c_j = S_j . F_{body(j)}``
  with ``F`` the subtree sums of ``f``;
* ``qacc = M^-1 ((0, N k_tau i) - c)`` by a Cholesky solve (``M`` is 13 x 13 for 7 joints);
* RK4 over ``s`` with the quaternion renormalized after each step, then the projection onto the
  momentum and the centre of mass's motion, both exactly as :meth:`SpatialPlant.step`.

The parameters are an array (:func:`pack_params` of a :class:`SpatialPlantParams`), not
compile-time constants, so that one compiled function serves every parameter set and a batch
may hold a different one per row. The entry points do not check shapes (compiled code reads what it is given):
:meth:`SpatialPlant.step` and :class:`ffarm.environments.spatial_batch.SpatialBatch` pass consistent arrays.
tests/test_spatial_kernel.py checks ``M``, ``c``, ``qacc``, the
end-effector and the momentum against MuJoCo (``mj_forward``, ``mj_fullM``, ``mj_jacSite``) at
random states, a 10-s open-loop trajectory against the MuJoCo RK4 path, momentum conservation and
fourth-order convergence, for 7 and 6 joints; the tolerances are in its docstring.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from ffarm.physics.spatial.params import SpatialPlantParams, quat_to_matrix

BODY = 22  # numbers per body: frame position (3), frame rotation (9, row-major), mass, com (3), inertia (6)
_POS, _ROT, _MASS, _COM, _INERTIA = 0, 3, 12, 13, 16
# After the n + 1 bodies (the base first): the tip (3) and the motor.
TIP, K_TAU, IND, RES, K_E, GEAR, ARMATURE = 0, 3, 4, 5, 6, 7, 8
TAIL = 9
MEASURE = 15  # measure_state's numbers: tip position (3), tip velocity (3), p (3), L (3), centre of mass (3)


def n_params(n: int) -> int:
    """Length of the packed parameters of an ``n``-joint plant."""
    return BODY * (n + 1) + TAIL


def pack_params(params: SpatialPlantParams) -> np.ndarray:
    """The packed parameter vector of ``params`` (the kernels' ``P``; a batch stacks one per row)."""
    if not isinstance(params, SpatialPlantParams):
        raise TypeError(f"params must be a SpatialPlantParams, got {type(params).__name__}")
    robot, motor = params.robot, params.motor
    n = robot.n_joints
    P = np.zeros(n_params(n))
    P[_ROT : _ROT + 9] = np.eye(3).ravel()  # the base: its frame is the state's, its com the frame's origin
    P[_MASS] = robot.base_mass
    P[_INERTIA : _INERTIA + 3] = robot.base_inertia
    for k, link in enumerate(robot.links, start=1):
        o = k * BODY
        P[o + _POS : o + _POS + 3] = link.pos
        P[o + _ROT : o + _ROT + 9] = quat_to_matrix(link.quat).ravel()
        P[o + _MASS] = link.mass
        P[o + _COM : o + _COM + 3] = link.com
        P[o + _INERTIA : o + _INERTIA + 6] = link.inertia
    t = BODY * (n + 1)
    P[t + TIP : t + TIP + 3] = robot.tip
    P[t + K_TAU], P[t + IND], P[t + RES], P[t + K_E] = motor.k_tau, motor.L, motor.R, motor.k_e
    P[t + GEAR], P[t + ARMATURE] = motor.gear, motor.armature
    return P


# ----------------------------------------------------------------------------------------------
# Kinematics and inertias of every body at qpos.


@njit(cache=True, error_model="numpy")
def _kinematics(P, qpos, n, R, p, S, inert, A):
    """Body rotations ``R`` (n+1, 3, 3) and origins ``p`` (n+1, 3), motion subspaces ``S`` (6+n, 6)
    and world inertias ``inert`` (n+1, 10): ``(m, h, Ixx, Iyy, Izz, Ixy, Ixz, Iyz)`` about the origin;
    ``A`` (3, 3) is scratch."""
    w, x, y, z = qpos[3], qpos[4], qpos[5], qpos[6]
    norm = math.sqrt(w * w + x * x + y * y + z * z)  # MuJoCo normalizes the quaternion it is given
    w, x, y, z = w / norm, x / norm, y / norm, z / norm
    R0 = R[0]
    R0[0, 0], R0[0, 1], R0[0, 2] = 1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)
    R0[1, 0], R0[1, 1], R0[1, 2] = 2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)
    R0[2, 0], R0[2, 1], R0[2, 2] = 2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)
    for r in range(3):
        p[0, r] = qpos[r]
    for j in range(3):
        for r in range(6):
            S[j, r] = 0.0
        S[j, 3 + j] = 1.0  # the base's linear velocity, inertial frame
        _axis(S[3 + j], R0[0, j], R0[1, j], R0[2, j], p[0])  # its angular velocity, base frame
    for b in range(n + 1):
        o = b * BODY
        if b > 0:
            Rp = R[b - 1]
            for r in range(3):
                p[b, r] = p[b - 1, r] + Rp[r, 0] * P[o + _POS] + Rp[r, 1] * P[o + _POS + 1] + Rp[r, 2] * P[o + _POS + 2]
                for col in range(3):
                    A[r, col] = (
                        Rp[r, 0] * P[o + _ROT + col]
                        + Rp[r, 1] * P[o + _ROT + 3 + col]
                        + Rp[r, 2] * P[o + _ROT + 6 + col]
                    )
            cq, sq = math.cos(qpos[6 + b]), math.sin(qpos[6 + b])
            for r in range(3):  # the hinge turns the frame about its own z
                R[b, r, 0] = cq * A[r, 0] + sq * A[r, 1]
                R[b, r, 1] = cq * A[r, 1] - sq * A[r, 0]
                R[b, r, 2] = A[r, 2]
            _axis(S[5 + b], R[b, 0, 2], R[b, 1, 2], R[b, 2, 2], p[b])
        Rb = R[b]
        m = P[o + _MASS]
        c0 = p[b, 0] + Rb[0, 0] * P[o + _COM] + Rb[0, 1] * P[o + _COM + 1] + Rb[0, 2] * P[o + _COM + 2]
        c1 = p[b, 1] + Rb[1, 0] * P[o + _COM] + Rb[1, 1] * P[o + _COM + 1] + Rb[1, 2] * P[o + _COM + 2]
        c2 = p[b, 2] + Rb[2, 0] * P[o + _COM] + Rb[2, 1] * P[o + _COM + 1] + Rb[2, 2] * P[o + _COM + 2]
        ixx, iyy, izz = P[o + _INERTIA], P[o + _INERTIA + 1], P[o + _INERTIA + 2]
        ixy, ixz, iyz = P[o + _INERTIA + 3], P[o + _INERTIA + 4], P[o + _INERTIA + 5]
        for r in range(3):  # A = Rb Ic (Ic symmetric), then Rb Ic Rb^T
            A[r, 0] = Rb[r, 0] * ixx + Rb[r, 1] * ixy + Rb[r, 2] * ixz
            A[r, 1] = Rb[r, 0] * ixy + Rb[r, 1] * iyy + Rb[r, 2] * iyz
            A[r, 2] = Rb[r, 0] * ixz + Rb[r, 1] * iyz + Rb[r, 2] * izz
        cc = c0 * c0 + c1 * c1 + c2 * c2
        Ib = inert[b]
        Ib[0], Ib[1], Ib[2], Ib[3] = m, m * c0, m * c1, m * c2
        Ib[4] = A[0, 0] * Rb[0, 0] + A[0, 1] * Rb[0, 1] + A[0, 2] * Rb[0, 2] + m * (cc - c0 * c0)  # parallel axes
        Ib[5] = A[1, 0] * Rb[1, 0] + A[1, 1] * Rb[1, 1] + A[1, 2] * Rb[1, 2] + m * (cc - c1 * c1)
        Ib[6] = A[2, 0] * Rb[2, 0] + A[2, 1] * Rb[2, 1] + A[2, 2] * Rb[2, 2] + m * (cc - c2 * c2)
        Ib[7] = A[0, 0] * Rb[1, 0] + A[0, 1] * Rb[1, 1] + A[0, 2] * Rb[1, 2] - m * c0 * c1
        Ib[8] = A[0, 0] * Rb[2, 0] + A[0, 1] * Rb[2, 1] + A[0, 2] * Rb[2, 2] - m * c0 * c2
        Ib[9] = A[1, 0] * Rb[2, 0] + A[1, 1] * Rb[2, 1] + A[1, 2] * Rb[2, 2] - m * c1 * c2


@njit(cache=True, error_model="numpy")
def _axis(out, z0, z1, z2, at):
    """The motion subspace ``(z; at x z)`` of a rotation about axis ``z`` through the point ``at``."""
    out[0], out[1], out[2] = z0, z1, z2
    out[3] = at[1] * z2 - at[2] * z1
    out[4] = at[2] * z0 - at[0] * z2
    out[5] = at[0] * z1 - at[1] * z0


@njit(cache=True, error_model="numpy")
def _inertia_times(inert, v, out):
    """``out = inert v`` for a spatial inertia ``inert`` (10 numbers) and motion ``v = (w; v)``: ``(I_o w + h x v; m v - h x w)``."""
    m, h0, h1, h2 = inert[0], inert[1], inert[2], inert[3]
    w0, w1, w2, v0, v1, v2 = v[0], v[1], v[2], v[3], v[4], v[5]
    out[0] = inert[4] * w0 + inert[7] * w1 + inert[8] * w2 + h1 * v2 - h2 * v1
    out[1] = inert[7] * w0 + inert[5] * w1 + inert[9] * w2 + h2 * v0 - h0 * v2
    out[2] = inert[8] * w0 + inert[9] * w1 + inert[6] * w2 + h0 * v1 - h1 * v0
    out[3] = m * v0 - (h1 * w2 - h2 * w1)
    out[4] = m * v1 - (h2 * w0 - h0 * w2)
    out[5] = m * v2 - (h0 * w1 - h1 * w0)


@njit(cache=True, error_model="numpy")
def _dot6(a, b):
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2] + a[3] * b[3] + a[4] * b[4] + a[5] * b[5]


@njit(cache=True, error_model="numpy")
def _mass_matrix(P, n, S, inert, Ic, M, F):
    """``M`` (6+n, 6+n) by composite rigid bodies, from the kinematics' ``S`` and ``inert``; ``Ic``, ``F`` scratch."""
    nv = 6 + n
    for r in range(10):
        Ic[n, r] = inert[n, r]
    for b in range(n - 1, -1, -1):
        for r in range(10):
            Ic[b, r] = inert[b, r] + Ic[b + 1, r]
    armature = P[BODY * (n + 1) + ARMATURE]
    for col in range(nv):
        _inertia_times(Ic[0 if col < 6 else col - 5], S[col], F)
        for row in range(col + 1):
            M[row, col] = _dot6(S[row], F)
            M[col, row] = M[row, col]
        if col >= 6:
            M[col, col] += armature


@njit(cache=True, error_model="numpy")
def _bias(n, qvel, S, inert, c, V, f, six):
    """``c(qpos, qvel)`` (6+n) by Newton-Euler at zero acceleration; leaves the last body's velocity in ``V``;
    ``f`` (n+1, 6) and ``six`` (5, 6) are scratch."""
    a, Iv, sdq = six[0], six[1], six[2]
    for r in range(6):
        a[r] = 0.0
    for r in range(6):
        V[r] = 0.0
        for j in range(6):
            V[r] += S[j, r] * qvel[j]
    # The base's frame rate: (0; v0 x w), v0 its inertial linear velocity, w its angular velocity (inertial axes).
    a[3] = qvel[1] * V[2] - qvel[2] * V[1]
    a[4] = qvel[2] * V[0] - qvel[0] * V[2]
    a[5] = qvel[0] * V[1] - qvel[1] * V[0]
    for b in range(n + 1):
        if b > 0:
            for r in range(6):
                sdq[r] = S[5 + b, r] * qvel[5 + b]
                V[r] += sdq[r]
            w0, w1, w2, v0, v1, v2 = V[0], V[1], V[2], V[3], V[4], V[5]
            a[0] += w1 * sdq[2] - w2 * sdq[1]  # V x S dq (motion cross product)
            a[1] += w2 * sdq[0] - w0 * sdq[2]
            a[2] += w0 * sdq[1] - w1 * sdq[0]
            a[3] += w1 * sdq[5] - w2 * sdq[4] + v1 * sdq[2] - v2 * sdq[1]
            a[4] += w2 * sdq[3] - w0 * sdq[5] + v2 * sdq[0] - v0 * sdq[2]
            a[5] += w0 * sdq[4] - w1 * sdq[3] + v0 * sdq[1] - v1 * sdq[0]
        fb = f[b]
        _inertia_times(inert[b], a, fb)
        _inertia_times(inert[b], V, Iv)
        w0, w1, w2, v0, v1, v2 = V[0], V[1], V[2], V[3], V[4], V[5]
        fb[0] += w1 * Iv[2] - w2 * Iv[1] + v1 * Iv[5] - v2 * Iv[4]  # V x* I V (force cross product)
        fb[1] += w2 * Iv[0] - w0 * Iv[2] + v2 * Iv[3] - v0 * Iv[5]
        fb[2] += w0 * Iv[1] - w1 * Iv[0] + v0 * Iv[4] - v1 * Iv[3]
        fb[3] += w1 * Iv[5] - w2 * Iv[4]
        fb[4] += w2 * Iv[3] - w0 * Iv[5]
        fb[5] += w0 * Iv[4] - w1 * Iv[3]
    for b in range(n - 1, -1, -1):
        for r in range(6):
            f[b, r] += f[b + 1, r]
    for j in range(6):
        c[j] = _dot6(S[j], f[0])
    for k in range(1, n + 1):
        c[5 + k] = _dot6(S[5 + k], f[k])


@njit(cache=True, error_model="numpy")
def _cholesky_solve(A, x, m):
    """Solve ``A[:m, :m] y = x[:m]`` in place of ``x`` (``A`` symmetric positive definite, overwritten by its factor)."""
    for j in range(m):
        d = A[j, j]
        for k in range(j):
            d -= A[j, k] * A[j, k]
        d = math.sqrt(d)
        A[j, j] = d
        for i in range(j + 1, m):
            s = A[i, j]
            for k in range(j):
                s -= A[i, k] * A[j, k]
            A[i, j] = s / d
    for i in range(m):
        s = x[i]
        for k in range(i):
            s -= A[i, k] * x[k]
        x[i] = s / A[i, i]
    for i in range(m - 1, -1, -1):
        s = x[i]
        for k in range(i + 1, m):
            s -= A[k, i] * x[k]
        x[i] = s / A[i, i]


# ----------------------------------------------------------------------------------------------
# The state's derivative, one period, and the measurements.


@njit(cache=True, error_model="numpy")
def _work(n):
    """The scratch arrays of an ``n``-joint plant, allocated once per call of an entry point."""
    return (
        np.empty((n + 1, 3, 3)),  # R
        np.empty((n + 1, 3)),  # p
        np.empty((6 + n, 6)),  # S
        np.empty((n + 1, 10)),  # inert
        np.empty((n + 1, 10)),  # Ic
        np.empty((6 + n, 6 + n)),  # M
        np.empty(6 + n),  # c
        np.empty(6),  # V
        np.empty((n + 1, 6)),  # f
        np.empty((5, 6)),  # six
        np.empty((3, 3)),  # A
        np.empty((5, 13 + 3 * n)),  # RK4's stages
        np.empty((3, MEASURE)),  # measurements
    )


@njit(cache=True, error_model="numpy")
def _derivative(P, s, u, n, ds, work):
    """``ds/dt`` of state ``s`` under voltages ``u`` (V)."""
    R, p, S, inert, Ic, M, c, V, f, six, A, stages, meas = work
    nq, nv = 7 + n, 6 + n
    t = BODY * (n + 1)
    qvel = s[nq : nq + nv]
    _kinematics(P, s[:nq], n, R, p, S, inert, A)
    _mass_matrix(P, n, S, inert, Ic, M, six[3])
    _bias(n, qvel, S, inert, c, V, f, six)
    acc = ds[nq : nq + nv]
    torque = P[t + GEAR] * P[t + K_TAU]
    for j in range(nv):
        acc[j] = -c[j] + (torque * s[nq + nv + j - 6] if j >= 6 else 0.0)  # (1), tau = N k_tau i
    _cholesky_solve(M, acc, nv)
    for r in range(3):
        ds[r] = qvel[r]
    w, x, y, z = s[3], s[4], s[5], s[6]
    a, b, cc = qvel[3], qvel[4], qvel[5]
    ds[3] = 0.5 * (-x * a - y * b - z * cc)  # dquat = quat * (0, w0) / 2
    ds[4] = 0.5 * (w * a + y * cc - z * b)
    ds[5] = 0.5 * (w * b + z * a - x * cc)
    ds[6] = 0.5 * (w * cc + x * b - y * a)
    back_emf = P[t + K_E] * P[t + GEAR]
    for k in range(n):
        ds[7 + k] = qvel[6 + k]
        ds[nq + nv + k] = (u[k] - P[t + RES] * s[nq + nv + k] - back_emf * qvel[6 + k]) / P[t + IND]  # (3)


@njit(cache=True, error_model="numpy")
def _invariants(P, s, n, work, out):
    """Into ``out`` (15): tip position, tip velocity, linear momentum, angular momentum about the origin, com."""
    R, p, S, inert, Ic, M, c, V, f, six, A, stages, meas = work
    nq, nv = 7 + n, 6 + n
    qvel = s[nq : nq + nv]
    _kinematics(P, s[:nq], n, R, p, S, inert, A)
    h, Iv = six[4], six[1]
    for r in range(6):
        h[r] = 0.0
    m_tot = 0.0
    for r in range(3):
        out[12 + r] = 0.0
    for r in range(6):
        V[r] = 0.0
        for j in range(6):
            V[r] += S[j, r] * qvel[j]
    for b in range(n + 1):
        if b > 0:
            for r in range(6):
                V[r] += S[5 + b, r] * qvel[5 + b]
        _inertia_times(inert[b], V, Iv)
        for r in range(6):
            h[r] += Iv[r]
        m_tot += inert[b, 0]
        for r in range(3):
            out[12 + r] += inert[b, 1 + r]
    t = BODY * (n + 1)
    Rn = R[n]
    for r in range(3):
        out[r] = p[n, r] + Rn[r, 0] * P[t + TIP] + Rn[r, 1] * P[t + TIP + 1] + Rn[r, 2] * P[t + TIP + 2]
        out[6 + r] = h[3 + r]
        out[9 + r] = h[r]
        out[12 + r] /= m_tot
    x0, x1, x2 = out[0], out[1], out[2]
    out[3] = V[3] + V[1] * x2 - V[2] * x1  # the tip's velocity: v_o + w x x
    out[4] = V[4] + V[2] * x0 - V[0] * x2
    out[5] = V[5] + V[0] * x1 - V[1] * x0
    return m_tot


@njit(cache=True, error_model="numpy")
def _project(P, s, n, momentum, com, work):
    """``s`` in place: the base shifted so that the centre of mass is at ``com`` and its twist re-solved so that
    the momentum is ``momentum`` (p, L about the origin): :meth:`SpatialPlant.project`."""
    R, p, S, inert, Ic, M, c, V, f, six, A, stages, meas = work
    nq, nv = 7 + n, 6 + n
    now = meas[1]
    _invariants(P, s, n, work, now)
    for r in range(3):
        s[r] += com[r] - now[12 + r]
    _kinematics(P, s[:nq], n, R, p, S, inert, A)
    _mass_matrix(P, n, S, inert, Ic, M, six[3])
    R0 = R[0]
    r0 = s[:3]
    lp0 = momentum[3] - (r0[1] * momentum[2] - r0[2] * momentum[1])  # L - r0 x p
    lp1 = momentum[4] - (r0[2] * momentum[0] - r0[0] * momentum[2])
    lp2 = momentum[5] - (r0[0] * momentum[1] - r0[1] * momentum[0])
    rows = c  # scratch: the base rows of M qvel wanted, minus the joints' share
    for r in range(3):
        rows[r] = momentum[r]
        rows[3 + r] = R0[0, r] * lp0 + R0[1, r] * lp1 + R0[2, r] * lp2
    for r in range(6):
        for j in range(6, nv):
            rows[r] -= M[r, j] * s[nq + j]
    _cholesky_solve(M, rows, 6)
    for r in range(6):
        s[nq + r] = rows[r]


@njit(cache=True, error_model="numpy")
def _advance(P, s, u, n, dt, substeps, project, work, out):
    """``out``: the state ``s`` after ``dt`` (s) under the held ``u``: ``substeps`` RK4 steps (the quaternion
    renormalized after each), then (``project``) the projection onto the start's invariants."""
    m = s.shape[0]
    stages, meas = work[11], work[12]
    start = meas[0]
    m_tot = _invariants(P, s, n, work, start)
    h = dt / substeps
    k1, k2, k3, k4, tmp = stages[0], stages[1], stages[2], stages[3], stages[4]
    for r in range(m):
        out[r] = s[r]
    for _ in range(substeps):
        _derivative(P, out, u, n, k1, work)
        for r in range(m):
            tmp[r] = out[r] + 0.5 * h * k1[r]
        _derivative(P, tmp, u, n, k2, work)
        for r in range(m):
            tmp[r] = out[r] + 0.5 * h * k2[r]
        _derivative(P, tmp, u, n, k3, work)
        for r in range(m):
            tmp[r] = out[r] + h * k3[r]
        _derivative(P, tmp, u, n, k4, work)
        for r in range(m):
            out[r] = out[r] + (h / 6.0) * (k1[r] + 2.0 * k2[r] + 2.0 * k3[r] + k4[r])
        norm = math.sqrt(out[3] * out[3] + out[4] * out[4] + out[5] * out[5] + out[6] * out[6])
        for r in range(3, 7):
            out[r] /= norm
    if project:
        com = meas[2]
        for r in range(3):
            com[r] = start[12 + r] + dt * start[6 + r] / m_tot
        _project(P, out, n, start[6:12], com, work)


# ----------------------------------------------------------------------------------------------
# Entry points on plain arrays (one state, or rows of states each with its own parameters).


@njit(cache=True, error_model="numpy")
def dynamics(P, qpos, qvel):
    """``(M, c)`` at ``(qpos, qvel)``: the mass matrix (with the armature) and the bias forces, MuJoCo's ``qM``, ``qfrc_bias``."""
    n = qpos.shape[0] - 7
    work = _work(n)
    R, p, S, inert, Ic, M, c, V, f, six, A, stages, meas = work
    _kinematics(P, qpos, n, R, p, S, inert, A)
    _mass_matrix(P, n, S, inert, Ic, M, six[3])
    _bias(n, qvel, S, inert, c, V, f, six)
    return M.copy(), c.copy()


@njit(cache=True, error_model="numpy")
def tip_jacobian(P, qpos):
    """``J`` (3, 6+n) with ``dx/dt = J qvel`` for the end-effector position ``x``."""
    n = qpos.shape[0] - 7
    work = _work(n)
    R, p, S, inert, Ic, M, c, V, f, six, A, stages, meas = work
    _kinematics(P, qpos, n, R, p, S, inert, A)
    t = BODY * (n + 1)
    x = np.empty(3)
    for r in range(3):
        x[r] = p[n, r] + R[n, r, 0] * P[t + TIP] + R[n, r, 1] * P[t + TIP + 1] + R[n, r, 2] * P[t + TIP + 2]
    J = np.empty((3, 6 + n))
    for j in range(6 + n):
        J[0, j] = S[j, 3] + S[j, 1] * x[2] - S[j, 2] * x[1]
        J[1, j] = S[j, 4] + S[j, 2] * x[0] - S[j, 0] * x[2]
        J[2, j] = S[j, 5] + S[j, 0] * x[1] - S[j, 1] * x[0]
    return J


@njit(cache=True, error_model="numpy")
def derivative(P, s, u):
    """``ds/dt`` (the state's length) of state ``s`` under voltages ``u`` (V): :meth:`SpatialPlant.derivative`."""
    n = (s.shape[0] - 13) // 3
    ds = np.empty_like(s)
    _derivative(P, s, u, n, ds, _work(n))
    return ds


@njit(cache=True, error_model="numpy")
def measure_state(P, s):
    """Tip position (m), tip velocity (m/s), linear momentum, angular momentum about the origin, centre of mass (m)."""
    n = (s.shape[0] - 13) // 3
    out = np.empty(MEASURE)
    _invariants(P, s, n, _work(n), out)
    return out


@njit(cache=True, error_model="numpy")
def advance(P, s, u, dt, substeps, project):
    """The state after ``dt`` (s) under the held voltages ``u`` (V): :meth:`SpatialPlant.step`."""
    n = (s.shape[0] - 13) // 3
    out = np.empty_like(s)
    _advance(P, s, u, n, dt, substeps, project, _work(n), out)
    return out
