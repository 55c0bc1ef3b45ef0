"""The episodes of a scoring run as tasks and files: run them, write their records, resume by hash.

Every (policy, scenario, seed) triple is an :class:`EpisodeTask`. :func:`execute_batch` runs
tasks of one policy together (several scenarios of one batch key as the members of one mixture): as one batch of the native vector env
(:func:`ffarm.evaluation.batched.rollout_batch`) when the policy can run batched
(:func:`ffarm.evaluation.batched.batched_policy`), else one by one (:func:`execute`, through
:func:`ffarm.evaluation.rollout.rollout`); the numbers are the same either way. Every episode is
written to ``DIR/episodes/<policy>__<scenario>__<seed>.json`` (metrics, how the episode
ended; on a mixture, ``member``: the name of the member the episode drew (its reset's
``info["member"]``), a key that records of other scenarios do not have) with the time
series for the plots in a ``.npz`` beside it, atomically, as soon as it (or its batch) ends. Computing and writing are
two steps (:func:`compute_batch`, :func:`write_episode`): a local worker process does both (it
shares the disk); a Ray task only computes, and the driver writes what it returns
(:func:`ffarm.scoring.pipeline.compute_remote`).

## Resuming

Each episode file stores a hash of everything its numbers depend on: the policy (its name,
kind, source and a hash of its configuration, model file or module), the scenario's
environment arguments (after ``--duration``), the seed, and the source of the ffarm package
except the other commands' modules (:func:`code_fingerprint`; stale numbers are worse than a
rerun). A rerun with the same ``--out`` skips the episodes whose file exists with the same hash
and *recomputes* (overwrites) those whose hash differs, and those whose files are unreadable or
incomplete (a record that is not JSON or lacks a field, a series that does not load or lacks a
key: :meth:`EpisodeTask.stored`); the log says which of the two and how many. A batch holds
only the seeds not done.
Which seeds share a batch changes no number (``tests/test_batched.py``), so the hash leaves it out.
"""

from __future__ import annotations

import functools
import hashlib
import io
import json
import math
import re
import time
import traceback
import zipfile
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ffarm.environments.registration import episode_steps
from ffarm.evaluation import metrics
from ffarm.evaluation.batched import build_batched, merged_scenarios, rollout_batch
from ffarm.evaluation.errors import EvaluationError
from ffarm.evaluation.rollout import Episode, Progress, rollout
from ffarm.evaluation.run_control import policy_error
from ffarm.files import Json, Kwargs, atomic_write, json_bytes
from ffarm.policies.sources import PolicySource
from ffarm.scoring.records import MetricValue, RecordError, StoredEpisode
from ffarm.scoring.replays import batch_replays, replay_path, write_replay

MAX_SERIES_SAMPLES = 1000  # time-series samples kept per episode for the plots
# Subpackages of ffarm that scoring never runs: the command line, the other commands and the HTML report.
# Everything else is hashed, including ffarm.learning (policy.toml wrappers such as the residual).
UNHASHED_PACKAGES = ("cli", "paper", "speed", "tuning", "report", "datasets")
# Modules that only summarize or schedule episodes or runs: changing the ranking, the tables,
# the plots, the batching or where they run (Ray) never changes an episode's numbers, so it recomputes nothing.
UNHASHED_MODULES = (
    "evaluation/statistics.py",
    "evaluation/seeds.py",
    *(
        f"scoring/{name}.py"
        for name in ("ranking", "records", "result", "report", "plots", "pipeline", "replays", "compare")
    ),
    *(f"jobs/{name}.py" for name in ("__init__", "executors", "signals")),
    "cluster.py",
    "learning/sweep.py",
)
PACKAGE_ROOT = Path(__file__).resolve().parents[1]  # src/ffarm


def slug(text: str) -> str:
    """``text`` as a file-name part: runs of other characters than letters, digits, ``._-`` become ``_``."""
    return re.sub(r"[^A-Za-z0-9._-]+", "_", text).strip("_") or "_"


def episode_key(policy: str, scenario: str, seed: int) -> str:
    """An episode's file name without its suffix (``.json`` record, ``.npz`` series) in a run's ``episodes`` folder."""
    return f"{slug(policy)}__{slug(scenario)}__{seed}"


def fingerprint_files() -> list[Path]:
    """The source files :func:`code_fingerprint` hashes: every module of ffarm outside
    :data:`UNHASHED_PACKAGES` and :data:`UNHASHED_MODULES`."""

    def hashed(path: Path) -> bool:
        relative = path.relative_to(PACKAGE_ROOT)
        return relative.parts[0] not in UNHASHED_PACKAGES and relative.as_posix() not in UNHASHED_MODULES

    return [path for path in sorted(PACKAGE_ROOT.rglob("*.py")) if hashed(path) and "__pycache__" not in path.parts]


@functools.lru_cache(maxsize=1)
def code_fingerprint() -> str:
    """Hash of the ffarm source a score depends on (simulator, scenarios, controllers, wrappers,
    residual policies, metrics, this episode loop): after a change to ffarm, a rerun recomputes
    its episodes."""
    digest = hashlib.sha256()
    for path in fingerprint_files():
        digest.update(path.relative_to(PACKAGE_ROOT).as_posix().encode() + b"\0" + path.read_bytes())
    return digest.hexdigest()


def series_stride(env_kwargs: Mapping[str, Any]) -> int:
    """Keep every ``stride``-th sample for the plots: at most :data:`MAX_SERIES_SAMPLES`."""
    return max(1, math.ceil((episode_steps(env_kwargs) + 1) / MAX_SERIES_SAMPLES))


@dataclass
class EpisodeOutcome:
    """A finished episode: its metrics, how it ended, and the time series kept for the plots."""

    metrics: dict[str, MetricValue]
    steps: int
    duration: float
    termination_reason: str | None
    series: dict[str, np.ndarray]
    member: str | None = None  # the mixture member drawn (Episode.member)
    replay: Json | None = None  # its replay's frames, when a report shows it (ffarm.scoring.replays)


def run_episode(
    source: PolicySource,
    env_kwargs: Mapping[str, Any],
    seed: int,
    stride: int = 1,
    progress: Progress | None = None,
    timeout: float | None = None,
) -> EpisodeOutcome:
    """Run one episode of ``source`` on the environment of ``env_kwargs`` from ``seed`` (at most
    ``timeout`` s of wall time); keep every ``stride``-th sample of the time, the tracking error
    and the x-y paths (float32)."""
    return outcome(rollout(source.build, env_kwargs, seed, progress=progress, timeout=timeout), stride)


def outcome(episode: Episode, stride: int = 1) -> EpisodeOutcome:
    """An episode's metrics, how it ended, and every ``stride``-th sample of its series (float32)."""
    signals = episode.signals
    series = {
        "time": episode.time,
        "position_error": signals.position_error,
        "ee_pos": episode.ee_pos,
        "target_pos": episode.target_pos,
    }
    return EpisodeOutcome(
        metrics.episode_metrics(signals),
        signals.steps,
        signals.duration,
        signals.termination_reason,
        {key: value[::stride].astype(np.float32) for key, value in series.items()},
        episode.member,
    )


@dataclass(frozen=True)
class EpisodeTask:
    """One (policy, scenario, seed) episode to run; picklable for worker processes.

    ``code`` is :func:`code_fingerprint` as the main process saw it when planning; ``timeout``:
    the episode's wall-clock limit (s; :mod:`ffarm.evaluation.run_control`), not in its hash;
    ``replays``: its batch holds every seed of its (policy, scenario), so it writes the replays a
    report shows (:mod:`ffarm.scoring.replays`; not in the hash either: no number depends on it).
    """

    policy: PolicySource
    scenario: str
    env_kwargs: Kwargs
    seed: int
    stride: int
    episodes_dir: str
    code: str
    timeout: float | None = None
    replays: bool = False

    @property
    def key(self) -> str:
        return episode_key(self.policy.name, self.scenario, self.seed)

    @property
    def config(self) -> Json:
        """Everything the episode's numbers depend on."""
        return {
            "policy": self.policy.describe(),
            "scenario": self.scenario,
            "env": self.env_kwargs,
            "seed": self.seed,
            "code": self.code,
        }

    @property
    def config_hash(self) -> str:
        return hashlib.sha256(json_bytes(self.config, sort_keys=True)).hexdigest()[:16]

    @property
    def record_path(self) -> Path:
        return Path(self.episodes_dir) / f"{self.key}.json"

    @property
    def series_path(self) -> Path:
        return Path(self.episodes_dir) / f"{self.key}.npz"

    def stored(self) -> tuple[str, StoredEpisode | None]:
        """What the episode's files hold: ``("done", record)`` when they are this exact episode,
        whole; else ``("missing", None)``, ``("changed", None)`` (written for another policy,
        scenario or code: another ``config_hash``) or ``("unreadable", None)`` (a truncated or
        corrupt record or series, or one whose fields are not what ffarm writes (:class:`RecordError`,
        :meth:`StoredEpisode.from_json`); e.g. after a disk error)."""
        try:
            text = self.record_path.read_bytes()
        except FileNotFoundError:
            return "missing", None
        except OSError:
            return "unreadable", None
        try:
            record = json.loads(text)
        except ValueError:
            return "unreadable", None
        if isinstance(record, dict) and "config_hash" in record and record["config_hash"] != self.config_hash:
            return "changed", None
        try:
            parsed = StoredEpisode.from_json(record, str(self.record_path))
        except RecordError:
            return "unreadable", None
        if not _whole_series(self.series_path):
            return "unreadable", None
        return "done", parsed

    def load_done(self) -> StoredEpisode | None:
        """The stored record if this exact episode is already done (:meth:`stored`), else ``None``."""
        return self.stored()[1]


SERIES_KEYS = ("time", "position_error", "ee_pos", "target_pos")


def _whole_series(path: Path) -> bool:
    """Whether the ``.npz`` at ``path`` loads, with every key of :data:`SERIES_KEYS`, samples of one
    length (reading each array checks the archive's CRC)."""
    try:
        with np.load(path) as data:
            lengths = {len(data[key]) for key in SERIES_KEYS}
    except (OSError, ValueError, KeyError, EOFError, TypeError, zipfile.BadZipFile):
        return False
    return len(lengths) == 1


def _failure(tasks: Sequence[EpisodeTask], err: BaseException) -> EvaluationError:
    """An :class:`EvaluationError` naming the episodes that raised ``err``, with the end of the traceback;
    ``err`` itself when it is not the policy's (a Ctrl-C or SIGTERM: the run stops)."""
    if not policy_error(err):
        raise err
    task, where = tasks[0], traceback.format_exc(limit=-3)
    scenarios = list(dict.fromkeys(t.scenario for t in tasks))
    if len(scenarios) > 1:  # a merged batch: the seeds of each scenario
        seeds = "; ".join(
            f"{name} seeds {', '.join(str(t.seed) for t in tasks if t.scenario == name)}" for name in scenarios
        )
        return EvaluationError(f"{task.policy.name}, one batch of {seeds}: {type(err).__name__}: {err}\n{where}")
    seeds = f"seed {task.seed}" if len(tasks) == 1 else f"seeds {', '.join(str(t.seed) for t in tasks)} (one batch)"
    return EvaluationError(f"{task.policy.name} on {task.scenario}, {seeds}: {type(err).__name__}: {err}\n{where}")


def write_episode(task: EpisodeTask, result: EpisodeOutcome, wall_time: float, batch_size: int) -> StoredEpisode:
    """Write a finished task's files (series first, record last: the record marks it done); its record."""
    record = StoredEpisode(
        policy=task.policy.name,
        scenario=task.scenario,
        member=result.member,  # no key off a mixture: records as before
        seed=task.seed,
        metrics=result.metrics,
        steps=result.steps,
        duration=result.duration,
        termination_reason=result.termination_reason,
        config_hash=task.config_hash,
        config=task.config,
        wall_time=wall_time,
        batch_size=batch_size,
    )
    if result.replay is not None:
        write_replay(replay_path(Path(task.episodes_dir).parent, task.key), task.config_hash, result.replay)
    buffer = io.BytesIO()
    # Not compressed: float32 series shrink by 15% only, and deflating them took most of an episode's writing time.
    np.savez(buffer, **result.series)  # type: ignore[arg-type]  # numpy's stub maps **kwds onto allow_pickle
    atomic_write(task.series_path, buffer.getvalue())
    data = json_bytes(record.to_json())
    atomic_write(task.record_path, data)
    return StoredEpisode.from_json(json.loads(data), str(task.record_path))  # exactly what a resumed run reads back


Finished = tuple[EpisodeTask, EpisodeOutcome, float, int]  # the arguments of write_episode


def execute(task: EpisodeTask, progress: Progress | None = None) -> StoredEpisode:
    """Run a task alone (:func:`run_episode`) and write its files; its record.

    ``progress``: as for :func:`ffarm.evaluation.rollout.rollout`.
    """
    return write_episode(*_run_alone(task, progress))


def _run_alone(task: EpisodeTask, progress: Progress | None) -> Finished:
    start = time.perf_counter()
    try:
        result = run_episode(task.policy, task.env_kwargs, task.seed, task.stride, progress, task.timeout)
    except BaseException as err:
        raise _failure([task], err) from None
    return task, result, time.perf_counter() - start, 1


def compute_batch(tasks: Sequence[EpisodeTask], progress: Progress | None = None) -> Iterator[Finished]:
    """Run tasks of one policy (different seeds, possibly of several scenarios of one
    :func:`~ffarm.evaluation.batched.batch_key`) as one batch if the policy can run batched, else
    one by one (module docstring); yield each episode as it is known (all at the end of a batch),
    as the arguments of :func:`write_episode`. Writes nothing, so that the caller decides where the
    files go (a Ray worker returns them to the driver).

    Several scenarios run as the members of one mixture environment, each row given its own
    (:func:`~ffarm.evaluation.batched.merged_scenarios`): each episode is exactly the one of its
    scenario's environment alone. A batch's ``wall_time`` is shared equally among its episodes
    (``batch_size`` says how many). Raises :class:`EvaluationError` naming the seeds when an episode
    raises (a batch yields nothing then; one by one, the episodes before have been yielded).
    """
    if not tasks:
        return
    first = tasks[0]
    if any((t.policy, t.stride, t.timeout) != (first.policy, first.stride, first.timeout) for t in tasks):
        raise ValueError("tasks of one batch must share the policy, the series stride and the timeout")
    kwargs_of: dict[str, Kwargs] = {}
    for task in tasks:
        if kwargs_of.setdefault(task.scenario, task.env_kwargs) != task.env_kwargs:
            raise ValueError(f"tasks of scenario {task.scenario!r} in one batch must share its environment arguments")
    scenarios = list(kwargs_of)
    env_kwargs = first.env_kwargs if len(scenarios) == 1 else merged_scenarios(list(kwargs_of.values()))
    members = None if len(scenarios) == 1 else [scenarios.index(t.scenario) for t in tasks]
    seeds = [t.seed for t in tasks]
    start = time.perf_counter()
    try:
        policy = build_batched(first.policy.build, env_kwargs, len(tasks))
        episodes = (
            None
            if policy is None
            else rollout_batch(
                policy,
                env_kwargs,
                seeds,
                progress=progress,
                timeout=first.timeout,
                configuration=any(t.replays for t in tasks),
                members=members,
            )
        )
    except EvaluationError:
        raise
    except BaseException as err:
        raise _failure(tasks, err) from None
    if episodes is None:
        for task in tasks:
            yield _run_alone(task, progress)
        return
    outcomes = [outcome(episode, task.stride) for task, episode in zip(tasks, episodes)]
    for name in scenarios:
        mine = [k for k, task in enumerate(tasks) if task.scenario == name]
        if members is not None:
            for k in mine:
                outcomes[k].member = None  # the merged batch's own member, not a mixture scenario's
        if all(tasks[k].replays and episodes[k].configuration is not None for k in mine):  # none: spatial
            p_pos = {tasks[k].seed: float(outcomes[k].metrics["p_pos"]) for k in mine}  # type: ignore[arg-type]
            shown = batch_replays({tasks[k].seed: episodes[k] for k in mine}, p_pos, first.stride)
            for k in mine:
                outcomes[k].replay = shown.get(tasks[k].seed)
    share = (time.perf_counter() - start) / len(tasks)
    for task, result in zip(tasks, outcomes):
        yield task, result, share, len(tasks)


def execute_batch(tasks: Sequence[EpisodeTask], progress: Progress | None = None) -> list[StoredEpisode]:
    """:func:`compute_batch`, writing every episode's files as soon as it is known; their records.

    A top-level function, so that spawned worker processes can run it (they share this disk).
    """
    return [write_episode(*finished) for finished in compute_batch(tasks, progress)]
