"""The same robot in Pinocchio (a free-flyer root, revolute-z joints), built from the parameters, not from the MJCF.

It is the independent reference that tests/test_spatial_plant.py checks the MuJoCo plant against.
Pinocchio's free-flyer conventions differ from MuJoCo's: its quaternion is ``(x, y, z, w)`` and
its base linear velocity is expressed in the base frame; :func:`to_pinocchio` converts a state's
``(qpos, qvel)`` and :func:`velocity_map` gives ``T`` with ``qvel = T v`` (so ``M_pin = T^T M T``).
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from ffarm.physics.spatial.params import SpatialRobotParams, inertia_matrix, quat_to_matrix


def build_model(robot: SpatialRobotParams, armature: float = 0.0) -> pin.Model:
    """The robot as a ``pin.Model`` with an operational frame ``"tip"`` at the end-effector and
    ``armature`` (kg m^2, the motors' reflected inertia) on every joint."""
    model = pin.Model()
    model.gravity = pin.Motion.Zero()
    parent = model.addJoint(0, pin.JointModelFreeFlyer(), pin.SE3.Identity(), "base")
    base_inertia = np.diag(robot.base_inertia)
    model.appendBodyToJoint(parent, pin.Inertia(robot.base_mass, np.zeros(3), base_inertia), pin.SE3.Identity())
    for k, link in enumerate(robot.links):
        placement = pin.SE3(quat_to_matrix(link.quat), np.asarray(link.pos))
        parent = model.addJoint(parent, pin.JointModelRZ(), placement, f"joint{k + 1}")
        inertia = pin.Inertia(link.mass, np.asarray(link.com), inertia_matrix(link.inertia))
        model.appendBodyToJoint(parent, inertia, pin.SE3.Identity())
    model.addFrame(pin.Frame("tip", parent, pin.SE3(np.eye(3), np.asarray(robot.tip)), pin.FrameType.OP_FRAME))
    model.armature = np.concatenate((np.zeros(6), np.full(robot.n_joints, armature)))
    return model


def to_pinocchio(qpos: np.ndarray, qvel: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Pinocchio's ``(q, v)`` of MuJoCo's ``(qpos, qvel)``."""
    w, x, y, z = qpos[3:7]
    q = np.concatenate((qpos[:3], [x, y, z, w], qpos[7:]))
    v = np.array(qvel, dtype=float)
    v[:3] = quat_to_matrix(qpos[3:7]).T @ qvel[:3]
    return q, v


def velocity_map(qpos: np.ndarray, nv: int) -> np.ndarray:
    """``T`` with MuJoCo's ``qvel = T v`` of Pinocchio's ``v``: the base rotation on the linear block."""
    T = np.eye(nv)
    T[:3, :3] = quat_to_matrix(qpos[3:7])
    return T
