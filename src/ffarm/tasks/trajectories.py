"""Desired end-effector trajectories ``x_d(t)`` with their first two derivatives.

Each is a frozen dataclass called as ``traj(t) -> (pos, vel, acc)``, every array
``(..., 2)`` for ``t`` of shape ``(...)`` (s). ``make_trajectory`` builds one from a name or
a spec table.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

import numpy as np


def _finite(name: str, value: object) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise ValueError(f"trajectory {name} must be a finite number, got {value!r}")
    return float(value)


def _point(name: str, value: object) -> tuple[float, float]:
    if not (isinstance(value, (tuple, list)) and len(value) == 2):
        raise ValueError(f"trajectory {name} must be a pair (x, y) in m, got {value!r}")
    return (_finite(name, value[0]), _finite(name, value[1]))


@dataclass(frozen=True)
class Circle:
    """The paper's circle: ``x_d = center + radius (sin(omega t), cos(omega t))``."""

    center: tuple[float, float] = (0.0, 1.6)
    radius: float = 0.3
    omega: float = 1.0  # rad/s

    def __post_init__(self) -> None:
        object.__setattr__(self, "center", _point("center", self.center))
        object.__setattr__(self, "radius", _finite("radius", self.radius))
        object.__setattr__(self, "omega", _finite("omega", self.omega))

    def __call__(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        w, r = self.omega, self.radius
        s, c = np.sin(w * np.asarray(t, dtype=float)), np.cos(w * np.asarray(t, dtype=float))
        pos = np.stack([self.center[0] + r * s, self.center[1] + r * c], axis=-1)
        vel = np.stack([r * w * c, -r * w * s], axis=-1)
        acc = np.stack([-r * w * w * s, -r * w * w * c], axis=-1)
        return pos, vel, acc


@dataclass(frozen=True)
class FigureEight:
    """A lemniscate of Gerono: ``x_d = center + (ax sin(omega t), ay sin(omega t) cos(omega t))``."""

    center: tuple[float, float] = (0.0, 1.6)
    ax: float = 0.3  # m, half width
    ay: float = 0.3  # m, twice the half height of each lobe
    omega: float = 0.5  # rad/s

    def __post_init__(self) -> None:
        object.__setattr__(self, "center", _point("center", self.center))
        for name in ("ax", "ay", "omega"):
            object.__setattr__(self, name, _finite(name, getattr(self, name)))

    def __call__(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        w = self.omega
        th = w * np.asarray(t, dtype=float)
        s, c = np.sin(th), np.cos(th)
        s2, c2 = np.sin(2 * th), np.cos(2 * th)  # sin cos = sin(2th)/2
        pos = np.stack([self.center[0] + self.ax * s, self.center[1] + 0.5 * self.ay * s2], axis=-1)
        vel = np.stack([self.ax * w * c, self.ay * w * c2], axis=-1)
        acc = np.stack([-self.ax * w * w * s, -2 * self.ay * w * w * s2], axis=-1)
        return pos, vel, acc


@dataclass(frozen=True)
class SetPoint:
    """A fixed target ``x_d = point``."""

    point: tuple[float, float] = (0.0, 1.6)

    def __post_init__(self) -> None:
        object.__setattr__(self, "point", _point("point", self.point))

    def __call__(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        shape = np.shape(t) + (2,)
        return np.broadcast_to(np.array(self.point), shape).copy(), np.zeros(shape), np.zeros(shape)


@dataclass(frozen=True)
class Rotating:
    """A path drawn on a body turning at a constant ``rate`` (rad/s) about a fixed ``pivot`` (m):
    ``x_d = pivot + R(rate t + phase) (p(t) - pivot)``, ``p`` the path (any other kind) in the body's
    frame, ``R`` the rotation by an angle. A grasp point on a tumbling object to capture.

    With ``u = p - pivot`` and ``E = R'(0)`` (the quarter turn), the derivatives are
    ``dx_d = R (du + w E u)`` and ``ddx_d = R (ddu + 2 w E du - w^2 u)``, ``w = rate``.
    """

    path: Circle | FigureEight | SetPoint = Circle()
    pivot: tuple[float, float] = (0.0, 0.0)
    rate: float = 0.0  # rad/s, counter-clockwise positive
    phase: float = 0.0  # rad, the body's angle at t = 0

    def __post_init__(self) -> None:
        path = make_trajectory(self.path)
        if isinstance(path, Rotating):
            raise ValueError(
                "trajectory 'rotating' path must be a circle, figure8 or setpoint, not another rotating one"
            )
        object.__setattr__(self, "path", path)
        object.__setattr__(self, "pivot", _point("pivot", self.pivot))
        object.__setattr__(self, "rate", _finite("rate", self.rate))
        object.__setattr__(self, "phase", _finite("phase", self.phase))

    def __call__(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        t = np.asarray(t, dtype=float)
        pos, vel, acc = self.path(t)
        w, pivot = self.rate, np.array(self.pivot)
        u = pos - pivot
        quarter = lambda v: np.stack([-v[..., 1], v[..., 0]], axis=-1)  # noqa: E731  E v, E = [[0, -1], [1, 0]]
        angle = w * t + self.phase
        c, s = np.cos(angle)[..., None], np.sin(angle)[..., None]
        turn = lambda v: c * v + s * quarter(v)  # noqa: E731  R(angle) v
        return (pivot + turn(u), turn(vel + w * quarter(u)), turn(acc + 2 * w * quarter(vel) - w * w * u))


TRAJECTORIES = {"circle": Circle, "figure8": FigureEight, "setpoint": SetPoint, "rotating": Rotating}
Trajectory = Circle | FigureEight | SetPoint | Rotating


def make_trajectory(spec: str | dict | Trajectory) -> Trajectory:
    """A trajectory from a name (``"circle"``, ``"figure8"``, ``"setpoint"``), a table
    ``{"kind": name, **fields}`` (``"rotating"``'s ``path`` is itself a name or a table), or an
    existing trajectory object."""
    if isinstance(spec, (Circle, FigureEight, SetPoint, Rotating)):
        return spec
    if isinstance(spec, str):
        spec = {"kind": spec}
    if not isinstance(spec, dict) or spec.get("kind") not in TRAJECTORIES:
        raise ValueError(f"trajectory must be one of {sorted(TRAJECTORIES)} (or a table with 'kind'), got {spec!r}")
    cls = TRAJECTORIES[spec["kind"]]
    args = {k: v for k, v in spec.items() if k != "kind"}
    allowed = {f.name for f in fields(cls)}
    if set(args) - allowed:
        raise ValueError(f"trajectory {spec['kind']!r} takes {sorted(allowed)}, got {sorted(args)}")
    return cls(**{k: tuple(v) if isinstance(v, list) else v for k, v in args.items()})  # a path table stays a dict
