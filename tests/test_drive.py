"""The current-limiting motor drive (``current_limit``, ffarm.physics.plant.drive_voltage): the
current stays within the limit, the kernels honour it as the numpy reference does, and a limit
that never binds changes no number of any shipped scenario."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import ffarm  # noqa: F401  (registers the scenarios)
from ffarm.control import make_baseline
from ffarm.environments.registration import load_scenario
from ffarm.physics import kernels, plant
from ffarm.physics.plant import IDEAL_DRIVE, MAXON_RE30_48V, TRUE_PARAMS, Drive

LIMIT, SUPPLY = MAXON_RE30_48V.current_limit, MAXON_RE30_48V.supply  # A, V: a real motor class's


def run(env, actions, seed: int = 0) -> tuple[np.ndarray, list]:
    """Currents (A) after each step, and the steps' (obs, reward, info)."""
    env.reset(seed=seed)
    currents, steps = [], []
    for action in actions:
        obs, reward, terminated, truncated, info = env.step(action)
        currents.append(env.unwrapped.state[10:12])
        steps.append((obs, reward, info))
        if terminated or truncated:
            break
    return np.array(currents), steps


@pytest.mark.parametrize("action", [(1.0, -1.0), (-1.0, 1.0), (1.0, 1.0)])
def test_current_never_exceeds_the_limit_under_a_saturating_action(action):
    actions = np.tile(action, (300, 1))
    limited, _ = run(gym.make("FreeFloatingArm-v0", current_limit=LIMIT, max_voltage=SUPPLY), actions)
    free, _ = run(gym.make("FreeFloatingArm-v0", max_voltage=SUPPLY), actions)
    assert np.abs(limited).max() <= LIMIT * (1 + 1e-12)
    assert np.abs(limited).max() >= 0.999 * LIMIT  # the drive does bind ...
    assert np.abs(free).max() > 3 * LIMIT  # ... where the ideal drive's current goes far beyond


def test_current_from_beyond_the_limit_decays_to_it():
    env = gym.make("FreeFloatingArm-v0", current_limit=LIMIT).unwrapped
    env.reset(
        options={"state": plant.initial_state(np.array([0.0, 0.0, 0.0, -2.0, 2.0]), current=np.array([10.0, -10.0]))}
    )
    currents = []
    for _ in range(100):
        env.step(np.array([1.0, -1.0]))
        currents.append(np.abs(env.state[10:12]).max())
    assert np.all(np.diff(currents) <= 0.0) and currents[-1] <= LIMIT * (1 + 1e-9)


def test_drive_voltage_keeps_the_resistive_voltage_within_the_limit_and_the_supply():
    motor, drive = TRUE_PARAMS.motor, MAXON_RE30_48V
    rng = np.random.default_rng(0)
    u, dq = rng.uniform(-100.0, 100.0, size=(1000, 2)), rng.uniform(-20.0, 20.0, size=(1000, 2))
    applied = plant.drive_voltage(motor, drive, u, dq)
    emf = motor.k_e * dq
    reachable = np.abs(emf) <= drive.supply - motor.R * LIMIT  # the window lies within the supply
    assert np.all(np.abs(applied - emf)[reachable] <= motor.R * LIMIT * (1 + 1e-15))
    assert np.all(np.abs(applied) <= drive.supply)
    free = (np.abs(u - emf) <= motor.R * LIMIT) & (np.abs(u) <= drive.supply)
    np.testing.assert_array_equal(applied[free], u[free])  # within every limit the command passes unchanged
    np.testing.assert_array_equal(plant.drive_voltage(motor, IDEAL_DRIVE, u, dq), u)


@pytest.mark.parametrize(
    "drive", [MAXON_RE30_48V, Drive(current_limit=0.5), IDEAL_DRIVE], ids=["limit and supply", "limit", "ideal"]
)
def test_kernels_honour_the_drive_as_the_numpy_reference(drive):
    rng = np.random.default_rng(1)
    n = 13
    g = rng.uniform(-np.pi, np.pi, size=(n, 5))
    S = np.concatenate([g, rng.normal(0.0, 3.0, size=(n, 5)), rng.uniform(-LIMIT, LIMIT, size=(n, 2))], axis=1)
    U = rng.uniform(-60.0, 60.0, size=(n, 2))
    P = np.tile(kernels.pack_params(TRUE_PARAMS), (n, 1))
    np.testing.assert_allclose(
        kernels.state_derivative(P, S, U, drive),
        plant.state_derivative(TRUE_PARAMS, S, U, drive),
        rtol=1e-12,
        atol=1e-10,
    )
    np.testing.assert_allclose(
        kernels.step_states(P, S, U, 0.01, 4, drive),
        plant.step(TRUE_PARAMS, S, U, 0.01, 4, drive),
        rtol=1e-11,
        atol=1e-11,
    )


def test_env_steps_as_the_numpy_reference_through_its_drive():
    env = gym.make("FreeFloatingArm-v0", current_limit=LIMIT, max_voltage=SUPPLY).unwrapped
    env.reset(seed=0)
    assert env.config.drive == MAXON_RE30_48V
    assert gym.make("FreeFloatingArm-v0").unwrapped.config.drive == IDEAL_DRIVE
    for action in np.random.default_rng(3).uniform(-1.0, 1.0, size=(50, 2)):
        s = env.state
        env.step(action)
        np.testing.assert_allclose(
            env.state, plant.step(TRUE_PARAMS, s, SUPPLY * action, 0.01, 4, env.config.drive), rtol=1e-12, atol=1e-12
        )


def test_vector_env_honours_the_limit_as_single_envs():
    n, actions = 3, np.random.default_rng(2).uniform(-1.0, 1.0, size=(120, 3, 2))
    venv = gym.make_vec("FreeFloatingArm-v0", num_envs=n, vectorization_mode="vector_entry_point", current_limit=LIMIT)
    singles = [gym.make("FreeFloatingArm-v0", current_limit=LIMIT).unwrapped for _ in range(n)]
    venv.reset(seed=0)
    for i, env in enumerate(singles):
        env.reset(seed=i)
    for a in actions:
        obs, *_ = venv.step(a)
        for i, env in enumerate(singles):
            single_obs, *_ = env.step(a[i])
            np.testing.assert_array_equal(obs["torque"][i], single_obs["torque"])
    assert np.abs(venv.unwrapped.sim.S[:, 10:]).max() <= LIMIT * (1 + 1e-12)


@pytest.mark.parametrize("name", ["paper", "paper-disturbed", "uncertain", "tumbling", "figure8"])
def test_a_limit_that_never_binds_changes_no_number(name):
    """The DSC's episode with a 10 kA limit (and the supply clip at 250 V, above the DSC's voltages)
    equals the ideal drive's bit for bit: the drive's clamps return the command itself while they do not bind."""
    scenario = load_scenario(name)
    episodes = []
    for kwargs in ({}, {"current_limit": 1e4}):
        env = scenario.make(**kwargs).unwrapped
        policy = make_baseline("dsc", env.nominal_model, n_envs=1)
        obs, _ = env.reset(seed=3)
        record = []
        for _ in range(400):
            obs, reward, *_ = env.step(policy.predict(obs)[0])
            record.append(np.concatenate([*obs.values(), [reward]]))
        episodes.append(np.array(record))
    np.testing.assert_array_equal(episodes[0], episodes[1])


@pytest.mark.parametrize(
    "value, message",
    [
        (0.0, r"current_limit \(A\) must be in \(0"),
        (-1.0, "current_limit"),
        ("2 A", "current_limit"),
        (np.nan, "current_limit"),
    ],
)
def test_bad_current_limit_raises_a_clear_error(value, message):
    with pytest.raises(ValueError, match=message):
        gym.make("FreeFloatingArm-v0", current_limit=value)
