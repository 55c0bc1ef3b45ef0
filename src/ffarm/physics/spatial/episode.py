"""What changes the spatial true plant within a scenario: per-episode parameter spread and a captured payload.

**Spread** (:func:`perturbed`): every true parameter times an independent factor from
``U(1 - s, 1 + s)``: the base's mass and its three second moments of mass, and per link the
frame position (3 components), the mass, the centre of mass (3) and the three second moments
``S = int r r^T dm`` about the centre of mass along the link axes (``S' = D S D``, ``D`` the
diagonal of the square roots of the factors; the inertia is ``tr(S) E - S``); the flange (3); the
motors' ``k_tau``, ``L``, ``R``, ``k_e`` and rotor inertia (one draw for all joints, as the
nominal model has one motor). The inertia is drawn through its second moments, not its principal
moments, because independent principal moments can break the triangle inequality a body's
inertia obeys (the iiwa's link 1 at +-20%); second moments of any sign-preserving scale are those
of a body. Frame orientations (quaternions) and the gear ratio are exact; a zero component stays
zero.

**Payload** (:func:`with_payload`, :func:`capture`): the planar convention
(:mod:`ffarm.physics.payload`, whose :class:`~ffarm.physics.payload.PayloadSpec` and
:class:`~ffarm.physics.payload.Payload` are used as they are): a uniform solid sphere of mass
``m_p`` and radius ``r`` (``I_p = 2/5 m_p r^2`` about every axis), centred ``offset`` beyond the
flange on the line from the last joint's frame origin through the flange (the flange's normal on
the iiwa, 7 joints or 6), at rest in the inertial frame, grasped at once and held rigidly by the
last link (a perfectly inelastic capture). No external impulse acts and the motors' finite
currents exert no impulsive torque, so the generalized momentum of robot + payload is the same
just before and after, ``M_after(qpos) qvel+ = M(qpos) qvel-`` over all 6 + n velocity
coordinates (the payload brings none). Hence the total linear momentum and the angular momentum
of robot + payload are conserved through the capture (they are the base rows of ``M qvel``), the
positions (base pose, joint angles) and the currents do not jump, and kinetic energy is lost;
the system's centre of mass jumps to that of robot + payload (the payload joins it where it
was). The nominal model does not change: a controller is not told.
"""

from __future__ import annotations

import dataclasses
from typing import TYPE_CHECKING

import numpy as np

from ffarm.physics.payload import Payload
from ffarm.physics.spatial.params import SpatialLink, SpatialPlantParams, SpatialRobotParams, inertia_matrix, merged

if TYPE_CHECKING:
    from ffarm.physics.spatial.plant import SpatialPlant

MOTOR_SPREAD = ("k_tau", "L", "R", "k_e", "rotor_inertia")  # the motor parameters the spread draws (the gear is exact)


def _moments_scaled(tensor: np.ndarray, factors: np.ndarray) -> np.ndarray:
    """The inertia tensor whose second moments ``S = tr(I)/2 E - I`` are ``D S D``, ``D = diag(sqrt(factors))``."""
    second = 0.5 * np.trace(tensor) * np.eye(3) - tensor
    root = np.sqrt(factors)
    second = root[:, None] * second * root[None, :]
    return np.trace(second) * np.eye(3) - second


def _packed(tensor: np.ndarray) -> tuple[float, float, float, float, float, float]:
    return (tensor[0, 0], tensor[1, 1], tensor[2, 2], tensor[0, 1], tensor[0, 2], tensor[1, 2])


def perturbed(params: SpatialPlantParams, spread: float, rng: np.random.Generator) -> SpatialPlantParams:
    """``params`` with every parameter times an independent ``U(1 - spread, 1 + spread)`` factor (module docstring)."""
    if isinstance(spread, bool) or not isinstance(spread, (int, float)) or not (0.0 <= spread < 1.0):
        raise ValueError(f"spread must be a number in [0, 1), got {spread!r}")
    robot = params.robot

    def draw(size: int) -> np.ndarray:
        return rng.uniform(1.0 - spread, 1.0 + spread, size)

    base_mass = robot.base_mass * draw(1)[0]
    base_inertia = np.diag(_moments_scaled(np.diag(robot.base_inertia), draw(3)))
    links = []
    for link in robot.links:
        pos, mass, com = np.asarray(link.pos) * draw(3), link.mass * draw(1)[0], np.asarray(link.com) * draw(3)
        inertia = _moments_scaled(inertia_matrix(link.inertia), draw(3))
        links.append(SpatialLink(tuple(pos), link.quat, mass, tuple(com), _packed(inertia)))  # type: ignore[arg-type]
    tip = np.asarray(robot.tip) * draw(3)
    motor = params.motor
    factors = draw(len(MOTOR_SPREAD))
    motor = dataclasses.replace(
        motor, **{name: getattr(motor, name) * f for name, f in zip(MOTOR_SPREAD, factors, strict=True)}
    )
    new_robot = SpatialRobotParams(
        base_mass,
        tuple(base_inertia),  # type: ignore[arg-type]
        tuple(links),
        tuple(tip),  # type: ignore[arg-type]
        robot.base_size,
    )
    return SpatialPlantParams(new_robot, motor)


def payload_centre(robot: SpatialRobotParams, payload: Payload) -> np.ndarray:
    """The payload's centre in the last link's frame (m): ``offset`` beyond the flange, away from the last joint."""
    tip = np.asarray(robot.tip)
    length = float(np.linalg.norm(tip))
    if length < 1e-9:
        raise ValueError("the flange is at the last joint's frame origin: the payload's direction is undefined")
    return tip * (1.0 + payload.offset / length)


def with_payload(params: SpatialPlantParams, payload: Payload) -> SpatialPlantParams:
    """``params`` with ``payload`` rigidly part of the last link (module docstring); a zero mass changes nothing."""
    if payload.mass == 0.0:
        return params
    robot = params.robot
    sphere = payload.inertia * np.eye(3)  # 2/5 m r^2 about every axis
    last = merged(robot.links[-1], payload.mass, payload_centre(robot, payload), sphere)
    return dataclasses.replace(params, robot=dataclasses.replace(robot, links=(*robot.links[:-1], last)))


def capture(before: SpatialPlant, after: SpatialPlant, s: np.ndarray) -> np.ndarray:
    """The state just after the capture, the plant ``before`` becoming ``after`` in state ``s``:
    ``M_after qvel+ = M_before qvel-`` at the same positions and currents (module docstring)."""
    if before.nv != after.nv:
        raise ValueError(f"the plants differ in their velocities ({before.nv} and {after.nv}): not one robot")
    s = np.array(s, dtype=float)
    qpos, qvel, _ = before.split(s)
    momentum = before.mass_matrix(qpos) @ qvel
    s[before.nq : before.nq + before.nv] = np.linalg.solve(after.mass_matrix(qpos), momentum)
    return s
