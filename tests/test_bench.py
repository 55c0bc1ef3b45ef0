"""``ffarm bench`` runs and reports every row (a smoke test: no speed is asserted here)."""

import importlib.util

import pytest

from ffarm import cli
from ffarm.speed.bench import PREVIOUS, Row, report


def test_bench_writes_its_table(tmp_path, capsys):
    out = tmp_path / "bench.md"
    assert (
        cli.main(
            [
                "bench",
                "--num-envs",
                "8",
                "--seconds",
                "0.01",
                "--repeats",
                "1",
                "--no-compile",
                "--no-score",
                "--out",
                str(out),
            ]
        )
        == 0
    )
    text = out.read_text()
    assert text in capsys.readouterr().out
    for row in (
        "FreeFloatingArm-v0 (single, default accuracy)",
        "FreeFloatingArm-v0 (single, substeps=8)",
        "Pendulum-v1 (single)",
        "Reacher-v5",
        "FreeFloatingArm-v0 vector, N=8",
        "CartPoleVectorEnv, N=8",
        "FreeFloatingArm-v0 vector, N=8, substeps=8",
        "Closed loop: DSC + plant, 1 env",
        "batched DSC + plant, N=8",
        "SB3 residual VecEnv (env and DSC batched), N=8",
    ):
        assert row in text
    assert "| FreeFloatingArm-v0 vector, N=8 | CartPoleVectorEnv, N=8 |" in text
    assert "| SB3 residual VecEnv (env and DSC batched), N=8 | SB3 DummyVecEnv of ResidualWrapper envs, N=8 |" in text
    if importlib.util.find_spec("mujoco") is not None:  # the spatial robot and its peer (the spatial extra)
        assert "| FreeFloatingArm3D-v0 (single, 7 joints) | Pusher-v5 (MuJoCo, single) |" in text
        assert "Closed loop: spatial DSC + FreeFloatingArm3D-v0, 1 env" in text
        assert "Closed loop: batched spatial DSC + FreeFloatingArm3D-v0 vector, N=8" in text
    assert "CPU:" in text and "Load average" in text
    # The previous release's figure of the single-env DSC loop (any N) is printed beside today's, with the ratio;
    # its N = 4096 figures are not, at N = 8.
    assert "| Closed loop: DSC + plant, 1 env | 28.2 |" in text
    assert "3,064" not in text and "2,215,693" not in text


def test_previous_figures_appear_at_their_n_with_the_ratio():
    rows = [
        Row(
            "Closed loop: batched DSC + plant, N=4096",
            "sim s / wall s",
            lambda s: 0.0,
            rate=6128.0,
            previous=PREVIOUS["Closed loop: batched DSC + plant, N={n}"],
        )
    ]
    text = report(rows, {"CPU": "x"}, None, "test")
    assert "| Closed loop: batched DSC + plant, N=4096 | 6,128 | sim s / wall s | 3,064 |  |" in text
    assert "| Closed loop: batched DSC + plant, N=4096 | 3,064 | 6,128 | 2.00x |" in text


def test_the_leaderboard_line_gives_wall_time_episode_rate_and_the_ratio_to_the_previous_release():
    text = report([], {"CPU": "x"}, None, "test", score_s=(21.6, 486))
    assert (
        "486 episodes in 21.6 s, 22.5 episodes/s; previous release 216 episodes in 155 s, 1.4 episodes/s (16x" in text
    )


def test_the_leaderboard_bench_times_a_score_run_per_policy_with_its_memory():
    import os

    from ffarm.speed.leaderboard import measure, tree_memory

    rss, pss = tree_memory(os.getpid())
    assert rss > 10 * 2**20 and 0 < pss <= rss  # this Python process alone holds more than 10 MB, some of it shared
    args = ("--policies", "zero", "--scenarios", "paper,uncertain", "--seeds", "0-2", "--duration", "1", "--no-plots")
    run = measure(args)
    # zero and its reference dsc, on paper (deterministic: one seed) and uncertain (three seeds)
    assert run.episodes == 8 and {name: n for name, (n, _) in run.per_policy.items()} == {"zero": 4, "dsc": 4}
    assert 0 < sum(seconds for _, seconds in run.per_policy.values()) < run.wall
    assert run.cpu > 0 and run.report is None  # --no-plots: no report
    assert run.peak_rss is not None and 50 * 2**20 < run.peak_rss < 1.5 * 2**30
    assert run.peak_pss is not None and 0 < run.peak_pss <= run.peak_rss
    text = "\n".join(run.lines())
    assert "8 episodes in" in text and "| zero | 4 |" in text and "| dsc | 4 |" in text
    assert run.spatial_periods == {} and run.floor is None and "Floor" not in text  # no spatial episode


def test_the_leaderboard_bench_puts_the_spatial_kernels_floor_under_the_wall_time():
    import os

    pytest.importorskip("mujoco", reason="the spatial extra is not installed (pip install ffarm[spatial])")
    from ffarm.speed.leaderboard import measure

    args = ("--policies", "zero,dsc", "--scenarios", "spatial-circle", "--seeds", "0-2", "--duration", "0.5")
    run = measure((*args, "--no-plots"))
    # dsc steps its 3 seeds for 50 periods each; zero cannot run on the spatial robot and steps none
    assert run.spatial_periods == {7: 150}
    cost = run.period_cost[7]
    assert 1e-7 < cost < 1e-3  # s per row and period: 16 evaluations of the 13-DoF dynamics
    assert run.floor == pytest.approx(150 * cost / (os.cpu_count() or 1))
    assert run.floor < run.wall  # a floor: the kernel is a part of what the run did
    assert "Floor: the spatial kernel alone" in "\n".join(run.lines())
