"""RL from scratch at scale: training seeds of thousands of environments, the native scratch
VecEnv's action repeat, and reward normalization (``[scratch.ppo]``, ``baselines/ppo-scratch``)."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

pytest.importorskip("stable_baselines3")

from lockstep import run_in_lockstep

from ffarm.evaluation.seeds import split_of
from ffarm.learning.hyperparams import MAX_ENV_SEED, TrainConfig, TrainingError, make_plan, training_seed


def env_seeds(seed: int, n_envs: int) -> range:
    first = training_seed(seed, n_envs)
    return range(first, first + n_envs)


@pytest.mark.parametrize("n_envs", [1, 100, 101, 256, 1024, 3000, 10_000, 25_000])
def test_training_env_seeds_are_training_seeds_and_disjoint_between_seeds(n_envs):
    # Seeds 0-119 cross from the 10000-19999 range into the >= 30000 one (but for n_envs > 10000).
    sets = [env_seeds(seed, n_envs) for seed in range(120)]
    for seeds in sets:
        assert {split_of(s) for s in (seeds[0], seeds[-1])} == {"training"}
        assert not (seeds[0] < 20_000 <= seeds[-1])  # no block straddles the validation range
    flat = np.concatenate([np.asarray(s) for s in sets])
    assert len(np.unique(flat)) == len(flat)


def test_at_most_100_envs_keep_the_seeds_of_earlier_runs():
    for seed in (0, 1, 99, 100, 101, 5000):
        old = 10_000 + 100 * seed if seed < 100 else 30_000 + 100 * (seed - 100)
        assert all(training_seed(seed, n) == old for n in (1, 4, 32, 100))


def test_seeds_beyond_numpy_are_refused_with_a_clear_error():
    n = 1000
    block = 1000
    largest = (MAX_ENV_SEED + 1 - n - 30_000) // block + 10  # the last --seed whose block still fits
    assert training_seed(largest, n) + n - 1 <= MAX_ENV_SEED
    with pytest.raises(TrainingError, match=r"--seed \d+ with n_envs = 1000 would seed .* above 4294967295"):
        training_seed(largest + 1, n)
    with pytest.raises(TrainingError, match="n_envs must be a positive integer"):
        training_seed(0, 0)


def test_make_plan_takes_thousands_of_envs_and_records_their_seeds():
    plan = make_plan(TrainConfig(algo="ppo", base=None, seed=3, overrides=["n_envs=2048"]))
    assert plan.n_envs == 2048 and plan.sb3_seed == training_seed(3, 2048) == 10_000 + 3 * 2100
    with pytest.raises(TrainingError, match="would seed the training environments up to"):
        make_plan(TrainConfig(algo="ppo", base=None, seed=10**7, overrides=["n_envs=2048"]))
    with pytest.raises(TrainingError, match="normalize_reward must be true or false"):
        make_plan(TrainConfig(algo="ppo", base=None, overrides=["normalize_reward=1"]))


@pytest.mark.parametrize("repeat", [1, 3])
def test_native_scratch_action_repeat_equals_dummy_vec_env_of_action_repeat(repeat):
    """Until an episode ends within a held action, ``repeat`` periods per agent step are
    ``DummyVecEnv`` of ``ActionRepeat(FlatObservation(env), repeat)``: observations, summed rewards,
    dones and terminal observations; a truncation at an agent step's end too."""
    from stable_baselines3.common.vec_env import DummyVecEnv

    from ffarm.environments.vector import FreeFloatingArmVectorEnv
    from ffarm.environments.wrappers import ActionRepeat, FlatObservation
    from ffarm.learning.sb3 import FreeFloatingArmSB3VecEnv

    env_id, n, kwargs = "FreeFloatingArmUncertain-v0", 3, {"duration": 0.3}  # 30 periods: a multiple of repeat
    spec = gym.spec(env_id).kwargs
    native = FreeFloatingArmSB3VecEnv(
        FreeFloatingArmVectorEnv(n, autoreset_mode="same_step", **{**spec, **kwargs}),
        info_keys=("tracking_error",),
        repeat=repeat,
    )
    dummy = DummyVecEnv([lambda: ActionRepeat(FlatObservation(gym.make(env_id, **kwargs)), repeat) for _ in range(n)])
    native.seed(7)
    dummy.seed(7)
    np.testing.assert_allclose(native.reset(), dummy.reset(), atol=1e-6)

    def same_info(info: dict, info_d: dict) -> None:
        assert info["tracking_error"] == pytest.approx(info_d["tracking_error"], abs=1e-12)
        if "terminal_observation" in info_d:
            assert info["TimeLimit.truncated"] and info_d["TimeLimit.truncated"]

    assert (
        run_in_lockstep(native, dummy, 2 * 30 // repeat, action_bound=0.2, rtol=1e-5, check_info=same_info) == 2 * n
    )  # two whole episodes


def test_native_scratch_action_repeat_ends_a_terminated_episode_at_once():
    """A termination within a held action ends the agent step: done, its terminal observation and
    the termination charge, and the next episode starts; the other rows hold their action."""
    from ffarm.environments.vector import FreeFloatingArmVectorEnv
    from ffarm.learning.sb3 import FreeFloatingArmSB3VecEnv

    spec = gym.spec("FreeFloatingArmUncertain-v0").kwargs
    batch = FreeFloatingArmVectorEnv(2, autoreset_mode="same_step", **spec)
    native = FreeFloatingArmSB3VecEnv(batch, repeat=60)
    native.seed(1)
    native.reset()
    _, rewards, dones, infos = native.step(np.array([[1.0, -1.0], [0.0, 0.0]]))  # full voltage runs away
    assert dones.tolist() == [True, False]
    assert infos[0]["TimeLimit.truncated"] is False and "terminal_observation" in infos[0] and infos[1] == {}
    assert rewards[0] < -3.0 * (3000 - 60) < rewards[1]  # the rest of the 3000 periods charged at the 3-m bound
    with pytest.raises(ValueError, match="repeat"):
        FreeFloatingArmSB3VecEnv(FreeFloatingArmVectorEnv(1, autoreset_mode="same_step"), repeat=0)


def test_native_scratch_log_error_term_is_subtracted_from_the_env_reward():
    """The training-only term: the reward of the same episode less ``w log(1 + e / scale)`` per period."""
    from ffarm.environments.vector import FreeFloatingArmVectorEnv
    from ffarm.learning.sb3 import FreeFloatingArmSB3VecEnv

    spec = gym.spec("FreeFloatingArmUncertain-v0").kwargs

    def make(**kw):
        return FreeFloatingArmSB3VecEnv(
            FreeFloatingArmVectorEnv(2, autoreset_mode="same_step", **spec), info_keys=("tracking_error",), **kw
        )

    plain, shaped = make(), make(log_error_weight=0.5, log_error_scale=0.02)
    for venv in (plain, shaped):
        venv.seed(4)
        venv.reset()
    actions = np.array([[0.1, -0.2], [0.0, 0.3]])
    for _ in range(5):
        _, reward, _, infos = plain.step(actions)
        _, reward_shaped, _, _ = shaped.step(actions)
        error = np.array([info["tracking_error"] for info in infos])
        np.testing.assert_allclose(reward_shaped, reward - 0.5 * np.log1p(error / 0.02), rtol=1e-5)
    with pytest.raises(ValueError, match="log_error_scale > 0"):
        make(log_error_scale=0.0)
    with pytest.raises(TrainingError, match="log_error_weight needs a base controller or vec_env 'native'"):
        make_plan(TrainConfig(algo="ppo", base=None, overrides=["vec_env=dummy", "log_error_weight=0.1"]))


def test_ppo_scratch_trains_on_the_native_batch_with_action_repeat_and_reward_normalization(tmp_path):
    """A tiny run of the shipped [scratch.ppo] table's features writes a folder ffarm score loads, with
    the action repeat in its wrappers (normalization is training-only, so no statistics are needed)."""
    from ffarm.learning import training
    from ffarm.policies.sources import load_policy_file

    config = TrainConfig(
        algo="ppo",
        base=None,
        timesteps=256,
        out=str(tmp_path / "run"),
        progress=False,
        overrides=[
            "n_envs=128",
            "n_steps=2",
            "batch_size=128",
            "n_epochs=1",
            "eval_freq=100000",
            "n_eval_episodes=1",
            "checkpoint_freq=100000",
            "env.duration=0.5",
            "policy_kwargs.net_arch=[16,16]",
        ],
    )
    plan = make_plan(config)
    assert plan.vec_env == "native" and plan.action_repeat > 1 and plan.normalize_reward
    result = training.train(config, log=lambda message: None)
    assert result.timesteps == 256
    assert result.metadata["seeds"]["training_envs"] == list(range(10_000, 10_128))
    wrappers = dict(load_policy_file(tmp_path / "run" / "policy.toml").wrappers)
    assert wrappers["ffarm.environments.wrappers:ActionRepeat"] == {"repeat": plan.action_repeat}
    assert "elapsed" in result.metadata["final_evaluation"]


def test_bench_training_refuses_bad_env_counts(capsys):
    from ffarm import cli

    for value in ("0", "64,x", ""):
        assert cli.main(["bench", "--training", "--train-envs", value]) == 2
        assert "--train-envs takes positive integers" in capsys.readouterr().err
