"""``ffarm train``: zero-initialized residual, safe exploration, determinism, resume (past a
corrupt checkpoint), errors (hyperparameter domains, an occupied --out), scoring, no warnings."""

from __future__ import annotations

import argparse
import dataclasses
import json
import shlex
import subprocess
import sys
import tomllib
import warnings
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")

from ffarm import cli, policies, scoring
from ffarm.environments.registration import load_scenario
from ffarm.evaluation import episode_metrics, rollout
from ffarm.files import data_dir
from ffarm.learning import algorithms, envs, hyperparams, training
from ffarm.policies import apply_wrappers

# Every shipped learned model: the leaderboard's rows and the archived single-seed models of ffarm 0.2.
SHIPPED = sorted(str(p.parent.relative_to(data_dir("baselines"))) for p in data_dir("baselines").glob("**/model.zip"))
# Small and fast: a 1-s scenario, a short warm-up, no evaluation besides the first and last.
TINY = [
    "learning_starts=100",
    "batch_size=64",
    "buffer_size=5000",
    "eval_freq=100000",
    "n_eval_episodes=1",
    "checkpoint_freq=100",
    "policy_kwargs.net_arch=[32,32]",
    "n_steps=64",
    "env.duration=1.0",
    "actor_burn_in=0",
]


@pytest.fixture(scope="module")
def short_scenario(tmp_path_factory) -> str:
    """The uncertain scenario with a 1-s horizon (evaluations use the scenario's horizon)."""
    text = (data_dir("envs") / "uncertain.toml").read_text()
    assert "duration = 30.0" in text
    path = tmp_path_factory.mktemp("scenario") / "uncertain-short.toml"
    path.write_text(
        text.replace("duration = 30.0", "duration = 1.0").replace('id = "FreeFloatingArmUncertain-v0"', 'id = ""')
    )
    return str(path)


def tiny_config(
    out: Path, scenario: str, algo: str = "sac", timesteps: int = 300, seed: int = 0, **kwargs
) -> hyperparams.TrainConfig:
    overrides = [o for o in TINY if algo == "ppo" or not o.startswith("n_steps")]
    if algo == "ppo":
        overrides = [o for o in overrides if not o.startswith(("learning_starts", "buffer_size", "actor_burn_in"))]
    return hyperparams.TrainConfig(
        algo=algo,
        scenario=scenario,
        timesteps=timesteps,
        seed=seed,
        out=str(out),
        overrides=overrides + kwargs.pop("extra", []),
        progress=False,
        **kwargs,
    )


def quiet(message: str) -> None:
    pass


def parameters(path: Path, algo: str = "SAC") -> dict[str, np.ndarray]:
    import stable_baselines3

    model = getattr(stable_baselines3, algo).load(path, device="cpu")
    return {k: v.detach().numpy().copy() for k, v in model.policy.state_dict().items()}


@pytest.mark.parametrize("algo", hyperparams.ALGORITHMS)
def test_untrained_residual_is_exactly_zero(algo: str, short_scenario: str, tmp_path: Path) -> None:
    plan = hyperparams.make_plan(tiny_config(tmp_path, short_scenario, algo))
    env = envs.plan_vec(plan, plan.train_env_kwargs, 1)
    model = algorithms.build_model(plan, env)
    obs = np.random.default_rng(0).normal(size=(16, *env.observation_space.shape)).astype(np.float32) * 3
    action, _ = model.predict(obs, deterministic=True)
    np.testing.assert_array_equal(action, 0.0)
    env.close()


class Act:
    """A policy whose action is ``act(obs)``."""

    def __init__(self, act) -> None:
        self.act = act

    def predict(self, obs, state=None, episode_start=None, deterministic=True):
        return self.act(obs), None


def episode(plan, env_kwargs: dict, policy, deterministic: bool = True) -> tuple[float, float]:
    """``(p_pos, energy)`` of the episode from seed 12_345 of ``policy`` acting through the plan's wrappers."""
    chain = envs.policy_wrappers(plan)
    signals = rollout(
        lambda env: (policy, apply_wrappers(env, chain)), env_kwargs, 12_345, deterministic=deterministic
    ).signals
    metrics = episode_metrics(signals)
    return metrics["p_pos"], metrics["energy"]


def test_untrained_agent_exploring_stays_close_to_the_dsc(tmp_path: Path) -> None:
    """The shipped SAC hyperparameters: sampling the untrained policy (what the warm-up phase
    does: velocity-reference noise of about 0.18 m/s, held for 50 ms) changes a 3-s episode's
    p_pos by under 10%, and disturbs both p_pos and energy at most half as much as SB3's
    uniform warm-up would. (The DSC differentiates its reference, so the noise costs energy:
    about 4x on this episode, against 8x for uniform actions.)"""
    plan = hyperparams.make_plan(hyperparams.TrainConfig(out=str(tmp_path), progress=False))
    env = envs.plan_vec(plan, {"duration": 3.0}, 1)
    model = algorithms.build_model(plan, env)
    env.close()
    env_kwargs = {**plan.scenario.kwargs, "duration": 3.0}
    base_p, base_e = episode(plan, env_kwargs, Act(lambda obs: np.zeros(2)))
    explore_p, explore_e = episode(plan, env_kwargs, model, deterministic=False)
    rng = np.random.default_rng(0)
    uniform_p, uniform_e = episode(plan, env_kwargs, Act(lambda obs: rng.uniform(-1, 1, size=2)))
    assert abs(explore_p / base_p - 1) < 0.10
    assert abs(uniform_p / base_p - 1) > 2 * abs(explore_p / base_p - 1)
    assert uniform_e / base_e - 1 > 1.5 * (explore_e / base_e - 1) > 0


def test_base_kwargs_make_the_base_a_tuned_row(tmp_path: Path) -> None:
    """``base_kwargs`` = computed-torque-tuned's options: the zero residual's episode is that row's, bit for
    bit, and differs from the untuned computed torque's; the reference evaluation runs the tuned base."""
    tuned = tomllib.loads((data_dir("baselines") / "computed-torque-tuned" / "policy.toml").read_text())["options"]
    assert tuned.pop("controller") == "computed-torque"
    extra = [f"base_kwargs={{{', '.join(f'{k} = {v!r}' for k, v in tuned.items())}}}"]
    plan = hyperparams.make_plan(tiny_config(tmp_path, "paper-spread", "ppo", base="computed-torque", extra=extra))
    assert plan.residual_kwargs is not None and plan.residual_kwargs["base_kwargs"] == tuned
    env_kwargs = {**plan.scenario.kwargs, "duration": 2.0}
    residual = episode(plan, env_kwargs, Act(lambda obs: np.zeros(2)))
    row = rollout(policies.resolve_policy("computed-torque-tuned").build, env_kwargs, 12_345).signals
    plain = rollout(policies.resolve_policy("computed-torque").build, env_kwargs, 12_345).signals
    assert residual == (episode_metrics(row)["p_pos"], episode_metrics(row)["energy"])
    assert residual[0] != episode_metrics(plain)["p_pos"]
    evaluation = training.reference_evaluation(dataclasses.replace(plan, eval_seeds=[12_345]))
    assert evaluation["policy"] == "computed-torque"
    row_30s = rollout(policies.resolve_policy("computed-torque-tuned").build, plan.scenario.kwargs, 12_345).signals
    assert evaluation["p_pos"] == [pytest.approx(episode_metrics(row_30s)["p_pos"])]


def test_same_seed_same_model(short_scenario: str, tmp_path: Path) -> None:
    runs = [
        training.train(tiny_config(tmp_path / name, short_scenario, seed=seed), log=quiet)
        for name, seed in (("a", 3), ("b", 3), ("c", 4))
    ]
    a, b, c = (parameters(r.model_path) for r in runs)
    assert a.keys() == b.keys()
    for key in a:
        np.testing.assert_array_equal(a[key], b[key], err_msg=key)
    assert any(not np.array_equal(a[k], c[k]) for k in a)
    meta = runs[0].metadata
    assert meta["seeds"]["training_envs"] == [10_300 + i for i in range(meta["n_envs"])] and meta["timesteps"] == 300
    assert min(meta["seeds"]["training_envs"]) >= 10_000 and meta["wall_time_s"] > 0


def test_actor_burn_in_trains_only_the_critic(short_scenario: str, tmp_path: Path) -> None:
    frozen = training.train(tiny_config(tmp_path / "frozen", short_scenario, extra=["actor_burn_in=1000"]), log=quiet)
    free = training.train(tiny_config(tmp_path / "free", short_scenario), log=quiet)
    start = {k: v for k, v in parameters(frozen.model_path).items()}
    for key, value in start.items():
        if key.startswith("actor.mu"):
            np.testing.assert_array_equal(value, 0.0, err_msg=key)  # still the zeroed mean head
    learned = parameters(free.model_path)
    assert any(np.any(learned[k] != 0.0) for k in learned if k.startswith("actor.mu"))
    assert any(not np.array_equal(start[k], learned[k]) for k in start if k.startswith("critic"))


def test_resume_continues_from_the_last_checkpoint(short_scenario: str, tmp_path: Path) -> None:
    out = tmp_path / "run"
    messages: list[str] = []
    first = training.train(tiny_config(out, short_scenario, timesteps=200), log=messages.append)
    assert first.timesteps == 200
    checkpoints = out / "work" / "checkpoints"
    assert (checkpoints / "model_200_steps.zip").is_file() and (
        checkpoints / "model_replay_buffer_200_steps.pkl"
    ).is_file()
    assert (checkpoints / "model_replay_buffer_100_steps.pkl").is_file()  # the previous checkpoint stays complete
    second = training.train(tiny_config(out, short_scenario, timesteps=400, resume=True), log=messages.append)
    assert any("resuming from model_200_steps.zip at timestep 200" in m for m in messages)
    assert second.timesteps == 400
    segments = second.metadata["segments"]
    assert [(s["from_timestep"], s["to_timestep"]) for s in segments] == [(0, 200), (200, 400)]
    history = json.loads((out / "evaluations.json").read_text())["evaluations"]
    assert [h["timesteps"] for h in history] == [0, 200, 400]


def test_outputs_and_scoring_loads_the_model(short_scenario: str, tmp_path: Path) -> None:
    from ffarm.cli import train as train_cli

    out = tmp_path / "run"
    sets = [o for o in TINY if not o.startswith("n_steps")]
    argv = [
        "--scenario",
        short_scenario,
        "--timesteps",
        "200",
        "--out",
        str(out),
        "--no-progress",
        *(x for o in sets for x in ("--set", o)),
    ]
    assert cli.main(["train", *argv]) == 0
    for name in ("model.zip", "policy.toml", "metadata.json", "training_curve.png", "evaluations.json"):
        assert (out / name).is_file(), name
    meta = json.loads((out / "metadata.json").read_text())
    # The recorded command is exact: it parses to the options that were typed.
    recorded = shlex.split(meta["command"])
    assert recorded[:2] == ["ffarm", "train"]
    parser = argparse.ArgumentParser()
    train_cli.add_arguments(parser)
    assert vars(parser.parse_args(recorded[2:])) == vars(parser.parse_args(argv))
    # A zero residual through the training wrappers is the DSC alone, episode for episode.
    history = json.loads((out / "evaluations.json").read_text())
    plan = hyperparams.make_plan(hyperparams.TrainConfig(scenario=short_scenario, out=str(out), overrides=sets))
    assert (
        training.reference_evaluation(plan)["p_pos"]
        == history["evaluations"][0]["p_pos"]
        == history["reference"]["p_pos"]
    )
    source = policies.resolve_policy(str(out))
    outcome = scoring.run_episode(source, {**load_scenario(short_scenario).kwargs, "duration": 0.5}, seed=0)
    assert outcome.steps == 50 and np.isfinite(outcome.metrics["p_pos"])


def test_scratch_mode_and_reference(short_scenario: str, tmp_path: Path) -> None:
    result = training.train(tiny_config(tmp_path, short_scenario, timesteps=200, base=None), log=quiet)
    meta = result.metadata
    assert meta["mode"] == "scratch" and meta["reference"]["policy"] == "dsc"
    assert "FlatObservation" in (tmp_path / "policy.toml").read_text()


def test_bad_arguments_give_clear_errors(tmp_path: Path, capsys) -> None:
    with pytest.raises(hyperparams.TrainingError, match="unknown --algo 'a2c'; allowed: sac, td3, ppo"):
        hyperparams.TrainConfig(algo="a2c")
    assert cli.main(["train", "--algo", "ddpg", "--out", str(tmp_path)]) == 2
    assert "allowed: sac, td3, ppo" in capsys.readouterr().err
    cases = {
        ("--base", "pid"): "unknown --base 'pid'",
        ("--scenario", "moon"): "--scenario: unknown scenario 'moon'",
        ("--timesteps", "0"): "--timesteps must be an integer >= 1",
        ("--set", "not_a_key=3"): "['not_a_key'] are neither ffarm keys",
        ("--set", "learning_rate"): "--set takes KEY=VALUE",
        ("--set", "residual_scale=-1"): "hyperparameter residual_scale: scale must be a positive",
        ("--set", "residual_target=torque"): "hyperparameter residual_target: target must be one of",
        ("--set", "fade_out=[5, 3]"): "hyperparameter fade_out: fade_out must satisfy",
        ("--set", "env.duration=-1"): "hyperparameter env (training environment): duration must be",
        ("--set", "base_kwargs={kq=1.0}"): "hyperparameter base_kwargs: ",
        ("--set", "base_kwargs=3"): "hyperparameter base_kwargs must be a table",
        ("--base", "none", "--set", "normalize_reward=yes"): "normalize_reward must be true or false",
        ("--hyperparams", str(tmp_path / "missing.toml")): "--hyperparams: cannot read",
    }
    for argv, message in cases.items():
        assert cli.main(["train", *argv, "--out", str(tmp_path)]) == 2, argv
        assert message in capsys.readouterr().err, argv


@pytest.mark.parametrize("name", SHIPPED)
def test_shipped_policies_load_and_run(name: str) -> None:
    folder = data_dir("baselines") / name
    meta = json.loads((folder / "metadata.json").read_text())
    assert meta["status"] == "finished" and min(meta["seeds"]["training_envs"]) >= 10_000  # trained on training seeds
    source = policies.resolve_policy(str(folder))
    # uncertain's task, observed as the policy was trained to observe it (no-velocity is uncertain on positions only)
    observed = meta.get("eval_env_kwargs", {}).get("observation", "full")
    scenario = {"full": "uncertain", "positions": "no-velocity"}[observed]
    if load_scenario(meta["scenario"]).spatial:  # a spatial policy runs on the spatial robot only
        scenario = meta["scenario"]
    outcome = scoring.run_episode(source, {**load_scenario(scenario).kwargs, "duration": 0.5}, seed=0)
    if name == "archive/sac-scratch":  # its README: every episode runs past the error bound early
        assert outcome.termination_reason in (None, "tracking error bound")
    else:
        assert outcome.steps == 50 and outcome.termination_reason is None


@pytest.mark.parametrize("algo", ["td3", "ppo"])
def test_td3_and_ppo_train_and_write_a_scorable_folder(algo: str, short_scenario: str, tmp_path: Path) -> None:
    result = training.train(tiny_config(tmp_path, short_scenario, algo, timesteps=256), log=quiet)
    assert result.timesteps >= 256 and result.metadata["algorithm"] == algo.upper()
    assert f'algorithm = "{algo.upper()}"' in (tmp_path / "policy.toml").read_text()


@pytest.mark.parametrize("base", [None, "dsc"])
def test_training_on_the_native_vector_env(base: str | None, short_scenario: str, tmp_path: Path) -> None:
    """``vec_env = "native"``: SB3 trains on the batched vector env (ffarm.learning.sb3) -- from scratch,
    or residual with the base controller batched and a held action -- deterministically, and
    the folder scores with the single-env wrappers of its policy.toml."""
    extra = ["vec_env=native", "n_envs=4"] + (
        ["action_repeat=1"] if base is None else ["action_repeat=2", "include_time=true", "fade_out=[0.2, 0.6]"]
    )
    runs = []
    for name in ("a", "b"):
        out = tmp_path / name
        training.train(tiny_config(out, short_scenario, timesteps=200, base=base, extra=extra), log=quiet)
        runs.append(parameters(out / "model.zip"))
    assert all(np.array_equal(runs[0][k], runs[1][k]) for k in runs[0])
    if base is not None:
        text = (tmp_path / "a" / "policy.toml").read_text()
        assert 'target = "ffarm.environments.wrappers:ActionRepeat"' in text and "fade_out = [0.2, 0.6]" in text
        source = policies.resolve_policy(str(tmp_path / "a"))
        outcome = scoring.run_episode(source, {**load_scenario(short_scenario).kwargs, "duration": 0.5}, seed=0)
        assert outcome.steps == 50 and np.isfinite(outcome.metrics["p_pos"])


def test_the_api_and_the_parser_load_neither_torch_nor_sb3() -> None:
    """SB3 and torch are the optional extra ``rl``: ``import ffarm.learning``, its configuration
    names and ``ffarm train``'s parser do without them."""
    code = (
        "import argparse, sys, ffarm.learning as learning; from ffarm.cli import train; "
        "learning.TrainConfig, learning.make_plan, train.add_arguments(argparse.ArgumentParser()); "
        "print(sorted(m for m in ('torch', 'stable_baselines3') if m in sys.modules))"
    )
    assert (
        subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.strip() == "[]"
    )


@pytest.mark.parametrize(
    ("algo", "item", "message"),
    [
        ("sac", "gamma=nan", "hyperparameter gamma must be a finite number in (0, 1], got nan"),
        ("sac", "gamma=0", "hyperparameter gamma must be a finite number in (0, 1], got 0"),
        ("sac", "batch_size=0", "hyperparameter batch_size must be an integer >= 1, got 0"),
        ("ppo", "batch_size=1", "hyperparameter batch_size must be an integer >= 2, got 1"),
        ("sac", "buffer_size=0", "hyperparameter buffer_size must be an integer >= 1, got 0"),
        ("sac", "learning_rate=inf", "hyperparameter learning_rate must be a finite number > 0, got inf"),
        ("sac", "learning_rate=0", "hyperparameter learning_rate must be a finite number > 0, got 0"),
        ("sac", "tau=1.5", "hyperparameter tau must be a finite number in (0, 1], got 1.5"),
        (
            "sac",
            'ent_coef="often"',
            'hyperparameter ent_coef must be a finite number >= 0, "auto" or "auto_<initial value>"',
        ),
        ("ppo", "n_steps=0", "hyperparameter n_steps must be an integer >= 1, got 0"),
        ("ppo", "gae_lambda=-0.1", "hyperparameter gae_lambda must be a finite number in [0, 1], got -0.1"),
        ("ppo", "clip_range=0", "hyperparameter clip_range must be a finite number > 0, got 0"),
        ("ppo", 'ent_coef="auto"', "hyperparameter ent_coef must be a finite number >= 0, got 'auto'"),
        (
            "td3",
            'train_freq=[1, "hour"]',
            'hyperparameter train_freq must be an integer >= 1 or [n, "step" | "episode"]',
        ),
        (
            "td3",
            "policy_kwargs.net_arch=[64, 0]",
            "hyperparameter policy_kwargs.net_arch must be a list of layer widths >= 1",
        ),
        ("sac", "batch_size=64.5", "hyperparameter batch_size must be an integer >= 1, got 64.5"),
        ("sac", "residual_penalty=nan", "hyperparameter residual_penalty must be finite, got nan"),
        ("sac", "action_noise.sigma=inf", "hyperparameter action_noise.sigma must be finite, got inf"),
        ("sac", "fade_out=[3.0, nan]", "hyperparameter fade_out[1] must be finite, got nan"),
    ],
)
def test_hyperparameters_outside_their_domain_are_refused_before_anything_is_built(
    algo: str, item: str, message: str, tmp_path: Path, capsys
) -> None:
    out = tmp_path / "run"
    assert cli.main(["train", "--algo", algo, "--set", item, "--out", str(out), "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert f"ffarm train: error: {message}" in err, err
    assert not out.exists()  # nothing built, nothing written


@pytest.mark.parametrize("algo", hyperparams.ALGORITHMS)
@pytest.mark.parametrize("base", ["dsc", None])
def test_the_shipped_tables_are_inside_their_domains(algo: str, base: str | None) -> None:
    plan = hyperparams.make_plan(hyperparams.TrainConfig(algo=algo, base=base))
    assert 0 < plan.algo_kwargs["gamma"] <= 1 and plan.algo_kwargs["batch_size"] >= 1


def test_resume_falls_back_past_a_truncated_checkpoint(short_scenario: str, tmp_path: Path) -> None:
    out = tmp_path / "run"
    training.train(tiny_config(out, short_scenario, timesteps=300), log=quiet)
    checkpoints = out / "work" / "checkpoints"
    newest = checkpoints / "model_300_steps.zip"
    assert not (checkpoints / "model_replay_buffer_100_steps.pkl").exists()  # two buffers kept: 200 and 300
    newest.write_bytes(newest.read_bytes()[: newest.stat().st_size // 2])  # a copy cut short
    messages: list[str] = []
    result = training.train(tiny_config(out, short_scenario, timesteps=400, resume=True), log=messages.append)
    assert any("model_300_steps.zip does not load (" in m for m in messages), messages
    assert any("resuming from model_200_steps.zip at timestep 200" in m for m in messages), messages
    assert result.timesteps == 400
    assert [(s["from_timestep"], s["to_timestep"]) for s in result.metadata["segments"]][-1] == (200, 400)
    history = json.loads((out / "evaluations.json").read_text())["evaluations"]
    assert [h["timesteps"] for h in history] == [0, 400]  # the first run's final one, at 300, went with its checkpoint
    # A truncated replay buffer is a checkpoint that does not load, too; when none loads, a clear error.
    for path in checkpoints.iterdir():
        path.write_bytes(path.read_bytes()[:100])
    with pytest.raises(hyperparams.TrainingError, match=r"--resume: no checkpoint in .* loads: model_400_steps.zip"):
        training.train(tiny_config(out, short_scenario, timesteps=500, resume=True), log=quiet)


def test_out_holding_another_run_is_refused_unless_overwrite(short_scenario: str, tmp_path: Path, capsys) -> None:
    out = tmp_path / "run"
    training.train(tiny_config(out, short_scenario, timesteps=300), log=quiet)
    (out / "README.md").write_text("describes the model of the first run\n")
    model = (out / "model.zip").read_bytes()
    sets = [x for o in TINY if not o.startswith("n_steps") for x in ("--set", o)]
    argv = ["train", "--scenario", short_scenario, "--timesteps", "200", "--out", str(out), "--no-progress", *sets]
    assert cli.main(argv) == 2
    err = capsys.readouterr().err
    assert f"ffarm train: error: --out {out} is not empty (README.md, evaluations.json, metadata.json" in err, err
    assert "--resume" in err and "--overwrite" in err
    assert (out / "model.zip").read_bytes() == model  # untouched
    assert cli.main([*argv, "--overwrite"]) == 0
    err = capsys.readouterr().err
    assert "--overwrite: removed model.zip, policy.toml, metadata.json, evaluations.json, training_curve.png" in err, (
        err
    )
    assert "kept README.md (not written by ffarm train" in err
    assert json.loads((out / "metadata.json").read_text())["timesteps"] == 200
    names = sorted(p.name for p in (out / "work" / "checkpoints").iterdir())
    assert "model_300_steps.zip" not in names and "model_200_steps.zip" in names  # the old run's checkpoints went
    assert cli.main([*argv, "--overwrite", "--resume"]) == 2
    assert "give one of them" in capsys.readouterr().err
    # A fresh run also refuses a separate work folder with another run's checkpoints.
    assert (
        cli.main(
            [
                "train",
                "--scenario",
                short_scenario,
                "--out",
                str(tmp_path / "new"),
                "--work-dir",
                str(out / "work"),
                "--no-progress",
                *sets,
            ]
        )
        == 2
    )
    assert "holds another run's checkpoints" in capsys.readouterr().err


@pytest.mark.parametrize(
    ("algo", "base", "extra"),
    [
        ("sac", "dsc", []),  # the residual on the native batch with the held action
        ("sac", None, ["vec_env=dummy"]),  # from scratch, DummyVecEnv of wrapped envs
        ("ppo", "dsc", ["n_envs=4"]),
        ("td3", "dsc", ["vec_env=native"]),
    ],
)
def test_a_short_training_run_emits_no_warning(
    algo: str, base: str | None, extra: list[str], short_scenario: str, tmp_path: Path
) -> None:
    """SB3 warns about a missing ``render_mode``, an eval env of another type, a PPO batch that does
    not divide the rollout...: none of that in ``ffarm train``'s own configurations."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        training.train(
            tiny_config(tmp_path / "run", short_scenario, algo, timesteps=256, base=base, extra=extra), log=quiet
        )
    assert [f"{w.category.__name__}: {w.message} ({w.filename}:{w.lineno})" for w in caught] == []


def test_tensorboard_logs_sb3_scalars_and_the_evaluations_ratios(short_scenario: str, tmp_path: Path) -> None:
    pytest.importorskip("tensorboard")
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    sets = [o for o in TINY if not o.startswith(("learning_starts", "buffer_size", "actor_burn_in"))] + ["eval_freq=64"]
    argv = [
        "train",
        "--algo",
        "ppo",
        "--scenario",
        short_scenario,
        "--timesteps",
        "128",
        "--out",
        str(tmp_path / "run"),
        "--tensorboard",
        str(tmp_path / "tb"),
        "--no-progress",
        *(x for o in sets for x in ("--set", o)),
    ]
    assert cli.main(argv) == 0
    (run,) = [p for p in (tmp_path / "tb").iterdir() if p.is_dir()]
    events = EventAccumulator(str(run))
    events.Reload()
    tags = set(events.Tags()["scalars"])
    assert {"eval/p_pos_ratio", "eval/energy_ratio", "eval/p_pos", "time/fps", "rollout/ep_rew_mean"} <= tags
    p_pos_ratio = events.Scalars("eval/p_pos_ratio")
    assert p_pos_ratio[0].step == 0 and p_pos_ratio[0].value == pytest.approx(1.0)  # the zero residual is the DSC alone
    assert [s.step for s in p_pos_ratio] == [
        e["timesteps"] for e in json.loads((tmp_path / "run" / "evaluations.json").read_text())["evaluations"]
    ]
    history = json.loads((tmp_path / "run" / "evaluations.json").read_text())
    last = history["evaluations"][-1]
    reference = history["reference"]
    assert events.Scalars("eval/energy_ratio")[-1].value == pytest.approx(
        np.median(last["energy"]) / np.median(reference["energy"]), rel=1e-6
    )


def test_the_evaluations_observe_what_training_observes_and_keep_the_scenarios_horizon(tmp_path: Path) -> None:
    """``--set env.observation=positions`` trains and evaluates a positions-only agent (its network's
    input); a training horizon (``env.duration``) stays the training env's."""
    sets = ("env.observation=positions", "env.duration=5.0", "env.voltage_weight=4")
    config = hyperparams.TrainConfig(
        scenario="envs/train-mix.toml", base="dsc-observer", out=str(tmp_path), overrides=sets
    )
    plan = hyperparams.make_plan(config)
    assert plan.train_env_kwargs["observation"] == plan.eval_env_kwargs["observation"] == "positions"
    assert plan.eval_env_kwargs["voltage_weight"] == 4 and "duration" not in plan.eval_env_kwargs
