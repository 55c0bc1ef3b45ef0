"""A payload the end-effector grasps mid-episode: the combined last link and the grasp's impact.

The payload is a uniform solid sphere of mass ``m_p`` (kg) and radius ``r`` (m), so its moment
of inertia about its centre is ``I_p = 2/5 m_p r^2``, held with its centre ``d`` (m) beyond the
end-effector along link 2's axis. Once grasped it is part of link 2: :func:`combined_robot`
gives the link of mass ``m2 + m_p`` with the combined centre of mass (still on the link's axis,
so the plant's model family holds it) and the combined inertia about it (parallel-axis theorem),
with the end-effector where it was. An offset *across* the link is not modelled: the plant's
links have their centres of mass on their axes.

The grasp (:func:`capture`) is an impact with a payload **at rest** in the inertial frame (a
floating object the arm catches), perfectly inelastic (rigidly held at once). No external
impulse acts and the motors' finite currents exert no impulsive torque, so the generalized
momentum ``M(g) dg`` of robot + payload is the same just before and just after:
``M_after(g) dg+ = M(g) dg-`` (the payload brings no momentum). Positions and currents do not
jump; the velocities do, and kinetic energy is lost. The total linear and angular momentum of
robot + payload (the base rows of ``M dg``) are conserved through it (``tests/test_payload.py``).

A simulation is then two integration segments: the plant with ``robot`` up to the capture, the
plant with ``combined_robot(robot, payload)`` from the state ``capture`` returns. The nominal
model does not change: a controller is not told. :class:`PayloadSpec` states when the grasp
happens and the ranges a payload is drawn from per episode.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from ffarm.checks import dataclass_numbers, known_keys, number
from ffarm.physics.plant import RobotParams, mass_matrix

MAX_MASS = 1000.0  # kg: the heaviest payload a spec may draw
MAX_LENGTH = 1.0  # m: the largest offset or radius a spec may draw


@dataclass(frozen=True)
class Payload:
    """One payload: ``mass`` (kg, >= 0), ``offset`` (m, its centre beyond the end-effector along
    link 2), ``radius`` (m, of the uniform solid sphere)."""

    mass: float
    offset: float = 0.0
    radius: float = 0.0

    def __post_init__(self) -> None:
        dataclass_numbers(self, nonnegative=("mass", "offset", "radius"))

    @property
    def inertia(self) -> float:
        """Moment of inertia about its own centre (kg m^2), ``2/5 m r^2``."""
        return 0.4 * self.mass * self.radius**2


def combined_robot(robot: RobotParams, payload: Payload) -> RobotParams:
    """``robot`` with ``payload`` rigidly part of link 2; the end-effector stays ``a2 + b2`` from joint 2.

    Link 2's centre of mass moves to ``a2' = (m2 a2 + m_p l_p) / (m2 + m_p)`` with ``l_p = a2 + b2 + d``
    the payload centre's distance from joint 2, and ``I2' = I2 + m2 (a2' - a2)^2 + I_p + m_p (l_p - a2')^2``.
    """
    if payload.mass == 0.0:
        return robot
    reach = robot.a2 + robot.b2
    lever = reach + payload.offset
    mass = robot.m2 + payload.mass
    a2 = (robot.m2 * robot.a2 + payload.mass * lever) / mass
    if not a2 < reach:
        raise ValueError(
            f"the payload ({payload}) puts link 2's centre of mass at or beyond the end-effector "
            f"({a2:.4g} m from joint 2, the end-effector {reach:.4g} m): it needs mass * offset < m2 b2 "
            f"= {robot.m2 * robot.b2:.4g} kg m"
        )
    inertia = robot.I2 + robot.m2 * (a2 - robot.a2) ** 2 + payload.inertia + payload.mass * (lever - a2) ** 2
    return dataclasses.replace(robot, m2=mass, a2=a2, b2=reach - a2, I2=inertia)


def capture(robot: RobotParams, payload: Payload, s: np.ndarray) -> tuple[RobotParams, np.ndarray]:
    """The grasp of ``payload`` (at rest) in state ``s = (g, dg, i)`` (``(..., 12)``): the combined
    robot and the state just after, with ``M_after(g) dg+ = M(g) dg-`` (module docstring).

    A payload of zero mass changes nothing: ``robot`` and ``s`` are returned as they are.
    """
    after = combined_robot(robot, payload)
    if after is robot:
        return robot, s
    s = np.array(s, dtype=float)
    g, dg = s[..., :5], s[..., 5:10]
    generalized_momentum = (mass_matrix(robot, g) @ dg[..., None])[..., 0]
    s[..., 5:10] = np.linalg.solve(mass_matrix(after, g), generalized_momentum[..., None])[..., 0]
    return after, s


def _range(name: str, value: Any, high: float) -> tuple[float, float]:
    """``value`` (a number or ``[low, high]``) as ``(low, high)`` within ``[0, high]``."""
    pair = list(value) if isinstance(value, (list, tuple)) else [value, value]
    if len(pair) != 2:
        raise ValueError(f"payload {name} must be a number or [low, high], got {value!r}")
    low, top = (number(f"payload {name}", v, low=0.0, high=high) for v in pair)
    if low > top:
        raise ValueError(f"payload {name} must be [low, high] with low <= high, got {value!r}")
    return low, top


@dataclass(frozen=True)
class PayloadSpec:
    """When the grasp happens and what is grasped, drawn per episode.

    ``capture_time`` (s): the grasp happens at the start of the first control period at or
    after it (:meth:`capture_step`). ``mass`` (kg), ``offset`` (m) and ``radius`` (m): each a
    number (fixed) or ``[low, high]``, drawn from ``U(low, high)`` per episode, in that order
    (:meth:`draw`; the environments draw from a generator spawned from the episode's, so that
    a payload leaves every other draw as it was); mass up to :data:`MAX_MASS`, offset and
    radius up to :data:`MAX_LENGTH`.
    """

    capture_time: float
    mass: Any
    offset: Any = 0.0
    radius: Any = 0.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "capture_time", number("payload capture_time (s)", self.capture_time, low=0.0))
        for name, high in (("mass", MAX_MASS), ("offset", MAX_LENGTH), ("radius", MAX_LENGTH)):
            object.__setattr__(self, name, _range(name, getattr(self, name), high))

    @classmethod
    def of(cls, value: PayloadSpec | dict | None) -> PayloadSpec | None:
        """A spec from itself, a dict of its fields (a TOML table) or None (no payload)."""
        if value is None or isinstance(value, PayloadSpec):
            return value
        if not isinstance(value, dict):
            raise ValueError(f"payload must be None or a table of capture_time, mass, offset, radius, got {value!r}")
        known_keys("payload", value, (f.name for f in dataclasses.fields(cls)))
        if "capture_time" not in value or "mass" not in value:
            raise ValueError(f"payload needs capture_time (s) and mass (kg), got {sorted(value)}")
        return cls(**value)

    @property
    def random(self) -> bool:
        """Whether :meth:`draw` draws anything (a range with low < high)."""
        return any(low < high for low, high in (self.mass, self.offset, self.radius))

    def draw(self, rng: np.random.Generator | None) -> Payload:
        """This episode's payload: mass, offset, radius from ``rng`` (three draws; none if not :attr:`random`)."""
        if not self.random:
            return Payload(self.mass[0], self.offset[0], self.radius[0])
        assert rng is not None  # callers pass None only for a spec that is not random
        return Payload(*(float(rng.uniform(low, high)) for low, high in (self.mass, self.offset, self.radius)))

    def capture_step(self, dt: float) -> int:
        """The control period ``k`` (``t = k dt``) at whose start the grasp happens: the first at or after
        :attr:`capture_time` (a rounding tolerance of 1e-9 periods, so that 10 s is step 1000 at 10 ms)."""
        return max(0, math.ceil(self.capture_time / dt - 1e-9))

    def largest_moment(self) -> float:
        """The largest ``mass * offset`` a draw can have (kg m): a combined link needs it below ``m2 b2``."""
        return self.mass[1] * self.offset[1]
