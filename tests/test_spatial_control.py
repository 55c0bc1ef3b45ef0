"""The spatial arm's generalized quantities (J*, H*) and its three controllers on FreeFloatingArm3D-v0.

Tolerances: along a zero-momentum trajectory sampled at 1 ms, ``J* dq`` agrees with the central
difference of the end-effector position to 5e-4 relative (the difference's O(h^2) error, measured
up to 9e-5 there); the identities that hold exactly (``J qvel = J* dq`` at zero momentum, the
kinetic energy ``dq^T H* dq / 2``, ``H* ddq + c* = tau`` at any momentum) to 1e-9 relative.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

pytest.importorskip("mujoco", reason="the spatial extra is not installed (pip install ffarm[spatial])")

from ffarm.control.dsc import DSCController, DSCOptions
from ffarm.control.spatial import SPATIAL_CONTROLLERS, SpatialDSC, SpatialDSCGains, make_spatial_baseline
from ffarm.environments.arm import FreeFloatingArmEnv
from ffarm.environments.spatial import FreeFloatingArm3DEnv
from ffarm.physics.plant import MotorParams, RobotParams
from ffarm.physics.spatial.generalized import generalized
from ffarm.physics.spatial.params import (
    GearedMotorParams,
    SpatialLink,
    SpatialPlantParams,
    SpatialRobotParams,
    scaled,
    spatial_preset,
)
from ffarm.physics.spatial.plant import BASE_QVEL, SpatialPlant

HOME = np.array([0.0, 0.6, 0.0, -1.5, 0.0, 0.6, 0.0])


def free_floating_trajectory(plant: SpatialPlant, dt: float, steps: int) -> list[np.ndarray]:
    """States every ``dt`` s from rest (zero momentum) under smooth, distinct voltages on every joint."""
    s = plant.state(HOME[: plant.n])
    states = [s]
    for k in range(steps):
        s = plant.step(s, 20.0 * np.sin(np.arange(plant.n) + 3.0 * k * dt), dt, 2)
        states.append(s)
    return states


@pytest.mark.parametrize("n", [7, 6])
def test_generalized_jacobian_is_the_end_effector_velocity_at_zero_momentum(n: int) -> None:
    plant = SpatialPlant(spatial_preset("nominal", n))
    dt = 1e-3
    states = free_floating_trajectory(plant, dt, 400)
    assert np.linalg.norm(np.concatenate(plant.momentum(states[-1]))) < 1e-9  # still zero momentum
    for k in (50, 200, 399):
        qpos, qvel, current = plant.split(states[k])
        g = generalized(plant, qpos, qvel)
        velocity = g.jacobian @ qvel[BASE_QVEL:]
        difference = (plant.tip(states[k + 1])[0] - plant.tip(states[k - 1])[0]) / (2 * dt)
        assert np.linalg.norm(velocity) > 0.3  # a real motion, not a trivial agreement
        assert np.linalg.norm(difference - velocity) < 5e-4 * np.linalg.norm(velocity)
        assert np.allclose(plant.tip(states[k])[1], velocity, rtol=0, atol=1e-9 * np.linalg.norm(velocity))
        energy = 0.5 * qvel[BASE_QVEL:] @ g.inertia @ qvel[BASE_QVEL:]
        assert energy == pytest.approx(plant.kinetic_energy(states[k]), rel=1e-9)
        assert np.all(np.linalg.eigvalsh(g.inertia) > 0)


def test_generalized_dynamics_hold_at_any_momentum() -> None:
    plant = SpatialPlant(spatial_preset("nominal", 7))
    rng = np.random.default_rng(3)
    s = plant.state(
        rng.uniform(-2, 2, 7), base_quat=rng.normal(size=4), qvel=rng.normal(size=13), current=rng.normal(size=7)
    )
    qpos, qvel, current = plant.split(s)
    ds = plant.derivative(s, np.zeros(7))
    qacc = ds[plant.nq : plant.nq + plant.nv]
    g = generalized(plant, qpos, qvel)
    tau = plant.torque(current)
    assert np.linalg.norm(g.inertia @ qacc[BASE_QVEL:] + g.bias - tau) < 1e-9 * np.linalg.norm(tau)
    # ddx = J* ddq + a0: against the central difference of the end-effector velocity along ds.
    h = 1e-6
    ddx = (plant.tip(s + h * ds)[1] - plant.tip(s - h * ds)[1]) / (2 * h)
    assert np.linalg.norm(g.jacobian @ qacc[BASE_QVEL:] + g.drift - ddx) < 1e-6 * np.linalg.norm(ddx)


def run_circle(name: str, n: int, **gains: float) -> tuple[np.ndarray, bool]:
    env = FreeFloatingArm3DEnv(n_joints=n)
    policy = make_spatial_baseline(name, env, **gains)
    obs, _ = env.reset(seed=0)
    errors, terminated = [], False
    for _ in range(env.max_steps):
        action, _ = policy.predict(obs)
        assert action.shape == (n,) and action.dtype == np.float32 and np.all(np.isfinite(action))
        obs, _, terminated, truncated, info = env.step(action)
        errors.append(info["tracking_error"])
        if terminated or truncated:
            break
    return np.array(errors), terminated


# Measured on seed 0 (20 s), 7 joints and 6 alike: final error, mean over the second 10 s, mean (m).
#   computed-torque: 0.0005, 0.0007, 0.0071   transpose-jacobian: 0.0009, 0.0009, 0.0055
#   dsc: 0.0007 (6 joints: 0.0008), 0.0025, 0.0144
@pytest.mark.parametrize("n", [7, 6])
@pytest.mark.parametrize("name", sorted(SPATIAL_CONTROLLERS))
def test_each_controller_tracks_the_3d_circle(name: str, n: int) -> None:
    errors, terminated = run_circle(name, n)
    assert not terminated and len(errors) == 2000
    assert errors[-1] < 2e-3
    assert errors[1000:].mean() < 5e-3
    assert errors.mean() < 2e-2
    assert errors[0] > 0.2  # it starts 0.26 m off: the bounds measure convergence


@pytest.mark.parametrize("name", sorted(SPATIAL_CONTROLLERS))
def test_without_the_null_space_damping_the_wrist_is_not_held(name: str) -> None:
    """``d_null = 0``: computed torque runs away (at step 90), the transpose law and the DSC saturate
    and track 10 times worse (second-half mean 0.12 m and 0.03 m measured): the term is needed."""
    errors, terminated = run_circle(name, 7, d_null=0.0)
    assert terminated or errors[1000:].mean() > 2e-2


def observations(env: FreeFloatingArm3DEnv, steps: int) -> list[dict[str, np.ndarray]]:
    obs, _ = env.reset(seed=0)
    seen = [obs]
    for k in range(steps):
        obs, *_ = env.step(0.2 * np.sin(np.arange(env.n) + k).astype(np.float32))
        seen.append(obs)
    return seen


@pytest.mark.parametrize("name", sorted(SPATIAL_CONTROLLERS))
def test_controllers_read_the_nominal_model_only(name: str) -> None:
    true = spatial_preset("true", 7)
    perturbed = SpatialPlantParams(
        scaled(true.robot, base_mass=1.5, link_mass=0.7, link_inertia=1.4, length=0.9),
        dataclasses.replace(true.motor, R=9.0, L=0.1, k_tau=0.08),
    )
    seen = observations(FreeFloatingArm3DEnv(), 5)
    actions = []
    for params in (true, perturbed, true):
        env = FreeFloatingArm3DEnv(true_params=params, nominal_params="nominal" if len(actions) < 2 else true)
        policy = make_spatial_baseline(name, env)
        actions.append(np.array([policy.predict(obs)[0] for obs in seen]))
    np.testing.assert_array_equal(actions[0], actions[1])  # the true plant changed, nothing else: same actions
    assert np.max(np.abs(actions[2] - actions[0])) > 1e-3  # the nominal model changed: the actions do


def test_batched_predict_is_each_environment_alone() -> None:
    env = FreeFloatingArm3DEnv()
    seen = observations(env, 3)
    alone = [make_spatial_baseline("dsc", env) for _ in range(2)]
    batch = make_spatial_baseline("dsc", env, n_envs=2)
    for obs in seen:
        stacked = {k: np.stack([v, v * 1.001]) for k, v in obs.items()}
        stacked["time"] = np.stack([obs["time"], obs["time"]])
        out, _ = batch.predict(stacked)
        one, _ = alone[0].predict(obs)
        two, _ = alone[1].predict({k: stacked[k][1] for k in obs})
        np.testing.assert_allclose(out, np.stack([one, two]), rtol=1e-6, atol=1e-7)


def test_a_new_episode_restarts_the_dsc_filters() -> None:
    """The DSC's filter states start at the first virtual controls of each episode: replaying the same
    observations (the time goes back) repeats the actions; without the restart they would differ."""
    env = FreeFloatingArm3DEnv()
    seen = observations(env, 5)
    policy = make_spatial_baseline("dsc", env)
    first = [policy.predict(obs)[0] for obs in seen]
    again = [policy.predict(obs)[0] for obs in seen]
    np.testing.assert_array_equal(first, again)
    restarted = [policy.predict(obs, episode_start=np.array([True]))[0] for obs in seen]  # a restart at each
    np.testing.assert_array_equal(restarted[0], first[0])
    assert np.max(np.abs(np.array(restarted[1:]) - np.array(first[1:]))) > 1e-4


def test_bad_arguments_raise_clear_errors() -> None:
    env = FreeFloatingArm3DEnv()
    with pytest.raises(ValueError, match="spatial controller must be one of"):
        make_spatial_baseline("pid", env)
    with pytest.raises(ValueError, match=r"unknown gain\(s\) \['k9'\].*allowed"):
        make_spatial_baseline("dsc", env, k9=1.0)
    with pytest.raises(ValueError, match="kp"):
        make_spatial_baseline("computed-torque", env, kp=-1.0)
    with pytest.raises(TypeError, match="FreeFloatingArm3D-v0"):
        make_spatial_baseline("dsc", object())
    policy = make_spatial_baseline("transpose-jacobian", env)
    obs, _ = env.reset(seed=0)
    with pytest.raises(KeyError, match="ee_vel"):
        policy.predict({k: v for k, v in obs.items() if k != "ee_vel"})
    six, _ = FreeFloatingArm3DEnv(n_joints=6).reset(seed=0)
    with pytest.raises(ValueError, match="7 entries"):
        policy.predict(six)
    with pytest.raises(ValueError, match="episode_start must have 1 entries"):
        policy.predict(obs, episode_start=np.array([True, False]))
    with pytest.raises(TypeError, match="SpatialPlant"):
        generalized(object(), np.zeros(14), np.zeros(13))  # type: ignore[arg-type]


def planar_as_spatial(robot: RobotParams, motor: MotorParams) -> SpatialPlantParams:
    """The planar robot (Table I's geometry, docs/model.md) as a spatial one whose joints turn about z:
    joint 1 at ``b0`` along the base's y axis, link frames' x along the links, every centre of mass in
    the plane and the inertias principal (``I`` about z), so that a planar motion stays planar."""
    rot_z90 = (np.cos(np.pi / 4), 0.0, 0.0, np.sin(np.pi / 4))
    links = (
        SpatialLink(
            (0.0, robot.b0, 0.0), rot_z90, robot.m1, (robot.a1, 0, 0), (robot.I1 / 2, robot.I1 / 2, robot.I1, 0, 0, 0)
        ),
        SpatialLink(
            (robot.a1 + robot.b1, 0, 0),
            (1, 0, 0, 0),
            robot.m2,
            (robot.a2, 0, 0),
            (robot.I2 / 2, robot.I2 / 2, robot.I2, 0, 0, 0),
        ),
    )
    body = SpatialRobotParams(robot.m0, (robot.I0, robot.I0, robot.I0), links, (robot.a2 + robot.b2, 0, 0))
    return SpatialPlantParams(body, GearedMotorParams(motor.k_tau, motor.L, motor.R, motor.k_e, gear=1.0))


def spatial_observation(obs: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """A planar observation in the spatial environment's keys (z = 0, the base turned about z)."""

    def pad(v: np.ndarray) -> np.ndarray:
        return np.concatenate((v, [0.0]))

    x, y, th = obs["base_pose"]
    vx, vy, dth = obs["base_vel"]
    spatial = {k: pad(obs[k]) for k in ("ee_pos", "ee_vel", "target_pos", "target_vel", "target_acc")}
    spatial |= {
        "base_pos": np.array([x, y, 0.0]),
        "base_quat": np.array([np.cos(th / 2), 0.0, 0.0, np.sin(th / 2)]),
        "base_vel": np.array([vx, vy, 0.0]),
        "base_ang_vel": np.array([0.0, 0.0, dth]),
    }
    spatial |= {k: obs[k] for k in ("joint_pos", "joint_vel", "torque", "time")}
    return spatial


def test_constrained_to_the_plane_the_spatial_model_and_dsc_are_the_planar_ones() -> None:
    """The planar robot built as a spatial one: ``J*`` (x, y rows), ``H*`` and ``c*`` equal the planar
    ``J0, B0, V0`` and the spatial DSC with the planar gains (30) and no null-space term gives the
    planar DSC's voltages (its ``neural=False`` ablation: the spatial DSC has no neural terms), over
    3 s of the planar episode it drives. Measured: the float32 actions identical; required within
    1e-7 (a 10% change of ``gamma3`` moves them by 3e-5)."""
    planar_env = FreeFloatingArmEnv(duration=5.0)
    model = planar_env.nominal_model
    plant = SpatialPlant(planar_as_spatial(model.robot, model.motor))
    planar_dsc = DSCController(model, options=DSCOptions(neural=False), backend="numpy")
    spatial_dsc = SpatialDSC(
        plant, model.max_voltage, model.dt, gains=SpatialDSCGains(k2=3.0, k3=2.0, gamma3=1.0, d_null=0.0)
    )
    obs, _ = planar_env.reset(seed=0)
    for _ in range(300):
        s = spatial_observation(obs)
        qpos = np.concatenate((s["base_pos"], s["base_quat"], s["joint_pos"]))
        qvel = np.concatenate((s["base_vel"], s["base_ang_vel"], s["joint_vel"]))
        g = generalized(plant, qpos, qvel)
        g_planar = np.concatenate((obs["base_pose"], obs["joint_pos"]))[None]
        b0, j0, v0 = model.generalized(g_planar, np.concatenate((obs["base_vel"], obs["joint_vel"]))[None])
        np.testing.assert_allclose(g.jacobian[:2], j0[0], rtol=1e-9, atol=1e-12)
        assert np.max(np.abs(g.jacobian[2])) < 1e-12
        np.testing.assert_allclose(g.inertia, b0[0], rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(g.bias, v0[0], rtol=1e-9, atol=1e-9)
        planar_action, _ = planar_dsc.predict(obs)
        spatial_action, _ = spatial_dsc.predict(s)
        np.testing.assert_allclose(spatial_action, planar_action, rtol=0, atol=1e-7)
        obs, _, terminated, _, _ = planar_env.step(planar_action)
        assert not terminated
