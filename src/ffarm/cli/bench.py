"""``ffarm bench``: the argument parsing of the speed benchmark (:mod:`ffarm.speed.bench` measures)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from ffarm.files import atomic_write


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--num-envs", type=int, default=4096, help="N of the vector and batched rows (default 4096)")
    parser.add_argument("--seconds", type=float, default=1.0, help="seconds per measurement and round (default 1)")
    parser.add_argument("--repeats", type=int, default=3, help="rounds; each rate is the best (default 3)")
    parser.add_argument(
        "--no-compile", action="store_true", help="skip the compile-time measurement (two subprocesses)"
    )
    parser.add_argument(
        "--no-score", action="store_true", help="skip timing the default leaderboard (ffarm score, about 25 s)"
    )
    parser.add_argument(
        "--leaderboard",
        action="store_true",
        help="measure the whole leaderboard instead: ffarm score with plots and report, wall and CPU time, "
        "episodes/s per policy, peak memory (ffarm.speed.leaderboard; minutes)",
    )
    parser.add_argument(
        "--training",
        action="store_true",
        help="measure training throughput instead (PPO updates included: ppo-scratch's configuration "
        "against SB3's default PPO on Pendulum-v1; ffarm.speed.train_bench; a few minutes)",
    )
    parser.add_argument(
        "--train-envs",
        default="64,256,1024",
        help="with --training: the n_envs of the ppo-scratch rows, comma-separated (default 64,256,1024)",
    )
    parser.add_argument(
        "--train-set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="with --training: override a hyperparameter of the ppo-scratch rows, as ffarm train --set; repeatable",
    )
    parser.add_argument(
        "--threads",
        type=int,
        default=1,
        help="with --training: torch threads, as ffarm train --threads (numba's: NUMBA_NUM_THREADS; default 1)",
    )
    parser.add_argument("--out", type=Path, help="also write the report as Markdown to this file")


def run(args: argparse.Namespace) -> int:
    if args.num_envs < 1 or args.seconds <= 0 or args.repeats < 1 or args.threads < 1:
        print("ffarm bench: error: --num-envs, --repeats, --threads must be >= 1 and --seconds > 0", file=sys.stderr)
        return 2
    if args.leaderboard and args.training:
        print("ffarm bench: error: --leaderboard and --training measure different things: give one", file=sys.stderr)
        return 2
    if args.leaderboard:
        from ffarm.speed.leaderboard import measure

        text = "\n".join(measure().lines()) + "\n"
    elif args.training:
        try:
            train_envs = tuple(int(n) for n in args.train_envs.split(","))
        except ValueError:
            train_envs = ()
        if not train_envs or min(train_envs) < 1:
            print(
                f"ffarm bench: error: --train-envs takes positive integers, e.g. 64,256, got {args.train_envs!r}",
                file=sys.stderr,
            )
            return 2
        from ffarm.learning.hyperparams import TrainConfig, TrainingError, make_plan
        from ffarm.speed.train_bench import training_report

        try:  # the overrides' errors now, not after minutes of measurement
            make_plan(TrainConfig(algo="ppo", base=None, overrides=args.train_set, progress=False))
        except TrainingError as err:
            print(f"ffarm bench: error: --train-set: {err}", file=sys.stderr)
            return 2
        text = training_report(train_envs, args.threads, args.train_set, args.repeats)
    else:
        from ffarm.speed.bench import run_bench

        text = run_bench(
            args.num_envs,
            args.seconds,
            args.repeats,
            measure_compile=not args.no_compile,
            measure_score=not args.no_score,
        )
    print(text)
    if args.out:
        atomic_write(args.out, text)
        print(f"written to {args.out}")
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="ffarm bench", description="ffarm's speed against peer environments.")
    add_arguments(parser)
    return run(parser.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
