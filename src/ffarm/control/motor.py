"""The nominal DC motor (3) inverted: the armature voltage that drives a joint to a desired torque.

Torque-level laws (computed torque, the task-space baselines) end in a desired torque
``tau_d``; the plant takes voltages. Through the nominal motor, ``tau = k_tau0 i`` and
``L0 di/dt + R0 i + k_e0 dq = u`` (3), with a proportional loop on the measured torque closed
through the inductance,

    u = R0/k_tau0 tau_d + k_e0 dq + L0/k_tau0 (k_torque (tau_d - tau) + dtau_d)      (V),

so that on a nominal motor the torque error decays as ``exp(-(R0/L0 + k_torque) t)`` (with the
feedforward ``dtau_d``) and the steady torque is ``tau_d`` whatever the motor. Divided by
``k_tau0`` it is the current loop ``u = L0 di_r/dt + R0 i + k_e0 dq + Ki (i_r - i)`` with
``i_r = tau_d / k_tau0``, ``i = tau / k_tau0`` and ``Ki = R0 + L0 k_torque`` (ohm).
"""

from __future__ import annotations

import numpy as np

from ffarm.physics.plant import MotorParams


def torque_voltage(
    motor: MotorParams,
    tau_d: np.ndarray,
    tau: np.ndarray,
    dq: np.ndarray,
    k_torque: float,
    dtau_d: np.ndarray | None = None,
) -> np.ndarray:
    """Volts ``(n, 2)`` that drive the nominal ``motor`` to the torque ``tau_d`` (N m) (module docstring).

    ``tau`` (N m): the measured torque; ``dq`` (rad/s): the joint rates; ``k_torque`` (1/s):
    the torque loop's gain; ``dtau_d`` (N m/s): the desired torque's rate, fed forward through
    ``L0`` if given.
    """
    m = motor
    u = m.R / m.k_tau * tau_d + m.k_e * dq + m.L / m.k_tau * k_torque * (tau_d - tau)
    return u if dtau_d is None else u + m.L / m.k_tau * dtau_d
