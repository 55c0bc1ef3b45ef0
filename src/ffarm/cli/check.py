"""``ffarm check-task``: is a scenario's target within the arm's reach along the shipped controllers' runs?

::

    ffarm check-task tumbling
    ffarm check-task my-spec.toml --seeds 0-19

Runs the DSC and computed torque (:data:`ffarm.scoring.feasibility.CHECK_POLICIES`) on the
scenario, seed 0 of a deterministic one and seeds 0-4 of a randomized one unless ``--seeds``
says otherwise, and prints, per run, the worst reach margin (:mod:`ffarm.tasks.feasibility`:
the target within 95% of the reach a1 + b1 + a2 + b2 from the shoulder, and 5% of it beyond
the inner radius |a1 + b1 - a2 - b2|), when it occurs and how long the target is out of bounds.
On a spatial scenario (``track = "spatial"``, e.g. ``ffarm check-task spatial-tumbling``) the runs
are the spatial controllers' of those names, the reach the spatial arm's
(:func:`ffarm.tasks.feasibility.spatial_reach_limits`) and the joint rates must stay within 95% of
the motors' no-load rate (:mod:`ffarm.scoring.feasibility`).

## Exit status

0 when every run keeps the target within the margin over the whole horizon; 1 when a run does
not (or its episode failed before the horizon); 2 on a bad argument (unknown scenario, bad
spec file, bad seeds or policy) or a spatial scenario without the ``spatial`` extra.
"""

from __future__ import annotations

import argparse
import sys

from ffarm.cli import comma_list
from ffarm.evaluation.errors import UsageError
from ffarm.evaluation.seeds import parse_seeds
from ffarm.scoring.feasibility import CHECK_POLICIES, CHECK_SEEDS, check_scenario
from ffarm.tasks.feasibility import INNER_FRACTION, OUTER_FRACTION


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.description = "Check that a scenario's target stays within the arm's reach (see ffarm.cli.check)."
    parser.add_argument("scenario", metavar="SPEC_OR_NAME", help="a shipped scenario's name or a .toml spec file")
    parser.add_argument(
        "--seeds",
        default="auto",
        metavar="SEEDS",
        help=f"seeds and inclusive ranges (5, 0-19, 3,7,9001-9010) or auto (default: seed 0 on "
        f"deterministic scenarios, 0-{CHECK_SEEDS - 1} on randomized ones)",
    )
    parser.add_argument(
        "--policies",
        default=",".join(CHECK_POLICIES),
        metavar="LIST",
        help=f"comma-separated policies whose runs are checked (default: {','.join(CHECK_POLICIES)})",
    )


def run(args: argparse.Namespace) -> int:
    from ffarm.environments.registration import load_scenario

    try:
        scenario = load_scenario(args.scenario)
        seeds = parse_seeds(args.seeds)
        policies = comma_list(args.policies)
        if not policies:
            raise UsageError("--policies: give at least one policy")
        checks = check_scenario(scenario, policies, seeds)
    except (UsageError, ValueError, FileNotFoundError, ImportError) as err:  # ImportError: the spatial extra
        print(f"ffarm check-task: error: {err}", file=sys.stderr)
        return 2
    print(
        f"{scenario.name}: target within {OUTER_FRACTION:.0%} of the reach and {INNER_FRACTION:.0%} of it "
        "beyond the inner radius, from the shoulder, over the whole horizon"
    )
    for check in checks:
        print(f"  {'ok  ' if check.feasible else 'FAIL'} {check.describe()}")
    worst = min(checks, key=lambda c: c.result.worst)
    bad = [c for c in checks if not c.feasible]
    verdict = "feasible" if not bad else f"INFEASIBLE on {len(bad)} of {len(checks)} runs"
    print(
        f"{scenario.name}: {verdict}; worst margin {worst.result.worst:+.3f} m ({worst.policy}, seed {worst.seed}, "
        f"t = {worst.result.worst_time:.2f} s)"
    )
    return 0 if not bad else 1


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="ffarm check-task", description="Check a scenario's reach.")
    add_arguments(parser)
    return run(parser.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
