"""``ffarm tune``: the command line of :func:`ffarm.tuning.study.tune` (argument parsing only).

::

    ffarm tune computed-torque --scenario uncertain --trials 100 --seeds 10000-10063 \\
        --validation-seeds 20000-20049 --sampler tpe --sampler-seed 0 --out results/tune/computed-torque
    ffarm tune rl:ppo --scenario uncertain --trials 8 --timesteps 200000 --train-seed 1 \\
        --seeds 10000-10063 --validation-seeds 20000-20049 --out results/tune/residual-ppo

Tunes the ``[search]`` ranges of a shipped baseline (or a config ``.toml``,
:mod:`ffarm.tuning.space`), or with ``rl:<algo>`` the ``[residual.<algo>.search]`` ranges of
the RL hyperparameter file, each trial one ``ffarm train`` run of ``--timesteps`` agent steps
(:mod:`ffarm.tuning.rl`), with Optuna on training seeds, confirms the best trial on
validation seeds and writes a policy folder that ``ffarm score --policies DIR`` ranks
(:mod:`ffarm.tuning.report`). Rerunning the same command resumes the study, or extends it to a
larger ``--trials`` (:mod:`ffarm.tuning.study`). ``--backend ray`` runs ``--jobs`` trials at a
time as Ray tasks, on a local Ray started for the command or, with ``--address``, on a
running cluster (:mod:`ffarm.tuning.backends`).

## Exit status

0 on success; 2 on a bad argument (unknown baseline or scenario, a bad ``[search]`` table,
seeds of the wrong split, a deterministic scenario, an ``--out`` folder holding another study,
that another run writes to, or that is not empty and was not made by ``ffarm tune``,
``--backend ray`` without Ray or without a cluster at ``--address``);
1 when an evaluation raises or a file cannot be written (the study keeps its finished trials:
rerun to resume); 130 when interrupted (likewise).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path
from typing import TYPE_CHECKING

from ffarm.cli import comma_list
from ffarm.cluster import BACKENDS
from ffarm.control import BASELINE_NAMES, BaselineConfig, load_baseline_config
from ffarm.evaluation.errors import EvaluationError, UsageError
from ffarm.evaluation.seeds import parse_seeds, seed_text
from ffarm.files import WriteError
from ffarm.policies.sources import RL_EXTRA
from ffarm.scoring.pipeline import resolve_scenarios
from ffarm.tuning import (
    DEFAULT_OUT,
    DEFAULT_RL_TRIALS,
    DEFAULT_SEEDS,
    DEFAULT_TRIALS,
    DEFAULT_VALIDATION_SEEDS,
    RL_PREFIX,
    SAMPLERS,
    TUNE_EXTRA,
)

if TYPE_CHECKING:
    from ffarm.environments.registration import Scenario
    from ffarm.tuning.rl import RLSubject

RL_OPTIONS = ("timesteps", "train_seed", "base", "hyperparams", "overrides")  # rl:<algo> only


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.description = (
        "Tune with Optuna on training seeds, confirm on validation seeds, write a folder ffarm score ranks "
        "(see ffarm.cli.tune). Two kinds: a controller baseline's [search] ranges (a trial = one evaluation of "
        "--seeds episodes), or rl:<algo>, the search sub-table of [residual.<algo>] in the RL hyperparameter file "
        "(a trial = one ffarm train run of --timesteps agent steps, then the same evaluation of its final model). "
        "Both report the budget as trials x environment steps and wall time."
    )
    parser.add_argument(
        "baseline",
        metavar="BASELINE_OR_TOML_OR_RL",
        help=f"a shipped baseline ({', '.join(BASELINE_NAMES)}), a config .toml, or {RL_PREFIX}<algo> "
        "(sac, td3, ppo: its RL hyperparameters)",
    )
    parser.add_argument(
        "--scenario",
        default="uncertain",
        metavar="LIST",
        help="comma-separated randomized scenario names or .toml specs (default: uncertain)",
    )
    parser.add_argument(
        "--trials",
        type=int,
        metavar="N",
        help="complete trials to reach; a rerun adds the missing ones "
        f"(default: {DEFAULT_TRIALS}, {RL_PREFIX}<algo> {DEFAULT_RL_TRIALS})",
    )
    parser.add_argument(
        "--seeds",
        default=seed_text(list(DEFAULT_SEEDS)),
        metavar="SEEDS",
        help="training seeds of every trial (10000-19999 or >= 30000; default: %(default)s)",
    )
    parser.add_argument(
        "--validation-seeds",
        default=seed_text(list(DEFAULT_VALIDATION_SEEDS)),
        metavar="SEEDS",
        help="validation seeds of the best trial's check (20000-29999; default: %(default)s)",
    )
    parser.add_argument("--sampler", choices=SAMPLERS, default="tpe", help="Optuna sampler (default: tpe)")
    parser.add_argument("--sampler-seed", type=int, default=0, metavar="S", help="the sampler's seed (default: 0)")
    parser.add_argument(
        "--out", metavar="DIR", help=f"output folder; a rerun resumes it (default: {DEFAULT_OUT}/<baseline>)"
    )
    parser.add_argument(
        "--backend",
        choices=BACKENDS,
        default="local",
        help="local: trials one after another here; ray: --jobs trials at a time as Ray tasks",
    )
    parser.add_argument(
        "--address",
        metavar="ADDR",
        help="with --backend ray: join this cluster (auto, host:port or "
        "ray://host:port) instead of starting a local Ray",
    )
    parser.add_argument(
        "--jobs", type=int, metavar="K", help="with --backend ray: trials in flight (default: the cluster's CPUs)"
    )
    parser.add_argument(
        "--duration",
        type=float,
        metavar="SECONDS",
        help="override the scenarios' horizon, for quick checks (the result is not the benchmark's)",
    )
    parser.add_argument(
        "--overwrite",
        action="store_true",
        help="start afresh: remove the files ffarm tune wrote in --out (a study of another search space or "
        "objective too; other files are kept), or write into a non-empty folder ffarm tune did not make",
    )
    parser.add_argument("--no-plots", action="store_true", help="skip history.png and importances.png")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    rl = parser.add_argument_group(f"{RL_PREFIX}<algo> only (a trial is ffarm train's run: see ffarm train --help)")
    rl.add_argument(
        "--timesteps", type=int, metavar="T", help="agent steps of every trial (default: the table's n_timesteps)"
    )
    rl.add_argument(
        "--train-seed",
        type=int,
        metavar="S",
        help="ffarm train's --seed, the same for every trial "
        "(training environments 10000 + 100 S + i; default: 1, apart from the default --seeds)",
    )
    rl.add_argument("--base", metavar="NAME", help="base controller of the residual, or none (default: dsc)")
    rl.add_argument(
        "--hyperparams", metavar="FILE", help="RL hyperparameter file (default: baselines/hyperparams.toml)"
    )
    rl.add_argument(
        "--set",
        dest="overrides",
        action="append",
        metavar="KEY=VALUE",
        help="fix a hyperparameter that is not searched, as ffarm train --set (repeatable)",
    )


def _warn(message: str) -> None:
    print(f"ffarm tune: {message}", file=sys.stderr)


def _command_text(args: argparse.Namespace) -> str:
    parts = ["ffarm tune", args.baseline]
    for option in (
        "scenario",
        "trials",
        "seeds",
        "validation_seeds",
        "sampler",
        "sampler_seed",
        "out",
        "backend",
        "address",
        "jobs",
        "duration",
        *RL_OPTIONS[:-1],
    ):
        value = getattr(args, option)
        if value is not None:
            parts.append(f"--{option.replace('_', '-')} {value}")
    parts += [f"--set {item}" for item in args.overrides or ()]
    return " ".join(parts)


def _seeds(text: str, option: str) -> tuple[int, ...]:
    seeds = parse_seeds(text, option)
    if seeds is None:
        raise UsageError(f"{option}: give seeds (e.g. 10000-10063), not 'auto'")
    return tuple(seeds)


def _baseline(args: argparse.Namespace, scenarios: list[Scenario]) -> BaselineConfig:
    """The controller config to tune: the planar one, or on spatial scenarios its ``[spatial]`` table."""
    given = [f"--{name.replace('_', '-')}" for name in RL_OPTIONS if getattr(args, name) is not None]
    if given:
        raise UsageError(f"{', '.join(given)}: for {RL_PREFIX}<algo> only; {args.baseline} is a controller baseline")
    try:
        return load_baseline_config(args.baseline, robot=_robot(scenarios))
    except (ValueError, FileNotFoundError) as err:
        raise UsageError(str(err)) from None


def _robot(scenarios: list[Scenario]) -> str:
    """``"spatial"`` when every scenario is spatial, ``"planar"`` when none is; a mix is a :class:`UsageError`."""
    spatial = [s.name for s in scenarios if s.spatial]
    if spatial and len(spatial) < len(scenarios):
        raise UsageError(
            f"--scenario: one study tunes one robot's controller; spatial {', '.join(spatial)} with planar "
            + ", ".join(s.name for s in scenarios if not s.spatial)
        )
    return "spatial" if spatial else "planar"


def _rl_subject(args: argparse.Namespace, scenarios: list[Scenario]) -> RLSubject:
    from ffarm.tuning.rl import DEFAULT_TRAIN_SEED, RLSubject

    base = "dsc" if args.base is None else None if args.base.lower() == "none" else args.base
    seed = DEFAULT_TRAIN_SEED if args.train_seed is None else args.train_seed
    try:
        return RLSubject(
            args.baseline.removeprefix(RL_PREFIX),
            scenarios,
            args.timesteps,
            seed,
            base,
            args.hyperparams,
            args.overrides or (),
        )
    except ImportError as err:
        raise UsageError(
            f"{args.baseline} needs stable-baselines3 and torch ({err}); install them with {RL_EXTRA}"
        ) from None


def run(args: argparse.Namespace) -> int:
    try:
        from optuna.exceptions import StorageInternalError

        from ffarm.tuning.report import value_text
        from ffarm.tuning.study import TuneSettings, tune
    except ImportError as err:
        _warn(f"error: ffarm tune needs Optuna ({type(err).__name__}: {err}); install it with {TUNE_EXTRA}")
        return 2
    try:
        rl = args.baseline.startswith(RL_PREFIX)
        try:
            trials = args.trials if args.trials is not None else DEFAULT_RL_TRIALS if rl else DEFAULT_TRIALS
            settings = TuneSettings(
                trials,
                _seeds(args.seeds, "--seeds"),
                _seeds(args.validation_seeds, "--validation-seeds"),
                args.sampler,
                args.sampler_seed,
                args.duration,
            )
        except ValueError as err:
            raise UsageError(str(err)) from None
        scenarios = resolve_scenarios(comma_list(args.scenario))
        subject = _rl_subject(args, scenarios) if rl else _baseline(args, scenarios)
        args.out = args.out or f"{DEFAULT_OUT}/{subject.name}"
        out = Path(args.out)
        if out.exists() and not out.is_dir():
            raise UsageError(f"--out {out} exists and is not a folder")
        start = time.perf_counter()
        result = tune(
            subject,
            scenarios,
            out,
            settings,
            backend=args.backend,
            address=args.address,
            jobs=args.jobs,
            overwrite=args.overwrite,
            progress=not args.no_progress,
            plots=not args.no_plots,
            command=_command_text(args),
            log=_warn,
        )
    except (UsageError, ImportError, ConnectionError) as err:  # --backend ray without Ray, or no cluster at --address
        _warn(f"error: {err}")
        return 2
    except EvaluationError as err:
        _warn(f"evaluation failed: {err}\nthe study keeps its finished trials in {args.out}/study.db; rerun to resume")
        return 1
    except WriteError as err:
        _warn(f"error: {err}\nthe study keeps its finished trials in {args.out}/study.db; rerun to resume")
        return 1
    except StorageInternalError as err:  # the study's database could not be written (a full disk)
        _warn(
            f"error: cannot write {args.out}/study.db: {err}\nthe study keeps its finished trials; free space and "
            "rerun to resume"
        )
        return 1
    except KeyboardInterrupt:
        _warn(f"interrupted; the study keeps its finished trials in {args.out}/study.db; rerun to resume")
        return 130
    summary = result.summary
    best, untuned = summary["best"], summary["untuned"]
    print(
        f"\n{subject.name}: best of {summary['budget']['trials']} trials is trial {best['trial']}, "
        f"score {best['training']['score']:.4g} on the training seeds (untuned {untuned['training']['score']:.4g}), "
        f"{best['validation']['score']:.4g} on the validation seeds (untuned {untuned['validation']['score']:.4g})"
        f"{'' if summary['confirmed'] else ': NOT confirmed'}; {summary['budget']['wall_seconds']:.0f} s of wall time "
        f"running trials, as the README says ({time.perf_counter() - start:.0f} s for this command)"
    )
    for name, value in best["parameters"].items():
        print(f"  {name} = {value_text(value)} (untuned {value_text(untuned['parameters'][name])})")
    print(f"wrote {', '.join(str(p) if i == 0 else p.name for i, p in enumerate(result.files))}")
    return 0
