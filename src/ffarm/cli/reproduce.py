"""``ffarm reproduce``: the paper's Section 5 (Figures 3-10) in one command.

Argument parsing only; the runs, numbers, figures and report are :mod:`ffarm.paper`'s
(:func:`ffarm.paper.report.reproduce`).
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path


def _positive(text: str) -> float:
    value = float(text)
    if not (math.isfinite(value) and value > 0):
        raise argparse.ArgumentTypeError(f"must be a positive number, got {text!r}")
    return value


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", type=Path, default=Path("results/reproduce"), help="output folder (default: results/reproduce)")
    parser.add_argument("--duration", type=_positive, default=30.0, help="length of the Figure 3-8 runs in s (default: 30)")
    parser.add_argument("--long-duration", type=_positive, default=120.0,
                        help="length of the improved/conventional runs of Figures 9-10 in s (default: 120)")  # fmt: skip
    parser.add_argument("--window", type=_positive, default=10.0, help="window of the p_pos/p_velo indices in s (default: 10)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")


def run(args: argparse.Namespace) -> int:
    # Imported here so that building the parser (``ffarm --help``) does not load the simulator.
    from ffarm.paper.figures import FIGURES
    from ffarm.paper.report import reproduce

    numbers = reproduce(args.out, args.duration, args.long_duration, args.window, progress=not args.no_progress)
    r = numbers["runs"]["dsc@duration"]
    print(f"wrote {len(FIGURES)} figures, report.md and results.json to {args.out}")
    print(f"improved DSC: peak {r['peak_voltage_V']:.1f} V, final error {r['final_error_m']:.2e} m")
    return 0
