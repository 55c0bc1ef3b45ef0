"""The plant: a planar free-floating robot (base + 2-link arm) driven by two DC motors.

Conventions are those of docs/model.md (the project's contract with the paper):

* generalized coordinates ``g = (x0, y0, th0, q1, q2)``: base centre of mass (m), base
  attitude (rad), joint angles (rad); velocities ``dg``; motor currents ``i`` (A);
  full state ``s = (g, dg, i)``, 12 numbers;
* joint 1 sits on the base's +y face, ``p1 = r0 + b0 e(th0 + pi/2)``; absolute link angles
  ``phi1 = th0 + pi/2 + q1`` and ``phi2 = phi1 + q2``;
* no gravity and no external force: ``M(g) ddg + c(g, dg) = (0, 0, 0, tau1, tau2)`` (1),
  ``tau = k_tau i`` and ``L di/dt + R i + k_e dq = u`` (3);
* the motors' drive (:class:`Drive`) applies the commanded ``u`` unchanged by default; a
  current-limiting drive lowers it so that ``|i|`` stays within a limit (:func:`drive_voltage`).

Every function is pure and takes arrays with any leading batch shape: ``g`` is ``(..., 5)``,
a state ``(..., 12)``, a voltage ``(..., 2)``. The same code serves one environment and a
batch of thousands.

How the closed form is built: every point of the robot is the base centre plus a weighted
sum of three unit vectors ``e(psi_k)`` with the *segment angles* ``psi = (th0 + pi/2, phi1,
phi2)``. In coordinates ``(r0, psi)`` the kinetic energy has constant coefficients times
``cos(psi_k - psi_l)``, which gives the mass matrix and the Coriolis vector directly; the map
``psi = offset + S (th0, q1, q2)`` is linear, so ``M = T^T M_psi T`` and ``c = T^T c_psi``.
The tests check all of it against an independent symbolic Lagrangian.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

N_COORDS = 5  # x0, y0, th0, q1, q2
N_JOINTS = 2
N_STATE = 2 * N_COORDS + N_JOINTS  # g, dg, i

# dpsi = S dth, with th = (th0, q1, q2): every segment turns with the base and the joints before it.
_S = np.tril(np.ones((3, 3)))


def _check_positive(obj: object) -> None:
    for field in dataclasses.fields(obj):  # type: ignore[arg-type]
        value = getattr(obj, field.name)
        if isinstance(value, bool) or not isinstance(value, (int, float, np.floating, np.integer)):
            raise TypeError(f"{type(obj).__name__}.{field.name} must be a number, got {value!r}")
        if not (math.isfinite(value) and value > 0):
            raise ValueError(f"{type(obj).__name__}.{field.name} must be a positive finite number, got {value!r}")
        object.__setattr__(obj, field.name, float(value))


@dataclass(frozen=True)
class RobotParams:
    """Geometry and inertia of the three bodies (Table I of the paper).

    ``b0`` (m): base centre of mass to joint 1. ``a_i`` / ``b_i`` (m): joint i to link i's
    centre of mass / link i's centre of mass to its distal end (joint 2 or the end-effector).
    ``m_i`` (kg) masses, ``I_i`` (kg m^2) moments of inertia about each body's centre of mass.
    """

    b0: float
    a1: float
    b1: float
    a2: float
    b2: float
    m0: float
    m1: float
    m2: float
    I0: float
    I1: float
    I2: float

    def __post_init__(self) -> None:
        _check_positive(self)


@dataclass(frozen=True)
class MotorParams:
    """Armature-controlled DC motor, the same on both joints (3).

    ``k_tau`` (N m/A) torque constant, ``L`` (H) inductance, ``R`` (ohm) resistance,
    ``k_e`` (V s/rad) back-EMF constant.
    """

    k_tau: float
    L: float
    R: float
    k_e: float

    def __post_init__(self) -> None:
        _check_positive(self)


@dataclass(frozen=True)
class PlantParams:
    """Everything that defines a plant: the multibody robot and its two motors."""

    robot: RobotParams
    motor: MotorParams

    def __post_init__(self) -> None:
        if not isinstance(self.robot, RobotParams):
            raise TypeError(f"PlantParams.robot must be a RobotParams, got {type(self.robot).__name__}")
        if not isinstance(self.motor, MotorParams):
            raise TypeError(f"PlantParams.motor must be a MotorParams, got {type(self.motor).__name__}")

    def as_dict(self) -> dict[str, dict[str, float]]:
        return {"robot": dataclasses.asdict(self.robot), "motor": dataclasses.asdict(self.motor)}

    @classmethod
    def from_dict(cls, data: dict) -> PlantParams:
        """Build from ``{"robot": {...}, "motor": {...}}``; unknown or missing fields raise."""
        if not isinstance(data, dict) or set(data) - {"robot", "motor"}:
            raise ValueError(f"plant parameters take the sections 'robot' and 'motor', got {data!r}")
        return cls(RobotParams(**data["robot"]), MotorParams(**data["motor"]))

    def replace(self, **fields: float) -> PlantParams:
        """A copy with some fields changed, e.g. ``params.replace(m0=50.0, R=4.0)``."""
        robot_names = {f.name for f in dataclasses.fields(RobotParams)}
        motor_names = {f.name for f in dataclasses.fields(MotorParams)}
        unknown = set(fields) - robot_names - motor_names
        if unknown:
            raise ValueError(
                f"unknown plant parameter(s) {sorted(unknown)}; allowed: "
                f"{sorted(robot_names)} and {sorted(motor_names)}"
            )
        robot = dataclasses.replace(self.robot, **{k: v for k, v in fields.items() if k in robot_names})
        motor = dataclasses.replace(self.motor, **{k: v for k, v in fields.items() if k in motor_names})
        return PlantParams(robot, motor)

    def perturbed(self, spread: float, rng: np.random.Generator) -> PlantParams:
        """Every parameter multiplied by an independent factor drawn from U(1 - spread, 1 + spread)."""
        if not (0.0 <= spread < 1.0):
            raise ValueError(f"spread must be in [0, 1), got {spread!r}")
        flat = {**dataclasses.asdict(self.robot), **dataclasses.asdict(self.motor)}
        factors = rng.uniform(1.0 - spread, 1.0 + spread, size=len(flat))
        return self.replace(**{k: v * f for (k, v), f in zip(flat.items(), factors)})


# Table I and the motors of Section 5: the plant that is simulated.
TRUE_PARAMS = PlantParams(
    RobotParams(b0=0.5, a1=0.5, b1=0.5, a2=0.5, b2=0.5, m0=40.0, m1=4.0, m2=3.0, I0=6.667, I1=0.333, I2=0.250),
    MotorParams(k_tau=2.0, L=0.2, R=5.0, k_e=2.0),
)
# The "measured" parameters of Section 5: all a controller may know.
NOMINAL_PARAMS = PlantParams(
    RobotParams(b0=0.55, a1=0.45, b1=0.45, a2=0.45, b2=0.55, m0=30.0, m1=3.0, m2=3.0, I0=5.0, I1=0.5, I2=0.5),
    MotorParams(k_tau=3.0, L=0.3, R=7.0, k_e=3.0),
)
PRESETS = {"true": TRUE_PARAMS, "nominal": NOMINAL_PARAMS}


# ----------------------------------------------------------------------------------------------
# Kinematics


def _segments(p: RobotParams) -> np.ndarray:
    """Lever arms ``L[i, k]``: point i = r0 + sum_k L[i, k] e(psi_k); rows base, link 1, link 2, end-effector."""
    return np.array([[0.0, 0.0, 0.0], [p.b0, p.a1, 0.0], [p.b0, p.a1 + p.b1, p.a2], [p.b0, p.a1 + p.b1, p.a2 + p.b2]])


def _masses(p: RobotParams) -> np.ndarray:
    return np.array([p.m0, p.m1, p.m2])


def _inertias(p: RobotParams) -> np.ndarray:
    return np.array([p.I0, p.I1, p.I2])


def segment_angles(g: np.ndarray) -> np.ndarray:
    """``psi = (th0 + pi/2, phi1, phi2)`` (rad), shape ``(..., 3)``; the rate of psi_k is body k's rate."""
    g = np.asarray(g, dtype=float)
    return np.pi / 2 * np.array([1.0, 1.0, 1.0]) + g[..., 2:5] @ _S.T


def _unit(psi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``e(psi)`` and ``e'(psi) = de/dpsi``, each ``(..., 3, 2)``."""
    c, s = np.cos(psi), np.sin(psi)
    return np.stack([c, s], axis=-1), np.stack([-s, c], axis=-1)


def _points(levers: np.ndarray, g: np.ndarray) -> np.ndarray:
    e, _ = _unit(segment_angles(g))
    return np.asarray(g)[..., None, 0:2] + levers @ e  # (..., n, 2)


def _point_velocities(levers: np.ndarray, g: np.ndarray, dg: np.ndarray) -> np.ndarray:
    _, de = _unit(segment_angles(g))
    dpsi = np.asarray(dg, dtype=float)[..., 2:5] @ _S.T
    return np.asarray(dg)[..., None, 0:2] + levers @ (de * dpsi[..., :, None])


def body_positions(p: RobotParams, g: np.ndarray) -> np.ndarray:
    """Centres of mass of base, link 1, link 2 (m), shape ``(..., 3, 2)``."""
    return _points(_segments(p)[:3], g)


def body_velocities(p: RobotParams, g: np.ndarray, dg: np.ndarray) -> np.ndarray:
    """Velocities of the three centres of mass (m/s), shape ``(..., 3, 2)``."""
    return _point_velocities(_segments(p)[:3], g, dg)


def joint_positions(p: RobotParams, g: np.ndarray) -> np.ndarray:
    """Joint 1, joint 2 and the end-effector (m), shape ``(..., 3, 2)`` (for drawing)."""
    levers = np.array([[p.b0, 0.0, 0.0], [p.b0, p.a1 + p.b1, 0.0], [p.b0, p.a1 + p.b1, p.a2 + p.b2]])
    return _points(levers, g)


def ee_lever(p: RobotParams) -> np.ndarray:
    """The end-effector's lever arms ``(b0, a1 + b1, a2 + b2)`` (m): ``x = r0 + sum_k L_k e(psi_k)``."""
    return _segments(p)[3]


def ee_position(p: RobotParams, g: np.ndarray) -> np.ndarray:
    """End-effector position ``x`` (m), shape ``(..., 2)``."""
    return _points(_segments(p)[3:], g)[..., 0, :]


def ee_velocity(p: RobotParams, g: np.ndarray, dg: np.ndarray) -> np.ndarray:
    """End-effector velocity ``dx`` (m/s), shape ``(..., 2)``."""
    return _point_velocities(_segments(p)[3:], g, dg)[..., 0, :]


def ee_jacobian(p: RobotParams, g: np.ndarray) -> np.ndarray:
    """``dx = J dg``, shape ``(..., 2, 5)``; ``J[..., :3]`` is ``J_b``, ``J[..., 3:]`` is ``J_m``."""
    _, de = _unit(segment_angles(g))
    lever = _segments(p)[3]
    j_psi = np.swapaxes(de * lever[:, None], -1, -2)  # (..., 2, 3): d x / d psi
    eye = np.broadcast_to(np.eye(2), j_psi.shape[:-1] + (2,))
    return np.concatenate([eye, j_psi @ _S], axis=-1)


# ----------------------------------------------------------------------------------------------
# Dynamics


def _psi_constants(p: RobotParams) -> tuple[np.ndarray, np.ndarray]:
    """``D_k = sum_i m_i L_ik`` and ``C_kl = sum_i m_i L_ik L_il`` over the three bodies."""
    levers, m = _segments(p)[:3], _masses(p)
    return m @ levers, levers.T @ (m[:, None] * levers)


def mass_matrix(p: RobotParams, g: np.ndarray) -> np.ndarray:
    """``M(g)`` of (1) in coordinates ``g``, shape ``(..., 5, 5)``, symmetric positive definite."""
    psi = segment_angles(g)
    e, de = _unit(psi)
    D, C = _psi_constants(p)
    cos_diff = e @ np.swapaxes(e, -1, -2)  # cos(psi_k - psi_l)
    m_psi = C * cos_diff + np.diag(_inertias(p))
    m_r_psi = np.swapaxes(de * D[:, None], -1, -2)  # (..., 2, 3)
    m_tot = _masses(p).sum()
    top = np.concatenate([np.broadcast_to(m_tot * np.eye(2), m_r_psi.shape[:-1] + (2,)), m_r_psi @ _S], axis=-1)
    bottom = np.concatenate([np.swapaxes(m_r_psi @ _S, -1, -2), _S.T @ m_psi @ _S], axis=-1)
    return np.concatenate([top, bottom], axis=-2)


def coriolis(p: RobotParams, g: np.ndarray, dg: np.ndarray) -> np.ndarray:
    """Centripetal and Coriolis vector ``c(g, dg)`` of (1), shape ``(..., 5)``."""
    psi = segment_angles(g)
    e, _ = _unit(psi)
    D, C = _psi_constants(p)
    dpsi2 = (np.asarray(dg, dtype=float)[..., 2:5] @ _S.T) ** 2
    c_r = -np.einsum("...k,...kj->...j", D * dpsi2, e)
    # sin(psi_k - psi_l) = s_k c_l - c_k s_l
    sin_diff = e[..., :, None, 1] * e[..., None, :, 0] - e[..., :, None, 0] * e[..., None, :, 1]
    c_psi = np.einsum("...kl,...l->...k", C * sin_diff, dpsi2)
    return np.concatenate([c_r, c_psi @ _S], axis=-1)


def generalized(p: RobotParams, g: np.ndarray, dg: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The arm's reduced model ``H* ddq + V* = tau`` and ``J*`` (the paper's ``B``, ``V``, ``J``).

    ``H* = H_mm - H_bm^T H_bb^-1 H_bm`` (2x2), ``J* = J_m - J_b H_bb^-1 H_bm`` (2x2, Umetani and
    Yoshida's generalized Jacobian, exact when the total momentum is zero) and
    ``V* = c_m - H_bm^T H_bb^-1 c_b`` (2), all evaluated at ``(g, dg)``.
    """
    M = mass_matrix(p, g)
    c = coriolis(p, g, dg)
    J = ee_jacobian(p, g)
    h_bb, h_bm, h_mm = M[..., :3, :3], M[..., :3, 3:], M[..., 3:, 3:]
    rhs = np.linalg.solve(h_bb, np.concatenate([h_bm, c[..., :3, None]], axis=-1))
    hinv_hbm, hinv_cb = rhs[..., :2], rhs[..., 2]
    h_star = h_mm - np.swapaxes(h_bm, -1, -2) @ hinv_hbm
    j_star = J[..., 3:] - J[..., :3] @ hinv_hbm
    v_star = c[..., 3:] - np.einsum("...ji,...j->...i", h_bm, hinv_cb)
    return h_star, j_star, v_star


def zero_momentum_velocity(p: RobotParams, g: np.ndarray, dq: np.ndarray) -> np.ndarray:
    """The full ``dg`` whose base velocity makes the total momentum zero: ``dg_b = -H_bb^-1 H_bm dq``."""
    M = mass_matrix(p, g)
    dq = np.asarray(dq, dtype=float)
    dg_b = -np.linalg.solve(M[..., :3, :3], (M[..., :3, 3:] @ dq[..., None]))[..., 0]
    return np.concatenate([dg_b, dq], axis=-1)


def momentum(p: RobotParams, g: np.ndarray, dg: np.ndarray) -> np.ndarray:
    """Linear momentum (kg m/s, 2) and angular momentum about the inertial origin (kg m^2/s), ``(..., 3)``.

    Computed body by body from positions and velocities, independently of ``M``.
    """
    m, inertia = _masses(p), _inertias(p)
    r, v = body_positions(p, g), body_velocities(p, g, dg)
    dpsi = np.asarray(dg, dtype=float)[..., 2:5] @ _S.T
    linear = np.einsum("i,...ij->...j", m, v)
    angular = np.einsum("i,...i->...", m, r[..., 0] * v[..., 1] - r[..., 1] * v[..., 0]) + dpsi @ inertia
    return np.concatenate([linear, angular[..., None]], axis=-1)


def center_of_mass(p: RobotParams, g: np.ndarray) -> np.ndarray:
    """The system's centre of mass (m), ``(..., 2)``; it never moves."""
    m = _masses(p)
    return np.einsum("i,...ij->...j", m, body_positions(p, g)) / m.sum()


def kinetic_energy(p: RobotParams, g: np.ndarray, dg: np.ndarray) -> np.ndarray:
    """``T = 1/2 sum_i (m_i |dc_i|^2 + I_i dphi_i^2)`` (J), body by body, independently of ``M``."""
    v = body_velocities(p, g, dg)
    dpsi = np.asarray(dg, dtype=float)[..., 2:5] @ _S.T
    return 0.5 * (np.einsum("i,...ij,...ij->...", _masses(p), v, v) + dpsi**2 @ _inertias(p))


# ----------------------------------------------------------------------------------------------
# Motors and the full state


def torque(m: MotorParams, current: np.ndarray) -> np.ndarray:
    """Joint torques ``tau = k_tau i`` (N m) (3)."""
    return m.k_tau * np.asarray(current, dtype=float)


def current_rate(m: MotorParams, current: np.ndarray, dq: np.ndarray, voltage: np.ndarray) -> np.ndarray:
    """``di/dt = (u - R i - k_e dq) / L`` (A/s) (3)."""
    return (np.asarray(voltage, dtype=float) - m.R * current - m.k_e * dq) / m.L


@dataclass(frozen=True)
class Drive:
    """The motor drive between the commanded armature voltage and the armature (both joints alike).

    ``current_limit`` (A): the drive keeps ``|i| <= current_limit`` (:func:`drive_voltage`);
    ``supply`` (V): the most its output stage can apply. The default, infinite both, is the
    ideal drive of the paper: the commanded voltage reaches the armature unchanged.
    """

    current_limit: float = math.inf
    supply: float = math.inf

    def __post_init__(self) -> None:
        for name in ("current_limit", "supply"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float, np.floating, np.integer)) or not value > 0:
                raise ValueError(f"Drive.{name} must be a positive number (A, V) or inf, got {value!r}")
            object.__setattr__(self, name, float(value))

    @property
    def ideal(self) -> bool:
        """Whether the drive applies every command unchanged (no limit)."""
        return math.isinf(self.current_limit) and math.isinf(self.supply)


IDEAL_DRIVE = Drive()
# A real motor class for Table I's motors: maxon RE 30 (30 mm, graphite brushes, 60 W), 48 V
# winding, maxon catalogue data sheet: nominal voltage 48 V, nominal (max. continuous) current
# 1.74 A, terminal resistance 2.45 ohm, inductance 0.513 mH, torque constant 53.8 mNm/A, speed
# constant 178 rpm/V. Through a gearhead of about 37:1 its torque and back-EMF constants are
# Table I's k_tau = k_e = 2 (N m/A, V s/rad); its resistance is half Table I's 5 ohm and its
# inductance 1/400 of 0.2 H. The drive of a current_limit of 1.74 A at max_voltage = 48 V.
MAXON_RE30_48V = Drive(current_limit=1.74, supply=48.0)


def drive_voltage(m: MotorParams, drive: Drive, voltage: np.ndarray, dq: np.ndarray) -> np.ndarray:
    """The armature voltage (V) that a current-limiting ``drive`` applies for the commanded ``voltage``.

    The drive limits the voltage across the armature's resistance and inductance, ``u - k_e dq``,
    to ``+-R current_limit``: then (3) gives ``L di/dt <= R (current_limit - i)`` and
    ``L di/dt >= -R (current_limit + i)``, so the current approaches the limit at most as fast
    as the armature's own time constant ``L / R`` allows and never crosses it, whatever the
    command (an idealized current loop: it needs the back-EMF, i.e. the motor's speed). The
    output stage then clips to ``+-supply``; only a back-EMF beyond ``supply + R current_limit``
    (the motor driven well above its no-load speed) can push the current past the limit.
    Continuous in the state, so RK4 keeps its accuracy. With the ideal drive, ``voltage`` as is.
    """
    if drive.ideal:
        return np.asarray(voltage, dtype=float)
    window = m.R * drive.current_limit
    emf = m.k_e * np.asarray(dq, dtype=float)
    return np.clip(np.clip(voltage, emf - window, emf + window), -drive.supply, drive.supply)


def accelerations(p: PlantParams, g: np.ndarray, dg: np.ndarray, current: np.ndarray) -> np.ndarray:
    """``ddg = M^-1 (Q - c)`` with ``Q = (0, 0, 0, tau)``: the base is unactuated (1)."""
    tau = torque(p.motor, current)
    forces = np.concatenate([np.zeros(tau.shape[:-1] + (3,)), tau], axis=-1) - coriolis(p.robot, g, dg)
    return np.linalg.solve(mass_matrix(p.robot, g), forces[..., None])[..., 0]


def state_derivative(p: PlantParams, s: np.ndarray, voltage: np.ndarray, drive: Drive = IDEAL_DRIVE) -> np.ndarray:
    """``ds/dt`` for the full state ``s = (g, dg, i)`` under commanded armature voltages ``u`` (V)
    applied through ``drive`` (:func:`drive_voltage`)."""
    s = np.asarray(s, dtype=float)
    g, dg, current = s[..., :5], s[..., 5:10], s[..., 10:12]
    ddg = accelerations(p, g, dg, current)
    di = current_rate(p.motor, current, dg[..., 3:5], drive_voltage(p.motor, drive, voltage, dg[..., 3:5]))
    return np.concatenate([dg, ddg, di], axis=-1)


def rk4_step(
    p: PlantParams, s: np.ndarray, voltage: np.ndarray, dt: float, substeps: int, drive: Drive = IDEAL_DRIVE
) -> np.ndarray:
    """Advance ``s`` by ``dt`` seconds with the voltage held (zero-order hold), ``substeps`` RK4 steps."""
    h = dt / substeps
    for _ in range(substeps):
        k1 = state_derivative(p, s, voltage, drive)
        k2 = state_derivative(p, s + 0.5 * h * k1, voltage, drive)
        k3 = state_derivative(p, s + 0.5 * h * k2, voltage, drive)
        k4 = state_derivative(p, s + h * k3, voltage, drive)
        s = s + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
    return s


def project_invariants(
    p: RobotParams, s: np.ndarray, momentum_target: np.ndarray, com_target: np.ndarray
) -> np.ndarray:
    """Put ``s`` back on the manifold of its conserved quantities (a projection method).

    With no external force the total momentum is constant and the centre of mass moves
    uniformly; a fixed-step integrator keeps both only to its truncation error. Given the
    momentum ``(p_x, p_y, L)`` and the centre of mass they must have, this shifts the base
    position so the centre of mass is right and solves the base rows of ``M dg`` for the base
    velocity so the momentum is exact (joint coordinates, joint rates and currents are kept).
    The base's generalized momentum about its own centre is ``p_th0 = L - r0 x p``.
    """
    s = np.array(s, dtype=float)
    g, dg = s[..., :5], s[..., 5:10]
    g[..., :2] += com_target - center_of_mass(p, g)
    m = mass_matrix(p, g)
    lin = momentum_target[..., :2]
    p_th0 = momentum_target[..., 2] - (g[..., 0] * lin[..., 1] - g[..., 1] * lin[..., 0])
    rhs = np.concatenate([lin, p_th0[..., None]], axis=-1) - (m[..., :3, 3:] @ dg[..., 3:, None])[..., 0]
    dg[..., :3] = np.linalg.solve(m[..., :3, :3], rhs[..., None])[..., 0]
    return s


def step(
    p: PlantParams, s: np.ndarray, voltage: np.ndarray, dt: float, substeps: int, drive: Drive = IDEAL_DRIVE
) -> np.ndarray:
    """One control period: :func:`rk4_step` under the held voltage, then :func:`project_invariants`.

    The projection makes momentum and the centre of mass's motion exact to round-off and, by
    removing the integrator's drift along them, makes the end-effector ten to fifty times more
    accurate than plain RK4 at the same step (measured against DOP853; see the tests).
    """
    mom = momentum(p.robot, s[..., :5], s[..., 5:10])
    total_mass = p.robot.m0 + p.robot.m1 + p.robot.m2
    com = center_of_mass(p.robot, s[..., :5]) + dt * mom[..., :2] / total_mass
    return project_invariants(p.robot, rk4_step(p, s, voltage, dt, substeps, drive), mom, com)


def initial_state(g: np.ndarray, dg: np.ndarray | None = None, current: np.ndarray | None = None) -> np.ndarray:
    """Pack ``(g, dg, i)`` into a 12-vector state (zeros where omitted)."""
    g = np.asarray(g, dtype=float)
    dg = np.zeros_like(g) if dg is None else np.asarray(dg, dtype=float)
    current = np.zeros(g.shape[:-1] + (2,)) if current is None else np.asarray(current, dtype=float)
    return np.concatenate([g, dg, current], axis=-1)
