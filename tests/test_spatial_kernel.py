"""The compiled spatial dynamics (:mod:`ffarm.physics.spatial.kernels`) against MuJoCo, the reference.

Tolerances (both sides are exact recursive algorithms, so only rounding separates them), with what
was measured (50 random states per variant, joint and base rates up to about 6 rad/s): the mass
matrix agrees to 1e-10 relative to its largest entry (measured 1.3e-15), the bias forces to 1e-10
(7e-14), the state derivative, accelerations included, to 1e-10 (5e-13: the light wrist makes ``M``
ill-conditioned); the end-effector, its Jacobian, the momentum and the centre of mass to 1e-11 or
1e-12 absolute; one period of the kernel and of the MuJoCo RK4 path (:meth:`SpatialPlant.step` with
``engine="mujoco"``) to 1e-12 relative; a 10-s open-loop trajectory to 1e-9 m at the end-effector
(1.4e-13 m) and 1e-8 in the state (6e-13); the environment over a 20-s closed-loop episode to
1e-12 (states 1e-14, end-effector 1.4e-14 m, rewards 1.1e-14); momentum is conserved to 1e-10
relative over 10 s; the integrator converges at fourth order (error ratio at halved step 20-22,
required > 12). For the 7- and the 6-joint robot, true and nominal parameters.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

pytest.importorskip("mujoco", reason="the spatial extra is not installed (pip install ffarm[spatial])")

from ffarm.physics.spatial import kernels
from ffarm.physics.spatial.params import spatial_preset
from ffarm.physics.spatial.plant import SpatialPlant

VARIANTS = [("true", 7), ("nominal", 7), ("true", 6), ("nominal", 6)]


def random_state(plant: SpatialPlant, rng: np.random.Generator, speed: float = 1.0) -> np.ndarray:
    return plant.state(
        rng.uniform(-2.0, 2.0, plant.n),
        base_pos=rng.uniform(-1.0, 1.0, 3),
        base_quat=rng.normal(size=4),
        qvel=speed * rng.normal(size=plant.nv),
        current=rng.normal(size=plant.n),
    )


def open_loop(t: float, n: int) -> np.ndarray:
    """A smooth voltage profile of up to 10 V that turns every joint back and forth (up to 8 rad/s)."""
    k = np.arange(1, n + 1)
    return 10.0 * np.sin(0.7 * k * t + k) * np.exp(-0.05 * t)


@pytest.mark.parametrize(("preset", "n"), VARIANTS)
def test_mass_matrix_bias_and_accelerations_match_mujoco(preset: str, n: int) -> None:
    plant = SpatialPlant(spatial_preset(preset, n))
    rng = np.random.default_rng(10_600 + n)
    worst = 0.0
    for _ in range(10):
        s = random_state(plant, rng, speed=2.0)
        s[3:7] *= 1.3  # not unit: RK4's stages see such quaternions, and both normalize them
        qpos, qvel, i = plant.split(s)
        M, c = kernels.dynamics(plant.P, qpos, qvel)
        M_mj, c_mj = plant.mass_matrix(qpos), plant.bias(qpos, qvel)
        assert np.abs(M - M_mj).max() < 1e-10 * np.abs(M_mj).max()
        assert np.abs(c - c_mj).max() < 1e-10 * max(1.0, np.abs(c_mj).max())
        u = rng.uniform(-40.0, 40.0, n)
        ds, ds_mj = kernels.derivative(plant.P, s, u), plant.derivative(s, u)
        assert np.abs(ds - ds_mj).max() < 1e-10 * np.abs(ds_mj).max()
        worst = max(worst, np.abs(ds - ds_mj).max() / np.abs(ds_mj).max())
    assert worst > 0.0 or n == 0  # two algorithms: they differ in rounding, which the bound allows


@pytest.mark.parametrize(("preset", "n"), VARIANTS)
def test_tip_jacobian_momentum_and_centre_of_mass_match_mujoco(preset: str, n: int) -> None:
    plant = SpatialPlant(spatial_preset(preset, n))
    rng = np.random.default_rng(10_700 + n)
    for _ in range(5):
        s = random_state(plant, rng)
        qpos, qvel, _ = plant.split(s)
        measured = kernels.measure_state(plant.P, s)
        ee_pos, ee_vel = plant.tip(s)
        p, angular = plant.momentum(s)
        assert np.abs(measured[:3] - ee_pos).max() < 1e-12 and np.abs(measured[3:6] - ee_vel).max() < 1e-12
        assert np.abs(measured[6:9] - p).max() < 1e-11 and np.abs(measured[9:12] - angular).max() < 1e-11
        assert np.abs(measured[12:15] - plant.centre_of_mass(s)).max() < 1e-12
        assert np.abs(kernels.tip_jacobian(plant.P, qpos) - plant.tip_jacobian(qpos)).max() < 1e-12


@pytest.mark.parametrize("n", [7, 6])
def test_one_period_and_ten_seconds_match_the_mujoco_rk4_path(n: int) -> None:
    plant = SpatialPlant(spatial_preset("true", n))
    rng = np.random.default_rng(10_800 + n)
    s = random_state(plant, rng)
    u = rng.uniform(-40.0, 40.0, n)
    for project in (False, True):
        kernel, mj = plant.step(s, u, 0.01, 4, project), plant.step(s, u, 0.01, 4, project, engine="mujoco")
        assert np.abs(kernel - mj).max() < 1e-12 * max(1.0, np.abs(mj).max())
    s0 = plant.state(np.array([0.0, 0.6, 0.0, -1.5, 0.0, 0.6, 0.0])[:n])
    s_kernel, s_mj = s0.copy(), s0.copy()
    for k in range(1000):
        s_kernel = plant.step(s_kernel, open_loop(k * 0.01, n), 0.01, 4)
        s_mj = plant.step(s_mj, open_loop(k * 0.01, n), 0.01, 4, engine="mujoco")
    assert np.abs(plant.split(s_mj)[0][7:] - s0[7 : plant.nq]).max() > 0.5  # the arm really moved
    assert np.linalg.norm(plant.tip(s_kernel)[0] - plant.tip(s_mj)[0]) < 1e-9
    assert np.abs(s_kernel - s_mj).max() < 1e-8


@pytest.mark.parametrize("n", [7, 6])
def test_momentum_is_conserved_and_the_centre_of_mass_drifts_uniformly(n: int) -> None:
    plant = SpatialPlant(spatial_preset("true", n))
    rng = np.random.default_rng(10_900 + n)
    s = random_state(plant, rng, speed=0.3)
    start = kernels.measure_state(plant.P, s)
    for _ in range(1000):  # 10 s of piecewise-constant random voltages
        s = kernels.advance(plant.P, s, rng.uniform(-40.0, 40.0, n), 0.01, 4, True)
    end = kernels.measure_state(plant.P, s)
    assert np.linalg.norm(end[6:12] - start[6:12]) < 1e-10 * max(1.0, np.linalg.norm(start[6:12]))
    assert np.linalg.norm(end[12:] - (start[12:] + 10.0 * start[6:9] / plant.total_mass)) < 1e-10
    assert abs(np.linalg.norm(s[3:7]) - 1.0) < 1e-14
    unprojected = kernels.advance(plant.P, s, np.full(n, 40.0), 0.01, 1, False)
    drift = np.abs(kernels.measure_state(plant.P, unprojected)[6:12] - end[6:12]).max()
    assert drift > 1e-13  # without the projection RK4 does not conserve it exactly: the projection is what does


@pytest.mark.parametrize("n", [7, 6])
def test_rk4_converges_at_fourth_order(n: int) -> None:
    plant = SpatialPlant(spatial_preset("true", n))
    s0 = random_state(plant, np.random.default_rng(11_000 + n), speed=1.0)
    u = np.linspace(-60.0, 60.0, n)

    def run(substeps: int) -> np.ndarray:
        s = s0.copy()
        for _ in range(20):
            s = kernels.advance(plant.P, s, u, 0.01, substeps, True)
        return s

    reference = run(64)
    errors = [np.abs(run(m) - reference).max() for m in (1, 2, 4)]
    ratios = [errors[0] / errors[1], errors[1] / errors[2]]
    assert min(ratios) > 12.0, (errors, ratios)


def test_parameters_are_data_and_rows_hold_their_own() -> None:
    """A payload on the last link changes the kernel's dynamics as it changes MuJoCo's; rows of a batch
    with different parameters each step as their own plant does, bit for bit."""
    params = spatial_preset("true", 7)
    last = params.robot.links[-1]
    heavy = dataclasses.replace(
        params,
        robot=dataclasses.replace(params.robot, links=(*params.robot.links[:-1], dataclasses.replace(last, mass=6.0))),
    )
    plants = [SpatialPlant(params), SpatialPlant(heavy)]
    rng = np.random.default_rng(11_100)
    from ffarm.environments.spatial_batch import (
        AUX_MOMENTUM,
        STEP_BAD_ACTION,
        STEP_OK,
        SpatialBatch,
        step_parallel,
        step_serial,
    )
    from ffarm.tasks.spatial import Circle3D

    settings = dict(max_voltage=40.0, dt=0.01, substeps=4, max_rate=1e3, max_current=1e3, max_steps=10.0)
    settings.update(max_tracking_error=10.0, error_weight=1.0, voltage_weight=0.01)
    batch = SpatialBatch([params, heavy, params], 3, Circle3D(), settings)
    S = np.stack([random_state(plants[0], rng) for _ in range(3)])
    batch.reset_rows(np.arange(3), S)
    actions = rng.uniform(-1.0, 1.0, (3, 7))
    active = np.array([True, True, False])
    assert batch.step(actions, active) == STEP_OK
    for i in range(2):
        alone = kernels.advance(plants[i].P, S[i], actions[i] * 40.0, 0.01, 4, True)
        measured = kernels.measure_state(plants[i].P, alone)
        assert np.array_equal(batch.S[i], alone) and np.array_equal(batch.obs[i, :6], measured[:6])
        assert np.array_equal(batch.aux[i, AUX_MOMENTUM : AUX_MOMENTUM + 6], measured[6:12])
        mj = plants[i].step(S[i], actions[i] * 40.0, 0.01, 4, engine="mujoco")
        assert np.abs(batch.S[i] - mj).max() < 1e-12 * np.abs(mj).max()
    assert np.array_equal(batch.S[2], S[2]) and list(batch.steps) == [1, 1, 0]  # an inactive row is not stepped
    assert np.abs(batch.S[0] - batch.S[1]).max() > 1e-3  # the payload matters
    copies = [(batch.S.copy(), batch.steps.copy(), batch.obs.copy(), batch.aux.copy()) for _ in range(2)]
    for kernel, (S2, steps, obs, aux), threads in zip((step_serial, step_parallel), copies, (1, 2)):
        codes = np.zeros(3, np.int8)
        kernel(batch.P, S2, steps, actions, np.ones(3, bool), batch.table, batch.cfg, obs, aux, codes, threads)
    assert all(np.array_equal(a, b) for a, b in zip(copies[0], copies[1]))  # serial and threaded: the same numbers
    for _ in range(12):  # past the 10-step horizon's table: it is extended
        assert batch.step(actions * 0.0) == STEP_OK
    assert list(batch.steps) == [13, 13, 12] and len(batch.table) > 14
    assert np.array_equal(batch.obs[2, 6:9], Circle3D()(12 * 0.01)[0])  # the target at step 12
    nan = actions.copy()
    nan[2, 0] = np.nan
    assert batch.step(nan) == STEP_BAD_ACTION and list(batch.steps) == [13, 13, 12]  # refused, nothing done


def test_bad_parameters_raise_clear_errors() -> None:
    with pytest.raises(TypeError, match=r"params must be a SpatialPlantParams"):
        kernels.pack_params("true")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match=r"engine must be 'kernel' or 'mujoco'"):
        plant = SpatialPlant(spatial_preset("true", 6))
        plant.step(plant.state(np.zeros(6)), np.zeros(6), 0.01, engine="numpy")
    with pytest.raises(ValueError, match=r"s and voltage must have 31 and 6 entries, got \(34,\), \(6,\)"):
        plant.step(np.zeros(34), np.zeros(6), 0.01)  # the compiled kernel reads what it is given: checked before


@pytest.mark.parametrize("n", [7, 6])
def test_the_env_steps_as_the_mujoco_plant_did(n: int) -> None:
    """A 20-s closed-loop episode of the env (the spatial DSC), its actions replayed through the MuJoCo RK4
    path, the end-effector and momentum from MuJoCo: the env's states, observations and rewards are the old
    env's to rounding (measured: states 1e-14, end-effector 1.4e-14 m, rewards 1.1e-14, momentum 5e-14)."""
    from ffarm.control.spatial import make_spatial_baseline
    from ffarm.environments.spatial import FreeFloatingArm3DEnv

    env = FreeFloatingArm3DEnv(n_joints=n)
    policy = make_spatial_baseline("dsc", env)
    obs, _ = env.reset(seed=20_010)
    plant, s = env.plant, env.state.copy()
    for k in range(env.max_steps):
        action = np.asarray(policy.predict(obs)[0], dtype=float)
        obs, reward, terminated, truncated, info = env.step(action)
        clipped = np.clip(action, -1.0, 1.0)
        s = plant.step(s, clipped * env.max_voltage, env.dt, env.substeps, engine="mujoco")
        tip = plant.tip(s)
        error = np.linalg.norm(tip[0] - env.trajectory((k + 1) * env.dt)[0])
        assert np.abs(env.state - s).max() < 1e-12
        assert np.abs(obs["ee_pos"] - tip[0]).max() < 1e-12 and np.abs(obs["ee_vel"] - tip[1]).max() < 1e-11
        assert np.abs(info["momentum"] - np.concatenate(plant.momentum(s))).max() < 1e-11
        assert abs(reward - (-min(error, 1.5) - 0.01 * float(clipped @ clipped))) < 1e-12
        qpos, qvel, current = plant.split(s)
        target = env.trajectory((k + 1) * env.dt)
        expected = {"base_pos": qpos[:3], "base_quat": qpos[3:7], "base_vel": qvel[:3], "base_ang_vel": qvel[3:6]}
        expected.update(joint_pos=qpos[7:], joint_vel=qvel[6:], torque=plant.torque(current))
        expected.update(target_pos=target[0], target_vel=target[1], target_acc=target[2], time=[(k + 1) * env.dt])
        assert all(np.abs(obs[key] - value).max() < 1e-11 for key, value in expected.items())
        assert not terminated
    assert truncated and info["tracking_error"] < 2e-3  # the DSC tracked the circle: a real closed loop


def test_the_envs_step_without_mujoco(monkeypatch: pytest.MonkeyPatch) -> None:
    """Stepping and resetting the single and the vector env call no MuJoCo function: the kernel does it all."""
    import gymnasium as gym
    import mujoco

    import ffarm  # noqa: F401  (registers the ids)

    single = gym.make("FreeFloatingArm3D-v0")
    vector = gym.make_vec("FreeFloatingArm3D-v0", num_envs=3, vectorization_mode="vector_entry_point")
    single.reset(seed=20_070)
    vector.reset(seed=20_070)

    def refuse(*args: object) -> None:
        raise AssertionError("MuJoCo called on the step path")

    for name in ("mj_forward", "mj_step", "mj_fullM", "mj_jacSite", "mj_subtreeVel"):
        monkeypatch.setattr(mujoco, name, refuse)
    for _ in range(5):
        single.step(np.full(7, 0.3))
        vector.step(np.full((3, 7), 0.3))
    single.reset(seed=20_071)
    vector.reset(seed=20_071)
