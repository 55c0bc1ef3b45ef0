"""``ffarm dataset POLICY --scenario S --seeds TRAINING_SEEDS --out DIR``: rollouts as a Minari dataset (:mod:`ffarm.datasets`).

::

    ffarm dataset dsc --scenario uncertain --seeds 10000-10049 --out datasets
    MINARI_DATASETS_PATH=datasets python -c "import minari; print(minari.load_dataset('ffarm/uncertain/dsc-v0').total_episodes)"

Exit status: 0 on success; 2 on a bad argument (unknown policy or scenario, a test or
validation seed, a dataset that exists, a policy that cannot act on the scenario) or without
the ``data`` extra (Minari).
"""

from __future__ import annotations

import argparse
import math
import sys


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.description = "Record a policy's rollouts as a Minari dataset, on training seeds only (see ffarm.datasets)."
    parser.add_argument(
        "policy",
        metavar="POLICY",
        help="a policy as ffarm score's --policies takes it (baseline, registered, model file, ...)",
    )
    parser.add_argument("--scenario", required=True, help="scenario name or .toml spec")
    parser.add_argument(
        "--seeds",
        required=True,
        metavar="SEEDS",
        help="training seeds, one episode each: 10000-19999 or >= 30000, e.g. 10000-10049",
    )
    parser.add_argument(
        "--out", required=True, metavar="DIR", help="the datasets folder (Minari's MINARI_DATASETS_PATH)"
    )
    parser.add_argument("--id", default=None, metavar="ID", help="the dataset id (default: ffarm/SCENARIO/POLICY-v0)")
    parser.add_argument(
        "--duration", type=float, default=None, metavar="SECONDS", help="override the scenario's horizon"
    )


def run(args: argparse.Namespace) -> int:
    from ffarm.datasets import record_dataset
    from ffarm.evaluation.errors import UsageError
    from ffarm.evaluation.seeds import parse_seeds
    from ffarm.policies.sources import resolve_policy
    from ffarm.scoring.pipeline import resolve_scenarios

    try:
        seeds = parse_seeds(args.seeds)
        if seeds is None:
            raise UsageError("--seeds: give training seeds (e.g. 10000-10049), not auto")
        if args.duration is not None and not (args.duration > 0 and math.isfinite(args.duration)):
            raise UsageError(f"--duration must be a positive number of seconds, got {args.duration}")
        (scenario,) = resolve_scenarios([args.scenario])
        overrides = {} if args.duration is None else {"duration": args.duration}
        path = record_dataset(resolve_policy(args.policy), scenario, seeds, args.out, args.id, overrides)
    except UsageError as err:
        print(f"ffarm dataset: error: {err}", file=sys.stderr)
        return 2
    print(
        f"wrote {path} ({len(seeds)} episodes); read it with MINARI_DATASETS_PATH={args.out} and "
        f"minari.load_dataset({str(path.relative_to(args.out))!r})"
    )
    return 0
