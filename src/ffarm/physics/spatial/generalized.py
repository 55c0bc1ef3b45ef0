"""The generalized Jacobian ``J*`` and generalized inertia ``H*`` of the spatial free-floating robot (Umetani and Yoshida 1989).

With no external force the base rows of (1) read ``M_bb a_b + M_bm ddq + c_b = 0`` and, at zero
momentum, the base rows of ``M qvel`` vanish, so the base twist follows the joints,
``v_b = -M_bb^-1 M_bm dq``. Hence, with ``J = (J_b, J_m)`` the end-effector's position Jacobian:

* ``dx = J* dq`` with ``J* = J_m - J_b M_bb^-1 M_bm`` (3 x n), at zero momentum;
* ``H* ddq + c* = tau`` with ``H* = M_mm - M_mb M_bb^-1 M_bm`` (n x n, symmetric positive definite)
  and ``c* = c_m - M_mb M_bb^-1 c_b``: exact at any momentum, ``c`` taken at the measured ``qvel``;
* ``ddx = J* ddq + a0`` with ``a0 = dJ qvel - J_b M_bb^-1 c_b``, the end-effector acceleration at
  ``ddq = 0``, also at any momentum.

Two implementations of the same formulas:

* :func:`generalized` (the reference), one state from MuJoCo's ``M``, ``c`` and site Jacobian of the
  plant it is given, ``dJ qvel`` a directional finite difference of ``J`` along ``qvel`` (step 1e-6 s);
* :func:`generalized_rows` (what the controllers use), many states at once in one compiled call on
  :mod:`ffarm.physics.spatial.kernels`' ``M`` (composite rigid bodies) and ``c`` (Newton-Euler), given the
  packed parameters ``P`` (``plant.P``, for a controller the nominal model's); ``dJ qvel`` is exact there:
  Newton-Euler at zero acceleration leaves the last body's spatial acceleration ``a = (a_w; a_v)`` and
  velocity ``V = (w; v)`` (at the origin), and the tip ``x`` moving at ``dx = v + w x x`` has
  ``dJ qvel = a_v + a_w x x + w x dx``.

tests/test_spatial_generalized.py checks the two against each other at random states (``J*``, ``H*``,
``c*`` to rounding, ``a0`` to the finite difference's error); Pinocchio is not used here
(tests/test_spatial_plant.py checks MuJoCo's ``M`` and ``c`` against it).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit

from ffarm.physics.spatial.kernels import BODY, TIP, _bias, _cholesky_solve, _kinematics, _mass_matrix, _work, n_params
from ffarm.physics.spatial.plant import BASE_QPOS, BASE_QVEL, SpatialPlant, quat_rate

_FD_STEP = 1e-6  # s: step of the directional derivative of J along qvel


@dataclass(frozen=True)
class Generalized:
    """The zero-momentum quantities at one ``(qpos, qvel)`` (module docstring): ``jacobian`` ``J*`` (3 x n),
    ``inertia`` ``H*`` (n x n, kg m^2), ``bias`` ``c*`` (n, N m), ``drift`` ``a0`` (3, m/s^2)."""

    jacobian: np.ndarray
    inertia: np.ndarray
    bias: np.ndarray
    drift: np.ndarray


def generalized(plant: SpatialPlant, qpos: np.ndarray, qvel: np.ndarray, drift: bool = True) -> Generalized:
    """``J*, H*, c*`` (and ``a0`` if ``drift``, else zeros) of ``plant`` at ``(qpos, qvel)``."""
    if not isinstance(plant, SpatialPlant):
        raise TypeError(f"plant must be a SpatialPlant (env.unwrapped.nominal_plant), got {type(plant).__name__}")
    qpos, qvel = np.asarray(qpos, dtype=float), np.asarray(qvel, dtype=float)
    if qpos.shape != (plant.nq,) or qvel.shape != (plant.nv,):
        raise ValueError(f"qpos and qvel must have {plant.nq} and {plant.nv} entries, got {qpos.shape}, {qvel.shape}")
    b = BASE_QVEL
    M = plant.mass_matrix(qpos)
    c = plant.bias(qpos, qvel)
    J = plant.tip_jacobian(qpos)
    # M_bb^-1 [M_bm, c_b] in one solve (M_bb: the whole robot's 6x6 locked inertia, never singular).
    sol = np.linalg.solve(M[:b, :b], np.column_stack((M[:b, b:], c[:b])))
    coupling, base_bias = sol[:, :-1], sol[:, -1]
    jacobian = J[:, b:] - J[:, :b] @ coupling
    inertia = M[b:, b:] - M[b:, :b] @ coupling
    inertia = 0.5 * (inertia + inertia.T)
    bias = c[b:] - M[b:, :b] @ base_bias
    a0 = np.zeros(3)
    if drift:
        ahead = qpos + _FD_STEP * np.concatenate((qvel[:3], quat_rate(qpos[3:7], qvel[3:b]), qvel[b:]))
        a0 = (plant.tip_jacobian(ahead) - J) @ qvel / _FD_STEP - J[:, :b] @ base_bias
    return Generalized(jacobian, inertia, bias, a0)


def generalized_rows(P: np.ndarray, qpos: np.ndarray, qvel: np.ndarray) -> Generalized:
    """``J*, H*, c*, a0`` at each row of ``qpos`` (rows, 7 + n) and ``qvel`` (rows, 6 + n), for the packed
    parameters ``P`` of one n-joint model, compiled (module docstring): a :class:`Generalized` of stacked
    arrays ``(rows, 3, n)``, ``(rows, n, n)``, ``(rows, n)`` and ``(rows, 3)``."""
    P = np.ascontiguousarray(P, dtype=np.float64)
    qpos, qvel = np.ascontiguousarray(qpos, dtype=np.float64), np.ascontiguousarray(qvel, dtype=np.float64)
    n = qpos.shape[-1] - BASE_QPOS if qpos.ndim == 2 else -1
    if n < 1 or qvel.shape != (qpos.shape[0], BASE_QVEL + n):
        raise ValueError(
            f"qpos and qvel must be (rows, 7 + n) and (rows, 6 + n) with n >= 1, got {qpos.shape}, {qvel.shape}"
        )
    if P.shape != (n_params(n),):
        raise ValueError(f"P must be the packed parameters of a {n}-joint model ({n_params(n)},), got {P.shape}")
    rows = qpos.shape[0]
    out = Generalized(np.empty((rows, 3, n)), np.empty((rows, n, n)), np.empty((rows, n)), np.empty((rows, 3)))
    _generalized_rows(P, qpos, qvel, out.jacobian, out.inertia, out.bias, out.drift)
    return out


@njit(cache=True, error_model="numpy")
def _generalized_rows(P, qpos, qvel, jstar, hstar, cstar, a0):
    """Fill ``jstar``, ``hstar``, ``cstar``, ``a0`` row by row (the formulas of the module docstring)."""
    n = qpos.shape[1] - 7
    nv = 6 + n
    R, p, S, inert, Ic, M, c, V, f, six, A, stages, meas = _work(n)
    t = BODY * (n + 1)
    J, x, dx = np.empty((3, nv)), np.empty(3), np.empty(3)
    sol, block, rhs = np.empty((6, n + 1)), np.empty((6, 6)), np.empty(6)
    for row in range(qpos.shape[0]):
        _kinematics(P, qpos[row], n, R, p, S, inert, A)
        _mass_matrix(P, n, S, inert, Ic, M, six[3])
        _bias(n, qvel[row], S, inert, c, V, f, six)  # leaves the last body's V and bias acceleration six[0]
        for r in range(3):
            x[r] = p[n, r] + R[n, r, 0] * P[t + TIP] + R[n, r, 1] * P[t + TIP + 1] + R[n, r, 2] * P[t + TIP + 2]
        for j in range(nv):  # the tip's position Jacobian, as kernels.tip_jacobian
            J[0, j] = S[j, 3] + S[j, 1] * x[2] - S[j, 2] * x[1]
            J[1, j] = S[j, 4] + S[j, 2] * x[0] - S[j, 0] * x[2]
            J[2, j] = S[j, 5] + S[j, 0] * x[1] - S[j, 1] * x[0]
        for col in range(n + 1):  # M_bb^-1 [M_bm, c_b], a column at a time (the solve overwrites its matrix)
            for r in range(6):
                rhs[r] = M[r, 6 + col] if col < n else c[r]
                for k in range(6):
                    block[r, k] = M[r, k]
            _cholesky_solve(block, rhs, 6)
            for r in range(6):
                sol[r, col] = rhs[r]
        for r in range(3):
            for k in range(n):
                s = J[r, 6 + k]
                for b in range(6):
                    s -= J[r, b] * sol[b, k]
                jstar[row, r, k] = s
        for i in range(n):
            s = c[6 + i]
            for b in range(6):
                s -= M[6 + i, b] * sol[b, n]
            cstar[row, i] = s
            for k in range(i, n):
                s = M[6 + i, 6 + k]
                for b in range(6):
                    s -= 0.5 * (M[6 + i, b] * sol[b, k] + M[6 + k, b] * sol[b, i])  # symmetrized
                hstar[row, i, k] = s
                hstar[row, k, i] = s
        w, a = V[:3], six[0]
        dx[0] = V[3] + w[1] * x[2] - w[2] * x[1]
        dx[1] = V[4] + w[2] * x[0] - w[0] * x[2]
        dx[2] = V[5] + w[0] * x[1] - w[1] * x[0]
        a0[row, 0] = a[3] + a[1] * x[2] - a[2] * x[1] + w[1] * dx[2] - w[2] * dx[1]  # dJ qvel ...
        a0[row, 1] = a[4] + a[2] * x[0] - a[0] * x[2] + w[2] * dx[0] - w[0] * dx[2]
        a0[row, 2] = a[5] + a[0] * x[1] - a[1] * x[0] + w[0] * dx[1] - w[1] * dx[0]
        for r in range(3):
            for b in range(6):
                a0[row, r] -= J[r, b] * sol[b, n]  # ... - J_b M_bb^-1 c_b
