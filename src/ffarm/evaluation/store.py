"""The episodes of a scoring run as tasks and files: run one, write its record, resume by hash.

Every (policy, scenario, seed) triple is an :class:`EpisodeTask`. :func:`execute` runs it
(:func:`run_episode`, through :func:`ffarm.evaluation.rollout.rollout`) and writes
``DIR/episodes/<policy>__<scenario>__<seed>.json`` (metrics, how the episode ended) and the
time series for the plots to a ``.npz`` beside it, as soon as the episode ends, atomically.

## Resuming

Each episode file stores a hash of everything its numbers depend on: the policy (its name,
kind, source and a hash of its configuration, model file or module), the scenario's
environment arguments (after ``--duration``), the seed, and the source of the ffarm package
except the other commands' modules (:func:`code_fingerprint`; stale numbers are worse than a
rerun). A rerun with the same ``--out`` skips the episodes whose file exists with the same hash
and *recomputes* (overwrites) those whose hash differs.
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
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ffarm.environments.config import EnvConfig
from ffarm.evaluation import metrics
from ffarm.evaluation.errors import EvaluationError
from ffarm.evaluation.policies import PolicySource
from ffarm.evaluation.rollout import rollout
from ffarm.files import atomic_write, json_bytes

MAX_SERIES_SAMPLES = 1000  # time-series samples kept per episode for the plots
# Subpackages of ffarm that scoring never runs: the command line and the other commands.
# Everything else is hashed, including ffarm.learning (policy.toml wrappers such as the residual).
UNHASHED_PACKAGES = ("cli", "paper", "speed")
PACKAGE_ROOT = Path(__file__).resolve().parents[1]  # src/ffarm


def slug(text: str) -> str:
    """``text`` as a file-name part: runs of other characters than letters, digits, ``._-`` become ``_``."""
    return re.sub(r"[^A-Za-z0-9._-]+", "_", text).strip("_") or "_"


def fingerprint_files() -> list[Path]:
    """The source files :func:`code_fingerprint` hashes: every module of ffarm outside :data:`UNHASHED_PACKAGES`."""
    return [path for path in sorted(PACKAGE_ROOT.rglob("*.py"))
            if path.relative_to(PACKAGE_ROOT).parts[0] not in UNHASHED_PACKAGES and "__pycache__" not in path.parts]  # fmt: skip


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
    return max(1, math.ceil((EnvConfig(**env_kwargs).max_steps + 1) / MAX_SERIES_SAMPLES))


@dataclass
class EpisodeOutcome:
    """A finished episode: its metrics, how it ended, and the time series kept for the plots."""

    metrics: dict[str, Any]
    steps: int
    duration: float
    termination_reason: str | None
    series: dict[str, np.ndarray]


def run_episode(source: PolicySource, env_kwargs: Mapping[str, Any], seed: int, stride: int = 1) -> EpisodeOutcome:
    """Run one episode of ``source`` on the environment of ``env_kwargs`` from ``seed``; keep
    every ``stride``-th sample of the time, the tracking error and the x-y paths (float32)."""
    episode = rollout(source.build, env_kwargs, seed)
    signals = episode.signals
    series = {"time": episode.time, "position_error": signals.position_error,
              "ee_pos": episode.ee_pos, "target_pos": episode.target_pos}  # fmt: skip
    return EpisodeOutcome(metrics.episode_metrics(signals), signals.steps, signals.duration, signals.termination_reason,
                          {key: value[::stride].astype(np.float32) for key, value in series.items()})  # fmt: skip


@dataclass(frozen=True)
class EpisodeTask:
    """One (policy, scenario, seed) episode to run; picklable for worker processes.

    ``code`` is :func:`code_fingerprint` as the main process saw it when planning.
    """

    policy: PolicySource
    scenario: str
    env_kwargs: dict[str, Any]
    seed: int
    stride: int
    episodes_dir: str
    code: str

    @property
    def key(self) -> str:
        return f"{slug(self.policy.name)}__{slug(self.scenario)}__{self.seed}"

    @property
    def config(self) -> dict[str, Any]:
        """Everything the episode's numbers depend on."""
        return {"policy": self.policy.describe(), "scenario": self.scenario, "env": self.env_kwargs,
                "seed": self.seed, "code": self.code}  # fmt: skip

    @property
    def config_hash(self) -> str:
        return hashlib.sha256(json_bytes(self.config, sort_keys=True)).hexdigest()[:16]

    @property
    def record_path(self) -> Path:
        return Path(self.episodes_dir) / f"{self.key}.json"

    @property
    def series_path(self) -> Path:
        return Path(self.episodes_dir) / f"{self.key}.npz"

    def load_done(self) -> dict[str, Any] | None:
        """The stored record if this exact episode is already done, else ``None``."""
        try:
            record = json.loads(self.record_path.read_text())
        except (OSError, ValueError):
            return None
        if record.get("config_hash") != self.config_hash or not self.series_path.is_file():
            return None
        return record


def execute(task: EpisodeTask) -> dict[str, Any]:
    """Run a task and write its files (series first, record last: the record marks it done).

    A top-level function, so that spawned worker processes can run it.
    """
    start = time.perf_counter()
    try:
        outcome = run_episode(task.policy, task.env_kwargs, task.seed, task.stride)
    except Exception as err:  # noqa: BLE001 - reported with the episode's identity
        where = traceback.format_exc(limit=-3)
        raise EvaluationError(f"{task.policy.name} on {task.scenario}, seed {task.seed}: "
                              f"{type(err).__name__}: {err}\n{where}") from None  # fmt: skip
    record = {
        "policy": task.policy.name, "scenario": task.scenario, "seed": task.seed, "metrics": outcome.metrics,
        "steps": outcome.steps, "duration": outcome.duration, "termination_reason": outcome.termination_reason,
        "config_hash": task.config_hash, "config": task.config, "wall_time": time.perf_counter() - start,
    }  # fmt: skip
    buffer = io.BytesIO()
    np.savez_compressed(buffer, **outcome.series)
    atomic_write(task.series_path, buffer.getvalue())
    data = json_bytes(record)
    atomic_write(task.record_path, data)
    return json.loads(data)  # exactly what a resumed run reads back
