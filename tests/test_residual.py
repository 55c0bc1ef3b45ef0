"""The residual wrapper: env checkers, exact reproduction of the base, clipping, info, errors."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from ffarm.controllers import make_baseline
from ffarm.residual import ResidualWrapper
from ffarm.scenarios import load_scenario
from ffarm.wrappers import FLAT_SIZE, FlatObservation, flatten_observation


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


@pytest.mark.parametrize("include_base_action", [True, False])
def test_passes_gymnasium_and_sb3_env_checkers(include_base_action: bool) -> None:
    from gymnasium.utils.env_checker import check_env as gymnasium_check
    from stable_baselines3.common.env_checker import check_env as sb3_check

    env = make(include_base_action=include_base_action)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # "is wrapped" and "infinite Box bounds" notes only
        gymnasium_check(env, skip_render_check=True)
        sb3_check(env, warn=False)
    assert env.observation_space.shape == (FLAT_SIZE + 2 * include_base_action,)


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
    shaped = ResidualWrapper(load_scenario("paper").make(duration=1.0), base=ConstantPolicy([0.2, 0.1]),
                             residual_penalty=0.5, log_error_weight=0.2, log_error_scale=0.02)  # fmt: skip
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
