"""The protocol's seed splits, and the commands that enforce them."""

from __future__ import annotations

import pytest

from ffarm.evaluation.seeds import AUTO_SEEDS, check_split, seeds_for, split_of
from ffarm.learning.hyperparams import TrainConfig, TrainingError, make_plan, training_seed


def test_splits_cover_the_documented_ranges():
    assert [split_of(s) for s in (0, 9999, 10_000, 19_999, 20_000, 29_999, 30_000, 10**9)] == [
        "test",
        "test",
        "training",
        "training",
        "validation",
        "validation",
        "training",
        "training",
    ]
    with pytest.raises(ValueError, match="non-negative"):
        split_of(-1)


def test_check_split_names_the_seed_and_the_allowed_range():
    check_split([20_000, 29_999], "validation", "selection")
    with pytest.raises(
        ValueError, match=r"selection: seed 5 is a test seed; selection takes validation seeds \(20000-29999\)"
    ):
        check_split([20_000, 5], "validation", "selection")


def test_default_leaderboard_runs_50_test_seeds_on_stochastic_scenarios_and_one_on_deterministic():
    assert AUTO_SEEDS == 50
    assert seeds_for({"param_spread": 0.2}, None) == list(range(50))
    assert seeds_for({}, None) == [0]
    assert all(split_of(s) == "test" for s in seeds_for({"param_spread": 0.2}, None))


@pytest.mark.parametrize("seed", [0, 99, 100, 5000])
def test_training_environments_get_training_seeds(seed):
    first = training_seed(seed)
    check_split(range(first, first + 100), "training", "training environments")


def test_train_refuses_test_seeds_for_checkpoint_selection():
    with pytest.raises(TrainingError, match=r"--eval-seeds \(checkpoint selection\): seed 0 is a test seed"):
        make_plan(TrainConfig(algo="sac", eval_seeds="0-4"))
    with pytest.raises(TrainingError, match="seed 10000 is a training seed"):
        make_plan(TrainConfig(algo="sac", eval_seeds="10000-10001"))
    plan = make_plan(TrainConfig(algo="sac", eval_seeds="20000-20002,25000"))
    assert plan.eval_seeds == [20000, 20001, 20002, 25000] and plan.n_eval_episodes == 4
    assert all(split_of(s) == "validation" for s in make_plan(TrainConfig(algo="ppo")).eval_seeds)


def test_reports_say_when_a_run_is_not_on_test_seeds(tmp_path, capsys):
    from ffarm import cli
    from ffarm.evaluation.seeds import split_text

    assert split_text([0, 9999]) == "test seeds"
    assert split_text([5, 20_000]) == "test and validation seeds: not a test score (docs/protocol.md)"
    args = [
        "score",
        "--policies",
        "zero",
        "--scenarios",
        "paper",
        "--seeds",
        "20000-20000",
        "--duration",
        "0.05",
        "--no-plots",
        "--no-progress",
        "--out",
        str(tmp_path),
    ]
    assert cli.main(args) == 0
    assert "note: --seeds holds validation seeds: not a test score" in capsys.readouterr().err
    assert "Seeds (validation seeds: not a test score" in (tmp_path / "leaderboard.md").read_text()
