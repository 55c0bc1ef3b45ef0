"""A scoring run: evaluate policies on a suite of scenarios, in worker processes, and write a leaderboard.

:func:`score` is ``ffarm score`` (:mod:`ffarm.cli.score`) without the argument parsing.
Every (policy, scenario, seed) triple is one episode: a fresh environment built from the
scenario's spec, ``env.reset(seed=seed)``, the policy reset, then ``policy.predict`` (with
``deterministic=True``) until the episode ends (:func:`ffarm.evaluation.rollout.rollout`). The
metrics of :mod:`ffarm.evaluation.metrics` are computed from the simulator's true state (not
the possibly noisy observation) and each episode is written as soon as it ends
(:mod:`ffarm.evaluation.store`, which also says how a rerun resumes). The policies are those of
:mod:`ffarm.evaluation.policies`, the seeds those of :mod:`ffarm.evaluation.seeds`, the ranking
that of :mod:`ffarm.evaluation.ranking`.

``results.json``, ``results.csv`` and ``leaderboard.md`` (:mod:`ffarm.evaluation.report`)
cover exactly the episodes asked for; other files in ``DIR/episodes`` are left alone. Episodes
are independent and deterministic, so the number of worker processes (spawned) changes the
wall time only, never a number.
"""

from __future__ import annotations

import multiprocessing
import sys
from collections.abc import Callable, Sequence
from concurrent.futures import FIRST_EXCEPTION, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from pathlib import Path
from typing import Any

from tqdm.auto import tqdm

from ffarm.evaluation.errors import EvaluationError, UsageError, check_unique
from ffarm.evaluation.policies import PolicySource
from ffarm.evaluation.ranking import aggregate_results
from ffarm.evaluation.report import ScoreResult, write_outputs
from ffarm.evaluation.rollout import make_env
from ffarm.evaluation.seeds import seeds_for
from ffarm.evaluation.store import EpisodeTask, code_fingerprint, execute, series_stride, slug
from ffarm.tasks.scenarios import Scenario, data_dir, load_scenario, scenario_names

DEFAULT_OUT = "results/score"  # results/ is git-ignored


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


def _scenario_record(scenario: Scenario, env_kwargs: dict[str, Any]) -> dict[str, Any]:
    shipped = scenario.path is not None and scenario.path.parent == data_dir("envs")
    path = f"envs/{scenario.name}.toml" if shipped else str(scenario.path)
    return {"id": scenario.id, "description": scenario.description, "path": path, "env": env_kwargs}


def plan(policies: Sequence[PolicySource], scenarios: Sequence[Scenario], seeds: list[int] | None, out: Path,
         duration: float | None = None) -> tuple[list[EpisodeTask], dict[str, dict[str, Any]], dict[str, list[int]]]:  # fmt: skip
    """The episode tasks, the scenario records and the seeds per scenario; checks every
    scenario's arguments and that the policies' episode files have distinct names."""
    check_unique("policy file name", [slug(p.name) for p in policies])
    episodes_dir = str(out / "episodes")
    records, seed_map, strides = {}, {}, {}
    for scenario in scenarios:
        env_kwargs = {**scenario.kwargs, **({} if duration is None else {"duration": duration})}
        try:
            strides[scenario.name] = series_stride(env_kwargs)
        except (TypeError, ValueError) as err:
            raise UsageError(f"scenario {scenario.name!r}: {err}") from None
        records[scenario.name] = _scenario_record(scenario, env_kwargs)
        seed_map[scenario.name] = seeds_for(env_kwargs, seeds)
    code = code_fingerprint()
    tasks = [EpisodeTask(policy, s.name, records[s.name]["env"], seed, strides[s.name], episodes_dir, code)
             for policy in policies for s in scenarios for seed in seed_map[s.name]]  # fmt: skip
    return tasks, records, seed_map


def run_tasks(tasks: Sequence[EpisodeTask], workers: int, progress: bool = True,
              log: Callable[[str], None] = lambda message: None) -> list[dict[str, Any]]:  # fmt: skip
    """Run the tasks not done yet (serially or in ``workers`` spawned processes); the records of all, in order."""
    records: dict[int, dict[str, Any]] = {}
    stale = 0
    for i, task in enumerate(tasks):
        done = task.load_done()
        if done is not None:
            records[i] = done
        elif task.record_path.exists():
            stale += 1
    todo = [i for i in range(len(tasks)) if i not in records]
    if records:
        log(f"resuming: {len(records)} of {len(tasks)} episodes already done")
    if stale:
        log(f"recomputing {stale} episode(s) whose policy, scenario or code changed since they were written")
    with tqdm(total=len(tasks), initial=len(records), disable=not progress, unit="episode", desc="ffarm score",
              file=sys.stderr, dynamic_ncols=True) as bar:  # fmt: skip
        if workers <= 1 or len(todo) <= 1:
            for i in todo:
                records[i] = execute(tasks[i])
                bar.update()
        else:
            context = multiprocessing.get_context("spawn")
            with ProcessPoolExecutor(max_workers=min(workers, len(todo)), mp_context=context) as pool:
                futures = {pool.submit(execute, tasks[i]): i for i in todo}
                pending = set(futures)
                try:
                    while pending:
                        finished, pending = wait(pending, return_when=FIRST_EXCEPTION)
                        for future in finished:
                            records[futures[future]] = future.result()
                            bar.update()
                except BrokenProcessPool as err:
                    raise EvaluationError(f"a worker process died ({err}); rerun with --workers 1 to see why") from None
                except BaseException:
                    for future in pending:
                        future.cancel()
                    raise
    return [records[i] for i in range(len(tasks))]


def score(policies: Sequence[PolicySource], scenarios: Sequence[Scenario], seeds: list[int] | None, out: Path, *,
          workers: int = 1, duration: float | None = None, progress: bool = False, plots: bool = True,
          command: str = "ffarm score", log: Callable[[str], None] = lambda message: None) -> ScoreResult:  # fmt: skip
    """Run (or resume) the episodes and write ``results.json``, ``results.csv``, ``leaderboard.md`` and the plots to ``out``.

    ``seeds=None`` is the ``auto`` rule of :func:`ffarm.evaluation.seeds.seeds_for`;
    ``duration`` (s) overrides every scenario's horizon. Raises :class:`UsageError` for a bad
    scenario or a policy that cannot be built (before any episode runs) and
    :class:`EvaluationError` when an episode raises (the finished ones are kept).
    """
    from ffarm import __version__

    out = Path(out)
    tasks, scenario_records, seed_map = plan(policies, scenarios, seeds, out, duration)
    for policy in policies:  # build each policy once here: a broken one fails before any episode runs
        try:
            policy.build(make_env(scenario_records[scenarios[0].name]["env"]))
        except UsageError:
            raise
        except Exception as err:  # noqa: BLE001
            raise UsageError(f"policy {policy.name!r} cannot be built: {type(err).__name__}: {err}") from None
    (out / "episodes").mkdir(parents=True, exist_ok=True)
    records = run_tasks(tasks, workers, progress, log)
    aggregates, leaderboard = aggregate_results(records, [p.name for p in policies], list(scenario_records))
    result = ScoreResult(__version__, command, [p.describe() for p in policies], scenario_records, seed_map,
                         records, aggregates, leaderboard)  # fmt: skip
    write_outputs(result, out, tasks, plots, log)
    return result
