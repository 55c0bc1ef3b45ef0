"""The benchmark protocol: failing never pays, in the reward or in the metrics."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import ffarm  # noqa: F401  (registers the environments)
from ffarm.control import make_baseline
from ffarm.evaluation.metrics import EpisodeSignals, episode_metrics


def episode_return(act, **env_kwargs) -> tuple[float, int, bool]:
    """Undiscounted return, steps and whether it terminated, of ``act(obs, policy_state)`` on the paper's scenario."""
    env = gym.make("FreeFloatingArm-v0", **env_kwargs)
    obs, _ = env.reset(seed=0)
    total, steps = 0.0, 0
    while True:
        obs, reward, terminated, truncated, _ = env.step(act(obs))
        total, steps = total + reward, steps + 1
        if terminated or truncated:
            return total, steps, terminated


def dsc_actor(**env_kwargs):
    policy = make_baseline("dsc", gym.make("FreeFloatingArm-v0", **env_kwargs).unwrapped.nominal_model)
    return lambda obs: policy.predict(obs)[0]


CRASH = lambda obs: np.array([1.0, -1.0], dtype=np.float32)  # noqa: E731  full voltage, opposite directions
ZERO = lambda obs: np.zeros(2, dtype=np.float32)  # noqa: E731


@pytest.mark.parametrize("duration", [5.0, 30.0])
def test_crashing_earns_less_than_the_dsc_and_than_doing_nothing(duration):
    crash, crash_steps, crashed = episode_return(CRASH, duration=duration)
    zero, _, zero_failed = episode_return(ZERO, duration=duration)
    dsc, _, dsc_failed = episode_return(dsc_actor(duration=duration), duration=duration)
    assert crashed and crash_steps < 100 and not zero_failed and not dsc_failed
    assert crash < zero < dsc


def test_termination_charges_the_worst_reward_for_every_step_left():
    env = gym.make("FreeFloatingArm-v0", duration=5.0, error_weight=2.0, voltage_weight=0.5, max_tracking_error=1.5)
    env.reset(seed=0)
    worst = -(2.0 * 1.5 + 2 * 0.5)  # the lowest reward one step can pay
    for k in range(1, 501):  # noqa: B007  (k is read after the loop)
        _, reward, terminated, _, info = env.step(CRASH(None))
        if terminated:
            break
        assert info["reward_termination"] == 0.0 and reward >= worst - 1e-12
    assert terminated
    assert info["reward_termination"] == pytest.approx(worst * (500 - k), rel=1e-12)
    assert reward == pytest.approx(info["reward_tracking"] + info["reward_voltage"] + info["reward_termination"])


def test_vector_env_charges_termination_to_its_own_horizon():
    venv = gym.make_vec(
        "FreeFloatingArm-v0", num_envs=2, vectorization_mode="vector_entry_point", max_episode_steps=200
    )
    venv.reset(seed=0)
    for k in range(1, 200):  # noqa: B007  (k is read after the loop)
        _, rewards, terminated, _, info = venv.step(np.array([[1.0, -1.0], [0.0, 0.0]]))
        if terminated[0]:
            break
    assert terminated[0] and not terminated[1]
    assert info["reward_termination"][0] == pytest.approx(-3.02 * (200 - k))
    assert info["reward_termination"][1] == 0.0


def signals(errors: np.ndarray, failed: bool, horizon: int) -> EpisodeSignals:
    n = len(errors) - 1
    return EpisodeSignals(
        dt=0.01,
        position_error=errors,
        velocity_error=np.full(n + 1, 0.1),
        voltage=np.full((n, 2), 10.0),
        saturated=np.zeros((n, 2), bool),
        rewards=np.zeros(n),
        failed=failed,
        horizon_steps=horizon,
        error_bound=3.0,
        voltage_bound=250.0,
    )


def test_a_failure_never_scores_better_than_a_survivor():
    """Even a survivor at 2.99 m throughout beats an episode that tracked perfectly and failed."""
    survivor = episode_metrics(signals(np.full(101, 2.99), False, 100))
    for last in (1, 11, 100):  # failed after 0.01 s, 0.1 s, at the last step
        failure = episode_metrics(signals(np.zeros(last + 1), True, 100))
        for key in ("p_pos", "p_pos_last5", "rms_error", "l2_error", "final_error", "energy", "max_voltage"):
            assert failure[key] >= survivor[key], key
        assert failure["p_pos"] == pytest.approx(3.0 * 1.0) and failure["energy"] == pytest.approx(2 * 250.0**2)
        assert failure["settling_time"] is None and failure["failure_time"] == pytest.approx(0.01 * last)
    assert survivor["failure_time"] is None and survivor["final_error"] == pytest.approx(2.99)


def test_without_bounds_a_failure_keeps_the_part_that_was_run():
    run = EpisodeSignals(
        dt=0.01,
        position_error=np.full(11, 0.5),
        velocity_error=np.zeros(11),
        voltage=np.zeros((10, 2)),
        saturated=np.zeros((10, 2), bool),
        rewards=np.zeros(10),
        failed=True,
    )
    assert episode_metrics(run)["p_pos"] == pytest.approx(0.05)
