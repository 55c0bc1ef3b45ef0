"""The one episode loop: its signals against a plain Gymnasium loop, what it records and probes, how it fails."""

from __future__ import annotations

import numpy as np
import pytest

from ffarm.control import make_baseline
from ffarm.environments.registration import load_scenario
from ffarm.environments.wrappers import ActionRepeat
from ffarm.evaluation import episode_metrics, make_env, rollout
from ffarm.policies import resolve_policy


def dsc_build(env):
    return make_baseline("dsc", env.unwrapped.nominal_model), env


class Counting:
    """A zero action, NaN after ``nan_after`` calls; counts its calls and keeps the ``deterministic`` flags."""

    def __init__(self, nan_after: int | None = None) -> None:
        self.calls, self.nan_after, self.flags = 0, nan_after, []

    def predict(self, observation, state=None, episode_start=None, deterministic=True):
        self.calls += 1
        self.flags.append(deterministic)
        bad = self.nan_after is not None and self.calls > self.nan_after
        return np.full(2, np.nan if bad else 0.0), state


def test_dsc_on_paper_matches_a_plain_loop_and_the_trapezoid():
    kwargs = load_scenario("paper").kwargs
    env = make_env(kwargs)
    policy = make_baseline("dsc", env.unwrapped.nominal_model)
    obs, info = env.reset(seed=0)
    errors, voltages, done = [info["tracking_error"]], [], False
    while not done:
        action, _ = policy.predict(obs)
        obs, _, terminated, truncated, info = env.step(action)
        errors.append(info["tracking_error"])
        voltages.append(info["voltage"])
        done = terminated or truncated
    episode = rollout(dsc_build, kwargs, seed=0)
    s = episode.signals
    assert s.steps == len(voltages) == s.horizon_steps == 3000
    assert not s.failed and s.termination_reason is None
    np.testing.assert_allclose(s.position_error, errors, rtol=1e-12, atol=1e-15)
    np.testing.assert_array_equal(s.voltage, voltages)
    dt = s.dt
    trapezoid = dt * (np.sum(errors) - (errors[0] + errors[-1]) / 2)
    m = episode_metrics(s)
    assert m["p_pos"] == pytest.approx(trapezoid, rel=1e-12)
    # the paper run (README); 1.2182 m s with the left rectangle rule
    assert m["p_pos"] == pytest.approx(1.212, abs=0.001)
    np.testing.assert_array_equal(episode.time, np.arange(3001) * dt)


def test_record_and_probe_shapes_and_values():
    kwargs = {**load_scenario("paper").kwargs, "duration": 0.5}
    built = {}

    def build(env):
        built["policy"] = make_baseline("dsc", env.unwrapped.nominal_model)
        return built["policy"], env

    episode = rollout(
        build,
        kwargs,
        seed=0,
        record=("base_pose", "joint_pos", "ee_pos"),
        probe=lambda policy: {"w_norms": policy.w_norms[0]},
    )
    n = episode.signals.steps
    assert n == 50
    assert {k: v.shape for k, v in episode.observed.items()} == {
        "base_pose": (51, 3),
        "joint_pos": (51, 2),
        "ee_pos": (51, 2),
    }
    # no sensor noise: the observation is the truth
    np.testing.assert_array_equal(episode.observed["ee_pos"], episode.ee_pos)
    assert episode.ee_pos.shape == episode.target_pos.shape == (51, 2)
    w = episode.probed["w_norms"]
    assert w.shape == (n, 3)
    np.testing.assert_array_equal(w[-1], built["policy"].w_norms[0])  # the last row is the state after the last period
    assert not np.array_equal(w[0], w[-1])  # rows are copies, taken as the weights adapt


def test_the_probe_runs_once_per_control_period_under_an_action_repeat():
    kwargs = {**load_scenario("paper").kwargs, "duration": 0.5}
    policy = Counting()
    episode = rollout(
        lambda env: (policy, ActionRepeat(env, repeat=5)),
        kwargs,
        seed=0,
        probe=lambda p: {"calls": p.calls},
        deterministic=False,
    )
    assert policy.calls == 10 and episode.signals.steps == 50
    np.testing.assert_array_equal(episode.probed["calls"], np.repeat(np.arange(1, 11), 5))
    assert policy.flags == [False] * 10


def test_a_non_finite_action_ends_the_episode_as_a_failure():
    kwargs = {**load_scenario("paper").kwargs, "duration": 1.0}
    episode = rollout(lambda env: (Counting(nan_after=10), env), kwargs, seed=0, probe=lambda p: {"calls": p.calls})
    s = episode.signals
    assert s.failed and s.termination_reason == "non-finite action"
    assert s.steps == 10 and s.horizon_steps == 100 and len(s.position_error) == 11
    assert episode.probed["calls"].shape == (10,)
    assert episode_metrics(s)["settling_time"] is None and episode_metrics(s)["failed"] is True


def test_noisy_sensors_leave_the_true_signals_alone():
    kwargs = {**load_scenario("paper").kwargs, "duration": 0.5}
    zero = resolve_policy("zero")  # its actions ignore the observation
    clean = rollout(zero.build, kwargs, seed=3, record=("ee_pos",))
    noisy = rollout(zero.build, {**kwargs, "obs_noise": 0.05}, seed=3, record=("ee_pos",))
    np.testing.assert_allclose(noisy.ee_pos, clean.ee_pos, rtol=0, atol=1e-12)
    np.testing.assert_allclose(noisy.signals.position_error, clean.signals.position_error, rtol=0, atol=1e-12)
    assert np.abs(noisy.observed["ee_pos"] - noisy.ee_pos).max() > 0.01  # what the policy saw was noisy


def test_unknown_record_keys_are_named():
    with pytest.raises(ValueError, match=r"record: unknown observation key\(s\) \['nope'\]; allowed: .*ee_pos"):
        rollout(dsc_build, {"duration": 0.1}, seed=0, record=("nope",))
