"""``ffarm bench --training`` (:mod:`ffarm.speed.train_bench`): where the time goes is measured, not
assumed, and the ratio row divides two rates measured in the same run. No timed assertion: only
properties of the accounting that hold on any machine load."""

from __future__ import annotations

import math

import numba
import pytest
import torch

from ffarm.speed import train_bench


def _tiny_pendulum(n_envs: int = 2):
    import gymnasium as gym
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import DummyVecEnv

    venv = DummyVecEnv([lambda: gym.make("Pendulum-v1")] * n_envs)
    return PPO("MlpPolicy", venv, n_steps=16, batch_size=16, n_epochs=2, seed=0, device="cpu")


def test_the_causes_account_for_the_whole_wall_time_of_real_iterations():
    model = _tiny_pendulum()
    updates = []
    inner = model.policy.optimizer.step
    model.policy.optimizer.step = lambda *a, **k: updates.append(1) or inner(*a, **k)
    row = train_bench._timed_iterations(model, 3, 5, "tiny", "", warmup=True)
    assert set(row.shares) == set(train_bench.CAUSES)
    assert sum(row.shares.values()) == pytest.approx(1.0)
    # every cause was timed (none is the remainder of another gone negative), train() included
    assert all(share > 0 for share in row.shares.values()), row.shares
    assert 0 < row.train_fraction < 1
    assert row.env_steps_per_s == pytest.approx(5 * row.agent_steps_per_s)
    # the timed optimizer still ran: 2 epochs of 2 minibatches per iteration, warm-up iteration included
    assert len(updates) == 4 * 4
    model.env.close()


def test_a_ppo_scratch_row_trains_the_table_with_the_overrides():
    overrides = ["n_steps=2", "batch_size=8", "n_epochs=1", "policy_kwargs.net_arch=[8,8]", "env.duration=0.5"]
    from ffarm.learning.hyperparams import TrainConfig, make_plan

    repeat = make_plan(TrainConfig(algo="ppo", base=None, overrides=overrides, progress=False)).action_repeat
    row = train_bench.ppo_scratch_row(4, overrides, min_steps=0)
    assert row.n_envs == 4 and row.name.endswith("N=4")
    assert f"action_repeat {repeat}, n_steps 2, batch 8, 1 epochs, net [8, 8]" in row.note
    assert repeat > 1 and row.env_steps_per_s == pytest.approx(repeat * row.agent_steps_per_s)
    assert sum(row.shares.values()) == pytest.approx(1.0)


def test_the_ratio_row_divides_the_ppo_rows_by_the_pendulum_row_of_peer_envs():
    shares = dict.fromkeys(train_bench.CAUSES, 1 / len(train_bench.CAUSES))
    rows = [train_bench.TrainRow("ffarm", 256, 5e4, 1e4, shares)]
    pendulum = [
        train_bench.TrainRow("pendulum-1", 1, 600.0, 600.0, shares),
        train_bench.TrainRow("pendulum-8", train_bench.PEER_ENVS, 1600.0, 1600.0, shares),
    ]
    lines = train_bench.report_lines(rows, pendulum, "header")
    assert lines[-1] == f"| ffarm | pendulum-8 | {1e4 / 1600:.1f}x |"
    with pytest.raises(ValueError, match=f"must hold the row of N={train_bench.PEER_ENVS}"):
        train_bench.report_lines(rows, pendulum[:1], "header")


def _fake_rows(monkeypatch, rates):
    """Replace the measurements by rows of the next of ``rates`` (agent steps/s), recording torch's threads."""
    seen = []
    rates = iter(rates)

    def measured(n_envs, *args, **kwargs):
        seen.append(torch.get_num_threads())
        rate = next(rates)
        return train_bench.TrainRow(f"row {n_envs}", n_envs, rate, rate, dict.fromkeys(train_bench.CAUSES, 0.0))

    monkeypatch.setattr(train_bench, "ppo_scratch_row", measured)
    monkeypatch.setattr(train_bench, "pendulum_row", measured)
    return seen


def test_the_report_sets_torch_threads_while_it_measures_and_restores_them(monkeypatch):
    seen = _fake_rows(monkeypatch, [1.0] * 100)
    numba.get_num_threads()  # numba's first call may start its OpenMP layer, which sets torch's thread count too
    before = torch.get_num_threads()
    target = 2 if before == 1 else 1
    train_bench.training_report((4,), threads=target, rounds=2)
    assert len(seen) == 2 * (1 + len({*train_bench.PENDULUM_ENVS, train_bench.PEER_ENVS}))
    assert set(seen) == {target}
    assert torch.get_num_threads() == before


def test_the_report_keeps_each_rows_fastest_round(monkeypatch):
    # round 1: ffarm 100, Pendulum rows 10 and 20; round 2: ffarm 300, Pendulum 5 and 40 (N=1, then N=8)
    assert sorted({*train_bench.PENDULUM_ENVS, train_bench.PEER_ENVS}) == [1, train_bench.PEER_ENVS]
    _fake_rows(monkeypatch, [100.0, 10.0, 20.0, 300.0, 5.0, 40.0, 1.0, 1.0, 1.0])
    text = train_bench.training_report((256, 256), rounds=2)
    assert "best of 2 round(s)" in text
    assert text.count("| row 256 |") == 2  # one table row, one ratio row: N=256 given twice is one row
    assert f"| {300 / 40:.1f}x |" in text
    with pytest.raises(ValueError, match="rounds must be >= 1"):
        train_bench.training_report((256,), rounds=0)


def test_bench_training_refuses_bad_overrides_before_measuring(capsys):
    from ffarm import cli

    for value, message in (("n_epochs", "--set takes KEY=VALUE"), ("n_epochs=0", "n_epochs must be an integer >= 1")):
        assert cli.main(["bench", "--training", "--train-envs", "4", "--train-set", value]) == 2
        err = capsys.readouterr().err
        assert "--train-set" in err and message in err


def test_bench_refuses_zero_threads(capsys):
    from ffarm import cli

    assert cli.main(["bench", "--training", "--threads", "0"]) == 2
    err = capsys.readouterr().err
    assert "--threads must be >= 1" in err


def test_the_flops_count_every_dense_layer_once_forward_and_three_times_per_epoch():
    model = _tiny_pendulum()  # SB3's default MlpPolicy on Pendulum: actor and critic [64, 64], obs 3, action 1
    per_net = 3 * 64 + 64 * 64 + 64 * 1  # in x out of the three layers of the actor (and of the critic)
    assert train_bench.flops_per_agent_step(model) == 2 * (2 * per_net) * (1 + 3 * model.n_epochs)
    model.env.close()


def test_the_arithmetic_table_gives_each_rows_share_of_the_product_rate_and_its_ceiling():
    shares = dict.fromkeys(train_bench.CAUSES, 1 / len(train_bench.CAUSES))
    rows = [train_bench.TrainRow("ffarm", 256, 5e4, 1e4, shares, flops_per_agent_step=4e6)]
    pendulum = [train_bench.TrainRow("pendulum-8", train_bench.PEER_ENVS, 1600.0, 1600.0, shares)]
    lines = train_bench.report_lines(rows, pendulum, "header", matmul=1e11)  # 100 GFLOP/s
    # 4 MFLOP x 1e4 steps/s = 40 GFLOP/s, 40% of the product's rate; the ceiling 1e11 / 4e6 = 25 000 steps/s
    assert lines[-1] == f"| ffarm | 4.00 | 40.0 | 40% | 25,000 | {25_000 / 1600:.1f}x |"
    assert "100.0 GFLOP/s" in "\n".join(lines)
    assert train_bench.report_lines(rows, pendulum, "header")[-1].endswith(f"| {1e4 / 1600:.1f}x |")  # no table


def test_the_product_rate_is_a_positive_measured_rate():
    rate = train_bench.matmul_rate((64, 32, 32), seconds=0.05)
    assert math.isfinite(rate) and rate > 1e6  # FLOP/s: any machine does more than a million
