"""The payload grasp (ffarm.physics.payload and the ``payload`` argument): momentum of robot +
payload through the capture, the combined link against an independent Lagrangian, a zero-mass
payload against no payload, seeded draws, the single env against the vector env, the checkers."""

from __future__ import annotations

import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env as gym_check_env
from symbolic import lagrangian_model

import ffarm  # noqa: F401  (registers the scenarios)
from ffarm.environments.registration import load_scenario
from ffarm.environments.wrappers import FlatObservation
from ffarm.physics import plant
from ffarm.physics.payload import Payload, PayloadSpec, capture, combined_robot
from ffarm.physics.plant import TRUE_PARAMS

ROBOT = TRUE_PARAMS.robot
PAYLOADS = [Payload(1.5, 0.2, 0.1), Payload(0.4, 0.0, 0.0), Payload(2.0, 0.05, 0.3)]
SPEC = {"capture_time": 0.5, "mass": [0.5, 1.5], "offset": [0.1, 0.2], "radius": [0.05, 0.1]}
ENV_ID = "FreeFloatingArmPayload-v0"


def random_states(n: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return np.concatenate(
        [rng.uniform(-np.pi, np.pi, (n, 5)), rng.normal(0.0, 2.0, (n, 5)), rng.normal(0.0, 1.0, (n, 2))], axis=1
    )


def payload_kinematics(robot, payload: Payload, g: np.ndarray, dg: np.ndarray):
    """The payload centre's position and velocity and its angular rate (link 2's), from the end-effector
    (not from :func:`combined_robot`)."""
    phi2 = g[..., 2] + np.pi / 2 + g[..., 3] + g[..., 4]
    rate = dg[..., 2] + dg[..., 3] + dg[..., 4]
    along = np.stack([np.cos(phi2), np.sin(phi2)], axis=-1)
    across = np.stack([-np.sin(phi2), np.cos(phi2)], axis=-1)
    position = plant.ee_position(robot, g) + payload.offset * along
    velocity = plant.ee_velocity(robot, g, dg) + payload.offset * rate[..., None] * across
    return position, velocity, rate


def momentum_with_payload(robot, payload: Payload, g: np.ndarray, dg: np.ndarray) -> np.ndarray:
    """Linear and angular momentum (about the origin) of the robot plus a payload moving with link 2."""
    position, velocity, rate = payload_kinematics(robot, payload, g, dg)
    linear = payload.mass * velocity
    angular = (
        payload.mass * (position[..., 0] * velocity[..., 1] - position[..., 1] * velocity[..., 0])
        + payload.inertia * rate
    )
    return plant.momentum(robot, g, dg) + np.concatenate([linear, angular[..., None]], axis=-1)


# ---------------------------------------------------------------------------------------------
# The pure functions


@pytest.mark.parametrize("payload", PAYLOADS, ids=str)
def test_capture_conserves_linear_and_angular_momentum_of_robot_and_payload(payload):
    s = random_states(40, seed=1)
    after, s_after = capture(ROBOT, payload, s)
    g, dg_before, dg_after = s[:, :5], s[:, 5:10], s_after[:, 5:10]
    before = plant.momentum(ROBOT, g, dg_before)  # the payload is at rest: it has none
    np.testing.assert_allclose(momentum_with_payload(ROBOT, payload, g, dg_after), before, rtol=1e-12, atol=1e-11)
    # the combined link's
    np.testing.assert_allclose(plant.momentum(after, g, dg_after), before, rtol=1e-12, atol=1e-11)
    assert np.all(np.abs(dg_after - dg_before).max(axis=1) > 1e-3)  # the velocities jump ...
    np.testing.assert_array_equal(s_after[:, :5], s[:, :5])  # ... the positions and currents do not
    np.testing.assert_array_equal(s_after[:, 10:], s[:, 10:])
    # An inelastic grasp loses kinetic energy.
    assert np.all(plant.kinetic_energy(after, g, dg_after) < plant.kinetic_energy(ROBOT, g, dg_before))


@pytest.mark.parametrize("payload", PAYLOADS, ids=str)
def test_combined_link_matches_the_lagrangian_of_robot_plus_payload(payload):
    """The plant with the combined link 2 (after the capture) against tests/symbolic.py's Lagrangian
    of four bodies: the robot and a sphere held ``offset`` beyond the end-effector."""
    model = lagrangian_model(ROBOT, (payload.mass, payload.offset, payload.inertia))
    after = combined_robot(ROBOT, payload)
    assert after.a2 + after.b2 == pytest.approx(ROBOT.a2 + ROBOT.b2, rel=1e-15)  # the end-effector stays
    s = random_states(12, seed=2)
    for g, dg in zip(s[:, :5], s[:, 5:10]):
        m, c, jac = model(g, dg)
        np.testing.assert_allclose(plant.mass_matrix(after, g), m, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(plant.coriolis(after, g, dg), c, rtol=1e-10, atol=1e-10)
        np.testing.assert_allclose(plant.ee_jacobian(after, g), jac, rtol=1e-12, atol=1e-12)


def test_zero_mass_payload_changes_nothing():
    s = random_states(5, seed=3)
    after, s_after = capture(ROBOT, Payload(0.0, 0.2, 0.1), s)
    assert after is ROBOT and s_after is s


def test_spec_draws_within_its_ranges_and_fixed_values_draw_nothing():
    spec = PayloadSpec(**SPEC)
    rng = np.random.default_rng(4)
    draws = [spec.draw(rng) for _ in range(200)]
    for name, (low, high) in (("mass", spec.mass), ("offset", spec.offset), ("radius", spec.radius)):
        values = np.array([getattr(p, name) for p in draws])
        assert low <= values.min() < low + 0.1 * (high - low) and high - 0.1 * (high - low) < values.max() <= high, name
    fixed = PayloadSpec(capture_time=1.0, mass=1.0, offset=0.1)
    state = rng.bit_generator.state
    assert fixed.draw(rng) == Payload(1.0, 0.1, 0.0) and rng.bit_generator.state == state and not fixed.random
    assert PayloadSpec(capture_time=10.0, mass=1.0).capture_step(0.01) == 1000
    assert PayloadSpec(capture_time=0.015, mass=1.0).capture_step(0.01) == 2  # the next period boundary


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"payload": {"mass": 1.0}}, "needs capture_time"),
        ({"payload": {"capture_time": 1.0, "mass": 1.0, "size": 2}}, "unknown keys"),
        ({"payload": {"capture_time": -1.0, "mass": 1.0}}, "capture_time"),
        ({"payload": {"capture_time": 1.0, "mass": [2.0, 1.0]}}, "low <= high"),
        ({"payload": {"capture_time": 1.0, "mass": [0.0, 1.0, 2.0]}}, r"number or \[low, high\]"),
        ({"payload": {"capture_time": 1.0, "mass": -0.5}}, "payload mass"),
        ({"payload": {"capture_time": 1.0, "mass": 1.0, "offset": 5.0}}, "payload offset"),
        ({"payload": {"capture_time": 40.0, "mass": 1.0}}, "within the episode"),
        ({"payload": {"capture_time": 1.0, "mass": 20.0, "offset": 0.5}}, "mass \\* offset"),
        ({"payload": "heavy"}, "payload must be None or a table"),
    ],
)
def test_bad_payload_arguments_raise_clear_errors(kwargs, message):
    with pytest.raises(ValueError, match=message):
        gym.make("FreeFloatingArm-v0", **kwargs)


# ---------------------------------------------------------------------------------------------
# In the environments


def run(env_kwargs: dict, seed: int, n_steps: int, options: dict | None = None, action_seed: int = 0):
    """Observations, rewards and info momenta of ``n_steps`` random actions from ``reset(seed)``."""
    env = gym.make("FreeFloatingArm-v0", **env_kwargs).unwrapped
    rng = np.random.default_rng(action_seed)
    obs, info = env.reset(seed=seed, options=options)
    record = [np.concatenate([*obs.values(), [0.0]])]
    momenta = [info["momentum"]]
    for _ in range(n_steps):
        obs, reward, terminated, truncated, info = env.step(rng.uniform(-0.3, 0.3, size=2))
        record.append(np.concatenate([*obs.values(), [reward]]))
        momenta.append(info["momentum"])
    return env, record, np.array(momenta)


def test_env_conserves_momentum_through_the_capture():
    """From a start with momentum, info['momentum'] (robot + payload once grasped) stays constant to
    integrator accuracy through the capture, while the robot's own share changes."""
    start = plant.initial_state(np.array([0.0, 0.0, 0.0, -2.0, 2.0]), np.array([0.05, -0.02, 0.2, 0.3, -0.4]))
    env, _, momenta = run(
        {"payload": {"capture_time": 0.3, "mass": 1.2, "offset": 0.15, "radius": 0.08}}, 0, 60, options={"state": start}
    )
    np.testing.assert_allclose(momenta, np.broadcast_to(momenta[0], momenta.shape), rtol=0, atol=1e-9)
    assert np.abs(momenta[0]).min() > 0.05
    s = env.state
    robot_alone = plant.momentum(TRUE_PARAMS.robot, s[:5], s[5:10])
    assert np.abs(robot_alone - momenta[-1]).max() > 0.01  # the payload now carries part of it
    assert env.plant_params.robot == combined_robot(TRUE_PARAMS.robot, env.payload)
    np.testing.assert_allclose(
        momentum_with_payload(TRUE_PARAMS.robot, env.payload, s[:5], s[5:10]), momenta[-1], rtol=0, atol=1e-9
    )


def test_capture_changes_the_run_from_its_capture_step_on():
    spec = {"capture_time": 0.5, "mass": 1.0, "offset": 0.1, "radius": 0.05}
    _, with_payload, _ = run({"payload": spec}, 0, 80)
    _, without, _ = run({}, 0, 80)
    k = 50  # the observation at t = 0.5 s is the last before the grasp
    np.testing.assert_array_equal(np.array(with_payload[: k + 1]), np.array(without[: k + 1]))
    assert np.abs(with_payload[k + 1] - without[k + 1]).max() > 1e-3


@pytest.mark.parametrize(
    "scenario", [{}, {"param_spread": 0.2, "joint_angle_noise": 0.2, "obs_noise": 0.01}], ids=["paper", "randomized"]
)
def test_zero_mass_payload_gives_exactly_the_run_without_capture(scenario):
    """A zero-mass payload (offset and radius still drawn) leaves every number of the episode as is, also
    where the plant, the start and the sensor noise are drawn from the same seed."""
    spec = {"capture_time": 0.2, "mass": 0.0, "offset": [0.1, 0.2], "radius": [0.05, 0.1]}
    for seed in (0, 7):
        env, with_payload, m1 = run({**scenario, "payload": spec}, seed, 60)
        _, without, m2 = run(scenario, seed, 60)
        assert env.payload.mass == 0.0 and env.payload.offset > 0.0
        np.testing.assert_array_equal(np.array(with_payload), np.array(without))
        np.testing.assert_array_equal(m1, m2)


def test_seeded_draws_are_reproducible_and_differ_between_seeds():
    env = gym.make(ENV_ID).unwrapped
    drawn = []
    for seed in range(6):
        env.reset(seed=seed)
        drawn.append(env.payload)
        env.reset(seed=seed)
        assert env.payload == drawn[-1]
    assert len(set(drawn)) == len(drawn)
    env.reset()  # unseeded: the generator goes on, and so does the payload
    assert env.payload != drawn[-1]


def test_vector_env_equals_single_envs_through_the_capture_and_autoreset():
    """3 sub-environments over two short episodes with a grasp each, as SyncVectorEnv's single envs."""
    kwargs = {"payload": SPEC, "duration": 1.0, "max_episode_steps": 100}
    n = 3
    native = gym.make_vec(ENV_ID, num_envs=n, vectorization_mode="vector_entry_point", **kwargs)
    sync = gym.make_vec(ENV_ID, num_envs=n, vectorization_mode="sync", **kwargs)

    def numbers(obs: dict, info: dict, *flags: np.ndarray) -> np.ndarray:
        parts = [*(obs[key] for key in sorted(obs)), *flags, info["momentum"], info["tracking_error"]]
        return np.concatenate([np.ravel(part) for part in parts]).astype(float)

    def payloads() -> tuple[list, list]:
        return list(native.unwrapped.sim.payloads), [env.unwrapped.payload for env in sync.unwrapped.envs]

    np.testing.assert_array_equal(numbers(*native.reset(seed=3)), numbers(*sync.reset(seed=3)))
    first = payloads()
    assert first[0] == first[1] and len(set(first[0])) == n
    rng = np.random.default_rng(2)
    for k in range(230):  # the autoreset after step 100 and 201 draws new payloads
        actions = rng.uniform(-0.4, 0.4, size=(n, 2))
        (o1, *f1, i1), (o2, *f2, i2) = native.step(actions), sync.step(actions)
        np.testing.assert_array_equal(numbers(o1, i1, *f1), numbers(o2, i2, *f2), err_msg=f"step {k}")
    last = payloads()
    assert last[0] == last[1] and set(last[0]).isdisjoint(first[0])


def test_payload_scenario_passes_the_environment_checkers():
    from stable_baselines3.common.env_checker import check_env as sb3_check_env

    scenario = load_scenario("payload")
    assert scenario.id == ENV_ID and ENV_ID in gym.registry
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=".*infinity.*")  # unbounded measurements are intended
        gym_check_env(scenario.make().unwrapped, skip_render_check=True)
        gym_check_env(FlatObservation(scenario.make().unwrapped), skip_render_check=True)
        warnings.simplefilter("ignore")
        sb3_check_env(gym.make(ENV_ID).unwrapped, warn=True)
        sb3_check_env(FlatObservation(gym.make(ENV_ID).unwrapped), warn=True)
