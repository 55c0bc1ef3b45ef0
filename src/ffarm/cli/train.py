"""``ffarm train``: the command line of :func:`ffarm.learning.training.train` (argument parsing only).

::

    ffarm train --algo sac --scenario uncertain --timesteps 60000 --seed 0 --out runs/residual-sac

Each option is a field of :class:`ffarm.learning.hyperparams.TrainConfig` (``--work-dir`` is
``work_dir``, ``--set`` is ``overrides``, ``--no-progress`` clears ``progress``); the defaults
are the dataclass's, read from it here, so they are written once. The run's ``metadata.json``
records the command with every option spelled out (:func:`command_line`, from the parsed
options and the same table of arguments): rerunning it repeats the run, even after a default
has changed. (The command exactly as typed would need ``ffarm.cli.main`` to pass its ``argv``
on; ``run`` only gets the parsed ``Namespace``.)

Why argparse and not a dataclass-to-CLI library such as tyro: ``ffarm`` is one argparse
program whose other subcommands are argparse too, and a library would add a dependency for
this one command; reading the defaults from the dataclass gets the one thing it would give.

A sweep (:mod:`ffarm.learning.sweep`): ``--seeds 0-4`` and/or ``--sweep KEY=V1,V2`` run one
such run per seed and value, in ``OUT/[KEY=V/]seed-S``, one after the other or, with
``--backend ray`` (``--address`` to join a cluster), as parallel Ray tasks::

    ffarm train --seeds 0-4 --sweep learning_rate=1e-3,3e-4 --backend ray --out runs/sweep

Exit status: 0 on success; 2 on a bad argument or hyperparameter (also Ray missing or no
cluster at ``--address``); 1 when runs of a sweep failed (the others are done); 130 when
interrupted (a checkpoint is saved: rerun with ``--resume``, or rerun the sweep).
"""

from __future__ import annotations

import argparse
import dataclasses
import shlex
import sys
from pathlib import Path

import numpy as np

from ffarm.cluster import BACKENDS, check_backend, require_ray
from ffarm.evaluation.errors import UsageError
from ffarm.evaluation.seeds import parse_seeds
from ffarm.files import FolderError, lock_folder
from ffarm.learning.hyperparams import ALGORITHMS, HYPERPARAMS_FILE, TrainConfig, TrainingError, make_plan

SWEEP_OPTIONS = ("seeds", "sweep", "backend", "address")  # options of ffarm.learning.sweep, not of one run
DEFAULTS = {f.name: f.default for f in dataclasses.fields(TrainConfig) if f.default is not dataclasses.MISSING}


def add_arguments(parser: argparse.ArgumentParser) -> list[argparse.Action]:
    """The options of ``ffarm train``; returns their actions (the table :func:`command_line` reads;
    those of :data:`SWEEP_OPTIONS` are the sweep's)."""
    parser.description = "Train a residual RL policy on top of the DSC (or from scratch) with Stable-Baselines3 (see ffarm.learning.training)."
    d = DEFAULTS
    seeds = parser.add_mutually_exclusive_group()
    actions = [
        parser.add_argument(
            "--algo", default=d["algo"], help=f"algorithm: {', '.join(ALGORITHMS)} (default: %(default)s)"
        ),
        parser.add_argument(
            "--scenario", default=d["scenario"], help="scenario name or .toml spec (default: %(default)s)"
        ),
        parser.add_argument(
            "--timesteps",
            type=int,
            default=d["timesteps"],
            metavar="N",
            help="agent steps, over all environments (default: the table's n_timesteps)",
        ),
        seeds.add_argument(
            "--seed",
            type=int,
            default=d["seed"],
            metavar="S",
            help="seed (training envs use training seeds 10000 + 100 S + i up to 100 envs, "
            "ffarm.learning.hyperparams.training_seed beyond; default: %(default)s)",
        ),
        parser.add_argument(
            "--eval-seeds",
            default=d["eval_seeds"],
            metavar="SEEDS",
            help="validation seeds (20000-29999) of the evaluations that pick the best checkpoint, "
            "e.g. 20000-20009 (default: 20000 + j for the table's n_eval_episodes)",
        ),
        parser.add_argument(
            "--out",
            required=True,
            metavar="DIR",
            help="output folder, new or empty (or see --resume, --overwrite): model.zip, policy.toml, "
            "metadata.json, evaluations.json, training_curve.png",
        ),
        parser.add_argument(
            "--work-dir", default=d["work_dir"], metavar="DIR", help="checkpoints, best model, logs (default: OUT/work)"
        ),
        parser.add_argument(
            "--tensorboard",
            default=d["tensorboard"],
            metavar="DIR",
            help="TensorBoard logs: SB3's scalars and the evaluations' eval/p_pos_ratio, eval/energy_ratio "
            "(needs tensorboard, the data extra; default: WORK/tensorboard when it is installed)",
        ),
        parser.add_argument(
            "--base",
            default=d["base"],
            metavar="NAME",
            help="base controller of the residual, or 'none' to learn from scratch (default: %(default)s)",
        ),
        parser.add_argument(
            "--hyperparams",
            default=d["hyperparams"],
            metavar="FILE",
            help=f"hyperparameter file (default: baselines/{HYPERPARAMS_FILE})",
        ),
        parser.add_argument(
            "--set",
            dest="overrides",
            action="append",
            default=[],
            metavar="KEY=VALUE",
            help="override a hyperparameter (TOML value; dotted keys, e.g. env.duration=5); repeatable",
        ),
        parser.add_argument(
            "--threads",
            type=int,
            default=d["threads"],
            metavar="N",
            help="torch threads (results depend on it; default: %(default)s)",
        ),
        parser.add_argument(
            "--resume",
            action="store_true",
            default=d["resume"],
            help="continue from the newest checkpoint in the work folder",
        ),
        parser.add_argument(
            "--overwrite",
            action="store_true",
            default=d["overwrite"],
            help="--out may hold an earlier run: remove the files ffarm train wrote there and in the "
            "work folder first (a fresh run refuses a non-empty --out)",
        ),
        parser.add_argument(
            "--no-progress", dest="progress", action="store_false", default=d["progress"], help="no progress bar"
        ),
    ]
    # The sweep's options (ffarm.learning.sweep, SWEEP_OPTIONS): no single run's command has them.
    return actions + [
        seeds.add_argument(
            "--seeds",
            metavar="SEEDS",
            help="a sweep: one run per seed, e.g. 0-4 or 0,3,7, in "
            "OUT/seed-S (a rerun skips the finished runs and resumes the others)",
        ),
        parser.add_argument(
            "--sweep",
            action="append",
            default=[],
            metavar="KEY=V1,V2",
            help="a sweep: one run per value of a hyperparameter (TOML values, as --set), in "
            "OUT/KEY=V/seed-S; repeatable (every combination); with --seeds, each value with every seed",
        ),
        parser.add_argument(
            "--backend",
            choices=BACKENDS,
            default="local",
            help="where a sweep's runs go: one after the other in this process (default), or one "
            "Ray task of --threads CPUs each, as many at once as the CPUs allow (needs ffarm[ray])",
        ),
        parser.add_argument(
            "--address",
            default=None,
            metavar="ADDR",
            help="with --backend ray: the cluster to join: auto (the running one), host:port or "
            "ray://host:port; default: start a local Ray for the sweep and stop it after",
        ),
    ]


def command_line(actions: list[argparse.Action], args: argparse.Namespace) -> str:
    """``ffarm train`` with every option of ``args`` that has a value, and the switches that are set."""
    words = ["ffarm", "train"]
    for action in actions:
        value, flag = getattr(args, action.dest), action.option_strings[0]
        if action.nargs == 0:  # a switch
            words += [flag] if value != action.default else []
        elif value is not None:
            words += [word for item in (value if isinstance(value, list) else [value]) for word in (flag, str(item))]
    return shlex.join(words)


def _log(message: str) -> None:
    print(message, file=sys.stderr)


def run(args: argparse.Namespace) -> int:
    from ffarm.learning.training import train

    everything = add_arguments(argparse.ArgumentParser())
    actions = [action for action in everything if action.dest not in SWEEP_OPTIONS]  # one run's
    options = {action.dest: getattr(args, action.dest) for action in actions}
    if options["base"].lower() == "none":
        options["base"] = None
    try:
        config = TrainConfig(**options, command=command_line(actions, args))
        if args.seeds is not None or args.sweep:
            return _run_sweep(args, everything, config)
        if args.backend != "local" or args.address is not None:
            raise TrainingError(
                "--backend and --address are for a sweep: give --seeds (--seeds 3 is one run, in OUT/seed-3) or --sweep"
            )
        make_plan(config)  # a bad hyperparameter is refused before --out is made (train() checks it again)
        with lock_folder(Path(config.out), "ffarm train"):
            result = train(config, log=_log)
    except (TrainingError, FolderError) as err:  # FolderError: another run holds --out, or it cannot be written
        print(f"ffarm train: error: {err}", file=sys.stderr)
        return 2
    meta = result.metadata
    if meta["status"] != "finished":
        return 130
    final, ref = meta["final_evaluation"], meta["reference"]
    line = f"ffarm train: {result.timesteps} timesteps in {result.wall_time:.0f} s -> {result.model_path}"
    if final and ref:
        line += (
            f"; evaluation p_pos {np.mean(final['p_pos']):.4g} m s, energy {np.mean(final['energy']):.4g} V² s "
            f"({ref['policy']} alone: {np.mean(ref['p_pos']):.4g} m s, {np.mean(ref['energy']):.4g} V² s)"
        )
    print(line)
    return 0


def _run_sweep(args: argparse.Namespace, everything: list[argparse.Action], config: TrainConfig) -> int:
    """``--seeds`` / ``--sweep``: :func:`ffarm.learning.sweep.run_sweep`; each run records its own ``ffarm train``."""
    from ffarm.learning.sweep import SweepError, expand, parse_sweep, run_sweep

    try:
        seeds = [args.seed] if args.seeds is None else parse_seeds(args.seeds)
        if seeds is None:
            raise UsageError("--seeds: 'auto' is for ffarm score; give seeds, e.g. 0-4")
        check_backend(args.backend, args.address)
        if args.backend == "ray":
            require_ray()
    except (UsageError, ImportError, ValueError) as err:
        raise TrainingError(str(err)) from None
    actions = [action for action in everything if action.dest not in SWEEP_OPTIONS]
    runs = []
    for run in expand(config, seeds, parse_sweep(args.sweep)):
        # A run's command is the single ffarm train that repeats it: its seed, --set items and
        # folder, none of the sweep's switches (so that a rerun with others finds the same runs).
        alone = argparse.Namespace(
            **{
                **vars(args),
                "seed": run.config.seed,
                "overrides": run.config.overrides,
                "out": run.config.out,
                "progress": True,
                "resume": False,
                "overwrite": False,
            }
        )
        command = command_line(actions, alone)
        runs.append(dataclasses.replace(run, config=dataclasses.replace(run.config, command=command)))
    try:
        sweep_command = command_line([a for a in everything if a.dest != "seed" or args.seeds is None], args)
        rows = run_sweep(runs, args.out, args.backend, args.address, args.progress, sweep_command, _log)
    except SweepError as err:
        print(f"ffarm train: runs failed: {err}\nthe others are done; rerun to retry the failed ones", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print(
            "ffarm train: interrupted; the finished runs are kept, and the others resume from their checkpoints "
            "when the sweep is rerun",
            file=sys.stderr,
        )
        return 130
    for row in rows:
        final = f"; evaluation p_pos {np.mean(row['final_p_pos']):.4g} m s" if row["final_p_pos"] else ""
        print(f"{Path(args.out) / row['name']}: {row['status']}, {row['timesteps']} timesteps{final}")
    return 0
