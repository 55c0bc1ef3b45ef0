"""An argument given over a mixture's applies to every member, over the member's own
(ffarm.environments.mixture, Overrides): the issue's ``gym.make("FreeFloatingArmTrainMix-v0",
param_spread=0, joint_angle_noise=0)``, ``true_params="nominal"`` and ``payload={...}`` changed
nothing or only some members. Tested on every argument a member can set, and the shared ones."""

from __future__ import annotations

import gymnasium as gym
import pytest

import ffarm  # noqa: F401 - registers the ids
from ffarm.environments.config import SHARED_KEYS, EnvConfig
from ffarm.environments.mixture import MEMBER_KEYS, with_overrides
from ffarm.environments.registration import load_scenario

MIX = "FreeFloatingArmTrainMix-v0"
VALUES = {  # a valid value of every argument a member can set, unlike the shipped members' own
    "true_params": "nominal",
    "trajectory": {"kind": "circle", "center": [0.0, 1.5], "radius": 0.2, "omega": 0.5},
    "initial_config": (0.0, 0.0, 0.0, -1.9, 1.9),
    "disturbance": "paper",
    "payload": {"capture_time": 2.0, "mass": 0.5, "offset": 0.1, "radius": 0.05},
    "param_spread": 0.0,
    "joint_angle_noise": 0.0,
    "base_spin": 0.05,
    "obs_noise": 0.001,
    "encoder_resolution": 4096,
    "measurement_delay": 1,
    "substeps": 2,
    "current_limit": 5.0,
    "max_rate": 50.0,
    "max_current": 500.0,
}
SHARED = {"duration": 12.0, "dt": 0.02, "error_weight": 2.0, "voltage_weight": 0.02, "max_tracking_error": 2.0}


def test_the_table_covers_every_argument_a_member_can_set():
    assert sorted(VALUES) == sorted(MEMBER_KEYS)
    assert set(SHARED) <= set(SHARED_KEYS)


@pytest.mark.parametrize("key", sorted(VALUES))
def test_an_argument_given_to_gym_make_reaches_every_member(key):
    value = VALUES[key]
    expected = getattr(EnvConfig(**{key: value}), key)  # the value resolved, as a member holds it
    config = gym.make(MIX, **{key: value}).unwrapped.config
    assert len(config.members) == 6
    assert [getattr(member, key) for member in config.members] == [expected] * 6, key
    venv = gym.make_vec(MIX, num_envs=2, vectorization_mode="vector_entry_point", **{key: value})
    assert [getattr(member, key) for member in venv.config.members] == [expected] * 6, key


def test_the_issues_overrides_reach_the_members_that_set_their_own():
    own = load_scenario("train-mix").kwargs["mixture"]
    assert all(m["param_spread"] > 0 for m in own) and any("payload" in m for m in own)  # they all shadow it
    config = gym.make(MIX, param_spread=0, joint_angle_noise=0, true_params="nominal").unwrapped.config
    assert all(m.param_spread == 0 and m.joint_angle_noise == 0 for m in config.members)
    assert all(m.true_params == EnvConfig(true_params="nominal").true_params for m in config.members)
    payload = {"capture_time": 3.0, "mass": 1.0, "offset": 0.15, "radius": 0.05}
    config = gym.make(MIX, payload=payload).unwrapped.config
    assert {m.payload.capture_time for m in config.members} == {3.0}  # the payload member's too


@pytest.mark.parametrize("key", sorted(SHARED))
def test_a_shared_argument_reaches_every_member(key):
    config = gym.make(MIX, max_episode_steps=10_000, **{key: SHARED[key]}).unwrapped.config
    assert {getattr(member, key) for member in config.members} == {SHARED[key]}


def test_scenario_make_and_a_single_scenario_are_unchanged():
    config = load_scenario("train-mix").make(param_spread=0.01).unwrapped.config
    assert {m.param_spread for m in config.members} == {0.01}
    assert gym.make("FreeFloatingArmUncertain-v0", param_spread=0.1).unwrapped.config.param_spread == 0.1
    assert with_overrides({"param_spread": 0.1}) == {"param_spread": 0.1}
