"""An independent formulation of the plant for the tests: the Lagrangian of docs/model.md's bodies, by sympy.

Shares no code with :mod:`ffarm.physics` or :mod:`ffarm.control`; ``tests/test_plant.py`` checks
the numpy plant against it, ``tests/test_control_law.py`` the controller's nominal model.
"""

from __future__ import annotations

import functools
from collections.abc import Callable

import numpy as np
import sympy as sp

from ffarm.physics.plant import RobotParams


@functools.cache  # the same few robots throughout (and across scripts/mutate.py's in-process runs)
def lagrangian_model(r: RobotParams, payload: tuple[float, float, float] | None = None) -> Callable:
    """``(g, dg) -> (M (5, 5), c (5), J (2, 5))`` from ``T = 1/2 sum m |dc|^2 + I dphi^2`` by sympy.

    ``payload = (mass, offset, inertia)`` adds a fourth body held by link 2: its centre ``offset``
    beyond the end-effector along link 2, turning with it (tests/test_payload.py).
    """
    g = sp.symbols("x0 y0 th0 q1 q2")
    dg = sp.symbols("dx0 dy0 dth0 dq1 dq2")
    x0, y0, th0, q1, q2 = g
    gv, dgv = sp.Matrix(g), sp.Matrix(dg)

    def e(angle):
        return sp.Matrix([sp.cos(angle), sp.sin(angle)])

    base = sp.Matrix([x0, y0])
    phi1 = th0 + sp.pi / 2 + q1
    phi2 = phi1 + q2
    joint1 = base + r.b0 * e(th0 + sp.pi / 2)
    link1 = joint1 + r.a1 * e(phi1)
    joint2 = joint1 + (r.a1 + r.b1) * e(phi1)
    link2 = joint2 + r.a2 * e(phi2)
    tip = joint2 + (r.a2 + r.b2) * e(phi2)
    kinetic = sp.S.Zero
    bodies = [(r.m0, r.I0, base, th0), (r.m1, r.I1, link1, phi1), (r.m2, r.I2, link2, phi2)]
    if payload is not None:
        bodies.append((payload[0], payload[2], tip + payload[1] * e(phi2), phi2))
    for mass, inertia, centre, angle in bodies:
        v = centre.jacobian(gv) * dgv
        w = sp.Matrix([angle]).jacobian(gv) * dgv
        kinetic += sp.Rational(1, 2) * (mass * (v.T * v)[0] + inertia * w[0] ** 2)
    M = sp.hessian(kinetic, dg)
    momenta = sp.Matrix([sp.diff(kinetic, d) for d in dg])
    # Lagrange: d/dt dT/d(dg) - dT/dg = M ddg + c, so c = (d p / d g) dg - dT/dg.
    c = momenta.jacobian(gv) * dgv - sp.Matrix([sp.diff(kinetic, gi) for gi in g])
    f = sp.lambdify([g, dg], [M, c, tip.jacobian(gv)], "numpy", cse=True)

    def model(gi: np.ndarray, dgi: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        m_, c_, j_ = f(gi, dgi)
        return np.array(m_, dtype=float), np.array(c_, dtype=float).ravel(), np.array(j_, dtype=float)

    return model
