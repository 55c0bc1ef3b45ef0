"""``ffarm score``: arguments, policies, episodes, resuming, workers, outputs.

Episodes here last 0.3-1 s (``--duration``); the fake policies below stand in for controllers
where the controller is not the point. They are imported by name (``test_scoring:ZERO``), also
by spawned worker processes, which inherit ``sys.path``.
"""

from __future__ import annotations

import csv
import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from ffarm import cli
from ffarm.control import BASELINE_NAMES
from ffarm.environments.registration import load_scenario, scenario_names
from ffarm.evaluation import metrics
from ffarm.evaluation.errors import UsageError
from ffarm.evaluation.rollout import make_env
from ffarm.evaluation.seeds import AUTO_SEEDS, parse_seeds, seeds_for
from ffarm.policies import sources as policies
from ffarm.policies.sources import available_policies, default_policies, resolve_policy
from ffarm.scoring import store

HERE = __name__  # the module name the fake policies are imported under


class ConstantPolicy:
    """A constant normalized action; counts the episodes it is reset for (in this process)."""

    resets = 0

    def __init__(self, action=(0.0, 0.0)) -> None:
        self.action = np.array(action, dtype=float)

    def reset(self) -> None:
        type(self).resets += 1

    def predict(self, observation, state=None, episode_start=None, deterministic=True):
        return self.action.copy(), state


ZERO = ConstantPolicy()


class JointPD:
    """Drives the joints to (-1.5, 1.5) rad with a PD law: its actions depend on the observation."""

    gain = 20.0  # V/rad

    def __init__(self, env) -> None:
        self.max_voltage = env.unwrapped.max_voltage

    def predict(self, observation, state=None, episode_start=None, deterministic=True):
        q, dq = observation["joint_pos"], observation["joint_vel"]
        volts = -self.gain * (q - np.array([-1.5, 1.5])) - 5.0 * dq
        return volts / self.max_voltage, state


def pd_factory(env, directory: Path, gain: float = 20.0) -> JointPD:
    """A ``policy.toml`` loader: ``factory(env, directory=..., **options)``."""
    assert (directory / "policy.toml").is_file()
    policy = JointPD(env)
    policy.gain = gain
    return policy


class NaNAfter:
    """Finite actions for ``steps`` steps, then NaN (a controller blowing up numerically)."""

    def __init__(self, steps: int = 10) -> None:
        self.steps, self.k = steps, 0

    def reset(self) -> None:
        self.k = 0

    def predict(self, observation, state=None, episode_start=None, deterministic=True):
        self.k += 1
        return np.full(2, np.nan if self.k > self.steps else 0.0), state


NAN_AFTER_10 = NaNAfter()


class Broken:
    def predict(self, observation, state=None, episode_start=None, deterministic=True):
        raise RuntimeError("boom")


BROKEN = Broken()


def score(tmp_path: Path, *args: str, out: str = "out") -> int:
    return cli.main(["score", "--out", str(tmp_path / out), "--no-progress", "--no-plots", "--workers", "1", *args])


def results(tmp_path: Path, out: str = "out") -> dict:
    return json.loads((tmp_path / out / "results.json").read_text())


# ----------------------------------------------------------------------------------------------
# Arguments
def test_parse_seeds():
    assert parse_seeds("5") == [5]  # a bare integer is one seed, as every item of a list
    assert parse_seeds("0") == [0]
    assert parse_seeds("0-4") == [0, 1, 2, 3, 4]
    assert parse_seeds("3,7,9001-9010") == [3, 7, *range(9001, 9011)]
    assert parse_seeds("7-7") == [7]
    assert parse_seeds("auto") is None
    for bad, message in [
        ("x", "not a seed"),
        ("5-3", "empty"),
        ("1,2,1", "more than once"),
        ("-3", "not a seed"),
        ("1.5", "not a seed"),
        ("", "not a seed"),
    ]:
        with pytest.raises(UsageError, match=message):
            parse_seeds(bad)


def test_deterministic_scenarios_run_once_and_every_ranked_one_on_the_auto_seeds():
    assert seeds_for(load_scenario("paper").kwargs, None) == [0]
    assert seeds_for(load_scenario("paper").kwargs, [4, 9]) == [4]  # every seed gives the same episode: once
    for name in ("paper-spread", "paper-disturbed", "uncertain", "tumbling", "figure8", "payload"):
        assert seeds_for(load_scenario(name).kwargs, None) == list(range(AUTO_SEEDS)), name
    assert seeds_for(load_scenario("uncertain").kwargs, [4, 9]) == [4, 9]


@pytest.mark.parametrize(
    ("args", "expected"),
    [
        (["--policies", "nope"], ["unknown policy 'nope'", "available:", "dsc", "zero", "module:attribute"]),
        (["--policies", "zero", "--scenarios", "nope"], ["unknown scenario 'nope'", "paper", "uncertain"]),
        (["--policies", "zero", "--seeds", "9-1"], ["--seeds", "empty"]),
        (["--policies", "zero", "--seeds", "two"], ["--seeds", "'two'"]),
        (["--policies", "zero", "--workers", "0"], ["--workers"]),
        (["--policies", "zero", "--duration", "-1"], ["--duration"]),
        (["--policies", "zero,zero"], ["policy 'zero' given more than once"]),
        (["--policies", "no/such/model.zip"], ["model file", "does not exist"]),
        (["--policies", "no_such_module_xyz:policy"], ["cannot import", "no_such_module_xyz"]),
        (["--policies", "zero", "--scenarios", "missing.toml"], ["missing.toml", "does not exist"]),
    ],
)
def test_bad_arguments_exit_2_with_a_clear_message(tmp_path, capsys, args, expected):
    assert score(tmp_path, *args) == 2
    err = capsys.readouterr().err
    for text in expected:
        assert text in err
    assert "Traceback" not in err


def test_list(capsys):
    assert cli.main(["score", "--list"]) == 0
    out = capsys.readouterr().out
    assert "dsc-conventional" in out and all(name in out for name in scenario_names())


# ----------------------------------------------------------------------------------------------
# Episodes and metrics
def test_metrics_match_the_environment_and_the_integration_rule():
    kwargs = {**load_scenario("paper").kwargs, "duration": 1.0}
    outcome = store.run_episode(resolve_policy(f"{HERE}:ZERO"), kwargs, seed=0)
    env = make_env(kwargs)
    obs, info = env.reset(seed=0)
    errors, velocity_errors, done = [info["tracking_error"]], [np.linalg.norm(obs["ee_vel"] - obs["target_vel"])], False
    while not done:
        obs, _, terminated, truncated, info = env.step(np.zeros(2))
        errors.append(info["tracking_error"])
        velocity_errors.append(np.linalg.norm(obs["ee_vel"] - obs["target_vel"]))
        done = terminated or truncated
    m = outcome.metrics
    assert outcome.steps == 100 and outcome.duration == pytest.approx(1.0)
    trapezoid = lambda e: 0.01 * (sum(e) - (e[0] + e[-1]) / 2)  # noqa: E731
    assert m["p_pos"] == pytest.approx(trapezoid(errors), rel=1e-12)
    assert m["p_velo"] == pytest.approx(trapezoid(velocity_errors), rel=1e-12)
    assert m["final_error"] == pytest.approx(errors[-1], rel=1e-12)
    assert m["max_voltage"] == 0.0 and m["energy"] == 0.0 and m["failed"] is False
    assert outcome.termination_reason is None


def test_metrics_measure_the_true_state_not_the_noisy_sensors():
    kwargs = {**load_scenario("paper").kwargs, "duration": 0.5}
    zero = resolve_policy(f"{HERE}:ZERO")  # its actions ignore the observation
    clean = store.run_episode(zero, kwargs, seed=3).metrics
    noisy = store.run_episode(zero, {**kwargs, "obs_noise": 0.05}, seed=3).metrics
    for key in ("p_pos", "p_velo", "l2_error", "final_error"):
        assert noisy[key] == pytest.approx(clean[key], rel=1e-9)


def test_a_non_finite_action_fails_the_episode_and_failures_rank_last(tmp_path):
    assert (
        score(
            tmp_path,
            "--policies",
            f"{HERE}:ZERO,{HERE}:NAN_AFTER_10",
            "--scenarios",
            "paper-spread",
            "--seeds",
            "0",
            "--duration",
            "1",
        )
        == 0
    )
    data = results(tmp_path)
    nan = next(e for e in data["episodes"] if e["policy"].endswith("NAN_AFTER_10"))
    zero = next(e for e in data["episodes"] if e["policy"].endswith("ZERO"))
    assert nan["metrics"]["failed"] is True and nan["termination_reason"] == "non-finite action"
    assert nan["steps"] == 10 and nan["duration"] == pytest.approx(0.1)
    # Its error continues at the 3 m bound over the 0.9 s it did not run (metrics.EpisodeSignals.scored).
    assert nan["metrics"]["p_pos"] > 3.0 * 0.9 > zero["metrics"]["p_pos"]
    assert data["tracks"]["state"]["ranking"][-1]["policy"] == f"{HERE}:NAN_AFTER_10"  # it ranks last
    # with or without the budget
    assert data["tracks"]["state"]["unconstrained"][-1]["policy"] == f"{HERE}:NAN_AFTER_10"


def test_an_episode_that_raises_exits_1_and_keeps_finished_episodes(tmp_path, capsys):
    code = score(tmp_path, "--policies", f"{HERE}:ZERO,{HERE}:BROKEN", "--scenarios", "paper", "--duration", "0.3")
    assert code == 1
    err = capsys.readouterr().err
    assert "BROKEN on paper, seed 0" in err and "RuntimeError: boom" in err
    assert (tmp_path / "out" / "episodes" / f"{HERE}_ZERO__paper__0.json").is_file()


# ----------------------------------------------------------------------------------------------
# Resuming and workers
def test_resume_skips_done_episodes_and_recomputes_changed_ones(tmp_path, capsys):
    args = ["--policies", f"dsc,{HERE}:ZERO", "--scenarios", "paper-spread,uncertain", "--duration", "0.3"]
    ConstantPolicy.resets = 0
    assert score(tmp_path, *args, "--seeds", "0-1") == 0
    assert ConstantPolicy.resets == 4
    first = results(tmp_path)
    episodes = tmp_path / "out" / "episodes"
    assert sorted(p.name for p in episodes.iterdir()) == sorted(
        f"{policy}__{s}__{seed}.{ext}"
        for policy in ("dsc", f"{HERE}_ZERO")
        for s in ("paper-spread", "uncertain")
        for seed in (0, 1)
        for ext in ("json", "npz")
    )

    assert score(tmp_path, *args, "--seeds", "0-1") == 0  # nothing to do
    assert ConstantPolicy.resets == 4
    assert results(tmp_path)["episodes"] == first["episodes"]
    assert "8 of 8 episodes already done" in capsys.readouterr().err

    assert score(tmp_path, *args, "--seeds", "0-2") == 0  # one more seed per scenario
    assert ConstantPolicy.resets == 6
    assert len(results(tmp_path)["episodes"]) == 12
    assert results(tmp_path)["episodes"][:2] == first["episodes"][:2]  # dsc's first seeds, read back

    assert score(tmp_path, *args, "--seeds", "0") == 0  # fewer: results cover what was asked, files stay
    assert ConstantPolicy.resets == 6
    assert [(e["policy"], e["scenario"], e["seed"]) for e in results(tmp_path)["episodes"]] == [
        (p, s, 0) for p in ("dsc", f"{HERE}:ZERO") for s in ("paper-spread", "uncertain")
    ]
    assert len(list(episodes.glob("*.json"))) == 12

    changed = [*args[:-1], "0.4", "--seeds", "0-1"]  # another horizon: every episode is stale
    assert score(tmp_path, *changed) == 0
    assert ConstantPolicy.resets == 10
    assert "recomputing 8 episode(s)" in capsys.readouterr().err
    assert not list(episodes.glob(".*tmp"))  # atomic writes leave no temporary file


def test_the_code_fingerprint_covers_the_library_not_the_commands(monkeypatch):
    files = {path.relative_to(store.PACKAGE_ROOT).as_posix() for path in store.fingerprint_files()}
    for module in (
        "physics/kernels.py",
        "control/dsc.py",
        "environments/arm.py",
        "learning/residual.py",
        "evaluation/rollout.py",
        "evaluation/batched.py",
        "evaluation/metrics.py",
        "files.py",
    ):
        assert module in files
    assert not [name for name in files if name.split("/")[0] in ("cli", "paper", "speed")]
    assert "scoring/ranking.py" not in files and "scoring/report.py" not in files  # summaries change no episode
    before = store.code_fingerprint.__wrapped__()
    kernels = store.PACKAGE_ROOT / "physics" / "kernels.py"
    read = Path.read_bytes
    monkeypatch.setattr(Path, "read_bytes", lambda self: read(self) + (b"# changed" if self == kernels else b""))
    assert store.code_fingerprint.__wrapped__() != before  # a change in the simulator invalidates stored episodes


def test_results_do_not_depend_on_the_worker_count(tmp_path):
    args = [
        "--policies",
        f"dsc,{HERE}:JointPD",
        "--scenarios",
        "uncertain,paper-disturbed",
        "--seeds",
        "0-1",
        "--duration",
        "1",
    ]
    assert score(tmp_path, *args, out="one") == 0
    assert (
        cli.main(["score", "--out", str(tmp_path / "two"), "--no-progress", "--no-plots", "--workers", "2", *args]) == 0
    )
    one, two = results(tmp_path, "one"), results(tmp_path, "two")
    assert one["episodes"] == two["episodes"] and one["aggregates"] == two["aggregates"]
    seeds = [e["metrics"]["p_pos"] for e in one["episodes"] if e["scenario"] == "uncertain" and e["policy"] == "dsc"]
    assert seeds[0] != seeds[1]  # the seeds matter on the randomized scenario


# ----------------------------------------------------------------------------------------------
# Outputs
def test_outputs(tmp_path, capsys, monkeypatch):
    monkeypatch.setenv("COLUMNS", "200")  # wide enough for the whole table (tests/test_score_faults.py: a narrow one)
    spec = tmp_path / "slow-circle.toml"
    spec.write_text((load_scenario("paper-spread").path.read_text()).replace("omega = 1.0", "omega = 0.5"))
    assert (
        cli.main(
            [
                "score",
                "--out",
                str(tmp_path / "out"),
                "--no-progress",
                "--workers",
                "1",
                "--duration",
                "0.5",
                "--policies",
                f"zero,{HERE}:JointPD",
                "--scenarios",
                f"paper,{spec}",
                "--seeds",
                "0,5",
            ]
        )
        == 0
    )
    table = capsys.readouterr().out
    assert "Rank" in table and "slow-circle" in table and "zero" in table
    out = tmp_path / "out"
    data = results(tmp_path)
    assert data["ffarm_version"] and data["seeds"] == {"paper": [0], "slow-circle": [0, 5]}  # paper: once
    assert data["scenarios"]["paper"]["path"] == "envs/paper.toml"
    assert data["scenarios"]["slow-circle"]["env"]["trajectory"]["omega"] == 0.5
    assert data["scenarios"]["slow-circle"]["env"]["duration"] == 0.5
    assert [p["name"] for p in data["policies"]] == ["zero", f"{HERE}:JointPD", "dsc"]  # dsc: the ranking's reference
    assert len(data["episodes"]) == 9
    for episode in data["episodes"]:
        assert {"policy", "scenario", "seed", "metrics"} <= set(episode)
        assert tuple(episode["metrics"]) == metrics.METRIC_KEYS
    assert len(data["aggregates"]) == 6
    agg = data["aggregates"][0]
    assert {"policy", "scenario", "rank", "failure_rate", "metrics"} <= set(agg)
    assert set(agg["metrics"]["p_pos"]) == {"mean", "ci95", "cvar10", "n"}
    assert sorted(row["rank"] for row in data["tracks"]["state"]["unconstrained"]) == [1, 2, 3]
    assert data["tracks"]["state"]["scenarios"] == ["slow-circle"] and data["tracks"]["state"][
        "unranked_scenarios"
    ] == ["paper"]
    assert json.loads((out / "leaderboard.json").read_text())["tracks"] == data["tracks"]
    with open(out / "results.csv") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 9 and float(rows[0]["p_pos"]) == data["episodes"][0]["metrics"]["p_pos"]
    board = (out / "leaderboard.md").read_text()
    assert "| Rank | Policy | slow-circle | paper case (unranked) |" in board and "## slow-circle" in board
    for png in ("error_vs_time.png", "trajectories.png"):
        assert (out / png).read_bytes()[:4] == b"\x89PNG"
    with np.load(out / "episodes" / "zero__paper__0.npz") as series:
        assert series["time"][0] == 0.0 and series["position_error"].shape == series["time"].shape
        assert series["ee_pos"].shape == (len(series["time"]), 2)


# ----------------------------------------------------------------------------------------------
# Policy sources
@pytest.fixture(scope="module")
def sac_zip(tmp_path_factory) -> Path:
    pytest.importorskip("stable_baselines3")
    from stable_baselines3 import SAC

    from ffarm.environments.wrappers import FlatObservation

    env = FlatObservation(make_env({"duration": 0.1}))
    path = tmp_path_factory.mktemp("sb3") / "sac.zip"
    SAC("MlpPolicy", env, buffer_size=10, learning_starts=0, seed=0, device="cpu").save(path)
    return path


def test_sb3_model_files(tmp_path, sac_zip):
    source = resolve_policy(str(sac_zip))
    assert (source.kind, source.algorithm) == ("sb3", "SAC")  # detected from the file
    assert resolve_policy(f"sac:{sac_zip}").algorithm == "SAC"
    assert score(tmp_path, "--policies", f"{sac_zip},SAC:{sac_zip}", "--scenarios", "paper", "--duration", "0.3") == 0
    first, second, _ = results(tmp_path)["episodes"]  # and the reference dsc
    assert first["metrics"] == second["metrics"]  # deterministic; the flat view was chosen from the model
    with pytest.raises(UsageError, match="unknown Stable-Baselines3 algorithm"):
        resolve_policy(f"NOPE:{sac_zip}")


def test_registered_policy_folders(tmp_path, sac_zip, monkeypatch, capsys):
    folder = tmp_path / "baselines" / "my-sac"
    folder.mkdir(parents=True)
    shutil.copy(sac_zip, folder / "model.zip")
    (folder / "policy.toml").write_text(
        'description = "test"\nmodel = "model.zip"\n[[wrappers]]\ntarget = "ffarm.environments.wrappers:FlatObservation"\n'
    )
    missing = tmp_path / "baselines" / "not-trained"
    missing.mkdir()
    (missing / "policy.toml").write_text('model = "model.zip"\n')
    factory = tmp_path / "baselines" / "pd"
    factory.mkdir()
    (factory / "policy.toml").write_text(f'loader = "{HERE}:pd_factory"\n[options]\ngain = 30.0\n')

    # Any folder path works; a missing model asked for explicitly is an error.
    assert resolve_policy(str(folder)).kind == "registered"
    assert score(tmp_path, "--policies", str(missing)) == 2
    assert "model file" in capsys.readouterr().err

    # Registered in baselines/: by name, and by default, where a missing model is skipped with a warning.
    monkeypatch.setattr(
        policies,
        "registered_policies",
        lambda: {p.parent.name: p for p in sorted((tmp_path / "baselines").glob("*/policy.toml"))},
    )
    assert "my-sac" in available_policies()
    assert score(tmp_path, "--policies", "not-trained") == 2
    defaults = [s.name for s in default_policies(warn=lambda message: print(message))]
    assert defaults == [*BASELINE_NAMES, "my-sac", "pd"]
    assert "skipping" in capsys.readouterr().out
    assert score(tmp_path, "--policies", "my-sac,pd", "--scenarios", "paper", "--duration", "0.3") == 0
    assert [e["policy"] for e in results(tmp_path)["episodes"]] == ["my-sac", "pd", "dsc"]
    policy, _ = resolve_policy("pd").build(make_env({"duration": 0.1}))
    assert policy.gain == 30.0


def zero_factory(env, directory: Path) -> ConstantPolicy:
    return ConstantPolicy()


def test_a_policy_file_with_the_residual_wrapper(tmp_path):
    # A zero residual on the DSC must score exactly as the DSC alone (ffarm.learning.residual's contract).
    folder = tmp_path / "residual-zero"
    folder.mkdir()
    (folder / "policy.toml").write_text(
        f'loader = "{HERE}:zero_factory"\n[[wrappers]]\ntarget = "ffarm.learning.residual:ResidualWrapper"\n'
        'kwargs = { base = "dsc", scale = 20.0, include_base_action = true }\n'
    )
    assert (
        score(
            tmp_path,
            "--policies",
            f"dsc,{folder}",
            "--scenarios",
            "paper-disturbed",
            "--seeds",
            "0",
            "--duration",
            "0.5",
        )
        == 0
    )
    alone, residual = results(tmp_path)["episodes"]
    assert residual["metrics"] == alone["metrics"] and alone["metrics"]["max_voltage"] > 0


def test_the_script(tmp_path):
    script = Path(__file__).resolve().parents[1] / "scripts" / "score.py"
    args = [sys.executable, str(script), "--out", str(tmp_path / "out"), "--no-progress", "--no-plots"]
    done = subprocess.run(
        [*args, "--policies", "zero", "--scenarios", "paper", "--duration", "0.2"], capture_output=True, text=True
    )
    assert done.returncode == 0, done.stderr
    assert "zero" in done.stdout and (tmp_path / "out" / "leaderboard.md").is_file()


def test_module_attribute_policies():
    assert resolve_policy(f"{HERE}:ZERO").kind == "object"
    env = make_env({"duration": 0.1})
    policy, wrapped = resolve_policy(f"{HERE}:JointPD").build(env)  # a class: called with the env
    assert isinstance(policy, JointPD) and wrapped is env
    with pytest.raises(UsageError, match="unknown policy"):
        resolve_policy("nope")
