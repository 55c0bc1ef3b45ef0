"""``FreeFloatingArm3DVectorEnv``: N rows against N single environments (Gymnasium's ``SyncVectorEnv``), bit for bit.

Each row runs the single environment's own code (a one-row batch), so the comparison is exact
(``np.array_equal``, dtypes and shapes too): observations, rewards, terminations, truncations and
every info key, across terminations and autoresets, in the NEXT_STEP and SAME_STEP modes.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.vector import AutoresetMode

pytest.importorskip("mujoco", reason="the spatial extra is not installed (pip install ffarm[spatial])")

import ffarm  # noqa: F401  (registers the ids)
from ffarm.environments.registration import SPATIAL_ID
from ffarm.environments.spatial_vector import FreeFloatingArm3DVectorEnv


def assert_equal(a, b, what: str) -> None:
    """The same structure, dtypes, shapes and values, recursing into dicts and object arrays."""
    if isinstance(a, dict):
        assert isinstance(b, dict) and a.keys() == b.keys(), (what, sorted(a), sorted(b))
        for key in a:
            assert_equal(a[key], b[key], f"{what}[{key!r}]")
    elif isinstance(a, tuple):
        assert isinstance(b, tuple) and len(a) == len(b), what
        for j, (x, y) in enumerate(zip(a, b)):
            assert_equal(x, y, f"{what}[{j}]")
    elif isinstance(a, np.ndarray) and a.dtype == object:
        assert isinstance(b, np.ndarray) and b.dtype == object and a.shape == b.shape, what
        for x, y in zip(a, b):
            assert (x is None) == (y is None), what
            if x is not None:
                assert_equal(x, y, what)
    else:
        a, b = np.asarray(a), np.asarray(b)
        assert a.shape == b.shape and a.dtype == b.dtype, (what, a.shape, b.shape, a.dtype, b.dtype)
        assert np.array_equal(a, b), (what, a, b)


def actions(rng: np.random.Generator, n: int, joints: int) -> np.ndarray:
    """Small random voltages, except rows 1 and 3 (of n) at full alternating voltage: they run away."""
    a = rng.uniform(-0.1, 0.1, (n, joints))
    a[1::2] = np.where(np.arange(joints) % 2, -1.5, 1.5)  # beyond the box: clipped, flagged
    return a


@pytest.mark.parametrize(("mode", "joints"), [(AutoresetMode.NEXT_STEP, 7), (AutoresetMode.SAME_STEP, 6)])
def test_rows_are_single_envs_bit_for_bit(mode: AutoresetMode, joints: int) -> None:
    n, kwargs = 4, {"n_joints": joints, "duration": 0.4, "joint_angle_noise": 0.1, "max_tracking_error": 0.6}
    ours = gym.make_vec(SPATIAL_ID, n, vectorization_mode="vector_entry_point", autoreset_mode=mode, **kwargs)
    sync = gym.make_vec(SPATIAL_ID, n, vectorization_mode="sync", vector_kwargs={"autoreset_mode": mode}, **kwargs)
    assert isinstance(ours.unwrapped, FreeFloatingArm3DVectorEnv)
    assert ours.single_observation_space == sync.single_observation_space and ours.action_space == sync.action_space
    assert_equal(ours.reset(seed=20_020), sync.reset(seed=20_020), "reset")
    rng = np.random.default_rng(11_200)
    terminations, truncations = np.zeros(n, dtype=int), np.zeros(n, dtype=int)
    for k in range(100):
        a = actions(rng, n, joints)
        out, expected = ours.step(a), sync.step(a)
        assert_equal(out, expected, f"step {k}")
        assert out[0] in ours.observation_space
        terminations += out[2]
        truncations += out[3]
    assert terminations[1] >= 2 and truncations[0] >= 2  # episodes ended both ways and were reset
    assert_equal(ours.reset(seed=[20_030, None, 20_031, None]), sync.reset(seed=[20_030, None, 20_031, None]), "reseed")
    ours.close()
    sync.close()


def test_disabled_autoreset_and_masked_resets() -> None:
    env = FreeFloatingArm3DVectorEnv(3, autoreset_mode="disabled", duration=0.1, n_joints=6)
    obs, info = env.reset(seed=20_040)
    for _ in range(10):
        obs, reward, terminated, truncated, info = env.step(np.zeros((3, 6)))
    assert truncated.all() and not terminated.any() and np.all(obs["time"] == 0.1)
    mask = np.array([False, True, False])
    obs, info = env.reset(options={"reset_mask": mask})
    assert list(obs["time"][:, 0]) == [0.1, 0.0, 0.1] and list(info["_time"]) == [False, True, False]
    with pytest.raises(ValueError, match=r"reset_mask'\] must be a boolean array of shape \(3,\)"):
        env.reset(options={"reset_mask": [True, False, True]})
    with pytest.raises(ValueError, match=r"reset takes no options but reset_mask, got \['state'\]"):
        env.reset(options={"state": np.zeros(31)})
    with pytest.raises(ValueError, match=r"actions must be real numbers of shape \(3, 6\)"):
        env.step(np.zeros((3, 7)))
    with pytest.raises(ValueError, match=r"actions must be finite"):
        env.step(np.full((3, 6), np.nan))
    with pytest.raises(ValueError, match=r"num_envs must be a positive integer"):
        FreeFloatingArm3DVectorEnv(0)
    with pytest.raises(ValueError, match=r"true_params must be one parameter set or 3, got 2"):
        FreeFloatingArm3DVectorEnv(3, true_params=["true", "nominal"])
    from ffarm.physics.spatial.params import spatial_preset

    with pytest.raises(ValueError, match=r"true_params\[1\] has 6 joints but n_joints is 7"):
        FreeFloatingArm3DVectorEnv(2, true_params=["true", spatial_preset("true", 6)])
    with pytest.raises(ValueError, match=r"does not render"):
        FreeFloatingArm3DVectorEnv(2, render_mode="rgb_array")


def test_rows_may_hold_their_own_parameters() -> None:
    """A row with the nominal parameters as its plant steps as a single env made with them."""
    env = FreeFloatingArm3DVectorEnv(2, true_params=["true", "nominal"], n_joints=7)
    single = gym.make(SPATIAL_ID, true_params="nominal").unwrapped
    obs, _ = env.reset(seed=20_050)
    single_obs, _ = single.reset(seed=20_051)
    a = np.full((2, 7), 0.3)
    for _ in range(20):
        obs, reward, *_ = env.step(a)
        single_obs, single_reward, *_ = single.step(a[1])
    assert all(np.array_equal(obs[key][1], single_obs[key]) for key in obs) and reward[1] == single_reward
    assert np.abs(obs["ee_pos"][0] - obs["ee_pos"][1]).max() > 1e-3  # the other row is the true plant


def test_many_rows_use_the_threaded_kernel_with_the_same_numbers() -> None:
    from ffarm.physics.dispatch import PARALLEL_MIN

    n = PARALLEL_MIN
    many, few = FreeFloatingArm3DVectorEnv(n, duration=0.2), FreeFloatingArm3DVectorEnv(4, duration=0.2)
    obs, _ = many.reset(seed=20_060)
    few_obs, _ = few.reset(seed=20_060)
    rng = np.random.default_rng(11_300)
    for _ in range(25):
        a = rng.uniform(-1.0, 1.0, (n, 7))
        obs, *_ = many.step(a)
        few_obs, *_ = few.step(a[:4])
    assert all(np.array_equal(obs[key][:4], few_obs[key]) for key in obs)


def test_make_vec_truncates_at_the_registered_horizon_or_sooner() -> None:
    def horizon(**kwargs) -> int:
        return gym.make_vec(SPATIAL_ID, 2, vectorization_mode="vector_entry_point", **kwargs).unwrapped.max_steps

    assert horizon() == 2000 and horizon(duration=1.0) == 100 and horizon(duration=1.0, max_episode_steps=50) == 50
    assert horizon(duration=30.0) == 2000 and horizon(duration=30.0, max_episode_steps=-1) == 3000
    with pytest.raises(ValueError, match=r"max_episode_steps must be in \[1, inf\], got 0"):
        horizon(max_episode_steps=0)


@pytest.mark.parametrize(
    "name", ["spatial-circle", "spatial-figure8", "spatial-uncertain", "spatial-tumbling", "spatial-payload"]
)
def test_rows_draw_each_scenario_s_episodes_as_single_envs(name: str) -> None:
    """Spread, base spin, rotating target and a payload grasped mid-episode (at 0.15 s of 0.3-s episodes, so
    also after each autoreset): each row is the single environment seeded alike, bit for bit."""
    from ffarm.environments.registration import load_scenario, spatial_scenario_names

    assert name in spatial_scenario_names()
    kwargs = {**load_scenario(name).kwargs, "duration": 0.3}
    if "payload" in kwargs:
        kwargs["payload"] = {**kwargs["payload"], "capture_time": 0.15}
    n = 3
    ours = FreeFloatingArm3DVectorEnv(n, **kwargs)
    sync = gym.vector.SyncVectorEnv([lambda: gym.make(SPATIAL_ID, **kwargs) for _ in range(n)])
    assert_equal(ours.reset(seed=20_100), sync.reset(seed=20_100), "reset")
    rng = np.random.default_rng(11_300)
    for k in range(80):  # two autoresets, the third episode past its grasp
        a = rng.uniform(-0.05, 0.05, (n, ours.n))
        assert_equal(ours.step(a), sync.step(a), f"step {k}")
    for i, env in enumerate(sync.envs):
        assert ours.plants[i].params == env.unwrapped.plant.params  # the drawn plant, with the payload if grasped
    if "payload" in kwargs:
        assert all(p is not None and p.mass > 0 for p in ours.payloads) and ours._grasped.all()
        assert ours.plants[0].params != ours._true_plants[0].params
    if kwargs.get("param_spread"):
        assert ours.plants[0].params != ours.plants[1].params  # rows drew their own plants
    ours.close()
    sync.close()


@pytest.mark.parametrize("name", ["spatial-uncertain", "spatial-payload"])
def test_a_spatial_scenarios_id_has_the_native_vector_env(name: str) -> None:
    """``gym.make_vec(<scenario id>, vectorization_mode="vector_entry_point")``: the native vector env of the
    scenario's arguments, its rows Gymnasium's ``SyncVectorEnv`` of the scenario's single envs."""
    from ffarm.environments.registration import load_scenario

    scenario = load_scenario(name)
    ours = gym.make_vec(scenario.id, 3, vectorization_mode="vector_entry_point")
    theirs = gym.make_vec(scenario.id, 3, vectorization_mode="sync")
    assert isinstance(ours.unwrapped, FreeFloatingArm3DVectorEnv) and ours.unwrapped.max_steps == 2000
    assert_equal(ours.reset(seed=7), theirs.reset(seed=7), "reset")
    actions = np.random.default_rng(0).uniform(-1.0, 1.0, (4, 3, 7)).astype(np.float32)
    for action in actions:
        assert_equal(ours.step(action), theirs.step(action), "step")
