"""Nominal-model computed torque through the generalized Jacobian: the textbook reference, no adaptation."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from ffarm.checks import dataclass_numbers
from ffarm.control import dsc_kernel
from ffarm.control.linalg import damped_solve, mv
from ffarm.control.motor import torque_voltage
from ffarm.control.policy import Policy, coordinates
from ffarm.physics.nominal import NominalModel

# Observation keys the controller reads (a subset of ffarm.physics.layout.OBSERVATION_KEYS).
_CT_KEYS = (
    "ee_pos",
    "ee_vel",
    "target_pos",
    "target_vel",
    "target_acc",
    "base_pose",
    "base_vel",
    "joint_pos",
    "joint_vel",
    "torque",
    "time",
)


@dataclass(frozen=True)
class ComputedTorqueGains:
    """Gains of :class:`ComputedTorqueController`.

    ``kp`` (1/s^2) and ``kd`` (1/s): task-space PD on the end-effector error; ``k_torque``
    (1/s): proportional torque loop closed through the motor's inductance.
    ``singular_threshold`` and ``max_damping`` (m/rad): the damped inverse of ``J0``.

    A two-phase gain schedule: from ``t_switch`` (s) of the episode on, the PD gains are
    ``kp_late_factor kp`` and ``kd_late_factor kd`` (dimensionless factors). The defaults
    (factors 1) keep the gains constant. Why: from the benchmark's start, about 1.25 m from the
    target, the transient takes most of the energy, which grows about as ``kp^2``; once the error
    is small, stiffer gains cut it at little cost. Constant gains must choose between the two.
    """

    kp: float = 16.0
    kd: float = 8.0
    k_torque: float = 20.0
    singular_threshold: float = 0.05
    max_damping: float = 0.05
    kp_late_factor: float = 1.0
    kd_late_factor: float = 1.0
    t_switch: float = 1.5

    def __post_init__(self) -> None:
        dataclass_numbers(self, positive=[f.name for f in dataclasses.fields(self)])

    @property
    def scheduled(self) -> bool:
        """Whether the gains change at ``t_switch``."""
        return self.kp_late_factor != 1.0 or self.kd_late_factor != 1.0


class ComputedTorqueController(Policy):
    """Nominal-model computed torque with a Jacobian inverse, no adaptation (a reference).

    ``ddq_d = J0^-1 (ddx_d - kd (dx - dx_d) - kp (x - x_d) - dJ0 dq)`` (with the gains of the
    schedule in :class:`ComputedTorqueGains` at the observed ``time``), ``tau_d = B0 ddq_d +
    V0``, and a torque loop through the nominal motor,
    ``u = R0/k_tau0 tau_d + k_e0 dq + L0/k_tau0 k_torque (tau_d - tau)`` (V,
    :func:`ffarm.control.motor.torque_voltage`). ``dJ0 dq`` is a
    directional finite difference of the nominal ``J0`` along the measured velocity.
    Everything nominal is wrong on the true plant, so it tracks with a residual error.
    ``B0, J0, V0`` come from the compiled closed form the DSC uses
    (:func:`ffarm.control.dsc_kernel.generalized`, equal to ``model.generalized`` to rounding).
    """

    observation_keys = _CT_KEYS

    def __init__(self, model: NominalModel, n_envs: int = 1, gains: ComputedTorqueGains | None = None) -> None:
        self.gains = ComputedTorqueGains() if gains is None else gains
        if not isinstance(self.gains, ComputedTorqueGains):
            raise TypeError(f"gains must be ComputedTorqueGains, got {type(self.gains).__name__}")
        super().__init__(model, n_envs)
        self._constants = dsc_kernel.model_constants(model)

    def _voltage(self, obs: dict[str, np.ndarray], start: np.ndarray) -> np.ndarray:
        k = self.gains
        g, dg = coordinates(obs)
        b0, j0, v0 = dsc_kernel.generalized(self._constants, g, dg)
        h = 1e-6  # s: step of the directional derivative dJ0/dt = (J0(g + h dg) - J0(g)) / h
        _, j0_ahead, _ = dsc_kernel.generalized(self._constants, g + h * dg, dg)
        dq = obs["joint_vel"]
        dj0_dq = mv((j0_ahead - j0) / h, dq)
        e, de = obs["ee_pos"] - obs["target_pos"], obs["ee_vel"] - obs["target_vel"]
        kp, kd = self._pd_gains(obs["time"])
        ddq_d = damped_solve(j0, obs["target_acc"] - kd * de - kp * e - dj0_dq, k.singular_threshold, k.max_damping)
        tau_d = mv(b0, ddq_d) + v0
        return torque_voltage(self.model.motor, tau_d, obs["torque"], dq, k.k_torque)

    def _pd_gains(self, time: np.ndarray) -> tuple[np.ndarray | float, np.ndarray | float]:
        """``(kp, kd)`` per row at the observed ``time`` (s), ``(n, 1)``: the schedule's phase."""
        k = self.gains
        if not k.scheduled:
            return k.kp, k.kd
        late = time >= k.t_switch
        return np.where(late, k.kp_late_factor * k.kp, k.kp), np.where(late, k.kd_late_factor * k.kd, k.kd)
