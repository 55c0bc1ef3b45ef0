"""``ffarm tune``: search spaces, the objective against ``ffarm score``'s ranking, failures, resuming, seeds, Ray.

Episodes here last 0.5-1 s (``duration``) on 2-4 seeds, so that a study of a dozen trials takes seconds.
"""

from __future__ import annotations

import json
import math
import tomllib
from pathlib import Path

import optuna
import pytest
from optuna.trial import TrialState

from ffarm import cli
from ffarm.control import BaselineConfig, load_baseline_config
from ffarm.environments.registration import load_scenario
from ffarm.evaluation.errors import EvaluationError, UsageError
from ffarm.files import data_dir
from ffarm.jobs import Runner
from ffarm.policies.sources import resolve_policy
from ffarm.scoring.pipeline import score
from ffarm.tuning import study as study_module
from ffarm.tuning import subject as subject_module
from ffarm.tuning.backends import run_all
from ffarm.tuning.objective import TUNED, EvalTask, configured_build, episode_records, evaluate, reference_records
from ffarm.tuning.space import SearchSpaceError, search_space
from ffarm.tuning.storage import STUDY_FILE, STUDY_NAME, best_trial
from ffarm.tuning.study import TuneSettings, tune

UNCERTAIN = load_scenario("uncertain")
SEEDS, VALIDATION = (10_000, 10_001, 10_002, 10_003), (20_000, 20_001)
CRASH = {"k1": 10.0, "k2": 10.0, "rho2": 0.5, "rho3": 0.5}  # dsc gains high in the [search] ranges: fail within 0.8 s


def short(duration: float = 1.0, seeds=SEEDS) -> EvalTask:
    return EvalTask({"uncertain": {**UNCERTAIN.kwargs, "duration": duration}}, tuple(seeds))


def settings(trials: int, duration: float = 1.0, **kwargs) -> TuneSettings:
    return TuneSettings(
        trials=trials, seeds=kwargs.pop("seeds", SEEDS), validation_seeds=VALIDATION, duration=duration, **kwargs
    )


def load(out: Path) -> optuna.Study:
    return optuna.load_study(study_name=STUDY_NAME, storage=f"sqlite:///{out / STUDY_FILE}")


def states(study: optuna.Study) -> list[TrialState]:
    return [t.state for t in study.trials]


# ----------------------------------------------------------------------------------------------
# Search spaces
def ct_config(**search) -> BaselineConfig:
    return BaselineConfig("ct", "computed-torque", "", {"kp": 16.0, "kd": 8.0}, {}, None, search)


@pytest.mark.parametrize(
    "search, message",
    [
        ({"kp": {"low": 20.0, "high": 10.0}}, "low must be below high"),
        ({"kp": {"low": 16.0, "high": 16.0}}, "low must be below high"),
        ({"kp": {"low": 0.0, "high": 100.0, "log": True}}, "a log range needs low > 0"),
        ({"kp": {"low": -1.0, "high": 100.0, "log": True}}, "a log range needs low > 0"),
        (
            {"kp": {"low": 0.0, "high": 100.0}},
            "not accepted by the controller: ComputedTorqueGains.kp must be a positive",
        ),
        ({"kp": {"low": 1.0, "high": math.inf}}, "high must be a finite number"),
        ({"kp": {"low": "1", "high": 100.0}}, "low must be a finite number"),
        ({"kp": {"low": 1.0}}, "needs high"),
        ({"kp": {"low": 1.0, "high": 100.0, "log": "yes"}}, "log must be true or false"),
        ({"kp": {"low": 1.0, "high": 100.0, "step": 1.0}}, "unknown keys ['step']"),
        ({"kp": [1.0, 100.0]}, "must be a table"),
        ({"kp": {"low": 20.0, "high": 100.0}}, "leaves out the config's own value 16.0"),
        ({"gain": {"low": 1.0, "high": 2.0}}, "no parameter(s) ['gain']"),
        ({}, "no [search] table"),
    ],
)
def test_bad_search_ranges_are_refused_naming_the_parameter(search, message):
    with pytest.raises(SearchSpaceError, match="kp|gain|search") as err:
        search_space(ct_config(**search))
    assert message in str(err.value)


@pytest.mark.parametrize("name, value", [("neural", "true"), ("schedule", '"exp"')])
def test_structural_options_cannot_be_searched(tmp_path, name, value):
    path = tmp_path / "mine.toml"
    path.write_text(
        f'controller = "dsc"\n[options]\n{name} = {value}\n[search]\n{name} = {{ low = 0.0, high = 1.0 }}\n'
    )
    with pytest.raises(SearchSpaceError, match=f"only real-valued parameters can be searched; {name} is"):
        search_space(load_baseline_config(path))


def test_unknown_search_parameter_in_a_config_file_is_refused(tmp_path):
    path = tmp_path / "mine.toml"
    path.write_text('controller = "computed-torque"\n[search]\nki = { low = 1.0, high = 2.0 }\n')
    with pytest.raises(ValueError, match=r"\[search\]: unknown keys \['ki'\]"):
        load_baseline_config(path)


@pytest.mark.parametrize(
    "name, searched",
    [
        ("dsc", {"k1", "k2", "k3", "rho1", "rho2", "rho3", "decay", "rbf_width"}),
        ("computed-torque", {"kp", "kd", "k_torque"}),
    ],
)
def test_shipped_search_spaces_are_log_ranges_around_the_shipped_values(name, searched):
    config = load_baseline_config(name)
    space = search_space(config)
    assert set(space) == searched
    for key, distribution in space.items():
        value = config.parameters()[key]
        assert (
            distribution.log
            and distribution.low == pytest.approx(value / 10)
            and distribution.high == pytest.approx(value * 10)
        )


# ----------------------------------------------------------------------------------------------
# The objective
def test_a_crashing_parameter_set_scores_at_the_bound_and_worse_than_a_survivor():
    task = short()
    reference = reference_records(task)
    config = load_baseline_config("dsc")
    crash = {**config.parameters(), **CRASH}
    records = episode_records(configured_build("dsc", crash), TUNED, task)
    assert all(r.metrics["failed"] for r in records)
    bound = UNCERTAIN.kwargs.get("max_tracking_error", 3.0) * 1.0  # m x s: the whole horizon at the error bound
    assert [r.metrics["p_pos"] for r in records] == pytest.approx([bound] * len(records))
    crashed, survived = evaluate("dsc", crash, task, reference), evaluate("dsc", config.parameters(), task, reference)
    assert crashed["n_failed"] == len(SEEDS) and survived["n_failed"] == 0
    assert crashed["score"] > survived["score"]
    assert survived["score"] == pytest.approx(1.0, abs=1e-12)  # the shipped dsc against itself


def test_the_best_trial_is_the_best_without_failures_within_the_energy_budget():
    study = optuna.create_study()
    result = {"per_scenario": {}, "mean_p_pos": {}, "wall_seconds": 0.0, "n_episodes": 4}
    for value, failed, energy in ((0.9, 0, 1.0), (0.4, 3, 1.0), (0.7, 0, 1.5), (0.5, 1, 1.0), (0.3, 0, 2.5)):
        study_module._tell(
            study, study.ask(), {**result, "score": value, "n_failed": failed, "energy_ratio": {"s": energy}}
        )
    assert best_trial(study).value == 0.7  # 0.3 spends 2.5x the reference's energy: over the 2x budget, infeasible


def test_the_tuned_folder_scores_with_ffarm_score_as_its_objective_said(tmp_path, capsys):
    """The CLI's folder: ffarm score ranks it, with the study's own numbers on the training and validation seeds."""
    out = tmp_path / "ct"
    args = [
        "tune",
        "computed-torque",
        "--trials",
        "3",
        "--seeds",
        "10000-10003",
        "--validation-seeds",
        "20000-20001",
        "--duration",
        "1",
        "--out",
        str(out),
        "--no-progress",
    ]
    assert cli.main(args) == 0
    summary = json.loads((out / "tune.json").read_text())
    assert {p.name for p in out.iterdir()} >= {
        "policy.toml",
        "tune.json",
        "README.md",
        "history.png",
        "importances.png",
        STUDY_FILE,
    }
    assert summary["budget"]["trials"] == 3 and summary["budget"]["simulated_seconds"] == pytest.approx(3 * 4 * 1.0)
    policy = resolve_policy(str(out))
    for seeds, which in ((list(SEEDS), "training"), (list(VALIDATION), "validation")):
        result = score([policy], [UNCERTAIN], seeds, tmp_path / f"score-{which}", duration=1.0, plots=False)
        row = next(r for r in result.aggregate() if r.policy == str(out))
        assert row.normalized_p_pos.value == pytest.approx(summary["best"][which]["score"], rel=1e-12)
    assert summary["untuned"]["training"]["score"] >= summary["best"]["training"]["score"]
    # Another objective in the same folder is refused; --overwrite starts afresh.
    capsys.readouterr()
    assert cli.main([*args[:5], "10000-10002", *args[6:]]) == 2
    assert "differ from this command's" in capsys.readouterr().err
    assert cli.main([*args[:5], "10000-10002", *args[6:], "--overwrite", "--trials", "1", "--no-plots"]) == 0


# ----------------------------------------------------------------------------------------------
# Each scenario's own reference
def test_a_scenario_is_normalised_by_its_own_reference_as_ffarm_score_ranks_it(tmp_path, capsys):
    """no-velocity names dsc-observer (the DSC has no velocities there and fails every episode): the study's
    references are dsc-observer's episodes, and its scores are those of ffarm score's leaderboard."""
    out, scenario = tmp_path / "obs", load_scenario("no-velocity")
    config = tmp_path / "obs.toml"  # dsc-observer from another observer time constant: trial 0 is not the reference
    text = (data_dir("baselines") / "dsc-observer.toml").read_text()
    assert "\nobserver_eps = 0.003\n" in text
    config.write_text(text.replace("\nobserver_eps = 0.003\n", "\nobserver_eps = 0.01\n"))
    args = [
        "tune",
        str(config),
        "--scenario",
        "no-velocity",
        "--trials",
        "3",
        "--seeds",
        "10000-10003",
        "--validation-seeds",
        "20000-20001",
        "--duration",
        "1",
        "--out",
        str(out),
        "--no-progress",
        "--no-plots",
    ]
    assert cli.main(args) == 0
    summary = json.loads((out / "tune.json").read_text())
    assert summary["objective"]["references"] == {"no-velocity": "dsc-observer"}
    assert "`p_pos` / the `dsc-observer` reference's" in (out / "README.md").read_text()
    stored = json.loads((out / "reference.json").read_text())
    policy = resolve_policy(str(out))
    for seeds, which in ((list(SEEDS), "training"), (list(VALIDATION), "validation")):
        assert summary["reference"][which]["no-velocity"]["policy"] == "dsc-observer"
        result = score([policy], [scenario], seeds, tmp_path / f"score-{which}", duration=1.0, plots=False)
        row = next(r for r in result.aggregate() if r.policy == str(out))
        assert row.normalized_p_pos.value == pytest.approx(summary["best"][which]["score"], rel=1e-12)
        assert row.normalized_p_pos.value != pytest.approx(1.0, abs=1e-6)
        p_pos = {
            name: {r.seed: r.metrics["p_pos"] for r in result.episodes if r.policy == name}
            for name in ("dsc-observer", "dsc")
        }
        assert {r["policy"] for r in stored[which]["records"]} == {"dsc-observer"}
        assert {r["seed"]: r["metrics"]["p_pos"] for r in stored[which]["records"]} == pytest.approx(
            p_pos["dsc-observer"], rel=1e-12
        )
        # the DSC fails there: not the same
        assert all(p_pos["dsc-observer"][seed] < p_pos["dsc"][seed] for seed in seeds)
    # The same scenario normalised by dsc is another objective: refused, and with --overwrite its references recomputed.
    spec = tmp_path / "by-dsc" / "no-velocity.toml"
    spec.parent.mkdir()
    text = (
        scenario.path.read_text()
        .replace('reference = "dsc-observer"\n', 'reference = "dsc"\n')
        .replace('id = "FreeFloatingArmNoVelocity-v0"', 'id = ""')
    )
    assert tomllib.loads(text)["reference"] == "dsc"  # the track's would be dsc-observer: the spec says otherwise
    spec.write_text(text)
    again = [args[0], args[1], "--scenario", str(spec), *args[4:]]
    capsys.readouterr()
    assert cli.main(again) == 2
    assert "references differ from this command's" in capsys.readouterr().err
    assert cli.main([*again, "--overwrite", "--trials", "1"]) == 0
    records = json.loads((out / "reference.json").read_text())["training"]["records"]
    assert {r["policy"] for r in records} == {"dsc"} and all(r["metrics"]["failed"] for r in records)


def test_the_references_are_run_each_on_the_scenarios_it_normalises():
    task = EvalTask(
        {
            "uncertain": short().scenarios["uncertain"],
            "no-velocity": {**load_scenario("no-velocity").kwargs, "duration": 1.0},
        },
        SEEDS[:2],
        {"no-velocity": "dsc-observer"},
    )
    assert task.reference_map() == {"uncertain": "dsc", "no-velocity": "dsc-observer"}
    assert {(r.policy, r.scenario) for r in reference_records(task)} == {
        ("dsc", "uncertain"),
        ("dsc-observer", "no-velocity"),
    }
    with pytest.raises(ValueError, match="references must map scenarios of the task"):
        EvalTask(task.scenarios, SEEDS, {"paper": "dsc-observer"})


# ----------------------------------------------------------------------------------------------
# Resuming
def test_an_interrupted_study_resumes_to_the_same_trials_nothing_twice(tmp_path, monkeypatch):
    config, trials = load_baseline_config("computed-torque"), 12  # past TPE's 10 random start-up trials
    kwargs = {"duration": 0.5, "seeds": SEEDS[:2]}
    tune(config, [UNCERTAIN], tmp_path / "whole", settings(trials, **kwargs), plots=False)
    calls = {"n": 0}

    def flaky(*args):
        calls["n"] += 1
        if calls["n"] == 11:
            raise RuntimeError("killed")
        return evaluate(*args)

    monkeypatch.setattr(subject_module, "evaluate", flaky)
    with pytest.raises(EvaluationError, match="trial.s. 10 raised RuntimeError: killed"):
        tune(config, [UNCERTAIN], tmp_path / "cut", settings(trials, **kwargs), plots=False)
    assert states(load(tmp_path / "cut")) == [TrialState.COMPLETE] * 10 + [TrialState.RUNNING]  # as a kill leaves it
    monkeypatch.setattr(subject_module, "evaluate", evaluate)
    tune(config, [UNCERTAIN], tmp_path / "cut", settings(trials, **kwargs), plots=False)
    whole, cut = load(tmp_path / "whole"), load(tmp_path / "cut")
    assert states(cut) == [TrialState.COMPLETE] * 10 + [TrialState.FAIL] + [TrialState.COMPLETE] * 2
    assert cut.trials[11].params == cut.trials[10].params  # the unfinished trial, asked again
    done = [t for t in cut.trials if t.state == TrialState.COMPLETE]
    assert [t.params for t in done] == [t.params for t in whole.trials]  # the same study as without the interruption
    assert [t.value for t in done] == [t.value for t in whole.trials]
    assert done[0].params == {name: config.parameters()[name] for name in search_space(config)}  # trial 0: untuned
    assert len({tuple(t.params.values()) for t in done}) == trials
    tune(config, [UNCERTAIN], tmp_path / "cut", settings(trials, **kwargs), plots=False)  # complete: nothing to add
    assert len(load(tmp_path / "cut").trials) == trials + 1


# ----------------------------------------------------------------------------------------------
# Seeds and scenarios
@pytest.mark.parametrize(
    "seeds, validation, message",
    [
        ((5,), VALIDATION, "--seeds: seed 5 is a test seed"),
        ((20_000,), VALIDATION, "--seeds: seed 20000 is a validation seed"),
        (SEEDS, (10_000,), "--validation-seeds: seed 10000 is a training seed"),
        (SEEDS, (9_999,), "--validation-seeds: seed 9999 is a test seed"),
    ],
)
def test_seeds_of_the_wrong_split_are_refused(seeds, validation, message):
    with pytest.raises(ValueError, match=message):
        TuneSettings(seeds=seeds, validation_seeds=validation)


def test_the_command_refuses_test_seeds_and_deterministic_scenarios(tmp_path, capsys):
    base = ["tune", "computed-torque", "--trials", "1", "--out", str(tmp_path / "x"), "--no-progress"]
    assert cli.main([*base, "--seeds", "0-3"]) == 2
    assert "test seeds (0-9999) are for scoring only" in capsys.readouterr().err
    with pytest.raises(UsageError, match="'paper' draws nothing at random"):
        tune(load_baseline_config("computed-torque"), [load_scenario("paper")], tmp_path / "y", settings(1))
    assert not (tmp_path / "y").exists()


# ----------------------------------------------------------------------------------------------
# Ray
@pytest.mark.xdist_group("ray")
def test_a_trial_has_the_same_value_on_both_backends(ray_module):
    task = short(0.5, SEEDS[:2])
    reference = reference_records(task)
    parameters = {**load_baseline_config("computed-torque").parameters(), "kp": 40.0}
    here = evaluate("computed-torque", parameters, task, reference)
    with Runner("ray", 2) as runner:  # joins the module's Ray
        (there,) = run_all(runner, [(evaluate, ("computed-torque", parameters, task, reference))])
    assert {k: there[k] for k in ("score", "per_scenario", "mean_p_pos", "n_failed")} == {
        k: here[k] for k in ("score", "per_scenario", "mean_p_pos", "n_failed")
    }


@pytest.mark.xdist_group("ray")
def test_a_tiny_study_runs_through_a_local_ray(ray_module, tmp_path):
    config = load_baseline_config("computed-torque")
    result = tune(config, [UNCERTAIN], tmp_path, settings(4, 0.5, seeds=SEEDS[:2]), backend="ray", jobs=2, plots=False)
    assert states(load(tmp_path)) == [TrialState.COMPLETE] * 4
    assert result.summary["budget"]["trials"] == 4 and (tmp_path / "policy.toml").is_file()
    assert ray_module.is_initialized()  # the module's Ray, reused and left running
