"""A scoring run: evaluate policies on a suite of scenarios, in worker processes or on Ray, and write a leaderboard.

:func:`score` is ``ffarm score`` (:mod:`ffarm.cli.score`) without the argument parsing.
Every (policy, scenario, seed) triple is one episode: a fresh environment built from the
scenario's spec, ``env.reset(seed=seed)``, the policy reset, then ``policy.predict`` (with
``deterministic=True``) until the episode ends (:func:`ffarm.evaluation.rollout.rollout`). The
seeds of one (policy, scenario) not done yet run together, as the rows of one native vector
env, when the policy can (:mod:`ffarm.evaluation.batched`: every shipped policy), with the
same numbers. The metrics of :mod:`ffarm.evaluation.metrics` are computed from the simulator's
true state (not the possibly noisy observation) and each episode is written as soon as it (or
its batch) ends (:mod:`ffarm.scoring.store`, which also says how a rerun resumes). The
policies are those of :mod:`ffarm.policies.sources`, the seeds those of
:mod:`ffarm.evaluation.seeds`, the ranking that of :mod:`ffarm.scoring.ranking`, whose
reference policies (``dsc``, and a scenario's own, e.g. ``dsc-observer`` on ``no-velocity``) join every run.

``results.json``, ``results.csv`` and ``leaderboard.md`` (:mod:`ffarm.scoring.report`)
cover exactly the episodes asked for; other files in ``DIR/episodes`` are left alone. Episodes
are independent and deterministic and the batches do not depend on the number of worker
processes (spawned), which changes the wall time only, never a number; a worker ends as soon
as its parent process is gone (e.g. SIGKILLed), so that a killed run leaves no process behind
(rerun it to resume). ``backend="ray"`` runs the same batches as Ray tasks, on a local Ray or
a cluster, with the same numbers (:mod:`ffarm.scoring.ray_backend`). The progress bar counts
whole episodes, a running batch's as the fractions it reports add up (reports every
:data:`~ffarm.evaluation.rollout.PROGRESS_PERIODS` control periods, through a queue from the workers).
"""

from __future__ import annotations

import json
import multiprocessing
import multiprocessing.connection
import os
import sys
import threading
from collections.abc import Callable, Sequence
from concurrent.futures import FIRST_EXCEPTION, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from contextlib import ExitStack
from pathlib import Path
from queue import Empty
from typing import Any

from tqdm.auto import tqdm

from ffarm import cluster
from ffarm.control.policy import MissingObservation
from ffarm.environments.config import EnvConfig
from ffarm.environments.registration import Scenario, load_scenario, scenario_names
from ffarm.evaluation.errors import EvaluationError, UsageError, check_unique
from ffarm.evaluation.rollout import make_env
from ffarm.evaluation.run_control import DEFAULT_EPISODE_TIMEOUT, ignore_interrupts, interrupts, policy_error
from ffarm.evaluation.seeds import seeds_for
from ffarm.files import FolderError, WriteError, check_writable, claim_folder, data_dir
from ffarm.policies.sources import PolicySource, resolve_policy
from ffarm.scoring.leaderboard import rank_tracks
from ffarm.scoring.ranking import DEFAULT_REFERENCE, RankingSettings, aggregate_results
from ffarm.scoring.records import StoredEpisode
from ffarm.scoring.report import PLOTS, ScoreResult, write_outputs
from ffarm.scoring.store import EpisodeTask, code_fingerprint, execute_batch, series_stride, slug
from ffarm.scoring.tracks import reference_of, tracks_of

DEFAULT_OUT = "results/score"  # results/ is git-ignored
# what a run writes
OUT_ENTRIES = ("episodes", "results.json", "results.csv", "leaderboard.md", "leaderboard.json", "report", *PLOTS)
BATCH_SIZE = 64  # most seeds of one (policy, scenario) run as one batch; more run as several
PROGRESS_INTERVAL = 0.2  # s between two looks at the workers' progress reports
BAR_FORMAT = "{desc}: {percentage:3.0f}%|{bar}| {n}/{total_fmt} episodes [{elapsed}<{remaining}]"


def resolve_scenarios(names: Sequence[str] | None) -> list[Scenario]:
    """Scenarios by name or ``.toml`` path (default: the whole shipped suite)."""
    scenarios = []
    for name in names or scenario_names():
        try:
            scenarios.append(load_scenario(name))
        except (ValueError, FileNotFoundError) as err:
            raise UsageError(str(err)) from None
    check_unique("scenario", [s.name for s in scenarios])
    return scenarios


def check_backend(backend: str, address: str | None) -> None:
    """:class:`UsageError` for an unknown backend, an ``address`` without Ray's backend or malformed,
    or Ray's backend without Ray installed (before anything runs)."""
    try:
        cluster.check_backend(backend, address)
        if backend == "ray":
            cluster.require_ray()
    except (ImportError, ValueError) as err:
        raise UsageError(str(err)) from None


def _scenario_record(scenario: Scenario, env_kwargs: dict[str, Any]) -> dict[str, Any]:
    shipped = scenario.path is not None and scenario.path.parent == data_dir("envs")
    path = f"envs/{scenario.path.name}" if shipped else str(scenario.path)
    return {"id": scenario.id, "description": scenario.description, "path": path, "env": env_kwargs}


def plan(
    policies: Sequence[PolicySource],
    scenarios: Sequence[Scenario],
    seeds: list[int] | None,
    out: Path,
    duration: float | None = None,
    timeout: float | None = DEFAULT_EPISODE_TIMEOUT,
) -> tuple[list[EpisodeTask], dict[str, dict[str, Any]], dict[str, list[int]]]:
    """The episode tasks (each with the wall-clock limit ``timeout``, s), the scenario records and the
    seeds per scenario; checks every scenario's arguments and that the policies' episode files have distinct names."""
    check_unique("policy file name", [slug(p.name) for p in policies])
    episodes_dir = str(out / "episodes")
    records, seed_map, strides = {}, {}, {}
    for scenario in scenarios:
        env_kwargs = {**scenario.kwargs, **({} if duration is None else {"duration": duration})}
        try:
            strides[scenario.name] = series_stride(env_kwargs)
        except (TypeError, ValueError) as err:
            try:  # the scenario's own horizon works: it is --duration's fault
                EnvConfig(**scenario.kwargs)
            except (TypeError, ValueError):
                raise UsageError(f"scenario {scenario.name!r}: {err}") from None
            raise UsageError(
                f"--duration {duration:g} does not fit scenario {scenario.name!r} ({err}): give a longer "
                "--duration, or --scenarios without it"
            ) from None
        records[scenario.name] = _scenario_record(scenario, env_kwargs)
        seed_map[scenario.name] = seeds_for(env_kwargs, seeds)
    code = code_fingerprint()
    tasks = [
        EpisodeTask(policy, s.name, records[s.name]["env"], seed, strides[s.name], episodes_dir, code, timeout)
        for policy in policies
        for s in scenarios
        for seed in seed_map[s.name]
    ]
    return tasks, records, seed_map


def batches(tasks: Sequence[EpisodeTask], todo: Sequence[int]) -> list[list[int]]:
    """The indices ``todo`` of ``tasks`` grouped per (policy, scenario), in order, in pieces of at
    most :data:`BATCH_SIZE`: the same batches for any number of workers."""
    groups: dict[tuple[str, str], list[int]] = {}
    for i in todo:
        groups.setdefault((tasks[i].policy.name, tasks[i].scenario), []).append(i)
    return [group[k : k + BATCH_SIZE] for group in groups.values() for k in range(0, len(group), BATCH_SIZE)]


_progress_queue: Any = None  # a worker process's queue to the main process's progress bar


def _init_worker(queue: Any) -> None:
    global _progress_queue
    _progress_queue = queue
    ignore_interrupts()  # a Ctrl-C reaches the process group: the parent stops the run, and ends this worker
    parent = multiprocessing.parent_process()
    if parent is not None:
        threading.Thread(target=_exit_with, args=(parent.sentinel,), daemon=True, name="ffarm-parent-watch").start()


def _exit_with(sentinel: int) -> None:
    """End this worker process as soon as its parent is gone (e.g. SIGKILLed: no shutdown reaches the pool).

    ``sentinel`` is the spawned process's end of a pipe from its parent (multiprocessing's
    ``parent_process().sentinel``), readable once the parent has died: no polling, on every OS
    (unlike Linux's ``PR_SET_PDEATHSIG``, which also fires when the *thread* that started the
    worker ends, and needs ctypes). Finished episodes are on disk already; the running one's
    files, written atomically, are simply absent, so a rerun resumes.
    """
    multiprocessing.connection.wait([sentinel])
    os._exit(1)


def _execute_in_worker(number: int, tasks: Sequence[EpisodeTask]) -> list[StoredEpisode]:
    """:func:`execute_batch` in a worker process, reporting progress as ``(batch number, episodes)``."""
    queue = _progress_queue
    return execute_batch(tasks, None if queue is None else lambda episodes: queue.put((number, episodes)))


class _Bar:
    """The progress bar, in episodes: whole ones for finished batches, fractions reported by running ones."""

    def __init__(self, total: int, done: int, enabled: bool) -> None:
        self.bar = tqdm(
            total=total,
            initial=done,
            disable=not enabled,
            unit="episode",
            desc="ffarm score",
            file=sys.stderr,
            dynamic_ncols=True,
            bar_format=BAR_FORMAT,
        )
        self.whole = done  # episodes of finished batches (and of earlier runs)
        self.running: dict[int, float] = {}  # batch number -> episodes reported so far
        self.finished: set[int] = set()

    def _show(self) -> None:  # whole episodes: those of running batches counted as the fractions reported add up
        self.bar.n = self.whole + int(sum(self.running.values()) + 1e-9)  # a sum, not increments: ends at total exactly
        self.bar.update(0)  # redraws at most every mininterval

    def advance(self, number: int, episodes: float) -> None:
        if number not in self.finished:  # a report can arrive after its batch's result
            self.running[number] = self.running.get(number, 0.0) + episodes
            self._show()

    def finish(self, number: int, size: int) -> None:
        self.running.pop(number, None)
        self.finished.add(number)
        self.whole += size
        self._show()

    def close(self) -> None:
        self.bar.close()


def run_tasks(
    tasks: Sequence[EpisodeTask],
    workers: int | None,
    progress: bool = True,
    log: Callable[[str], None] = lambda message: None,
    backend: str = "local",
    address: str | None = None,
) -> list[StoredEpisode]:
    """Run the tasks not done yet, batch by batch (:func:`batches`, :func:`execute_batch`):
    ``backend="local"`` serially or in ``workers`` spawned processes, ``"ray"`` as Ray tasks
    (at most ``workers`` at once, ``None``: all; :mod:`ffarm.scoring.ray_backend`, on the
    cluster at ``address``); the records of all, in order."""
    check_backend(backend, address)
    records: dict[int, StoredEpisode] = {}
    counts = {"changed": 0, "unreadable": 0}
    for i, task in enumerate(tasks):
        status, done = task.stored()
        if done is not None:
            records[i] = done
        elif status in counts:
            counts[status] += 1
    todo = [i for i in range(len(tasks)) if i not in records]
    if records:
        log(f"resuming: {len(records)} of {len(tasks)} episodes already done")
    if counts["changed"]:
        log(
            f"recomputing {counts['changed']} episode(s) whose policy, scenario or code changed since they were written"
        )
    if counts["unreadable"]:
        log(f"recomputing {counts['unreadable']} episode(s) whose files are unreadable or incomplete")
    # Longest first (rows x periods), so that the last batch to start is a short one.
    jobs = sorted(batches(tasks, todo), key=lambda job: -len(job) * EnvConfig(**tasks[job[0]].env_kwargs).max_steps)
    bar = _Bar(len(tasks), len(records), progress)
    try:
        with interrupts():  # SIGINT and SIGTERM stop the run; a policy's own KeyboardInterrupt fails its episode
            if backend == "ray" and jobs:  # nothing to do needs no Ray
                from ffarm.scoring.ray_backend import run_on_ray

                run_on_ray(tasks, jobs, records, bar, address, workers)
            elif workers is None or workers <= 1 or len(jobs) <= 1:
                for number, job in enumerate(jobs):
                    results = execute_batch(
                        [tasks[i] for i in job], lambda episodes, n=number: bar.advance(n, episodes)
                    )
                    records.update(zip(job, results))
                    bar.finish(number, len(job))
            else:
                _run_in_workers(tasks, jobs, workers, records, bar)
    finally:
        bar.close()
    return [records[i] for i in range(len(tasks))]


def _run_in_workers(
    tasks: Sequence[EpisodeTask], jobs: list[list[int]], workers: int, records: dict[int, StoredEpisode], bar: _Bar
) -> None:
    context = multiprocessing.get_context("spawn")
    queue = context.Queue()

    def drain() -> None:
        while True:
            try:
                number, episodes = queue.get_nowait()
            except Empty:
                return
            bar.advance(number, episodes)

    with ProcessPoolExecutor(
        max_workers=min(workers, len(jobs)), mp_context=context, initializer=_init_worker, initargs=(queue,)
    ) as pool:
        futures = {
            pool.submit(_execute_in_worker, number, [tasks[i] for i in job]): number for number, job in enumerate(jobs)
        }
        pending = set(futures)
        try:
            while pending:
                finished, pending = wait(pending, timeout=PROGRESS_INTERVAL, return_when=FIRST_EXCEPTION)
                drain()
                for future in finished:
                    number = futures[future]
                    records.update(zip(jobs[number], future.result()))
                    bar.finish(number, len(jobs[number]))
        except BrokenProcessPool as err:
            raise EvaluationError(f"a worker process died ({err}); rerun with --workers 1 to see why") from None
        except BaseException:
            for future in pending:
                future.cancel()
            _terminate(pool)
            raise


def _terminate(pool: ProcessPoolExecutor) -> None:
    """End the pool's workers now (a Ctrl-C, SIGTERM or failure): leaving the ``with`` block would wait
    for their batches, forever for a stuck policy. ``_processes`` is private; Python 3.14's
    ``terminate_workers()`` does the same."""
    for process in list((getattr(pool, "_processes", None) or {}).values()):
        process.terminate()


def score(
    policies: Sequence[PolicySource],
    scenarios: Sequence[Scenario],
    seeds: list[int] | None,
    out: Path,
    *,
    workers: int | None = 1,
    duration: float | None = None,
    progress: bool = False,
    plots: bool = True,
    command: str = "ffarm score",
    log: Callable[[str], None] = lambda message: None,
    backend: str = "local",
    address: str | None = None,
    overwrite: bool = False,
    episode_timeout: float | None = DEFAULT_EPISODE_TIMEOUT,
) -> ScoreResult:
    """Run (or resume) the episodes and write ``results.json``, ``results.csv``, ``leaderboard.md`` and the plots to ``out``.

    ``out`` is held for the run (:func:`ffarm.files.claim_folder`): a second run on it is
    refused, and so is a non-empty folder that ``ffarm score`` did not make, unless
    ``overwrite``, which removes the files of :data:`OUT_ENTRIES` first (the run starts afresh).

    The ranking's reference policies (``dsc`` and the scenarios' own) are added to ``policies`` when they lack them (and ``log`` says so).

    ``seeds=None`` is the ``auto`` rule of :func:`ffarm.evaluation.seeds.seeds_for`;
    ``duration`` (s) overrides every scenario's horizon; ``episode_timeout`` (s, ``None``: none) is
    every episode's wall-clock limit (:mod:`ffarm.evaluation.run_control`); ``backend``, ``address`` and
    ``workers``: as for :func:`run_tasks`. Raises :class:`UsageError` for a bad
    scenario, a policy that cannot be built or an output folder that cannot be written (before
    any episode runs), :class:`EvaluationError` when an episode raises and
    :class:`ffarm.files.WriteError` when a file cannot be written (e.g. a full disk); the
    finished episodes are kept.
    """
    from ffarm import __version__

    check_backend(backend, address)  # before any policy is built
    out = Path(out)
    tracks = tracks_of(scenarios)  # UsageError for a track that mixes observations or references
    ranking = RankingSettings(
        scenario_references={s.name: reference_of(s) for s in scenarios if reference_of(s) != DEFAULT_REFERENCE}
    )
    for reference in ranking.references():
        if reference not in [p.name for p in policies]:
            policies = [*policies, resolve_policy(reference)]
            log(f"added {reference!r} to the run: a reference policy of the normalised score")
    tasks, scenario_records, seed_map = plan(policies, scenarios, seeds, out, duration, episode_timeout)
    if seeds is not None and len(seeds) > 1:
        for name in (name for name, run in seed_map.items() if len(run) == 1):
            log(f"{name} draws nothing at random: it runs once (seed {seed_map[name][0]}), whatever --seeds says")
    for policy in policies:  # build each policy once here: a broken one fails before any episode runs
        try:
            with interrupts():  # a policy's own KeyboardInterrupt is its build error, a Ctrl-C stops the run
                policy.build(make_env(scenario_records[scenarios[0].name]["env"]))
        except MissingObservation:
            pass  # it cannot act on this scenario's observation: its episodes there fail (rollout), the run goes on
        except UsageError:
            raise
        except BaseException as err:
            if not policy_error(err):
                raise
            raise UsageError(f"policy {policy.name!r} cannot be built: {type(err).__name__}: {err}") from None
    with ExitStack() as held:
        try:
            held.enter_context(
                claim_folder(out, "ffarm score", OUT_ENTRIES, overwrite=overwrite, legacy=made_by_score, log=log)
            )
            check_writable(out / "episodes")  # a read-only folder fails now, not after the first batch
        except FolderError as err:
            raise UsageError(str(err)) from None
        except WriteError as err:
            raise UsageError(f"--out {out}: {err}") from None
        records = run_tasks(tasks, workers, progress, log, backend, address)
        names = [p.name for p in policies]
        aggregates, _ = aggregate_results(records, names, list(scenario_records), ranking)
        leaderboard = rank_tracks(records, names, tracks, ranking)
        result = ScoreResult(
            __version__,
            command,
            [p.describe() for p in policies],
            scenario_records,
            seed_map,
            records,
            aggregates,
            leaderboard,
            ranking,
        )
        result.files = write_outputs(result, out, tasks, plots, log)
    return result


def made_by_score(out: Path) -> bool:
    """Whether ``out`` (without a marker) is an earlier ffarm score's: an ``episodes`` folder, or its ``results.json``."""
    try:
        return (out / "episodes").is_dir() or "ffarm_version" in json.loads((out / "results.json").read_text())
    except (OSError, ValueError, TypeError):
        return False
