"""What the single and the vector environment return: arrays that stay the caller's, infos that
strict libraries can store (every key always, one dtype and shape, numbers only), the
termination codes' table, and the flat observation format."""

from __future__ import annotations

import copy
import inspect

import gymnasium as gym
import numpy as np
import pytest

import ffarm
from ffarm.environments.arm import FreeFloatingArmEnv
from ffarm.environments.vector import FreeFloatingArmVectorEnv
from ffarm.environments.wrappers import FLAT_SIZE, FlatObservation, flatten_observation

MODES = ("next_step", "same_step", "disabled")
ID = "FreeFloatingArm-v0"


def make_vec(mode: str, num_envs: int = 3, **kwargs) -> gym.vector.VectorEnv:
    return gym.make_vec(ID, num_envs=num_envs, vectorization_mode="vector_entry_point", autoreset_mode=mode, **kwargs)


def leaves(value, path=""):
    """(path, array or scalar) of every leaf of a nested output (dicts, tuples, object arrays of dicts)."""
    if isinstance(value, dict):
        for key, item in value.items():
            yield from leaves(item, f"{path}[{key!r}]")
    elif isinstance(value, (tuple, list)):
        for i, item in enumerate(value):
            yield from leaves(item, f"{path}[{i}]")
    elif isinstance(value, np.ndarray) and value.dtype == object:
        for i, item in enumerate(value):
            if item is not None:
                yield from leaves(item, f"{path}[{i}]")
    else:
        yield path, value


def assert_unchanged(kept: list, snapshots: list) -> int:
    """Every leaf of every kept output equals its snapshot taken when it was returned; the count of leaves."""
    count = 0
    for k, (output, snapshot) in enumerate(zip(kept, snapshots)):
        now, then = dict(leaves(output)), dict(leaves(snapshot))
        assert now.keys() == then.keys(), k
        for path, value in now.items():
            assert np.array_equal(value, then[path]), f"output {k}{path} was written after it was returned"
            count += 1
    return count


# ----------------------------------------------------------------------------------------------
# Returned arrays are never written again


@pytest.mark.parametrize("observation_format", ["dict", "flat"])
@pytest.mark.parametrize("mode", MODES)
def test_vector_env_never_writes_an_array_it_returned(mode, observation_format):
    venv = make_vec(mode, max_episode_steps=3, observation_format=observation_format)
    rng = np.random.default_rng(0)
    kept = [venv.reset(seed=0)]
    snapshots = [copy.deepcopy(kept[0])]
    for k in range(12):
        out = venv.step(rng.uniform(-1, 1, size=(3, 2)))
        kept.append(out)
        snapshots.append(copy.deepcopy(out))
        done = out[2] | out[3]
        if mode == "disabled" and done.any():  # masked resets of the finished rows, then one of all
            mask = done if k < 8 else np.ones(3, dtype=bool)
            kept.append(venv.reset(options={"reset_mask": mask}))
            snapshots.append(copy.deepcopy(kept[-1]))
    assert sum(bool(np.any(out[2] | out[3])) for out in kept if len(out) == 5) >= 3  # episodes ended and reset
    if mode == "same_step":
        assert any("final_obs" in out[4] for out in kept if len(out) == 5)
    # Every key of the observation, reward, flags and info of each output, checked leaf by leaf.
    assert assert_unchanged(kept, snapshots) > 13 * 20


def test_the_issues_reproduction_keeps_the_last_observation():
    venv = make_vec("disabled", num_envs=2, max_episode_steps=3)
    venv.reset(seed=0)
    for _ in range(3):
        obs, *_ = venv.step(np.zeros((2, 2)))
    new, _ = venv.reset(options={"reset_mask": np.array([True, False])})
    np.testing.assert_allclose(obs["time"][:, 0], [0.03, 0.03])
    np.testing.assert_allclose(new["time"][:, 0], [0.0, 0.03])


@pytest.mark.parametrize("observation_format", ["dict", "flat"])
def test_single_env_never_writes_an_array_it_returned(observation_format):
    env = gym.make(ID, max_episode_steps=3, observation_format=observation_format)
    kept = [env.reset(seed=0)]
    snapshots = [copy.deepcopy(kept[0])]
    for action in ([0.5, -0.5], [-0.5, 0.5], [1.0, 1.0]):
        for _ in range(3):
            kept.append(env.step(np.array(action)))
            snapshots.append(copy.deepcopy(kept[-1]))
        kept.append(env.reset())
        snapshots.append(copy.deepcopy(kept[-1]))
    assert assert_unchanged(kept, snapshots) > 13 * 10


# ----------------------------------------------------------------------------------------------
# Infos strict libraries can store


def numeric(value) -> bool:
    if isinstance(value, (bool, int, float)):
        return True
    return isinstance(value, np.ndarray) and (np.issubdtype(value.dtype, np.number) or value.dtype == np.bool_)


def signature(info: dict) -> dict:
    """Per key: its type, dtype and shape."""
    return {key: (type(v), getattr(v, "dtype", None), np.shape(v)) for key, v in info.items()}


def test_single_env_info_has_every_key_always_numeric_and_alike():
    env = gym.make(ID, max_tracking_error=1.21)  # the action below terminates on the tracking error bound
    _, info = env.reset(seed=0)
    first = signature(info)
    assert all(numeric(v) for v in info.values()) and "termination_code" in info
    codes = {info["termination_code"]}
    for _ in range(500):
        *_, terminated, truncated, info = env.step(np.array([1.0, -1.0]))
        assert signature(info) == first
        codes.add(info["termination_code"])
        if terminated or truncated:
            break
    assert terminated and codes == {0, 3}
    assert env.unwrapped.termination_reason == ffarm.TERMINATION_REASONS[3] == "tracking error bound"
    assert signature(env.reset()[1]) == first and env.unwrapped.termination_reason is None


@pytest.mark.parametrize("env_id", [ID, "FreeFloatingArmTrainMix-v0"])  # a mixture adds its member's index
@pytest.mark.parametrize("mode", MODES)
def test_vector_env_info_has_every_key_always_numeric_and_alike(mode, env_id):
    venv = gym.make_vec(
        env_id, num_envs=4, vectorization_mode="vector_entry_point", autoreset_mode=mode, max_episode_steps=4
    )
    _, info = venv.reset(seed=0)
    first = signature(info)
    gymnasium_keys = {"final_obs", "_final_obs", "final_info", "_final_info"}  # SAME_STEP's, when a row finished
    for k in range(10):
        *_, terminated, truncated, info = venv.step(np.zeros((4, 2)))
        assert signature({key: v for key, v in info.items() if key not in gymnasium_keys}) == first, k
        assert all(info[key].all() for key in info if key.startswith("_") and key not in gymnasium_keys)
        assert all(numeric(v) for key, v in info.items() if key not in gymnasium_keys)
        if mode == "disabled" and (terminated | truncated).any():
            _, info = venv.reset(options={"reset_mask": terminated | truncated})
            assert signature(info) == first and np.array_equal(info["_time"], terminated | truncated)
    assert info["termination_code"].dtype == np.int64 and ("member" in info) == (env_id != ID)


def test_same_step_final_info_keeps_the_termination_code():
    venv = make_vec("same_step", num_envs=2, max_tracking_error=1.21)
    venv.reset(seed=0)
    for _ in range(500):
        _, _, terminated, _, info = venv.step(np.tile([1.0, -1.0], (2, 1)))
        if terminated.any():
            break
    assert terminated.all() and list(info["final_info"]["termination_code"]) == [3, 3]
    assert list(info["termination_code"]) == [0, 0]  # the rows' infos are their resets'


def test_termination_codes_table_is_the_docstrings():
    doc = inspect.getdoc(FreeFloatingArmEnv).split("## Info")[1].split("\n## ")[0]
    rows = [[c.strip() for c in line.strip("|").split("|")] for line in doc.splitlines() if line.startswith("|")][2:]
    table = {int(code): None if reason.startswith("None") else reason for code, reason in rows}
    assert table == ffarm.TERMINATION_REASONS


# ----------------------------------------------------------------------------------------------
# observation_format="flat"


@pytest.mark.parametrize("observation", ["full", "positions"])
def test_flat_format_equals_flat_observation_single_and_vector(observation):
    kwargs = {"observation": observation, "obs_noise": 0.01, "max_episode_steps": 5}
    flat, wrapped = gym.make(ID, observation_format="flat", **kwargs), FlatObservation(gym.make(ID, **kwargs))
    assert flat.observation_space == wrapped.observation_space
    assert flat.observation_space.shape == ((FLAT_SIZE,) if observation == "full" else (14,))
    a, b = flat.reset(seed=3)[0], wrapped.reset(seed=3)[0]
    assert a.dtype == np.float32 and np.array_equal(a, b)
    for _ in range(7):
        a, b = flat.step(np.array([0.3, -0.2]))[0], wrapped.step(np.array([0.3, -0.2]))[0]
        assert np.array_equal(a, b)
    venv, dvenv = make_vec("same_step", observation_format="flat", **kwargs), make_vec("same_step", **kwargs)
    assert venv.single_observation_space == flat.observation_space
    np.testing.assert_array_equal(venv.reset(seed=3)[0], flatten_observation(dvenv.reset(seed=3)[0]))
    for _ in range(5):  # the fifth step ends every episode: SAME_STEP's final observations
        (o, *_, info), (d, *_, dinfo) = venv.step(np.zeros((3, 2))), dvenv.step(np.zeros((3, 2)))
        assert venv.observation_space.contains(o) and np.array_equal(o, flatten_observation(d))
    assert np.array_equal(
        np.stack(info["final_obs"]),
        flatten_observation({key: np.stack([row[key] for row in dinfo["final_obs"]]) for key in dinfo["final_obs"][0]}),
    )


def test_gymnasium_vector_wrappers_work_on_the_flat_vector_env():
    normalized = gym.wrappers.vector.NormalizeObservation(make_vec("next_step", observation_format="flat"))
    venv = gym.wrappers.vector.DtypeObservation(normalized, np.float64)
    obs, _ = venv.reset(seed=0)
    assert obs.shape == (3, FLAT_SIZE) and obs.dtype == np.float64
    for _ in range(20):
        obs, *_ = venv.step(np.full((3, 2), 0.5))
    assert np.all(np.isfinite(obs)) and normalized.obs_rms.count > 20 * 3
    assert np.all(np.abs(obs[:, :2]) < 5)  # the tracking error, normalized by its running statistics
    for mode in ("same_step", "disabled"):  # as docs/clients.md says: Gymnasium's wrapper takes next_step only
        with pytest.raises(ValueError, match="NEXT_STEP"):
            gym.wrappers.vector.NormalizeObservation(make_vec(mode, observation_format="flat"))


def test_flat_single_env_passes_gymnasiums_checker():
    from gymnasium.utils.env_checker import check_env

    check_env(FreeFloatingArmEnv(observation_format="flat"), skip_render_check=True)


@pytest.mark.parametrize("bad", ["Flat", "box", None, 1])
def test_bad_observation_format_is_refused_naming_the_argument(bad):
    with pytest.raises(ValueError, match=r"observation_format must be one of \['dict', 'flat'\]"):
        FreeFloatingArmEnv(observation_format=bad)
    with pytest.raises(ValueError, match="observation_format"):
        FreeFloatingArmVectorEnv(2, observation_format=bad)
