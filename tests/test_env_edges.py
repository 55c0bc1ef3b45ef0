"""The environments at the edges of their input (issue 12, items 1, 5, 8, 9).

Start states far outside the plant's range, actions that are not two real numbers, scenario
specs with absurd horizons or steps, and Gymnasium's and sb3-contrib's time wrappers, which
read the registration's ``max_episode_steps``.
"""

from __future__ import annotations

import re

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.wrappers import TimeAwareObservation

import ffarm  # noqa: F401 - registers the ids
from ffarm import TERMINATION_REASONS, cli
from ffarm.environments.arm import FreeFloatingArmEnv
from ffarm.environments.config import MAX_STEPS, START_BOUND, EnvConfig
from ffarm.environments.registration import load_scenario, scenario_names
from ffarm.environments.vector import FreeFloatingArmVectorEnv

IDS = [load_scenario(name).id for name in scenario_names()]


def finite(obs: dict[str, np.ndarray]) -> bool:
    return all(np.all(np.isfinite(value)) for value in obs.values())


def paper_start() -> np.ndarray:
    return FreeFloatingArmEnv().state


# ----------------------------------------------------------------------------------------------
# Item 1: start states


@pytest.mark.parametrize(
    ("entry", "name", "bound"),
    [
        (0, "x0", "START_BOUND = 1e+06"),
        (1, "y0", "START_BOUND = 1e+06"),
        (2, "th0", "START_BOUND = 1e+06"),
        (3, "q1", "START_BOUND = 1e+06"),
        (4, "q2", "START_BOUND = 1e+06"),
        (5, "dx0", "START_BOUND = 1e+06"),
        (6, "dy0", "START_BOUND = 1e+06"),
        (7, "dth0", "max_rate = 100"),
        (8, "dq1", "max_rate = 100"),
        (9, "dq2", "max_rate = 100"),
        (10, "i1", "max_current = 1000"),
        (11, "i2", "max_current = 1000"),
    ],
)
@pytest.mark.parametrize("value", [1e308, -1e6 * (1 + 1e-15) - 1e3])
def test_a_start_beyond_its_bound_is_refused_naming_the_entry_value_and_bound(entry, name, bound, value):
    env = FreeFloatingArmEnv()
    env.reset(seed=3)
    before, rng = env.state, env.np_random.bit_generator.state
    state = paper_start()
    state[entry] = value
    message = rf"options\['state'\]\[{entry}\] \({name}, .*\) must be within {re.escape(f'+-{bound}, got {value!r}')}"
    with pytest.raises(ValueError, match=message):
        env.reset(seed=5, options={"state": state})
    np.testing.assert_array_equal(env.state, before)  # a refused reset changes nothing, not even the seed
    assert env.np_random.bit_generator.state == rng
    venv = FreeFloatingArmVectorEnv(3)
    rows = np.tile(paper_start(), (3, 1))
    rows[2, entry] = value
    with pytest.raises(ValueError, match=rf"options\['state'\]\[2\]\[{entry}\] \({name}, "):
        venv.reset(seed=0, options={"state": rows})


@pytest.mark.parametrize("bad", [[0.0] * 5, [0.0] * 11 + [1j], [True] * 12, ["0"] * 12, None, [0.0] * 11 + [np.nan]])
def test_a_start_that_is_not_12_finite_real_numbers_is_refused(bad):
    with pytest.raises(ValueError, match=r"options\['state'\] must be 12 finite real numbers"):
        FreeFloatingArmEnv().reset(options={"state": bad})


def test_every_start_within_the_bounds_gives_finite_observations_and_rewards():
    # The corners of the bounds: angles at +-1e6 rad, rates at +-max_rate, currents at +-max_current.
    rng = np.random.default_rng(0)
    env, venv = FreeFloatingArmEnv(), FreeFloatingArmVectorEnv(16)
    bound = np.array([START_BOUND] * 7 + [100.0] * 3 + [1000.0] * 2)
    states = bound * rng.choice([-1.0, 1.0, 0.0, 0.5], size=(64, 12))
    reasons = set()
    for k in range(0, 64, 16):
        obs, _ = venv.reset(options={"state": states[k : k + 16]})
        assert finite(obs)
        for action in ([1.0, -1.0], [0.0, 0.0]):
            obs, reward, terminated, _, info = venv.step(np.tile(action, (16, 1)))
            assert finite(obs) and np.all(np.isfinite(reward)) and np.all(np.isfinite(info["tracking_error"]))
            reasons |= {TERMINATION_REASONS[code] for code in info["termination_code"][terminated]}
            venv.reset(options={"state": states[k : k + 16]})
    for state in states[:8]:
        obs, _ = env.reset(options={"state": state})
        assert finite(obs)
        obs, reward, *_ = env.step(np.array([1.0, 1.0]))
        assert finite(obs) and np.isfinite(reward)
    assert reasons <= {"runaway state", "tracking error bound"}


@pytest.mark.parametrize("action", [[1.0, 1.0], [1.0, -1.0], [0.0, 0.0]])
def test_starts_at_the_rate_and_current_bounds_that_run_away_end_as_runaway(action):
    # Every corner of the rate and current bounds (3^5 starts), one period: before the bounds a
    # joint rate of 1e6 rad/s ended as "non-finite state"; now a start is never worse than a runaway.
    corners = np.array(np.meshgrid(*[[-1.0, 0.0, 1.0]] * 5)).reshape(5, -1).T * [100.0, 100.0, 100.0, 1000.0, 1000.0]
    states = np.tile(paper_start(), (len(corners), 1))
    states[:, 7:] = corners
    venv = FreeFloatingArmVectorEnv(len(states))
    venv.reset(options={"state": states})
    obs, reward, terminated, _, info = venv.step(np.tile(action, (len(states), 1)))
    assert finite(obs) and np.all(np.isfinite(reward))
    reasons = [TERMINATION_REASONS[code] for code in info["termination_code"][terminated]]
    assert len(reasons) > len(states) // 2 and set(reasons) == {"runaway state"}
    single = FreeFloatingArmEnv()
    k = int(np.flatnonzero(terminated)[0])
    single.reset(options={"state": states[k]})
    assert TERMINATION_REASONS[single.step(np.array(action))[4]["termination_code"]] == "runaway state"


# ----------------------------------------------------------------------------------------------
# Item 8: actions


BAD_ACTIONS = [
    (np.array([0.5 + 0.5j, 0.0]), TypeError, "complex numbers"),
    ({"a": 1}, TypeError, "Python objects"),
    ("ab", TypeError, "strings"),
    (["1", "0"], TypeError, "strings"),
    (None, TypeError, "Python objects"),
    (np.array([True, False]), TypeError, "booleans"),
    ([[0.0, 0.0], [1.0]], ValueError, "real numbers of shape"),
    (np.zeros(3), ValueError, r"got shape \(3,\)"),
    (np.zeros((1, 2)), ValueError, r"got shape \(1, 2\)"),
    (0.5, ValueError, r"got shape \(\)"),
    (np.array([np.nan, 0.0]), ValueError, "finite"),
]


@pytest.mark.parametrize(("action", "error", "what"), BAD_ACTIONS)
@pytest.mark.parametrize("obs_noise", [0.0, 0.01])
def test_a_bad_action_is_refused_naming_action_and_changes_nothing(action, error, what, obs_noise):
    env, twin = FreeFloatingArmEnv(obs_noise=obs_noise), FreeFloatingArmEnv(obs_noise=obs_noise)
    env.reset(seed=1)
    twin.reset(seed=1)
    env.step(np.array([0.3, -0.2]))
    twin.step(np.array([0.3, -0.2]))
    with pytest.raises(error, match=rf"action must .*{what}") as caught:
        env.step(action)
    if error is not ValueError or what != "finite":
        assert "real numbers of shape (2,)" in str(caught.value)  # what is allowed
    assert env.steps == twin.steps == 1
    np.testing.assert_array_equal(env.state, twin.state)
    step, again = env.step(np.array([0.1, 0.1])), twin.step(np.array([0.1, 0.1]))  # the noise stream did not move
    for key in step[0]:
        np.testing.assert_array_equal(step[0][key], again[0][key])


@pytest.mark.parametrize(("action", "error", "what"), BAD_ACTIONS[:6])
def test_the_vector_env_refuses_bad_actions_alike(action, error, what):
    venv = FreeFloatingArmVectorEnv(2)
    venv.reset(seed=0)
    before = venv.sim.S.copy()
    rows = np.stack([action] * 2) if isinstance(action, np.ndarray) else [action, action]
    with pytest.raises(error, match=rf"actions must be real numbers of shape \(2, 2\).*{what}"):
        venv.step(rows)
    np.testing.assert_array_equal(venv.sim.S, before)
    assert not venv.sim.steps.any()


def test_real_actions_of_any_dtype_are_accepted_and_agree():
    rewards = []
    for action in ([1, 0], np.array([1, 0], dtype=np.int8), np.array([1.0, 0.0], dtype=np.float16), (1.0, 0.0)):
        env = FreeFloatingArmEnv()
        env.reset(seed=0)
        rewards.append(env.step(action)[1])
    assert len(set(rewards)) == 1


# ----------------------------------------------------------------------------------------------
# Item 5: limits of the configuration and of scenario specs


def test_the_configuration_limits_name_the_argument_and_range():
    with pytest.raises(ValueError, match=r"dt must be in \[1e-06, 1.0\], got 1e-300"):
        EnvConfig(dt=1e-300)
    with pytest.raises(ValueError, match=rf"duration must be at most {MAX_STEPS} control periods"):
        EnvConfig(duration=1e7)
    assert EnvConfig(duration=MAX_STEPS * 0.01).max_steps == MAX_STEPS  # the limit itself is allowed


SPEC = 'id = "Mine-v0"\ndescription = "mine"\n[env]\n'


@pytest.mark.parametrize(
    ("body", "message"),
    [
        ("duration = 1e7\n", r"\[env\] duration must be at most 1000000 control periods"),
        ("dt = 1e-300\n", r"\[env\] dt must be in \[1e-06, 1.0\], got 1e-300"),
        ('render_mode = "human"\n', r"\[env\] render_mode is not a scenario setting"),
        ("durration = 5.0\n", r"\[env\]: unknown keys \['durration'\]"),
        ('trajectory = "spiral"\n', r"\[env\] .*trajectory"),
        ("initial_config = [0.0, 0.0, 1e308, 0.0, 0.0]\n", r"\[env\] initial_config\[2\] \(th0, rad\)"),
    ],
)
def test_a_bad_scenario_spec_names_the_file_and_key(tmp_path, body, message, capsys):
    spec = tmp_path / "bad.toml"
    spec.write_text(SPEC + body)
    with pytest.raises(ValueError, match=rf"scenario spec {spec}: {message}"):
        load_scenario(spec)
    assert (
        cli.main(
            [
                "score",
                "--policies",
                "zero",
                "--scenarios",
                str(spec),
                "--out",
                str(tmp_path / "out"),
                "--no-progress",
                "--no-plots",
            ]
        )
        == 2
    )
    err = capsys.readouterr().err
    assert err.startswith("ffarm score: error: scenario spec") and str(spec) in err and "Traceback" not in err
    assert not (tmp_path / "out").exists()


def test_a_spec_that_is_not_utf8_names_the_file(tmp_path, capsys):
    spec = tmp_path / "latin.toml"
    spec.write_bytes((SPEC + 'description = "Schwerpunkt \u00e4"\n').encode("latin-1"))
    with pytest.raises(ValueError, match=rf"scenario spec {spec} is not UTF-8 text"):
        load_scenario(spec)
    assert (
        cli.main(
            [
                "score",
                "--policies",
                "zero",
                "--scenarios",
                str(spec),
                "--out",
                str(tmp_path / "out"),
                "--no-progress",
                "--no-plots",
            ]
        )
        == 2
    )
    assert "ffarm score: error: scenario spec" in capsys.readouterr().err


# ----------------------------------------------------------------------------------------------
# Item 9: the registration's max_episode_steps


@pytest.mark.parametrize("env_id", IDS)
def test_every_id_is_registered_with_its_horizon(env_id):
    spec = gym.spec(env_id)
    config = EnvConfig(**spec.kwargs)
    assert spec.max_episode_steps == round(config.duration / config.dt) == 3000


def truncation_steps(env: gym.Env, limit: int) -> list[int]:
    env.reset(seed=0)
    truncated_at = []
    for k in range(1, limit + 1):
        _, _, terminated, truncated, _ = env.step(np.zeros(2))
        assert not terminated
        if truncated:
            truncated_at.append(k)
            break
    return truncated_at


def test_the_time_limit_and_the_env_truncate_at_the_same_step():
    env = gym.make("FreeFloatingArm-v0")
    assert isinstance(env, gym.wrappers.TimeLimit) and env.spec.max_episode_steps == 3000
    assert truncation_steps(env, 3001) == [3000]
    # the env itself truncates there too, without the wrapper
    assert truncation_steps(gym.make("FreeFloatingArm-v0", max_episode_steps=-1), 3001) == [3000]


def test_a_duration_given_to_make_truncates_the_episode():
    assert truncation_steps(gym.make("FreeFloatingArm-v0", duration=5.0), 3001) == [500]
    # a longer one needs max_episode_steps too, or Gymnasium's TimeLimit cuts it at the registered step
    assert truncation_steps(gym.make("FreeFloatingArm-v0", duration=31.0), 3101) == [3000]
    longer = gym.make("FreeFloatingArm-v0", duration=31.0, max_episode_steps=3100)
    assert truncation_steps(longer, 3101) == [3100]
    made = load_scenario("paper").make(duration=31.0)  # Scenario.make passes the horizon to the TimeLimit
    assert made.spec.max_episode_steps == 3100 and truncation_steps(made, 3101) == [3100]


def test_time_aware_observation_accepts_the_env_and_ends_at_the_horizon():
    # The Dict observation has its own "time" (s) already, so Gymnasium's key needs another name;
    # the flat view takes the wrapper's defaults.
    from ffarm.environments.wrappers import FlatObservation

    for env, steps_of in (
        (
            TimeAwareObservation(gym.make("FreeFloatingArm-v0"), flatten=False, dict_time_key="elapsed_steps"),
            lambda obs: obs["elapsed_steps"],
        ),
        (TimeAwareObservation(FlatObservation(gym.make("FreeFloatingArm-v0"))), lambda obs: obs[-1]),
    ):
        obs, _ = env.reset(seed=0)
        assert steps_of(obs) == 0 and env.observation_space.contains(obs)
        for _ in range(3000):
            obs, _, _, truncated, _ = env.step(np.zeros(2, dtype=np.float32))
        assert truncated and steps_of(obs) == 3000 and env.observation_space.contains(obs)


def test_sb3_contrib_time_feature_sees_3000_steps():
    wrappers = pytest.importorskip("sb3_contrib.common.wrappers")
    from ffarm.environments.wrappers import FlatObservation

    env = wrappers.TimeFeatureWrapper(FlatObservation(gym.make("FreeFloatingArm-v0")))
    assert env._max_steps == 3000
    obs, _ = env.reset(seed=0)
    assert obs[-1] == 1.0
    for _ in range(3000):
        obs, _, _, truncated, _ = env.step(np.zeros(2, dtype=np.float32))
    assert truncated and obs[-1] == 0.0 and env.observation_space.contains(obs)


def test_make_vec_with_the_vector_entry_point_truncates_at_the_registered_horizon():
    venv = gym.make_vec("FreeFloatingArm-v0", num_envs=2, vectorization_mode="vector_entry_point")
    assert isinstance(venv.unwrapped, FreeFloatingArmVectorEnv) and venv.unwrapped.max_steps == 3000
    venv.reset(seed=0)
    for k in range(1, 3001):
        _, _, terminated, truncated, _ = venv.step(np.zeros((2, 2)))
        assert not terminated.any() and truncated.all() == (k == 3000)
    short = gym.make_vec("FreeFloatingArm-v0", num_envs=2, vectorization_mode="vector_entry_point", duration=5.0)
    assert short.unwrapped.max_steps == 500
    longer = {"num_envs": 2, "vectorization_mode": "vector_entry_point", "duration": 60.0}
    # the registered limit, as gym.make's
    assert gym.make_vec("FreeFloatingArm-v0", **longer).unwrapped.max_steps == 3000
    assert gym.make_vec("FreeFloatingArm-v0", **longer, max_episode_steps=6000).unwrapped.max_steps == 6000
    assert gym.make_vec("FreeFloatingArm-v0", **longer, max_episode_steps=-1).unwrapped.max_steps == 6000
    with pytest.raises(ValueError, match=r"max_episode_steps must be in \[1, inf\], got 0"):
        gym.make_vec("FreeFloatingArm-v0", **longer, max_episode_steps=0)


@pytest.mark.parametrize(
    "name",
    ["obs_noise", "max_voltage", "error_weight", "voltage_weight", "max_tracking_error", "max_rate", "max_current"],
)
def test_settings_that_could_overflow_an_observation_or_reward_are_bounded(name):
    # e.g. max_current = 1e308 would admit a start current of 1e308, an infinite torque
    with pytest.raises(ValueError, match=rf"{name} must be in .*1000000.0\], got 1e\+308"):
        EnvConfig(**{name: 1e308})
    EnvConfig(**{name: 1e6})
