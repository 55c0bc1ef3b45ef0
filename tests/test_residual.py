"""The residual wrapper: env checkers, exact reproduction of the base, clipping, info, errors."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from ffarm.control import make_baseline
from ffarm.environments.registration import load_scenario
from ffarm.environments.wrappers import FLAT_SIZE, ActionRepeat, FlatObservation, flatten_observation
from ffarm.learning.residual import ResidualWrapper, fade


def make(duration: float = 1.0, **kwargs) -> ResidualWrapper:
    return ResidualWrapper(load_scenario("uncertain").make(duration=duration), **kwargs)


class ConstantPolicy:
    """A base policy that always commands the same normalized action."""

    def __init__(self, action) -> None:
        self.action = np.asarray(action, dtype=np.float32)
        self.resets = 0

    def predict(self, observation, state=None, episode_start=None, deterministic=True):
        return self.action.copy(), None

    def reset(self) -> None:
        self.resets += 1


@pytest.mark.parametrize(
    "include_base_action, include_time, repeat", [(True, False, 1), (False, False, 1), (True, True, 5)]
)
def test_passes_gymnasium_and_sb3_env_checkers(include_base_action: bool, include_time: bool, repeat: int) -> None:
    from gymnasium.utils.env_checker import check_env as gymnasium_check
    from stable_baselines3.common.env_checker import check_env as sb3_check

    env = ActionRepeat(
        make(
            include_base_action=include_base_action,
            include_time=include_time,
            fade_out=(0.2, 0.6) if include_time else None,
        ),
        repeat,
    )
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # "is wrapped" and "infinite Box bounds" notes only
        gymnasium_check(env, skip_render_check=True)
        sb3_check(env, warn=False)
    assert env.observation_space.shape == (FLAT_SIZE + 2 * include_base_action + include_time,)


def test_zero_residual_reproduces_the_base_controller_exactly() -> None:
    seed, duration = 7, 1.5
    direct = load_scenario("uncertain").make(duration=duration)
    dsc = make_baseline("dsc", direct.unwrapped.nominal_model)
    obs, _ = direct.reset(seed=seed)
    dsc.reset()
    direct_voltages, direct_obs, done = [], [flatten_observation(obs)], False
    while not done:
        action, _ = dsc.predict(obs)
        obs, _, terminated, truncated, info = direct.step(action)
        direct_voltages.append(info["voltage"].copy())
        direct_obs.append(flatten_observation(obs))
        done = terminated or truncated

    env = make(duration)
    obs, _ = env.reset(seed=seed)
    voltages, observations, base, done = [], [obs[:FLAT_SIZE]], [], False
    while not done:
        obs, _, terminated, truncated, info = env.step(np.zeros(2, dtype=np.float32))
        voltages.append(info["voltage"].copy())
        base.append(info["base_voltage"].copy())
        observations.append(obs[:FLAT_SIZE])
        np.testing.assert_array_equal(info["residual_voltage"], 0.0)
        done = terminated or truncated
    assert len(voltages) == 150
    np.testing.assert_array_equal(np.array(voltages), np.array(direct_voltages))
    np.testing.assert_array_equal(np.array(observations), np.array(direct_obs))
    # The base commands (before the env's clip) are the voltages applied when none saturates.
    np.testing.assert_allclose(np.clip(base, -250, 250), voltages, rtol=0, atol=1e-9)


def test_base_is_reset_with_the_env() -> None:
    env = make(0.5)
    first = []
    for _ in range(2):  # the second episode must not inherit the DSC's adapted weights
        env.reset(seed=3)
        first.append([env.step(np.array([0.3, -0.2]))[4]["voltage"].copy() for _ in range(50)])
    np.testing.assert_array_equal(first[0], first[1])
    base = ConstantPolicy([0.1, 0.2])
    wrapped = ResidualWrapper(load_scenario("paper").make(duration=0.1), base=base)
    wrapped.reset(seed=0)
    wrapped.reset(seed=1)
    assert base.resets == 2


def test_voltage_is_base_plus_scaled_residual_clipped() -> None:
    env = ResidualWrapper(load_scenario("paper").make(duration=1.0), base=ConstantPolicy([0.9, -0.1]), scale=50.0)
    env.reset(seed=0)
    _, _, _, _, info = env.step(np.array([0.6, -0.4], dtype=np.float32))
    np.testing.assert_allclose(info["base_voltage"], [225.0, -25.0], rtol=1e-6)
    np.testing.assert_allclose(info["residual_voltage"], [30.0, -20.0], rtol=1e-6)
    np.testing.assert_allclose(info["voltage"], [250.0, -45.0], rtol=1e-6)  # 225 + 30 clipped to max_voltage
    assert info["action_clipped"] and info["saturated"][0] and not info["saturated"][1]
    _, _, _, _, info = env.step(np.array([3.0, -7.0]))  # the agent's action is clipped to [-1, 1] first
    np.testing.assert_allclose(info["residual_voltage"], [50.0, -50.0])
    np.testing.assert_allclose(info["voltage"], [250.0, -75.0], rtol=1e-6)
    for bad in ([np.nan, 0.0], [0.0, np.inf]):
        with pytest.raises(ValueError, match="finite"):
            env.step(np.array(bad))
    with pytest.raises(ValueError, match="shape"):
        env.step(np.zeros(3))


def test_observation_and_info_keys() -> None:
    env = ResidualWrapper(load_scenario("paper").make(duration=1.0), base=ConstantPolicy([1.7, -0.3]))
    obs, info = env.reset(seed=0)
    assert obs.dtype == np.float32 and obs.shape == (FLAT_SIZE + 2,)
    np.testing.assert_allclose(obs[FLAT_SIZE:], [1.0, -0.3], rtol=1e-6)  # the base's command, clipped
    assert "base_voltage" not in info
    obs, reward, terminated, truncated, info = env.step(np.zeros(2))
    assert {"base_voltage", "residual_voltage", "voltage", "tracking_error", "reward_tracking"} <= set(info)
    assert isinstance(reward, float) and not terminated and not truncated
    np.testing.assert_allclose(env.base_action, [1.7, -0.3], rtol=1e-6)


def test_bad_arguments_name_the_argument() -> None:
    for scale in (0.0, -5.0, float("nan"), True, "20"):
        with pytest.raises(ValueError, match="scale"):
            make(scale=scale)
    with pytest.raises(ValueError, match="unknown baseline 'pid'.*dsc"):
        make(base="pid")
    with pytest.raises(ValueError, match="base must be"):
        make(base=42)
    with pytest.raises(ValueError, match="include_base_action"):
        make(include_base_action="yes")
    with pytest.raises(TypeError, match="Dict observation"):
        ResidualWrapper(FlatObservation(load_scenario("paper").make()))
    with pytest.raises(ValueError, match="no parameter"):
        make(base_kwargs={"not_a_gain": 1.0})


def test_training_reward_terms() -> None:
    plain = ResidualWrapper(load_scenario("paper").make(duration=1.0), base=ConstantPolicy([0.2, 0.1]))
    shaped = ResidualWrapper(
        load_scenario("paper").make(duration=1.0),
        base=ConstantPolicy([0.2, 0.1]),
        residual_penalty=0.5,
        log_error_weight=0.2,
        log_error_scale=0.02,
    )
    plain.reset(seed=0)
    shaped.reset(seed=0)
    a = np.array([0.6, -0.8])
    _, r_plain, _, _, info_plain = plain.step(a)
    _, r_shaped, _, _, info = shaped.step(a)
    assert r_plain == pytest.approx(info_plain["reward_tracking"] + info_plain["reward_voltage"])
    assert info["reward_residual"] == pytest.approx(-0.5 * 1.0)
    assert info["reward_log_error"] == pytest.approx(-0.2 * np.log1p(info["tracking_error"] / 0.02))
    assert r_shaped == pytest.approx(r_plain + info["reward_residual"] + info["reward_log_error"])
    assert info_plain["reward_residual"] == 0.0 and info_plain["reward_log_error"] == 0.0
    for name in ("residual_penalty", "log_error_weight"):
        with pytest.raises(ValueError, match=name):
            make(**{name: -1.0})
    with pytest.raises(ValueError, match="log_error_scale"):
        make(log_error_scale=0.0)


def test_time_feature_and_fade_out_of_the_authority() -> None:
    env = ResidualWrapper(
        load_scenario("paper").make(duration=1.0),
        base=ConstantPolicy([0.1, -0.1]),
        scale=40.0,
        include_time=True,
        fade_out=(0.2, 0.6),
    )
    obs, _ = env.reset(seed=0)
    assert obs.shape == (FLAT_SIZE + 3,) and obs[-1] == pytest.approx(1.0)
    dt = env.unwrapped.dt
    for k in range(100):
        t = k * dt  # the time of the observation the action answers
        obs, _, _, truncated, info = env.step(np.array([1.0, -0.5]))
        expected = 40.0 * min(1.0, max(0.0, (0.6 - t) / 0.4)) * np.array([1.0, -0.5])
        np.testing.assert_allclose(info["residual_voltage"], expected, atol=1e-9)
        np.testing.assert_allclose(info["voltage"], 250.0 * np.array([0.1, -0.1]) + expected, rtol=1e-6, atol=1e-9)
        assert obs[-1] == pytest.approx(np.exp(-(k + 1) * dt), rel=1e-6)
    assert truncated
    assert fade(0.0, (0.2, 0.6)) == 1.0 and fade(0.4, (0.2, 0.6)) == pytest.approx(0.5) and fade(0.7, (0.2, 0.6)) == 0.0
    assert fade(100.0, None) == 1.0
    for bad in ((0.6, 0.2), (-1.0, 2.0), (1.0, float("inf")), "soon", (1.0,)):
        with pytest.raises(ValueError, match="fade_out"):
            make(fade_out=bad)
    with pytest.raises(ValueError, match="include_time"):
        make(include_time=1)


def test_action_repeat_holds_the_action_and_sums_the_rewards() -> None:
    duration, repeat = 0.23, 5  # 23 control periods: the last agent step is cut to 3 by the horizon
    single = make(duration)
    held = ActionRepeat(make(duration), repeat)
    single.reset(seed=4)
    held.reset(seed=4)
    rng = np.random.default_rng(0)
    steps = 0
    while True:
        a = rng.uniform(-1, 1, size=2)
        obs, reward, terminated, truncated, info = held.step(a)
        expected = []
        for _ in range(len(info["step_infos"])):
            single_obs, r, _, single_truncated, single_info = single.step(a)
            expected.append(r)
        steps += 1
        np.testing.assert_array_equal(obs, single_obs)
        assert reward == pytest.approx(sum(expected), rel=1e-12)
        np.testing.assert_array_equal(info["voltage"], single_info["voltage"])
        assert len(info["step_infos"]) == (repeat if not truncated else 3)
        if truncated or terminated:
            break
    assert steps == 5 and single_truncated
    for bad in (0, -2, 1.5, True):
        with pytest.raises(ValueError, match="repeat"):
            ActionRepeat(make(duration), bad)


class RecordingPolicy(ConstantPolicy):
    """A constant base that keeps every observation it was shown."""

    def __init__(self, action) -> None:
        super().__init__(action)
        self.seen: list[dict] = []

    def predict(self, observation, state=None, episode_start=None, deterministic=True):
        self.seen.append({k: np.array(v) for k, v in observation.items()})
        return super().predict(observation)


def test_velocity_residual_shifts_the_reference_the_base_sees() -> None:
    base = RecordingPolicy([0.2, -0.1])
    env = ResidualWrapper(
        load_scenario("paper").make(duration=1.0),
        base=base,
        target="velocity",
        scale=0.4,
        include_time=True,
        fade_out=(0.02, 0.06),
    )
    obs, _ = env.reset(seed=0)
    assert obs.shape == (FLAT_SIZE + 1,) and not env.include_base_action
    assert base.seen == []  # queried only once the agent's action is known
    for k in range(8):
        _, _, _, _, info = env.step(np.array([1.0, -0.5]))
        expected = 0.4 * min(1.0, max(0.0, (0.06 - k * 0.01) / 0.04)) * np.array([1.0, -0.5])
        np.testing.assert_allclose(info["residual_velocity"], expected, atol=1e-12)
        np.testing.assert_allclose(info["voltage"], [50.0, -25.0], rtol=1e-6)  # the base's command, applied as is
        assert "residual_voltage" not in info
    # What the base saw: the env's own observation except for the shifted velocity reference.
    direct = load_scenario("paper").make(duration=1.0)
    direct_obs, _ = direct.reset(seed=0)
    for k in range(8):
        seen = base.seen[k]
        shift = 0.4 * min(1.0, max(0.0, (0.06 - k * 0.01) / 0.04)) * np.array([1.0, -0.5])
        np.testing.assert_allclose(seen["target_vel"], direct_obs["target_vel"] + shift, atol=1e-12)
        for key in direct_obs:
            if key != "target_vel":
                np.testing.assert_array_equal(seen[key], direct_obs[key], err_msg=key)
        direct_obs, *_ = direct.step(np.float32([0.2, -0.1]).astype(np.float64))  # what the base returns


def test_zero_velocity_residual_reproduces_the_dsc_exactly() -> None:
    seed, duration = 5, 1.0
    direct = load_scenario("uncertain").make(duration=duration)
    dsc = make_baseline("dsc", direct.unwrapped.nominal_model)
    obs, _ = direct.reset(seed=seed)
    expected = []
    for _ in range(100):
        obs, *_, info = direct.step(dsc.predict(obs)[0])
        expected.append(info["voltage"].copy())
    env = make(duration, target="velocity")
    env.reset(seed=seed)
    got = [env.step(np.zeros(2))[4]["voltage"].copy() for _ in range(100)]
    np.testing.assert_array_equal(got, expected)


def test_velocity_residual_arguments() -> None:
    with pytest.raises(ValueError, match="include_base_action needs target='voltage'"):
        make(target="velocity", include_base_action=True)
    with pytest.raises(ValueError, match="target must be one of"):
        make(target="torque")
    with pytest.raises(ValueError, match=r"scale must be a positive finite number \(m/s\)"):
        make(target="velocity", scale=-0.1)
    assert make(target="velocity").scale == 0.5 and make().scale == 20.0


def test_on_positions_only_a_velocity_residual_rides_on_dsc_observer_and_a_zero_one_is_it_exactly() -> None:
    """Output feedback: the agent sees the flat view of what the env observes (no rates), the base
    estimates the rates itself; with a zero residual the episode is dsc-observer's, bit for bit."""
    from gymnasium import spaces

    from ffarm.environments.wrappers import flat_size

    seed, periods = 20000, 100
    direct = load_scenario("no-velocity").make(duration=1.0)
    observer = make_baseline("dsc-observer", direct.unwrapped.nominal_model)
    obs, _ = direct.reset(seed=seed)
    expected = []
    for _ in range(periods):
        obs, *_, info = direct.step(observer.predict(obs)[0])
        expected.append(info["voltage"].copy())
    env = ResidualWrapper(
        load_scenario("no-velocity").make(duration=1.0), base="dsc-observer", target="velocity", include_time=True
    )
    assert isinstance(direct.observation_space, spaces.Dict)
    assert (
        env.observation_space.shape == (flat_size(direct.observation_space) + 1,)
        and flat_size(direct.observation_space) < FLAT_SIZE
    )
    first, _ = env.reset(seed=seed)
    assert first.shape == env.observation_space.shape and np.all(np.isfinite(first))
    got = [env.step(np.zeros(2))[4]["voltage"].copy() for _ in range(periods)]
    np.testing.assert_array_equal(got, expected)


def test_a_base_that_needs_rates_is_refused_on_positions_only_with_the_way_out() -> None:
    from ffarm.control.policy import MissingObservation

    for base in ("dsc", "computed-torque"):
        with pytest.raises(MissingObservation, match="'dsc-observer'"):
            ResidualWrapper(load_scenario("no-velocity").make(), base=base, target="velocity")
