"""``ffarm report RESULTS_DIR``: the static HTML site of a scoring run (:mod:`ffarm.report`).

::

    ffarm report baselines/leaderboard      # then open baselines/leaderboard/report/index.html

Exit status: 0 on success; 2 when the folder lacks ``results.json`` or ``leaderboard.json``
(the message says which), a file cannot be written, or without the ``report`` extra (matplotlib, Jinja).
"""

from __future__ import annotations

import argparse
import sys

REPORT_EXTRA = "pip install 'ffarm[report]'"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.description = "Build the static HTML report of a scoring run in RESULTS_DIR/report (see ffarm.report)."
    parser.add_argument(
        "results_dir",
        metavar="RESULTS_DIR",
        help="an --out folder of ffarm score (results.json, leaderboard.json, episodes/)",
    )
    parser.add_argument(
        "--no-replays", action="store_true", help="do not rerun the replayed episodes (policy pages without replays)"
    )
    parser.add_argument(
        "--workers",
        type=int,
        default=None,
        metavar="N",
        help="processes rerunning the replayed episodes (default: the number of CPUs; replays do not depend on it)",
    )


def _warn(message: str) -> None:
    print(f"ffarm report: {message}", file=sys.stderr)


def write_report(results_dir: str, replays: bool = True, workers: int | None = None, pngs: bool = False) -> int:
    """Build the report (with ``pngs``, ``ffarm score``'s PNG plots too: :func:`ffarm.report.build_report`);
    0, or 2 with a message (shared by ``ffarm score``'s hook)."""
    from ffarm.files import WriteError
    from ffarm.report import ReportError, build_report  # matplotlib and Jinja are imported when used
    from ffarm.scoring.plots import PLOTS

    try:
        index = build_report(results_dir, _warn, replays, workers, pngs)
    except (ReportError, WriteError) as err:
        _warn(f"error: {err}")
        return 2
    except ImportError as err:
        _warn(f"error: the report needs matplotlib and Jinja ({err}); install them with {REPORT_EXTRA}")
        return 2
    if pngs:
        print(f"wrote {', '.join(PLOTS)}")
    print(f"wrote {index} (open it in a browser)")
    return 0


def run(args: argparse.Namespace) -> int:
    if args.workers is not None and args.workers < 1:
        _warn(f"error: --workers must be at least 1, got {args.workers}")
        return 2
    return write_report(args.results_dir, not args.no_replays, args.workers)
