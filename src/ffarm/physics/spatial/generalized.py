"""The generalized Jacobian ``J*`` and generalized inertia ``H*`` of the spatial free-floating robot (Umetani and Yoshida 1989).

With no external force the base rows of (1) read ``M_bb a_b + M_bm ddq + c_b = 0`` and, at zero
momentum, the base rows of ``M qvel`` vanish, so the base twist follows the joints,
``v_b = -M_bb^-1 M_bm dq``. Hence, with ``J = (J_b, J_m)`` the end-effector's position Jacobian:

* ``dx = J* dq`` with ``J* = J_m - J_b M_bb^-1 M_bm`` (3 x n), at zero momentum;
* ``H* ddq + c* = tau`` with ``H* = M_mm - M_mb M_bb^-1 M_bm`` (n x n, symmetric positive definite)
  and ``c* = c_m - M_mb M_bb^-1 c_b``: exact at any momentum, ``c`` taken at the measured ``qvel``;
* ``ddx = J* ddq + a0`` with ``a0 = dJ qvel - J_b M_bb^-1 c_b``, the end-effector acceleration at
  ``ddq = 0`` (``dJ qvel`` a directional finite difference of ``J`` along ``qvel``), also at any momentum.

Every quantity is computed from MuJoCo's ``M``, ``c`` and site Jacobian of the plant it is given
(for a controller: ``env.unwrapped.nominal_plant``, the nominal model); Pinocchio is not used here
(tests/test_spatial_plant.py checks MuJoCo's ``M`` and ``c`` against it).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ffarm.physics.spatial.plant import BASE_QVEL, SpatialPlant, quat_rate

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
