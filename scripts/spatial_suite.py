#!/usr/bin/env python
"""The spatial suite's measurements: per scenario and spatial controller, on the given seeds, the tracking
(mean error, failures) and ``ffarm check-task``'s reach margin and motor use, as a Markdown table.

    nice -n 10 python scripts/spatial_suite.py --seeds 0-4 [--scenarios spatial-circle,...] [--duration 20]

Each episode is :func:`ffarm.evaluation.spatial.spatial_rollout` with the controller's default gains
(``docs/scenarios.md``'s spatial table comes from this output). ``mean error`` is the mean over the
seeds of each episode's mean tracking error (m); a failed episode counts with the error it had.
"""

from __future__ import annotations

import argparse
import sys

import numpy as np

from ffarm.control.spatial import SPATIAL_CONTROLLERS
from ffarm.environments.registration import load_scenario, spatial_scenario_names
from ffarm.evaluation.seeds import parse_seeds
from ffarm.evaluation.spatial import spatial_rollout
from ffarm.scoring.feasibility import RATE_FRACTION
from ffarm.tasks.feasibility import spatial_reach_margin


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", default="0-4")
    parser.add_argument("--scenarios", default=",".join(spatial_scenario_names()))
    parser.add_argument("--policies", default=",".join(SPATIAL_CONTROLLERS))
    parser.add_argument("--duration", type=float, default=None, help="override the episode length (s)")
    args = parser.parse_args(argv)
    seeds = parse_seeds(args.seeds)
    print(f"seeds {args.seeds}; margin: worst reach margin over the seeds (m); rates: peak joint rate / no-load rate")
    print(
        "| scenario | controller | mean error (m) | worst seed's mean error (m) | failures | margin (m) | rates | clipped |"
    )
    print("|---|---|---|---|---|---|---|---|")
    for name in args.scenarios.split(","):
        kwargs = dict(load_scenario(name).kwargs)
        if args.duration is not None:
            kwargs["duration"] = args.duration
        for policy in args.policies.split(","):
            errors, failures, margins, rates, clipped = [], 0, [], [], []
            for seed in seeds or [0]:
                ep = spatial_rollout(policy, kwargs, seed)
                errors.append(ep.mean_error)
                failures += ep.failed
                margins.append(spatial_reach_margin(ep.params.robot, ep.qpos, ep.target, ep.time).worst)
                motor = ep.params.motor
                rates.append(float(np.max(np.abs(ep.qvel[:, 6:]))) * motor.gear * motor.k_e / ep.max_voltage)
                clipped.append(float(np.mean(ep.clipped)))
            print(
                f"| {name} | {policy} | {np.mean(errors):.4f} | {np.max(errors):.4f} | {failures}/{len(errors)} "
                f"| {min(margins):+.3f} | {max(rates):.0%}{'' if max(rates) <= RATE_FRACTION else ' (over)'} "
                f"| {max(clipped):.1%} |",
                flush=True,
            )
    return 0


if __name__ == "__main__":
    sys.exit(main())
