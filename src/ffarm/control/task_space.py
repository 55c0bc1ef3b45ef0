"""Conventional task-space baselines of the paper's references, on the nominal model, no adaptation.

Three laws the paper's introduction cites as the conventional answers to task-space control
under kinematic uncertainty, here through the nominal generalized Jacobian ``J0 = J*``
(Umetani and Yoshida 1989, the paper's ref. [24]; :func:`ffarm.control.dsc_kernel.generalized`)
of the free-floating robot, with ``e = x - x_d`` the end-effector error:

* :class:`TransposeJacobianController` (``transpose-jacobian``): task-space PD through the
  transpose of the nominal Jacobian (refs. [3], [4], [7]; the unified analysis of ref. [9],
  Cheah 2008), ``tau_d = -J0^T (Kp e + Kd de)``. No gravity term: the robot floats.
* :class:`ApproximateJacobianController` (``approximate-jacobian``): approximate-Jacobian
  control with task-space damping (ref. [8]: Cheah, Hirano, Kawamura and Arimoto,
  "Approximate Jacobian control with task-space damping for robot manipulators", IEEE
  Trans. Automatic Control 49(5), 2004), ``tau_d = -J0^T (Kp e + Kv dx) - D dq``.
* :class:`InverseJacobianController` (``inverse-jacobian``): the inverse-Jacobian kinematic
  loop ``dq_r = J0^-1 (dx_d - K e)`` (the paper cites ref. [8] for inverse-Jacobian control
  and ref. [9] for its duality with the transpose law; with the generalized Jacobian it is
  the resolved motion rate control of ref. [24]), a joint velocity loop and an inner motor
  current loop on the currents the measured torque gives (electrically driven robots: the
  motor model (3) of refs. [14], [22]).

The two torque-level laws reach the motors through :func:`ffarm.control.motor.torque_voltage`
(the torque loop computed torque uses). Each sees only the observation and the nominal model.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Generic, TypeVar

import numpy as np

from ffarm.checks import dataclass_numbers
from ffarm.control import dsc_kernel
from ffarm.control.linalg import damped_solve, mtv, mv
from ffarm.control.motor import torque_voltage
from ffarm.control.policy import Policy, coordinates
from ffarm.physics.nominal import NominalModel

# Observation keys the three laws read (a subset of ffarm.physics.layout.OBSERVATION_KEYS).
_KEYS = (
    "ee_pos",
    "ee_vel",
    "target_pos",
    "target_vel",
    "base_pose",
    "base_vel",
    "joint_pos",
    "joint_vel",
    "torque",
    "time",
)


def _positive(gains: object, nonnegative: tuple[str, ...] = ()) -> None:
    """Every field of ``gains`` a positive number, except those of ``nonnegative`` (>= 0)."""
    names = [f.name for f in dataclasses.fields(gains)]  # type: ignore[arg-type]
    dataclass_numbers(gains, positive=[n for n in names if n not in nonnegative], nonnegative=nonnegative)


G = TypeVar("G")  # the gains dataclass of a controller


class _TaskSpacePolicy(Policy, Generic[G]):
    """Shared set-up: the gains' type check and the nominal constants of ``J0``."""

    observation_keys = _KEYS
    gains_class: type[G]

    def __init__(self, model: NominalModel, n_envs: int = 1, gains: G | None = None) -> None:
        self.gains: G = self.gains_class() if gains is None else gains
        if not isinstance(self.gains, self.gains_class):
            raise TypeError(f"gains must be {self.gains_class.__name__}, got {type(self.gains).__name__}")
        super().__init__(model, n_envs)
        self._constants = dsc_kernel.model_constants(model)

    def _generalized(self, obs: dict[str, np.ndarray]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Nominal ``(B0, J0, V0)`` at the measured ``(g, dg)``."""
        return dsc_kernel.generalized(self._constants, *coordinates(obs))

    def _to_motors(self, tau_d: np.ndarray, obs: dict[str, np.ndarray], k_torque: float) -> np.ndarray:
        return torque_voltage(self.model.motor, tau_d, obs["torque"], obs["joint_vel"], k_torque)


# ----------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class TransposeJacobianGains:
    """Gains of :class:`TransposeJacobianController`.

    ``kp`` (N/m) and ``kd`` (N s/m): the task-space stiffness and damping of the PD force;
    ``k_torque`` (1/s): the torque loop through the nominal inductance
    (:func:`ffarm.control.motor.torque_voltage`). Defaults: those of
    ``baselines/transpose-jacobian.toml`` (chosen on validation seeds; the file says how).
    """

    kp: float = 100.0
    kd: float = 60.0
    k_torque: float = 20.0

    def __post_init__(self) -> None:
        _positive(self)


class TransposeJacobianController(_TaskSpacePolicy[TransposeJacobianGains]):
    """Task-space PD through the transpose of the nominal generalized Jacobian.

    ``tau_d = -J0^T (kp (x - x_d) + kd (dx - dx_d))`` (N m): the PD force on the end-effector
    mapped to joint torques by ``J0^T``, as the transpose-Jacobian regulators of the paper's
    refs. [3], [4], [7] (the unified analysis: ref. [9]), with the velocity error ``dx -
    dx_d`` so that the PD acts on the tracking error; no feedforward, no gravity term (the
    robot floats). It needs no inverse of ``J0``, so it stays finite at a singularity.
    Without feedforward it tracks the moving target with a lag of about ``|F| / kp``, ``F``
    the force the circle needs.
    """

    gains_class = TransposeJacobianGains

    def _voltage(self, obs: dict[str, np.ndarray], start: np.ndarray) -> np.ndarray:
        k = self.gains
        _, j0, _ = self._generalized(obs)
        force = k.kp * (obs["ee_pos"] - obs["target_pos"]) + k.kd * (obs["ee_vel"] - obs["target_vel"])
        return self._to_motors(-mtv(j0, force), obs, k.k_torque)


# ----------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class ApproximateJacobianGains:
    """Gains of :class:`ApproximateJacobianController`.

    ``kp`` (N/m): task-space stiffness; ``kv`` (N s/m): task-space damping on the measured
    end-effector velocity; ``joint_damping`` (N m s/rad, may be 0): ``D``; ``k_torque``
    (1/s): the torque loop (:func:`ffarm.control.motor.torque_voltage`). Defaults: those of
    ``baselines/approximate-jacobian.toml`` (chosen on validation seeds; the file says how).
    """

    kp: float = 60.0
    kv: float = 15.0
    joint_damping: float = 0.0
    k_torque: float = 20.0

    def __post_init__(self) -> None:
        _positive(self, nonnegative=("joint_damping",))


class ApproximateJacobianController(_TaskSpacePolicy[ApproximateJacobianGains]):
    """Approximate-Jacobian control with task-space damping (Cheah, Hirano, Kawamura and Arimoto 2004).

    ``tau_d = -J0^T (kp (x - x_d) + kv dx) - D dq`` (N m). The reference's setpoint law is
    ``tau = -J_hat^T (K_v dx + K_p (x - x_d)) + g(q)``: the approximate Jacobian ``J_hat`` (here
    the nominal ``J0``) maps a task-space spring and a damper on the end-effector velocity
    ``dx`` as a task-space sensor measures it (here the observation's ``ee_vel``) to torques,
    without joint-rate damping; ``g = 0`` in orbit. It is applied unchanged to the moving
    ``x_d(t)``: the damping acts on ``dx``, not on ``dx - dx_d``, so it resists the target's
    own motion and lags it by about ``kv |dx_d| / kp`` (what distinguishes it from
    :class:`TransposeJacobianController`). ``D dq`` is an optional joint damping (``D = 0``,
    the default, is the 2004 law) for where ``J0`` loses rank and ``J0^T kv J0`` with it.
    """

    gains_class = ApproximateJacobianGains

    def _voltage(self, obs: dict[str, np.ndarray], start: np.ndarray) -> np.ndarray:
        k = self.gains
        _, j0, _ = self._generalized(obs)
        force = k.kp * (obs["ee_pos"] - obs["target_pos"]) + k.kv * obs["ee_vel"]
        return self._to_motors(-mtv(j0, force) - k.joint_damping * obs["joint_vel"], obs, k.k_torque)


# ----------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class InverseJacobianGains:
    """Gains of :class:`InverseJacobianController`.

    ``k_task`` (1/s): the kinematic loop's gain ``K``; ``k_velocity`` (1/s): the joint velocity
    loop's bandwidth (its torque is ``B0 k_velocity (dq_r - dq)``); ``k_current`` (1/s): the
    current loop's, ``Ki = R0 + L0 k_current`` (ohm); ``singular_threshold`` and
    ``max_damping`` (m/rad): the damped inverse of ``J0``
    (:func:`ffarm.control.linalg.damped_solve`). Defaults: those of
    ``baselines/inverse-jacobian.toml`` (chosen on validation seeds; the file says how).
    """

    k_task: float = 2.5
    k_velocity: float = 7.0
    k_current: float = 15.0
    singular_threshold: float = 0.05
    max_damping: float = 0.05

    def __post_init__(self) -> None:
        _positive(self)


class InverseJacobianController(_TaskSpacePolicy[InverseJacobianGains]):
    """Inverse-Jacobian kinematic loop, joint velocity loop, motor current loop (three cascaded loops).

    * kinematic loop: ``dq_r = J0^-1 (dx_d - k_task (x - x_d))`` (rad/s), resolved motion rate
      control with the generalized Jacobian (the paper's ref. [24]; for inverse-Jacobian control
      it cites refs. [8], [9]), ``J0^-1`` damped near singularities as in computed torque;
    * joint velocity loop: ``tau_r = B0 k_velocity (dq_r - dq)`` (N m), so ``k_velocity`` is a
      bandwidth on the nominal inertia, and the current it asks for, ``i_r = tau_r / k_tau0``;
    * current loop on the nominal motor (3): ``u = L0 di_r/dt + R0 i + k_e0 dq + Ki (i_r -
      i)`` (V) with ``Ki = R0 + L0 k_current``, ``i = tau / k_tau0`` from the measured torque,
      and ``di_r/dt`` the backward difference of ``i_r`` over the control period (0 at an
      episode's first step). It is :func:`ffarm.control.motor.torque_voltage` divided by
      ``k_tau0``.
    """

    gains_class = InverseJacobianGains

    def _allocate(self, n: int) -> None:
        super()._allocate(n)
        self._last_tau_r = np.zeros((n, 2))  # N m: the previous period's tau_r, for di_r/dt

    def _voltage(self, obs: dict[str, np.ndarray], start: np.ndarray) -> np.ndarray:
        k = self.gains
        b0, j0, _ = self._generalized(obs)
        task = obs["target_vel"] - k.k_task * (obs["ee_pos"] - obs["target_pos"])
        dq_r = damped_solve(j0, task, k.singular_threshold, k.max_damping)
        tau_r = mv(b0, k.k_velocity * (dq_r - obs["joint_vel"]))
        dtau_r = np.where(start[:, None], 0.0, (tau_r - self._last_tau_r) / self.dt)
        self._last_tau_r = tau_r
        return torque_voltage(self.model.motor, tau_r, obs["torque"], obs["joint_vel"], k.k_current, dtau_r)
