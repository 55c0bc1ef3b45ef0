"""A scoring run: evaluate policies on a suite of scenarios, in worker processes or on Ray, and write a leaderboard.

:func:`score` is ``ffarm score`` (:mod:`ffarm.cli.score`) without the argument parsing.
Every (policy, scenario, seed) triple is one episode: a fresh environment built from the
scenario's spec, ``env.reset(seed=seed)``, the policy reset, then ``policy.predict`` (with
``deterministic=True``) until the episode ends (:func:`ffarm.evaluation.rollout.rollout`). The
seeds of one policy not done yet run together, as the rows of one native vector env, when
the policy can (:mod:`ffarm.evaluation.batched`: every shipped policy), with the same numbers;
scenarios whose environments share their settings (:func:`batches`) share one batch, each row
running exactly its own scenario's episode. The metrics of :mod:`ffarm.evaluation.metrics` are
computed from the simulator's true state (not the possibly noisy observation) and each episode is written as soon as it (or
its batch) ends (:mod:`ffarm.scoring.store`, which also says how a rerun resumes). The
policies are those of :mod:`ffarm.policies.sources`, the seeds those of
:mod:`ffarm.evaluation.seeds`, the ranking that of :mod:`ffarm.scoring.ranking`, whose
reference policies (``dsc``, and a scenario's own, e.g. ``dsc-observer`` on ``no-velocity``) join every run.

``results.json``, ``results.csv`` and ``leaderboard.md`` (:mod:`ffarm.scoring.report`)
cover exactly the episodes asked for; other files in ``DIR/episodes`` are left alone. Episodes
are independent and deterministic and the batches do not depend on the number of worker
processes (spawned), which changes the wall time only, never a number. Each batch is one job of
the job runner (:mod:`ffarm.jobs`: where jobs run, the resume rule, the progress bar and what a
Ctrl-C or SIGTERM stops). ``backend="ray"`` runs the same batches as Ray tasks, on a local Ray
or a cluster, with the same numbers: a task *computes* its episodes (:func:`compute_remote`)
and the driver writes each episode's files as its task finishes, so ``--out`` needs no shared
filesystem; a task that fails returns the episodes it finished before the failure, which the
driver writes before raising it, as the local backend keeps them. Policy files (``.zip``,
``policy.toml`` folders, modules) are read by Ray workers at the driver's paths: on a cluster,
they must be installed or on a shared filesystem there (the shipped baselines always are). The
progress bar counts whole episodes, a running batch's as the fractions it reports add up
(reports every :data:`~ffarm.evaluation.rollout.PROGRESS_PERIODS` control periods).
"""

from __future__ import annotations

import dataclasses
import json
import os
import socket
from collections import Counter
from collections.abc import Callable, Collection, Sequence
from concurrent.futures.process import BrokenProcessPool
from contextlib import ExitStack
from pathlib import Path
from typing import Any

from ffarm import cluster
from ffarm.control.policy import MissingObservation
from ffarm.environments.registration import Scenario, episode_steps, load_scenario, suite_names
from ffarm.evaluation.batched import batch_key
from ffarm.evaluation.errors import EvaluationError, UsageError, check_unique
from ffarm.evaluation.rollout import make_env
from ffarm.evaluation.run_control import DEFAULT_EPISODE_TIMEOUT, policy_error
from ffarm.evaluation.seeds import seeds_for
from ffarm.files import FolderError, Kwargs, WriteError, check_writable, claim_folder, data_dir
from ffarm.jobs import Done, Job, Progress, Report, Runner, interrupts, resume
from ffarm.physics.dispatch import one_thread
from ffarm.policies.sources import PolicySource, resolve_policy
from ffarm.scoring.leaderboard import rank_tracks
from ffarm.scoring.plots import PLOTS
from ffarm.scoring.ranking import DEFAULT_REFERENCE, RankingSettings, aggregate_results
from ffarm.scoring.records import StoredEpisode
from ffarm.scoring.report import ScoreResult, write_outputs
from ffarm.scoring.store import (
    EpisodeTask,
    Finished,
    code_fingerprint,
    compute_batch,
    execute_batch,
    series_stride,
    slug,
    write_episode,
)
from ffarm.scoring.tracks import reference_of, tracks_of

DEFAULT_OUT = "results/score"  # results/ is git-ignored
# what a run writes
OUT_ENTRIES = ("episodes", "results.json", "results.csv", "leaderboard.md", "leaderboard.json", "report", *PLOTS)
BATCH_SIZE = 320  # rows of a batch: the default suite's 301 state-track episodes of a policy run as one
BAR_FORMAT = "{desc}: {percentage:3.0f}%|{bar}| {n}/{total_fmt} episodes [{elapsed}<{remaining}]"


def resolve_scenarios(names: Sequence[str] | None) -> list[Scenario]:
    """Scenarios by name or ``.toml`` path (default: the whole shipped suite, :func:`suite_names`)."""
    scenarios = []
    for name in names or suite_names():
        try:
            scenario = load_scenario(name)
        except (ValueError, FileNotFoundError) as err:
            raise UsageError(str(err)) from None
        scenarios.append(scenario)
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
    path = f"envs/{scenario.path.name}" if shipped and scenario.path is not None else str(scenario.path)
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
                episode_steps(scenario.kwargs)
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
    """The indices ``todo`` of ``tasks`` grouped per policy and :func:`~ffarm.evaluation.batched.batch_key`
    (the scenarios whose environments can share a batch: on the default suite, the state track's
    seven, so that a deterministic scenario is no one-row batch of its own; a mixture alone), in
    order, in pieces of at most :data:`BATCH_SIZE`: the same batches for any number of workers."""
    keys = {task.scenario: batch_key(task.env_kwargs) for task in (tasks[i] for i in todo)}
    groups: dict[tuple[str, str, int], list[int]] = {}
    for i in todo:
        task = tasks[i]
        key = keys[task.scenario]
        groups.setdefault((task.policy.name, key or f"alone: {task.scenario}", task.stride), []).append(i)
    return [group[k : k + BATCH_SIZE] for group in groups.values() for k in range(0, len(group), BATCH_SIZE)]


def _accumulate(report: Report) -> Callable[[float], None]:
    """:func:`execute_batch`'s progress (episodes more) as the job runner's (episodes so far)."""
    total = 0.0

    def advance(episodes: float) -> None:
        nonlocal total
        total += episodes
        report(total)

    return advance


def _execute(tasks: Sequence[EpisodeTask], single_threaded: bool, report: Report) -> list[StoredEpisode]:
    """A batch's job on this machine: :func:`execute_batch`, writing its episodes (processes share this disk).
    ``single_threaded``: the workers fill the CPUs, so the kernels run on one thread each
    (:func:`ffarm.physics.dispatch.one_thread`; the same numbers)."""
    if single_threaded:
        one_thread()
    return execute_batch(tasks, _accumulate(report))


def compute_remote(tasks: Sequence[EpisodeTask], report: Report) -> tuple[list[Finished], EvaluationError | None]:
    """A batch's job on Ray: its finished episodes, and the error that stopped it (or ``None``); the driver writes them.

    So a worker on another node never needs the driver's disk. A node that runs another ffarm
    source than the driver (:func:`code_fingerprint`) would give numbers under the wrong hash: refused."""
    if code_fingerprint() != tasks[0].code:
        return [], EvaluationError(
            f"node {socket.gethostname()} runs another ffarm source than the driver; "
            "install the same ffarm on every node of the cluster"
        )
    finished: list[Finished] = []
    try:
        for item in compute_batch(tasks, _accumulate(report)):
            finished.append(item)
    except EvaluationError as err:
        return finished, err
    return finished, None


def _runner(backend: str, workers: int | None, address: str | None, jobs: int) -> Runner:
    if backend == "ray":
        return Runner("ray", workers, address)
    if workers is None or workers <= 1 or jobs <= 1:
        return Runner("serial")
    return Runner("processes", min(workers, jobs))


def run_tasks(
    tasks: Sequence[EpisodeTask],
    workers: int | None,
    progress: bool = True,
    log: Callable[[str], None] = lambda message: None,
    backend: str = "local",
    address: str | None = None,
    replays: bool = False,
) -> list[StoredEpisode]:
    """Run the tasks not done yet (:func:`ffarm.jobs.resume` over :meth:`EpisodeTask.stored`), one job
    of the job runner (:mod:`ffarm.jobs`) per batch (:func:`batches`): ``backend="local"`` serially or
    in ``workers`` spawned processes, ``"ray"`` as Ray tasks (at most ``workers`` at once, ``None``:
    all; on the cluster at ``address``), computed there and written here; the records of all, in order.
    ``replays``: a batch that holds every seed of its (policy, scenario) also writes the replays a
    report shows (:mod:`ffarm.scoring.replays`)."""
    check_backend(backend, address)
    records: dict[int, StoredEpisode]
    records, todo, why = resume(range(len(tasks)), lambda i: tasks[i].stored())
    if records:
        log(f"resuming: {len(records)} of {len(tasks)} episodes already done")
    if why.get("changed"):
        log(f"recomputing {why['changed']} episode(s) whose policy, scenario or code changed since they were written")
    if why.get("unreadable"):
        log(f"recomputing {why['unreadable']} episode(s) whose files are unreadable or incomplete")
    # Longest first (rows x periods), so that the last batch to start is a short one.
    groups = sorted(batches(tasks, todo), key=lambda job: -len(job) * episode_steps(tasks[job[0]].env_kwargs))
    on_ray = backend == "ray"
    fn = compute_remote if on_ray else _execute
    cells = Counter((task.policy.name, task.scenario) for task in tasks)

    def batch(group: list[int]) -> list[EpisodeTask]:  # a cell whose every seed is in the batch writes its replays
        held = Counter((tasks[i].policy.name, tasks[i].scenario) for i in group)
        whole = {cell for cell, count in held.items() if replays and count == cells[cell]}
        return [
            dataclasses.replace(task, replays=True) if (task.policy.name, task.scenario) in whole else task
            for task in (tasks[i] for i in group)
        ]

    local_workers = 1 if on_ray or workers is None else min(workers, len(groups))
    single_threaded = local_workers > 1 and local_workers >= (os.cpu_count() or 1)
    jobs = [
        Job(n, fn, (batch(group),) if on_ray else (batch(group), single_threaded), size=len(group), reports=True)
        for n, group in enumerate(groups)
    ]

    def keep(done: Done[int]) -> None:
        group = groups[done.key]
        if isinstance(done.error, BrokenProcessPool):
            raise EvaluationError(f"a worker process died ({done.error}); rerun with --workers 1 to see why") from None
        if on_ray and done.error is not None:
            raise EvaluationError(
                f"a Ray task died ({type(done.error).__name__}: {done.error}); is the same ffarm installed on every node?"
            ) from None
        if done.error is not None:
            raise done.error
        if not on_ray:
            records.update(zip(group, done.value))
            return
        finished, error = done.value
        records.update((group[k], write_episode(*item)) for k, item in enumerate(finished))
        if error is not None:
            raise error

    bar = Progress(
        len(tasks), len(records), desc="ffarm score", unit="episode", enabled=progress, bar_format=BAR_FORMAT
    )
    with ExitStack() as held:
        held.callback(bar.close)
        if jobs:  # nothing to do needs no Ray
            try:
                runner = held.enter_context(_runner(backend, workers, address, len(jobs)))
            except ConnectionError as err:
                raise UsageError(str(err)) from None
            runner.run(jobs, keep, bar)
    return [records[i] for i in range(len(tasks))]


def check_builds(policies: Sequence[PolicySource], env_kwargs: Kwargs) -> None:
    """Build each policy once on a fresh environment of ``env_kwargs``, so that a broken one fails
    (:class:`UsageError`) before any episode runs; one that cannot act on that observation passes
    (its episodes there fail, unstepped, and the run goes on)."""
    for policy in policies:
        try:
            with interrupts():  # a policy's own KeyboardInterrupt is its build error, a Ctrl-C stops the run
                policy.build(make_env(env_kwargs))
        except MissingObservation:
            pass
        except UsageError:
            raise
        except BaseException as err:
            if not policy_error(err):
                raise
            raise UsageError(f"policy {policy.name!r} cannot be built: {type(err).__name__}: {err}") from None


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
    replays: bool = False,
    built: Collection[str] = (),
) -> ScoreResult:
    """Run (or resume) the episodes and write ``results.json``, ``results.csv``, ``leaderboard.md`` and the plots to ``out``.

    ``out`` is held for the run (:func:`ffarm.files.claim_folder`): a second run on it is
    refused, and so is a non-empty folder that ``ffarm score`` did not make, unless
    ``overwrite``, which removes the files of :data:`OUT_ENTRIES` first (the run starts afresh).

    The ranking's reference policies (``dsc`` and the scenarios' own) are added to ``policies`` when they lack them (and ``log`` says so).

    ``seeds=None`` is the ``auto`` rule of :func:`ffarm.evaluation.seeds.seeds_for`;
    ``duration`` (s) overrides every scenario's horizon; ``episode_timeout`` (s, ``None``: none) is
    every episode's wall-clock limit (:mod:`ffarm.evaluation.run_control`); ``backend``, ``address``,
    ``workers`` and ``replays`` (for a report built after the run): as for :func:`run_tasks`; ``built``:
    the names of policies :func:`check_builds` has built already (``ffarm score`` does it in a child
    process, which keeps torch out of this one). Raises :class:`UsageError` for a bad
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
    check_builds([p for p in policies if p.name not in built], scenario_records[scenarios[0].name]["env"])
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
        records = run_tasks(tasks, workers, progress, log, backend, address, replays)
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
        result.files = write_outputs(result, out, plots, log)
    return result


def made_by_score(out: Path) -> bool:
    """Whether ``out`` (without a marker) is an earlier ffarm score's: an ``episodes`` folder, or its ``results.json``."""
    try:
        return (out / "episodes").is_dir() or "ffarm_version" in json.loads((out / "results.json").read_text())
    except (OSError, ValueError, TypeError):
        return False
