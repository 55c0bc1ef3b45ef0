"""rl-baselines3-zoo trains ffarm's environments with ffarm's shipped zoo hyperparameters
(``--conf-file ffarm.learning.zoo.<algo>``, the tables of ``baselines/zoo/<algo>.yml``)."""

from __future__ import annotations

import subprocess
import sys
import tomllib
from pathlib import Path

import gymnasium as gym
import pytest

import ffarm  # noqa: F401  (registers the scenarios)
from ffarm.files import data_dir

ALGOS = ("ppo", "sac", "td3")
# A few hundred steps: smaller rollouts and warm-up than the file's (the command line's -params).
SHORT = {
    "ppo": ["n_envs:2", "n_steps:64", "batch_size:64", "n_epochs:1"],
    "sac": ["n_envs:2", "learning_starts:50", "batch_size:32"],
    "td3": ["n_envs:2", "learning_starts:50", "batch_size:32"],
}


@pytest.mark.parametrize("algo", ALGOS)
def test_the_zoo_file_has_every_scenario_and_ffarm_trains_values(algo: str) -> None:
    """Every registered scenario id has an entry (MultiInputPolicy for the Dict observation), and
    the SB3 values are those of ``ffarm train --base none`` (``[scratch.<algo>]``)."""
    pytest.importorskip("yaml", reason="PyYAML comes with rl_zoo3")
    from ffarm.learning.zoo import load

    table = load(algo)
    ids = {name for name, spec in gym.registry.items() if str(spec.entry_point).startswith("ffarm.")}
    assert "FreeFloatingArm-v0" in ids and ids <= set(table)
    scratch = tomllib.loads((data_dir("baselines") / "hyperparams.toml").read_text())["scratch"][algo]
    for name in ids:
        entry = table[name]
        assert entry["policy"] == "MultiInputPolicy"
        for key in set(entry) & set(scratch) - {"policy", "policy_kwargs"}:
            assert entry[key] == scratch[key], (name, key)
        kwargs = ", ".join(f"{k}={v}" for k, v in scratch["policy_kwargs"].items())
        assert entry["policy_kwargs"] == f"dict({kwargs})"


@pytest.mark.parametrize("algo", ALGOS)
def test_rl_zoo_train_runs_on_ffarm(algo: str, tmp_path: Path) -> None:
    """The zoo's own entry point, as the README shows it, for a few hundred steps: it trains,
    saves a model that loads, and the model acts on the environment's Dict observation."""
    pytest.importorskip("rl_zoo3", reason="rl_zoo3 is not installed (pip install rl_zoo3)")
    from stable_baselines3.common.base_class import BaseAlgorithm

    from ffarm.learning.zoo import zoo_file

    env_id = "FreeFloatingArm-v0"
    command = [
        sys.executable,
        "-m",
        "rl_zoo3.train",
        "--algo",
        algo,
        "--env",
        env_id,
        "--gym-packages",
        "ffarm",
        "--conf-file",
        f"ffarm.learning.zoo.{algo}",
        "-n",
        "256",
        "--seed",
        "0",
        "--eval-freq",
        "-1",
        "-f",
        str(tmp_path / "logs"),
        "--num-threads",
        "1",
        "-params",
        *SHORT[algo],
    ]
    done = subprocess.run(command, cwd=tmp_path, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr[-3000:]
    assert f"Loading hyperparameters from: ffarm.learning.zoo.{algo}" in done.stdout
    assert zoo_file(algo).is_file()
    (saved,) = (tmp_path / "logs" / algo).glob(f"{env_id}_*/{env_id}.zip")
    import stable_baselines3

    model = getattr(stable_baselines3, algo.upper()).load(saved, device="cpu")
    assert isinstance(model, BaseAlgorithm) and model.num_timesteps >= 256
    assert type(model.policy).__name__.startswith("MultiInput")  # MultiInputActorCriticPolicy for PPO
    env = gym.make(env_id)
    obs, _ = env.reset(seed=0)
    action, _ = model.predict(obs, deterministic=True)
    assert env.action_space.contains(action.astype(env.action_space.dtype))
    env.close()
