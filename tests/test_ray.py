"""Ray as the scale-out engine: ``ffarm score --backend ray`` equals the local backend and resumes
like it; a training sweep (``ffarm train --seeds``) on Ray equals single runs, skips finished
runs and resumes interrupted ones; the sweep's arguments; clear errors without Ray or a cluster.

The Ray tests share one local 2-CPU Ray (one xdist group, so one Ray at a time on the machine);
episodes last 1 s and training runs a few hundred steps.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest

from ffarm import cli, jobs
from ffarm.files import data_dir
from ffarm.learning.hyperparams import TrainConfig, TrainingError
from ffarm.learning.sweep import expand, parse_sweep

SUITE = [
    "--policies",
    "dsc,computed-torque",
    "--scenarios",
    "uncertain,paper-disturbed",
    "--duration",
    "1",
    "--no-progress",
    "--no-plots",
]
# A tiny SAC run: a 1-s training horizon, a short warm-up, evaluations only at the start and the end.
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
RECORD_KEYS = ("policy", "scenario", "seed", "metrics", "steps", "duration", "termination_reason", "config_hash")


def score(out: Path, *args: str) -> int:
    return cli.main(["score", "--out", str(out), *SUITE, *args])


def episode_files(out: Path) -> dict[str, tuple[bytes, int]]:
    """Every episode file's bytes and modification time (ns)."""
    return {p.name: (p.read_bytes(), p.stat().st_mtime_ns) for p in sorted((out / "episodes").iterdir())}


def records(out: Path) -> dict[str, dict]:
    """The episode records, without what depends on the run (wall time, batch size)."""
    return {p.name: {k: json.loads(p.read_text())[k] for k in RECORD_KEYS} for p in (out / "episodes").glob("*.json")}


@pytest.fixture(scope="module")
def local_scores(tmp_path_factory) -> Path:
    """The small suite (2 policies x 2 scenarios x test seeds 0-2) on the local backend."""
    out = tmp_path_factory.mktemp("local")
    assert score(out, "--seeds", "0-2", "--workers", "1") == 0
    return out


# ----------------------------------------------------------------------------------------------
# ffarm score --backend ray
@pytest.mark.xdist_group("ray")
def test_ray_scores_equal_the_local_backend(ray_module, local_scores, tmp_path):
    assert score(tmp_path, "--seeds", "0-2", "--backend", "ray") == 0
    assert len(records(tmp_path)) == 12 and records(tmp_path) == records(local_scores)
    ray_results, local = (json.loads((out / "results.json").read_text()) for out in (tmp_path, local_scores))
    assert ray_results["episodes"] == local["episodes"] and ray_results["aggregates"] == local["aggregates"]
    uncertain = [
        e["metrics"]["p_pos"] for e in local["episodes"] if e["scenario"] == "uncertain" and e["policy"] == "dsc"
    ]
    assert len(set(uncertain)) == 3  # the seeds matter: equal results are not equal by accident


@pytest.mark.xdist_group("ray")
def test_an_interrupted_ray_run_resumes_recomputing_and_duplicating_nothing(
    ray_module, local_scores, tmp_path, monkeypatch, capsys
):
    finish = jobs.Progress.finish

    def interrupt_after_the_first(self, key, size):  # Ctrl-C as soon as the first batch is written
        finish(self, key, size)
        raise KeyboardInterrupt

    monkeypatch.setattr(jobs.Progress, "finish", interrupt_after_the_first)
    assert score(tmp_path, "--seeds", "0-2", "--backend", "ray") == 130
    kept = episode_files(tmp_path)  # the first batch: one policy's 6 episodes (its two scenarios share a batch)
    assert len(kept) == 12 and records(tmp_path) == {name: records(local_scores)[name] for name in records(tmp_path)}
    monkeypatch.setattr(jobs.Progress, "finish", finish)
    assert score(tmp_path, "--seeds", "0-2", "--backend", "ray") == 0
    assert "resuming: 6 of 12 episodes already done" in capsys.readouterr().err
    after = episode_files(tmp_path)
    assert {name: after[name] for name in kept} == kept  # not one file of the interrupted run rewritten
    assert len(after) == 24 and not list((tmp_path / "episodes").glob(".*"))  # no duplicate, no temporary file
    assert records(tmp_path) == records(local_scores)


def test_ray_and_address_errors_are_clear(tmp_path, monkeypatch, capsys):
    cases = {
        ("--backend", "ray", "--address", "nohost"): "--address must be auto, host:port or ray://host:port",
        ("--backend", "ray", "--address", "127.0.0.1:1"): "--address 127.0.0.1:1: no Ray cluster answers there",
        ("--address", "auto"): "--address needs --backend ray",
    }
    for args, message in cases.items():
        assert score(tmp_path / "out", "--seeds", "0", *args) == 2, args
        assert message in capsys.readouterr().err
    monkeypatch.setitem(sys.modules, "ray", None)  # as if Ray were not installed
    assert score(tmp_path / "out", "--seeds", "0", "--backend", "ray") == 2
    err = capsys.readouterr().err
    assert "the ray backend needs Ray" in err and "install it with pip install 'ffarm[ray]'" in err
    assert (
        cli.main(["train", "--seeds", "0-1", "--backend", "ray", "--out", str(tmp_path / "runs"), "--no-progress"]) == 2
    )
    assert "install it with pip install 'ffarm[ray]'" in capsys.readouterr().err
    # the folder's marker is no result
    ran = [p for p in (tmp_path / "out").rglob("*.json") if p.name != ".ffarm-out.json"]
    assert not ran and not (tmp_path / "runs").exists()  # nothing ran


# ----------------------------------------------------------------------------------------------
# Training sweeps
def test_sweep_values_are_toml_and_every_combination_gets_every_seed(tmp_path):
    sweeps = parse_sweep(
        ["learning_rate=1e-3,3e-4", "policy_kwargs.net_arch=[64,64],[256,256]", "vec_env=dummy,native"]
    )
    assert sweeps == [
        ("learning_rate", [1e-3, 3e-4]),
        ("policy_kwargs.net_arch", [[64, 64], [256, 256]]),
        ("vec_env", ["dummy", "native"]),
    ]
    base = TrainConfig(out=str(tmp_path), overrides=["gamma=0.9"])
    runs = expand(base, [0, 7], sweeps[:2])
    assert len(runs) == 8 and len({run.config.out for run in runs}) == 8
    assert runs[0].name == "learning_rate=0.001__policy_kwargs.net_arch=64-64/seed-0" and runs[1].name.endswith(
        "/seed-7"
    )
    assert runs[-1].config.overrides == ["gamma=0.9", "learning_rate=0.0003", "policy_kwargs.net_arch=[256, 256]"]
    assert [run.config.seed for run in runs[:2]] == [0, 7] and runs[-1].values["learning_rate"] == 3e-4
    assert [run.name for run in expand(base, [3])] == ["seed-3"]
    for items, message in (
        (["learning_rate"], "--sweep takes KEY=V1,V2"),
        (["gamma=0.9,0.9"], "more than once in"),
        (["gamma=0.9", "gamma=0.99"], "--sweep gamma given more than once"),
    ):
        with pytest.raises(TrainingError, match=message):
            parse_sweep(items)
    with pytest.raises(TrainingError, match="--work-dir is one run's"):
        expand(TrainConfig(out=str(tmp_path), work_dir=str(tmp_path / "w")), [0])


@pytest.fixture(scope="module")
def short_scenario(tmp_path_factory) -> str:
    """The uncertain scenario with a 1-s horizon (evaluations use the scenario's horizon)."""
    text = (data_dir("envs") / "uncertain.toml").read_text()
    path = tmp_path_factory.mktemp("scenario") / "uncertain-short.toml"
    path.write_text(
        text.replace("duration = 30.0", "duration = 1.0").replace('id = "FreeFloatingArmUncertain-v0"', 'id = ""')
    )
    return str(path)


def parameters(path: Path) -> dict[str, np.ndarray]:
    import stable_baselines3

    model = stable_baselines3.SAC.load(path, device="cpu")
    return {k: v.detach().numpy().copy() for k, v in model.policy.state_dict().items()}


@pytest.mark.xdist_group("ray")
def test_a_two_seed_sweep_on_ray_equals_single_runs_and_resumes(ray_module, short_scenario, tmp_path, capsys):
    pytest.importorskip("stable_baselines3")
    from ffarm.learning import training

    sweep = [
        "train",
        "--scenario",
        short_scenario,
        "--timesteps",
        "200",
        "--out",
        str(tmp_path / "sweep"),
        "--no-progress",
        *(word for item in TINY for word in ("--set", item)),
    ]
    assert cli.main([*sweep, "--seeds", "0-1", "--backend", "ray"]) == 0
    runs = [tmp_path / "sweep" / f"seed-{s}" for s in (0, 1)]
    alone = training.train(
        TrainConfig(
            scenario=short_scenario, timesteps=200, seed=1, out=str(tmp_path / "alone"), overrides=TINY, progress=False
        ),
        log=lambda message: None,
    )
    there, here = parameters(runs[1] / "model.zip"), parameters(alone.model_path)
    assert there.keys() == here.keys() and all(np.array_equal(there[k], here[k]) for k in here)
    assert any(not np.array_equal(parameters(runs[0] / "model.zip")[k], here[k]) for k in here)  # the seed matters
    meta = [json.loads((run / "metadata.json").read_text()) for run in runs]
    assert [m["status"] for m in meta] == ["finished"] * 2 and meta[1]["final_evaluation"]["p_pos"] == alone.metadata[
        "final_evaluation"
    ]["p_pos"]
    assert "--seed 1 " in meta[1]["command"] and "--seeds" not in meta[1]["command"]  # the single run that repeats it
    summary = json.loads((tmp_path / "sweep" / "sweep.json").read_text())
    assert [(r["name"], r["status"], r["timesteps"]) for r in summary["runs"]] == [
        ("seed-0", "finished", 200),
        ("seed-1", "finished", 200),
    ]

    # A rerun skips the finished runs: not one file changes.
    stamps = {p: p.stat().st_mtime_ns for run in runs for p in run.rglob("*")}
    capsys.readouterr()
    assert cli.main([*sweep, "--seeds", "0-1", "--backend", "ray"]) == 0
    assert "2 finished already, 0 to run" in capsys.readouterr().err
    assert {p: p.stat().st_mtime_ns for run in runs for p in run.rglob("*")} == stamps

    # Seed 0 as if interrupted after its 100-step checkpoint: the rerun resumes it there, and only it.
    checkpoints = runs[0] / "work" / "checkpoints"
    for name in ("model_200_steps.zip", "model_replay_buffer_200_steps.pkl"):
        (checkpoints / name).unlink()
    (runs[0] / "model.zip").unlink()
    (runs[0] / "metadata.json").write_text(json.dumps({**meta[0], "status": "interrupted", "timesteps": 100}))
    assert cli.main([*sweep, "--seeds", "0-1", "--backend", "ray"]) == 0
    resumed = json.loads((runs[0] / "metadata.json").read_text())
    assert resumed["status"] == "finished" and resumed["segments"][-1]["from_timestep"] == 100
    assert (runs[0] / "model.zip").is_file() and (runs[1] / "model.zip").stat().st_mtime_ns == stamps[
        runs[1] / "model.zip"
    ]


def test_a_sweep_folder_holding_another_run_is_refused(short_scenario, tmp_path, capsys):
    pytest.importorskip("stable_baselines3")
    run = tmp_path / "seed-0"
    run.mkdir()
    (run / "metadata.json").write_text(
        json.dumps({"command": "ffarm train --seed 0 --timesteps 5", "status": "finished"})
    )
    argv = ["train", "--scenario", short_scenario, "--seeds", "0", "--out", str(tmp_path), "--no-progress"]
    assert cli.main(argv) == 2
    assert "seed-0 hold(s) a run of another command" in capsys.readouterr().err
    assert cli.main(["train", "--seed", "0", "--backend", "ray", "--out", str(tmp_path / "x")]) == 2
    assert "--backend and --address are for a sweep" in capsys.readouterr().err


def test_a_node_without_the_drivers_disk_trains_in_scratch_and_returns_the_files(short_scenario, tmp_path, monkeypatch):
    pytest.importorskip("stable_baselines3")
    from ffarm.learning import sweep

    monkeypatch.setattr(sweep, "scratch_dir", lambda out: tmp_path / "node" / Path(out).name)
    (run,) = expand(
        TrainConfig(scenario=short_scenario, timesteps=200, out=str(tmp_path / "driver"), overrides=TINY), [2]
    )
    # The driver's sweep.json is not on this "node": it cannot find the token, so it trains in its scratch folder.
    outcome = sweep.run_one(run.config, sweep_file=str(tmp_path / "driver" / sweep.SWEEP_FILE), token="t")
    assert outcome.status == "finished" and not (tmp_path / "driver").exists()
    assert (tmp_path / "node" / "seed-2" / "work" / "checkpoints" / "model_200_steps.zip").is_file()
    sweep._store(run, outcome)  # the driver writes what the task returned
    for name, data in outcome.files.items():
        assert (
            (tmp_path / "driver" / "seed-2" / name).read_bytes()
            == data
            == (tmp_path / "node" / "seed-2" / name).read_bytes()
        )
    assert set(outcome.files) == {"model.zip", "policy.toml", "metadata.json", "evaluations.json", "training_curve.png"}
