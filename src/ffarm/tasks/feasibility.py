"""Whether a task is feasible: does the target stay inside the arm's workspace along a run?

The arm's workspace, seen from joint 1 (the shoulder, on the base), is the annulus
``|l1 - l2| <= d <= l1 + l2`` with ``l1 = a1 + b1`` and ``l2 = a2 + b2`` (m). A target outside
it cannot be reached by any joint angles, whatever the controller; near its edges the arm is near
its elbow singularity. The shoulder moves with the base, so whether a target is reachable
depends on the run: it is judged along an episode's true states.

Margin (stated): the shoulder-to-target distance ``d`` must stay within
:data:`OUTER_FRACTION` = 95% of the reach ``l1 + l2`` and at least :data:`INNER_FRACTION` = 5%
of the reach beyond the inner radius ``|l1 - l2|``. :func:`reach_margin` returns, per sample,
the signed distance (m) to the nearer of these two limits, positive inside; a run is feasible
when its worst margin is not negative.

**The spatial arm** (``FreeFloatingArm3D-v0``, :func:`spatial_reach_margin`): the shoulder is the
origin of link 2's frame, where joints 1 and 2 meet on the iiwa (and joint 3's axis passes); the
reach is the length of the chain beyond it, ``sum |pos_k|`` over links 3..n plus ``|tip|``
(:func:`spatial_reach_limits`), the triangle inequality's bound, attained by the straight iiwa
(all its joints at zero); the inner radius that of a chain of free links,
``max(0, 2 max_k l_k - sum_k l_k)`` (0 for the iiwa, which folds back on itself: its true inner
radius is 0 too). The same fractions give the margin, and the shoulder moves with the base, so it
is judged along the run's true states with the episode's true geometry (the drawn parameters of
a spread; a payload changes no length).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ffarm.physics.plant import RobotParams, joint_positions
from ffarm.physics.spatial.params import SpatialRobotParams, quat_to_matrix

OUTER_FRACTION = 0.95  # the target must stay within this fraction of the reach l1 + l2
INNER_FRACTION = 0.05  # ... and this fraction of the reach beyond the inner radius |l1 - l2|


@dataclass(frozen=True)
class ReachLimits:
    """The annulus a target must stay in, around the shoulder (m): ``inner <= d <= outer``."""

    inner: float
    outer: float

    @classmethod
    def of(
        cls, robot: RobotParams, outer_fraction: float = OUTER_FRACTION, inner_fraction: float = INNER_FRACTION
    ) -> ReachLimits:
        """The limits of ``robot``'s arm with the stated margin fractions (each in [0, 1))."""
        for name, value in (("outer_fraction", outer_fraction), ("inner_fraction", inner_fraction)):
            if not (isinstance(value, (int, float)) and 0.0 <= value <= 1.0):
                raise ValueError(f"{name} must be a number in [0, 1], got {value!r}")
        l1, l2 = robot.a1 + robot.b1, robot.a2 + robot.b2
        return cls(inner=abs(l1 - l2) + inner_fraction * (l1 + l2), outer=outer_fraction * (l1 + l2))


@dataclass(frozen=True)
class Feasibility:
    """One run's reach check. ``time`` (s), ``distance`` (shoulder to target, m) and ``margin``
    (m, positive inside the limits) per sample, ``(N + 1,)``; ``limits``: the annulus used."""

    time: np.ndarray
    distance: np.ndarray
    margin: np.ndarray
    limits: ReachLimits

    @property
    def worst(self) -> float:
        """The smallest margin (m); negative if the target leaves the limits."""
        return float(np.min(self.margin))

    @property
    def worst_time(self) -> float:
        """When the smallest margin occurs (s)."""
        return float(self.time[int(np.argmin(self.margin))])

    @property
    def feasible(self) -> bool:
        return self.worst >= 0.0

    @property
    def outside_time(self) -> float:
        """Total time the target is outside the limits (s, sample count times the sample spacing)."""
        dt = float(self.time[1] - self.time[0]) if len(self.time) > 1 else 0.0
        return float(np.count_nonzero(self.margin < 0.0)) * dt

    @property
    def outside_span(self) -> tuple[float, float] | None:
        """First and last time the target is outside the limits (s), or ``None``."""
        outside = np.flatnonzero(self.margin < 0.0)
        return None if outside.size == 0 else (float(self.time[outside[0]]), float(self.time[outside[-1]]))

    def summary(self) -> str:
        """One line: the worst margin, when, the distance there and the limits."""
        k = int(np.argmin(self.margin))
        text = (
            f"worst margin {self.worst:+.3f} m at t = {self.worst_time:.2f} s (shoulder-to-target "
            f"{self.distance[k]:.3f} m; limits {self.limits.inner:.3f}-{self.limits.outer:.3f} m)"
        )
        span = self.outside_span
        if span is not None:
            text += f"; outside for {self.outside_time:.2f} s between {span[0]:.2f} and {span[1]:.2f} s"
        return text


def reach_margin(
    robot: RobotParams, g: np.ndarray, target: np.ndarray, time: np.ndarray, limits: ReachLimits | None = None
) -> Feasibility:
    """The reach check along a run: ``g`` the true generalized positions ``(x0, y0, th0, q1, q2)``
    per sample ``(N + 1, 5)`` (m, rad), ``target`` the desired end-effector positions ``(N + 1, 2)``
    (m), ``time`` the sample times ``(N + 1,)`` (s), ``robot`` the run's true geometry;
    ``limits`` default to :meth:`ReachLimits.of` ``robot``."""
    g, target, time = np.asarray(g, dtype=float), np.asarray(target, dtype=float), np.asarray(time, dtype=float)
    n = len(time)
    if time.shape != (n,) or n == 0:
        raise ValueError(f"time must be a non-empty 1-D array of sample times (s), got shape {time.shape}")
    if g.shape != (n, 5):
        raise ValueError(f"g must have shape ({n}, 5) (x0, y0, th0, q1, q2 per sample), got {g.shape}")
    if target.shape != (n, 2):
        raise ValueError(f"target must have shape ({n}, 2) (x_d per sample, m), got {target.shape}")
    if not (np.all(np.isfinite(g)) and np.all(np.isfinite(target))):
        raise ValueError("g and target must be finite (a run that diverged has no reach check)")
    limits = ReachLimits.of(robot) if limits is None else limits
    shoulder = joint_positions(robot, g)[:, 0, :]
    distance = np.linalg.norm(target - shoulder, axis=1)
    margin = np.minimum(limits.outer - distance, distance - limits.inner)
    return Feasibility(time=time, distance=distance, margin=margin, limits=limits)


def spatial_reach_limits(
    robot: SpatialRobotParams, outer_fraction: float = OUTER_FRACTION, inner_fraction: float = INNER_FRACTION
) -> ReachLimits:
    """The shell a spatial arm's target must stay in around its shoulder, with the stated fractions (module docstring)."""
    if robot.n_joints < 2:
        raise ValueError(f"the spatial reach needs at least 2 joints (a shoulder), got {robot.n_joints}")
    segments = [float(np.linalg.norm(link.pos)) for link in robot.links[2:]] + [float(np.linalg.norm(robot.tip))]
    reach = sum(segments)
    inner = max(0.0, 2 * max(segments) - reach)
    return ReachLimits(inner=inner + inner_fraction * reach, outer=outer_fraction * reach)


def shoulder_positions(robot: SpatialRobotParams, qpos: np.ndarray) -> np.ndarray:
    """The shoulder (link 2's frame origin, m, inertial frame) per row of ``qpos`` ``(N, 7 + n)``:
    ``r0 + R0 (p1 + R1 Rz(q1) p2)``, ``R0`` the base attitude, ``(p_k, R_k)`` link k's frame in its parent's."""
    qpos = np.asarray(qpos, dtype=float)
    first, second = robot.links[0], robot.links[1]
    q1 = qpos[:, 7]
    c, s = np.cos(q1), np.sin(q1)
    x, y, z = second.pos
    turned = np.stack([c * x - s * y, s * x + c * y, np.full_like(q1, z)], axis=-1)  # Rz(q1) p2
    local = np.asarray(first.pos) + turned @ quat_to_matrix(first.quat).T
    base = np.array([quat_to_matrix(quat) for quat in qpos[:, 3:7]])
    return qpos[:, :3] + (base @ local[..., None])[..., 0]


def spatial_reach_margin(
    robot: SpatialRobotParams, qpos: np.ndarray, target: np.ndarray, time: np.ndarray, limits: ReachLimits | None = None
) -> Feasibility:
    """The spatial reach check along a run: ``qpos`` the true positions ``(N + 1, 7 + n)`` per sample,
    ``target`` the desired end-effector positions ``(N + 1, 3)`` (m), ``time`` ``(N + 1,)`` (s),
    ``robot`` the run's true geometry; ``limits`` default to :func:`spatial_reach_limits` ``robot``."""
    qpos, target, time = np.asarray(qpos, dtype=float), np.asarray(target, dtype=float), np.asarray(time, dtype=float)
    n = len(time)
    if time.shape != (n,) or n == 0:
        raise ValueError(f"time must be a non-empty 1-D array of sample times (s), got shape {time.shape}")
    if qpos.shape != (n, 7 + robot.n_joints):
        raise ValueError(
            f"qpos must have shape ({n}, {7 + robot.n_joints}) (base pose, joint angles), got {qpos.shape}"
        )
    if target.shape != (n, 3):
        raise ValueError(f"target must have shape ({n}, 3) (x_d per sample, m), got {target.shape}")
    if not (np.all(np.isfinite(qpos)) and np.all(np.isfinite(target))):
        raise ValueError("qpos and target must be finite (a run that diverged has no reach check)")
    limits = spatial_reach_limits(robot) if limits is None else limits
    distance = np.linalg.norm(target - shoulder_positions(robot, qpos), axis=1)
    margin = np.minimum(limits.outer - distance, distance - limits.inner)
    return Feasibility(time=time, distance=distance, margin=margin, limits=limits)
