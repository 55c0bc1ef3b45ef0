"""``ffarm compare RESULTS POLICY REFERENCE``: one policy of a scoring run against another, paired by seed.

::

    ffarm compare baselines/leaderboard residual-ct-scheduled computed-torque-tuned --track state

Prints, per scenario, the IQM over seeds of POLICY's ``p_pos`` over REFERENCE's on the same seed
with its 95% stratified-bootstrap interval, the probability of improvement, the ratio of median
energies and the failures of each, then the mean over the scenarios (:mod:`ffarm.scoring.compare`).
It reads a finished run and runs no episode.

Exit status 0 on success; 2 when RESULTS has no readable ``results.json``, a policy, scenario or
track is not in it, or the two cannot be compared on the scenarios asked for (the message says which).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from ffarm.cli import comma_list


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.description = "Compare two policies of a scoring run, paired by seed (see ffarm.cli.compare)."
    parser.add_argument(
        "results",
        metavar="RESULTS",
        help="an --out folder of ffarm score, or its results.json (e.g. baselines/leaderboard)",
    )
    parser.add_argument("policy", metavar="POLICY", help="the policy compared")
    parser.add_argument("reference", metavar="REFERENCE", help="the policy it is compared against")
    where = parser.add_mutually_exclusive_group()
    where.add_argument(
        "--track", default=None, metavar="NAME", help="the ranked scenarios of this track of the run (e.g. state)"
    )
    where.add_argument(
        "--scenarios",
        default=None,
        metavar="LIST",
        help="comma-separated scenarios of the run (default: every scenario where both can run)",
    )
    parser.add_argument("--json", action="store_true", help="print the comparison as JSON instead of a table")


def _error(message: str) -> int:
    print(f"ffarm compare: error: {message}", file=sys.stderr)
    return 2


def run(args: argparse.Namespace) -> int:
    from ffarm.scoring.compare import compare
    from ffarm.scoring.records import RecordError
    from ffarm.scoring.result import ScoreResult

    path = Path(args.results)
    path = path / "results.json" if path.is_dir() else path
    try:
        result = ScoreResult.from_json(json.loads(path.read_text()), str(path))
    except FileNotFoundError:
        return _error(f"RESULTS: {path} not found (expected an --out folder of ffarm score or its results.json)")
    except (ValueError, RecordError) as err:  # JSONDecodeError is a ValueError
        return _error(f"RESULTS: {path} is not a results.json of ffarm score ({err})")
    scenarios = comma_list(args.scenarios)
    if args.track is not None:
        tracks = [board.track.name for board in result.leaderboard.boards]
        if args.track not in tracks:
            return _error(f"--track: {args.track!r} is not a track of this run; it has: {', '.join(tracks)}")
        scenarios = list(result.leaderboard.board(args.track).track.scenarios)
    try:
        comparison = compare(result, args.policy, args.reference, scenarios)
    except ValueError as err:
        return _error(str(err))
    print(json.dumps(comparison.to_json(), indent=2) if args.json else comparison.markdown())
    return 0
