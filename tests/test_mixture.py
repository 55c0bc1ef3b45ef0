"""A mixture of scenarios (``mixture``, ``[[mixture.member]]`` specs, ``envs/train-mix.toml``):
seeded draws that follow the weights in the documented order, a one-member mixture equal to its
member bit for bit, the vector env equal to single envs row for row, SB3 and the batched
residual on it, ``ffarm check-task``/``score``/``train`` on a mixture spec, and clear errors."""

from __future__ import annotations

import math
import warnings
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils import seeding
from gymnasium.utils.env_checker import check_env as gym_check_env
from gymnasium.vector import AutoresetMode
from lockstep import run_in_lockstep
from test_vector_env import assert_same

import ffarm  # noqa: F401  (registers the scenarios)
from ffarm import cli
from ffarm.environments.arm import FreeFloatingArmEnv
from ffarm.environments.batch import ArmBatch
from ffarm.environments.config import SHARED_KEYS, EnvConfig
from ffarm.environments.outputs import observation_dict
from ffarm.environments.registration import Scenario, load_scenario, scenario_names
from ffarm.environments.vector import FreeFloatingArmVectorEnv
from ffarm.environments.wrappers import FlatObservation
from ffarm.files import data_dir

TRAIN_MIX = ("paper", "paper-disturbed", "uncertain", "tumbling", "figure8", "payload")
# Four members covering every per-row path: parameter spread, base spin, sensors (noise,
# quantisation, delay), a payload (drawn from a spawned generator, grasped at 0.2 s).
SHORT_MIX = """description = "a short test mixture"
training = true
[env]
duration = 0.5
[[mixture.member]]
scenario = "uncertain"
weight = 2.0
[[mixture.member]]
scenario = "tumbling"
weight = 1.0
[[mixture.member]]
scenario = "paper-disturbed"
name = "sensors"
weight = 1.0
env = { obs_noise = 0.01, encoder_resolution = 1024, measurement_delay = 2 }
[[mixture.member]]
scenario = "payload"
weight = 1.0
env = { payload = { capture_time = 0.2, mass = [0.5, 1.5], offset = [0.1, 0.2], radius = [0.05, 0.1] } }
"""


@pytest.fixture(scope="module")
def short_mix(tmp_path_factory) -> Scenario:
    path = tmp_path_factory.mktemp("mix") / "short-mix.toml"
    path.write_text(SHORT_MIX)
    return load_scenario(path)


def write_spec(tmp_path: Path, text: str, name: str = "spec.toml") -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


def flat(obs: dict) -> np.ndarray:
    return np.concatenate([np.ravel(obs[key]) for key in sorted(obs)])


def without_member(info: dict) -> dict:
    return {k: v for k, v in info.items() if k not in ("member", "_member")}


# ---------------------------------------------------------------------------------------------
# Draws


def test_member_draws_are_seeded_and_in_the_documented_order(short_mix):
    """Same seed, same member and numbers; the member is the generator's first draw
    (``choice`` with the normalised weights), then the member draws as its own env does."""
    env = FreeFloatingArmEnv(**short_mix.kwargs)
    config = env.config
    weights = np.array([m.weight for m in config.mixture])
    first = env.reset(seed=30_000)
    env.reset(seed=30_001)
    again = env.reset(seed=30_000)
    assert first[1]["member"] == again[1]["member"] and np.array_equal(flat(first[0]), flat(again[0]))
    seen = set()
    for seed in range(30_000, 30_040):
        obs, info = env.reset(seed=seed)
        rng, _ = seeding.np_random(seed)
        k = int(rng.choice(len(weights), p=weights / weights.sum()))
        member = ArmBatch(config.members[k], 1)
        expected, _ = member.reset_rows(np.zeros(1, dtype=np.int64), [rng])
        assert info["member"] == k and env.scenario == config.mixture[k].name
        assert env.episode_config is config.members[k] and env.trajectory is config.members[k].trajectory
        assert np.array_equal(flat(obs), flat(observation_dict(expected[0], config.observation_keys)))
        assert env.plant_params == member.params[0] and env.payload == member.payloads[0]
        seen.add(k)
    assert seen == set(range(len(weights)))


def test_member_frequencies_follow_the_weights(short_mix):
    """Over 4000 rows (seeds 30000-33999), each member's count is within 4.5 binomial standard
    deviations of ``n p`` (a false alarm has probability below 1e-5 per member)."""
    n = 4000
    venv = FreeFloatingArmVectorEnv(n, **short_mix.kwargs)
    _, info = venv.reset(seed=30_000)
    assert info["_member"].all() and info["member"].dtype == np.int64
    weights = np.array([m.weight for m in venv.config.mixture])
    for k, (member, p) in enumerate(zip(venv.config.mixture, weights / weights.sum())):
        count = int(np.sum(info["member"] == k))
        assert abs(count - n * p) <= 4.5 * math.sqrt(n * p * (1 - p)), (member.name, count, n * p)


# ---------------------------------------------------------------------------------------------
# Equalities


ONE_MEMBER = {
    "realistic": {"duration": 0.6},
    "tumbling": {"duration": 0.6},
    "payload": {
        "duration": 0.6,
        "payload": {"capture_time": 0.3, "mass": [0.5, 1.5], "offset": [0.1, 0.2], "radius": [0.05, 0.1]},
    },
}


@pytest.mark.parametrize("name", sorted(ONE_MEMBER))
def test_one_member_mixture_is_its_member_bit_for_bit(name):
    """Single and vector env (with autoresets): observations, rewards, ends and infos identical."""
    kwargs = {**load_scenario(name).kwargs, **ONE_MEMBER[name]}
    mixed = {"mixture": [{"weight": 1.0, "name": name, **kwargs}]}
    rng = np.random.default_rng(4)
    actions = rng.uniform(-0.1, 0.1, size=(130, 3, 2))
    single, alone = FreeFloatingArmEnv(**mixed), FreeFloatingArmEnv(**kwargs)
    for seed in (10_000, None):  # a seeded episode, then one continuing the generator
        (o1, i1), (o2, i2) = single.reset(seed=seed), alone.reset(seed=seed)
        assert (
            i1.pop("member") == 0
            and single.unwrapped.scenario == name
            and np.array_equal(flat(o1), flat(o2))
            and str(i1) == str(i2)
        )
        for action in actions[:, 0]:
            r1, r2 = single.step(action), alone.step(action)
            assert r1[4].pop("member") == 0 and np.array_equal(flat(r1[0]), flat(r2[0]))
            assert r1[1:4] == r2[1:4] and str(r1[4]) == str(r2[4])
            if r1[2] or r1[3]:
                break
    vec, vec_alone = FreeFloatingArmVectorEnv(3, **mixed), FreeFloatingArmVectorEnv(3, **kwargs)
    (o1, i1), (o2, i2) = vec.reset(seed=10_000), vec_alone.reset(seed=10_000)
    assert np.array_equal(flat(o1), flat(o2)) and str(without_member(i1)) == str(i2)
    for action in actions:  # 130 steps of 60-step episodes: two autoresets per row
        r1, r2 = vec.step(action), vec_alone.step(action)
        assert np.array_equal(flat(r1[0]), flat(r2[0])) and all(np.array_equal(a, b) for a, b in zip(r1[1:4], r2[1:4]))
        assert str(without_member(r1[4])) == str(r2[4]) and list(r1[4]["member"]) == [0] * 3


@pytest.mark.parametrize("mode", [AutoresetMode.NEXT_STEP, AutoresetMode.SAME_STEP])
def test_vector_env_equals_single_envs_row_for_row(short_mix, mode):
    """The native vector env on a mixture, row i seeded s + i, against Gymnasium's SyncVectorEnv of
    single envs: observations, rewards, ends and infos (``scenario`` included), through many
    autoresets, each drawing a new member."""
    n = 5
    native = FreeFloatingArmVectorEnv(n, autoreset_mode=mode, **short_mix.kwargs)
    sync = gym.vector.SyncVectorEnv([short_mix.make for _ in range(n)], autoreset_mode=mode)
    assert_same(native.reset(seed=10_000), sync.reset(seed=10_000), "reset")
    rng = np.random.default_rng(1)
    members = set()
    for k in range(300):
        actions = (rng.uniform(-0.6, 0.6, size=(n, 2)) * rng.uniform(0, 1, size=(n, 1)) ** 3).astype(np.float32)
        a, b = native.step(actions), sync.step(actions)
        for what, x, y in zip(("obs", "reward", "terminated", "truncated", "info"), a, b):
            assert_same(x, y, f"{what} at step {k}")
        assert np.array_equal(flat(a[0]), flat(b[0])) and np.array_equal(a[1], b[1])  # bit for bit
        members |= set(a[4]["member"])
    assert members == set(range(len(native.config.mixture)))


def test_reset_from_a_state_and_refused_actions_on_a_mixture(short_mix):
    """``options["state"]`` starts whatever member is drawn there; a NaN action of any row is
    refused before any member steps (nothing changes)."""
    state = np.zeros(12)
    state[:5] = (0.1, -0.2, 0.3, -1.5, 1.8)
    env = FreeFloatingArmEnv(**short_mix.kwargs)
    env.reset(seed=10_000, options={"state": state})
    assert np.array_equal(env.state, state)
    venv = FreeFloatingArmVectorEnv(6, **short_mix.kwargs)
    venv.reset(seed=10_000, options={"state": state})
    assert np.array_equal(venv.sim.S, np.tile(state, (6, 1))) and len(set(venv.sim.member)) > 1
    venv.step(np.zeros((6, 2)))
    before = venv.sim.S.copy(), venv.sim.steps.copy()
    bad = np.zeros((6, 2))
    bad[5, 1] = np.nan
    with pytest.raises(ValueError, match="action must be finite"):
        venv.step(bad)
    assert np.array_equal(venv.sim.S, before[0]) and np.array_equal(venv.sim.steps, before[1])


# ---------------------------------------------------------------------------------------------
# The shipped training distribution


def test_train_mix_is_a_training_distribution_of_valid_members():
    spec = load_scenario("train-mix")
    assert spec.training and "train-mix" not in scenario_names() and set(TRAIN_MIX) <= set(scenario_names())
    assert spec.id in gym.registry and gym.registry[spec.id].max_episode_steps == 3000
    members = spec.members()
    assert [m.name for m in members] == list(TRAIN_MIX)
    for member in members:
        shipped = load_scenario(member.name).kwargs
        config = EnvConfig(**member.kwargs)  # a valid scenario of its own
        assert config.stochastic, member.name  # randomized everywhere: no episode is a test scenario's
        changed = ("param_spread", "joint_angle_noise", "payload")  # the randomization over the test scenario's
        assert {k: v for k, v in member.kwargs.items() if k not in changed} == {
            k: v for k, v in shipped.items() if k not in changed
        }
    weights = {m.name: m.weight for m in EnvConfig(**spec.kwargs).mixture}
    assert weights["uncertain"] > weights["payload"] > weights["paper"]
    assert not any(key in m for key in SHARED_KEYS for m in spec.kwargs["mixture"])  # stated once, at the top level


def test_gymnasium_checks_on_the_mixture_id():
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=".*infinity.*")  # unbounded measurements are intended (test_env.py)
        gym_check_env(gym.make("FreeFloatingArmTrainMix-v0").unwrapped, skip_render_check=True)
        gym_check_env(FlatObservation(gym.make("FreeFloatingArmTrainMix-v0").unwrapped), skip_render_check=True)
    venv = gym.make_vec("FreeFloatingArmTrainMix-v0", 4, vectorization_mode="vector_entry_point")
    assert isinstance(venv.unwrapped, FreeFloatingArmVectorEnv) and venv.unwrapped.max_steps == 3000
    obs, info = venv.reset(seed=10_000)
    names = {venv.unwrapped.config.mixture[k].name for k in info["member"]}
    assert venv.observation_space.contains(obs) and names <= set(TRAIN_MIX)


# ---------------------------------------------------------------------------------------------
# SB3, the batched residual, the commands


def test_residual_vec_env_on_a_mixture_equals_dummy_vec_env(short_mix):
    """The batched residual (DSC batched, action held 5 periods) reproduces SB3's DummyVecEnv of
    ``ActionRepeat(ResidualWrapper(env))`` over several episodes, each row drawing its members,
    up to the base's command in the terminal observation (documented in ffarm.learning.sb3)."""
    pytest.importorskip("stable_baselines3")
    from stable_baselines3.common.vec_env import DummyVecEnv

    from ffarm.environments.wrappers import FLAT_SIZE, ActionRepeat
    from ffarm.learning.residual import ResidualWrapper
    from ffarm.learning.sb3 import ResidualSB3VecEnv

    n, repeat, kwargs = 4, 5, {"scale": 20.0, "include_base_action": True, "include_time": True}
    batched = ResidualSB3VecEnv(
        FreeFloatingArmVectorEnv(n, autoreset_mode="same_step", **short_mix.kwargs), repeat=repeat, **kwargs
    )
    dummy = DummyVecEnv([lambda: ActionRepeat(ResidualWrapper(short_mix.make(), **kwargs), repeat)] * n)
    batched.seed(10_000)
    dummy.seed(10_000)
    np.testing.assert_array_equal(batched.reset(), dummy.reset())
    keep = np.r_[0:FLAT_SIZE, FLAT_SIZE + 2]  # all but the base's command
    assert run_in_lockstep(batched, dummy, 3 * 50 // repeat, keep=keep) == 3 * n


BAD_MIXTURES = [
    ([], "mixture must be a non-empty sequence"),
    ("paper", "mixture must be a non-empty sequence"),
    ([{"dt": 0.01}], r"mixture\[0\] weight must be a number, got None"),
    ([{"weight": 0.0}], r"mixture\[0\] weight must be in \(0.0, inf\]"),
    ([{"weight": -2}], r"mixture\[0\] weight must be in \(0.0, inf\]"),
    ([{"weight": math.inf}], r"mixture\[0\] weight must be a number, got inf"),
    ([{"weight": 1.0}, {"weight": 1.0, "dt": 0.02}], r"mixture\[1\] \(1\): dt = 0.02 differs from mixture\[0\]'s 0.01"),
    (
        [{"weight": 1.0}, {"weight": 1.0, "observation": "positions"}],
        r"mixture\[1\] \(1\): observation = 'positions' differs",
    ),
    ([{"weight": 1.0}, {"weight": 1.0, "max_voltage": 48.0}], r"mixture\[1\] \(1\): max_voltage = 48.0 differs"),
    ([{"weight": 1.0, "mixture": [{"weight": 1.0}]}], r"mixture\[0\] \(0\): a member cannot be a mixture.*nested"),
    ([{"weight": 1.0, "speed": 3}], r"mixture\[0\] \(0\): unknown keys \['speed'\]"),
    ([{"weight": 1.0, "name": "a", "param_spread": 0.9}], r"mixture\[0\] \(a\): param_spread must be in \[0.0, 0.5\]"),
    ([{"weight": 1.0, "name": "a"}, {"weight": 1.0, "name": "a"}], r"mixture\[1\]: name 'a' is mixture\[0\]'s too"),
    (["paper"], r"mixture\[0\] must be a mapping"),
]


@pytest.mark.parametrize("mixture, message", BAD_MIXTURES)
def test_bad_mixtures_give_clear_errors(mixture, message):
    with pytest.raises(ValueError, match=message):
        FreeFloatingArmEnv(mixture=mixture)


MEMBER = '[[mixture.member]]\nscenario = "{}"\nweight = 1.0\n'
BAD_SPECS = [
    (MEMBER.format("paper") + MEMBER.format("nope"), r"\[\[mixture.member\]\] 1: unknown scenario 'nope'"),
    (MEMBER.format("train-mix"), r"\[\[mixture.member\]\] 0: scenario 'train-mix' is a mixture itself; nested"),
    (
        MEMBER.format("paper") + MEMBER.format("no-velocity"),
        r"\[mixture\] mixture\[1\] \(no-velocity\): observation = 'positions' differs from mixture\[0\]'s 'full'",
    ),
    (MEMBER.format("paper") + MEMBER.format("realistic"), r"\(realistic\): max_voltage = 48.0 differs"),
    ('[[mixture.member]]\nscenario = "paper"\n', r"\[\[mixture.member\]\] 0: weight is missing"),
    (
        '[[mixture.member]]\nscenario = "paper"\nweight = 1.0\nspeed = 2\n',
        r"\[\[mixture.member\]\] 0: unknown keys \['speed'\]",
    ),
    ("[mixture]\n", r"\[mixture\] must hold at least one \[\[mixture.member\]\]"),
    ("[env]\nmixture = [{ weight = 1.0 }]\n", r"\[env\] mixture: write a mixture as \[\[mixture.member\]\] tables"),
    ('training = "yes"\n' + MEMBER.format("paper"), "training must be true or false"),
]


@pytest.mark.parametrize("text, message", BAD_SPECS)
def test_bad_mixture_specs_give_clear_errors(text, message, tmp_path):
    path = write_spec(tmp_path, text)
    with pytest.raises(ValueError, match=message) as err:
        load_scenario(path)
    assert str(path) in str(err.value)


def test_spec_precedence_and_overrides_reach_every_member(tmp_path):
    """A member's arguments: its scenario's [env] < the spec's [env] < its own env; the shared
    settings are stated once, so an override at make time reaches every member."""
    path = write_spec(
        tmp_path,
        "[env]\njoint_angle_noise = 0.05\nduration = 8.0\n"
        '[[mixture.member]]\nscenario = "uncertain"\nweight = 1.0\n'
        '[[mixture.member]]\nscenario = "./own.toml"\nweight = 1.0\nenv = { joint_angle_noise = 0.3 }\n',
    )
    (tmp_path / "own.toml").write_text((data_dir("envs") / "tumbling.toml").read_text())
    scenario = load_scenario(path)
    config = EnvConfig(**scenario.kwargs)
    assert [m.name for m in config.mixture] == ["uncertain", "own"]
    assert [c.joint_angle_noise for c in config.members] == [0.05, 0.3]
    assert [c.base_spin for c in config.members] == [0.0, 0.2] and config.members[0].param_spread == 0.2
    assert config.max_steps == 800 and all(c.duration == 8.0 for c in config.members)
    env = scenario.make(duration=2.0)
    assert env.unwrapped.max_steps == 200 and all(c.duration == 2.0 for c in env.unwrapped.config.members)


def test_a_mixtures_fingerprint_covers_its_members(tmp_path):
    """The scoring store's episode hash changes when a member's argument does."""
    from ffarm.policies import resolve_policy
    from ffarm.scoring.pipeline import plan

    text = MEMBER.format("paper") + MEMBER.format("uncertain")
    one = load_scenario(write_spec(tmp_path, text, "mix.toml"))
    (tmp_path / "other").mkdir()
    two = load_scenario(write_spec(tmp_path / "other", text + "env = { joint_angle_noise = 0.1 }\n", "mix.toml"))
    hashes = [plan([resolve_policy("zero")], [s], [20_000], tmp_path)[0][0].config_hash for s in (one, two)]
    assert hashes[0] != hashes[1]


def test_check_task_checks_every_member(short_mix, capsys):
    assert cli.main(["check-task", str(short_mix.path), "--seeds", "10000", "--policies", "dsc"]) == 0
    out = capsys.readouterr().out
    for member in ("uncertain", "tumbling", "sensors", "payload"):
        assert f"ok   {member}: dsc, seed 10000" in out


def test_score_runs_a_mixture(tmp_path):
    """``ffarm score --scenarios <mixture spec>``: each seed's member, the scores of the draws."""
    import json

    spec = str(data_dir("envs") / "train-mix.toml")
    assert (
        cli.main(
            [
                "score",
                "--out",
                str(tmp_path),
                "--no-progress",
                "--no-plots",
                "--workers",
                "1",
                "--duration",
                "4.5",
                "--policies",
                "zero",
                "--scenarios",
                spec,
                "--seeds",
                "20000-20003",
            ]
        )
        == 0
    )
    episodes = json.loads((tmp_path / "results.json").read_text())["episodes"]
    assert {(e["policy"], e["seed"]) for e in episodes} == {
        (p, s) for p in ("zero", "dsc") for s in range(20_000, 20_004)
    }
    assert all(e["scenario"] == "train-mix" and e["steps"] == 450 for e in episodes)


def test_train_on_the_mixture(tmp_path):
    """A tiny ``ffarm train --scenario envs/train-mix.toml`` on the batched residual (native vector env)."""
    pytest.importorskip("stable_baselines3")
    out = tmp_path / "run"
    # As test_training.py's tiny runs, but the table's 5-s training episodes (the payload member grasps at 4 s).
    sets = [
        "learning_starts=100",
        "batch_size=64",
        "buffer_size=5000",
        "eval_freq=100000",
        "n_eval_episodes=1",
        "checkpoint_freq=100",
        "policy_kwargs.net_arch=[32,32]",
        "actor_burn_in=0",
        "vec_env=native",
        "n_envs=2",
    ]
    argv = [
        "train",
        "--scenario",
        str(data_dir("envs") / "train-mix.toml"),
        "--timesteps",
        "200",
        "--out",
        str(out),
        "--no-progress",
        *(x for o in sets for x in ("--set", o)),
    ]
    assert cli.main(argv) == 0
    assert (out / "model.zip").is_file() and "train-mix" in (out / "metadata.json").read_text()


def test_rows_given_their_member_run_exactly_their_members_own_episodes():
    """options["member"]: no member is drawn, so each row is its member's own environment seeded alike,
    interleaved rows (each member's step on its rows) and rows sorted by member (one kernel call for all:
    ``MixtureBatch._ranges``) alike, a member with sensor noise and encoders among them, and past the horizon
    (the tables grow)."""
    names = ("uncertain", "payload", "tumbling")
    kwargs = {name: {**load_scenario(name).kwargs, "duration": 0.6} for name in names}
    kwargs["tumbling"] |= {"obs_noise": 0.01, "encoder_resolution": 4096}
    kwargs["payload"]["payload"] = {
        "capture_time": 0.2,
        "mass": [0.5, 1.5],
        "offset": [0.1, 0.2],
        "radius": [0.05, 0.1],
    }
    mixed = {"mixture": [{"weight": 1.0, "name": name, **kwargs[name]} for name in names]}
    seeds = [10_000, 10_001, 10_002, 10_003, 10_004, 10_005]
    actions = np.random.default_rng(5).uniform(-0.2, 0.2, size=(64, len(seeds), 2))  # 60 periods, then 4 more
    for members in ([0, 0, 1, 1, 2, 2], [2, 0, 1, 0, 2, 1]):
        vec = FreeFloatingArmVectorEnv(len(seeds), autoreset_mode="disabled", **mixed)
        obs, info = vec.reset(seed=seeds, options={"member": np.array(members)})
        assert list(info["member"]) == members
        assert (vec.sim._ranges is not None) == (members == sorted(members))
        alone = [FreeFloatingArmVectorEnv(1, autoreset_mode="disabled", **kwargs[names[m]]) for m in members]
        rows = [env.reset(seed=[seed])[0] for env, seed in zip(alone, seeds)]
        assert all(np.array_equal(obs[key][i], rows[i][key][0]) for i in range(len(seeds)) for key in obs)
        for action in actions:
            obs, rewards, terminated, truncated, _ = vec.step(action)
            for i, env in enumerate(alone):
                one, reward, *_ = env.step(action[i : i + 1])
                assert all(np.array_equal(obs[key][i], one[key][0]) for key in obs) and rewards[i] == reward[0]


@pytest.mark.parametrize(
    ("value", "message"),
    [
        (np.array([0, 1]), r"must be 3 integer member indices"),
        (np.array([0.0, 1.0, 0.0]), r"must be 3 integer member indices"),
        (np.array([0, 1, 2]), r"indices must be in \[0, 1\]"),
        (np.array([-1, 0, 0]), r"indices must be in \[0, 1\]"),
    ],
)
def test_a_bad_member_option_is_refused_clearly(short_mix, value, message):
    vec = FreeFloatingArmVectorEnv(3, **{**short_mix.kwargs, "mixture": short_mix.kwargs["mixture"][:2]})
    with pytest.raises(ValueError, match=message):
        vec.reset(seed=0, options={"member": value})
    plain = FreeFloatingArmVectorEnv(3, **load_scenario("uncertain").kwargs)
    with pytest.raises(
        ValueError, match=r"options\['member'\] picks each row's member of a mixture; this environment has no mixture"
    ):
        plain.reset(seed=0, options={"member": np.zeros(3, dtype=int)})
