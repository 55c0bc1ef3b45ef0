"""``ffarm score``: the command line of :func:`ffarm.scoring.pipeline.score` (argument parsing only).

::

    ffarm score --policies dsc,dsc-conventional --scenarios paper,uncertain --seeds 0-4 --out DIR

What ``--policies`` accepts: :mod:`ffarm.policies.sources`; ``--seeds``:
:mod:`ffarm.evaluation.seeds`; how a rerun with the same ``--out`` resumes:
:mod:`ffarm.scoring.store`; the ranking: :mod:`ffarm.scoring.ranking`. ``--workers``
changes the wall time only, never a number, and so does ``--backend ray`` (the same batches
as Ray tasks, :func:`ffarm.scoring.pipeline.compute_remote`, :mod:`ffarm.jobs`; ``--address`` joins a running cluster).

## Exit status

0 on success; 2 on a bad argument (unknown policy or scenario, bad seeds, missing model file, a
learned policy without its packages, an ``--out`` folder that cannot be written, that another run
is writing to, or that is not empty and was not made by ``ffarm score``: see ``--overwrite``
and :func:`ffarm.files.claim_folder`), with a message
listing what is available; 1 when an episode raises or a file cannot be written (e.g. a full
disk; the finished episodes are kept, so the rerun resumes); 130 when interrupted (SIGINT), 143
on SIGTERM (the worker processes are ended within seconds, one line says so). With
``--backend ray``, also 2 when Ray is not installed or no cluster answers at ``--address``. A policy
whose action is not numbers of the right shape (``None``, a string, the wrong size) or not
finite fails its episodes, which are scored as failures; the run goes on. So does an episode
over ``--episode-timeout`` (a ``predict`` that never returns) and a policy that raises
``SystemExit`` or ``KeyboardInterrupt`` (:mod:`ffarm.evaluation.run_control`).

The output starts with one line per track: the best policy within the track's energy budget,
its score and interval (:mod:`ffarm.scoring.leaderboard`). Then each track's table fits the
terminal: the whole table when it fits, else its summary (rank, policy, normalised score,
probability of improvement, energy, failures) with the per-scenario columns left to
``leaderboard.md``, which always has every table, and ``leaderboard.json``.
"""

from __future__ import annotations

import argparse
import importlib.util
import math
import os
import shutil
import sys
import textwrap
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ffarm.cli import comma_list
from ffarm.cluster import BACKENDS
from ffarm.control import BASELINE_NAMES
from ffarm.environments.registration import Scenario, spatial_installed, spatial_scenario_names, spec_names, suite_names
from ffarm.evaluation.errors import EvaluationError, UsageError
from ffarm.evaluation.run_control import DEFAULT_EPISODE_TIMEOUT
from ffarm.evaluation.seeds import AUTO_SEEDS, parse_seeds, split_text
from ffarm.files import WriteError
from ffarm.jobs import Done, Job, Runner, Terminated, return_freed_arrays
from ffarm.policies.sources import PolicySource, registered_policies, resolve_policies
from ffarm.scoring.leaderboard import headline
from ffarm.scoring.pipeline import DEFAULT_OUT, check_backend, check_builds, plan, resolve_scenarios, score
from ffarm.scoring.ranking import RANKING_METRIC
from ffarm.scoring.report import format_table, summary_rows, track_rows


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.description = "Evaluate policies on a suite of scenarios and write a leaderboard (see ffarm.cli.score)."
    parser.add_argument(
        "--policies",
        metavar="LIST",
        help="comma-separated: baseline names, registered policies, "
        "SB3 model files (path.zip, ALGO:path.zip), policy folders or module:attribute "
        "(default: every shipped baseline and registered policy)",
    )
    parser.add_argument(
        "--trust",
        action="store_true",
        help="load SB3 model files as Stable-Baselines3 does, unpickling the Python objects they hold "
        "(which runs code from the file); without it such a file is refused (docs/scoring.md, Security)",
    )
    parser.add_argument(
        "--scenarios",
        metavar="LIST",
        help="comma-separated scenario names or .toml spec files (default: the whole suite)",
    )
    parser.add_argument(
        "--seeds",
        default="auto",
        metavar="SEEDS",
        help=f"seeds and inclusive ranges: 5 (seed 5), 0-49 (50 seeds), 3,7,9001-9010; or auto (default: seed 0 on "
        f"deterministic scenarios, {AUTO_SEEDS} seeds on randomized ones)",
    )
    parser.add_argument(
        "--out",
        default=DEFAULT_OUT,
        metavar="DIR",
        help=f"output folder, new or made by ffarm score; a rerun resumes it (default: {DEFAULT_OUT})",
    )
    parser.add_argument(
        "--overwrite",
        action="store_true",
        help="start afresh: remove the files ffarm score wrote in --out (others are kept), or write into a "
        "non-empty folder ffarm score did not make",
    )
    parser.add_argument(
        "--workers",
        type=int,
        default=None,
        metavar="N",
        help="local: parallel processes, each running (policy, scenario) batches of seeds (default: "
        "the number of CPUs); ray: at most N batches at once (default: all, on as many CPUs as the "
        "cluster has); results do not depend on it",
    )
    parser.add_argument(
        "--backend",
        choices=BACKENDS,
        default="local",
        help="where the batches run: worker processes on this machine (default), or Ray tasks "
        "(needs ffarm[ray]; see --address)",
    )
    parser.add_argument(
        "--address",
        default=None,
        metavar="ADDR",
        help="with --backend ray: the cluster to join: auto (the running one), host:port or "
        "ray://host:port (Ray Client); default: start a local Ray for this run and stop it after",
    )
    parser.add_argument(
        "--duration",
        type=float,
        default=None,
        metavar="SECONDS",
        help="override every scenario's horizon, for quick checks (not comparable with the leaderboard)",
    )
    parser.add_argument(
        "--episode-timeout",
        type=float,
        default=DEFAULT_EPISODE_TIMEOUT,
        metavar="SECONDS",
        help="wall-clock limit of an episode (of a batch run together: a policy's seeds, on its scenarios "
        "that share a batch), after which it fails with the reason 'timed out'; 0: no limit (default: %(default)g)",
    )
    parser.add_argument("--no-plots", action="store_true", help="skip the PNG plots and the HTML report")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    parser.add_argument("--no-report", action="store_true", help="skip the HTML report (OUT/report, ffarm report)")
    parser.add_argument("--list", action="store_true", help="list the available policies and scenarios and exit")


def _warn(message: str) -> None:
    print(f"ffarm score: {message}", file=sys.stderr)


def _command_text(args: argparse.Namespace) -> str:
    parts = ["ffarm score"]
    for option in ("policies", "scenarios", "seeds", "duration"):
        value = getattr(args, option)
        if value is not None and not (option == "seeds" and value == "auto"):
            parts.append(f"--{option} {value}")
    return " ".join(parts)


def _installed(module: str) -> bool:
    try:
        return importlib.util.find_spec(module) is not None
    except ImportError:  # a finder that refuses it
        return False


def _compile_kernels(spatial: bool) -> float:
    """Compile (or load from numba's cache) the plant's, the DSC's and the observer's kernels here (with
    ``spatial``, the spatial robot's and its DSC's too), before any worker starts, so that the workers load them
    instead of each compiling them; the seconds taken."""
    from ffarm.environments.registration import load_scenario
    from ffarm.evaluation.batched import build_batched, rollout_batch
    from ffarm.policies.sources import resolve_policy

    start = time.perf_counter()
    runs = [("dsc", "paper"), ("dsc-observer", "no-velocity")] + [("dsc", "spatial-circle")] * spatial
    for policy, scenario in runs:
        kwargs = {**load_scenario(scenario).kwargs, "duration": 0.05}
        batched = build_batched(resolve_policy(policy).build, kwargs, 2)
        if batched is not None:
            rollout_batch(batched, kwargs, [0, 1])
    return time.perf_counter() - start


@dataclass(frozen=True)
class Prepared:
    """What :func:`_prepare` hands back: the resolved policies, the notes resolving them gave, and the
    seconds the kernels took to compile (or load); or the usage ``error`` it met (as text: a
    :class:`UsageError` subclass need not survive pickling out of a child process)."""

    policies: list[PolicySource]
    notes: list[str]
    compile_seconds: float = 0.0
    error: str | None = None


def _prepare(
    specs: list[str] | None, trust: bool, scenarios: list[Scenario], seeds: list[int] | None, duration: float | None
) -> Prepared:
    """Resolve the policies (an SB3 model file's check imports torch), build each once on the first
    scenario (:func:`~ffarm.scoring.pipeline.check_builds`: a broken one fails before any episode
    runs) and compile the kernels (:func:`_compile_kernels`)."""
    notes: list[str] = []
    try:
        policies = resolve_policies(specs, notes.append, trust)
        _, records, _ = plan(policies, scenarios, seeds, Path(DEFAULT_OUT), duration)  # its usage errors first
        check_builds(policies, records[scenarios[0].name]["env"])
    except UsageError as err:
        return Prepared([], notes, error=str(err))
    return Prepared(policies, notes, _compile_kernels(any(s.spatial for s in scenarios)))


def _prepare_apart(in_child: bool, *args: Any) -> Prepared:
    """:func:`_prepare` of ``args``; ``in_child``, in a spawned process of the job runner (it ends with
    this one), so that this process, which runs no episode when workers do, holds neither torch nor
    the compiled code (about 270 MB together) while they run."""
    if not in_child:
        return _prepare(*args)
    done: list[Done[str]] = []
    with Runner("processes", workers=1) as child:
        child.run([Job("prepare", _prepare, args)], done.append)
    if done[0].error is not None:
        raise done[0].error
    prepared: Prepared = done[0].value
    return prepared


def run(args: argparse.Namespace) -> int:
    return_freed_arrays()  # this process holds every episode's record: its freed arrays go back too
    try:
        if args.list:
            print("baselines:", ", ".join(BASELINE_NAMES))
            print("registered:", ", ".join(f"{n} ({p})" for n, p in registered_policies().items()) or "none")
            print("scenarios:", ", ".join(suite_names()))
            if not spatial_installed():
                print("spatial scenarios (need pip install 'ffarm[spatial]'):", ", ".join(spatial_scenario_names()))
            print(
                "training distributions (not in the default suite):",
                ", ".join(sorted(set(spec_names()) - set(suite_names()) - set(spatial_scenario_names()))) or "none",
            )
            return 0
        seeds = parse_seeds(args.seeds)
        check_backend(args.backend, args.address)
        default = None if args.backend == "ray" else os.cpu_count() or 1
        workers = default if args.workers is None else args.workers
        if workers is not None and workers < 1:
            raise UsageError(f"--workers must be at least 1, got {workers}")
        if args.duration is not None and not (args.duration > 0 and math.isfinite(args.duration)):
            raise UsageError(f"--duration must be a positive number of seconds, got {args.duration}")
        if not (args.episode_timeout >= 0 and math.isfinite(args.episode_timeout)):
            raise UsageError(
                f"--episode-timeout must be a number of seconds >= 0 (0: no limit), got {args.episode_timeout}"
            )
        scenarios = resolve_scenarios(comma_list(args.scenarios))
        if args.scenarios is None and not spatial_installed():
            _warn(
                "note: the spatial track is left out: FreeFloatingArm3D-v0 needs MuJoCo (pip install 'ffarm[spatial]')"
            )
        out = Path(args.out)
        if out.exists() and not out.is_dir():
            raise UsageError(f"--out {out} exists and is not a folder")
        if seeds is not None and split_text(seeds) != "test seeds":
            _warn(f"note: --seeds holds {split_text(seeds)}")
        report = not (args.no_report or args.no_plots)
        # With the report, its processes draw the PNG plots beside the report's own (one pool, both at once).
        report_pngs = report and all(map(_installed, ("matplotlib", "jinja2")))
        prepared = _prepare_apart(workers != 1, comma_list(args.policies), args.trust, scenarios, seeds, args.duration)
        for note in prepared.notes:
            _warn(note)
        if prepared.error is not None:
            raise UsageError(prepared.error)
        policies, compiled = prepared.policies, prepared.compile_seconds
        if compiled > 2.0:  # a fresh install: numba caches them, later runs load them in about a second
            _warn(f"compiled the simulator's and the controllers' kernels in {compiled:.0f} s (cached for later runs)")
        start = time.perf_counter()
        result = score(
            policies,
            scenarios,
            seeds,
            out,
            workers=workers,
            duration=args.duration,
            progress=not args.no_progress,
            plots=not (args.no_plots or report_pngs),
            command=_command_text(args),
            log=_warn,
            backend=args.backend,
            address=args.address,
            overwrite=args.overwrite,
            episode_timeout=args.episode_timeout or None,
            replays=report,  # the report's replays, from the run itself
            built=[p.name for p in policies],
        )
    except UsageError as err:
        _warn(f"error: {err}")
        return 2
    except EvaluationError as err:
        _warn(f"evaluation failed: {err}\nfinished episodes are kept in {args.out}/episodes; rerun to resume")
        return 1
    except WriteError as err:
        _warn(
            f"error: {err}\nfinished episodes are kept in {args.out}/episodes; free space (or fix the folder) and rerun to resume"
        )
        return 1
    except KeyboardInterrupt as err:  # also SIGTERM (Terminated): the workers are ended already
        _warn(
            f"{'terminated' if isinstance(err, Terminated) else 'interrupted'}; finished episodes are kept in "
            f"{args.out}/episodes; rerun to resume"
        )
        return 143 if isinstance(err, Terminated) else 130
    width = shutil.get_terminal_size().columns
    fill = lambda text: textwrap.fill(text, width, break_long_words=False, break_on_hyphens=False)  # noqa: E731
    boards = result.leaderboard.boards
    print("\n" + "\n".join(fill(headline(board)) for board in boards) + "\n")
    print(
        fill(
            f"{len(result.episodes)} episodes, {time.perf_counter() - start:.0f} s. Per track: ranked within its energy "
            f"budget by {RANKING_METRIC} / its reference (IQM over seeds, mean over scenarios; 95% stratified "
            "bootstrap); over budget and cannot-run policies below. Tables with every scenario and the "
            "unconstrained ranking: leaderboard.md; machine-readable: leaderboard.json."
        )
    )
    for board in boards:
        table = format_table(*track_rows(result, board))
        if max(map(len, table.splitlines())) > width:
            table = format_table(*summary_rows(board), width=width)
        print(f"\n{board.track.name} track ({board.track.description}):\n{table}")
    ranked = {s for board in boards for s in (*board.track.scenarios, *board.track.unranked)}
    for scenario in (
        s for s in result.scenario_names if s not in ranked
    ):  # unranked, with no ranked scenario beside it
        cells = ", ".join(
            f"{a.policy} {a.mean(RANKING_METRIC):.3g}" for a in result.aggregates if a.scenario == scenario
        )
        print(fill(f"\n{scenario} (unranked): mean {RANKING_METRIC} (m s) {cells}"))
    names = [str(path) if i == 0 else path.name for i, path in enumerate(result.files)]
    print("\n" + fill(f"wrote {', '.join(names)}"))
    if report:
        from ffarm.cli.report import write_report

        write_report(args.out, pngs=report_pngs)  # a report that cannot be built says why; the scores stand (exit 0)
    return 0
