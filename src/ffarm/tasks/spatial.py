"""The spatial task: a 3-D circle for the end-effector and the registered episode's horizon (``FreeFloatingArm3D-v0``
is registered by :func:`ffarm.environments.registration.register_spatial`).

The circle's default lies in front of the arm's start pose, within the reach of the 7-joint and
the 6-joint arm (tests/test_spatial_env.py solves the inverse kinematics on it).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

SPATIAL_DURATION, SPATIAL_DT = 20.0, 0.01  # s: the registered episode, 2000 control periods


def _triple(name: str, value: object) -> tuple[float, float, float]:
    array = np.asarray(value, dtype=float) if isinstance(value, (tuple, list, np.ndarray)) else None
    if array is None or array.shape != (3,) or not np.all(np.isfinite(array)):
        raise ValueError(f"Circle3D.{name} must be 3 finite numbers (m), got {value!r}")
    return (float(array[0]), float(array[1]), float(array[2]))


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
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
                raise ValueError(f"Circle3D.{name} must be a finite number, got {value!r}")
            object.__setattr__(self, name, float(value))
        e1, e2 = np.asarray(_triple("axis1", self.axis1)), np.asarray(_triple("axis2", self.axis2))
        if np.linalg.norm(e1) < 1e-9 or np.linalg.norm(np.cross(e1, e2)) < 1e-9 * np.linalg.norm(e2):
            raise ValueError(f"Circle3D.axis1 and axis2 must be independent, got {self.axis1!r}, {self.axis2!r}")
        e1 = e1 / np.linalg.norm(e1)
        e2 = e2 - (e2 @ e1) * e1
        object.__setattr__(self, "axis1", tuple(float(v) for v in e1))
        object.__setattr__(self, "axis2", tuple(float(v) for v in e2 / np.linalg.norm(e2)))

    def __call__(self, t: float | np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(pos, vel, acc)`` at ``t`` (s), each ``(..., 3)``."""
        angle = self.omega * np.asarray(t, dtype=float)[..., None]
        e1, e2, r, w = np.asarray(self.axis1), np.asarray(self.axis2), self.radius, self.omega
        c, s = np.cos(angle), np.sin(angle)
        pos = np.asarray(self.center) + r * (c * e1 + s * e2)
        vel = r * w * (-s * e1 + c * e2)
        return pos, vel, -w * w * (pos - np.asarray(self.center))
