"""The conventional task-space baselines (:mod:`ffarm.control.task_space`): closed loop on the paper's
scenario, the setpoint law's lag, numerical safety on every scenario and at a singular ``J0``, the
nominal model only, batched equal to row by row, the shared motor map, and clear errors for bad gains.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from ffarm.control import (
    ApproximateJacobianController,
    ApproximateJacobianGains,
    InverseJacobianController,
    InverseJacobianGains,
    TransposeJacobianController,
    TransposeJacobianGains,
    load_baseline_config,
    make_baseline,
)
from ffarm.control.linalg import smallest_singular_value
from ffarm.control.motor import torque_voltage
from ffarm.environments.arm import FreeFloatingArmEnv
from ffarm.environments.registration import load_scenario, scenario_names
from ffarm.evaluation.batched import run_episodes
from ffarm.evaluation.metrics import episode_metrics, p_pos
from ffarm.physics.plant import NOMINAL_PARAMS, TRUE_PARAMS

NAMES = ("transpose-jacobian", "approximate-jacobian", "inverse-jacobian")
CLASSES = {
    "transpose-jacobian": (TransposeJacobianController, TransposeJacobianGains),
    "approximate-jacobian": (ApproximateJacobianController, ApproximateJacobianGains),
    "inverse-jacobian": (InverseJacobianController, InverseJacobianGains),
}
# p_pos (m s) over the paper's 30 s, measured with the shipped gains (chosen on validation seeds of
# `uncertain`, never on `paper`): 1.456, 3.129, 1.244; the zero policy 31.7, the DSC 1.21.
PAPER_P_POS = {"transpose-jacobian": 1.456, "approximate-jacobian": 3.129, "inverse-jacobian": 1.244}


@pytest.fixture(scope="module")
def paper() -> dict[str, object]:
    """The 30 s episode of `paper` under each task-space baseline and the zero policy."""
    kwargs = load_scenario("paper").kwargs
    return {
        name: run_episodes(lambda env, n=name: (make_baseline(n, env.unwrapped.nominal_model), env), kwargs, [0])[0]
        for name in (*NAMES, "zero")
    }


@pytest.fixture(scope="module")
def model():
    return FreeFloatingArmEnv().nominal_model


def run(env: FreeFloatingArmEnv, policy, steps: int) -> tuple[list[np.ndarray], list[float], bool]:
    """Actions, tracking errors (m) and whether the episode terminated, over ``steps`` steps from a reset."""
    obs, _ = env.reset()
    actions, errors, terminated = [], [], False
    for _ in range(steps):
        action, _ = policy.predict(obs)
        actions.append(action)
        obs, _, terminated, truncated, info = env.step(action)
        errors.append(info["tracking_error"])
        if terminated or truncated:
            break
    return actions, errors, terminated


# ----------------------------------------------------------------------------------------------
# Closed loop


@pytest.mark.parametrize("name", NAMES)
def test_tracks_the_paper_circle_within_the_measured_bound_and_far_better_than_zero(paper, name):
    episode = paper[name]
    assert not episode.signals.failed
    metrics = episode_metrics(episode.signals)
    assert metrics["p_pos"] < 1.5 * PAPER_P_POS[name]
    assert metrics["p_pos"] < p_pos(paper["zero"].signals) / 8  # zero: 31.7 m s
    assert metrics["final_error"] < 0.15  # measured 3.6, 8.5 and 2.4 cm from a 1.2 m start
    assert metrics["saturation_fraction"] < 0.005  # the first transient only (measured 0.03% at most)


def test_approximate_jacobian_lags_the_moving_target_by_kv_speed_over_kp(paper):
    """Task-space damping on dx (not dx - dx_d) resists the target's own motion: on the circle
    (0.3 m/s) the steady error is about kv |dx_d| / kp, whereas the PD on the velocity error lags less."""
    gains = ApproximateJacobianGains()
    lag = gains.kv * 0.3 / gains.kp  # 7.5 cm
    tail = {
        name: np.mean(paper[name].signals.position_error[-500:])
        for name in ("approximate-jacobian", "transpose-jacobian")
    }
    assert tail["approximate-jacobian"] == pytest.approx(lag, rel=0.25)  # measured 8.2 cm
    assert tail["transpose-jacobian"] < 0.5 * tail["approximate-jacobian"]  # measured 2.5 cm


# ----------------------------------------------------------------------------------------------
# Numerical safety


@pytest.mark.parametrize("scenario", scenario_names())
def test_every_scenario_runs_its_whole_episode_with_finite_actions(scenario):
    spec = load_scenario(scenario)
    env = spec.make()
    for name in NAMES:
        if not set(CLASSES[name][0].observation_keys) <= set(env.observation_space.spaces):
            with pytest.raises(KeyError, match="lacks the key"):  # a scenario without velocities: a clear error
                make_baseline(name, env.unwrapped.nominal_model).predict(env.reset(seed=20000)[0])
            continue
        built = []

        def build(env, name=name, built=built):
            built.append(make_baseline(name, env.unwrapped.nominal_model))
            return built[-1], env

        episodes = run_episodes(build, spec.kwargs, [20000, 20001])
        assert [e.signals.failed for e in episodes] == [False, False], (scenario, name)
        assert built[-1].nonfinite_actions == 0, (scenario, name)  # no action replaced for being NaN


@pytest.mark.parametrize("q2", [0.0, 1e-3])
def test_finite_from_a_singular_or_ill_conditioned_jacobian(q2):
    env = FreeFloatingArmEnv(initial_config=(0.0, 0.0, 0.0, 0.0, q2), duration=10.0)
    g = np.array([[0.0, 0.0, 0.0, 0.0, q2]])
    assert smallest_singular_value(env.nominal_model.generalized(g, np.zeros((1, 5)))[1])[0] < 1e-3
    for name in NAMES:
        policy = make_baseline(name, env.nominal_model)
        actions, errors, terminated = run(env, policy, 1000)
        assert np.all(np.isfinite(actions)) and policy.nonfinite_actions == 0 and not terminated, name
        assert errors[-1] < 0.5 * errors[0], name  # leaves the singularity and converges (errors[0]: 0.6 m)


# ----------------------------------------------------------------------------------------------
# What the controllers use


@pytest.mark.parametrize("name", NAMES)
def test_only_the_observation_and_the_nominal_model_matter(name):
    """Two plants with other masses, inertias and motors, started in one moving state (zero current):
    the observations agree, so must the actions; another nominal model changes them."""
    other = TRUE_PARAMS.replace(m0=80.0, m1=6.0, I0=12.0, I2=0.6, k_tau=1.0, R=9.0, L=0.5, k_e=1.0)
    state = np.r_[0.0, 0.0, 0.0, -2.0, 2.0, 0.01, -0.02, 0.05, 0.3, -0.4, 0.0, 0.0]
    envs = [FreeFloatingArmEnv(), FreeFloatingArmEnv(true_params=other)]
    observations = [env.reset(options={"state": state})[0] for env in envs]
    policies = [make_baseline(name, env.nominal_model) for env in envs]
    for key in policies[0].observation_keys:
        np.testing.assert_array_equal(observations[0][key], observations[1][key], err_msg=key)
    actions = [p.predict(o)[0] for p, o in zip(policies, observations)]
    np.testing.assert_array_equal(actions[0], actions[1])
    wrong = FreeFloatingArmEnv(nominal_params=NOMINAL_PARAMS.replace(a2=0.6, L=0.4))
    assert not np.allclose(make_baseline(name, wrong.nominal_model).predict(observations[0])[0], actions[0])


@pytest.mark.parametrize("name", NAMES)
def test_batched_predict_equals_row_by_row(name):
    scenario = load_scenario("uncertain")
    seeds = [20000, 20001, 20002, 20003]
    envs = [scenario.make().unwrapped for _ in seeds]
    model = envs[0].nominal_model
    batched, singles = make_baseline(name, model, n_envs=len(seeds)), [make_baseline(name, model) for _ in seeds]
    observations = [env.reset(seed=s)[0] for env, s in zip(envs, seeds)]
    for _ in range(300):
        stacked = {key: np.stack([o[key] for o in observations]) for key in observations[0]}
        together, _ = batched.predict(stacked)
        apart = np.stack([p.predict(o)[0] for p, o in zip(singles, observations)])
        np.testing.assert_array_equal(together, apart)
        observations = [env.step(a)[0] for env, a in zip(envs, apart)]


def test_the_current_loop_restarts_with_the_episode(model):
    """``di_r/dt`` is a difference over the previous period: fed forward within an episode, and a new
    episode must not difference against the old one."""
    env = FreeFloatingArmEnv(duration=5.0)
    policy = make_baseline("inverse-jacobian", model)
    obs, _ = env.reset()
    for _ in range(100):
        obs, *_ = env.step(policy.predict(obs)[0])
    within, _ = policy.predict(obs)
    assert not np.allclose(within, make_baseline("inverse-jacobian", model).predict(obs)[0])  # L0 di_r/dt acts
    obs, _ = env.reset()
    again, _ = policy.predict(obs, episode_start=np.array([True]))
    np.testing.assert_array_equal(again, make_baseline("inverse-jacobian", model).predict(obs)[0])


def test_the_torque_loop_drives_a_nominal_motor_to_the_desired_torque():
    """:func:`torque_voltage` on the exact sampled motor (3) with the nominal constants: the torque
    settles on ``tau_d`` at any joint rate; ``dtau_d`` adds ``L0 / k_tau0 dtau_d``."""
    motor, dt, dq = NOMINAL_PARAMS.motor, 0.01, np.array([[0.7, -1.3]])
    tau_d, tau = np.array([[2.0, -5.0]]), np.zeros((1, 2))
    for _ in range(100):  # 1 s; the current under a held voltage relaxes exactly to (u - k_e dq) / R
        u = torque_voltage(motor, tau_d, tau, dq, k_torque=20.0)
        steady = motor.k_tau * (u - motor.k_e * dq) / motor.R
        tau = steady + (tau - steady) * math.exp(-motor.R / motor.L * dt)
    np.testing.assert_allclose(tau, tau_d, atol=1e-9)
    rate = np.array([[1.0, 0.0]])
    fed = torque_voltage(motor, tau_d, tau_d, dq, 20.0, dtau_d=rate) - torque_voltage(motor, tau_d, tau_d, dq, 20.0)
    np.testing.assert_allclose(fed, motor.L / motor.k_tau * rate)


# ----------------------------------------------------------------------------------------------
# Configuration and errors


@pytest.mark.parametrize("name", NAMES)
def test_shipped_config_builds_its_class_with_the_dataclass_defaults(model, name):
    policy_class, gains_class = CLASSES[name]
    config = load_baseline_config(name)
    policy = make_baseline(name, model)
    assert isinstance(policy, policy_class) and policy.gains == gains_class()
    damped_inverse = {"singular_threshold", "max_damping"}  # left at their defaults, as in computed-torque
    assert set(config.gains) == {f.name for f in dataclasses.fields(gains_class)} - damped_inverse
    assert config.search and set(config.search) <= set(config.gains)
    for key, bounds in config.search.items():
        assert bounds["low"] <= config.gains[key] <= bounds["high"], key  # the shipped gains lie in the ranges
    assert "J0" in config.description and "ref. [" in config.description  # the law and its reference


@pytest.mark.parametrize(
    "gains_class, kwargs, message",
    [
        (TransposeJacobianGains, {"kp": -1.0}, "TransposeJacobianGains.kp must be a positive"),
        (TransposeJacobianGains, {"kd": float("nan")}, "TransposeJacobianGains.kd must be a positive"),
        (ApproximateJacobianGains, {"kv": 0.0}, "ApproximateJacobianGains.kv must be a positive"),
        (ApproximateJacobianGains, {"joint_damping": -0.1}, "ApproximateJacobianGains.joint_damping must be a non-neg"),
        (InverseJacobianGains, {"k_current": "fast"}, "InverseJacobianGains.k_current must be a number"),
        (InverseJacobianGains, {"max_damping": 0.0}, "InverseJacobianGains.max_damping must be a positive"),
    ],
)
def test_bad_gains_are_named(gains_class, kwargs, message):
    with pytest.raises(ValueError, match=message):
        gains_class(**kwargs)


def test_wrong_gains_type_and_unknown_parameters_are_clear_errors(model):
    assert ApproximateJacobianGains(joint_damping=0).joint_damping == 0.0  # D = 0 is the 2004 law
    with pytest.raises(TypeError, match="gains must be InverseJacobianGains, got TransposeJacobianGains"):
        InverseJacobianController(model, 1, TransposeJacobianGains())
    with pytest.raises(ValueError, match=r"has no parameter\(s\) \['kp'\]; allowed: .*k_task"):
        make_baseline("inverse-jacobian", model, kp=10.0)
