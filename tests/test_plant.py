"""The plant against physics: docs/model.md's check values, an independent symbolic Lagrangian,
conservation laws, the energy balance, and the integrator's accuracy and convergence."""

import dataclasses

import numpy as np
import pytest
from scipy.integrate import solve_ivp
from symbolic import lagrangian_model

from ffarm.physics import plant
from ffarm.physics.plant import NOMINAL_PARAMS, TRUE_PARAMS, MotorParams, PlantParams, RobotParams

P = TRUE_PARAMS
PAPER_G = np.array([0.0, 0.0, 0.0, -2.0, 2.0])


def random_states(n: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    g = rng.uniform(-np.pi, np.pi, size=(n, 5))
    dg = rng.normal(scale=2.0, size=(n, 5))
    return g, dg


def smooth_voltage(t: float) -> np.ndarray:
    """A smooth open-loop profile of up to 30 V that turns the arm several times in 30 s."""
    return 30.0 * np.array([np.sin(0.7 * t) * np.cos(0.13 * t), np.cos(0.4 * t + 0.3)])


# ---------------------------------------------------------------------------------------------
# docs/model.md check values


def test_check_values_of_model_md():
    h_star, j_star, _ = plant.generalized(P.robot, PAPER_G, np.zeros(5))
    np.testing.assert_allclose(plant.ee_position(P.robot, PAPER_G), [0.90930, 1.08385], atol=5e-6)
    np.testing.assert_allclose(h_star, [[2.62028, 0.08448], [0.08448, 0.85776]], atol=5e-6)
    np.testing.assert_allclose(j_star, [[-0.28964, -0.87471], [0.56875, -0.07426]], atol=5e-6)


def test_arm_points_up_the_base_y_axis_at_zero_angles():
    r = P.robot
    x = plant.ee_position(r, np.zeros(5))
    np.testing.assert_allclose(x, [0.0, r.b0 + r.a1 + r.b1 + r.a2 + r.b2], atol=1e-15)


# ---------------------------------------------------------------------------------------------
# An independent formulation: the Lagrangian of docs/model.md's bodies, derived symbolically.


def test_mass_matrix_and_coriolis_match_symbolic_lagrangian():
    model = lagrangian_model(P.robot)  # tests/symbolic.py
    g, dg = random_states(20)
    m_batch, c_batch = plant.mass_matrix(P.robot, g), plant.coriolis(P.robot, g, dg)
    for k in range(len(g)):
        m, c, _ = model(g[k], dg[k])
        np.testing.assert_allclose(m_batch[k], m, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(c_batch[k], c, rtol=1e-10, atol=1e-10)


# ---------------------------------------------------------------------------------------------
# Structure


@pytest.mark.parametrize("params", [TRUE_PARAMS, NOMINAL_PARAMS], ids=["true", "nominal"])
def test_mass_matrix_and_h_star_symmetric_positive_definite(params):
    g, dg = random_states(50, seed=1)
    m = plant.mass_matrix(params.robot, g)
    h_star, _, _ = plant.generalized(params.robot, g, dg)
    for a in (m, h_star):
        np.testing.assert_allclose(a, np.swapaxes(a, -1, -2), atol=1e-12)
        assert np.all(np.linalg.eigvalsh(a) > 0)


def test_kinetic_energy_is_half_dg_m_dg():
    g, dg = random_states(30, seed=2)
    quadratic = 0.5 * np.einsum("ni,nij,nj->n", dg, plant.mass_matrix(P.robot, g), dg)
    np.testing.assert_allclose(plant.kinetic_energy(P.robot, g, dg), quadratic, rtol=1e-12)


def test_jacobian_gives_end_effector_velocity():
    g, dg = random_states(30, seed=3)
    np.testing.assert_allclose(
        np.einsum("nij,nj->ni", plant.ee_jacobian(P.robot, g), dg), plant.ee_velocity(P.robot, g, dg), atol=1e-12
    )


def test_generalized_jacobian_under_zero_momentum():
    g, dg = random_states(30, seed=4)
    dq = dg[:, 3:]
    full = plant.zero_momentum_velocity(P.robot, g, dq)
    np.testing.assert_allclose(plant.momentum(P.robot, g, full)[:, :2], 0.0, atol=1e-12)
    # Angular momentum about the system's centre of mass is zero as well; about the origin it is
    # c x p = 0 once p = 0.
    np.testing.assert_allclose(plant.momentum(P.robot, g, full)[:, 2], 0.0, atol=1e-11)
    _, j_star, _ = plant.generalized(P.robot, g, full)
    np.testing.assert_allclose(np.einsum("nij,nj->ni", j_star, dq), plant.ee_velocity(P.robot, g, full), atol=1e-12)


def test_generalized_dynamics_reproduce_the_full_model():
    """``H* ddq + V* = tau`` holds for the accelerations of the full 5-DOF model."""
    g, dg = random_states(30, seed=5)
    current = np.random.default_rng(5).normal(size=(30, 2))
    ddq = plant.accelerations(P, g, dg, current)[:, 3:]
    h_star, _, v_star = plant.generalized(P.robot, g, dg)
    np.testing.assert_allclose(
        np.einsum("nij,nj->ni", h_star, ddq) + v_star, plant.torque(P.motor, current), atol=1e-10
    )


def test_functions_accept_a_single_state_and_a_batch_alike():
    g, dg = random_states(4, seed=6)
    s = plant.initial_state(g, dg)
    batch = plant.rk4_step(P, s, np.ones((4, 2)), 0.01, 2)
    for k in range(4):
        np.testing.assert_array_equal(batch[k], plant.rk4_step(P, s[k], np.ones(2), 0.01, 2))


# ---------------------------------------------------------------------------------------------
# Conservation and energy (the model's equations, integrated tightly with scipy)


def reference_solution(s0, voltage, t_end, augment_work=False):
    def rhs(t, y):
        ds = plant.state_derivative(P, y[:12], voltage(t))
        if not augment_work:
            return ds
        power = plant.torque(P.motor, y[10:12]) @ y[8:10]  # tau . dq, the joint torques' power
        return np.append(ds, power)

    y0 = np.append(s0, 0.0) if augment_work else s0
    t_eval = np.linspace(0.0, t_end, 301)
    sol = solve_ivp(rhs, (0.0, t_end), y0, method="DOP853", rtol=1e-12, atol=1e-12, t_eval=t_eval)
    assert sol.success
    return sol.t, sol.y.T


@pytest.fixture(scope="module")
def driven_reference():
    """30 s under a smooth 30 V profile from a moving start (non-zero momentum)."""
    s0 = plant.initial_state(np.array([0.1, -0.2, 0.3, -2.0, 2.0]), np.array([0.01, 0.02, 0.1, 0.5, -0.3]))
    return reference_solution(s0, smooth_voltage, 30.0, augment_work=True)


def test_momentum_is_conserved_under_any_voltage(driven_reference):
    _, y = driven_reference
    m = plant.momentum(P.robot, y[:, :5], y[:, 5:10])
    assert np.abs(m - m[0]).max() < 1e-9


def test_centre_of_mass_moves_uniformly_and_stays_put_from_rest(driven_reference):
    t, y = driven_reference
    m = plant.momentum(P.robot, y[0, :5], y[0, 5:10])
    com = plant.center_of_mass(P.robot, y[:, :5])
    total_mass = P.robot.m0 + P.robot.m1 + P.robot.m2
    np.testing.assert_allclose(com, com[0] + np.outer(t, m[:2] / total_mass), atol=1e-9)

    t, y = reference_solution(plant.initial_state(PAPER_G), smooth_voltage, 30.0)
    assert np.abs(plant.center_of_mass(P.robot, y[:, :5]) - plant.center_of_mass(P.robot, PAPER_G)).max() < 1e-9
    assert np.abs(plant.momentum(P.robot, y[:, :5], y[:, 5:10])).max() < 1e-9
    assert np.abs(y[:, 3:5] - PAPER_G[3:5]).max() > 2 * np.pi  # the arm really turned


def test_energy_change_equals_work_of_joint_torques(driven_reference):
    _, y = driven_reference
    energy = plant.kinetic_energy(P.robot, y[:, :5], y[:, 5:10])
    work = y[:, 12]
    assert np.ptp(energy) > 10.0  # the test is not vacuous: the energy does change
    np.testing.assert_allclose(energy - energy[0], work, atol=1e-8 * np.abs(energy).max())


def test_kinetic_energy_constant_with_zero_current():
    """With no torque the multibody system coasts: T is constant (and so is momentum)."""

    def rhs(t, y):
        return np.concatenate([y[5:], plant.accelerations(P, y[:5], y[5:], np.zeros(2))])

    g0, dg0 = random_states(1, seed=7)
    sol = solve_ivp(
        rhs,
        (0, 20.0),
        np.concatenate([g0[0], dg0[0]]),
        method="DOP853",
        rtol=1e-12,
        atol=1e-12,
        t_eval=np.linspace(0, 20, 201),
    )
    energy = plant.kinetic_energy(P.robot, sol.y[:5].T, sol.y[5:].T)
    np.testing.assert_allclose(energy, energy[0], rtol=1e-10)


# ---------------------------------------------------------------------------------------------
# The fixed-step integrator


def held_voltages(n_steps: int, dt: float) -> np.ndarray:
    return np.array([smooth_voltage(k * dt) for k in range(n_steps)])


@pytest.fixture(scope="module")
def held_reference():
    """DOP853 (rtol 1e-10) over 30 s of the same zero-order-hold voltages, period by period."""
    dt, voltages = 0.01, held_voltages(3000, 0.01)
    s = plant.initial_state(PAPER_G)
    for u in voltages:
        sol = solve_ivp(
            lambda t, y, u=u: plant.state_derivative(P, y, u), (0.0, dt), s, method="DOP853", rtol=1e-10, atol=1e-12
        )
        s = sol.y[:, -1]
    return voltages, s


def test_rk4_default_accuracy_against_scipy(held_reference):
    from ffarm.environments.config import EnvConfig

    voltages, reference = held_reference
    substeps = EnvConfig().substeps  # the environment's default accuracy
    s = plant.initial_state(PAPER_G)
    for u in voltages:
        s = plant.step(P, s, u, 0.01, substeps)
    assert np.abs(reference[3:5] - PAPER_G[3:5]).max() > 4 * np.pi  # the arm turns several times
    assert np.linalg.norm(plant.ee_position(P.robot, s[:5]) - plant.ee_position(P.robot, reference[:5])) < 1e-6


def test_default_step_keeps_momentum_and_centre_of_mass_exactly():
    """The environment's integrator (RK4 + projection) under random held voltages up to 100 V."""
    from ffarm.environments.config import EnvConfig

    substeps = EnvConfig().substeps
    rng = np.random.default_rng(8)
    s = plant.initial_state(np.array([0.1, -0.2, 0.3, -2.0, 2.0]), np.array([0.01, 0.02, 0.1, 0.5, -0.3]))
    m0, c0 = plant.momentum(P.robot, s[:5], s[5:10]), plant.center_of_mass(P.robot, s[:5])
    total_mass = P.robot.m0 + P.robot.m1 + P.robot.m2
    for k in range(1, 3001):
        s = plant.step(P, s, rng.uniform(-100.0, 100.0, size=2), 0.01, substeps)
        if k % 100 == 0:
            assert np.abs(plant.momentum(P.robot, s[:5], s[5:10]) - m0).max() < 1e-9
            assert np.abs(plant.center_of_mass(P.robot, s[:5]) - (c0 + 0.01 * k * m0[:2] / total_mass)).max() < 1e-9


def test_projection_only_removes_drift():
    """Projecting an exact state onto its own invariants changes nothing."""
    g, dg = random_states(10, seed=9)
    s = plant.initial_state(g, dg, np.ones((10, 2)))
    projected = plant.project_invariants(P.robot, s, plant.momentum(P.robot, g, dg), plant.center_of_mass(P.robot, g))
    np.testing.assert_allclose(projected, s, atol=1e-12)


def test_rk4_converges_at_fourth_order():
    dt, voltages = 0.01, held_voltages(300, 0.01)
    s0 = plant.initial_state(PAPER_G)

    def run(substeps):
        s = s0
        for u in voltages:
            s = plant.rk4_step(P, s, u, dt, substeps)
        return s

    fine, coarse, finer = run(16), run(2), run(4)
    ratio = np.linalg.norm(coarse - fine) / np.linalg.norm(finer - fine)
    # Global error ~ C n^-4 for n substeps: against the 16-substep reference the ratio is
    # (2^-4 - 16^-4) / (4^-4 - 16^-4) = 16.06 for an exactly fourth-order method.
    assert 13.0 < ratio < 20.0


# ---------------------------------------------------------------------------------------------
# Parameters


@pytest.mark.parametrize("field", [f.name for f in dataclasses.fields(RobotParams)])
def test_robot_params_reject_non_positive(field):
    values = dataclasses.asdict(TRUE_PARAMS.robot)
    values[field] = 0.0
    with pytest.raises(ValueError, match=f"RobotParams.{field} must be a positive"):
        RobotParams(**values)


@pytest.mark.parametrize("bad", [-1.0, float("nan"), float("inf")])
def test_motor_params_reject_bad_values(bad):
    with pytest.raises(ValueError, match="MotorParams.R must be a positive finite number"):
        MotorParams(k_tau=2.0, L=0.2, R=bad, k_e=2.0)


def test_params_reject_non_numbers_and_unknown_fields():
    with pytest.raises(TypeError, match="MotorParams.L must be a number"):
        MotorParams(k_tau=2.0, L="0.2", R=5.0, k_e=2.0)
    with pytest.raises(ValueError, match=r"unknown plant parameter\(s\) \['mass'\]"):
        TRUE_PARAMS.replace(mass=3.0)
    with pytest.raises(TypeError):
        PlantParams.from_dict({"robot": {"b0": 1.0}, "motor": dataclasses.asdict(TRUE_PARAMS.motor)})


def test_perturbed_parameters_stay_within_spread():
    rng = np.random.default_rng(0)
    spread = 0.2
    for _ in range(20):
        q = TRUE_PARAMS.perturbed(spread, rng)
        for part in ("robot", "motor"):
            base, new = dataclasses.asdict(getattr(TRUE_PARAMS, part)), dataclasses.asdict(getattr(q, part))
            for k in base:
                assert (1 - spread) * base[k] <= new[k] <= (1 + spread) * base[k]
    assert TRUE_PARAMS.perturbed(spread, np.random.default_rng(1)) == TRUE_PARAMS.perturbed(
        spread, np.random.default_rng(1)
    )
    with pytest.raises(ValueError, match="spread must be in"):
        TRUE_PARAMS.perturbed(1.5, rng)
