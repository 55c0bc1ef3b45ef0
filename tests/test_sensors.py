"""Realistic sensors and output feedback: the positions-only observation (``no-velocity``), encoder
quantisation, measurement delay, the single env against the vector env, and ``dsc-observer``.

Numbers of ``dsc-observer`` come from validation seeds (20000-) of ``no-velocity``; on ``paper``
only the observer's convergence is checked (nothing is chosen there).
"""

from __future__ import annotations

import math
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env as gym_check_env

import ffarm  # noqa: F401  (registers the scenarios)
from ffarm.control import BASELINE_NAMES, DSCObserverController, MissingObservation, ObserverGains, make_baseline
from ffarm.environments.arm import FreeFloatingArmEnv
from ffarm.environments.registration import load_scenario, scenario_names
from ffarm.environments.sensors import POSITION_KEYS, VELOCITY_KEYS, quantisation_step
from ffarm.environments.vector import FreeFloatingArmVectorEnv
from ffarm.environments.wrappers import FlatObservation
from ffarm.evaluation.batched import run_episodes
from ffarm.evaluation.metrics import episode_metrics
from ffarm.evaluation.rollout import CANNOT_RUN, make_env, rollout
from ffarm.physics import plant
from ffarm.physics.layout import MEASURED_KEYS, OBSERVATION_KEYS
from ffarm.policies.sources import resolve_policy

NO_VELOCITY = load_scenario("no-velocity").kwargs
UNCERTAIN = load_scenario("uncertain").kwargs
SENSOR_ARGUMENTS = ("observation", "encoder_resolution", "measurement_delay")


def open_loop(env: gym.Env, seed: int, steps: int, action_seed: int = 0) -> list[tuple[dict, float, dict, np.ndarray]]:
    """(observation, reward, info, true state) of every period under seeded random voltages (the same for every sensor)."""
    actions = np.random.default_rng(action_seed).uniform(-0.1, 0.1, size=(steps, 2))
    obs, info = env.reset(seed=seed)
    out = [(obs, 0.0, info, env.unwrapped.state)]
    for action in actions:
        obs, reward, terminated, truncated, info = env.step(action)
        out.append((obs, reward, info, env.unwrapped.state))
        assert not (terminated or truncated)
    return out


# ---------------------------------------------------------------------------------------------
# The positions-only observation


def test_no_velocity_id_passes_both_environment_checkers():
    from stable_baselines3.common.env_checker import check_env as sb3_check_env

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # unbounded measurements are intended
        for env in (
            gym.make("FreeFloatingArmNoVelocity-v0").unwrapped,
            FlatObservation(gym.make("FreeFloatingArmNoVelocity-v0").unwrapped),
        ):
            gym_check_env(env, skip_render_check=True)
            sb3_check_env(env, warn=True)


def test_positions_observation_has_no_velocity_keys():
    env = gym.make("FreeFloatingArmNoVelocity-v0")
    obs, _ = env.reset(seed=20000)
    assert tuple(obs) == POSITION_KEYS and set(env.observation_space.spaces) == set(POSITION_KEYS)
    assert set(VELOCITY_KEYS) == {"ee_vel", "base_vel", "joint_vel", "joint_acc", "torque_rate"}
    assert not set(obs) & set(VELOCITY_KEYS)
    # The kept keys are the full observation's, from the same state.
    full = FreeFloatingArmEnv(**{**NO_VELOCITY, "observation": "full"})
    for (a, *_), (b, *_) in zip(open_loop(env, 20000, 20), open_loop(full, 20000, 20)):
        for key in POSITION_KEYS:
            np.testing.assert_array_equal(a[key], b[key])
    flat = FlatObservation(env.unwrapped)
    assert flat.observation_space.shape == (14,) and flat.reset(seed=0)[0].shape == (14,)


@pytest.mark.parametrize(
    "name, value, match",
    [
        ("observation", "velocities", "observation must be one of"),
        ("encoder_resolution", -1, "encoder_resolution"),
        ("encoder_resolution", 10.5, "encoder_resolution .* must be an integer"),
        ("measurement_delay", 101, "measurement_delay"),
        ("measurement_delay", True, "measurement_delay .* must be an integer"),
    ],
)
def test_bad_sensor_arguments_are_clear_errors(name, value, match):
    with pytest.raises(ValueError, match=match):
        FreeFloatingArmEnv(**{name: value})


# ---------------------------------------------------------------------------------------------
# Quantisation and delay


def test_observed_angles_are_multiples_of_the_encoder_step():
    counts = 1000
    step = quantisation_step(counts)
    assert step == 2 * math.pi / counts
    quantised = open_loop(FreeFloatingArmEnv(**UNCERTAIN, encoder_resolution=counts), 20001, 200)
    ideal = open_loop(FreeFloatingArmEnv(**UNCERTAIN), 20001, 200)
    for (obs, reward, _, state), (ref, ref_reward, _, ref_state) in zip(quantised, ideal):
        np.testing.assert_array_equal(state, ref_state)  # the same run: quantisation is in the sensor only
        assert reward == ref_reward
        angles = np.concatenate([obs["base_pose"][2:], obs["joint_pos"]])
        counted = angles / step
        np.testing.assert_allclose(counted, np.round(counted), rtol=0, atol=1e-9)
        assert np.all(np.abs(angles - state[2:5]) <= step / 2 + 1e-12)
        for key in OBSERVATION_KEYS:  # nothing else is quantised
            if key not in ("base_pose", "joint_pos"):
                np.testing.assert_array_equal(obs[key], ref[key])
        np.testing.assert_array_equal(obs["base_pose"][:2], ref["base_pose"][:2])
    assert len({tuple(o["joint_pos"]) for o, *_ in quantised}) > 5  # the angles moved over several counts


@pytest.mark.parametrize("delay", [1, 3])
def test_delayed_observation_is_the_undelayed_one_of_d_periods_earlier(delay):
    kwargs = {**UNCERTAIN, "obs_noise": 0.01}  # the noise is part of the measurement: delayed with it
    delayed = open_loop(FreeFloatingArmEnv(**kwargs, measurement_delay=delay), 20002, 60)
    ideal = open_loop(FreeFloatingArmEnv(**kwargs), 20002, 60)
    for k, ((obs, reward, info, state), (_, ref_reward, ref_info, ref_state)) in enumerate(zip(delayed, ideal)):
        np.testing.assert_array_equal(state, ref_state)
        assert reward == ref_reward and info["tracking_error"] == ref_info["tracking_error"]
        then = ideal[max(k - delay, 0)][0]
        for key in MEASURED_KEYS:
            np.testing.assert_array_equal(obs[key], then[key], err_msg=f"{key} at step {k}")
        for key in ("target_pos", "target_vel", "target_acc", "time"):  # the controller's own: not delayed
            np.testing.assert_array_equal(obs[key], ideal[k][0][key])


def test_defaults_leave_every_shipped_scenario_as_it_was():
    """Without sensor arguments a scenario observes the true state's measurement, every key, now."""
    for name in scenario_names():
        kwargs = load_scenario(name).kwargs
        if set(SENSOR_ARGUMENTS) & set(kwargs):
            continue
        env = FreeFloatingArmEnv(**kwargs)
        assert (
            env.config.ideal_sensors
            and env._sim.sensors is None
            and set(env.observation_space.spaces) == set(OBSERVATION_KEYS)
        )
        explicit = FreeFloatingArmEnv(**kwargs, observation="full", encoder_resolution=0, measurement_delay=0)
        for (obs, reward, _, s), (other, other_reward, *_) in zip(open_loop(env, 1, 30), open_loop(explicit, 1, 30)):
            robot = env.plant_params.robot
            np.testing.assert_array_equal(obs["base_pose"], s[0:3])
            np.testing.assert_array_equal(obs["joint_pos"], s[3:5])
            np.testing.assert_array_equal(obs["joint_vel"], s[8:10])
            np.testing.assert_allclose(obs["ee_pos"], plant.ee_position(robot, s[:5]), rtol=1e-12)
            assert reward == other_reward and all(np.array_equal(obs[k], other[k]) for k in OBSERVATION_KEYS)


def test_vector_env_equals_single_envs_with_every_sensor_argument():
    """Positions only, quantised, delayed by 2 periods, noisy; episodes of 0.5 s so that autoresets happen."""
    kwargs = {
        **UNCERTAIN,
        "observation": "positions",
        "encoder_resolution": 2048,
        "measurement_delay": 2,
        "obs_noise": 0.001,
        "duration": 0.5,
    }
    n, seed = 3, 20010
    venv = FreeFloatingArmVectorEnv(num_envs=n, **kwargs)
    singles = [FreeFloatingArmEnv(**kwargs) for _ in range(n)]
    actions = np.random.default_rng(2).uniform(-0.2, 0.2, size=(130, n, 2))
    obs, _ = venv.reset(seed=seed)
    expected = [env.reset(seed=seed + i)[0] for i, env in enumerate(singles)]
    ended = [False] * n
    for k in range(len(actions) + 1):
        for i in range(n):
            for key in POSITION_KEYS:
                np.testing.assert_array_equal(obs[key][i], expected[i][key], err_msg=f"{key}, env {i}, step {k}")
        if k == len(actions):
            break
        obs, rewards, terminated, truncated, _ = venv.step(actions[k])
        for i, env in enumerate(singles):
            if ended[i]:  # the vector env's next-step autoreset
                expected[i], ended[i] = env.reset()[0], False
                continue
            expected[i], reward, te, tr, _ = env.step(actions[k, i])
            ended[i] = te or tr
            assert rewards[i] == reward and terminated[i] == te and truncated[i] == tr
    assert venv.single_observation_space == singles[0].observation_space


def test_metrics_measure_the_true_state_whatever_the_sensors():
    """The zero policy moves the robot the same under any sensors: the same metrics from the true state."""
    kwargs = {**UNCERTAIN, "duration": 2.0}
    build = lambda env: (make_baseline("zero", env.unwrapped.nominal_model), env)  # noqa: E731
    ideal = episode_metrics(rollout(build, kwargs, 20003).signals)
    for sensors in ({"measurement_delay": 1}, {"observation": "positions"}, {"encoder_resolution": 512}):
        measured = episode_metrics(rollout(build, {**kwargs, **sensors}, 20003).signals)
        for key in ("p_pos", "p_velo", "l2_error", "final_error"):
            assert measured[key] == pytest.approx(ideal[key], rel=1e-9), (sensors, key)


# ---------------------------------------------------------------------------------------------
# Policies that need velocities, and dsc-observer


def test_baselines_needing_velocities_fail_at_build_time_naming_the_keys_and_the_way_out():
    env = make_env(NO_VELOCITY)
    runnable = []
    for name in BASELINE_NAMES:
        policy = make_baseline(name, env.nominal_model)
        try:
            resolve_policy(name).build(env)
        except MissingObservation as err:
            missing = [key for key in policy.observation_keys if key not in POSITION_KEYS]
            assert missing and str(missing) in str(err) and "'dsc-observer'" in str(err), name
        else:
            runnable.append(name)
            policy.predict(env.reset(seed=20000)[0])
    assert {"dsc-observer", "zero"} <= set(runnable) and not {"dsc", "computed-torque"} & set(runnable)
    with pytest.raises(KeyError, match="dsc-observer"):  # used by hand, the DSC says the same when it acts
        make_baseline("dsc", env.nominal_model).predict(env.reset(seed=20000)[0])


@pytest.mark.parametrize("name", ["residual-mix", "residual-ct", "ppo-scratch"])
def test_learned_policies_trained_on_the_full_observation_cannot_run_on_positions(name):
    pytest.importorskip("stable_baselines3")
    with pytest.raises(MissingObservation):
        resolve_policy(name).build(make_env(NO_VELOCITY))
    episode = rollout(resolve_policy(name).build, {**NO_VELOCITY, "duration": 1.0}, 20000)
    assert episode.signals.failed and episode.signals.steps == 0
    assert episode.signals.termination_reason.startswith(CANNOT_RUN)
    assert episode_metrics(episode.signals)["p_pos"] == pytest.approx(3.0 * 1.0)  # the bound over the whole horizon


def test_dsc_observer_tracks_on_no_velocity_as_the_dsc_does_with_velocities():
    """Validation seeds 20000-20004, 30 s. Measured: p_pos 1.10-1.43 m s, final errors 0.2-6.6 mm, each
    within 0.1% of the DSC's on ``uncertain`` (the same episodes with measured rates)."""
    seeds = range(20000, 20005)
    observed = run_episodes(resolve_policy("dsc-observer").build, NO_VELOCITY, seeds)
    measured = run_episodes(resolve_policy("dsc").build, UNCERTAIN, seeds)
    for episode, reference in zip(observed, measured):
        p_pos = episode_metrics(episode.signals)["p_pos"]
        assert not episode.signals.failed
        assert p_pos < 2.0  # m s; the zero policy: about 30
        assert episode.signals.position_error[-1] < 1e-2  # m
        assert p_pos == pytest.approx(episode_metrics(reference.signals)["p_pos"], rel=2e-3)  # measured: 7e-5


def test_observer_estimates_converge_to_the_true_rates_on_paper():
    """On ``paper``'s full observation (which it ignores), the estimates against the measured rates."""
    env = gym.make("FreeFloatingArm-v0", duration=10.0)
    policy = DSCObserverController(env.unwrapped.nominal_model)
    blind = DSCObserverController(env.unwrapped.nominal_model)  # sees the positions only
    obs, _ = env.reset(seed=0)
    errors = {key: [] for key in ("ee_vel", "base_vel", "joint_vel")}
    for _k in range(env.unwrapped.max_steps):
        action, _ = policy.predict(obs)
        blind_action, _ = blind.predict({key: obs[key] for key in POSITION_KEYS})
        np.testing.assert_array_equal(action, blind_action)
        for key in errors:
            errors[key].append(np.max(np.abs(policy.estimates[key] - obs[key])))
        obs, _, terminated, truncated, _ = env.step(action)
        assert not terminated
    for key, error in errors.items():
        after = np.array(error[200:])  # after 2 s
        assert after.max() < 1e-3, key  # measured: at most 9e-5 (joint rates up to 0.95 rad/s)
        assert after.max() < 0.05 * max(error[:50]), key  # the transient's error decayed


def test_observer_gains_are_checked_and_its_poles_are_stable():
    from ffarm.control.observer import observer_matrices

    with pytest.raises(ValueError, match="observer_eps must be a positive"):
        ObserverGains(observer_eps=0.0)
    for eps in (1e-4, 0.005, 0.1):
        f, _ = observer_matrices(eps, 0.01)
        expected = (1 - 0.01 / (2 * eps)) / (1 + 0.01 / (2 * eps))  # the bilinear image of -1/eps
        np.testing.assert_allclose(np.linalg.eigvals(f), expected, atol=1e-4 + 1e-4 * abs(expected))
        assert np.all(np.abs(np.linalg.eigvals(f)) < 1)


def test_score_runs_a_suite_with_no_velocity_scoring_what_cannot_run_there_as_failed(tmp_path):
    import json

    from ffarm import cli

    out = tmp_path / "out"
    assert (
        cli.main(
            [
                "score",
                "--out",
                str(out),
                "--no-progress",
                "--no-plots",
                "--workers",
                "1",
                "--policies",
                "dsc-observer,computed-torque,zero",
                "--scenarios",
                "paper,no-velocity",
                "--seeds",
                "20000-20001",
                "--duration",
                "1",
            ]
        )
        == 0
    )
    data = json.loads((out / "results.json").read_text())
    assert len(data["episodes"]) == 4 * (1 + 2)  # the reference dsc joins the run; paper runs once
    for episode in data["episodes"]:
        cannot = episode["scenario"] == "no-velocity" and episode["policy"] in ("dsc", "computed-torque")
        assert episode["metrics"]["failed"] is cannot, (episode["policy"], episode["scenario"])
        if cannot:
            assert episode["termination_reason"].startswith(CANNOT_RUN) and episode["steps"] == 0
            assert episode["metrics"]["p_pos"] == pytest.approx(3.0)  # the bound over the whole (1-s) horizon
    ranks = {a["policy"]: a["rank"] for a in data["aggregates"] if a["scenario"] == "no-velocity"}
    assert ranks["dsc-observer"] < ranks["zero"] < ranks["dsc"] == ranks["computed-torque"]
