"""FreeFloatingArm-v0 as a Gymnasium environment: API checks, seeding, errors, rendering,
and the docstring's tables against the code."""

import dataclasses
import inspect
import re
import warnings
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env as gym_check_env

import ffarm
from ffarm.environments.arguments import SHELL_ARGUMENTS, env_arguments, markdown_table
from ffarm.environments.arm import FreeFloatingArmEnv
from ffarm.environments.config import EnvConfig
from ffarm.environments.registration import load_scenario, scenario_names
from ffarm.environments.wrappers import FLAT_SIZE, FlatObservation
from ffarm.physics import plant
from ffarm.physics.layout import OBSERVATION_KEYS
from ffarm.physics.plant import NOMINAL_PARAMS, TRUE_PARAMS

SCENARIO_IDS = {
    "paper": "FreeFloatingArm-v0",
    "paper-spread": "FreeFloatingArmSpread-v0",
    "paper-disturbed": "FreeFloatingArmDisturbed-v1",
    "uncertain": "FreeFloatingArmUncertain-v0",
    "tumbling": "FreeFloatingArmTumbling-v1",
    "figure8": "FreeFloatingArmFigure8-v1",
}


def rollout(env, seed, n_steps, action_seed=0):
    rng = np.random.default_rng(action_seed)
    obs, _ = env.reset(seed=seed)
    frames = [obs]
    for _ in range(n_steps):
        obs, reward, terminated, truncated, info = env.step(rng.uniform(-0.3, 0.3, size=2).astype(np.float32))
        frames.append(obs)
        if terminated or truncated:
            break
    return frames


# ---------------------------------------------------------------------------------------------
# Registration and defaults


def test_scenarios_are_registered_on_import():
    assert set(scenario_names()) >= set(SCENARIO_IDS)
    for name, env_id in SCENARIO_IDS.items():
        assert load_scenario(name).id == env_id
        assert env_id in gym.registry


def test_make_with_module_prefix():
    env = gym.make("ffarm:FreeFloatingArm-v0")
    assert isinstance(env.unwrapped, FreeFloatingArmEnv)


def test_defaults_are_the_papers_scenario():
    env = gym.make("FreeFloatingArm-v0").unwrapped
    assert env.true_params == TRUE_PARAMS and env.nominal_model.params == NOMINAL_PARAMS
    assert env.dt == 0.01 and env.max_steps == 3000 and env.config.disturbance == "none"
    obs, _ = env.reset(seed=0)
    np.testing.assert_allclose(obs["joint_pos"], [-2.0, 2.0])
    np.testing.assert_allclose(obs["target_pos"], [0.0, 1.9])  # x_d(0) = (0.3 sin 0, 1.6 + 0.3 cos 0)
    np.testing.assert_allclose(obs["ee_pos"], [0.90930, 1.08385], atol=1e-5)
    assert np.linalg.norm(obs["ee_pos"] - obs["target_pos"]) == pytest.approx(1.2, abs=0.05)


def test_episode_truncates_after_30_seconds():
    env = gym.make("FreeFloatingArm-v0", duration=0.05)
    env.reset(seed=0)
    flags = [env.step(np.zeros(2, dtype=np.float32))[2:4] for _ in range(5)]
    assert flags[:-1] == [(False, False)] * 4 and flags[-1] == (False, True)
    assert gym.make("FreeFloatingArm-v0").unwrapped.max_steps * 0.01 == pytest.approx(30.0)


def test_nominal_model_is_separate_from_the_true_plant():
    env = gym.make("FreeFloatingArmUncertain-v0").unwrapped
    env.reset(seed=3)
    model = env.nominal_model
    assert model.params == NOMINAL_PARAMS and env.plant_params != TRUE_PARAMS  # randomized plant
    assert model.dt == env.dt and model.max_voltage == env.max_voltage
    np.testing.assert_allclose(model.ee_position(np.zeros(5)), [0.0, 0.55 + 0.9 + 1.0], atol=1e-12)


# ---------------------------------------------------------------------------------------------
# Checkers


@pytest.mark.parametrize("name", sorted(SCENARIO_IDS))
def test_gymnasium_env_checker(name):
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=".*infinity.*")  # unbounded measurements are intended
        gym_check_env(load_scenario(name).make().unwrapped, skip_render_check=True)
        gym_check_env(FlatObservation(load_scenario(name).make().unwrapped), skip_render_check=True)


def test_sb3_env_checker_on_dict_and_flat_views():
    from stable_baselines3.common.env_checker import check_env as sb3_check_env

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        sb3_check_env(gym.make("FreeFloatingArm-v0").unwrapped, warn=True)
        sb3_check_env(FlatObservation(gym.make("FreeFloatingArm-v0").unwrapped), warn=True)


def test_flat_view_is_finite_float32():
    env = FlatObservation(gym.make("FreeFloatingArmTumbling-v1"))
    obs, _ = env.reset(seed=0)
    assert obs.shape == (FLAT_SIZE,) and obs.dtype == np.float32
    for _ in range(20):
        obs, *_ = env.step(env.action_space.sample())
    assert env.observation_space.contains(obs) and np.all(np.isfinite(obs))


# ---------------------------------------------------------------------------------------------
# Seeding


def test_same_seed_same_trajectory_different_seed_different():
    kwargs = dict(obs_noise=0.01)
    a = rollout(gym.make("FreeFloatingArmUncertain-v0", **kwargs), seed=11, n_steps=50)
    b = rollout(gym.make("FreeFloatingArmUncertain-v0", **kwargs), seed=11, n_steps=50)
    c = rollout(gym.make("FreeFloatingArmUncertain-v0", **kwargs), seed=12, n_steps=50)
    for x, y in zip(a, b):
        for key in OBSERVATION_KEYS:
            np.testing.assert_array_equal(x[key], y[key])
    assert not np.array_equal(a[-1]["ee_pos"], c[-1]["ee_pos"])


def test_randomization_draws_from_the_seed():
    env = gym.make("FreeFloatingArmUncertain-v0").unwrapped
    env.reset(seed=5)
    first = env.plant_params, env.state.copy()
    env.reset(seed=5)
    assert env.plant_params == first[0] and np.array_equal(env.state, first[1])
    np.testing.assert_array_less(np.abs(env.state[3:5] - [-2.0, 2.0]), 0.2 + 1e-12)


def test_tumbling_start_has_base_spin_and_no_linear_momentum():
    env = gym.make("FreeFloatingArmTumbling-v1").unwrapped
    _, info = env.reset(seed=0)
    assert env.state[7] == pytest.approx(0.2)
    np.testing.assert_allclose(info["momentum"][:2], 0.0, atol=1e-12)
    assert abs(info["momentum"][2]) > 0.1


# ---------------------------------------------------------------------------------------------
# Actions, info, termination


def test_actions_are_scaled_and_clipped():
    env = gym.make("FreeFloatingArm-v0", max_voltage=100.0)
    env.reset(seed=0)
    _, _, _, _, info = env.step(np.array([0.5, -2.0], dtype=np.float32))
    np.testing.assert_allclose(info["voltage"], [50.0, -100.0])
    assert info["action_clipped"] and info["saturated"].tolist() == [False, True]
    _, _, _, _, info = env.step(np.array([0.5, -0.5], dtype=np.float32))
    assert not info["action_clipped"] and not info["saturated"].any()


@pytest.mark.parametrize("bad", [[np.nan, 0.0], [0.0, np.inf]])
def test_non_finite_action_raises(bad):
    env = gym.make("FreeFloatingArm-v0")
    env.reset(seed=0)
    with pytest.raises(ValueError, match="action must be finite"):
        env.step(np.array(bad, dtype=np.float32))


def test_reward_terms_are_reported_and_add_up():
    env = gym.make("FreeFloatingArm-v0", error_weight=2.0, voltage_weight=0.5)
    env.reset(seed=0)
    _, reward, _, _, info = env.step(np.array([0.2, 0.4], dtype=np.float32))
    assert info["reward_tracking"] == pytest.approx(-2.0 * info["tracking_error"])
    assert info["reward_voltage"] == pytest.approx(-0.5 * (0.2**2 + 0.4**2), rel=1e-6)
    assert reward == pytest.approx(info["reward_tracking"] + info["reward_voltage"])


def test_info_momentum_is_conserved_from_rest():
    env = gym.make("FreeFloatingArm-v0")
    env.reset(seed=0)
    for _ in range(100):
        *_, info = env.step(env.action_space.sample())
    np.testing.assert_allclose(info["momentum"], 0.0, atol=1e-6)


def test_runaway_terminates_with_a_reason_and_finite_observation():
    env = gym.make("FreeFloatingArm-v0", max_voltage=1000.0, max_rate=5.0)
    env.reset(seed=0)
    for _ in range(3000):
        obs, _, terminated, truncated, info = env.step(np.array([1.0, 1.0], dtype=np.float32))
        if terminated:
            break
    assert terminated and not truncated and ffarm.TERMINATION_REASONS[info["termination_code"]] == "runaway state"
    assert env.unwrapped.termination_reason == "runaway state" and info["termination_code"] == 2
    assert all(np.all(np.isfinite(v)) for v in obs.values())


def test_tracking_error_bound_terminates():
    env = gym.make("FreeFloatingArm-v0", max_tracking_error=1.21)
    env.reset(seed=0)
    for _ in range(500):
        _, _, terminated, _, info = env.step(np.array([1.0, -1.0], dtype=np.float32))
        if terminated:
            break
    assert terminated and ffarm.TERMINATION_REASONS[info["termination_code"]] == "tracking error bound"


def test_torque_rate_is_measured_under_the_previous_voltage():
    env = gym.make("FreeFloatingArm-v0").unwrapped
    obs, _ = env.reset(seed=0)
    np.testing.assert_array_equal(obs["torque_rate"], 0.0)
    obs, *_ = env.step(np.array([0.1, 0.0], dtype=np.float32))
    s, m = env.state, env.plant_params.motor
    expected = m.k_tau * (25.0 - m.R * s[10:12] - m.k_e * s[8:10]) / m.L
    np.testing.assert_allclose(obs["torque_rate"], [expected[0], m.k_tau * (-m.R * s[11] - m.k_e * s[9]) / m.L])


def test_paper_disturbance_is_added_to_the_voltage():
    env = gym.make("FreeFloatingArmDisturbed-v1")
    env.reset(seed=0)
    _, _, _, _, info = env.step(np.zeros(2, dtype=np.float32))
    np.testing.assert_allclose(info["disturbance"], [1.5, 0.3])  # d(0)
    _, _, _, _, info = env.step(np.zeros(2, dtype=np.float32))
    np.testing.assert_allclose(info["disturbance"], [1.5 * np.exp(-0.02), 0.3 * np.cos(0.01)])


def test_reset_from_an_explicit_state():
    env = gym.make("FreeFloatingArm-v0").unwrapped
    state = plant.initial_state(np.array([0.1, 0.2, 0.3, -1.0, 1.5]))
    obs, _ = env.reset(seed=0, options={"state": state})
    np.testing.assert_allclose(obs["joint_pos"], [-1.0, 1.5])
    np.testing.assert_allclose(obs["base_pose"], [0.1, 0.2, 0.3])
    with pytest.raises(ValueError, match=r"options\['state'\] must be 12 finite real numbers"):
        env.reset(options={"state": [0.0] * 5})
    with pytest.raises(ValueError, match="reset options take only 'state'"):
        env.reset(options={"start": state})


# ---------------------------------------------------------------------------------------------
# Argument validation


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"dt": 0.0}, r"dt must be in \[1e-06, 1.0\], got 0.0"),
        ({"dt": 1e-300}, r"dt must be in \[1e-06, 1.0\], got 1e-300"),
        (
            {"duration": 1e7},
            r"duration must be at most 1000000 control periods .*duration <= 10000 s\), got 10000000.0",
        ),
        (
            {"initial_config": (0.0, 0.0, 1e308, 0.0, 0.0)},
            r"initial_config\[2\] \(th0, rad\) must be within \+-START_BOUND = 1e\+06",
        ),
        ({"dt": "fast"}, "dt must be a number"),
        ({"substeps": 2.5}, "substeps must be an integer"),
        ({"max_voltage": -5.0}, r"max_voltage must be in \(0.0"),
        ({"param_spread": 0.9}, r"param_spread must be in \[0.0, 0.5\]"),
        ({"joint_angle_noise": -1.0}, "joint_angle_noise must be in"),
        ({"obs_noise": float("nan")}, "obs_noise must be a number"),
        ({"disturbance": "wind"}, r"disturbance must be one of \['none', 'paper'\]"),
        ({"trajectory": "spiral"}, "trajectory must be one of"),
        ({"trajectory": {"kind": "circle", "radius": 0.3, "speed": 2}}, "trajectory 'circle' takes"),
        ({"true_params": "exact"}, "true_params must be one of the presets"),
        ({"nominal_params": 3}, "nominal_params must be a PlantParams"),
        ({"initial_config": (0.0, 0.0)}, "initial_config must be 5 finite numbers"),
        ({"render_mode": "ascii"}, "render_mode must be None or one of"),
    ],
)
def test_bad_arguments_raise_clear_errors(kwargs, message):
    with pytest.raises(ValueError, match=message):
        FreeFloatingArmEnv(**kwargs)


def test_user_spec_file_path(tmp_path):
    spec = tmp_path / "slow-circle.toml"
    spec.write_text('description = "mine"\n[env]\ntrajectory = { kind = "circle", omega = 0.5 }\nduration = 1.0\n')
    scenario = load_scenario(spec)
    env = scenario.make()
    assert scenario.name == "slow-circle" and env.unwrapped.trajectory.omega == 0.5
    with pytest.raises(ValueError, match="unknown scenario 'nope'; available: .*paper"):
        load_scenario("nope")
    bad = tmp_path / "bad.toml"
    bad.write_text("[env]\n[extra]\n")
    with pytest.raises(ValueError, match="unknown top-level keys"):
        load_scenario(bad)


# ---------------------------------------------------------------------------------------------
# Rendering


def test_render_rgb_array_frames():
    env = gym.make("FreeFloatingArm-v0", render_mode="rgb_array")
    env.reset(seed=0)
    first = env.render()
    for _ in range(30):
        env.step(np.array([0.5, -0.5], dtype=np.float32))
    frame = env.render()
    assert frame.dtype == np.uint8 and frame.ndim == 3 and frame.shape[2] == 3
    assert frame.shape == first.shape and not np.array_equal(frame, first)  # the arm moved
    env.close()


def test_record_video_wrapper(tmp_path):
    pytest.importorskip("moviepy")
    env = gym.wrappers.RecordVideo(
        gym.make("FreeFloatingArm-v0", render_mode="rgb_array", duration=0.2), str(tmp_path), disable_logger=True
    )
    env.reset(seed=0)
    done = False
    while not done:
        _, _, terminated, truncated, _ = env.step(env.action_space.sample())
        done = terminated or truncated
    env.close()
    assert list(tmp_path.glob("*.mp4"))


# ---------------------------------------------------------------------------------------------
# The docstring's tables are the code's


def _table(section: str) -> list[list[str]]:
    doc = inspect.getdoc(FreeFloatingArmEnv)
    body = doc.split(f"## {section}")[1].split("\n## ")[0]
    rows = [line for line in body.splitlines() if line.startswith("|")]
    return [[cell.strip() for cell in row.strip("|").split("|")] for row in rows[2:]]


def test_docstring_observation_table_matches_the_space():
    rows = _table("Observation Space")
    space = FreeFloatingArmEnv().observation_space
    assert [r[0] for r in rows] == list(OBSERVATION_KEYS) and set(space.spaces) == set(OBSERVATION_KEYS)
    for key, size, *_ in rows:
        assert space[key].shape == (int(size),), key


def test_docstring_action_table_matches_the_space():
    rows = _table("Action Space")
    space = FreeFloatingArmEnv().action_space
    assert len(rows) == space.shape[0]
    np.testing.assert_array_equal([float(r[2]) for r in rows], space.low)
    np.testing.assert_array_equal([float(r[3]) for r in rows], space.high)


def test_arguments_tables_are_made_from_the_one_definition():
    """The docstring's and docs/environment.md's Arguments tables are EnvConfig's fields (scripts/env_docs.py)."""
    table = markdown_table(env_arguments())
    doc = inspect.getdoc(FreeFloatingArmEnv).split("## Arguments\n\n")[1].split("\n\n## ")[0]
    assert doc == table, "the docstring's Arguments table is stale: run python scripts/env_docs.py"
    docs = (Path(__file__).resolve().parents[1] / "docs" / "environment.md").read_text()
    assert f"<!-- arguments:start -->\n{table}\n<!-- arguments:end -->" in docs, "run python scripts/env_docs.py"
    rows = _table("Arguments")
    assert [r[0] for r in rows] == [p for p in inspect.signature(FreeFloatingArmEnv.__init__).parameters if p != "self"]
    config_names = {f.name for f in dataclasses.fields(EnvConfig) if f.init}
    assert {r[0] for r in rows} == config_names | {a.name for a in SHELL_ARGUMENTS}
    assert all(r[3] and r[4] for r in rows)  # every argument has a unit ("-": none) and a meaning


@pytest.mark.parametrize(
    ("name", "allowed", "refused"),
    [
        ("param_spread", 0.5, 0.51),  # "fraction in [0, 0.5]"
        ("dt", 1.0, 1.01),  # "1e-6 to 1"
        ("dt", 1e-6, 0.9e-6),  # (with duration = 1 ms: at most 10^6 periods)
        ("measurement_delay", 100, 101),  # "0 to 100"
        ("encoder_resolution", 2**32, 2**32 + 1),  # "at most 2^32"
        ("duration", 1e6 * 0.01, 1.0001e6 * 0.01),  # "at most 10^6 periods" (of the default dt)
    ],
)
def test_the_ranges_the_arguments_table_states_are_enforced(name, allowed, refused):
    other = {"duration": 1e-3} if name == "dt" and allowed < 0.01 else {}
    EnvConfig(**{name: allowed}, **other)
    with pytest.raises(ValueError, match=name):
        EnvConfig(**{name: refused}, **other)


def _drifted(change) -> object:
    """A function whose signature is the environment's, with ``change`` applied to its parameter list."""

    def drifted(*args, **kwargs):
        pass

    signature = inspect.signature(FreeFloatingArmEnv.__init__)
    drifted.__signature__ = signature.replace(parameters=change(list(signature.parameters.values())))
    return drifted


def test_a_signature_that_drifts_from_envconfig_is_refused():
    assert [a.name for a in env_arguments(_drifted(lambda ps: ps))][:2] == ["render_mode", "true_params"]
    with pytest.raises(ValueError, match=r"lacks \['dt'\] and has \[\] besides"):
        env_arguments(_drifted(lambda ps: [p for p in ps if p.name != "dt"]))
    with pytest.raises(ValueError, match=r"lacks \[\] and has \['dt_s'\] besides"):
        env_arguments(_drifted(lambda ps: [*ps, ps[1].replace(name="dt_s")]))
    with pytest.raises(ValueError, match=r"dt: float = 0.02\) differs from its definition \(float = 0.01"):
        env_arguments(_drifted(lambda ps: [p.replace(default=0.02) if p.name == "dt" else p for p in ps]))
    with pytest.raises(ValueError, match=r"substeps: float = 4\) differs from its definition \(int = 4"):
        env_arguments(_drifted(lambda ps: [p.replace(annotation="float") if p.name == "substeps" else p for p in ps]))


def test_from_config_rebuilds_the_same_configuration():
    config = EnvConfig(
        dt=0.02, duration=1.0, param_spread=0.05, current_limit=2.0, payload={"capture_time": 0.5, "mass": 0.1}
    )
    assert FreeFloatingArmEnv.from_config(config).config == config


def test_version_is_exposed():
    assert re.match(r"\d+\.\d+", ffarm.__version__)


def test_readme_observation_table_is_the_docstrings():
    readme = (Path(__file__).resolve().parents[1] / "README.md").read_text()
    doc = inspect.getdoc(FreeFloatingArmEnv).split("## Observation Space")[1].split("\n## ")[0]
    table = [line.strip() for line in doc.splitlines() if line.startswith("|")]
    assert "\n".join(table) in readme
