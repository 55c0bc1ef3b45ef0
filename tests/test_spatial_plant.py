"""The spatial plant (MuJoCo) against Pinocchio, its invariants and its integrator.

Tolerances: the mass matrix, the bias forces and the accelerations of the two libraries agree to
1e-9 relative to their size (both are exact recursive algorithms, so only rounding separates
them); a 10-s open-loop trajectory integrated with the same RK4 agrees to within 1e-7 m at the
end-effector (rounding, 1e-13 relative in the accelerations, grows to about 1e-8 m); with the
projection, momentum is conserved to 1e-10 relative over 10 s; the default 4 substeps are within
1e-7 m of 16 over 10 s of joint rates up to 8 rad/s; the integrator converges at fourth order
(error ratio at halved step about 16, required > 12).
"""

from __future__ import annotations

import dataclasses
import re

import numpy as np
import pytest

mujoco = pytest.importorskip("mujoco", reason="the spatial extra is not installed (pip install ffarm[spatial])")
pin = pytest.importorskip("pinocchio", reason="the spatial extra is not installed (pip install ffarm[spatial])")

from ffarm.physics.spatial.params import GearedMotorParams, iiwa14_robot, quat_to_matrix, spatial_preset  # noqa: E402
from ffarm.physics.spatial.pinocchio_model import build_model, to_pinocchio, velocity_map  # noqa: E402
from ffarm.physics.spatial.plant import SpatialPlant, quat_rate  # noqa: E402

VARIANTS = [("true", 7), ("nominal", 7), ("true", 6)]


def random_state(plant: SpatialPlant, rng: np.random.Generator, speed: float = 1.0) -> np.ndarray:
    quat = rng.normal(size=4)
    return plant.state(
        rng.uniform(-2.0, 2.0, plant.n),
        base_pos=rng.uniform(-1.0, 1.0, 3),
        base_quat=quat,
        qvel=speed * rng.normal(size=plant.nv),
        current=rng.normal(size=plant.n),
    )


def pinocchio_qacc(model: pin.Model, data: pin.Data, plant: SpatialPlant, s: np.ndarray, tau: np.ndarray) -> np.ndarray:
    """MuJoCo's ``qacc`` computed by Pinocchio's ABA: the base's linear acceleration turned to the
    inertial frame, plus the rate of the frame change, ``R (w x v_local)``."""
    qpos, qvel, _ = plant.split(s)
    q, v = to_pinocchio(qpos, qvel)
    a = pin.aba(model, data, q, v, np.concatenate((np.zeros(6), tau)))
    qacc = np.array(a)
    qacc[:3] = quat_to_matrix(qpos[3:7]) @ (a[:3] + np.cross(v[3:6], v[:3]))
    return qacc


@pytest.mark.parametrize(("preset", "n"), VARIANTS)
def test_mass_matrix_and_bias_match_pinocchio(preset: str, n: int) -> None:
    plant = SpatialPlant(spatial_preset(preset, n))
    model = build_model(plant.params.robot, plant.params.motor.armature)
    data = model.createData()
    rng = np.random.default_rng(10_000 + n)
    for _ in range(5):
        s = random_state(plant, rng)
        qpos, qvel, _ = plant.split(s)
        q, v = to_pinocchio(qpos, qvel)
        T = velocity_map(qpos, plant.nv)
        M_mj = plant.mass_matrix(qpos)
        M_pin = pin.crba(model, data, q)
        M_pin = np.triu(M_pin) + np.triu(M_pin, 1).T
        assert np.abs(T.T @ M_mj @ T - M_pin).max() < 1e-9 * np.abs(M_pin).max()
        # Generalized forces map as tau_pin = T^T tau_mj; MuJoCo's qacc holds the frame's rate.
        b_pin = pin.rnea(model, data, q, v, np.zeros(plant.nv))
        frame_rate = np.zeros(plant.nv)
        frame_rate[:3] = quat_to_matrix(qpos[3:7]) @ np.cross(v[3:6], v[:3])
        b_mj = T.T @ (plant.bias(qpos, qvel) + M_mj @ frame_rate)
        assert np.abs(b_mj - b_pin).max() < 1e-9 * max(1.0, np.abs(b_pin).max())
        tau = rng.normal(size=n) * 20
        qacc_mj = plant.load(qpos, qvel, tau).qacc.copy()
        assert np.abs(qacc_mj - pinocchio_qacc(model, data, plant, s, tau)).max() < 1e-9 * np.abs(qacc_mj).max()


@pytest.mark.parametrize(("preset", "n"), VARIANTS)
def test_momentum_and_tip_match_pinocchio(preset: str, n: int) -> None:
    plant = SpatialPlant(spatial_preset(preset, n))
    model = build_model(plant.params.robot, plant.params.motor.armature)
    data = model.createData()
    s = random_state(plant, np.random.default_rng(10_100 + n))
    qpos, qvel, _ = plant.split(s)
    q, v = to_pinocchio(qpos, qvel)
    h = pin.computeCentroidalMomentum(model, data, q, v)  # about the centre of mass, inertial axes
    com = pin.centerOfMass(model, data, q)
    p, angular = plant.momentum(s)
    assert np.allclose(p, h.linear, atol=1e-10) and np.allclose(plant.centre_of_mass(s), com, atol=1e-12)
    assert np.allclose(angular, h.angular + np.cross(com, h.linear), atol=1e-10)
    pin.forwardKinematics(model, data, q, v)
    pin.updateFramePlacements(model, data)
    tip = model.getFrameId("tip")
    velocity = pin.getFrameVelocity(model, data, tip, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED).linear
    ee_pos, ee_vel = plant.tip(s)
    assert np.allclose(ee_pos, data.oMf[tip].translation, atol=1e-12) and np.allclose(ee_vel, velocity, atol=1e-10)
    assert abs(plant.total_mass - plant.params.robot.total_mass) < 1e-12


def open_loop(t: float, n: int) -> np.ndarray:
    """A smooth voltage profile of up to 10 V that turns every joint back and forth (up to 8 rad/s)."""
    k = np.arange(1, n + 1)
    return 10.0 * np.sin(0.7 * k * t + k) * np.exp(-0.05 * t)


def rk4_run(derivative, s: np.ndarray, n: int, duration: float, dt: float, substeps: int) -> np.ndarray:
    """The plant's RK4 scheme (:meth:`SpatialPlant.step`) around any ``derivative(s, u)``."""
    h = dt / substeps
    for k in range(round(duration / dt)):
        u = open_loop(k * dt, n)
        for _ in range(substeps):
            k1 = derivative(s, u)
            k2 = derivative(s + 0.5 * h * k1, u)
            k3 = derivative(s + 0.5 * h * k2, u)
            k4 = derivative(s + h * k3, u)
            s = s + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
            s[3:7] /= np.linalg.norm(s[3:7])
    return s


def test_ten_second_trajectory_matches_pinocchio() -> None:
    """10 s of open-loop voltages from rest: MuJoCo's plant and the same ODE with Pinocchio's ABA."""
    plant = SpatialPlant(spatial_preset("true", 7))
    model = build_model(plant.params.robot, plant.params.motor.armature)
    data = model.createData()
    s0 = plant.state(np.array([0.0, 0.6, 0.0, -1.5, 0.0, 0.6, 0.0]))

    def pin_derivative(s: np.ndarray, u: np.ndarray) -> np.ndarray:
        ds = plant.derivative(s, u)  # the kinematic and motor rows; the accelerations replaced below
        qpos, qvel, i = plant.split(s)
        ds[plant.nq : plant.nq + plant.nv] = pinocchio_qacc(model, data, plant, s, plant.torque(i))
        return ds

    s_mj, s_projected = s0.copy(), s0.copy()
    for k in range(1000):
        s_mj = plant.step(s_mj, open_loop(k * 0.01, 7), 0.01, 4, project=False, engine="mujoco")
        s_projected = plant.step(s_projected, open_loop(k * 0.01, 7), 0.01, 4, engine="mujoco")
    s_pin = rk4_run(pin_derivative, s0.copy(), 7, 10.0, 0.01, 4)
    moved = np.abs(plant.split(s_mj)[0][7:] - s0[7:14]).max()
    assert moved > 0.5  # the arm really moved
    # The accelerations agree to 1e-13 relative; over 10 s rounding grows to about 1e-8 m.
    assert np.linalg.norm(plant.tip(s_mj)[0] - plant.tip(s_pin)[0]) < 1e-7
    assert np.abs(s_mj - s_pin).max() < 1e-6
    # Plain RK4 lets momentum drift a little (5e-8 kg m/s, the centre of mass 4e-9 m); the
    # projection removes that, and the default 4 substeps are within 1e-7 m of 16 (2e-8 m measured).
    p, angular = plant.momentum(s_mj)
    assert np.linalg.norm(p) < 3e-7 and np.linalg.norm(angular) < 3e-7
    assert np.linalg.norm(plant.centre_of_mass(s_mj) - plant.centre_of_mass(s0)) < 3e-8
    p, angular = plant.momentum(s_projected)
    assert np.linalg.norm(p) < 1e-12 and np.linalg.norm(angular) < 1e-12
    s_fine = s0.copy()
    for k in range(1000):
        s_fine = plant.step(s_fine, open_loop(k * 0.01, 7), 0.01, 16, engine="mujoco")
    assert np.linalg.norm(plant.tip(s_projected)[0] - plant.tip(s_fine)[0]) < 1e-7


@pytest.mark.parametrize("n", [7, 6])
def test_momentum_is_conserved_and_the_centre_of_mass_drifts_uniformly(n: int) -> None:
    plant = SpatialPlant(spatial_preset("true", n))
    rng = np.random.default_rng(10_200 + n)
    s = random_state(plant, rng, speed=0.3)
    p0, L0 = plant.momentum(s)
    c0 = plant.centre_of_mass(s)
    for _k in range(1000):  # 10 s of piecewise-constant random voltages
        s = plant.step(s, rng.uniform(-40.0, 40.0, n), 0.01, 4)
    p, L = plant.momentum(s)
    assert np.linalg.norm(p - p0) < 1e-10 * max(1.0, np.linalg.norm(p0))
    assert np.linalg.norm(L - L0) < 1e-10 * max(1.0, np.linalg.norm(L0))
    assert np.linalg.norm(plant.centre_of_mass(s) - (c0 + 10.0 * p0 / plant.total_mass)) < 1e-10
    assert abs(np.linalg.norm(s[3:7]) - 1.0) < 1e-14


def test_quaternion_rate_turns_the_base_at_its_body_angular_velocity() -> None:
    """``dR/dt = R [w0]x`` for the base-frame angular velocity ``w0`` (MuJoCo's free joint)."""
    rng = np.random.default_rng(10_250)
    quat, omega = rng.normal(size=4), rng.normal(size=3)
    quat /= np.linalg.norm(quat)
    rate, h = quat_rate(quat, omega), 1e-6
    dR = (quat_to_matrix(quat + h * rate) - quat_to_matrix(quat - h * rate)) / (2 * h)
    skew = np.array([[0.0, -omega[2], omega[1]], [omega[2], 0.0, -omega[0]], [-omega[1], omega[0], 0.0]])
    assert np.abs(dR - quat_to_matrix(quat) @ skew).max() < 1e-8
    assert abs(quat @ rate) < 1e-15  # the unit norm is kept


def test_rk4_converges_at_fourth_order() -> None:
    plant = SpatialPlant(spatial_preset("true", 7))
    s0 = random_state(plant, np.random.default_rng(10_300), speed=1.0)
    u = np.linspace(-60.0, 60.0, 7)

    def run(substeps: int) -> np.ndarray:
        s = s0.copy()
        for _ in range(20):
            s = plant.step(s, u, 0.01, substeps)
        return s

    reference = run(64)
    errors = [np.abs(run(m) - reference).max() for m in (1, 2, 4)]
    ratios = [errors[0] / errors[1], errors[1] / errors[2]]
    assert min(ratios) > 12.0, (errors, ratios)


def test_gear_and_motor_energy_balance() -> None:
    """With k_e = k_tau (SI), the electrical energy in equals the resistive loss plus the change in
    magnetic and kinetic energy; the gear ratio multiplies the torque and the back-EMF alike."""
    params = spatial_preset("true", 7)
    plant = SpatialPlant(dataclasses.replace(params, motor=dataclasses.replace(params.motor, gear=3.0)))
    s = plant.state(np.array([0.0, 0.6, 0.0, -1.5, 0.0, 0.6, 0.0]))
    m = plant.params.motor
    energy0 = plant.kinetic_energy(s)
    dt, work, loss, u = 1e-3, 0.0, 0.0, np.linspace(-20.0, 20.0, 7)
    i_prev = plant.split(s)[2].copy()
    for _ in range(500):
        s = plant.step(s, u, dt, 2)
        i = plant.split(s)[2]
        work += dt * float(u @ (i + i_prev)) / 2  # trapezoid rule of u . i
        loss += dt * m.R * float(i @ i + i_prev @ i_prev) / 2
        i_prev = i.copy()
    i = plant.split(s)[2]
    change = plant.kinetic_energy(s) - energy0 + 0.5 * m.L * float(i @ i)
    assert change > 1.0  # the motors did real work
    assert abs(work - loss - change) < 1e-4 * work


def test_six_joint_variant_is_the_seven_joint_arm_with_joint_7_locked() -> None:
    seven, six = SpatialPlant(spatial_preset("true", 7)), SpatialPlant(spatial_preset("true", 6))
    rng = np.random.default_rng(10_400)
    q = rng.uniform(-2.0, 2.0, 6)
    s7 = seven.state(np.append(q, 0.0), base_quat=rng.normal(size=4))
    s6 = six.state(q, base_quat=s7[3:7])
    M7, M6 = seven.mass_matrix(s7[:14]), six.mass_matrix(s6[:13])
    assert np.abs(M7[:12, :12] - M6).max() < 1e-12
    assert np.linalg.norm(seven.tip(s7)[0] - six.tip(s6)[0]) < 1e-12
    assert abs(seven.total_mass - six.total_mass) < 1e-12


def test_nominal_set_differs_from_the_true_one_as_documented() -> None:
    true, nominal = spatial_preset("true", 7), spatial_preset("nominal", 7)
    assert nominal.robot.base_mass == pytest.approx(0.9 * true.robot.base_mass)
    assert nominal.robot.links[1].mass == pytest.approx(1.1 * true.robot.links[1].mass)
    assert nominal.robot.links[2].pos[1] == pytest.approx(1.05 * true.robot.links[2].pos[1])
    joint_side = [m.gear * m.k_tau for m in (nominal.motor, true.motor)] + [nominal.motor.R, true.motor.R]
    assert joint_side == pytest.approx([3.0, 2.0, 7.0, 5.0])  # Table I's
    assert true.motor.armature == pytest.approx(40.0**2 * 3.4e-6)
    assert true.robot.total_mass == pytest.approx(100.0 + 25.61)


def test_bad_parameters_raise_clear_errors() -> None:
    link = iiwa14_robot().links[0]
    with pytest.raises(ValueError, match=r"SpatialLink.mass must be a positive finite number"):
        dataclasses.replace(link, mass=-1.0)
    with pytest.raises(ValueError, match=r"SpatialLink.inertia must be positive definite"):
        dataclasses.replace(link, inertia=(1.0, 1.0, 5.0, 0.0, 0.0, 0.0))
    with pytest.raises(ValueError, match=r"SpatialLink.com must be 3 finite numbers"):
        dataclasses.replace(link, com=(0.0, 1.0))
    with pytest.raises(ValueError, match=r"GearedMotorParams.gear must be a positive finite number"):
        GearedMotorParams(2.0, 0.2, 5.0, 2.0, gear=0.0)
    with pytest.raises(ValueError, match=r"spatial preset must be one of \['nominal', 'true'\]"):
        spatial_preset("measured")
    with pytest.raises(ValueError, match=r"n_joints must be one of \(6, 7\)"):
        spatial_preset("true", 5)
    with pytest.raises(TypeError, match=r"params must be a SpatialPlantParams"):
        SpatialPlant("true")  # type: ignore[arg-type]


def test_docs_parameter_table_is_the_preset() -> None:
    """docs/model.md section 9: its iiwa table and the numbers quoted around it are the code's."""
    from pathlib import Path

    text = (Path(__file__).parents[1] / "docs" / "model.md").read_text().split("## 9.", 1)[1]
    robot, motor = spatial_preset("true", 7).robot, spatial_preset("true", 7).motor
    rows = [line for line in text.splitlines() if re.match(r"\s*\| [1-7] \|", line)]
    assert len(rows) == 7
    numbers = lambda cell: [float(v) for v in re.findall(r"-?\d+(?:\.\d+)?", cell)]  # noqa: E731
    for row, link in zip(rows, robot.links):
        cells = [c.strip() for c in row.strip().strip("|").split("|")]
        pos = np.array(link.pos) - (0.0, 0.0, robot.base_size / 2 if row.strip().startswith("| 1 ") else 0.0)
        assert numbers(cells[1])[:3] == pytest.approx(pos)
        assert float(cells[2]) == link.mass
        assert numbers(cells[3]) == pytest.approx(link.com)
        assert numbers(cells[4]) == pytest.approx(link.inertia[:3])
    assert f"{robot.total_mass - robot.base_mass:.2f} kg in all" in text
    assert f"{robot.base_inertia[0]:.2f}$ kg m²" in text and f"{robot.base_mass:.0f} kg" in text
    assert f"{motor.armature / 1e-3:.2f}" + r"\times10^{-3}$ kg m²" in text
    assert motor.gear * motor.k_tau == pytest.approx(2.0) and f"N = {motor.gear:.0f}" in text
    assert 48.0 / (motor.gear * motor.k_e) == pytest.approx(24.0)  # the no-load speed quoted
    assert 1e-3 < 0.001 * motor.R / (motor.gear**2 * motor.k_tau * motor.k_e) < 1.5e-3  # "about 1 ms"
    assert robot.tip == (0.0, 0.0, 0.045) and "(0, 0, 0.045) m in link 7's frame" in text


def test_without_mujoco_the_plant_says_which_extra(monkeypatch: pytest.MonkeyPatch) -> None:
    import importlib
    import sys

    monkeypatch.setitem(sys.modules, "mujoco", None)
    monkeypatch.delitem(sys.modules, "ffarm.physics.spatial.plant")
    with pytest.raises(ImportError, match=r"the spatial plant needs MuJoCo: pip install 'ffarm\[spatial\]'"):
        importlib.import_module("ffarm.physics.spatial.plant")
