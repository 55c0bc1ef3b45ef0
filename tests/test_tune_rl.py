"""``ffarm tune rl:<algo>``: a tiny PPO study scores as it said, resumes after an interrupted trial without
counting it twice, and refuses bad ``[residual.ppo.search]`` tables.

Tiny: a 0.5-s scenario, 2 environments, a 16-16 network, 256 agent steps per trial, 2 seeds.
"""

from __future__ import annotations

import json
import tomllib
from pathlib import Path

import optuna
import pytest
from optuna.trial import TrialState

pytest.importorskip("stable_baselines3")

from ffarm import cli
from ffarm.environments.registration import load_scenario
from ffarm.evaluation.errors import UsageError
from ffarm.files import data_dir
from ffarm.learning import training
from ffarm.policies.sources import resolve_policy
from ffarm.scoring.pipeline import score
from ffarm.tuning.rl import RLSubject
from ffarm.tuning.storage import STUDY_FILE, STUDY_NAME

TABLE = """
[residual.ppo]
n_timesteps = 1_000_000
n_envs = 2
vec_env = "native"
residual_target = "velocity"
residual_scale = 0.5
include_time = true
fade_out = [0.2, 0.4]
action_repeat = 5
zero_init = true
log_std_init = -1.5
residual_penalty = 0.1
eval_freq = 64
n_eval_episodes = 1
checkpoint_freq = 64
policy = "MlpPolicy"
learning_rate = 3e-4
n_steps = 32
batch_size = 32
n_epochs = 2
gamma = 0.98
policy_kwargs = { net_arch = [16, 16] }
env = { duration = 0.5, voltage_weight = 1.0 }
"""
SEARCH = """
[residual.ppo.search]
learning_rate = { low = 1e-4, high = 3e-3, log = true }
n_steps = { choices = [16, 32] }
n_epochs = { low = 1, high = 3 }
"""
SEEDS, VALIDATION = [10_000, 10_001], [20_000, 20_001]


@pytest.fixture(scope="module")
def files(tmp_path_factory) -> dict[str, str]:
    """The tiny hyperparameter file and the uncertain scenario with a 0.5-s horizon."""
    folder = tmp_path_factory.mktemp("rl")
    (folder / "hyperparams.toml").write_text(TABLE + SEARCH)
    text = (data_dir("envs") / "uncertain.toml").read_text()
    assert "duration = 30.0" in text
    (folder / "short.toml").write_text(
        text.replace("duration = 30.0", "duration = 0.5").replace('id = "FreeFloatingArmUncertain-v0"', 'id = ""')
    )
    return {"hyperparams": str(folder / "hyperparams.toml"), "scenario": str(folder / "short.toml")}


def command(files: dict[str, str], out: Path) -> list[str]:
    return [
        "tune",
        "rl:ppo",
        "--hyperparams",
        files["hyperparams"],
        "--scenario",
        files["scenario"],
        "--trials",
        "2",
        "--timesteps",
        "256",
        "--seeds",
        "10000-10001",
        "--validation-seeds",
        "20000-20001",
        "--out",
        str(out),
        "--no-progress",
        "--no-plots",
    ]


def load(out: Path) -> optuna.Study:
    return optuna.load_study(study_name=STUDY_NAME, storage=f"sqlite:///{out / STUDY_FILE}")


@pytest.fixture(scope="module")
def whole(files, tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("whole") / "study"
    assert cli.main(command(files, out)) == 0
    return out


def test_a_tiny_rl_study_writes_a_folder_that_scores_as_its_objective_said(whole, files, tmp_path):
    summary = json.loads((whole / "tune.json").read_text())
    assert {"policy.toml", "model.zip", "tune.json", "README.md", STUDY_FILE} <= {p.name for p in whole.iterdir()}
    assert sorted(p.name for p in (whole / "trials").iterdir()) == ["0", "1"]
    best = whole / "trials" / str(summary["best"]["trial"])
    assert (whole / "model.zip").read_bytes() == (best / "model.zip").read_bytes()  # the best trial's final model
    scenario = load_scenario(files["scenario"])
    policy = resolve_policy(str(whole))
    for seeds, which in ((SEEDS, "training"), (VALIDATION, "validation")):
        result = score([policy], [scenario], seeds, tmp_path / which, plots=False)
        row = next(r for r in result.aggregate() if r.policy == str(whole))
        assert row.normalized_p_pos.value == pytest.approx(summary["best"][which]["score"], rel=1e-12)
    # Trial 0 is the table as it stands; every trial trained the asked steps with the study's seed.
    table = tomllib.loads(TABLE)["residual"]["ppo"]
    assert summary["untuned"]["trial"] == 0
    assert summary["untuned"]["parameters"] == {k: table[k] for k in ("learning_rate", "n_steps", "n_epochs")}
    metadata = [json.loads((whole / "trials" / n / "metadata.json").read_text()) for n in ("0", "1")]
    assert all(m["status"] == "finished" and m["timesteps"] >= 256 and m["seed"] == 1 for m in metadata)
    assert summary["parameters"] == metadata[summary["best"]["trial"]]["hyperparams"]
    # The budget in environment steps: each trial's training (agent steps x 5 control periods) and more episodes.
    budget = summary["budget"]
    assert budget["trials"] == 2 and budget["agent_steps_per_trial"] == 256
    assert budget["agent_steps"] == sum(m["timesteps"] for m in metadata)
    assert budget["training_env_steps"] == 5 * budget["agent_steps"] < budget["env_steps"]
    assert budget["wall_seconds"] > 0 and "environment steps" in (whole / "README.md").read_text()


def test_an_interrupted_trial_is_trained_again_from_scratch_and_counted_once(whole, files, tmp_path, monkeypatch):
    from stable_baselines3.common.callbacks import BaseCallback

    class Interrupt(BaseCallback):
        def _on_step(self) -> bool:
            if self.n_calls == 3:
                raise KeyboardInterrupt  # as Ctrl-C in the middle of trial 1's training
            return True

    real, calls = training.train, {"n": 0}

    def second_interrupted(config, log=print, extra_callbacks=()):
        calls["n"] += 1
        return real(config, log, [*extra_callbacks, *([Interrupt()] if calls["n"] == 2 else [])])

    out = tmp_path / "cut"
    monkeypatch.setattr(training, "train", second_interrupted)
    assert cli.main(command(files, out)) == 130
    assert [t.state for t in load(out).trials] == [TrialState.COMPLETE, TrialState.RUNNING]
    assert sorted(p.name for p in (out / "trials").iterdir()) == ["0"]  # the unfinished trial left nothing
    monkeypatch.setattr(training, "train", real)
    assert cli.main(command(files, out)) == 0
    cut, uncut = load(out), load(whole)
    assert [t.state for t in cut.trials] == [TrialState.COMPLETE, TrialState.FAIL, TrialState.COMPLETE]
    assert cut.trials[2].params == cut.trials[1].params
    done = [t for t in cut.trials if t.state == TrialState.COMPLETE]
    assert [t.params for t in done] == [t.params for t in uncut.trials]
    assert [t.value for t in done] == [t.value for t in uncut.trials]  # retrained from scratch: the same models
    assert sorted(p.name for p in (out / "trials").iterdir()) == ["0", "2"]
    budget, uncut_budget = (json.loads((o / "tune.json").read_text())["budget"] for o in (out, whole))
    assert budget["trials"] == 2 and budget["unfinished_trials"] == 1
    assert budget["env_steps"] == uncut_budget["env_steps"] and budget["agent_steps"] == uncut_budget["agent_steps"]


@pytest.mark.parametrize(
    "search, message",
    [
        ("vf_coef = { low = 0.1, high = 1.0 }", "no hyperparameter 'vf_coef' in the table"),
        ("n_timesteps = { low = 100, high = 200 }", "n_timesteps is the study's budget"),
        ("learning_rate = { low = 1e-3, high = 1e-4 }", "low must be below high"),
        ("learning_rate = { low = 0.0, high = 1e-3, log = true }", "a log range needs low > 0"),
        ("learning_rate = { low = 1e-3, high = 1e-2 }", "leaves out the config's own value 0.0003"),
        ("learning_rate = { low = 1e-4, high = 1e-3, step = 1e-4 }", "unknown keys ['step']"),
        ("gamma = { low = 0.9, high = 1.5 }", "1.5 is refused by ffarm train: hyperparameter gamma must be"),
        ("batch_size = { choices = [1, 32] }", "1 is refused by ffarm train: hyperparameter batch_size must be"),
        ("n_steps = { choices = [16, 64] }", "leave out the config's own value 32"),
        ("n_steps = { choices = [32, 32] }", "choices repeat a value"),
        ("n_steps = { choices = [] }", "choices must be a non-empty list"),
        ("n_epochs = { low = 1.5, high = 4 }", "is an integer, so low and high must be integers"),
        ("policy_kwargs = { choices = [1, 2] }", "only a number, string or boolean can be searched"),
        ("policy = { low = 1, high = 2 }", "a range needs a number"),
        ("", "nothing to tune"),
    ],
)
def test_bad_rl_search_tables_are_refused_naming_the_hyperparameter(files, tmp_path, search, message):
    path = tmp_path / "hyperparams.toml"
    path.write_text(TABLE + "\n[residual.ppo.search]\n" + search + "\n")
    with pytest.raises(UsageError, match=r"\[residual\.ppo\.search\]") as err:
        RLSubject("ppo", [load_scenario(files["scenario"])], 256, hyperparams=str(path))
    assert message in str(err.value)


def test_a_searched_hyperparameter_cannot_also_be_fixed_and_rl_options_need_rl(files, tmp_path, capsys):
    with pytest.raises(UsageError, match="--set n_steps: searched by"):
        RLSubject(
            "ppo", [load_scenario(files["scenario"])], 256, hyperparams=files["hyperparams"], overrides=["n_steps=64"]
        )
    with pytest.raises(UsageError, match="give one --scenario"):
        RLSubject("ppo", [load_scenario("uncertain"), load_scenario(files["scenario"])], 256)
    assert (
        cli.main(["tune", "computed-torque", "--timesteps", "100", "--out", str(tmp_path / "x"), "--no-progress"]) == 2
    )
    assert "--timesteps: for rl:<algo> only" in capsys.readouterr().err


def test_the_shipped_ppo_search_space_holds_the_shipped_values_and_ffarm_train_ignores_it():
    subject = RLSubject("ppo", [load_scenario("uncertain")], 1_000)
    shipped = tomllib.loads((data_dir("baselines") / "hyperparams.toml").read_text())["residual"]["ppo"]
    assert set(subject.space) == set(shipped["search"]) and "search" not in subject.table
    assert subject.defaults() == {name: shipped[name] for name in subject.space}  # trial 0: the shipped residual-ppo's
