"""The RL libraries of ``docs/clients.md`` on ffarm's environments, each snippet of that page run as
it stands (tiny budgets), then checked: torchrl's spec checks and collector, tianshou's PPO,
skrl's PPO on the single and the native vector env, SB3's PPO, a CleanRL-style PPO loop.

torchrl, tianshou and skrl come with the ``clients`` extra; without it their tests are skipped.
"""

from __future__ import annotations

import logging
import re
from pathlib import Path

import numpy as np
import pytest

from ffarm import TERMINATION_REASONS

DOC = Path(__file__).resolve().parents[1] / "docs" / "clients.md"


def snippet(section: str) -> str:
    """The python block of ``section`` (a ``## `` heading) of docs/clients.md."""
    body = DOC.read_text().split(f"\n## {section}\n")[1].split("\n## ")[0]
    blocks = re.findall(r"```python\n(.*?)```", body, flags=re.S)
    assert len(blocks) == 1, section
    return blocks[0]


def run(section: str) -> dict:
    """Run the snippet as a script (``__name__ == "__main__"``); its variables after it ran."""
    namespace = {"__name__": "__main__"}
    exec(compile(snippet(section), f"docs/clients.md ({section})", "exec"), namespace)
    return namespace


def needs(module: str):
    return pytest.importorskip(module, reason=f'{module} comes with the clients extra: pip install "ffarm[clients]"')


@pytest.mark.slow  # about 15 s: GymEnv(num_envs=4) starts four worker processes
def test_torchrl_specs_and_a_collector_rollout_that_keeps_the_last_observations():
    needs("torchrl")
    ns = run("torchrl")
    data, done = ns["data"], ns["done"].numpy()
    assert data.batch_size == (4, 10) and done.sum() == 8 and done[:, [4, 9]].all()
    # The native env (disabled autoreset) resets rows torchrl asks for with reset_mask; the last
    # observation of each episode is that of its 5th step, not overwritten by the reset's.
    np.testing.assert_allclose(data["next", "time"].numpy()[done], 0.05)
    np.testing.assert_allclose(data["time"].numpy()[:, [0, 5], 0], 0.0)
    assert "termination_code" not in data.keys()  # noqa: SIM118  (a TensorDict refuses `in`); torchrl reads no info unless asked


@pytest.mark.slow  # about 15 s: tianshou compiles its numba functions at first use
def test_tianshou_ppo_trains_on_the_flat_env_and_stores_numeric_infos():
    needs("tianshou")
    ns = run("tianshou")
    stats, collector = ns["stats"], ns["collector"]
    assert stats.train_step == 200 and stats.update_step == 2
    collector.reset_buffer()  # the on-policy trainer empties it after each update: collect once more
    collector.collect(n_step=200)
    buffer = collector.buffer
    codes = buffer.info["termination_code"]
    assert len(buffer) == 200 and codes.dtype.kind == "i" and set(codes) <= set(TERMINATION_REASONS)
    np.testing.assert_array_equal(buffer.terminated, codes != 0)  # a code where, and only where, it terminated
    assert np.all(np.isfinite(buffer.info["tracking_error"]))


def test_skrl_ppo_on_the_single_and_the_native_vector_env(tmp_path, monkeypatch):
    needs("skrl")
    monkeypatch.chdir(tmp_path)
    ns = run("skrl")
    logging.getLogger("skrl").disabled = True  # its trainers log again at exit, to pytest's closed capture
    assert not list(tmp_path.iterdir())  # no checkpoint or log written
    for agent, num_envs in ((ns["single"], 1), (ns["vector"], 8)):
        memory = agent.memory
        assert memory.num_envs == num_envs and memory.memory_size == 16
        observations = memory.get_tensor_by_name("observations")
        assert observations.shape == (16, num_envs, 25) and bool(observations.isfinite().all())
        # The policy was updated: its log-std moved from its zero start.
        assert float(agent.models["policy"].log_std.abs().max()) > 0


def test_sb3_ppo_on_the_adapter_and_the_flat_single_env():
    needs("stable_baselines3")
    ns = run("Stable-Baselines3")
    assert ns["model"].num_timesteps == 512 and ns["single"].num_timesteps == 128
    assert ns["model"].observation_space.shape == (25,)


def test_cleanrl_style_loop_on_the_native_vector_env():
    needs("torch")
    ns = run("A CleanRL-style loop")
    returns = ns["returns"]
    # 8 envs x 48 steps of 20-step episodes: 16 ended; each return is 20 steps of at most 0 and
    # at least the worst step's reward.
    assert len(returns) == 16 and all(-20 * 3.02 <= r < 0 for r in returns)
    assert np.isfinite(float(ns["policy_loss"])) and np.isfinite(float(ns["value_loss"]))


def test_torchrl_takes_a_mixtures_infos_on_the_native_vector_env():
    """On a mixture the info names the member by its index: torchrl's same-step info reader
    (which builds a spec of every info key) takes it; a string member broke its spec check."""
    needs("torchrl")
    import gymnasium as gym
    from torchrl.envs import GymWrapper
    from torchrl.envs.utils import check_env_specs

    venv = gym.make_vec(
        "FreeFloatingArmTrainMix-v0",
        num_envs=4,
        vectorization_mode="vector_entry_point",
        autoreset_mode="same_step",
        max_episode_steps=5,
    )
    env = GymWrapper(venv)
    check_env_specs(env)
    env.set_seed(10000)
    data = env.rollout(12, break_when_any_done=False)
    members = data["next", "member"].numpy()
    assert data.batch_size == (4, 12) and set(members.ravel()) <= set(range(len(venv.unwrapped.config.mixture)))
