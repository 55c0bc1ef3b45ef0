"""The spatial tasks: 3-D end-effector trajectories and the registered episode's horizon (``FreeFloatingArm3D-v0``
is registered by :func:`ffarm.environments.registration.register_spatial`).

Each trajectory is a frozen dataclass called as ``traj(t) -> (pos, vel, acc)``, each ``(..., 3)``
in the inertial frame, derivatives analytic: :class:`Circle3D`, :class:`Figure8_3D` and
:class:`Rotating3D` (either drawn on a body turning about a fixed pivot: the tumbling target).
:func:`make_spatial_trajectory` builds one from a scenario file's table (``kind`` = ``"circle"``,
``"figure8"`` or ``"rotating"``). The circle's default lies in front of the arm's start pose,
within the reach of the 7-joint and the 6-joint arm (tests/test_spatial_env.py solves the inverse
kinematics on it); ``ffarm check-task`` checks every shipped scenario's along its runs.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from typing import Any

import numpy as np

SPATIAL_DURATION, SPATIAL_DT = 20.0, 0.01  # s: the registered episode, 2000 control periods


def _triple(name: str, value: object, owner: str = "Circle3D") -> tuple[float, float, float]:
    array = np.asarray(value, dtype=float) if isinstance(value, (tuple, list, np.ndarray)) else None
    if array is None or array.shape != (3,) or not np.all(np.isfinite(array)):
        raise ValueError(f"{owner}.{name} must be 3 finite numbers, got {value!r}")
    return (float(array[0]), float(array[1]), float(array[2]))


def _number(owner: str, name: str, value: object) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise ValueError(f"{owner}.{name} must be a finite number, got {value!r}")
    return float(value)


def _plane(owner: str, axis1: object, axis2: object) -> tuple[np.ndarray, np.ndarray]:
    """The orthonormal ``e1, e2`` of two independent directions (Gram-Schmidt, ``e1`` along ``axis1``)."""
    e1, e2 = np.asarray(_triple("axis1", axis1, owner)), np.asarray(_triple("axis2", axis2, owner))
    if np.linalg.norm(e1) < 1e-9 or np.linalg.norm(np.cross(e1, e2)) < 1e-9 * np.linalg.norm(e2):
        raise ValueError(f"{owner}.axis1 and axis2 must be independent, got {axis1!r}, {axis2!r}")
    e1 = e1 / np.linalg.norm(e1)
    e2 = e2 - (e2 @ e1) * e1
    return e1, e2 / np.linalg.norm(e2)


@dataclass(frozen=True)
class Circle3D:
    """``x_d = center + radius (cos(omega t) e1 + sin(omega t) e2)``: a circle in the plane of
    ``e1``, ``e2`` (orthonormalized from ``axis1``, ``axis2``), in the inertial frame (m, rad/s)."""

    center: tuple[float, float, float] = (0.6, 0.0, 1.0)
    radius: float = 0.15
    omega: float = 0.5
    axis1: tuple[float, float, float] = (0.0, 0.0, 1.0)
    axis2: tuple[float, float, float] = (0.0, 1.0, 0.0)

    def __post_init__(self) -> None:
        object.__setattr__(self, "center", _triple("center", self.center))
        for name in ("radius", "omega"):
            object.__setattr__(self, name, _number("Circle3D", name, getattr(self, name)))
        e1, e2 = _plane("Circle3D", self.axis1, self.axis2)
        object.__setattr__(self, "axis1", tuple(float(v) for v in e1))
        object.__setattr__(self, "axis2", tuple(float(v) for v in e2))

    def __call__(self, t: float | np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(pos, vel, acc)`` at ``t`` (s), each ``(..., 3)``."""
        angle = self.omega * np.asarray(t, dtype=float)[..., None]
        e1, e2, r, w = np.asarray(self.axis1), np.asarray(self.axis2), self.radius, self.omega
        c, s = np.cos(angle), np.sin(angle)
        pos = np.asarray(self.center) + r * (c * e1 + s * e2)
        vel = r * w * (-s * e1 + c * e2)
        return pos, vel, -w * w * (pos - np.asarray(self.center))


@dataclass(frozen=True)
class Figure8_3D:
    """The planar figure-eight (:class:`ffarm.tasks.trajectories.FigureEight`, a lemniscate of Gerono)
    in the plane of ``e1``, ``e2`` (orthonormalized from ``axis1``, ``axis2``), inertial frame:
    ``x_d = center + ax sin(omega t) e1 + (ay / 2) sin(2 omega t) e2`` (m, rad/s); ``ax`` is the half
    width, ``ay`` twice a lobe's half height. It starts at ``center``, the crossing point."""

    center: tuple[float, float, float] = (0.6, 0.0, 1.0)
    ax: float = 0.15
    ay: float = 0.15
    omega: float = 0.25
    axis1: tuple[float, float, float] = (0.0, 1.0, 0.0)
    axis2: tuple[float, float, float] = (0.0, 0.0, 1.0)

    def __post_init__(self) -> None:
        object.__setattr__(self, "center", _triple("center", self.center, "Figure8_3D"))
        for name in ("ax", "ay", "omega"):
            object.__setattr__(self, name, _number("Figure8_3D", name, getattr(self, name)))
        e1, e2 = _plane("Figure8_3D", self.axis1, self.axis2)
        object.__setattr__(self, "axis1", tuple(float(v) for v in e1))
        object.__setattr__(self, "axis2", tuple(float(v) for v in e2))

    def __call__(self, t: float | np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(pos, vel, acc)`` at ``t`` (s), each ``(..., 3)``."""
        th = self.omega * np.asarray(t, dtype=float)[..., None]
        e1, e2, w = np.asarray(self.axis1), np.asarray(self.axis2), self.omega
        pos = np.asarray(self.center) + self.ax * np.sin(th) * e1 + 0.5 * self.ay * np.sin(2 * th) * e2
        vel = self.ax * w * np.cos(th) * e1 + self.ay * w * np.cos(2 * th) * e2
        acc = -self.ax * w * w * np.sin(th) * e1 - 2 * self.ay * w * w * np.sin(2 * th) * e2
        return pos, vel, acc


def _rotation(axis: np.ndarray, angle: np.ndarray) -> np.ndarray:
    """Rodrigues' rotation matrices ``(..., 3, 3)`` about the unit ``axis`` by ``angle`` (rad, ``(...)``)."""
    k = np.array([[0.0, -axis[2], axis[1]], [axis[2], 0.0, -axis[0]], [-axis[1], axis[0], 0.0]])
    s, c = np.sin(angle)[..., None, None], np.cos(angle)[..., None, None]
    return np.eye(3) + s * k + (1.0 - c) * (k @ k)


@dataclass(frozen=True)
class Rotating3D:
    """A path drawn on a body turning at a constant ``rate`` (rad/s) about the fixed ``axis`` through
    the fixed ``pivot`` (m), inertial frame: ``x_d = pivot + R(t) (p(t) - pivot)``, ``R(t)`` the turn
    by ``rate t`` about ``axis`` (normalized), ``p`` the path (a circle or a figure-eight) in the
    body's frame, which coincides with the inertial one at ``t = 0``. A grasp point on a tumbling
    object to capture (the planar :class:`ffarm.tasks.trajectories.Rotating` in 3-D).

    With ``u = p - pivot`` and ``w = rate axis`` (constant, so ``R`` commutes with ``w x``):
    ``dx_d = R (du + w x u)`` and ``ddx_d = R (ddu + 2 w x du + w x (w x u))``.
    """

    path: Circle3D | Figure8_3D = Circle3D()
    pivot: tuple[float, float, float] = (0.0, 0.0, 0.0)
    axis: tuple[float, float, float] = (0.0, 0.0, 1.0)
    rate: float = 0.0

    def __post_init__(self) -> None:
        if not isinstance(self.path, (Circle3D, Figure8_3D)):
            raise ValueError(f"Rotating3D.path must be a Circle3D or a Figure8_3D, got {self.path!r}")
        object.__setattr__(self, "pivot", _triple("pivot", self.pivot, "Rotating3D"))
        axis = np.asarray(_triple("axis", self.axis, "Rotating3D"))
        if np.linalg.norm(axis) < 1e-9:
            raise ValueError(f"Rotating3D.axis must be a non-zero direction, got {self.axis!r}")
        object.__setattr__(self, "axis", tuple(float(v) for v in axis / np.linalg.norm(axis)))
        object.__setattr__(self, "rate", _number("Rotating3D", "rate", self.rate))

    def __call__(self, t: float | np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(pos, vel, acc)`` at ``t`` (s), each ``(..., 3)``."""
        t = np.asarray(t, dtype=float)
        pos, vel, acc = self.path(t)
        pivot, w = np.asarray(self.pivot), self.rate * np.asarray(self.axis)
        u = pos - pivot
        turn = _rotation(np.asarray(self.axis), self.rate * t)
        rotate = lambda v: (turn @ v[..., None])[..., 0]  # noqa: E731  R(t) v
        return (
            pivot + rotate(u),
            rotate(vel + np.cross(w, u)),
            rotate(acc + 2 * np.cross(w, vel) + np.cross(w, np.cross(w, u))),
        )


SpatialTrajectory = Circle3D | Figure8_3D | Rotating3D
SPATIAL_TRAJECTORIES: dict[str, type[SpatialTrajectory]] = {
    "circle": Circle3D,
    "figure8": Figure8_3D,
    "rotating": Rotating3D,
}


def make_spatial_trajectory(spec: str | dict | SpatialTrajectory) -> SpatialTrajectory:
    """A spatial trajectory from itself, a kind's name (its defaults) or a table ``{"kind": name, **fields}``
    (a scenario file's ``trajectory``; ``"rotating"``'s ``path`` is itself a name or a table)."""
    if isinstance(spec, (Circle3D, Figure8_3D, Rotating3D)):
        return spec
    if isinstance(spec, str):
        spec = {"kind": spec}
    if not isinstance(spec, dict) or spec.get("kind") not in SPATIAL_TRAJECTORIES:
        raise ValueError(
            f"trajectory must be a Circle3D, Figure8_3D, Rotating3D, one of {sorted(SPATIAL_TRAJECTORIES)} "
            f"or a table with 'kind', got {spec!r}"
        )
    cls = SPATIAL_TRAJECTORIES[spec["kind"]]
    args = {k: v for k, v in spec.items() if k != "kind"}
    allowed = {f.name for f in fields(cls)}
    if set(args) - allowed:
        raise ValueError(f"trajectory {spec['kind']!r} takes {sorted(allowed)}, got {sorted(args)}")
    if cls is Rotating3D and "path" in args:
        path = make_spatial_trajectory(args["path"])
        if isinstance(path, Rotating3D):
            raise ValueError("trajectory 'rotating' path must be a circle or a figure8, not another rotating one")
        args["path"] = path
    values: dict[str, Any] = {k: tuple(v) if isinstance(v, list) else v for k, v in args.items()}
    return cls(**values)
