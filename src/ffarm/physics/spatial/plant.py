"""The spatial plant: MuJoCo's rigid-body dynamics of the free-floating robot, with a DC motor on each joint.

State ``s = (qpos, qvel, i)`` with ``n`` joints (34 numbers for 7 joints), in MuJoCo's order:

* ``qpos = (r0, quat, q)``: base centre of mass in the inertial frame (m), base attitude as a
  unit quaternion ``(w, x, y, z)`` (body to inertial), joint angles (rad);
* ``qvel = (v0, w0, dq)``: base velocity in the inertial frame (m/s), base angular velocity in
  the *base* frame (rad/s), joint rates (rad/s);
* ``i``: armature currents (A).

No gravity and no external force: ``M(qpos) dqvel + c(qpos, qvel) = (0, 0, 0, 0, 0, 0, tau)`` (1),
``tau = gear k_tau i`` and ``L di/dt + R i + k_e gear dq = u`` (3). MuJoCo (``mj_forward``) gives
the accelerations; the motors' ODE is integrated with the mechanics by classical RK4 over the
whole state, the quaternion's derivative being ``dquat = quat * (0, w0) / 2``; the quaternion is
renormalized after each RK4 step (:meth:`SpatialPlant.step`: by default one compiled call of
:mod:`ffarm.physics.spatial.kernels`, which computes all of it without MuJoCo; ``engine="mujoco"``
runs this module's own MuJoCo path, the reference it is checked against). As in the planar
plant (docs/model.md, section 7), each control period ends with a projection onto the
invariants: the centre of mass moved by ``dt p / m`` and the base twist re-solved so that the
linear and angular momentum are those at its start (:meth:`SpatialPlant.project`). Neither projection lowers RK4's fourth order. The check against
Pinocchio, the momentum and the convergence order are in tests/test_spatial_plant.py, the
kernel's against this MuJoCo path in tests/test_spatial_kernel.py. ``mass_matrix``, ``bias`` and
``tip_jacobian`` stay MuJoCo's (the reference :func:`~ffarm.physics.spatial.generalized.generalized`
uses them); :func:`ffarm.physics.spatial.kernels.dynamics` and ``tip_jacobian`` compute the same
compiled, from ``self.P``, and the controllers' :func:`~ffarm.physics.spatial.generalized.generalized_rows`
from ``self.P`` too.
"""

from __future__ import annotations

import os

if not os.environ.get("MUJOCO_GL") and not os.environ.get("DISPLAY"):
    os.environ["MUJOCO_GL"] = "egl"  # headless: MuJoCo's offscreen renderer needs EGL (read when mujoco is imported)

import numpy as np

try:
    import mujoco
except ImportError as err:
    raise ImportError(f"the spatial plant needs MuJoCo: pip install 'ffarm[spatial]' ({err})") from err

from ffarm.physics.spatial import kernels
from ffarm.physics.spatial.mjcf import mjcf
from ffarm.physics.spatial.params import SpatialPlantParams, quat_to_matrix

BASE_QPOS, BASE_QVEL = 7, 6  # the free joint's coordinates and velocities


def quat_rate(quat: np.ndarray, omega: np.ndarray) -> np.ndarray:
    """``dquat/dt = quat * (0, omega) / 2`` for the angular velocity ``omega`` in the body frame.
    (MuJoCo's ``mju_derivQuat`` is ``(0, omega) * quat / 2``, for ``omega`` in the inertial frame.)"""
    w, x, y, z = quat
    a, b, c = omega
    return 0.5 * np.array([-x * a - y * b - z * c, w * a + y * c - z * b, w * b + z * a - x * c, w * c + x * b - y * a])


def cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``a x b`` of two 3-vectors (numpy's ``np.cross`` costs ten times more on one pair)."""
    return np.array([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]])


class SpatialPlant:
    """One parameter set's MuJoCo model and the integrator of its state ``s``.

    The methods read and write one ``mujoco.MjData``: a plant serves one simulation at a time.
    """

    def __init__(self, params: SpatialPlantParams) -> None:
        if not isinstance(params, SpatialPlantParams):
            raise TypeError(f"params must be a SpatialPlantParams, got {type(params).__name__}")
        self.params = params
        self.n = params.n_joints
        self.nq, self.nv = BASE_QPOS + self.n, BASE_QVEL + self.n
        self.state_size = self.nq + self.nv + self.n
        self.model = mujoco.MjModel.from_xml_string(mjcf(params.robot, params.motor.armature))
        self.data = mujoco.MjData(self.model)
        self.tip_site = self.model.site("tip").id
        self.total_mass = float(mujoco.mj_getTotalmass(self.model))
        self.P = kernels.pack_params(params)  # the compiled kernels' parameters
        self._jacp = np.zeros((3, self.nv))
        self._jacr = np.zeros((3, self.nv))

    # ------------------------------------------------------------------------------------------
    # State layout
    def split(self, s: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(qpos, qvel, i)`` of a state (views)."""
        return s[: self.nq], s[self.nq : self.nq + self.nv], s[self.nq + self.nv :]

    def state(
        self,
        joint_pos: np.ndarray,
        base_pos: np.ndarray | None = None,
        base_quat: np.ndarray | None = None,
        qvel: np.ndarray | None = None,
        current: np.ndarray | None = None,
    ) -> np.ndarray:
        """A state from its parts; the base at the origin, unrotated, everything at rest by default."""
        s = np.zeros(self.state_size)
        qpos, v, i = self.split(s)
        qpos[:3] = 0.0 if base_pos is None else base_pos
        quat = np.array([1.0, 0.0, 0.0, 0.0]) if base_quat is None else np.asarray(base_quat, dtype=float)
        qpos[3:7] = quat / np.linalg.norm(quat)
        qpos[7:] = joint_pos
        v[:] = 0.0 if qvel is None else qvel
        i[:] = 0.0 if current is None else current
        return s

    # ------------------------------------------------------------------------------------------
    # Dynamics
    def load(self, qpos: np.ndarray, qvel: np.ndarray, tau: np.ndarray | None = None) -> mujoco.MjData:
        """``self.data`` at ``(qpos, qvel)`` with joint torques ``tau``, after ``mj_forward``."""
        d = self.data
        d.qpos[:] = qpos
        d.qvel[:] = qvel
        d.qfrc_applied[:BASE_QVEL] = 0.0
        d.qfrc_applied[BASE_QVEL:] = 0.0 if tau is None else tau
        mujoco.mj_forward(self.model, d)
        return d

    def torque(self, current: np.ndarray) -> np.ndarray:
        """Joint torques of the armature currents, ``tau = gear k_tau i`` (3)."""
        m = self.params.motor
        return m.gear * m.k_tau * np.asarray(current)

    def derivative(self, s: np.ndarray, voltage: np.ndarray) -> np.ndarray:
        """``ds/dt`` under the armature voltages ``voltage`` (V)."""
        qpos, qvel, i = self.split(s)
        m = self.params.motor
        qacc = self.load(qpos, qvel, self.torque(i)).qacc
        ds = np.empty_like(s)
        ds[:3] = qvel[:3]
        ds[3:7] = quat_rate(qpos[3:7], qvel[3:6])
        ds[7 : self.nq] = qvel[BASE_QVEL:]
        ds[self.nq : self.nq + self.nv] = qacc
        ds[self.nq + self.nv :] = (voltage - m.R * i - m.k_e * m.gear * qvel[BASE_QVEL:]) / m.L  # (3)
        return ds

    def step(
        self,
        s: np.ndarray,
        voltage: np.ndarray,
        dt: float,
        substeps: int = 4,
        project: bool = True,
        engine: str = "kernel",
    ) -> np.ndarray:
        """The state after ``dt`` s under the held ``voltage``: ``substeps`` RK4 steps, then
        (``project``) the projection onto the momentum and the centre of mass's motion.
        ``engine``: ``"kernel"`` (one compiled call, :mod:`ffarm.physics.spatial.kernels`) or
        ``"mujoco"`` (the reference: each derivative one ``mj_forward``); they agree to rounding."""
        voltage, s = np.asarray(voltage, dtype=float), np.asarray(s, dtype=float)
        if s.shape != (self.state_size,) or voltage.shape != (self.n,):
            raise ValueError(
                f"s and voltage must have {self.state_size} and {self.n} entries, got {s.shape}, {voltage.shape}"
            )
        if engine == "kernel":
            return kernels.advance(self.P, s, voltage, float(dt), int(substeps), project)
        if engine != "mujoco":
            raise ValueError(f"engine must be 'kernel' or 'mujoco', got {engine!r}")
        h = dt / substeps
        p, angular, com = self._invariants(s)
        for _ in range(substeps):
            k1 = self.derivative(s, voltage)
            k2 = self.derivative(s + 0.5 * h * k1, voltage)
            k3 = self.derivative(s + 0.5 * h * k2, voltage)
            k4 = self.derivative(s + h * k3, voltage)
            s = s + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
            s[3:7] /= np.linalg.norm(s[3:7])
        return self.project(s, p, angular, com + dt * p / self.total_mass) if project else s

    def project(self, s: np.ndarray, p: np.ndarray, angular: np.ndarray, com: np.ndarray) -> np.ndarray:
        """``s`` with the base shifted so that the centre of mass is at ``com`` and the base twist
        re-solved from the base rows of ``M qvel`` so that the momentum is ``(p, angular)``; the
        joints and currents unchanged. Those rows are ``p`` and ``R^T (angular - r0 x p)``, the
        angular momentum about the base's centre in the base frame."""
        s = s.copy()
        qpos, qvel, _ = self.split(s)
        qpos[:3] += com - self._invariants(s)[2]
        M = self.mass_matrix(qpos)
        rows = np.concatenate((p, quat_to_matrix(qpos[3:7]).T @ (angular - cross(qpos[:3], p))))
        qvel[:BASE_QVEL] = np.linalg.solve(
            M[:BASE_QVEL, :BASE_QVEL], rows - M[:BASE_QVEL, BASE_QVEL:] @ qvel[BASE_QVEL:]
        )
        return s

    def _invariants(self, s: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Linear momentum, angular momentum about the inertial origin, centre of mass."""
        qpos, qvel, _ = self.split(s)
        d = self.load(qpos, qvel)
        mujoco.mj_subtreeVel(self.model, d)
        p = self.total_mass * d.subtree_linvel[0]
        return p, d.subtree_angmom[0] + cross(d.subtree_com[0], p), d.subtree_com[0].copy()

    # ------------------------------------------------------------------------------------------
    # Measurements
    def mass_matrix(self, qpos: np.ndarray) -> np.ndarray:
        """``M(qpos)``, ``(6 + n) x (6 + n)``, in MuJoCo's velocity coordinates ``qvel``."""
        d = self.load(qpos, np.zeros(self.nv))
        M = np.zeros((self.nv, self.nv))
        if hasattr(d, "qM"):  # MuJoCo 3
            mujoco.mj_fullM(self.model, M, d.qM)
        else:  # MuJoCo 4 takes the data itself
            mujoco.mj_fullM(self.model, d, M)
        return M

    def bias(self, qpos: np.ndarray, qvel: np.ndarray) -> np.ndarray:
        """The centripetal and Coriolis forces ``c(qpos, qvel)`` (no gravity)."""
        return self.load(qpos, qvel).qfrc_bias.copy()

    def tip_jacobian(self, qpos: np.ndarray) -> np.ndarray:
        """``dx/dt = J qvel`` for the end-effector's position ``x`` (3 x (6 + n))."""
        d = self.load(qpos, np.zeros(self.nv))
        mujoco.mj_jacSite(self.model, d, self._jacp, self._jacr, self.tip_site)
        return self._jacp.copy()

    def tip(self, s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """End-effector position (m) and velocity (m/s) in the inertial frame."""
        qpos, qvel, _ = self.split(s)
        d = self.load(qpos, qvel)
        mujoco.mj_jacSite(self.model, d, self._jacp, self._jacr, self.tip_site)
        return d.site_xpos[self.tip_site].copy(), self._jacp @ qvel

    def momentum(self, s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Linear momentum (kg m/s) and angular momentum about the inertial origin (kg m^2/s)."""
        p, angular, _ = self._invariants(s)
        return p, angular

    def centre_of_mass(self, s: np.ndarray) -> np.ndarray:
        """The whole robot's centre of mass in the inertial frame (m)."""
        return self._invariants(s)[2]

    def kinetic_energy(self, s: np.ndarray) -> float:
        """``qvel^T M qvel / 2`` (J)."""
        qpos, qvel, _ = self.split(s)
        return float(0.5 * qvel @ self.mass_matrix(qpos) @ qvel)
