"""Output feedback: the paper's DSC fed by a high-gain observer of the rates it cannot measure (``dsc-observer``).

On a positions-only observation (``observation="positions"``, ``FreeFloatingArmNoVelocity-v0``)
the DSC (:class:`~ffarm.control.dsc.DSCController`) lacks ``ee_vel``, ``base_vel``,
``joint_vel``, ``joint_acc`` and ``torque_rate``. :class:`DSCObserverController` estimates them
from what it observes and hands the DSC a full observation; it composes an unmodified
``DSCController``, and reads only the positions-only keys, so it runs on the full observation
too (ignoring the measured rates).

## The observer

A high-gain observer (Khalil & Praly 2014, "High-gain observers in nonlinear feedback
control", Int. J. Robust Nonlinear Control 24(6), Section 2) of the chain of integrators
``x1 = y, x2 = dy/dt, x3 = d2y/dt2`` for each measured channel ``y`` (the end-effector
position, the base pose, the joint angles, the torques: 9 channels), with the nominal
nonlinearity taken as 0 (the observer as a differentiator: it needs no model)::

    dx1^/dt = x2^ + (a1 / eps)   (y - x1^)
    dx2^/dt = x3^ + (a2 / eps^2) (y - x1^)
    dx3^/dt =       (a3 / eps^3) (y - x1^)

``a = (3, 3, 1)``, so that ``s^3 + a1 s^2 + a2 s + a3 = (s + 1)^3``: every pole of the
estimation error at ``-1/eps``; ``eps`` (s, ``observer_eps``) trades speed against the
amplification of measurement noise and quantisation (about ``1/eps`` on the rate, ``1/eps^2``
on the acceleration). In matrix form ``dx^/dt = A x^ + B y``.

**Discretised at the control period ``dt``** by the bilinear transform (the trapezoidal rule),
which Dabroom & Khalil (1999, "Discrete-time implementation of high-gain observers for
numerical differentiation", Int. J. Control 72(17)) found the best of the discretisations they
compared::

    x^_k = F x^_{k-1} + G (y_k + y_{k-1}),   F = (I - A dt/2)^-1 (I + A dt/2),   G = (I - A dt/2)^-1 B dt/2

It uses the sample of the current period ``y_k`` (no sample of lag), and its poles
``(1 - dt/(2 eps)) / (1 + dt/(2 eps))`` lie inside the unit circle for every ``eps > 0`` and
``dt`` (below ``eps = dt/2`` the error decays with alternating sign). At an episode start
``x^ = (y_0, 0, 0)``: the positions are known, so there is no peaking, and the shipped
scenarios start at rest (``tumbling``'s base spin is found within a few ``eps``).

What the DSC gets: the observed positions and torques as measured; ``ee_vel = x2^`` of the
end-effector position (differentiated directly, not ``J0 dq^``: the nominal Jacobian carries
the kinematic error), ``base_vel`` and ``joint_vel`` the ``x2^`` of the base pose and joint
angles, ``joint_acc`` their ``x3^``, ``torque_rate`` the ``x2^`` of the torques.
"""

from __future__ import annotations

import dataclasses
import itertools
from dataclasses import dataclass

import numpy as np

from ffarm.checks import dataclass_numbers
from ffarm.control.dsc import Backend, DSCController, DSCGains, DSCOptions
from ffarm.control.policy import Policy
from ffarm.physics.layout import OBSERVATION_KEYS
from ffarm.physics.nominal import NominalModel

# Observed channels, in the order of the observer's state: (key, its estimated rate key, acceleration key or None).
CHANNELS = (
    ("ee_pos", "ee_vel", None),
    ("base_pose", "base_vel", None),
    ("joint_pos", "joint_vel", "joint_acc"),
    ("torque", "torque_rate", None),
)
_SIZES = [OBSERVATION_KEYS[key] for key, _, _ in CHANNELS]
_SLICES = {key: slice(a, a + n) for (key, _, _), a, n in zip(CHANNELS, itertools.accumulate(_SIZES, initial=0), _SIZES)}
N_CHANNELS = sum(_SIZES)  # 9
ALPHA = (3.0, 3.0, 1.0)  # (s + 1)^3: the error's poles all at -1/eps


@dataclass(frozen=True)
class ObserverGains:
    """The high-gain observer's ``observer_eps`` (s): every pole of its error at ``-1/eps`` (module docstring)."""

    observer_eps: float = 0.003  # s: chosen on no-velocity's validation seeds (baselines/dsc-observer.toml)

    def __post_init__(self) -> None:
        dataclass_numbers(self, positive=[f.name for f in dataclasses.fields(self)])


def observer_matrices(eps: float, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """``(F, G)`` of the bilinear discretisation ``x^_k = F x^_{k-1} + G (y_k + y_{k-1})`` (module docstring).

    Written out rather than with ``scipy.signal.cont2discrete(method="bilinear")``, whose
    state is a transformed one (with a direct term): the trapezoidal rule keeps ``x^`` the
    estimates themselves.
    """
    gains = np.array([ALPHA[i] / eps ** (i + 1) for i in range(3)])
    a = np.diag([1.0, 1.0], k=1)
    a[:, 0] = -gains
    lhs = np.eye(3) - 0.5 * dt * a
    return np.linalg.solve(lhs, np.eye(3) + 0.5 * dt * a), np.linalg.solve(lhs, 0.5 * dt * gains)


class DSCObserverController(Policy):
    """The paper's DSC on the rates a high-gain observer estimates from positions (module docstring).

    ``gains``, ``options``, ``backend``: those of the composed :class:`DSCController` (``self.dsc``,
    whose diagnostics, e.g. ``w_norms``, stay available there); ``observer``: :class:`ObserverGains`.
    :attr:`estimates` holds the last estimated rates, per key ``(n_envs, size)``. Uses only the
    observation's positions, torques, target and time, and the nominal model (through the DSC).
    """

    observation_keys = ("ee_pos", "target_pos", "target_vel", "base_pose", "joint_pos", "torque", "time")

    def __init__(
        self,
        model: NominalModel,
        n_envs: int = 1,
        gains: DSCGains | None = None,
        options: DSCOptions | None = None,
        observer: ObserverGains | None = None,
        backend: Backend = "numba",
    ) -> None:
        self.observer = ObserverGains() if observer is None else observer
        if not isinstance(self.observer, ObserverGains):
            raise TypeError(f"observer must be ObserverGains, got {type(self.observer).__name__}")
        self.dsc = DSCController(model, n_envs, gains, options, backend)
        super().__init__(model, n_envs)
        self._f, self._g = observer_matrices(self.observer.observer_eps, self.dt)

    def _allocate(self, n: int) -> None:
        super()._allocate(n)
        self.xhat = np.zeros((n, N_CHANNELS, 3))  # per channel: the estimates of y, dy/dt, d2y/dt2
        self._y = np.zeros((n, N_CHANNELS))  # the previous sample y_{k-1}

    def reset(self) -> None:
        super().reset()
        self.dsc.reset()

    @property
    def estimates(self) -> dict[str, np.ndarray]:
        """The last estimated rates: ``ee_vel``, ``base_vel``, ``joint_vel``, ``joint_acc``, ``torque_rate`` (copies)."""
        out = {rate: self.xhat[:, _SLICES[key], 1].copy() for key, rate, _ in CHANNELS}
        out.update({acc: self.xhat[:, _SLICES[key], 2].copy() for key, _, acc in CHANNELS if acc})
        return out

    def _voltage(self, obs: dict[str, np.ndarray], start: np.ndarray) -> np.ndarray:
        y = np.concatenate([obs[key] for key, _, _ in CHANNELS], axis=-1)
        self.xhat = self.xhat @ self._f.T + (y + self._y)[..., None] * self._g  # the trapezoidal step
        self.xhat[start] = 0.0
        self.xhat[start, :, 0] = y[start]  # x^(0) = (y_0, 0, 0)
        self._y = y
        full = dict(obs)
        full.update(self.estimates)
        action, _ = self.dsc.predict(full, episode_start=start)
        # Volts, as Policy._act expects; it divides by max_voltage again, giving back the DSC's float32 action.
        return action.astype(np.float64) * self.model.max_voltage


__all__ = ["ALPHA", "CHANNELS", "DSCObserverController", "ObserverGains", "observer_matrices"]
