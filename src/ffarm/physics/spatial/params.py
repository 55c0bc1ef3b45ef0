"""Parameters of the spatial free-floating robot: a cube spacecraft carrying a KUKA LBR iiwa 14 arm.

The arm's link frames, masses, centres of mass and inertias are those of the LBR iiwa 14 R820 as
published in Drake's URDF (``manipulation/models/iiwa_description``) and in MuJoCo Menagerie's
``kuka_iiwa_14/iiwa14.xml`` derived from it (BSD-3-Clause); the table below is that file's
``<body pos quat>`` and ``<inertial>`` entries. The arm's own fixed base (link 0, 5 kg) is replaced
by the spacecraft. The motors are Table I's (``ffarm.physics.plant.PRESETS``) behind a gear ratio.
Conventions (frames, quaternion order, units): docs/model.md, section 9.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

Vec3 = tuple[float, float, float]
Quat = tuple[float, float, float, float]


def _vector(owner: str, name: str, value: object, size: int) -> tuple[float, ...]:
    try:
        array = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise TypeError(f"{owner}.{name} must be {size} real numbers, got {value!r}") from None
    if array.shape != (size,) or not np.all(np.isfinite(array)):
        raise ValueError(f"{owner}.{name} must be {size} finite numbers, got {value!r}")
    return tuple(float(v) for v in array)


def _positive(owner: str, name: str, value: object) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.floating, np.integer)):
        raise TypeError(f"{owner}.{name} must be a number, got {value!r}")
    if not (math.isfinite(value) and value > 0):
        raise ValueError(f"{owner}.{name} must be a positive finite number, got {value!r}")
    return float(value)


def quat_to_matrix(quat: Quat | np.ndarray) -> np.ndarray:
    """The rotation matrix of a unit quaternion ``(w, x, y, z)`` (scalar first, MuJoCo's order)."""
    w, x, y, z = np.asarray(quat, dtype=float) / np.linalg.norm(quat)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def inertia_matrix(inertia: tuple[float, ...]) -> np.ndarray:
    """The 3x3 tensor of ``(ixx, iyy, izz, ixy, ixz, iyz)`` (MuJoCo's ``fullinertia`` order)."""
    ixx, iyy, izz, ixy, ixz, iyz = inertia
    return np.array([[ixx, ixy, ixz], [ixy, iyy, iyz], [ixz, iyz, izz]])


@dataclass(frozen=True)
class SpatialLink:
    """One link and the revolute joint that turns it about the link frame's own z axis.

    ``pos`` (m) and ``quat`` (w, x, y, z): the link frame in its parent's frame at zero joint
    angle. ``mass`` (kg); ``com`` (m): the centre of mass in the link frame; ``inertia``
    (kg m^2): ``(ixx, iyy, izz, ixy, ixz, iyz)`` about the centre of mass, link-frame axes.
    """

    pos: Vec3
    quat: Quat
    mass: float
    com: Vec3
    inertia: tuple[float, float, float, float, float, float]

    def __post_init__(self) -> None:
        name = type(self).__name__
        object.__setattr__(self, "pos", _vector(name, "pos", self.pos, 3))
        quat = np.asarray(_vector(name, "quat", self.quat, 4))
        if np.linalg.norm(quat) < 1e-9:
            raise ValueError(f"{name}.quat must be a non-zero quaternion (w, x, y, z), got {self.quat!r}")
        object.__setattr__(self, "quat", tuple(float(v) for v in quat / np.linalg.norm(quat)))
        object.__setattr__(self, "mass", _positive(name, "mass", self.mass))
        object.__setattr__(self, "com", _vector(name, "com", self.com, 3))
        object.__setattr__(self, "inertia", _vector(name, "inertia", self.inertia, 6))
        eig = np.linalg.eigvalsh(inertia_matrix(self.inertia))
        if eig[0] <= 0 or eig[0] + eig[1] < eig[2] * (1 - 1e-9):
            raise ValueError(
                f"{name}.inertia must be positive definite with the triangle inequality, got {self.inertia!r}"
            )


@dataclass(frozen=True)
class SpatialRobotParams:
    """The base (a spacecraft: ``base_mass`` kg, ``base_inertia`` (ixx, iyy, izz) kg m^2 about its
    centre of mass, which is the base frame's origin) and the arm's chain of ``links``; ``tip`` (m)
    is the end-effector in the last link's frame. ``base_size`` (m) is the cube's edge (drawing only)."""

    base_mass: float
    base_inertia: Vec3
    links: tuple[SpatialLink, ...]
    tip: Vec3
    base_size: float = 1.0

    def __post_init__(self) -> None:
        name = type(self).__name__
        object.__setattr__(self, "base_mass", _positive(name, "base_mass", self.base_mass))
        inertia = _vector(name, "base_inertia", self.base_inertia, 3)
        for i, value in enumerate(inertia):
            _positive(name, f"base_inertia[{i}]", value)
        object.__setattr__(self, "base_inertia", inertia)
        if not self.links or not all(isinstance(link, SpatialLink) for link in self.links):
            raise TypeError(f"{name}.links must be a non-empty sequence of SpatialLink, got {self.links!r}")
        object.__setattr__(self, "links", tuple(self.links))
        object.__setattr__(self, "tip", _vector(name, "tip", self.tip, 3))
        object.__setattr__(self, "base_size", _positive(name, "base_size", self.base_size))

    @property
    def n_joints(self) -> int:
        return len(self.links)

    @property
    def total_mass(self) -> float:
        return self.base_mass + sum(link.mass for link in self.links)


@dataclass(frozen=True)
class GearedMotorParams:
    """One DC motor per joint, all alike, each behind a gear of ratio ``gear`` (3):
    ``tau = gear k_tau i`` at the joint and ``L di/dt + R i + k_e gear dq = u``.
    ``k_tau`` (N m/A) and ``k_e`` (V s/rad) are the motor shaft's, ``L`` (H), ``R`` (ohm);
    ``rotor_inertia`` (kg m^2, the rotor's about its axis, >= 0) adds ``gear^2 rotor_inertia`` to
    each joint's diagonal of the mass matrix (the usual reflected inertia; the rotors' gyroscopic
    coupling to the links' rotation is neglected)."""

    k_tau: float
    L: float
    R: float
    k_e: float
    gear: float = 1.0
    rotor_inertia: float = 0.0

    def __post_init__(self) -> None:
        name = type(self).__name__
        for field in dataclasses.fields(self):
            value = getattr(self, field.name)
            if field.name == "rotor_inertia" and value == 0:
                object.__setattr__(self, field.name, 0.0)
            else:
                object.__setattr__(self, field.name, _positive(name, field.name, value))

    @property
    def armature(self) -> float:
        """The rotor's inertia reflected to the joint, ``gear^2 rotor_inertia`` (kg m^2)."""
        return self.gear**2 * self.rotor_inertia


@dataclass(frozen=True)
class SpatialPlantParams:
    """Everything that defines a spatial plant: the robot and its motors."""

    robot: SpatialRobotParams
    motor: GearedMotorParams

    def __post_init__(self) -> None:
        if not isinstance(self.robot, SpatialRobotParams):
            raise TypeError(f"SpatialPlantParams.robot must be a SpatialRobotParams, got {type(self.robot).__name__}")
        if not isinstance(self.motor, GearedMotorParams):
            raise TypeError(f"SpatialPlantParams.motor must be a GearedMotorParams, got {type(self.motor).__name__}")

    @property
    def n_joints(self) -> int:
        return self.robot.n_joints


# The LBR iiwa 14's links (Menagerie's iiwa14.xml): (pos, quat (w, x, y, z), mass, com, principal
# inertia (ixx, iyy, izz)); the inertial frames are aligned with the link frames there.
_Q_Y = (0.0, 0.0, 1.0, 1.0)  # 180 deg about (0, 1, 1)/sqrt(2): the next joint's axis along this link's y
_Q_X = (1.0, 1.0, 0.0, 0.0)  # 90 deg about x
_IIWA14: tuple[tuple[Vec3, Quat, float, Vec3, Vec3], ...] = (
    ((0.0, 0.0, 0.1575), (1.0, 0.0, 0.0, 0.0), 5.76, (0.0, -0.03, 0.12), (0.0333, 0.033, 0.0123)),
    ((0.0, 0.0, 0.2025), _Q_Y, 6.35, (0.0003, 0.059, 0.042), (0.0305, 0.0304, 0.011)),
    ((0.0, 0.2045, 0.0), _Q_Y, 3.5, (0.0, 0.03, 0.13), (0.025, 0.0238, 0.0076)),
    ((0.0, 0.0, 0.2155), _Q_X, 3.5, (0.0, 0.067, 0.034), (0.017, 0.0164, 0.006)),
    ((0.0, 0.1845, 0.0), _Q_Y, 3.5, (0.0001, 0.021, 0.076), (0.01, 0.0087, 0.00449)),
    ((0.0, 0.0, 0.2155), _Q_X, 1.8, (0.0, 0.0006, 0.0004), (0.0049, 0.0047, 0.0036)),
    ((0.0, 0.081, 0.0), _Q_Y, 1.2, (0.0, 0.0, 0.02), (0.001, 0.001, 0.001)),
)
IIWA14_TIP: Vec3 = (0.0, 0.0, 0.045)  # Menagerie's attachment_site (the flange) in link 7's frame
# The spacecraft: a uniform 1 m cube of 100 kg (I = m a^2 / 6), about 4 times the arm's 25.6 kg
# (the planar robot's base is 5.7 times its arm); the arm stands on the centre of its +z face.
BASE_MASS, BASE_SIZE = 100.0, 1.0
# Nominal ("measured") robot: the base's mass and inertia 10% low, the links' masses 10% high, their
# inertias 20% low and every length (joint offsets, centres of mass, tip) 5% long: a systematic
# misidentification, as the planar Table I's nominal set is (its lengths are off by 10%).
NOMINAL_FACTORS = {"base_mass": 0.9, "link_mass": 1.1, "link_inertia": 0.8, "length": 1.05}
# Table I's motors (true and nominal) behind a 40:1 gear: the shaft constants are Table I's k_tau
# and k_e divided by 40, so that the joint-side ones (gear k_tau, gear k_e) are Table I's, as for the
# planar plant (docs/model.md, section 8: a maxon RE 30, 53.8 mN m/A, through about 37:1). Table I
# has no rotor inertia; 3.4e-6 kg m^2 is of the order of the RE 30's rotor (about 34 g cm^2), which
# the gear makes 5.4e-3 kg m^2 at each joint: without it the iiwa's light wrist (link 7: 0.001
# kg m^2) would have a mechanical time constant of about 1 ms, far below the control period.
GEAR, ROTOR_INERTIA = 40.0, 3.4e-6
MOTORS = {
    "true": GearedMotorParams(k_tau=2.0 / GEAR, L=0.2, R=5.0, k_e=2.0 / GEAR, gear=GEAR, rotor_inertia=ROTOR_INERTIA),
    "nominal": GearedMotorParams(
        k_tau=3.0 / GEAR, L=0.3, R=7.0, k_e=3.0 / GEAR, gear=GEAR, rotor_inertia=ROTOR_INERTIA
    ),
}
N_JOINT_VARIANTS = (6, 7)


def iiwa14_robot() -> SpatialRobotParams:
    """The true 7-joint robot: the spacecraft and the iiwa 14, mounted on the base's +z face."""
    links = []
    for k, (pos, quat, mass, com, inertia) in enumerate(_IIWA14):
        mount = BASE_SIZE / 2 if k == 0 else 0.0
        links.append(SpatialLink((pos[0], pos[1], pos[2] + mount), quat, mass, com, (*inertia, 0.0, 0.0, 0.0)))
    side = BASE_MASS * BASE_SIZE**2 / 6
    return SpatialRobotParams(BASE_MASS, (side, side, side), tuple(links), IIWA14_TIP, BASE_SIZE)


def merged(link: SpatialLink, mass: float, com: np.ndarray, inertia: np.ndarray) -> SpatialLink:
    """``link`` with a body rigidly added: ``mass`` (kg) centred at ``com`` (m, link frame) with the
    tensor ``inertia`` (kg m^2, about its centre, link-frame axes). The combined centre of mass and
    the combined inertia about it (parallel-axis theorem); the link frame is unchanged."""
    c_link, c_body = np.asarray(link.com), np.asarray(com, dtype=float)
    total = link.mass + mass
    centre = (link.mass * c_link + mass * c_body) / total

    def about_centre(m: float, tensor: np.ndarray, c: np.ndarray) -> np.ndarray:
        d = c - centre
        return tensor + m * (d @ d * np.eye(3) - np.outer(d, d))  # parallel-axis theorem

    tensor = about_centre(link.mass, inertia_matrix(link.inertia), c_link) + about_centre(mass, inertia, c_body)
    packed = (tensor[0, 0], tensor[1, 1], tensor[2, 2], tensor[0, 1], tensor[0, 2], tensor[1, 2])
    return SpatialLink(link.pos, link.quat, total, tuple(centre), packed)  # type: ignore[arg-type]


def lock_last_joint(robot: SpatialRobotParams) -> SpatialRobotParams:
    """The robot with its last joint locked at zero: the last link welded to the one before
    (combined mass, centre of mass and inertia by the parallel-axis theorem), the tip carried along."""
    if robot.n_joints < 2:
        raise ValueError(f"lock_last_joint needs at least 2 joints, got {robot.n_joints}")
    inner, outer = robot.links[-2], robot.links[-1]
    rot, pos = quat_to_matrix(outer.quat), np.asarray(outer.pos)
    welded = merged(inner, outer.mass, pos + rot @ np.asarray(outer.com), rot @ inertia_matrix(outer.inertia) @ rot.T)
    tip = pos + rot @ np.asarray(robot.tip)
    return dataclasses.replace(robot, links=(*robot.links[:-2], welded), tip=tuple(tip))  # type: ignore[arg-type]


def scaled(
    robot: SpatialRobotParams, base_mass: float, link_mass: float, link_inertia: float, length: float
) -> SpatialRobotParams:
    """``robot`` with its base mass and inertia times ``base_mass``, link masses times ``link_mass``,
    link inertias times ``link_inertia`` and every length (offsets, centres of mass, tip) times ``length``."""
    links = tuple(
        SpatialLink(
            tuple(length * v for v in link.pos),  # type: ignore[arg-type]
            link.quat,
            link_mass * link.mass,
            tuple(length * v for v in link.com),  # type: ignore[arg-type]
            tuple(link_inertia * v for v in link.inertia),  # type: ignore[arg-type]
        )
        for link in robot.links
    )
    return SpatialRobotParams(
        base_mass * robot.base_mass,
        tuple(base_mass * v for v in robot.base_inertia),  # type: ignore[arg-type]
        links,
        tuple(length * v for v in robot.tip),  # type: ignore[arg-type]
        robot.base_size,
    )


def spatial_preset(name: str = "true", n_joints: int = 7) -> SpatialPlantParams:
    """The ``"true"`` plant or its ``"nominal"`` model, with 7 joints or 6 (joint 7 locked)."""
    if name not in MOTORS:
        raise ValueError(f"spatial preset must be one of {sorted(MOTORS)}, got {name!r}")
    if n_joints not in N_JOINT_VARIANTS:
        raise ValueError(f"n_joints must be one of {N_JOINT_VARIANTS}, got {n_joints!r}")
    robot = iiwa14_robot()
    if n_joints == 6:
        robot = lock_last_joint(robot)
    if name == "nominal":
        robot = scaled(robot, **NOMINAL_FACTORS)
    return SpatialPlantParams(robot, MOTORS[name])
