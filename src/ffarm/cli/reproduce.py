"""``ffarm reproduce``: the paper's Section 5 (Figures 3-10) in one command.

Argument parsing only; the runs, numbers, figures and report are :mod:`ffarm.paper`'s
(:func:`ffarm.paper.report.reproduce`). ``--out`` is held for the run and must be new, empty or
made by ``ffarm reproduce`` (else ``--overwrite``: :func:`ffarm.files.claim_folder`); exit 2 if not.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path
from typing import Any


def _positive(text: str) -> float:
    value = float(text)
    if not (math.isfinite(value) and value > 0):
        raise argparse.ArgumentTypeError(f"must be a positive number, got {text!r}")
    return value


def _json_object(path: Path) -> dict[str, Any]:
    try:
        data = json.loads(path.read_text())
    except (OSError, ValueError):
        return {}
    return data if isinstance(data, dict) else {}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--out", type=Path, default=Path("results/reproduce"), help="output folder (default: results/reproduce)"
    )
    parser.add_argument(
        "--duration", type=_positive, default=30.0, help="length of the Figure 3-8 runs in s (default: 30)"
    )
    parser.add_argument(
        "--long-duration",
        type=_positive,
        default=120.0,
        help="length of the improved/conventional runs of Figures 9-10 in s (default: 120)",
    )
    parser.add_argument(
        "--window", type=_positive, default=10.0, help="window of the p_pos/p_velo indices in s (default: 10)"
    )
    parser.add_argument(
        "--overwrite",
        action="store_true",
        help="write into a non-empty folder ffarm reproduce did not make (only its own files are replaced)",
    )
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")


def run(args: argparse.Namespace) -> int:
    # Imported here so that building the parser (``ffarm --help``) does not load the simulator.
    from ffarm.files import FolderError, claim_folder
    from ffarm.paper.figures import FIGURES
    from ffarm.paper.report import reproduce

    made_by_reproduce = lambda out: "runs" in _json_object(out / "results.json")  # noqa: E731 - an earlier ffarm's folder
    try:
        with claim_folder(
            args.out,
            "ffarm reproduce",
            [*FIGURES, "results.json", "report.md"],
            overwrite=args.overwrite,
            legacy=made_by_reproduce,
            log=lambda message: print(f"ffarm reproduce: {message}", file=sys.stderr),
        ):
            numbers = reproduce(args.out, args.duration, args.long_duration, args.window, progress=not args.no_progress)
    except FolderError as err:
        print(f"ffarm reproduce: error: {err}", file=sys.stderr)
        return 2
    r = numbers["runs"]["dsc@duration"]
    print(f"wrote {len(FIGURES)} figures, report.md and results.json to {args.out}")
    print(f"improved DSC: peak {r['peak_voltage_V']:.1f} V, final error {r['final_error_m']:.2e} m")
    return 0
