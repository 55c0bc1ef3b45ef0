"""``ffarm seeds``: the runs of a training sweep, selected on validation seeds and reported on test seeds.

::

    ffarm train --seeds 0-4 --scenario envs/train-mix.toml --out runs/mix   # five training seeds
    ffarm seeds runs/mix --select train-mix --out runs/mix/report           # pick one, report all

Scores every finished run ``SWEEP/seed-S`` on the validation seeds of ``--select`` (default
20000-20049; a mixture member by member), picks the best, then scores every run on the test
seeds of ``--scenarios`` (default: the suite, with the leaderboard's seeds) and writes
``OUT/seeds.json`` and ``OUT/seeds.md``: per scenario and aggregated, each seed's ``p_pos / dsc``,
their interquartile mean over training seeds and its 95% bootstrap interval
(:mod:`ffarm.learning.seed_report`). A rerun resumes the scoring.

``--out`` is held for the run and must be new, empty or made by ``ffarm seeds`` (else
``--overwrite``: :func:`ffarm.files.claim_folder`).

Exit status 0 on success, 2 on a bad argument (no such sweep, unfinished runs, seeds of the wrong split,
an ``--out`` that another run writes to or that ffarm seeds did not make), 1
when an episode or a file write fails and 130 when interrupted (the finished episodes are kept: rerun to resume).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from ffarm.cli import comma_list

OUT_ENTRIES = ("validation", "test", "seeds.json", "seeds.md")  # what ffarm seeds writes to --out


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.description = (
        "Select a sweep's run on validation seeds, report every run on test seeds (see ffarm.cli.seeds)."
    )
    parser.add_argument("sweep", metavar="SWEEP", help="the --out folder of an `ffarm train --seeds` sweep")
    parser.add_argument(
        "--select",
        default="uncertain",
        metavar="LIST",
        help="comma-separated scenarios (names or .toml specs) the selection scores on, a mixture member by member "
        "(default: uncertain)",
    )
    parser.add_argument(
        "--validation-seeds",
        default="20000-20049",
        metavar="SEEDS",
        help="validation seeds of the selection (default: 20000-20049)",
    )
    parser.add_argument(
        "--max-energy",
        type=float,
        default=None,
        metavar="FACTOR",
        help="select only among runs whose median energy is at most FACTOR x the DSC's on every selection scenario",
    )
    parser.add_argument(
        "--scenarios", default=None, metavar="LIST", help="scenarios of the test report (default: the suite)"
    )
    parser.add_argument(
        "--seeds",
        default="auto",
        metavar="SEEDS",
        help="test seeds of the report, or auto (the leaderboard's: seed 0 on deterministic scenarios, 0-49 on randomized ones)",
    )
    parser.add_argument("--out", default=None, metavar="DIR", help="output folder (default: SWEEP/report)")
    parser.add_argument("--workers", type=int, default=None, metavar="N", help="scoring processes (default: all CPUs)")
    parser.add_argument(
        "--overwrite",
        action="store_true",
        help="start afresh: remove the files ffarm seeds wrote in --out (others are kept), or write into a "
        "non-empty folder ffarm seeds did not make",
    )
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")


def run(args: argparse.Namespace) -> int:
    from ffarm.evaluation.errors import EvaluationError, UsageError
    from ffarm.evaluation.seeds import parse_seeds
    from ffarm.files import WriteError, claim_folder
    from ffarm.jobs import Terminated
    from ffarm.learning.seed_report import find_runs, markdown, report
    from ffarm.scoring.pipeline import resolve_scenarios

    out = Path(args.out or Path(args.sweep) / "report")
    log = lambda message: print(message, file=sys.stderr)  # noqa: E731
    try:
        validation = parse_seeds(args.validation_seeds, "--validation-seeds")
        if validation is None:
            raise UsageError("--validation-seeds: give seeds, not auto")
        test = parse_seeds(args.seeds)
        if args.workers is not None and args.workers < 1:
            raise UsageError(f"--workers must be at least 1, got {args.workers}")
        select, scenarios = resolve_scenarios(comma_list(args.select)), resolve_scenarios(comma_list(args.scenarios))
        find_runs(Path(args.sweep))  # a wrong SWEEP is refused before its report folder is made
        with claim_folder(
            out,
            "ffarm seeds",
            OUT_ENTRIES,
            overwrite=args.overwrite,
            legacy=lambda o: (o / "seeds.json").is_file(),
            log=log,
        ):
            content = report(
                Path(args.sweep),
                out,
                select=select,
                scenarios=scenarios,
                validation_seeds=validation,
                test_seeds=test,
                max_energy=args.max_energy,
                workers=args.workers,
                progress=not args.no_progress,
                log=log,
            )
    except (UsageError, ValueError, FileNotFoundError) as err:  # FolderError is a ValueError
        print(f"ffarm seeds: error: {err}", file=sys.stderr)
        return 2
    except (EvaluationError, WriteError) as err:  # as ffarm score: the finished episodes are kept
        print(f"ffarm seeds: error: {err}\nfinished episodes are kept under {out}; rerun to resume", file=sys.stderr)
        return 1
    except KeyboardInterrupt as err:  # also SIGTERM during the scoring (Terminated)
        print(
            f"ffarm seeds: {'terminated' if isinstance(err, Terminated) else 'interrupted'}; finished episodes are kept "
            f"under {out}; rerun to resume",
            file=sys.stderr,
        )
        return 143 if isinstance(err, Terminated) else 130
    print(markdown(content))
    return 0
