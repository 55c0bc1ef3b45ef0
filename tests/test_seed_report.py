"""``ffarm seeds``: a sweep's runs selected on validation seeds and reported over training seeds on test seeds."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from ffarm import cli
from ffarm.environments.registration import load_scenario
from ffarm.evaluation.statistics import iqm
from ffarm.files import data_dir
from ffarm.learning.seed_report import across_seeds, selection_scenarios
from ffarm.scoring.pipeline import _scenario_record

pytest.importorskip("stable_baselines3")

TINY = [
    "learning_starts=100",
    "batch_size=64",
    "buffer_size=5000",
    "eval_freq=100000",
    "n_eval_episodes=1",
    "checkpoint_freq=100",
    "policy_kwargs.net_arch=[32,32]",
    "env.duration=1.0",
    "actor_burn_in=0",
]


def short(tmp: Path, name: str) -> str:
    """A shipped scenario with a 1-s horizon."""
    text = (data_dir("envs") / f"{name}.toml").read_text()
    path = tmp / f"{name}-short.toml"
    path.write_text(text.replace("duration = 30.0", "duration = 1.0").replace(f'id = "{_id(text)}"', 'id = ""'))
    return str(path)


def _id(text: str) -> str:
    return next(line.split('"')[1] for line in text.splitlines() if line.startswith("id = "))


@pytest.fixture(scope="module")
def sweep(tmp_path_factory) -> tuple[Path, str, str]:
    tmp = tmp_path_factory.mktemp("seeds")
    uncertain, paper = short(tmp, "uncertain"), short(tmp, "paper-spread")  # both ranked and randomized
    argv = [
        "train",
        "--scenario",
        uncertain,
        "--timesteps",
        "200",
        "--out",
        str(tmp / "sweep"),
        "--no-progress",
        "--seeds",
        "0-2",
        *(word for item in TINY for word in ("--set", item)),
    ]
    assert cli.main(argv) == 0
    return tmp / "sweep", uncertain, paper


def test_selection_on_validation_and_report_on_test_seeds(sweep, tmp_path, capsys):
    folder, uncertain, paper = sweep
    out = tmp_path / "report"
    argv = [
        "seeds",
        str(folder),
        "--select",
        uncertain,
        "--validation-seeds",
        "20000-20003",
        "--scenarios",
        f"{uncertain},{paper}",
        "--seeds",
        "0-3",
        "--out",
        str(out),
        "--workers",
        "1",
        "--no-progress",
    ]
    assert cli.main(argv) == 0
    content = json.loads((out / "seeds.json").read_text())
    assert content["training_seeds"] == [0, 1, 2] and (out / "seeds.md").read_text() in capsys.readouterr().out

    # The selection is the best leaderboard score of `ffarm score` on the validation seeds, and only those ran there.
    validation = json.loads((out / "validation" / "results.json").read_text())
    assert {e["seed"] for e in validation["episodes"]} == {20000, 20001, 20002, 20003}
    board = {row["policy"]: row["score"] for row in validation["tracks"]["state"]["unconstrained"]}
    scores = {int(seed): value for seed, value in content["selection"]["scores"].items()}
    assert scores == {s: board[str(folder / f"seed-{s}")] for s in (0, 1, 2)}
    assert content["selected_seed"] == min(scores, key=scores.get)

    # Per training seed, the test cells are the leaderboard's; the summary is the IQM over training seeds.
    test = json.loads((out / "test" / "results.json").read_text())
    assert {e["seed"] for e in test["episodes"] if e["scenario"] == "uncertain-short"} == {0, 1, 2, 3}
    for cell in test["aggregates"]:
        if cell["policy"] == "dsc":
            continue
        seed = int(cell["policy"].rsplit("seed-", 1)[1])
        assert (
            content["test"]["per_seed"][str(seed)][cell["scenario"]]["normalized_p_pos"]
            == cell["normalized_p_pos"]["value"]
        )
    for scenario, summary in content["test"]["scenarios"].items():
        values = [content["test"]["per_seed"][str(s)][scenario]["normalized_p_pos"] for s in (0, 1, 2)]
        assert summary["values"] == values and summary["iqm"] == pytest.approx(iqm(values))
        low, high = summary["ci95"]  # inside the values' range (to rounding: the IQM divides by the weight kept)
        assert min(values) - 1e-12 <= low <= summary["iqm"] <= high <= max(values) + 1e-12
    aggregate = content["test"]["tracks"]["state"]
    per_seed = [
        np.mean([content["test"]["per_seed"][str(s)][sc]["normalized_p_pos"] for sc in content["test"]["scenarios"]])
        for s in (0, 1, 2)
    ]
    np.testing.assert_allclose(aggregate["values"], per_seed, rtol=1e-12)

    # An energy limit leaves out the runs above it: at the lowest run's ratio, that run is the only one eligible.
    energy = {int(s): v for s, v in content["selection"]["energy_ratios"].items()}
    assert cli.main([*argv, "--max-energy", repr(min(energy.values()))]) == 0
    limited = json.loads((out / "seeds.json").read_text())
    assert limited["selected_seed"] == min(energy, key=energy.get) and limited["selection"]["eligible"] == [
        limited["selected_seed"]
    ]

    # A rerun resumes: no episode runs again.
    stamps = {p: p.stat().st_mtime_ns for p in out.rglob("episodes/*")}
    assert cli.main(argv) == 0
    assert {p: p.stat().st_mtime_ns for p in out.rglob("episodes/*")} == stamps


def test_a_mixture_selects_member_by_member(sweep, tmp_path):
    """Each member of a mixture is a selection scenario of its own, and the energy bound holds on each."""
    folder, uncertain, paper = sweep
    mix = tmp_path / "mix.toml"
    mix.write_text(
        "training = true\n"
        + "".join(f'[[mixture.member]]\nscenario = "{Path(spec).name}"\nweight = 1.0\n' for spec in (uncertain, paper))
    )
    for spec in (uncertain, paper):
        (tmp_path / Path(spec).name).write_bytes(Path(spec).read_bytes())
    out = tmp_path / "report"
    assert (
        cli.main(
            [
                "seeds",
                str(folder),
                "--select",
                str(mix),
                "--validation-seeds",
                "20000-20003",
                "--scenarios",
                paper,
                "--seeds",
                "0",
                "--out",
                str(out),
                "--workers",
                "1",
                "--no-progress",
            ]
        )
        == 0
    )
    content = json.loads((out / "seeds.json").read_text())
    members = ["mix.uncertain-short", "mix.paper-spread-short"]
    assert content["selection"]["scenarios"] == members
    validation = json.loads((out / "validation" / "results.json").read_text())
    assert list(validation["scenarios"]) == members
    assert all(record["path"] == str(mix) for record in validation["scenarios"].values())

    def median_energy(policy: str, scenario: str) -> float:
        return float(
            np.median(
                [
                    e["metrics"]["energy"]
                    for e in validation["episodes"]
                    if (e["policy"], e["scenario"]) == (policy, scenario)
                ]
            )
        )

    for seed in (0, 1, 2):  # the selection's energy ratio is the worst member's
        ratios = [median_energy(str(folder / f"seed-{seed}"), m) / median_energy("dsc", m) for m in members]
        assert content["selection"]["energy_ratios"][str(seed)] == pytest.approx(max(ratios), rel=1e-12)


def test_a_shipped_mixtures_members_record_its_spec():
    members = selection_scenarios([load_scenario("train-mix")])
    assert [m.name for m in members][:2] == ["train-mix.paper", "train-mix.paper-disturbed"]
    assert {_scenario_record(m, {})["path"] for m in members} == {"envs/train-mix.toml"}


def test_bad_arguments(sweep, tmp_path, capsys):
    folder, uncertain, _ = sweep
    base = ["seeds", str(folder), "--select", uncertain, "--out", str(tmp_path / "r"), "--no-progress"]
    assert cli.main([*base, "--validation-seeds", "0-3"]) == 2
    assert "validation seeds: seed 0 is a test seed" in capsys.readouterr().err
    assert cli.main([*base, "--seeds", "20000-20003"]) == 2
    assert "test seeds: seed 20000 is a validation seed" in capsys.readouterr().err
    assert cli.main([*base, "--validation-seeds", "20000", "--max-energy", "0"]) == 2
    assert "--max-energy must be a positive factor" in capsys.readouterr().err
    assert cli.main(["seeds", str(tmp_path / "nothing"), "--out", str(tmp_path / "r")]) == 2
    assert "is not a folder" in capsys.readouterr().err
    lonely = tmp_path / "lonely"
    (lonely / "seed-0").mkdir(parents=True)
    for name in ("policy.toml", "metadata.json"):
        (lonely / "seed-0" / name).write_bytes((folder / "seed-0" / name).read_bytes())
    assert cli.main(["seeds", str(lonely), "--out", str(tmp_path / "r")]) == 2
    assert "needs at least 2" in capsys.readouterr().err
    (lonely / "seed-1").mkdir()
    (lonely / "seed-1" / "policy.toml").write_text("")
    (lonely / "seed-1" / "metadata.json").write_text(json.dumps({"status": "interrupted"}))
    assert cli.main(["seeds", str(lonely), "--out", str(tmp_path / "r")]) == 2
    err = capsys.readouterr().err
    assert "runs not finished" in err and "seed-1" in err


def test_across_seeds_interval():
    constant = across_seeds([0.7] * 5)
    assert constant["iqm"] == 0.7 and constant["ci95"] == [0.7, 0.7]
    spread = across_seeds([0.1, 0.5, 0.6, 0.7, 3.0])
    assert spread["iqm"] == pytest.approx(iqm([0.1, 0.5, 0.6, 0.7, 3.0]))
    assert 0.1 <= spread["ci95"][0] < spread["iqm"] < spread["ci95"][1] <= 3.0
    assert across_seeds([0.1, 0.5, 0.6, 0.7, 3.0]) == spread  # the resamples are seeded


def test_a_selection_scenario_the_runs_cannot_run_on_is_refused(sweep, tmp_path, capsys):
    folder, uncertain, _ = sweep
    blind = tmp_path / "blind.toml"  # uncertain on positions only: the runs need velocities
    blind.write_text(
        Path(uncertain)
        .read_text()
        .replace('track = "state"\n', 'track = "output-feedback"\n')
        .replace("[env]\n", '[env]\nobservation = "positions"\n')
    )
    assert (
        cli.main(
            [
                "seeds",
                str(folder),
                "--select",
                str(blind),
                "--validation-seeds",
                "20000",
                "--out",
                str(tmp_path / "r"),
                "--workers",
                "1",
                "--no-progress",
            ]
        )
        == 2
    )
    assert "cannot run on every selection scenario" in capsys.readouterr().err


def test_the_report_names_the_reference_each_cell_is_normalised_by():
    from ffarm.learning.seed_report import markdown

    def content(scenarios: dict[str, str]) -> dict:
        cell = {"normalized_p_pos": 0.8, "n_failed": 0, "n_episodes": 2, "energy_ratio": 1.1}
        summary = {"iqm": 0.8, "ci95": [0.8, 0.8], "values": [0.8]}
        return {
            "sweep": "runs/x",
            "training_seeds": [0],
            "selected_seed": 0,
            "selection": {
                "scenarios": list(scenarios),
                "seeds": {s: [20000] for s in scenarios},
                "max_energy": 2.0,
                "energy_ratios": {"0": 1.1},
                "eligible": [0],
                "scores": {"0": 0.8},
            },
            "test": {
                "seeds": {s: [0] for s in scenarios},
                "reference": "dsc",
                "scenario_references": {s: r for s, r in scenarios.items() if r != "dsc"},
                "per_seed": {"0": {s: cell for s in scenarios}},
                "scenarios": {s: summary for s in scenarios},
                "tracks": {},
            },
            "interval": "95%",
        }

    output_feedback = markdown(content({"no-velocity": "dsc-observer"}))
    assert (
        "lowest p_pos / dsc-observer of the runs whose median energy is within 2.0x dsc-observer's" in output_feedback
    )
    assert "the leaderboard's p_pos / dsc-observer (IQM" in output_feedback and "/ dsc " not in output_feedback
    both = markdown(content({"uncertain": "dsc", "no-velocity": "dsc-observer"}))
    assert "p_pos / dsc or dsc-observer" in both
