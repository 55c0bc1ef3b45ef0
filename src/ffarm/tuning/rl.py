"""RL hyperparameters as a study's subject (``ffarm tune rl:<algo>``): a trial is one ``ffarm train`` run.

::

    ffarm tune rl:ppo --scenario uncertain --trials 8 --timesteps 200000 --out results/tune/residual-ppo

searches the ``search`` sub-table of ``[residual.<algo>]`` in ``baselines/hyperparams.toml``
(``--base none``: ``[scratch.<algo>]``; ``--hyperparams FILE`` for another file;
:func:`ffarm.tuning.space.rl_search_space`) with the study of :mod:`ffarm.tuning.study`:
the same storage, sampler, trial 0 (the table as it stands), failure constraint, resuming,
backends, validation and report as a controller study.

A trial (:func:`run_trial`) is :func:`ffarm.learning.training.train` of the table with the
trial's values (``--set`` items after the study's own ``--set`` ones) for exactly
``--timesteps`` agent steps (SB3 rounds up to whole PPO rollouts: the steps run are counted),
``--train-seed S`` (the same for every trial: SB3 and the training environments are seeded
``10_000 + 100 S + i``, training seeds; the default 1 gives 10100-10131, apart from the
objective's default seeds 10000-10063), one torch thread and no progress bar of its own. It
keeps the *final* model: the periodic evaluations of ``ffarm train`` (validation seeds
``20_000 + j``) are set to run only at the first and last step (``eval_freq``, like
``checkpoint_freq``, beyond the trial: :data:`TRIAL_OVERRIDES`), for the training curve, and
choose nothing. The trial's value is the objective of every study
(:func:`ffarm.tuning.objective.evaluate_policy`): the final model's leaderboard score on the
study's training seeds, through the folder's ``policy.toml`` as ``ffarm score`` loads it.

A trial trains in a temporary folder of the process that runs it (here, or a Ray worker on
any node) and returns its files' bytes (``ffarm train``'s ``--out`` files), which the driver
writes to ``DIR/trials/<number>/`` when the trial is told; so ``trials/`` holds only complete
trials. A trial that did not finish (killed, interrupted, raised) restarts from scratch
when the study resumes, as a new trial with the same values: with the same seed, thread count
and machine, it trains the same model as an uninterrupted run would have. The best trial's
``policy.toml`` and ``model.zip`` become the output folder's policy.

Budget: a trial's environment steps are its training's agent steps x ``action_repeat`` control
periods, plus the control periods of its episodes (``ffarm train``'s two evaluations and the
objective's); ``tune.json`` has each part.
"""

from __future__ import annotations

import dataclasses
import json
import shlex
import shutil
import tempfile
import time
import tomllib
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import optuna
from optuna.trial import FrozenTrial, TrialState

from ffarm.environments.registration import Scenario, load_scenario
from ffarm.evaluation.errors import UsageError
from ffarm.files import Json, atomic_write, data_dir, toml_value
from ffarm.learning.hyperparams import (
    TrainConfig,
    TrainingError,
    load_hyperparams,
    load_search,
    make_plan,
    table_name,
    training_seed,
)
from ffarm.policies.sources import POLICY_FILE
from ffarm.scoring.records import EpisodeRecord
from ffarm.tuning.objective import EvalTask, evaluate_policy
from ffarm.tuning.space import SearchSpaceError, rl_search_space, space_json
from ffarm.tuning.subject import Call, Report, Subject, objective_steps

TRIALS_DIR, MODEL_FILE, METADATA_FILE, CURVE_LOG = "trials", "model.zip", "metadata.json", "evaluations.json"
NEVER = 10**15  # agent steps: beyond any trial
# Every trial's own settings: no periodic evaluation (so no choice on validation seeds) and no
# checkpoint (an unfinished trial restarts), whatever the table says.
TRIAL_OVERRIDES = (f"eval_freq={NEVER}", f"checkpoint_freq={NEVER}")
DEFAULT_TRAIN_SEED = 1  # training environments 10100-10131: apart from the objective's seeds 10000-10063
REPORT_EVERY = 16  # SB3 callback calls (vector steps) between two progress reports


@dataclass(frozen=True)
class RLSpec:
    """What every trial of a study trains (picklable, for Ray): ``ffarm train``'s options besides ``--set``
    of the trial's values; ``scenario`` a shipped name or an absolute path, ``hyperparams`` absolute or None."""

    algo: str
    scenario: str
    timesteps: int | None  # None: the table's n_timesteps (resolved by RLSubject)
    seed: int
    base: str | None = "dsc"
    hyperparams: str | None = None
    overrides: tuple[str, ...] = ()  # the study's own --set items
    threads: int = 1

    def config(self, params: Json, out: str | Path, command: str = "") -> TrainConfig:
        """The :class:`TrainConfig` of a trial with ``params`` writing to ``out``."""
        return TrainConfig(
            algo=self.algo,
            scenario=self.scenario,
            timesteps=self.timesteps,
            seed=self.seed,
            out=str(out),
            base=self.base,
            hyperparams=self.hyperparams,
            overrides=self.items(params),
            threads=self.threads,
            progress=False,
            command=command,
        )

    def items(self, params: Json) -> list[str]:
        """The ``--set`` items of a trial: the study's, :data:`TRIAL_OVERRIDES`, then the trial's values."""
        return [*self.overrides, *TRIAL_OVERRIDES, *(f"{key}={toml_value(value)}" for key, value in params.items())]

    def command(self, params: Json, out: str) -> str:
        """The ``ffarm train`` command that repeats a trial into ``out``."""
        words = [
            "ffarm",
            "train",
            "--algo",
            self.algo,
            "--scenario",
            self.scenario,
            "--timesteps",
            str(self.timesteps),
            "--seed",
            str(self.seed),
            "--base",
            self.base or "none",
            "--threads",
            str(self.threads),
        ]
        words += ["--hyperparams", self.hyperparams] if self.hyperparams else []
        for item in self.items(params):
            words += ["--set", item]
        return shlex.join([*words, "--out", out])


def _quiet(message: str) -> None:
    pass


def _progress(report_fraction: Report, total: int) -> Any:
    from stable_baselines3.common.callbacks import BaseCallback

    class Progress(BaseCallback):
        """Tells the study's bar the fraction of the trial's agent steps done."""

        def _on_step(self) -> bool:
            if self.n_calls % REPORT_EVERY == 0:
                report_fraction(min(self.num_timesteps / total, 1.0))
            return True

    return Progress()


def run_trial(
    spec: RLSpec,
    params: Json,
    task: EvalTask,
    reference: list[EpisodeRecord],
    label: str,
    report_fraction: Report | None = None,
) -> Json:
    """One trial (module docstring): :func:`evaluate_policy`'s dict of the trained folder, its steps
    (``agent_steps``, ``training_env_steps``, ``env_steps``), ``wall_seconds`` and ``files`` (name -> bytes).
    ``label``: the folder the driver keeps it in (for the command in ``metadata.json``)."""
    from ffarm.learning.training import OUT_FILES, train

    start = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="ffarm-tune-") as folder:
        config = spec.config(params, folder, spec.command(params, label))
        assert spec.timesteps is not None  # RLSubject resolves the table's n_timesteps
        callbacks = [] if report_fraction is None else [_progress(report_fraction, spec.timesteps)]
        trained = train(config, log=_quiet, extra_callbacks=callbacks)
        if trained.metadata["status"] != "finished":
            raise KeyboardInterrupt  # train() caught it (and saved a checkpoint this trial does not keep)
        scores = evaluate_policy(folder, task, reference)
        files = {name: (Path(folder) / name).read_bytes() for name in OUT_FILES if (Path(folder) / name).is_file()}
    meta = trained.metadata
    # a scratch run adds the dsc alone
    runs = len(json.loads(files[CURVE_LOG])["evaluations"]) + (0 if spec.base else 1)
    evaluation_steps = runs * len(meta["seeds"]["evaluation_episodes"]) * load_scenario(spec.scenario).max_episode_steps
    training_steps = trained.timesteps * meta["action_repeat"]
    return {
        **scores,
        "agent_steps": trained.timesteps,
        "training_env_steps": training_steps,
        "env_steps": training_steps + evaluation_steps + objective_steps(task),
        "wall_seconds": time.perf_counter() - start,
        "files": files,
    }


def evaluate_files(files: dict[str, bytes], task: EvalTask, reference: list[EpisodeRecord]) -> Json:
    """:func:`evaluate_policy` of a policy folder given as its files' bytes (runs on any node)."""
    with tempfile.TemporaryDirectory(prefix="ffarm-tune-") as folder:
        for name, content in files.items():
            (Path(folder) / name).write_bytes(content)
        return evaluate_policy(folder, task, reference)


def _scenario_arg(scenario: Scenario) -> str:
    """A shipped scenario's name, else its spec's absolute path (a Ray worker's working folder is not ours)."""
    if scenario.path is None:
        raise UsageError(f"scenario {scenario.name!r} has no spec file for ffarm train")
    shipped = data_dir("envs") / f"{scenario.name}.toml"
    return (
        scenario.name
        if shipped.is_file() and shipped.resolve() == scenario.path.resolve()
        else str(scenario.path.resolve())
    )


def rl_name(algo: str, base: str | None) -> str:
    """The study's name, as the shipped policies are named: ``residual-ppo``, ``residual-ppo-<base>``, ``ppo-scratch``."""
    return f"{algo}-scratch" if base is None else f"residual-{algo}" + ("" if base == "dsc" else f"-{base}")


class RLSubject(Subject):
    """The ``search`` ranges of an RL hyperparameter table (module docstring); :class:`UsageError`
    for a bad table, option or search space, before anything trains."""

    def __init__(
        self,
        algo: str,
        scenarios: Sequence[Scenario],
        timesteps: int | None = None,
        seed: int = DEFAULT_TRAIN_SEED,
        base: str | None = "dsc",
        hyperparams: str | None = None,
        overrides: Sequence[str] = (),
    ) -> None:
        if len(scenarios) != 1:
            raise UsageError(
                f"rl:{algo}: give one --scenario, the one it trains and is scored on; got {len(scenarios)}"
            )
        hyperparams = str(Path(hyperparams).resolve()) if hyperparams else None
        try:
            spec = RLSpec(algo, _scenario_arg(scenarios[0]), timesteps, seed, base, hyperparams, tuple(overrides))
            spatial = scenarios[0].spatial  # [residual_spatial.<algo>], as ffarm train reads it there
            self.table = load_hyperparams(algo, base is not None, hyperparams, overrides, spatial)
            self.search = load_search(algo, base is not None, hyperparams, spatial)
            plan = make_plan(spec.config({}, "unused"))  # the untuned run, checked (and the table's defaults)
        except (TrainingError, UsageError) as err:
            raise UsageError(f"rl:{algo}: {err}") from None
        self.spec = dataclasses.replace(spec, algo=plan.config.algo, timesteps=plan.timesteps)
        self.action_repeat, self.n_envs, self.name = plan.action_repeat, plan.n_envs, rl_name(self.spec.algo, base)
        self.file = hyperparams or "baselines/hyperparams.toml"
        self.table_name = f"[{table_name(self.spec.algo, base is not None, spatial)}.search]"
        self.where = f"{self.file}: {self.table_name}"
        fixed = sorted({item.partition("=")[0].strip() for item in overrides} & set(self.search))
        if fixed:
            raise UsageError(f"--set {', '.join(fixed)}: searched by {self.where}; a --set value would fix it")
        try:
            self.space = rl_search_space(self.where, self.table, self.search, self._accept)
        except SearchSpaceError as err:
            raise UsageError(str(err)) from None

    def _accept(self, name: str, value: Any) -> None:
        try:
            make_plan(self.spec.config({name: value}, "unused"))
        except TrainingError as err:
            raise SearchSpaceError(f"{self.where} {name}: {value!r} is refused by ffarm train: {err}") from None

    def defaults(self) -> Json:
        return {
            name: float(self.table[name])
            if isinstance(dist, optuna.distributions.FloatDistribution)
            else self.table[name]
            for name, dist in self.space.items()
        }

    def identity(self) -> Json:
        spec = self.spec
        return {
            "algorithm": spec.algo,
            "base": spec.base,
            "train_scenario": load_scenario(spec.scenario).kwargs,
            "hyperparams": self.table,
            "search_space": space_json(self.space),
            "timesteps": spec.timesteps,
            "train_seed": spec.seed,
            "threads": spec.threads,
            "trial_overrides": list(TRIAL_OVERRIDES),
        }

    def describe(self, task: EvalTask) -> Json:
        spec, envs = self.spec, self.n_envs
        first = training_seed(spec.seed, envs)
        return {
            "name": self.name,
            "kind": "rl",
            "algorithm": spec.algo.upper(),
            "base": spec.base,
            "scenario": spec.scenario,
            "hyperparams": spec.hyperparams or "baselines/hyperparams.toml",
            "overrides": list(spec.overrides),
            "trial_overrides": list(TRIAL_OVERRIDES),
            "timesteps": spec.timesteps,
            "train_seed": spec.seed,
            "training_env_seeds": [first, first + envs - 1],
            "search_table": f"the `{self.table_name}` ranges of `{self.file}`",
            "trial": f"one `ffarm train` run of {spec.timesteps:,} agent steps ({self.action_repeat} control periods "
            f"each; `--seed {spec.seed}`: training environments seeded {first}-{first + envs - 1}), "
            f"then its final model's {task.episodes} episodes",
            "note": "Untuned: trial 0, the table's own hyperparameters trained with the same steps and seed "
            "(a shipped model of the same table may have been trained longer).",
        }

    def opened(self, out: Path, study: optuna.Study) -> None:
        """Remove a ``trials/<number>/`` left by a trial that is not complete (killed after its files were written)."""
        complete = {t.number for t in study.get_trials(deepcopy=False, states=(TrialState.COMPLETE,))}
        for folder in (out / TRIALS_DIR).glob("*") if (out / TRIALS_DIR).is_dir() else ():
            if not (folder.name.isdigit() and int(folder.name) in complete):
                shutil.rmtree(folder) if folder.is_dir() else folder.unlink()

    def trial_call(
        self, out: Path, number: int, params: Json, task: EvalTask, reference: Any, progress: Report | None
    ) -> Call:
        return run_trial, (self.spec, params, task, reference, str(out / TRIALS_DIR / str(number)), progress)

    def kept(self, out: Path, number: int, result: Json) -> Json:
        files = result.pop("files")
        for name in sorted(
            files, key=lambda name: name == METADATA_FILE
        ):  # metadata.json last, as ffarm train writes it
            atomic_write(out / TRIALS_DIR / str(number) / name, files[name])
        return result

    def _files(self, out: Path, number: int) -> dict[str, bytes]:
        return {name: (out / TRIALS_DIR / str(number) / name).read_bytes() for name in (POLICY_FILE, MODEL_FILE)}

    def validation_call(self, out: Path, trial: FrozenTrial, task: EvalTask, reference: Any) -> Call:
        return evaluate_files, (self._files(out, trial.number), task, reference)

    def env_steps(self, task: EvalTask, trial: FrozenTrial) -> int:
        return trial.user_attrs["result"]["env_steps"]

    def budget(self, trials: Sequence[FrozenTrial]) -> Json:
        results = [t.user_attrs["result"] for t in trials]
        return {
            "agent_steps_per_trial": self.spec.timesteps,
            "action_repeat": self.action_repeat,
            "agent_steps": sum(r["agent_steps"] for r in results),
            "training_env_steps": sum(r["training_env_steps"] for r in results),
        }

    def parameters(self, out: Path, trial: FrozenTrial) -> Json:
        return json.loads((out / TRIALS_DIR / str(trial.number) / METADATA_FILE).read_text())["hyperparams"]

    def policy_files(self, out: Path, summary: Json) -> dict[str, str | bytes]:
        files = self._files(out, summary["best"]["trial"])
        text = files[POLICY_FILE].decode()
        old = tomllib.loads(text)["description"]
        new = f"{old.removesuffix(' (see metadata.json)')}; trial {summary['best']['trial']} of ffarm tune (see tune.json)"
        return {
            POLICY_FILE: text.replace(f"description = {toml_value(old)}", f"description = {toml_value(new)}", 1),
            MODEL_FILE: files[MODEL_FILE],
        }
