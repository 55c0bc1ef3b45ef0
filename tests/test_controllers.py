"""The baselines of :mod:`ffarm.control`: configuration, the policy interface, vectorization,
per-environment state, use of the nominal model only, and numerical safety on every scenario.

The paper's claims (convergence, Figures 3-10) are in ``test_paper_claims.py``.
"""

from __future__ import annotations

import math
import tomllib

import numpy as np
import pytest

from ffarm.control import (
    BASELINE_NAMES,
    ComputedTorqueController,
    ComputedTorqueGains,
    DSCController,
    DSCGains,
    DSCOptions,
    MissingObservation,
    Policy,
    ZeroPolicy,
    build_policy,
    load_baseline_config,
    make_baseline,
)
from ffarm.control.dsc import rbf
from ffarm.control.linalg import damped_solve, smallest_singular_value
from ffarm.environments.arm import FreeFloatingArmEnv
from ffarm.environments.registration import load_scenario, scenario_names
from ffarm.files import data_dir
from ffarm.physics.plant import TRUE_PARAMS


def stack(observations: list[dict[str, np.ndarray]]) -> dict[str, np.ndarray]:
    """A batched observation from unbatched ones."""
    return {k: np.stack([o[k] for o in observations]) for k in observations[0]}


def rollout(env: FreeFloatingArmEnv, policy: Policy, steps: int, seed: int = 0) -> tuple[list, list]:
    """Observations and actions of ``steps`` steps from a reset."""
    obs, _ = env.reset(seed=seed)
    observations, actions = [obs], []
    for _ in range(steps):
        action, _ = policy.predict(obs)
        actions.append(action)
        obs, *_ = env.step(action)
        observations.append(obs)
    return observations, actions


@pytest.fixture(scope="module")
def env() -> FreeFloatingArmEnv:
    return FreeFloatingArmEnv(duration=5.0)


@pytest.fixture(scope="module")
def model(env):
    return env.nominal_model


# ----------------------------------------------------------------------------------------------
# Configuration


def test_every_baseline_has_a_config_that_builds(model):
    for name in BASELINE_NAMES:
        assert (data_dir("baselines") / f"{name}.toml").is_file(), name
        policy = make_baseline(name, model)
        assert isinstance(policy, Policy)


def test_baseline_configs_hold_the_paper_gains_30(model):
    # Section 5: k1=1, k2=3, k3=2, alpha_i=3, beta_i=1, nu_i=3, mu_i=1, rho1=10, rho2=rho3=0.05.
    paper = dict(
        k1=1,
        k2=3,
        k3=2,
        rho1=10,
        rho2=0.05,
        rho3=0.05,
        **{f"{p}{i}": v for p, v in (("alpha", 3), ("beta", 1), ("nu", 3), ("mu", 1)) for i in (1, 2, 3)},
    )
    for name in ("dsc", "dsc-conventional", "dsc-no-nn"):
        policy = make_baseline(name, model)
        assert isinstance(policy, DSCController)
        for field, value in paper.items():
            assert getattr(policy.gains, field) == value, (name, field)
    assert make_baseline("dsc", model).options == DSCOptions(schedule="exp", decay=0.1, neural=True)
    assert make_baseline("dsc-conventional", model).options.schedule == "constant"
    assert make_baseline("dsc-no-nn", model).options.neural is False
    assert isinstance(make_baseline("computed-torque", model), ComputedTorqueController)
    assert isinstance(make_baseline("zero", model), ZeroPolicy)


def test_unknown_baseline_lists_the_names(model):
    with pytest.raises(ValueError, match="available: dsc, dsc-conventional, dsc-no-nn, computed-torque, zero"):
        make_baseline("pid", model)


def test_overrides_replace_gains_and_options_and_unknown_ones_are_named(model):
    policy = make_baseline("dsc", model, k1=3.0, schedule="power", decay=2.0, eps_floor=1e-3)
    assert policy.gains.k1 == 3.0 and policy.gains.k2 == 3.0
    assert policy.options.schedule == "power" and policy.options.eps_floor == 1e-3
    with pytest.raises(ValueError, match=r"no parameter\(s\) \['kp'\]"):
        make_baseline("dsc", model, kp=1.0)
    with pytest.raises(ValueError, match=r"\['k1'\].*allowed: k_torque, kd, kd_late_factor, kp, kp_late_factor"):
        make_baseline("computed-torque", model, k1=1.0)
    with pytest.raises(ValueError, match="allowed: none"):
        make_baseline("zero", model, k1=1.0)


@pytest.mark.parametrize(
    ("cls", "kwargs", "message"),
    [
        (DSCGains, {"k1": -1.0}, "DSCGains.k1 must be a positive"),
        (DSCGains, {"rho2": 0.0}, "DSCGains.rho2 must be a positive"),
        (DSCGains, {"nu3": math.nan}, "DSCGains.nu3 must be a positive"),
        (DSCGains, {"k2": "3"}, "DSCGains.k2 must be a number"),
        (DSCGains, {"k3": True}, "DSCGains.k3 must be a number"),
        (DSCOptions, {"schedule": "linear"}, "DSCOptions.schedule must be"),
        (DSCOptions, {"eps_floor": -1e-3}, "DSCOptions.eps_floor must be a non-negative"),
        (DSCOptions, {"neural": "yes"}, "DSCOptions.neural must be true or false"),
        (ComputedTorqueGains, {"kd": 0}, "ComputedTorqueGains.kd must be a positive"),
        (ComputedTorqueGains, {"kp_late_factor": 0.0}, "ComputedTorqueGains.kp_late_factor must be a positive"),
        (ComputedTorqueGains, {"t_switch": math.inf}, "ComputedTorqueGains.t_switch must be a positive finite"),
    ],
)
def test_parameters_are_validated_naming_the_field(cls, kwargs, message):
    with pytest.raises(ValueError, match=message):
        cls(**kwargs)


def test_user_config_file(tmp_path, model):
    good = tmp_path / "mine.toml"
    good.write_text('controller = "dsc"\n[gains]\nk1 = 2.0\n[options]\nschedule = "constant"\n')
    policy = build_policy(load_baseline_config(good), model)
    assert policy.gains.k1 == 2.0 and policy.options.schedule == "constant"
    bad = tmp_path / "bad.toml"
    bad.write_text('controller = "dsc"\ngain = 1\n')
    with pytest.raises(ValueError, match=r"unknown keys \['gain'\]"):
        load_baseline_config(bad)
    bad.write_text('controller = "lqr"\n')
    with pytest.raises(ValueError, match="controller must be one of"):
        load_baseline_config(bad)


def test_shipped_configs_are_readable_toml():
    for name in BASELINE_NAMES:
        data = tomllib.loads((data_dir("baselines") / f"{name}.toml").read_text())
        assert data["description"], name


# ----------------------------------------------------------------------------------------------
# Building blocks


def test_filter_gain_schedules(model):
    t = np.array([0.0, 10.0, 120.0])
    eps2, eps3 = make_baseline("dsc", model).filter_gains(t)
    np.testing.assert_allclose(eps2, 0.05 * np.exp(-0.1 * t))  # (15) with the paper's delta
    np.testing.assert_allclose(eps3, eps2)
    assert eps2[-1] == pytest.approx(3.07e-7, rel=1e-2)  # "eps reaches about 3e-7" at 120 s
    np.testing.assert_allclose(make_baseline("dsc-conventional", model).filter_gains(t)[0], 0.05)
    np.testing.assert_allclose(
        make_baseline("dsc", model, schedule="power", decay=2.0).filter_gains(t)[0], 0.05 * (1 + t) ** -2.0
    )
    np.testing.assert_allclose(
        make_baseline("dsc", model, eps_floor=1e-3).filter_gains(t)[0], [0.05, 0.05 * np.exp(-1.0), 1e-3]
    )


def test_rbf_matches_the_paper_formula():
    # phi_j = exp(-||r - c_j|| / varpi^2), c_j = j (1, 1, 1, 1), j = -3..3, varpi = 4: at r = 0, ||c_j|| = 2|j|.
    theta = rbf(np.zeros((1, 4)), 4.0, np.arange(7.0) - 3)
    np.testing.assert_allclose(theta[0], np.exp(-2.0 * np.abs(np.arange(7) - 3) / 16.0))
    r = np.array([[0.3, -1.2, 2.0, 0.1, 0.0, 5.0]])
    direct = [math.exp(-np.linalg.norm(r[0] - j) / 16.0) for j in range(-3, 4)]
    np.testing.assert_allclose(rbf(r, 4.0, np.arange(7.0) - 3)[0], direct)


def test_damped_solve_is_exact_when_regular_and_bounded_at_a_singularity():
    rng = np.random.default_rng(0)
    j = rng.normal(size=(50, 2, 2)) + 2 * np.eye(2)
    j = j[smallest_singular_value(j) > 0.05]
    v = rng.normal(size=(len(j), 2))
    np.testing.assert_allclose(damped_solve(j, v, 0.05, 0.05), np.linalg.solve(j, v[..., None])[..., 0], rtol=1e-10)
    np.testing.assert_allclose(smallest_singular_value(j), np.linalg.svd(j, compute_uv=False)[:, 1], rtol=1e-10)
    singular = np.array([[[1.0, 2.0], [2.0, 4.0]], [[0.0, 0.0], [0.0, 0.0]]])
    w = np.array([[1.0, -1.0], [3.0, 4.0]])
    out = damped_solve(singular, w, 0.05, 0.05)
    assert np.all(np.isfinite(out))
    # |J^T (J J^T + lambda^2)^-1 v| <= |v| / (2 lambda) with lambda = max_damping at sigma_min = 0.
    assert np.all(np.linalg.norm(out, axis=-1) <= np.linalg.norm(w, axis=-1) / (2 * 0.05) + 1e-12)


# ----------------------------------------------------------------------------------------------
# The policy interface


def test_predict_shapes_types_and_state(env, model):
    obs, _ = env.reset(seed=0)
    for name in BASELINE_NAMES:
        action, state = make_baseline(name, model).predict(obs)
        assert action.shape == (2,) and action.dtype == np.float32 and state is None, name
        batched, state = make_baseline(name, model, n_envs=3).predict(stack([obs] * 3))
        assert batched.shape == (3, 2) and batched.dtype == np.float32 and state is None, name
        np.testing.assert_allclose(batched, np.repeat(action[None], 3, axis=0), rtol=1e-6)
    assert np.all(make_baseline("zero", model).predict(obs)[0] == 0.0)


def test_action_is_volts_over_max_voltage_and_not_clipped():
    # The first DSC action of the paper's run asks 5.4 V: 0.022 of 250 V, 2.7 of a 2 V scale.
    actions = []
    for max_voltage in (250.0, 2.0):
        env = FreeFloatingArmEnv(max_voltage=max_voltage)
        obs, _ = env.reset()
        actions.append(make_baseline("dsc", env.nominal_model).predict(obs)[0] * max_voltage)
    np.testing.assert_allclose(actions[0], actions[1], rtol=1e-6)
    assert np.abs(actions[1] / 2.0).max() > 1.0  # returned unclipped; the env clips


def test_batched_controller_equals_independent_ones(model):
    """One object for three environments acts exactly like three single-environment controllers."""
    envs = [FreeFloatingArmEnv(joint_angle_noise=0.3, duration=5.0) for _ in range(3)]
    singles = [make_baseline("dsc", model) for _ in envs]
    batched = make_baseline("dsc", model, n_envs=3)
    observations = [e.reset(seed=i)[0] for i, e in enumerate(envs)]
    for _ in range(60):
        joint, _ = batched.predict(stack(observations))
        separate = np.stack([p.predict(o)[0] for p, o in zip(singles, observations)])
        np.testing.assert_array_equal(joint, separate)
        observations = [e.step(a)[0] for e, a in zip(envs, joint)]
    np.testing.assert_array_equal(batched.w_norms, np.concatenate([p.w_norms for p in singles]))


def test_episode_start_resets_only_those_environments(env, model):
    observations, _ = rollout(env, make_baseline("dsc", model), 40)
    fresh_obs = observations[0]
    policy = make_baseline("dsc", model, n_envs=2)
    for obs in observations[:40]:
        policy.predict(stack([obs, obs]))
    continuing = make_baseline("dsc", model)
    for obs in observations[:40]:
        continuing.predict(obs)
    actions, _ = policy.predict(stack([fresh_obs, observations[40]]), episode_start=np.array([True, False]))
    np.testing.assert_array_equal(actions[0], make_baseline("dsc", model).predict(fresh_obs)[0])
    np.testing.assert_array_equal(actions[1], continuing.predict(observations[40])[0])


def test_reset_and_a_clock_going_back_restart_the_episode(env, model):
    observations, actions = rollout(env, make_baseline("dsc", model), 30)
    policy = make_baseline("dsc", model)
    for obs in observations[:30]:
        policy.predict(obs)
    assert np.abs(policy.w_norms).max() > 0
    policy.reset()
    np.testing.assert_array_equal(policy.predict(observations[0])[0], actions[0])
    for obs in observations[1:30]:
        policy.predict(obs)
    # No reset(), no episode_start: the observation's time going back to 0 starts a new episode.
    np.testing.assert_array_equal(policy.predict(observations[0])[0], actions[0])


def test_batch_size_change_mid_episode_is_an_error(env, model):
    obs, _ = env.reset()
    policy = make_baseline("dsc", model, n_envs=2)
    policy.predict(stack([obs, obs]))
    with pytest.raises(ValueError, match="holds 3 environments but this policy tracks 2"):
        policy.predict(stack([obs, obs, obs]))
    policy.predict(stack([obs] * 3), episode_start=np.ones(3, dtype=bool))  # fine when all restart
    assert policy.n_envs == 3
    with pytest.raises(TypeError, match="Dict observation"):
        policy.predict(np.zeros(26, dtype=np.float32))


def test_controllers_see_only_the_nominal_model():
    """Two plants that differ (masses, inertias, motors) but start identically and share the
    nominal model: the first observations agree, so must the first actions of every baseline."""
    other = TRUE_PARAMS.replace(m0=80.0, m1=6.0, I0=12.0, I2=0.6, k_tau=1.0, R=9.0, L=0.5, k_e=1.0)
    envs = [FreeFloatingArmEnv(), FreeFloatingArmEnv(true_params=other)]
    first = [e.reset(seed=0)[0] for e in envs]
    for key in first[0]:
        np.testing.assert_array_equal(first[0][key], first[1][key])
    for name in BASELINE_NAMES:
        a, b = (make_baseline(name, e.unwrapped.nominal_model).predict(o)[0] for e, o in zip(envs, first))
        np.testing.assert_array_equal(a, b, err_msg=name)
    with pytest.raises(TypeError, match="NominalModel"):
        DSCController(TRUE_PARAMS)  # the true parameters are not a model a controller accepts


def test_without_compensators_the_networks_stay_zero(env, model):
    policy = make_baseline("dsc-no-nn", model)
    rollout(env, policy, 50)
    assert np.all(policy.w_norms == 0) and np.all(policy.eps_hat_norms == 0)
    assert set(policy.signals) >= {"z1", "z2", "z3", "y2", "y3"}


# ----------------------------------------------------------------------------------------------
# Numerical safety


def test_a_singular_nominal_jacobian_gives_finite_actions():
    # q = (0, 0): the arm is straight along the base's +y axis and J0 is exactly singular at the start.
    env = FreeFloatingArmEnv(initial_config=(0.0, 0.0, 0.0, 0.0, 0.0), duration=3.0)
    obs, _ = env.reset()
    g = np.concatenate([obs["base_pose"], obs["joint_pos"]])
    assert smallest_singular_value(env.nominal_model.generalized(g, np.zeros(5))[1]) < 1e-12
    for name in ("dsc", "computed-torque"):
        policy = make_baseline(name, env.nominal_model)
        _, actions = rollout(env, policy, 300)
        assert np.all(np.isfinite(actions)), name
        assert policy.nonfinite_actions == 0, name


@pytest.mark.parametrize("scenario", scenario_names())
def test_dsc_runs_every_scenario_with_finite_actions(scenario):
    """A full episode of the improved DSC on each shipped scenario (30 s), plus 3 s of every baseline.

    On a positions-only observation the DSC's output-feedback form runs the full episode, and the
    baselines that need velocities are refused at build time (``tests/test_sensors.py``)."""
    env = load_scenario(scenario).make()
    model = env.unwrapped.nominal_model
    main = "dsc" if "joint_vel" in env.observation_space.spaces else "dsc-observer"
    for name, duration in [(main, 30.0)] + [(n, 3.0) for n in BASELINE_NAMES if n != main]:
        policy = make_baseline(name, model)
        try:
            policy.check_observation_space(env.observation_space)
        except MissingObservation:
            continue
        obs, _ = env.reset(seed=1)
        for _ in range(int(round(duration / model.dt))):
            action, _ = policy.predict(obs)
            assert np.all(np.isfinite(action)), (scenario, name)
            obs, _, terminated, truncated, info = env.step(action)
            if terminated or truncated:
                break
        assert policy.nonfinite_actions == 0, (scenario, name)
        if name == main:
            assert not terminated, (scenario, info["termination_code"])
            # Tracks on every scenario: a few mm, but on realistic, where the current limit and the sensor noise
            # together leave the DSC 0.066 m off at 30 s on seed 1 (median 0.080 m on validation seeds 20000-20009;
            # either alone: 3 mm), within 0.15 m.
            assert info["tracking_error"] < (0.15 if scenario == "realistic" else 0.03), scenario


def test_filters_stay_finite_in_the_direct_pass_limit_from_the_start():
    """eps = 1e-7 s << dt from t = 0 (Remark 4's limit): no overflow, and the loop still converges."""
    env = FreeFloatingArmEnv(duration=20.0)
    policy = make_baseline("dsc", env.nominal_model, rho2=1e-7, rho3=1e-7)
    obs, _ = env.reset()
    errors = []
    for _ in range(2000):
        obs, _, terminated, _, info = env.step(policy.predict(obs)[0])
        assert not terminated
        errors.append(info["tracking_error"])
    assert max(errors[-500:]) < 0.01  # measured 5 mm


# ----------------------------------------------------------------------------------------------
# Stable-Baselines3


def test_evaluate_policy_uses_the_baselines_directly():
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.evaluation import evaluate_policy
    from stable_baselines3.common.monitor import Monitor

    env = Monitor(FreeFloatingArmEnv(duration=2.0))
    policy = make_baseline("dsc", env.unwrapped.nominal_model)
    rewards, lengths = evaluate_policy(policy, env, n_eval_episodes=3, return_episode_rewards=True)
    assert lengths == [200, 200, 200]
    # Deterministic env and start: equal returns prove the controller was reset between episodes.
    assert rewards[0] == pytest.approx(rewards[1], rel=1e-9) and rewards[1] == pytest.approx(rewards[2], rel=1e-9)
    manual_env = FreeFloatingArmEnv(duration=2.0)
    manual = make_baseline("dsc", manual_env.nominal_model)
    obs, _ = manual_env.reset()
    total, done = 0.0, False
    while not done:
        obs, reward, terminated, truncated, _ = manual_env.step(manual.predict(obs)[0])
        total, done = total + reward, terminated or truncated
    assert rewards[0] == pytest.approx(total, rel=1e-6)

    vec = make_vec_env(lambda: FreeFloatingArmEnv(duration=1.0), n_envs=2)
    batched = make_baseline("dsc", vec.get_attr("nominal_model")[0], n_envs=2)
    vec_rewards, _ = evaluate_policy(batched, vec, n_eval_episodes=4, return_episode_rewards=True)
    assert np.ptp(vec_rewards) < 1e-6 * abs(np.mean(vec_rewards))


def test_computed_torque_reference_tracks_with_a_residual_error():
    env = FreeFloatingArmEnv(duration=15.0)
    policy = make_baseline("computed-torque", env.nominal_model)
    obs, _ = env.reset()
    errors = []
    for _ in range(1500):
        obs, _, terminated, _, info = env.step(policy.predict(obs)[0])
        errors.append(info["tracking_error"])
    assert not terminated
    tail = np.array(errors[-500:])
    assert tail.max() < 0.02  # measured 1.1 cm: converges near the target...
    assert tail.mean() > 1e-3  # ...but, without adaptation, not onto it (measured 7 mm)


def test_computed_torques_schedule_is_each_phases_constant_law():
    """Before ``t_switch`` the scheduled law acts as the constant gains, from it on as the late gains."""
    env = FreeFloatingArmEnv(duration=3.0)
    observations, _ = rollout(env, make_baseline("computed-torque", env.nominal_model), 300)
    early = ComputedTorqueGains(kp=10.0, kd=5.0, k_torque=40.0)
    late = ComputedTorqueGains(kp=50.0, kd=10.0, k_torque=40.0)
    scheduled = ComputedTorqueGains(
        kp=10.0, kd=5.0, k_torque=40.0, kp_late_factor=5.0, kd_late_factor=2.0, t_switch=1.5
    )
    batch = stack(observations)
    u = {
        g: ComputedTorqueController(env.nominal_model, len(observations), g).predict(batch)[0]
        for g in (early, late, scheduled)
    }
    before = batch["time"][:, 0] < 1.5
    assert before.any() and not before.all()
    np.testing.assert_allclose(u[scheduled][before], u[early][before], rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(u[scheduled][~before], u[late][~before], rtol=1e-12, atol=1e-12)
    assert not np.allclose(u[early][~before], u[late][~before])  # the phases do differ there


def test_a_stiffer_late_phase_cuts_the_tail_error_at_little_energy():
    """Why the schedule exists: the start's transient costs most of the energy; stiffer gains once the
    error is small cut the remaining error for a few percent more."""

    def episode(gains: ComputedTorqueGains) -> tuple[float, float]:
        env = FreeFloatingArmEnv(duration=10.0)
        policy = ComputedTorqueController(env.nominal_model, 1, gains)
        obs, _ = env.reset(seed=0)
        errors, energy = [], 0.0
        for _ in range(1000):
            action = policy.predict(obs)[0]
            energy += float(np.sum((env.max_voltage * action) ** 2)) * env.dt
            obs, _, terminated, _, info = env.step(action)
            assert not terminated
            errors.append(info["tracking_error"])
        return float(np.mean(errors[300:])), energy

    constant_error, constant_energy = episode(ComputedTorqueGains())
    error, energy = episode(ComputedTorqueGains(kp_late_factor=10.0, kd_late_factor=3.0, t_switch=1.5))
    assert error < 0.3 * constant_error  # measured 0.11 (0.7 mm against 6.5 mm)
    assert energy < 1.05 * constant_energy  # measured 1.007
