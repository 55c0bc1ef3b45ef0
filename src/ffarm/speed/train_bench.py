"""``ffarm bench --training``: training throughput of PPO, updates included, in one run.

::

    ffarm bench --training                    # this section only (a few minutes)
    ffarm bench --training --train-envs 64,256,1024

What is measured, each in environment steps (control periods) per second of wall time over
whole PPO iterations (a rollout, then ``train()``: SB3's ``learn`` loop), the first row after
one iteration of warm-up (torch's first calls, the kernels' cache):

* ``ppo-scratch``'s configuration: the ``[scratch.ppo]`` table of ``baselines/hyperparams.toml``
  built as ``ffarm train --algo ppo --base none`` builds it (native vector env, its action
  repeat and reward normalization, its PPO settings), at each ``--train-envs`` ``N``; an agent
  step is ``action_repeat`` environment steps;
* SB3's ``PPO("MlpPolicy", DummyVecEnv(N x Pendulum-v1))`` with SB3's default settings
  (``n_steps = 2048``, ``batch_size = 64``, 10 epochs) at the ``N`` of :data:`PENDULUM_ENVS`
  (a rollout of 2048 N steps and 320 N gradient steps: above 64 environments one iteration
  takes minutes, which is why the defaults are not meant for them).

Each row also says where the time goes: the rollouts (environment steps and the policy's
forward passes) against ``train()`` (the gradient steps), measured by timing ``model.train``.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any

PENDULUM_ENVS = (1, 8, 64)
TRAIN_ENVS = (64, 256, 1024)


@dataclass
class TrainRow:
    """One training throughput: env steps over whole iterations, and the share of ``train()``."""

    name: str
    n_envs: int
    env_steps_per_s: float
    agent_steps_per_s: float
    train_fraction: float  # of the wall time, in model.train()
    note: str = ""


def _timed_iterations(model: Any, iterations: int, repeat: int, name: str, note: str, warmup: bool) -> TrainRow:
    """Run ``iterations`` PPO iterations of ``model`` (after one more if ``warmup``); time ``train()`` apart."""
    spent = [0.0]
    train = model.train

    def timed_train() -> None:  # SB3's learn calls self.train() after each rollout
        start = time.perf_counter()
        train()
        spent[0] += time.perf_counter() - start

    model.train = timed_train
    per_iteration = model.n_steps * model.n_envs
    if warmup:
        model.learn(per_iteration)
        spent[0] = 0.0
    start = time.perf_counter()
    model.learn(per_iteration * iterations, reset_num_timesteps=False)
    wall = time.perf_counter() - start
    steps = per_iteration * iterations
    return TrainRow(name, model.n_envs, steps * repeat / wall, steps / wall, spent[0] / wall, note)


def ppo_scratch_row(n_envs: int, iterations: int = 3, warmup: bool = False) -> TrainRow:
    """``[scratch.ppo]`` as ``ffarm train`` builds it, with ``n_envs`` environments."""
    from ffarm.learning.algorithms import build_model
    from ffarm.learning.envs import training_vec
    from ffarm.learning.hyperparams import TrainConfig, make_plan

    plan = make_plan(TrainConfig(algo="ppo", base=None, overrides=[f"n_envs={n_envs}"], progress=False))
    model = build_model(plan, training_vec(plan))
    kwargs = plan.algo_kwargs
    note = (
        f"action_repeat {plan.action_repeat}, n_steps {kwargs['n_steps']}, batch {kwargs['batch_size']}, "
        f"{kwargs['n_epochs']} epochs, net {kwargs['policy_kwargs']['net_arch']}"
    )
    try:
        return _timed_iterations(
            model, iterations, plan.action_repeat, f"ppo-scratch, native VecEnv, N={n_envs}", note, warmup
        )
    finally:
        model.env.close()


def pendulum_row(n_envs: int, iterations: int = 1) -> TrainRow:
    """SB3's default PPO on a ``DummyVecEnv`` of ``n_envs`` ``Pendulum-v1`` environments."""
    import gymnasium as gym
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import DummyVecEnv

    model = PPO("MlpPolicy", DummyVecEnv([lambda: gym.make("Pendulum-v1")] * n_envs), seed=0, device="cpu")
    try:
        return _timed_iterations(
            model,
            iterations,
            1,
            f"SB3 default PPO, DummyVecEnv of Pendulum-v1, N={n_envs}",
            "n_steps 2048, batch 64, 10 epochs, net [64, 64]",
            warmup=False,
        )
    finally:
        assert model.env is not None  # built with one
        model.env.close()


def training_report(train_envs: tuple[int, ...] = TRAIN_ENVS, threads: int = 1) -> str:
    """Measure every row (``threads`` torch threads, as ``ffarm train --threads``) and return the Markdown section."""
    import torch

    torch.set_num_threads(threads)
    rows = [ppo_scratch_row(n, warmup=k == 0) for k, n in enumerate(train_envs)] + [
        pendulum_row(n) for n in PENDULUM_ENVS
    ]
    lines = [
        f"Training throughput (PPO, updates included; {threads} torch thread(s); whole iterations):",
        "",
        "| Run | Env-steps/s | Agent steps/s | Time in train() | Settings |",
        "|---|---:|---:|---:|---|",
    ]
    lines += [
        f"| {r.name} | {r.env_steps_per_s:,.0f} | {r.agent_steps_per_s:,.0f} | {100 * r.train_fraction:.0f}% | "
        f"{r.note} |"
        for r in rows
    ]
    pendulum = {r.n_envs: r for r in rows[len(train_envs) :]}
    lines += ["", "| ffarm | Peer (same run) | Env-steps/s ratio |", "|---|---|---:|"]
    for row in rows[: len(train_envs)]:
        peer = pendulum.get(row.n_envs) or pendulum[max(pendulum)]
        lines.append(f"| {row.name} | {peer.name} | {row.env_steps_per_s / peer.env_steps_per_s:.1f}x |")
    return "\n".join(lines) + "\n"
