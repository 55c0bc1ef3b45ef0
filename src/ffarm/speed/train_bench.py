"""``ffarm bench --training``: training throughput of PPO, updates included, in one run.

::

    ffarm bench --training                    # this section only (a few minutes)
    ffarm bench --training --train-envs 64,256,1024
    ffarm bench --training --train-envs 256 --train-set n_epochs=5   # another recipe (ffarm train --set)

What is measured, each in environment steps (control periods) and agent steps (policy
decisions) per second of wall time over whole PPO iterations (a rollout, then ``train()``:
SB3's ``learn`` loop), the first row after one iteration of warm-up (torch's first calls, the
kernels' cache), each row over at least :data:`MIN_AGENT_STEPS` agent steps:

* ``ppo-scratch``'s configuration: the ``[scratch.ppo]`` table of ``baselines/hyperparams.toml``
  built as ``ffarm train --algo ppo --base none`` builds it (native vector env, its action
  repeat and reward normalization, its PPO settings), at each ``--train-envs`` ``N``, with
  ``--train-set`` overrides if given; an agent step is ``action_repeat`` environment steps;
* SB3's ``PPO("MlpPolicy", DummyVecEnv(N x Pendulum-v1))`` with SB3's default settings
  (``n_steps = 2048``, ``batch_size = 64``, 10 epochs) at the ``N`` of :data:`PENDULUM_ENVS`
  (a rollout of 2048 N steps and 320 N gradient steps: above 64 environments one iteration
  takes minutes, which is why the defaults are not meant for them).

The ratio table divides each ppo-scratch row's agent steps/s by those of the Pendulum row
with :data:`PEER_ENVS` environments, measured in the same run, so that the machine's load
(2 cores shared with other work) cancels out as far as it can. Each row also says where the
time goes (:data:`CAUSES`), timed by wrapping the calls SB3's ``learn`` makes.

The arithmetic table says how near each ppo-scratch row runs to what the machine's arithmetic
allows: the floating-point operations of its dense layers per agent step (:func:`flops_per_agent_step`)
times its agent steps/s, against the rate of one float32 matrix product of :data:`MATMUL_SHAPE`
measured in the same run with the same torch threads (:func:`matmul_rate`): the products of
those layers at that rate, with nothing else, would allow ``ceiling`` agent steps/s.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

PENDULUM_ENVS = (1, 8)  # at 64, one iteration of the defaults is 20 480 gradient steps: many minutes
PEER_ENVS = 8  # the Pendulum row every ppo-scratch row is compared with (issue 25)
TRAIN_ENVS = (64, 256, 1024)
MIN_AGENT_STEPS = 2**17  # per ppo-scratch row: enough whole iterations for some seconds of wall time
MATMUL_SHAPE = (2048, 256, 256)  # rows x inner x columns: one minibatch of ppo-scratch through a [256, 256] layer

# Where an iteration's wall time goes, in the order of the table: name -> what is timed.
CAUSES = {
    "env": "the VecEnv's step_wait (kernel, action repeat, reward normalization)",
    "policy": "the policy's forward pass in the rollout (policy.forward)",
    "rollout rest": "the rest of the rollout (tensors, SB3's buffer, GAE)",
    "train forward": "train()'s forward passes (policy.evaluate_actions)",
    "optimizer": "train()'s Adam steps (optimizer.step)",
    "train rest": "the rest of train(): losses, backward, gradient clipping, minibatch indexing",
}


@dataclass
class TrainRow:
    """One training throughput: env and agent steps per second over whole iterations, and where the time went."""

    name: str
    n_envs: int
    env_steps_per_s: float
    agent_steps_per_s: float
    shares: dict[str, float] = field(default_factory=dict)  # cause (CAUSES) -> fraction of the wall time
    note: str = ""
    flops_per_agent_step: float = 0.0  # of the dense layers (flops_per_agent_step); 0: not counted

    @property
    def train_fraction(self) -> float:
        """The fraction of the wall time in ``model.train()``."""
        return sum(self.shares.get(k, 0.0) for k in ("train forward", "optimizer", "train rest"))


def flops_per_agent_step(model: Any) -> float:
    """Floating-point operations of ``model``'s dense layers (every ``nn.Linear`` of its policy: actor,
    critic and heads) per agent step of PPO: one forward pass in the rollout, and per epoch a forward and
    a backward pass, the backward counted as two forwards (the products for the weights' and the inputs'
    gradients). A forward pass of a layer of ``n`` inputs and ``m`` outputs is ``2 n m`` per sample."""
    from torch import nn

    forward = sum(2 * m.in_features * m.out_features for m in model.policy.modules() if isinstance(m, nn.Linear))
    return float(forward * (1 + 3 * model.n_epochs))


def matmul_rate(shape: tuple[int, int, int] = MATMUL_SHAPE, seconds: float = 0.5) -> float:
    """FLOP/s of torch's float32 product of a ``(rows, inner)`` by an ``(inner, columns)`` matrix on the
    current torch threads, the best of 5 spells of ``seconds / 5`` s."""
    import torch

    rows, inner, columns = shape
    a, b = torch.randn(rows, inner), torch.randn(inner, columns)
    for _ in range(10):  # warm-up: threads started, caches filled
        a @ b
    best = 0.0
    for _ in range(5):
        count, start = 0, time.perf_counter()
        while (elapsed := time.perf_counter() - start) < seconds / 5:
            a @ b
            count += 1
        best = max(best, 2 * rows * inner * columns * count / elapsed)
    return best


def _time_calls(owner: Any, attribute: str, spent: dict[str, float], key: str) -> None:
    """Replace ``owner.attribute`` (a method) by one that adds its wall time to ``spent[key]``."""
    inner = getattr(owner, attribute)

    def timed(*args: Any, **kwargs: Any) -> Any:
        start = time.perf_counter()
        try:
            return inner(*args, **kwargs)
        finally:
            spent[key] += time.perf_counter() - start

    setattr(owner, attribute, timed)


def _timed_iterations(model: Any, iterations: int, repeat: int, name: str, note: str, warmup: bool) -> TrainRow:
    """Run ``iterations`` PPO iterations of ``model`` (after one more if ``warmup``); time each cause apart."""
    spent = dict.fromkeys(("env", "policy", "train", "train forward", "optimizer"), 0.0)
    _time_calls(model, "train", spent, "train")  # SB3's learn calls self.train() after each rollout
    _time_calls(model.env, "step_wait", spent, "env")  # the outermost VecEnv: step() calls it
    _time_calls(model.policy, "forward", spent, "policy")  # rollouts call the policy, train() does not
    _time_calls(model.policy, "evaluate_actions", spent, "train forward")
    _time_calls(model.policy.optimizer, "step", spent, "optimizer")
    per_iteration = model.n_steps * model.n_envs
    if warmup:
        model.learn(per_iteration)
    spent.update(dict.fromkeys(spent, 0.0))
    start = time.perf_counter()
    model.learn(per_iteration * iterations, reset_num_timesteps=False)
    wall = time.perf_counter() - start
    steps = per_iteration * iterations
    seconds = {
        "env": spent["env"],
        "policy": spent["policy"],
        "rollout rest": wall - spent["train"] - spent["env"] - spent["policy"],
        "train forward": spent["train forward"],
        "optimizer": spent["optimizer"],
        "train rest": spent["train"] - spent["train forward"] - spent["optimizer"],
    }
    return TrainRow(
        name,
        model.n_envs,
        steps * repeat / wall,
        steps / wall,
        {k: s / wall for k, s in seconds.items()},
        note,
        flops_per_agent_step(model),
    )


def ppo_scratch_row(
    n_envs: int, overrides: Sequence[str] = (), warmup: bool = False, min_steps: int = MIN_AGENT_STEPS
) -> TrainRow:
    """``[scratch.ppo]`` as ``ffarm train`` builds it (``overrides`` as its ``--set``), with ``n_envs``
    environments, over at least 3 iterations and ``min_steps`` agent steps."""
    from ffarm.learning.algorithms import build_model
    from ffarm.learning.envs import training_vec
    from ffarm.learning.hyperparams import TrainConfig, make_plan

    plan = make_plan(TrainConfig(algo="ppo", base=None, overrides=[*overrides, f"n_envs={n_envs}"], progress=False))
    model = build_model(plan, training_vec(plan))
    kwargs = plan.algo_kwargs
    note = (
        f"action_repeat {plan.action_repeat}, n_steps {kwargs['n_steps']}, batch {kwargs['batch_size']}, "
        f"{kwargs['n_epochs']} epochs, net {kwargs['policy_kwargs']['net_arch']}"
    )
    iterations = max(3, math.ceil(min_steps / (model.n_steps * n_envs)))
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


def report_lines(
    rows: Sequence[TrainRow], pendulum: Sequence[TrainRow], header: str, matmul: float | None = None
) -> list[str]:
    """The Markdown tables of measured ``rows`` (ppo-scratch) and ``pendulum`` rows: throughput, where the
    time went, and each ppo-scratch row's agent steps/s over the Pendulum row of :data:`PEER_ENVS`; with
    ``matmul`` (FLOP/s, :func:`matmul_rate`), the arithmetic table (module docstring)."""
    peer = next((r for r in pendulum if r.n_envs == PEER_ENVS), None)
    if peer is None:
        raise ValueError(
            f"pendulum must hold the row of N={PEER_ENVS} (the ratio's peer), got N={[r.n_envs for r in pendulum]}"
        )
    lines = [
        header,
        "",
        "| Run | Env-steps/s | Agent steps/s | " + " | ".join(CAUSES) + " | Settings |",
        "|---|---:|---:|" + "---:|" * len(CAUSES) + "---|",
    ]
    lines += [
        f"| {r.name} | {r.env_steps_per_s:,.0f} | {r.agent_steps_per_s:,.0f} | "
        + " | ".join(f"{100 * r.shares[k]:.0f}%" for k in CAUSES)
        + f" | {r.note} |"
        for r in (*rows, *pendulum)
    ]
    lines += ["", "Causes: " + "; ".join(f"{k}: {v}" for k, v in CAUSES.items()) + "."]
    lines += ["", "| ffarm | Peer (same run) | Agent steps/s ratio |", "|---|---|---:|"]
    lines += [f"| {r.name} | {peer.name} | {r.agent_steps_per_s / peer.agent_steps_per_s:.1f}x |" for r in rows]
    if matmul is None:
        return lines
    rows_, inner, columns = MATMUL_SHAPE
    lines += [
        "",
        f"Arithmetic: torch's float32 product of {rows_} x {inner} by {inner} x {columns} ran at "
        f"{matmul / 1e9:,.1f} GFLOP/s in this run, on the same threads.",
        "",
        "| Run | MFLOP per agent step | GFLOP/s | Of the product's rate | Ceiling (agent steps/s) | Ceiling ratio to the peer |",
        "|---|---:|---:|---:|---:|---:|",
    ]
    lines += [
        f"| {r.name} | {r.flops_per_agent_step / 1e6:.2f} | {r.flops_per_agent_step * r.agent_steps_per_s / 1e9:.1f} | "
        f"{100 * r.flops_per_agent_step * r.agent_steps_per_s / matmul:.0f}% | {matmul / r.flops_per_agent_step:,.0f} | "
        f"{matmul / r.flops_per_agent_step / peer.agent_steps_per_s:.1f}x |"
        for r in rows
        if r.flops_per_agent_step > 0
    ]
    return lines


def training_report(
    train_envs: tuple[int, ...] = TRAIN_ENVS, threads: int = 1, overrides: Sequence[str] = (), rounds: int = 3
) -> str:
    """Measure every row ``rounds`` times, the rows in turn in each round, and keep each row's fastest
    (``threads`` torch threads, as ``ffarm train --threads``; ``overrides`` of ``[scratch.ppo]`` as its
    ``--set``); return the Markdown section. Best of rounds, as ``ffarm bench``'s other rates: on a
    shared machine a slow round says how busy the other work was, the fastest what the code does."""
    import numba
    import torch

    if rounds < 1:
        raise ValueError(f"rounds must be >= 1, got {rounds!r}")
    train_envs = tuple(dict.fromkeys(train_envs))  # one row per N
    # Before torch's setting is read: the first numba call may start numba's OpenMP layer, which sets
    # OpenMP's thread count (torch's too, with the same runtime) and would undo the restore below.
    numba_threads = numba.get_num_threads()
    before = torch.get_num_threads()
    torch.set_num_threads(threads)
    best: dict[tuple[str, int], TrainRow] = {}
    matmul = 0.0
    try:
        for r in range(rounds):
            matmul = max(matmul, matmul_rate())
            measured = [ppo_scratch_row(n, overrides, warmup=r == k == 0) for k, n in enumerate(train_envs)]
            measured += [pendulum_row(n) for n in sorted({*PENDULUM_ENVS, PEER_ENVS})]
            for row in measured:
                key = (row.name, row.n_envs)
                if key not in best or row.agent_steps_per_s > best[key].agent_steps_per_s:
                    best[key] = row
    finally:
        torch.set_num_threads(before)
    rows = list(best.values())
    header = (
        f"Training throughput (PPO, updates included; {threads} torch thread(s), {numba_threads} numba "
        f"thread(s); whole iterations, best of {rounds} round(s)"
        f"{'; --train-set ' + ' '.join(overrides) if overrides else ''}):"
    )
    return "\n".join(report_lines(rows[: len(train_envs)], rows[len(train_envs) :], header, matmul)) + "\n"
