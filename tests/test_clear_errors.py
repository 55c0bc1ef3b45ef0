"""The issue's tracebacks and unclear messages, each now a one-line error naming the file or the
option (exit 2; 1 for a run-time failure), with nothing lost: a study keeps its trials and its
files, a score store its episodes."""

from __future__ import annotations

import json

import pytest

from ffarm import cli
from ffarm.environments.config import EnvConfig

pytest.importorskip("optuna")
import optuna

TUNE = [
    "tune",
    "computed-torque",
    "--trials",
    "1",
    "--seeds",
    "10000",
    "--validation-seeds",
    "20000",
    "--duration",
    "0.5",
    "--no-progress",
    "--no-plots",
]


def one_line_error(err: str, text: str) -> None:
    assert f"error: {text}" in err and "Traceback" not in err, err


@pytest.mark.parametrize("damage", ["garbage", "truncated"])
def test_a_damaged_study_db_is_refused_naming_it_and_left_as_it_was(tmp_path, capsys, damage):
    out = tmp_path / "t"
    out.mkdir()
    path = out / "study.db"
    if damage == "garbage":
        path.write_bytes(b"not a database " * 200)
    else:
        study = optuna.create_study(storage=f"sqlite:///{path}", study_name="ffarm-tune")
        study.optimize(lambda trial: trial.suggest_float("x", 0, 1), n_trials=3)
        path.write_bytes(path.read_bytes()[: path.stat().st_size // 2])
    before = path.read_bytes()
    assert cli.main([*TUNE, "--out", str(out)]) == 2
    one_line_error(capsys.readouterr().err, f"--out {out}: {path} is not a readable SQLite study")
    assert path.read_bytes() == before


def test_an_empty_study_db_beside_a_tune_json_is_refused_not_restarted(tmp_path, capsys):
    """The issue: a zero-byte study.db silently started a new study and replaced tune.json."""
    out = tmp_path / "t"
    out.mkdir()
    (out / "study.db").write_bytes(b"")
    (out / "tune.json").write_text('{"best": "of 200 trials"}\n')
    assert cli.main([*TUNE, "--out", str(out)]) == 2
    one_line_error(
        capsys.readouterr().err, f"--out {out}: {out / 'study.db'} is empty, but tune.json says a study ran here"
    )
    assert (out / "tune.json").read_text() == '{"best": "of 200 trials"}\n'


def test_an_out_below_a_file_is_one_line(tmp_path, capsys):
    (tmp_path / "file").write_text("")
    assert cli.main([*TUNE, "--out", str(tmp_path / "file" / "t")]) == 2
    one_line_error(capsys.readouterr().err, f"--out {tmp_path / 'file' / 't'} cannot be written: Not a directory")


def test_a_study_that_cannot_be_written_keeps_its_trials(tmp_path, capsys, monkeypatch):
    """A full disk under optuna's storage (StorageInternalError): exit 1, one line, the finished trials kept."""
    from ffarm.tuning import study as study_module

    tell, told = study_module._tell, []

    def full_after_one(study, trial, result):
        if told:
            raise optuna.exceptions.StorageInternalError("(sqlite3.OperationalError) database or disk is full")
        told.append(trial.number)
        tell(study, trial, result)

    monkeypatch.setattr(study_module, "_tell", full_after_one)
    out = tmp_path / "t"
    assert cli.main([*TUNE, "--trials", "3", "--out", str(out)]) == 1
    one_line_error(
        capsys.readouterr().err, f"cannot write {out}/study.db: (sqlite3.OperationalError) database or disk is full"
    )
    kept = optuna.load_study(study_name="ffarm-tune", storage=f"sqlite:///{out / 'study.db'}")
    assert [t.number for t in kept.trials if t.state == optuna.trial.TrialState.COMPLETE] == told == [0]


@pytest.mark.parametrize("content", ["[]", "null"])
def test_a_malformed_reference_json_is_recomputed(tmp_path, content):
    out = tmp_path / "t"
    assert cli.main([*TUNE, "--out", str(out)]) == 0
    (out / "reference.json").write_text(content)
    assert cli.main([*TUNE, "--out", str(out)]) == 0
    assert set(json.loads((out / "reference.json").read_text())) == {"training", "validation"}


def test_a_self_referencing_mixture_is_one_line(tmp_path, capsys):
    spec = tmp_path / "self.toml"
    spec.write_text('description = "x"\n[[mixture.member]]\nscenario = "self.toml"\nweight = 1.0\n')
    assert cli.main(["check-task", str(spec)]) == 2
    one_line_error(
        capsys.readouterr().err,
        f"scenario spec {spec}: [[mixture.member]] 0: scenario spec {spec}: its "
        f"mixture members lead back to itself ({spec} -> {spec})",
    )


def test_mixture_weights_whose_sum_overflows_are_refused(tmp_path, capsys):
    with pytest.raises(ValueError, match="mixture weights must have a finite sum"):
        EnvConfig(mixture=[{"weight": 1e308}, {"weight": 1e308}])
    spec = tmp_path / "huge.toml"
    spec.write_text(
        'description = "x"\n'
        + "".join(f'[[mixture.member]]\nscenario = "{name}"\nweight = 1e308\n' for name in ("paper", "uncertain"))
    )
    assert cli.main(["check-task", str(spec)]) == 2
    one_line_error(capsys.readouterr().err, "scenario spec")


def test_a_duration_too_short_for_a_scenario_names_the_option(tmp_path, capsys):
    """The issue: ffarm score --duration 5 (the help's 'for quick checks') stopped on the payload's capture_time."""
    assert cli.main(["score", "--duration", "5", "--scenarios", "paper,payload", "--out", str(tmp_path / "o")]) == 2
    one_line_error(capsys.readouterr().err, "--duration 5 does not fit scenario 'payload' (payload capture_time")


def test_seeds_options_are_named_and_checked(tmp_path, capsys):
    assert cli.main(["seeds", str(tmp_path), "--validation-seeds", ""]) == 2
    one_line_error(capsys.readouterr().err, "--validation-seeds: '' is not a seed")
    assert cli.main(["seeds", str(tmp_path), "--workers", "0"]) == 2
    one_line_error(capsys.readouterr().err, "--workers must be at least 1, got 0")


def test_a_dying_ray_at_address_auto_is_one_line(tmp_path, capsys, monkeypatch):
    ray = pytest.importorskip("ray")
    if ray.is_initialized():
        pytest.skip("a Ray of another test is running in this process")

    def died(**kwargs):
        raise ray.exceptions.LocalRayletDiedError()

    monkeypatch.setattr(ray, "init", died)
    assert (
        cli.main(
            [
                "score",
                "--backend",
                "ray",
                "--address",
                "auto",
                "--policies",
                "zero",
                "--scenarios",
                "paper",
                "--duration",
                "0.5",
                "--no-progress",
                "--out",
                str(tmp_path / "o"),
            ]
        )
        == 2
    )
    one_line_error(capsys.readouterr().err, "--address auto: Ray could not connect (LocalRayletDiedError")
