"""The MJCF (MuJoCo's XML) of a spatial robot: a free-floating base, a chain of hinges, no gravity, no contact.

The inertial properties are given explicitly (``inertiafromgeom="false"``), so the geoms only draw
the robot: a box for the base, a capsule from each joint to the next, a sphere at the tip.
MuJoCo's own actuators and integrator are not used: the plant applies the motor torques as
generalized forces and integrates (:mod:`ffarm.physics.spatial.plant`).
"""

from __future__ import annotations

import numpy as np

from ffarm.physics.spatial.params import SpatialRobotParams


def _num(values: tuple[float, ...] | np.ndarray) -> str:
    return " ".join(repr(float(v)) for v in values)


def mjcf(robot: SpatialRobotParams, armature: float = 0.0) -> str:
    """The robot as an MJCF document: body ``base`` (free joint ``base``), bodies ``link1..n``
    (hinges ``joint1..n`` about each link's z axis, each with the motor's reflected inertia
    ``armature`` (kg m^2)) and site ``tip`` on the last link."""
    half = robot.base_size / 2
    ixx, iyy, izz = robot.base_inertia
    lines = [
        '<mujoco model="ffarm_spatial">',
        '  <compiler angle="radian" inertiafromgeom="false"/>',
        '  <option gravity="0 0 0"><flag contact="disable" gravity="disable"/></option>',
        '  <visual><global offwidth="640" offheight="480"/></visual>',
        f'  <default><geom contype="0" conaffinity="0"/><joint damping="0" armature="{armature!r}"/></default>',
        "  <worldbody>",
        '    <light pos="0 -3 4" dir="0 0.6 -0.8" directional="true"/>',
        '    <body name="base">',
        '      <freejoint name="base"/>',
        f'      <inertial pos="0 0 0" mass="{robot.base_mass!r}" fullinertia="{_num((ixx, iyy, izz, 0, 0, 0))}"/>',
        f'      <geom type="box" size="{half!r} {half!r} {half!r}" rgba="0.75 0.75 0.8 1"/>',
    ]
    links = robot.links
    for k, link in enumerate(links):
        indent = "  " * (k + 3)
        lines.append(f'{indent}<body name="link{k + 1}" pos="{_num(link.pos)}" quat="{_num(link.quat)}">')
        lines.append(f'{indent}  <joint name="joint{k + 1}" type="hinge" axis="0 0 1"/>')
        lines.append(
            f'{indent}  <inertial pos="{_num(link.com)}" mass="{link.mass!r}" fullinertia="{_num(link.inertia)}"/>'
        )
        end = links[k + 1].pos if k + 1 < len(links) else robot.tip
        if np.linalg.norm(end) > 1e-6:
            lines.append(
                f'{indent}  <geom type="capsule" size="0.05" fromto="0 0 0 {_num(end)}" rgba="1 0.42 0.04 1"/>'
            )
    tip_indent = "  " * (len(links) + 3)
    lines.append(f'{tip_indent}<site name="tip" pos="{_num(robot.tip)}" size="0.03" rgba="0.1 0.6 0.1 1"/>')
    for k in reversed(range(len(links))):
        lines.append("  " * (k + 3) + "</body>")
    lines += ["    </body>", "  </worldbody>", "</mujoco>"]
    return "\n".join(lines)
