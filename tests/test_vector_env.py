"""The native vector environment against single environments and Gymnasium's SyncVectorEnv."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.vector import AutoresetMode
from lockstep import run_in_lockstep

import ffarm  # noqa: F401  (registers the scenarios)
from ffarm.environments.batch import PARALLEL_MIN
from ffarm.environments.vector import FreeFloatingArmVectorEnv

TOL = 1e-9


def make_vec(env_id: str, n: int, **kwargs) -> FreeFloatingArmVectorEnv:
    return gym.make_vec(env_id, num_envs=n, vectorization_mode="vector_entry_point", **kwargs)


def assert_same(a, b, what: str) -> None:
    """Equal structure, dtypes and values (to TOL), recursing into dicts and object arrays."""
    if isinstance(a, dict):
        assert isinstance(b, dict) and a.keys() == b.keys(), (what, sorted(a), sorted(b))
        for key in a:
            assert_same(a[key], b[key], f"{what}[{key!r}]")
    elif isinstance(a, tuple):
        assert isinstance(b, tuple) and len(a) == len(b), what
        for j, (x, y) in enumerate(zip(a, b)):
            assert_same(x, y, f"{what}[{j}]")
    elif isinstance(a, np.ndarray) and a.dtype == object:
        assert isinstance(b, np.ndarray) and b.dtype == object and a.shape == b.shape, what
        for x, y in zip(a, b):
            assert_same(x, y, what)
    elif isinstance(a, np.ndarray):
        b = np.asarray(b)
        assert a.shape == b.shape and a.dtype == b.dtype, (what, a.shape, b.shape, a.dtype, b.dtype)
        if a.dtype == np.bool_:
            np.testing.assert_array_equal(a, b, err_msg=what)
        else:
            np.testing.assert_allclose(a, b, rtol=0, atol=TOL, err_msg=what)
    elif isinstance(a, float) and not isinstance(b, bool):
        assert abs(a - b) <= TOL, (what, a, b)
    else:
        assert a == b, (what, a, b)


def row(batched: dict, i: int) -> dict:
    """Sub-environment ``i``'s part of a vector observation or info (keys whose mask is set)."""
    out = {}
    for key, value in batched.items():
        if key.startswith("_") or ("_" + key in batched and not batched["_" + key][i]):
            continue
        value = value[i]
        out[key] = value.item() if isinstance(value, np.generic) else value
    return out


def test_registered_for_every_scenario():
    for env_id in ("FreeFloatingArm-v0", "FreeFloatingArmUncertain-v0", "FreeFloatingArmTumbling-v1"):
        env = make_vec(env_id, 4)
        assert isinstance(env.unwrapped, FreeFloatingArmVectorEnv)
        assert env.metadata["autoreset_mode"] is AutoresetMode.NEXT_STEP
        assert env.observation_space["ee_pos"].shape == (4, 2) and env.action_space.shape == (4, 2)
        assert env.unwrapped.nominal_model == gym.make(env_id).unwrapped.nominal_model


@pytest.mark.parametrize(
    "env_id, kwargs",
    [
        ("FreeFloatingArm-v0", {}),
        ("FreeFloatingArmUncertain-v0", {}),
        ("FreeFloatingArmTumbling-v1", {}),
        ("FreeFloatingArmDisturbed-v1", {"obs_noise": 0.01}),
        ("FreeFloatingArmNoVelocity-v0", {"encoder_resolution": 1024, "measurement_delay": 2, "obs_noise": 0.01}),
    ],
)
def test_full_episode_equals_single_envs(env_id, kwargs):
    """3 sub-environments over a whole 3000-step episode and the autoreset after it, as single envs."""
    n, seed = 3, 11
    venv = make_vec(env_id, n, **kwargs)
    singles = [gym.make(env_id, **kwargs) for _ in range(n)]
    n_steps = singles[0].unwrapped.max_steps + 1
    actions = np.random.default_rng(0).uniform(-0.05, 0.05, size=(n_steps, n, 2)).astype(np.float32)
    # Each side's record: per env and step, the keys present (and non-numeric values) and the numbers.
    records = {side: [[] for _ in range(n)] for side in ("vector", "single")}

    def record(side: str, i: int, *parts) -> None:
        flat = {f"{j}.{key}": value for j, part in enumerate(parts) for key, value in part.items()}
        numbers = [np.ravel(v).astype(float) for v in flat.values() if not isinstance(v, (str, type(None)))]
        labels = tuple((key, v if isinstance(v, (str, type(None))) else None) for key, v in flat.items())
        records[side][i].append((labels, np.concatenate(numbers)))

    obs, info = venv.reset(seed=seed)
    for i, env in enumerate(singles):
        record("vector", i, row(obs, i), row(info, i))
        record("single", i, *env.reset(seed=seed + i))
    ended = [False] * n
    finished = np.zeros(n, dtype=bool)
    for k in range(n_steps):
        obs, rewards, terminated, truncated, info = venv.step(actions[k])
        finished |= terminated | truncated
        for i, env in enumerate(singles):
            flags = {"r": rewards[i], "te": terminated[i], "tr": truncated[i]}
            record("vector", i, row(obs, i), row(info, i), flags)
            if ended[i]:
                o, inf = env.reset()
                record("single", i, o, inf, {"r": 0.0, "te": False, "tr": False})
                ended[i] = False
            else:
                o, r, te, tr, inf = env.step(actions[k, i])
                record("single", i, o, inf, {"r": r, "te": te, "tr": tr})
                ended[i] = te or tr
    for i in range(n):
        vec, single = records["vector"][i], records["single"][i]
        assert [labels for labels, _ in vec] == [labels for labels, _ in single]
        np.testing.assert_allclose(
            np.concatenate([x for _, x in vec]), np.concatenate([x for _, x in single]), rtol=0, atol=TOL
        )
    assert finished.all()  # every sub-environment's episode ended (3000 steps, or earlier if terminated)


def _run_against_sync(mode: AutoresetMode, n: int, n_steps: int, **kwargs) -> int:
    """Step the native and a SyncVectorEnv of single envs side by side; returns the number of episode ends."""
    env_id = "FreeFloatingArmUncertain-v0"
    native = make_vec(env_id, n, autoreset_mode=mode, **kwargs)
    sync = gym.make_vec(env_id, n, vectorization_mode="sync", vector_kwargs={"autoreset_mode": mode}, **kwargs)
    assert_same(native.reset(seed=5), sync.reset(seed=5), "reset")
    rng = np.random.default_rng(1)
    ends = 0
    for k in range(n_steps):
        # some flail
        actions = (rng.uniform(-0.6, 0.6, size=(n, 2)) * rng.uniform(0, 1, size=(n, 1)) ** 3).astype(np.float32)
        a, b = native.step(actions), sync.step(actions)
        for name, x, y in zip(("obs", "reward", "terminated", "truncated", "info"), a, b):
            assert_same(x, y, f"{name} at step {k}")
        ends += int(np.sum(a[2] | a[3]))
    return ends


@pytest.mark.parametrize("mode", [AutoresetMode.NEXT_STEP, AutoresetMode.SAME_STEP])
def test_autoreset_matches_sync_vector_env(mode):
    """Terminations and truncations at different times: observations, infos and masks as SyncVectorEnv's."""
    assert _run_against_sync(mode, 5, 200, duration=0.5) > 10


def test_parallel_kernel_matches_sync_vector_env():
    """A batch large enough for the multithreaded kernel."""
    assert _run_against_sync(AutoresetMode.NEXT_STEP, PARALLEL_MIN + 3, 60, duration=0.3) > 0


def test_disabled_autoreset_and_reset_mask():
    venv = make_vec("FreeFloatingArm-v0", 3, autoreset_mode="disabled", duration=0.05)
    obs0, _ = venv.reset(seed=0)
    for _ in range(5):
        obs, _, _, truncated, _ = venv.step(np.zeros((3, 2)))
    assert truncated.all()
    mask = np.array([True, False, True])
    obs, info = venv.reset(options={"reset_mask": mask})
    np.testing.assert_array_equal(obs["time"][:, 0], [0.0, 0.05, 0.0])
    np.testing.assert_array_equal(info["_time"], mask)
    np.testing.assert_array_equal(obs["ee_pos"][0], obs0["ee_pos"][0])
    with pytest.raises(ValueError, match="reset_mask"):
        venv.reset(options={"reset_mask": np.zeros(3, dtype=bool)})


def test_reset_options_and_errors():
    venv = make_vec("FreeFloatingArm-v0", 2)
    state = np.zeros(12)
    state[3:5] = [-1.0, 1.0]
    obs, _ = venv.reset(seed=0, options={"state": state})
    np.testing.assert_array_equal(obs["joint_pos"], [[-1.0, 1.0], [-1.0, 1.0]])
    before = venv.unwrapped.sim.S.copy()
    with pytest.raises(ValueError, match="finite"):
        venv.step(np.array([[0.0, 0.0], [np.nan, 0.0]]))
    np.testing.assert_array_equal(venv.unwrapped.sim.S, before)
    with pytest.raises(ValueError, match="shape"):
        venv.step(np.zeros((3, 2)))
    with pytest.raises(ValueError, match="options"):
        venv.reset(options={"bogus": 1})
    with pytest.raises(ValueError, match="seeds"):
        venv.reset(seed=[1, 2, 3])
    with pytest.raises(ValueError, match="num_envs"):
        FreeFloatingArmVectorEnv(num_envs=0)
    with pytest.raises(ValueError, match="substeps"):
        make_vec("FreeFloatingArm-v0", 2, substeps=0)


def test_gymnasium_vector_wrappers():
    venv = gym.wrappers.vector.RecordEpisodeStatistics(make_vec("FreeFloatingArm-v0", 4, duration=0.1))
    venv.reset(seed=0)
    for _ in range(10):
        _, _, _, truncated, info = venv.step(venv.action_space.sample())
    assert truncated.all() and info["_episode"].all()
    np.testing.assert_array_equal(info["episode"]["l"], 10)


# ---------------------------------------------------------------------------------------------
# The SB3 adapter


def test_sb3_adapter_matches_dummy_vec_env():
    """Step for step as DummyVecEnv of FlatObservation single envs: obs, rewards, dones, terminal obs, truncation."""
    from stable_baselines3.common.vec_env import DummyVecEnv

    from ffarm.environments.wrappers import FlatObservation
    from ffarm.learning.sb3 import make_sb3_vec_env

    env_id, n, kwargs = "FreeFloatingArmUncertain-v0", 4, {"duration": 0.3, "max_tracking_error": 1.3}
    native = make_sb3_vec_env(env_id, n, info_keys=("tracking_error",), **kwargs)
    dummy = DummyVecEnv([lambda: FlatObservation(gym.make(env_id, **kwargs)) for _ in range(n)])
    native.seed(3)
    dummy.seed(3)
    np.testing.assert_allclose(native.reset(), dummy.reset(), atol=1e-6)
    rng = np.random.default_rng(2)
    truncations = terminations = 0
    for _k in range(120):
        actions = (rng.uniform(-0.6, 0.6, size=(n, 2)) * rng.uniform(0, 1, size=(n, 1)) ** 3).astype(np.float32)
        obs, rewards, dones, infos = native.step(actions)
        obs_d, rewards_d, dones_d, infos_d = dummy.step(actions)
        assert obs.dtype == np.float32 and rewards.dtype == np.float32
        np.testing.assert_array_equal(obs, obs_d)
        np.testing.assert_allclose(rewards, rewards_d, rtol=1e-6)
        np.testing.assert_array_equal(dones, dones_d)
        for info, info_d in zip(infos, infos_d):
            assert info["tracking_error"] == pytest.approx(info_d["tracking_error"], abs=1e-12)
            if "terminal_observation" in info_d:
                np.testing.assert_array_equal(info["terminal_observation"], info_d["terminal_observation"])
                assert info["TimeLimit.truncated"] == info_d["TimeLimit.truncated"]
                truncations += info["TimeLimit.truncated"]
                terminations += not info["TimeLimit.truncated"]
            else:
                assert "terminal_observation" not in info
    assert truncations > 0 and terminations > 0


@pytest.mark.parametrize("algo", ["PPO", "SAC"])
def test_sb3_algorithms_learn_on_the_adapter(algo):
    import stable_baselines3
    from stable_baselines3.common.vec_env import VecMonitor

    from ffarm.learning.sb3 import make_sb3_vec_env

    venv = VecMonitor(make_sb3_vec_env("FreeFloatingArm-v0", 8, duration=0.2))
    kwargs = {"n_steps": 32, "batch_size": 64} if algo == "PPO" else {"learning_starts": 64, "batch_size": 32}
    model = getattr(stable_baselines3, algo)("MlpPolicy", venv, seed=0, device="cpu", **kwargs)
    model.learn(total_timesteps=256)
    assert model.num_timesteps >= 256
    assert len(model.ep_info_buffer) > 0  # episodes ended (20 steps each) and VecMonitor saw them


def test_sb3_adapter_refuses_other_autoreset_modes():
    from ffarm.learning.sb3 import FreeFloatingArmSB3VecEnv

    with pytest.raises(ValueError, match="SAME_STEP"):
        FreeFloatingArmSB3VecEnv(make_vec("FreeFloatingArm-v0", 2).unwrapped)


RESIDUAL_KWARGS = {
    "voltage": {
        "scale": 20.0,
        "include_base_action": True,
        "include_time": True,
        "fade_out": (0.3, 0.6),
        "residual_penalty": 0.1,
        "log_error_weight": 0.2,
    },
    "velocity": {"target": "velocity", "scale": 0.5, "include_time": True, "residual_penalty": 0.1},
}


@pytest.mark.parametrize("target", ["voltage", "velocity"])
def test_residual_vec_env_equals_dummy_vec_env_of_residual_wrappers(target):
    """The batched residual VecEnv (base controller batched, action held 5 periods) reproduces
    SB3's DummyVecEnv of ``ActionRepeat(ResidualWrapper(env))`` exactly over two episodes, up to
    the base's command in the terminal observation (documented)."""
    from stable_baselines3.common.vec_env import DummyVecEnv

    from ffarm.environments.registration import load_scenario
    from ffarm.environments.wrappers import FLAT_SIZE, ActionRepeat
    from ffarm.learning.residual import ResidualWrapper
    from ffarm.learning.sb3 import ResidualSB3VecEnv

    scenario, n, repeat, duration = load_scenario("uncertain"), 3, 5, 0.5
    kwargs = RESIDUAL_KWARGS[target]
    batched = ResidualSB3VecEnv(
        FreeFloatingArmVectorEnv(n, autoreset_mode="same_step", **{**scenario.kwargs, "duration": duration}),
        repeat=repeat,
        **kwargs,
    )
    dummy = DummyVecEnv([lambda: ActionRepeat(ResidualWrapper(scenario.make(duration=duration), **kwargs), repeat)] * n)
    assert batched.observation_space == dummy.observation_space and batched.action_space == dummy.action_space
    batched.seed(7)
    dummy.seed(7)
    np.testing.assert_array_equal(batched.reset(), dummy.reset())

    def same_truncation(b: dict, d: dict) -> None:
        if "terminal_observation" in d:
            assert b["TimeLimit.truncated"] == d["TimeLimit.truncated"]

    keep = np.r_[0:FLAT_SIZE, FLAT_SIZE + 2] if target == "voltage" else slice(None)  # all but the base's command
    assert (
        run_in_lockstep(batched, dummy, 2 * round(duration / 0.01) // repeat, keep=keep, check_info=same_truncation)
        == 2 * n
    )


def test_residual_vec_env_refuses_bad_arguments():
    from ffarm.learning.sb3 import ResidualSB3VecEnv

    single = make_vec("FreeFloatingArm-v0", 2).unwrapped
    with pytest.raises(ValueError, match="SAME_STEP"):
        ResidualSB3VecEnv(single)
    venv = make_vec("FreeFloatingArm-v0", 2, autoreset_mode="same_step").unwrapped
    with pytest.raises(ValueError, match="base must be the name"):
        ResidualSB3VecEnv(venv, base=object())
    with pytest.raises(ValueError, match="repeat"):
        ResidualSB3VecEnv(venv, repeat=0)
    with pytest.raises(ValueError, match="fade_out"):
        ResidualSB3VecEnv(venv, fade_out=(2.0, 1.0))
    env = ResidualSB3VecEnv(venv)
    env.reset()
    with pytest.raises(ValueError, match="actions must be finite"):
        env.step(np.full((2, 2), np.nan))
