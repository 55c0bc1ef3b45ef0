"""``ffarm tune`` without the argument parsing: an Optuna study of a ``[search]`` space, resumable.

:func:`tune` searches the ranges of a baseline's ``[search]`` table (:mod:`ffarm.tuning.space`)
on training seeds of one or more randomized scenarios, minimising the leaderboard's aggregate
score (:mod:`ffarm.tuning.objective`), then confirms the best trial on validation seeds and
writes a policy folder (:mod:`ffarm.tuning.report`). What a study tunes is its *subject*: a
baseline's gains (:class:`ControllerSubject`, a trial = one evaluation) or an RL algorithm's
hyperparameters (:class:`ffarm.tuning.rl.RLSubject`, a trial = one ``ffarm train`` run, then
the same evaluation of its final model); everything below holds for both. Test seeds are refused
(:func:`ffarm.evaluation.seeds.check_split`), and so are deterministic scenarios (such as
``paper``): every seed gives their one test episode.

## The study

* **Storage**: Optuna's RDB storage in ``DIR/study.db`` (SQLite, in WAL mode: keep ``DIR`` on a
  local disk), the single source of truth; every trial is committed when it is asked and when
  it is told, so a killed run loses at most the trials it was running.
* **Budget** (``tune.json``): complete trials x environment steps (control periods) per trial:
  a controller trial's seeds x scenarios episodes of the scenarios' horizon; an RL trial's
  training steps and then its episodes. Wall time is the time during which a complete trial was
  running (the union of their intervals, so parallel trials count once), beside the trials' own total.
* **Trial 0 is the config itself** (its own values of the searched parameters, enqueued), so
  the tuned result is never worse on the training seeds than the untuned config (if that has
  no failed episode: see failures below).
* **Sampler**: TPE (multivariate, constant liar for parallel trials) or CMA-ES, seeded. The
  sampler asked for the ``k``-th trial (``k`` = trials complete or running) is seeded from
  ``(--sampler-seed, k)``, so the same command on a fresh folder gives the same trials, and
  so does a study killed and resumed (run one trial at a time).
* **Failures**: the value is the leaderboard's aggregate, where a failed episode scores the
  bound; but the IQM trims up to a quarter of a scenario's seeds at each end, so a parameter
  set that crashes on a few seeds would not pay for them (docs/protocol.md, section 3). Each
  trial therefore also records ``failed_episodes`` as an Optuna constraint (feasible when 0):
  TPE prefers feasible trials, and the best trial is the best *feasible* one (the best of all
  only when none is feasible, with a warning). CMA-ES ignores constraints while sampling.
* **Resuming**: rerunning the same command runs only the trials still missing to reach
  ``--trials`` complete ones. A trial left RUNNING (its run was killed, interrupted or
  raised) is marked FAIL and its parameters are asked again first, from scratch: no trial
  counts twice, none is lost. A folder whose study has another search space, objective
  (baseline and its parameters, or algorithm, hyperparameters, steps and seed; scenarios,
  seeds, duration, each scenario's reference, rule) or sampler is refused; a change of ffarm's
  code since the study began only warns. ``out`` is held for the run (:func:`ffarm.files.claim_folder`):
  a second run on it is refused naming the holder, and so is a non-empty folder ffarm tune did
  not make (a project's own README and ``policy.toml`` are never replaced) unless ``overwrite``.
* **Progress**: one bar over the trials, with the time left; on the local backend an RL trial
  advances it as it trains (``ffarm train``'s own bar is off).
"""

from __future__ import annotations

import hashlib
import json
import math
import warnings
from collections.abc import Callable, Iterator, Sequence
from contextlib import ExitStack
from dataclasses import dataclass, field
from datetime import datetime
from pathlib import Path
from typing import Any, cast

import numpy as np
import optuna
from optuna.trial import FrozenTrial, TrialState

from ffarm.control import BaselineConfig
from ffarm.environments.registration import Scenario, control_period, episode_steps
from ffarm.evaluation.errors import EvaluationError, UsageError
from ffarm.evaluation.seeds import check_selectable, check_split
from ffarm.files import FolderError, Json, atomic_write, claim_folder, json_bytes
from ffarm.jobs import Done, Job, Progress, Runner
from ffarm.policies.sources import resolve_policy
from ffarm.scoring.ranking import RANKING_RULE
from ffarm.scoring.records import EpisodeRecord, RecordError
from ffarm.scoring.store import code_fingerprint
from ffarm.scoring.tracks import ENERGY_BUDGET, reference_of
from ffarm.tuning import DEFAULT_SEEDS, DEFAULT_TRIALS, DEFAULT_VALIDATION_SEEDS, SAMPLERS, report
from ffarm.tuning.backends import open_backend, run_all
from ffarm.tuning.objective import EvalTask, reference_records
from ffarm.tuning.space import SearchSpaceError
from ffarm.tuning.storage import STUDY_FILE, best_trial, complete_trials, open_study
from ffarm.tuning.subject import ControllerSubject, Report, Subject

REFERENCE_FILE = "reference.json"
# What ffarm tune writes to --out (--overwrite removes these, and only these): the study, the
# references, the report, the policy (policy.toml, and an RL study's model.zip) and an RL study's trials.
OUT_ENTRIES = (
    STUDY_FILE,
    f"{STUDY_FILE}-wal",
    f"{STUDY_FILE}-shm",
    REFERENCE_FILE,
    report.SUMMARY_FILE,
    report.README_FILE,
    report.HISTORY_PLOT,
    report.IMPORTANCE_PLOT,
    "policy.toml",
    "model.zip",
    "trials",
)
CONSTRAINT = "failed_episodes"
BUDGET_CONSTRAINT = "energy_over_budget"  # max over scenarios of energy ratio / budget - 1: feasible at <= 0
BAR_FORMAT = "{desc}: {percentage:3.0f}%|{bar}| {n:.3g}/{total_fmt} trials [{elapsed}<{remaining}{postfix}]"


@dataclass(frozen=True)
class TuneSettings:
    """A study's settings: ``trials`` to complete, training ``seeds``, ``validation_seeds``, the
    ``sampler`` (:data:`SAMPLERS`) and its ``sampler_seed``, and an optional ``duration`` (s) override."""

    trials: int = DEFAULT_TRIALS
    seeds: tuple[int, ...] = DEFAULT_SEEDS
    validation_seeds: tuple[int, ...] = DEFAULT_VALIDATION_SEEDS
    sampler: str = "tpe"
    sampler_seed: int = 0
    duration: float | None = None

    def __post_init__(self) -> None:
        if isinstance(self.trials, bool) or not isinstance(self.trials, int) or self.trials < 1:
            raise ValueError(f"--trials must be a positive integer, got {self.trials!r}")
        if self.sampler not in SAMPLERS:
            raise ValueError(f"--sampler must be one of {', '.join(SAMPLERS)}, got {self.sampler!r}")
        if isinstance(self.sampler_seed, bool) or not isinstance(self.sampler_seed, int) or self.sampler_seed < 0:
            raise ValueError(f"--sampler-seed must be a non-negative integer, got {self.sampler_seed!r}")
        if self.duration is not None and not (self.duration > 0 and math.isfinite(self.duration)):
            raise ValueError(f"--duration must be a positive number of seconds, got {self.duration!r}")
        for name, seeds, split in (
            ("--seeds", self.seeds, "training"),
            ("--validation-seeds", self.validation_seeds, "validation"),
        ):
            if not seeds:
                raise ValueError(f"{name} must hold at least one seed")
            check_split(seeds, split, name)


@dataclass
class TuneResult:
    """What a study produced: the content of ``tune.json`` and the files written."""

    summary: Json
    files: list[Path] = field(default_factory=list)


def make_sampler(kind: str, seed: int) -> optuna.samplers.BaseSampler:
    """The seeded sampler ``kind`` (:data:`SAMPLERS`)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)  # multivariate and constant_liar
        if kind == "tpe":
            # Multivariate: the gains interact (k1 with k2, kp with kd); the constant liar keeps parallel
            # trials apart (in a sequential study no trial is running at an ask, so it changes nothing).
            return optuna.samplers.TPESampler(seed=seed, multivariate=True, constant_liar=True)
        return optuna.samplers.CmaEsSampler(seed=seed, warn_independent_sampling=False)


def trial_seed(sampler_seed: int, k: int) -> int:
    """The seed of the sampler that asks for the ``k``-th trial (module docstring)."""
    return int(np.random.SeedSequence([sampler_seed, k]).generate_state(1)[0])


def eval_task(scenarios: Sequence[Scenario], seeds: Sequence[int], duration: float | None) -> EvalTask:
    """The :class:`EvalTask` of ``scenarios`` (randomized ones only) on ``seeds``, each normalised by the
    reference ``ffarm score`` uses for it: the one its spec names, else ``dsc``."""
    kwargs, references = {}, {}
    for scenario in scenarios:
        env = {**scenario.kwargs, **({} if duration is None else {"duration": duration})}
        try:
            check_selectable(scenario, "ffarm tune")
        except ValueError as err:
            raise UsageError(str(err)) from None
        kwargs[scenario.name], references[scenario.name] = env, reference_of(scenario)
    return EvalTask(kwargs, tuple(seeds), references)


def _normal(data: Any) -> Any:
    return json.loads(json_bytes(data))  # as a JSON round trip gives it back (tuples as lists, numpy as numbers)


def reference_identity(task: EvalTask) -> Json:
    """Each scenario's reference policy, as ``ffarm score`` describes it (name, kind, fingerprint)."""
    described = {name: resolve_policy(name).describe() for name in task.reference_policies()}
    return {scenario: described[name] for scenario, name in task.reference_map().items()}


def identity(subject: Subject, task: EvalTask, settings: TuneSettings) -> Json:
    """What a study's trial values depend on, besides ffarm's code: a resumed study must match it."""
    return _normal(
        {
            **subject.identity(),
            "scenarios": task.scenarios,
            "seeds": task.seeds,
            "references": reference_identity(task),
            "rule": RANKING_RULE,
            "constraint": [CONSTRAINT, BUDGET_CONSTRAINT],
            "energy_budget": ENERGY_BUDGET,
            "sampler": settings.sampler,
            "sampler_seed": settings.sampler_seed,
        }
    )


def references(out: Path, tasks: dict[str, EvalTask], backend: Runner) -> dict[str, list[EpisodeRecord]]:
    """The references' episode records per split of ``tasks`` (each scenario's reference on it), from
    ``out/reference.json`` when it holds them, whole (:meth:`~ffarm.scoring.records.EpisodeRecord.from_json`),
    for the same references, scenarios, seeds and code; the others are run (each reference of each split
    side by side) and stored."""
    path = out / REFERENCE_FILE
    try:
        stored = json.loads(path.read_text())
    except (OSError, ValueError):
        stored = {}
    if not isinstance(stored, dict):  # e.g. [] or null: a damaged cache, recomputed
        stored = {}
    keys = {
        split: hashlib.sha256(
            json_bytes(
                {
                    "references": reference_identity(task),
                    "scenarios": task.scenarios,
                    "seeds": task.seeds,
                    "code": code_fingerprint(),
                },
                sort_keys=True,
            )
        ).hexdigest()
        for split, task in tasks.items()
    }
    found = {split: _stored_records(stored.get(split), keys[split], f"{path}, {split}") for split in tasks}
    records = {split: part for split, part in found.items() if part is not None}
    missing = [split for split in tasks if split not in records]
    if missing:
        calls = [(split, name) for split in missing for name in tasks[split].reference_policies()]
        results = run_all(backend, [(reference_records, (tasks[split], name)) for split, name in calls])
        for split in missing:
            records[split] = [r for (of, _), part in zip(calls, results) if of == split for r in part]
            stored[split] = {
                "key": keys[split],
                "references": tasks[split].reference_map(),
                "seeds": tasks[split].seeds,
                "records": [r.to_json() for r in records[split]],
            }
        atomic_write(path, json_bytes(stored))
    return {split: records[split] for split in tasks}


def _stored_records(entry: Any, key: str, where: str) -> list[EpisodeRecord] | None:
    """A split's records in ``reference.json`` if it holds them for ``key``, whole; else ``None`` (recomputed)."""
    if not (isinstance(entry, dict) and entry.get("key") == key and isinstance(entry.get("records"), list)):
        return None
    try:
        return [EpisodeRecord.from_json(r, f"{where}, record {i}") for i, r in enumerate(entry["records"])]
    except RecordError:
        return None


def _tell(study: optuna.Study, trial: optuna.Trial, result: Json) -> None:
    trial.set_user_attr("result", {k: v for k, v in result.items() if k != "score"})  # one attribute: one SQLite commit
    trial.set_constraint(CONSTRAINT, result["n_failed"])
    trial.set_constraint(BUDGET_CONSTRAINT, over_budget(result))
    study.tell(trial, result["score"])


def over_budget(result: Json) -> float:
    """How far a trial's largest energy ratio over the scenarios is above the budget, as a fraction of it (<= 0: within)."""
    return max(result["energy_ratio"].values()) / ENERGY_BUDGET - 1.0


def _postfix(study: optuna.Study) -> str:
    best = best_trial(study)
    result = best.user_attrs["result"]
    flags = [flag for flag, bad in (("failures", result["n_failed"]), ("over budget", over_budget(result) > 0)) if bad]
    return f"best {best.value:.4g} (trial {best.number}{''.join(', ' + f for f in flags)})"


def run_trials(
    study: optuna.Study,
    runner: Runner,
    subject: Subject,
    out: Path,
    task: EvalTask,
    reference: list[EpisodeRecord],
    settings: TuneSettings,
    progress: bool,
) -> None:
    """Ask, run (up to ``runner.limit`` at a time, as jobs of :mod:`ffarm.jobs`) and tell trials until
    ``settings.trials`` are complete; a trial is asked only when it can start."""
    complete = len(complete_trials(study))
    reference_ref = runner.put(reference)
    pending: dict[int, optuna.Trial] = {}
    bar = Progress(
        settings.trials,
        min(complete, settings.trials),
        desc=f"ffarm tune {subject.name}",
        unit="trial",
        enabled=progress,
        bar_format=BAR_FORMAT,
        whole=False,
    )

    def reporter(number: int) -> Report | None:
        if runner.ray is not None:
            return None  # a Ray task cannot call back; the bar moves when it ends
        return lambda fraction: bar.advance(number, fraction)

    def trials() -> Iterator[Job[int]]:
        while complete + len(pending) < settings.trials:
            study.sampler = make_sampler(settings.sampler, trial_seed(settings.sampler_seed, complete + len(pending)))
            trial = study.ask(dict(subject.space))
            fn, args = subject.trial_call(out, trial.number, trial.params, task, reference_ref, reporter(trial.number))
            pending[trial.number] = trial
            yield Job(trial.number, fn, args)

    def tell(done: Done[int]) -> None:
        nonlocal complete
        if done.error is not None:
            numbers = ", ".join(str(number) for number in pending)
            raise EvaluationError(
                f"trial(s) {numbers} raised {type(done.error).__name__}: {done.error}"
            ) from done.error
        trial = pending.pop(done.key)
        _tell(study, trial, subject.kept(out, trial.number, done.value))
        complete += 1
        bar.bar.set_postfix_str(_postfix(study), refresh=False)

    if complete:
        bar.bar.set_postfix_str(_postfix(study))
    try:  # interrupted, the pending trials stay RUNNING: the next run fails them and asks them again
        runner.run(trials(), tell, bar)
    finally:
        bar.close()


def _budget(study: optuna.Study, subject: Subject, task: EvalTask, validation: EvalTask) -> Json:
    trials = complete_trials(study)
    seconds = {name: episode_steps(kwargs) * control_period(kwargs) for name, kwargs in task.scenarios.items()}
    per_trial = sum(seconds.values()) * len(task.seeds)
    return {
        "trials": len(trials),
        "seeds": len(task.seeds),
        "scenarios": len(task.scenarios),
        "episodes_per_trial": task.episodes,
        "simulated_seconds_per_episode": seconds,
        "simulated_seconds": len(trials) * per_trial,
        **subject.budget(trials),
        "env_steps": sum(subject.env_steps(task, t) for t in trials),
        "wall_seconds": _busy_seconds(trials),
        "evaluation_seconds": sum(t.user_attrs["result"]["wall_seconds"] for t in trials),
        "unfinished_trials": len(study.get_trials(deepcopy=False, states=(TrialState.FAIL,))),
        "not_counted": "the references' episodes (once per split) and the two validation runs "
        f"({2 * validation.episodes} episodes)",
    }


def tune(
    subject: BaselineConfig | Subject,
    scenarios: Sequence[Scenario],
    out: Path,
    settings: TuneSettings = TuneSettings(),
    *,
    backend: str = "local",
    address: str | None = None,
    jobs: int | None = None,
    overwrite: bool = False,
    progress: bool = False,
    plots: bool = True,
    command: str = "ffarm tune",
    log: Callable[[str], None] = lambda message: None,
) -> TuneResult:
    """Run (or resume) the study of ``subject`` (a baseline config, or a :class:`Subject` such as
    :class:`ffarm.tuning.rl.RLSubject`) on ``scenarios`` in ``out`` and write the tuned folder there.

    Raises :class:`UsageError` (a bad search space, a deterministic scenario, another study in
    ``out``, bad backend options) before any episode runs, :class:`EvaluationError` when a
    trial raises (the study keeps its finished trials) and :class:`ffarm.files.WriteError`.
    """
    from ffarm import __version__

    if isinstance(subject, BaselineConfig):
        try:
            subject = ControllerSubject(subject)
        except SearchSpaceError as err:
            raise UsageError(str(err)) from None
    task = eval_task(scenarios, settings.seeds, settings.duration)
    validation = eval_task(scenarios, settings.validation_seeds, settings.duration)
    out = Path(out)
    with ExitStack() as held:
        try:
            held.enter_context(
                claim_folder(
                    out,
                    "ffarm tune",
                    OUT_ENTRIES,
                    overwrite=overwrite,
                    log=log,
                    legacy=lambda out: (out / STUDY_FILE).is_file(),
                )
            )
        except FolderError as err:
            raise UsageError(str(err)) from None
        runner = held.enter_context(open_backend(backend, address, jobs))
        study = open_study(out, subject, identity(subject, task, settings), log)
        refs = references(out, {"training": task, "validation": validation}, runner)
        run_trials(study, runner, subject, out, task, refs["training"], settings, progress)
        best = best_trial(study, log)
        untuned = next(t for t in complete_trials(study) if t.user_attrs.get("untuned"))
        tuned_validation, untuned_validation = run_all(
            runner, [subject.validation_call(out, trial, validation, refs["validation"]) for trial in (best, untuned)]
        )
        summary = {
            "ffarm_version": __version__,
            "command": command,
            "baseline": subject.describe(task),
            "scenarios": task.scenarios,
            "seeds": list(task.seeds),
            "validation_seeds": list(validation.seeds),
            "sampler": {"kind": settings.sampler, "seed": settings.sampler_seed, "backend": backend},
            "search_space": subject.search,
            "objective": {
                "rule": RANKING_RULE,
                "references": task.reference_map(),
                "constraint": f"{CONSTRAINT} = 0 and {BUDGET_CONSTRAINT} <= 0 on "
                "the training seeds: no failed episode, and on every scenario a "
                f"median energy at most {ENERGY_BUDGET:g}x the reference's",
                "energy_budget": ENERGY_BUDGET,
            },
            "budget": _budget(study, subject, task, validation),
            "best": {
                "trial": best.number,
                "parameters": best.params,
                "training": _trial_json(best),
                "validation": tuned_validation,
            },
            "untuned": {
                "trial": untuned.number,
                "parameters": untuned.params,
                "training": _trial_json(untuned),
                "validation": untuned_validation,
            },
            "confirmed": (
                tuned_validation["score"] <= untuned_validation["score"]
                and tuned_validation["n_failed"] == 0
                and over_budget(tuned_validation) <= 0
            ),
            "reference": {split: _reference_json(records) for split, records in refs.items()},
            "parameters": subject.parameters(out, best),
        }
        if not summary["confirmed"]:
            log(
                f"warning: on the validation seeds the best trial scores {tuned_validation['score']:.4g} "
                f"({tuned_validation['n_failed']} failed, energy up to {max(tuned_validation['energy_ratio'].values()):.3g}x "
                f"the reference's) against the untuned config's {untuned_validation['score']:.4g}"
            )
        return TuneResult(
            summary, report.write_outputs(out, summary, study, subject.policy_files(out, summary), plots, log)
        )


def _busy_seconds(trials: Sequence[FrozenTrial]) -> float:
    """Wall time (s) during which at least one of ``trials`` ran: the union of their start-to-end intervals."""
    total, end = 0.0, None
    # a complete trial has both times
    spans = [(t.datetime_start, t.datetime_complete) for t in trials]
    for start, stop in sorted(cast(list[tuple[datetime, datetime]], spans)):
        if end is None or start > end:
            total, end = total + (stop - start).total_seconds(), stop
        elif stop > end:
            total, end = total + (stop - end).total_seconds(), stop
    return total


def _trial_json(trial: FrozenTrial) -> Json:
    return {
        "score": trial.value,
        **{k: trial.user_attrs["result"][k] for k in ("n_failed", "per_scenario", "mean_p_pos", "energy_ratio")},
    }


def _reference_json(records: list[EpisodeRecord]) -> Json:
    """Per scenario, its reference (``policy``), the reference's mean ``p_pos`` (m s) and failures."""
    scenarios: dict[tuple[str, str], list[EpisodeRecord]] = {}
    for record in records:
        scenarios.setdefault((record.scenario, record.policy), []).append(record)
    return {
        name: {
            "policy": policy,
            "mean_p_pos": float(np.mean([r.number("p_pos") for r in rs])),
            "n_failed": sum(bool(r.metrics["failed"]) for r in rs),
        }
        for (name, policy), rs in scenarios.items()
    }
