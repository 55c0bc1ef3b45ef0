"""Tracks and the actuation budget: which scenarios rank together, who is ranked, who is listed below.

The shipped leaderboard is checked against its own episodes: every policy ranked within budget
keeps the budget on every scenario of its track, recomputed from the episode records.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from ffarm import cli
from ffarm.environments.registration import load_scenario, spatial_installed, spatial_scenario_names, suite_names
from ffarm.evaluation.errors import UsageError
from ffarm.evaluation.rollout import CANNOT_RUN as CANNOT_RUN_REASON
from ffarm.evaluation.seeds import check_selectable
from ffarm.scoring.leaderboard import CANNOT_RUN, OVER_BUDGET, RANKED, rank_track
from ffarm.scoring.pipeline import resolve_scenarios
from ffarm.scoring.ranking import RankingSettings
from ffarm.scoring.records import EpisodeRecord
from ffarm.scoring.tracks import ENERGY_BUDGET, Track, energy_ratio, reference_of, track_of, tracks_of

LEADERBOARD = Path(__file__).resolve().parents[1] / "baselines" / "leaderboard"
STATE = ("paper-spread", "paper-disturbed", "uncertain", "tumbling", "figure8", "payload")


def spec(tmp_path: Path, name: str, text: str) -> Path:
    path = tmp_path / f"{name}.toml"
    path.write_text(text)
    return path


def test_the_suite_has_its_tracks_with_their_references_and_the_paper_case_unranked():
    tracks = {t.name: t for t in tracks_of(resolve_scenarios(None))}
    spatial = ["spatial"] if spatial_installed() else []  # the spatial track needs the spatial extra
    assert list(tracks) == ["state", "output-feedback", "hardware", *spatial]
    if spatial:
        assert tracks["spatial"].scenarios == tuple(spatial_scenario_names()) and tracks["spatial"].reference == "dsc"
    assert sorted(tracks["state"].scenarios) == sorted(STATE) and tracks["state"].unranked == ("paper",)
    assert (
        tracks["output-feedback"].scenarios == ("no-velocity",)
        and tracks["output-feedback"].reference == "dsc-observer"
    )
    assert tracks["hardware"].scenarios == ("realistic",) and tracks["hardware"].reference == "dsc"
    assert {t.energy_budget for t in tracks.values()} == {ENERGY_BUDGET} == {2.0}
    # Every ranked scenario of the suite is a distribution: a deterministic one would be ranked on one episode.
    for name in suite_names():
        scenario = load_scenario(name)
        if scenario.ranked:
            check_selectable(scenario, "ranked scenario")


def test_a_spec_without_a_track_is_placed_by_what_it_observes_and_drives(tmp_path):
    base = "[env]\nparam_spread = 0.1\n"
    assert track_of(load_scenario(spec(tmp_path, "plain", base))) == "state"
    assert track_of(load_scenario(spec(tmp_path, "blind", base + 'observation = "positions"\n'))) == "output-feedback"
    for extra in (
        "obs_noise = 0.01",
        "current_limit = 2.0",
        "encoder_resolution = 1024",
        "measurement_delay = 1",
        "max_voltage = 48.0",
    ):
        scenario = load_scenario(spec(tmp_path, "drive", f"{base}{extra}\n"))
        assert track_of(scenario) == "hardware" and reference_of(scenario) == "dsc", extra
    blind = load_scenario(spec(tmp_path, "blind", base + 'observation = "positions"\n'))
    assert reference_of(blind) == "dsc-observer"  # the track's reference, unless the spec names one


def test_an_unknown_track_and_a_track_that_mixes_observations_are_refused(tmp_path):
    with pytest.raises(
        ValueError, match=r"bad\.toml: track must be one of state, output-feedback, hardware, spatial, got 'fast'"
    ):
        load_scenario(spec(tmp_path, "bad", 'track = "fast"\n[env]\nparam_spread = 0.1\n'))
    with pytest.raises(ValueError, match="ranked must be true or false"):
        load_scenario(spec(tmp_path, "bad", 'ranked = "no"\n'))
    odd = spec(tmp_path, "odd", 'track = "state"\n[env]\nparam_spread = 0.1\nobservation = "positions"\n')
    with pytest.raises(UsageError, match=r"odd\.toml: track 'state' ranks scenarios of one observation.*key 'track'"):
        tracks_of([load_scenario("uncertain"), load_scenario(odd)])
    other = spec(tmp_path, "other", 'reference = "computed-torque"\n[env]\nparam_spread = 0.1\n')
    with pytest.raises(UsageError, match=r"other\.toml: track 'state' ranks scenarios of one reference"):
        tracks_of([load_scenario("uncertain"), load_scenario(other)])


def records(table: dict[str, dict[str, list[tuple[float, float]]]], blocked: tuple[tuple[str, str], ...] = ()):
    """Episode records from ``{policy: {scenario: [(p_pos, energy) per seed]}}``; ``blocked``: cannot-run cells."""
    out = []
    for policy, cells in table.items():
        for scenario, values in cells.items():
            for seed, (p_pos, energy) in enumerate(values):
                reason = f"{CANNOT_RUN_REASON}: no joint_vel" if (policy, scenario) in blocked else None
                out.append(
                    EpisodeRecord(
                        policy=policy,
                        scenario=scenario,
                        seed=seed,
                        metrics={"p_pos": p_pos, "energy": energy, "failed": reason is not None},
                        steps=0 if reason else 1,
                        duration=0.0 if reason else 0.01,
                        termination_reason=reason,
                    )
                )
    return out


def test_budget_ranks_only_the_policies_that_keep_it_and_cannot_run_is_never_averaged():
    rng = np.random.default_rng(3)
    seeds = 8
    ref = [(float(p), float(e)) for p, e in zip(rng.uniform(1, 2, seeds), rng.uniform(10, 20, seeds))]
    table = {
        "dsc": {"a": ref, "b": ref},
        "greedy": {s: [(0.2 * p, 30 * e) for p, e in ref] for s in "ab"},  # 5x better, 30x the energy
        "frugal": {s: [(0.9 * p, 1.9 * e) for p, e in ref] for s in "ab"},  # within 2x everywhere
        "edge": {"a": [(0.8 * p, 1.5 * e) for p, e in ref], "b": [(0.8 * p, 2.5 * e) for p, e in ref]},  # over on b
        "blind": {"a": [(0.1 * p, e) for p, e in ref], "b": [(90.0, 1e9)] * seeds},  # cannot run on b
    }
    track = Track("state", ("a", "b"), (), "dsc")
    board = rank_track(records(table, blocked=(("blind", "b"),)), list(table), track, RankingSettings())
    status = {r.policy: (r.status, r.rank) for r in board.rows}
    assert status == {
        "frugal": (RANKED, 1),
        "dsc": (RANKED, 2),
        "greedy": (OVER_BUDGET, None),
        "edge": (OVER_BUDGET, None),
        "blind": (CANNOT_RUN, None),
    }
    # no over-budget row above a ranked one
    assert [r.policy for r in board.rows] == ["frugal", "dsc", "greedy", "edge", "blind"]
    assert board.best.policy == "frugal" and board.row("frugal").score.value == pytest.approx(0.9, rel=1e-12)
    blind = board.row("blind")
    assert blind.score is None and blind.coverage == (1, 2) and blind.unconstrained_rank is None
    assert [r.policy for r in board.unconstrained()] == ["greedy", "edge", "frugal", "dsc", "blind"]
    assert board.row("edge").energy_ratio == pytest.approx({"a": 1.5, "b": 2.5}, rel=1e-12)
    assert energy_ratio([1.0, 2.0, 100.0], [1.0, 1.0, 1.0]) == 2.0  # medians: one outlying seed does not decide
    data = json.loads(json.dumps(board.to_json()))
    assert data["reference"] == "dsc" and data["energy_budget"] == 2.0 and data["scenarios"] == ["a", "b"]
    row = data["ranking"][0]
    assert {"policy", "rank", "score", "ci", "within_budget", "coverage", "energy_ratio"} <= set(row)
    assert (row["policy"], row["rank"], row["within_budget"], row["coverage"]) == ("frugal", 1, True, [2, 2])


def test_scores_within_the_tie_tolerance_share_a_rank():
    ref = [(1.0 + k / 10, 10.0) for k in range(8)]
    table = {
        "dsc": {"a": ref},
        "twin": {"a": [(p * (1 - 2e-4), e) for p, e in ref]},
        "better": {"a": [(p * 0.9, e) for p, e in ref]},
    }
    board = rank_track(records(table), list(table), Track("state", ("a",), (), "dsc"), RankingSettings())
    assert {r.policy: r.rank for r in board.rows} == {"better": 1, "twin": 2, "dsc": 2}
    assert board.row("twin").improvement.value == 0.5  # every seed a tie, not 8 wins of 2e-4


def test_deterministic_scenarios_run_once_whatever_seeds_says(tmp_path, capsys):
    args = [
        "score",
        "--policies",
        "zero",
        "--scenarios",
        "paper",
        "--seeds",
        "0-4",
        "--duration",
        "0.05",
        "--no-plots",
        "--no-progress",
        "--workers",
        "1",
        "--out",
        str(tmp_path),
    ]
    assert cli.main(args) == 0
    out, err = capsys.readouterr()
    assert "paper draws nothing at random: it runs once (seed 0), whatever --seeds says" in err
    data = json.loads((tmp_path / "results.json").read_text())
    assert data["seeds"] == {"paper": [0]} and len(data["episodes"]) == 2  # zero and the reference dsc, once each
    assert "paper (unranked): mean p_pos (m s) zero" in out


def test_selection_and_tuning_refuse_a_deterministic_scenario_or_mixture_member(tmp_path):
    with pytest.raises(ValueError, match="--select: scenario 'paper' draws nothing at random"):
        check_selectable(load_scenario("paper"), "--select")
    mix = spec(
        tmp_path,
        "mix",
        '[[mixture.member]]\nscenario = "uncertain"\nweight = 1.0\n'
        '[[mixture.member]]\nscenario = "paper"\nweight = 1.0\n',
    )
    with pytest.raises(ValueError, match="ffarm tune: member 'paper' of 'mix' draws nothing at random"):
        check_selectable(load_scenario(mix), "ffarm tune")
    check_selectable(load_scenario("train-mix"), "ffarm tune")  # its members carry their own spread
    assert cli.main(["tune", "dsc", "--scenario", str(mix), "--trials", "1", "--out", str(tmp_path / "t")]) == 2


@pytest.mark.skipif(not (LEADERBOARD / "leaderboard.json").is_file(), reason="no shipped leaderboard.json")
def test_the_shipped_leaderboard_keeps_its_budget_recomputed_from_its_episodes():
    results = json.loads((LEADERBOARD / "results.json").read_text())
    board = json.loads((LEADERBOARD / "leaderboard.json").read_text())
    energy: dict[tuple[str, str], dict[int, float]] = {}
    for r in results["episodes"]:
        energy.setdefault((r["policy"], r["scenario"]), {})[r["seed"]] = r["metrics"]["energy"]
    assert set(board["tracks"]) == {"state", "output-feedback", "hardware", "spatial"}
    for name, track in board["tracks"].items():
        ref = track["reference"]
        for row in track["ranking"]:
            for scenario in track["scenarios"]:
                if row["status"] == CANNOT_RUN:
                    continue
                mine, theirs = energy[row["policy"], scenario], energy[ref, scenario]
                assert sorted(mine) == sorted(theirs)  # the same seeds
                ratio = np.median(list(mine.values())) / np.median(list(theirs.values()))
                assert row["energy_ratio"][scenario] == pytest.approx(ratio, rel=1e-12)
            if row["rank"] is not None:
                assert row["within_budget"] and max(row["energy_ratio"].values()) <= track["energy_budget"], (name, row)
        ranked = [r for r in track["ranking"] if r["rank"] is not None]
        others = track["ranking"][len(ranked) :]
        assert all(r["rank"] is None for r in others)  # ranked first, then over budget and cannot run
        # Every ranked scenario holds 50 test episodes per policy; the paper case one.
        for scenario in track["scenarios"]:
            assert len(results["seeds"][scenario]) >= 50, scenario
        for scenario in track["unranked_scenarios"]:
            assert results["seeds"][scenario] == [0]
