"""``FreeFloatingArm3D-v0``: the Gymnasium and SB3 checkers, the docstring's tables, the reward rule, the task."""

from __future__ import annotations

import re

import gymnasium as gym
import numpy as np
import pytest

pytest.importorskip("mujoco", reason="the spatial extra is not installed (pip install ffarm[spatial])")

import ffarm  # noqa: F401  (registers the ids)
from ffarm.environments.registration import SPATIAL_ID
from ffarm.environments.spatial import HOME_7, FreeFloatingArm3DEnv, observation_sizes
from ffarm.physics.layout import RUNAWAY, TRACKING_BOUND
from ffarm.tasks.spatial import Circle3D


@pytest.mark.parametrize("n", [7, 6])
def test_gymnasium_and_sb3_env_checkers_pass(n: int) -> None:
    from gymnasium.utils.env_checker import check_env

    check_env(gym.make(SPATIAL_ID, n_joints=n, render_mode="rgb_array").unwrapped, skip_render_check=False)
    sb3_checker = pytest.importorskip("stable_baselines3.common.env_checker")
    sb3_checker.check_env(FreeFloatingArm3DEnv(n_joints=n), warn=True)


def test_registered_with_its_episode_length() -> None:
    env = gym.make(SPATIAL_ID)
    assert env.spec is not None and env.spec.max_episode_steps == 2000 == env.unwrapped.max_steps
    obs, info = env.reset(seed=20_000)
    assert env.action_space.shape == (7,) and obs["joint_pos"].shape == (7,)
    assert set(info) == {
        "voltage",
        "action_clipped",
        "tracking_error",
        "momentum",
        "reward_tracking",
        "reward_voltage",
        "reward_termination",
        "time",
        "termination_code",
    }
    _, _, _, _, step_info = env.step(env.action_space.sample())
    assert set(step_info) == set(info)


def _table(doc: str, header: str) -> list[list[str]]:
    section = doc.split(header, 1)[1].split("##", 1)[0]
    rows = [line.strip().strip("|").split("|") for line in section.splitlines() if line.strip().startswith("|")]
    return [[cell.strip() for cell in row] for row in rows[2:]]


def test_docstring_tables_are_the_code() -> None:
    doc = FreeFloatingArm3DEnv.__doc__ or ""
    rows = _table(doc, "## Observation Space")
    sizes = {key: 7 if size == "n" else int(size) for key, size, *_ in rows}
    assert sizes == observation_sizes(7)
    env = FreeFloatingArm3DEnv()
    assert {key: box.shape[0] for key, box in env.observation_space.spaces.items()} == sizes
    arguments = {row[0]: row[1] for row in _table(doc, "## Arguments")}
    import inspect

    signature = inspect.signature(FreeFloatingArm3DEnv.__init__).parameters
    assert set(arguments) == set(signature) - {"self"}
    for name, default in arguments.items():
        value = signature[name].default
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            assert float(default) == value, name
        elif value is None:
            assert default in ("None", "HOME_7"), name
        else:
            assert default == f'"{value}"', name


def test_failing_pays_for_the_rest_of_the_horizon() -> None:
    """Full voltage in alternating directions runs away; its return is below the zero policy's,
    and its last reward holds the charge for every period not run."""
    zero, bang = (FreeFloatingArm3DEnv(duration=3.0, max_tracking_error=0.5) for _ in range(2))
    zero.reset(seed=20_001)
    bang.reset(seed=20_001)
    zero_return = sum(zero.step(np.zeros(7))[1] for _ in range(zero.max_steps))
    bang_return, terminated, info = 0.0, False, {}
    sign = np.array([1.0, -1.0, 1.0, -1.0, 1.0, -1.0, 1.0])
    while not terminated:
        _, reward, terminated, truncated, info = bang.step(sign)
        bang_return += reward
        assert not truncated
    assert info["termination_code"] in (RUNAWAY, TRACKING_BOUND)
    worst = bang.error_weight * bang.max_tracking_error + 7 * bang.voltage_weight
    assert info["reward_termination"] == pytest.approx(-worst * (bang.max_steps - bang.steps))
    assert bang.steps < bang.max_steps and bang_return < zero_return < 0.0


def test_momentum_stays_zero_and_episodes_repeat_from_their_seed() -> None:
    env = FreeFloatingArm3DEnv(joint_angle_noise=0.2, duration=1.0)
    rng = np.random.default_rng(10_500)
    actions = rng.uniform(-0.05, 0.05, (env.max_steps, 7))
    runs = []
    for _ in range(2):
        obs, info = env.reset(seed=20_002)
        trace = [obs["joint_pos"]]
        for action in actions:
            obs, _, terminated, truncated, info = env.step(action)
            trace.append(obs["ee_pos"])
            assert np.abs(info["momentum"]).max() < 1e-9 and not terminated
        assert truncated
        runs.append(np.concatenate(trace))
    assert np.array_equal(runs[0], runs[1])
    other = env.reset(seed=20_003)[0]["joint_pos"]
    assert np.abs(other - runs[0][:7]).max() > 1e-3 and np.abs(other - np.array(HOME_7)).max() <= 0.2


@pytest.mark.parametrize("n", [7, 6])
def test_the_circle_is_reachable(n: int) -> None:
    """Damped least-squares inverse kinematics (base held at its start) reaches 24 points of the
    circle to 1e-6 m, for the true and the nominal arm, from the start pose."""
    for preset in ("true", "nominal"):
        env = FreeFloatingArm3DEnv(n_joints=n, true_params=preset)
        plant = env.plant
        s = env.reset(seed=20_004)[0]
        state = env.state.copy()
        start_error = np.linalg.norm(s["ee_pos"] - s["target_pos"])
        assert 0.1 < start_error < 0.5  # a first transient, as on the planar task
        for t in np.linspace(0.0, 2 * np.pi / env.trajectory.omega, 24, endpoint=False):
            target = env.trajectory(t)[0]
            for _ in range(200):
                error = target - plant.tip(state)[0]
                if np.linalg.norm(error) < 1e-7:
                    break
                J = plant.tip_jacobian(state[: plant.nq])[:, 6:]
                state[7 : plant.nq] += J.T @ np.linalg.solve(J @ J.T + 1e-4 * np.eye(3), error)
            assert np.linalg.norm(target - plant.tip(state)[0]) < 1e-6, (preset, t)


def test_render_draws_the_robot() -> None:
    env = FreeFloatingArm3DEnv(render_mode="rgb_array")
    env.reset(seed=20_005)
    frame = env.render()
    assert frame is not None and frame.shape == (360, 480, 3) and frame.dtype == np.uint8
    for _ in range(30):
        assert not env.step(np.full(7, 0.2))[2]
    moved = env.render()
    assert moved is not None and np.abs(moved.astype(int) - frame.astype(int)).sum() > 0
    assert len(np.unique(frame.reshape(-1, 3), axis=0)) > 20  # not a blank image
    env.close()


def test_bad_arguments_and_actions_raise_clear_errors() -> None:
    env = FreeFloatingArm3DEnv()
    env.reset(seed=20_006)
    with pytest.raises(ValueError, match=r"action must be real numbers of shape \(7,\)"):
        env.step(np.zeros(6))
    with pytest.raises(ValueError, match=r"action must be finite"):
        env.step(np.full(7, np.nan))
    with pytest.raises(TypeError, match=r"action must be real numbers"):
        env.step("up")
    with pytest.raises(ValueError, match=r"n_joints must be one of \(6, 7\)"):
        FreeFloatingArm3DEnv(n_joints=3)
    with pytest.raises(ValueError, match=r"true_params has 7 joints but n_joints is 6"):
        FreeFloatingArm3DEnv(n_joints=6, true_params=env.true_params)
    with pytest.raises(ValueError, match=r"dt must be a positive finite number"):
        FreeFloatingArm3DEnv(dt=0.0)
    with pytest.raises(ValueError, match=r"Circle3D.axis1 and axis2 must be independent"):
        Circle3D(axis1=(1.0, 0.0, 0.0), axis2=(2.0, 0.0, 0.0))
    assert re.search("render_mode must be None", str(pytest.raises(ValueError, FreeFloatingArm3DEnv, "human").value))


def test_controllers_get_the_nominal_model_only() -> None:
    env = FreeFloatingArm3DEnv()
    env.reset(seed=20_009)
    nominal, true = env.nominal_plant, env.plant
    assert nominal.params == env.nominal_params != env.true_params == true.params
    qpos = env.state[: true.nq]
    M_true, M_nominal = true.mass_matrix(qpos), nominal.mass_matrix(qpos)
    assert np.abs(M_nominal - M_true).max() > 0.05 * np.abs(M_true).max()  # a real model error
    assert np.linalg.norm(nominal.tip(env.state)[0] - true.tip(env.state)[0]) > 0.02  # lengths 5% long


def test_gymnasium_vectorizes_it() -> None:
    """Gymnasium's synchronous vector env runs it (the native one: tests/test_spatial_vector_env.py)."""
    envs = gym.make_vec(SPATIAL_ID, num_envs=2, vectorization_mode="sync", n_joints=6)
    obs, _ = envs.reset(seed=[20_007, 20_008])
    assert obs["joint_pos"].shape == (2, 6)
    obs, reward, terminated, truncated, info = envs.step(np.zeros((2, 6), dtype=np.float32))
    assert reward.shape == (2,) and not terminated.any() and info["momentum"].shape == (2, 6)
    envs.close()


def test_circle_derivatives_are_consistent() -> None:
    circle = Circle3D(center=(0.1, 0.2, 0.3), radius=0.2, omega=0.7, axis1=(1.0, 1.0, 0.0), axis2=(0.0, 0.0, 1.0))
    t, h = np.linspace(0.0, 5.0, 11), 1e-5
    pos, vel, acc = circle(t)
    assert np.allclose((circle(t + h)[0] - circle(t - h)[0]) / (2 * h), vel, atol=1e-8)
    assert np.allclose((circle(t + h)[1] - circle(t - h)[1]) / (2 * h), acc, atol=1e-8)
    assert np.allclose(np.linalg.norm(pos - np.array(circle.center), axis=-1), 0.2)


def test_docs_environment_paragraph_is_the_code() -> None:
    """The numbers of docs/model.md section 9's environment paragraph are the defaults."""
    from pathlib import Path

    from ffarm.physics.spatial.params import NOMINAL_FACTORS

    text = " ".join((Path(__file__).parents[1] / "docs" / "model.md").read_text().split("## 9.", 1)[1].split())
    env, circle = FreeFloatingArm3DEnv(), Circle3D()
    assert f"`max_voltage` = {env.max_voltage:.0f} V" in text and f"{env.max_rate:.0f} rad/s runaway bound" in text
    assert (
        f"{env.duration:.0f}-s episodes at {1 / env.dt:.0f} Hz" in text
        and f"`max_episode_steps = {env.max_steps}`" in text
    )
    assert f"radius {circle.radius} m at {circle.omega} rad/s about (0.6, 0, 1.0) m" in text
    assert circle.center == (0.6, 0.0, 1.0) and circle(0.0)[0][2] == pytest.approx(1.0 + circle.radius)  # its top
    assert "$q = (0, 0.6, 0, -1.5, 0, 0.6, 0)$" in text and HOME_7 == (0.0, 0.6, 0.0, -1.5, 0.0, 0.6, 0.0)
    assert NOMINAL_FACTORS == {"base_mass": 0.9, "link_mass": 1.1, "link_inertia": 0.8, "length": 1.05}
    assert "10% low, the links' masses 10% high, their inertias 20% low and every length" in text
    assert "5% long" in text
