"""``ffarm compare`` (ffarm.scoring.compare): one policy of a scoring run against another, paired by seed.
Against the track's reference it must give the leaderboard's own numbers; against any other row it is
the same statistic, so it is checked on the shipped leaderboard and on hand-made records."""

from __future__ import annotations

import json
import re
import shlex
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from ffarm import cli
from ffarm.evaluation.statistics import iqm
from ffarm.files import data_dir
from ffarm.scoring.compare import compare

LEADERBOARD = data_dir("baselines") / "leaderboard"
SCORING_DOC = Path(__file__).resolve().parents[1] / "docs" / "scoring.md"


@pytest.mark.parametrize("policy", ["residual-ct-scheduled", "computed-torque-tuned", "ppo-scratch"])
def test_against_the_tracks_reference_it_is_the_leaderboards_score_and_energy(shipped, policy) -> None:
    board = shipped.leaderboard.board("state")
    comparison = compare(shipped, policy, board.track.reference, board.track.scenarios)
    row = board.row(policy)
    assert comparison.mean == row.score  # value and interval: the same resamples
    assert {s.scenario: s.energy_ratio for s in comparison.scenarios} == row.energy_ratio
    assert sum(s.failures[0] for s in comparison.scenarios) == sum(
        shipped.cell(policy, s).n_failed for s in board.track.scenarios
    )


def test_each_scenarios_ratio_is_the_iqm_of_the_per_seed_ratios(shipped) -> None:
    policy, reference = "residual-ct-scheduled", "computed-torque-scheduled"
    for paired in compare(shipped, policy, reference, ["tumbling", "payload"]).scenarios:
        mine, theirs = (
            {e.seed: e.number("p_pos") for e in shipped.episodes_of(name, paired.scenario)}
            for name in (policy, reference)
        )
        ratios = [mine[seed] / theirs[seed] for seed in sorted(theirs)]
        assert paired.ratio.value == pytest.approx(iqm(ratios), rel=1e-12)
        assert paired.ratio.ci95[0] <= paired.ratio.value <= paired.ratio.ci95[1]
        change = np.array(ratios) - 1
        assert paired.improvement.value == np.mean(np.where(np.abs(change) <= 1e-3, 0.5, change < 0))  # ties: half
        assert paired.n_seeds == len(ratios) == 50


def test_swapping_the_two_swaps_the_wins_and_the_failures(shipped) -> None:
    ahead = compare(shipped, "ppo-scratch", "dsc", ["tumbling", "uncertain"])
    behind = compare(shipped, "dsc", "ppo-scratch", ["tumbling", "uncertain"])
    for a, b in zip(ahead.scenarios, behind.scenarios, strict=True):
        assert a.failures == b.failures[::-1]
        assert a.improvement.value + b.improvement.value == pytest.approx(1.0)
        assert a.energy_ratio * b.energy_ratio == pytest.approx(1.0)


def test_scenarios_where_one_cannot_run_are_left_out_and_said(shipped) -> None:
    comparison = compare(shipped, "computed-torque-tuned", "dsc")
    assert "no-velocity" in comparison.skipped  # computed torque needs the joint velocities
    assert "no-velocity" not in [s.scenario for s in comparison.scenarios]
    assert "left out (one of the two cannot run there): no-velocity" in comparison.markdown()
    with pytest.raises(ValueError, match=r"scenarios: 'no-velocity' cannot be compared \(one of the two cannot run"):
        compare(shipped, "computed-torque-tuned", "dsc", ["no-velocity"])


@pytest.mark.parametrize(
    ("policy", "reference", "scenarios", "message"),
    [
        ("nonesuch", "dsc", None, r"policy 'nonesuch' is not a policy of this run; it has: dsc, "),
        ("dsc", "nonesuch", None, r"reference 'nonesuch' is not a policy of this run"),
        ("dsc", "dsc", None, r"policy and reference are both 'dsc'"),
        ("dsc", "computed-torque", ["mars"], r"scenarios: 'mars' cannot be compared \(the two did not both run it\)"),
    ],
)
def test_bad_arguments_are_named(shipped, policy, reference, scenarios, message) -> None:
    with pytest.raises(ValueError, match=message):
        compare(shipped, policy, reference, scenarios)


def test_a_failed_episode_loses_its_seed(shipped) -> None:
    """A crash scores the error bound (ffarm.evaluation.metrics), so it is a lost seed, never a win."""
    scenario = "paper-spread"
    seed = shipped.episodes_of("dsc", scenario)[0].seed
    crashed = [
        replace(e, metrics={**e.metrics, "p_pos": 90.0, "failed": True})
        if (e.policy, e.scenario, e.seed) == ("residual-ct-scheduled", scenario, seed)
        else e
        for e in shipped.episodes
    ]
    before = compare(shipped, "residual-ct-scheduled", "dsc", [scenario]).scenarios[0]
    after = compare(replace(shipped, episodes=crashed), "residual-ct-scheduled", "dsc", [scenario]).scenarios[0]
    assert before.improvement.value == 1.0 and after.improvement.value == pytest.approx(1 - 1 / 50)
    assert after.failures == (1, 0) and after.ratio.value >= before.ratio.value


def test_the_command_prints_the_table_and_names_bad_input(capsys) -> None:
    args = ["compare", str(LEADERBOARD), "residual-ct-scheduled", "computed-torque-tuned", "--track", "state"]
    assert cli.main(args) == 0
    out = capsys.readouterr().out
    assert out.startswith("residual-ct-scheduled against computed-torque-tuned, paired by seed")
    assert "| tumbling | 50 | 0.755 [" in out and "mean over the 6 scenarios: " in out
    assert cli.main([*args[:4], "--json", "--scenarios", "payload"]) == 0
    assert [s["scenario"] for s in json.loads(capsys.readouterr().out)["scenarios"]] == ["payload"]
    assert cli.main([*args[:4], "--track", "orbit"]) == 2
    assert "--track: 'orbit' is not a track of this run; it has: state, output-feedback" in capsys.readouterr().err
    assert cli.main(["compare", str(LEADERBOARD / "nowhere"), "dsc", "zero"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("ffarm compare: error: RESULTS: ") and "nowhere not found" in err


def test_the_docs_example_is_the_commands_output_on_the_shipped_leaderboard(capsys) -> None:
    command, shown = re.search(
        r"```bash\n(ffarm compare [^\n]+)\n```\n\n```text\n(.*?)\n```", SCORING_DOC.read_text(), re.S
    ).groups()
    words = shlex.split(command)[1:]
    assert words[1] == "baselines/leaderboard"
    assert cli.main([words[0], str(LEADERBOARD), *words[2:]]) == 0
    assert capsys.readouterr().out.rstrip("\n") == shown
