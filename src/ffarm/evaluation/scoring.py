"""``ffarm score``: evaluate policies on a suite of scenarios and write a leaderboard.

::

    ffarm score --policies dsc,dsc-conventional --scenarios paper,uncertain --seeds 5 --out DIR

Every (policy, scenario, seed) triple is one episode: a fresh environment built from the
scenario's spec, ``env.reset(seed=seed)``, the policy reset, then ``policy.predict`` (with
``deterministic=True``) until the episode ends. The metrics of :mod:`ffarm.evaluation.metrics` are
computed from the simulator's true state (not the possibly noisy observation) and written to
``DIR/episodes/<policy>__<scenario>__<seed>.json`` (and the time series for the plots to a
``.npz`` beside it) as soon as the episode ends, through a temporary file and an atomic
rename.

## Policies

``--policies`` takes a comma-separated list of

* a shipped baseline (``ffarm.control.controllers.BASELINE_NAMES``), built per episode with
  ``make_baseline(name, env.unwrapped.nominal_model)``;
* a registered policy: a folder ``baselines/<name>/`` holding a ``policy.toml`` (see
  :func:`load_policy_file`); any folder or ``policy.toml`` path works the same way;
* a Stable-Baselines3 model file, ``path.zip`` (algorithm read from the file) or
  ``ALGO:path.zip`` (e.g. ``SAC:runs/model.zip``); a model whose observation space is the flat
  25-vector gets :class:`ffarm.environments.wrappers.FlatObservation`, a ``Dict`` model the raw observation;
* ``module:attribute``: an object with SB3's ``predict``, or a callable (class or factory)
  that takes the environment and returns one. It sees the ``Dict`` observation (or the flat
  one if it has a flat ``observation_space``); a ``reset()`` method is called before each
  episode.

By default every shipped baseline and every registered policy whose model file exists (the
others are skipped with a warning; asked for by name, a missing model is an error).

## Seeds

``--seeds 5`` means seeds 0-4; ``--seeds 3,7,9001-9010`` lists seeds and ranges (one seed:
``7-7``). The default, ``auto``, runs seed 0 alone on scenarios that draw nothing at random
(no ``param_spread``, ``joint_angle_noise`` or ``obs_noise``: every seed would give the same
episode) and seeds ``0 .. AUTO_SEEDS - 1`` on the others.

## Resuming, workers and determinism

Each episode file stores a hash of everything its numbers depend on: the policy (its name,
kind, source and a hash of its configuration, model file or module), the scenario's
environment arguments (after ``--duration``), the seed, and the source of the ffarm package
but its command modules (see :func:`code_fingerprint`; stale numbers are worse than a rerun). A rerun
with the same ``--out`` skips the episodes whose file exists with the same hash and
*recomputes* (overwrites) those whose hash differs, saying how many. ``results.json`` and the
tables cover exactly the episodes asked for; other files in ``DIR/episodes`` are left alone.
Episodes are independent and deterministic, so ``--workers`` (processes, spawned) changes the
wall time only, never a number.

## Ranking

In each scenario, policies are ordered by failure rate (fewer failed episodes first), then by
mean ``p_pos`` (smaller first); equal keys share a rank. Overall, policies are ordered by their
mean scenario rank, then by their failure rate over all episodes, then by their mean relative
``p_pos`` (a cell's mean over the mean of its scenario's first-ranked policy, averaged over the
scenarios). A failed (terminated) episode
keeps the metrics of the part that was run, so failing early can never improve a rank.

## Exit status

0 on success; 2 on a bad argument (unknown policy or scenario, bad seeds, missing model file),
with a message listing what is available; 1 when an episode raises (the finished episodes are
kept, so the rerun resumes); 130 when interrupted.
"""

from __future__ import annotations

import argparse
import csv
import functools
import hashlib
import importlib
import io
import json
import math
import multiprocessing
import os
import re
import sys
import time
import tomllib
import traceback
import zipfile
from collections.abc import Callable, Sequence
from concurrent.futures import FIRST_EXCEPTION, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Protocol

import gymnasium as gym
import numpy as np

from ffarm.evaluation import metrics
from ffarm.physics import plant
from ffarm.files import atomic_write
from ffarm.tasks.scenarios import Scenario, data_dir, load_scenario, scenario_names

AUTO_SEEDS = 20  # seeds of a randomized scenario in the default run (deterministic ones run seed 0)
STOCHASTIC_KEYS = ("param_spread", "joint_angle_noise", "obs_noise")  # env arguments that make reset(seed) matter
RANKING_METRIC = "p_pos"
MAX_SERIES_SAMPLES = 1000  # time-series samples kept per episode for the plots
DEFAULT_OUT = "results/score"  # results/ is git-ignored
POLICY_FILE = "policy.toml"


class UsageError(Exception):
    """A bad argument: unknown policy or scenario, bad seeds, missing model file (exit status 2)."""


class EvaluationError(Exception):
    """An episode raised (exit status 1)."""


class Policy(Protocol):
    def predict(self, observation: Any, state: Any = None, episode_start: Any = None,
                deterministic: bool = True) -> tuple[np.ndarray, Any]: ...  # fmt: skip


# ----------------------------------------------------------------------------------------------
# Seeds and scenarios
def parse_seeds(text: str) -> list[int] | None:
    """``"5"`` -> ``[0..4]``; ``"3,7,9001-9010"`` -> those seeds; ``"auto"`` -> ``None``."""
    text = text.strip()
    if text == "auto":
        return None
    if re.fullmatch(r"\d+", text):
        count = int(text)
        if count < 1:
            raise UsageError("--seeds: a seed count must be at least 1")
        return list(range(count))
    seeds: list[int] = []
    for part in text.split(","):
        part = part.strip()
        match = re.fullmatch(r"(\d+)(?:-(\d+))?", part)
        if not match:
            raise UsageError(f"--seeds: {part!r} is not a seed or a range; expected a count (5), "
                             "a list of seeds and ranges (3,7,9001-9010) or 'auto'")  # fmt: skip
        low, high = int(match[1]), int(match[2] or match[1])
        if high < low:
            raise UsageError(f"--seeds: the range {part!r} is empty (write low-high)")
        seeds.extend(range(low, high + 1))
    duplicates = sorted({s for s in seeds if seeds.count(s) > 1})
    if duplicates:
        raise UsageError(f"--seeds: seed(s) {', '.join(map(str, duplicates))} given more than once")
    return seeds


def is_stochastic(env_kwargs: dict[str, Any]) -> bool:
    """Whether ``reset(seed)`` changes anything: parameter spread, initial-angle or sensor noise."""
    return any(env_kwargs.get(key, 0) for key in STOCHASTIC_KEYS)


def seeds_for(env_kwargs: dict[str, Any], seeds: list[int] | None) -> list[int]:
    """The seeds to run on a scenario: ``seeds``, or the ``auto`` rule when ``None``."""
    if seeds is not None:
        return list(seeds)
    return list(range(AUTO_SEEDS)) if is_stochastic(env_kwargs) else [0]


def _split(text: str) -> list[str]:
    return [item.strip() for item in text.split(",") if item.strip()]


def resolve_scenarios(names: Sequence[str] | None) -> list[Scenario]:
    """Scenarios by name or ``.toml`` path (default: the whole shipped suite)."""
    scenarios = []
    for name in names or scenario_names():
        try:
            scenarios.append(load_scenario(name))
        except (ValueError, FileNotFoundError) as err:
            raise UsageError(str(err)) from None
    _check_unique("scenario", [s.name for s in scenarios])
    return scenarios


def _check_unique(what: str, labels: Sequence[str]) -> None:
    seen = set()
    for label in labels:
        if label in seen:
            raise UsageError(f"{what} {label!r} given more than once")
        seen.add(label)


# ----------------------------------------------------------------------------------------------
# Policies
def _file_digest(path: str | Path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def _module_digest(module_name: str) -> str:
    module = sys.modules.get(module_name) or importlib.import_module(module_name)
    source = getattr(module, "__file__", None)
    return _file_digest(source) if source and Path(source).is_file() else "no-source"


def _import_object(target: str) -> Any:
    """``"package.module:attr.sub"`` -> the object."""
    module_name, _, attr = target.partition(":")
    if not module_name or not attr:
        raise UsageError(f"{target!r} is not of the form module:attribute")
    try:
        obj: Any = importlib.import_module(module_name)
        for part in attr.split("."):
            obj = getattr(obj, part)
    except (ImportError, AttributeError) as err:
        raise UsageError(f"cannot import {target!r}: {type(err).__name__}: {err}") from None
    return obj


def apply_wrappers(env: gym.Env, wrappers: Sequence[tuple[str, dict[str, Any]]]) -> gym.Env:
    """``env`` inside ``wrappers``, innermost first: ``(module:attribute, kwargs)`` pairs, as in
    ``policy.toml``'s ``[[wrappers]]``."""
    for target, kwargs in wrappers:
        env = _import_object(target)(env, **kwargs)
    return env


def builtin_baselines() -> tuple[tuple[str, ...], str | None]:
    """``(names, problem)``: ``ffarm.control.controllers.BASELINE_NAMES``, or ``()`` and why not."""
    try:
        from ffarm.control import controllers
    except ImportError as err:
        return (), f"ffarm.control.controllers cannot be imported ({err})"
    return tuple(controllers.BASELINE_NAMES), None


def registered_policies() -> dict[str, Path]:
    """Policies registered in the shipped ``baselines/<name>/policy.toml`` files."""
    try:
        root = data_dir("baselines")
    except FileNotFoundError:
        return {}
    return {p.parent.name: p for p in sorted(root.glob(f"*/{POLICY_FILE}"))}


@dataclass(frozen=True)
class PolicyFile:
    """A parsed ``policy.toml``.

    ::

        description = "SAC residual on the paper's DSC"
        loader = "sb3"              # "sb3" (default), or "module:attribute" of a factory
        model = "model.zip"         # relative to the folder; the sb3 loader needs it
        algorithm = "SAC"           # sb3 only; read from the model file when left out
        [[wrappers]]                # applied to the env in order (the first is innermost)
        target = "ffarm.environments.wrappers:FlatObservation"
        kwargs = {}
        [options]                   # keyword arguments of a factory loader

    A factory is called as ``factory(env, directory=folder, **options)`` on the wrapped env and
    returns a policy. With the sb3 loader and no ``wrappers`` key, the observation wrapper is
    chosen from the model's observation space, as for a bare ``.zip``.
    """

    path: Path
    description: str = ""
    loader: str = "sb3"
    model: Path | None = None
    algorithm: str | None = None
    wrappers: tuple[tuple[str, dict[str, Any]], ...] | None = None
    options: dict[str, Any] = field(default_factory=dict)

    @property
    def directory(self) -> Path:
        return self.path.parent


def load_policy_file(path: str | Path) -> PolicyFile:
    """Parse and check a ``policy.toml`` (see :class:`PolicyFile`)."""
    path = Path(path)
    try:
        data = tomllib.loads(path.read_text())
    except (OSError, tomllib.TOMLDecodeError) as err:
        raise UsageError(f"cannot read policy file {path}: {err}") from None
    allowed = {"description", "loader", "model", "algorithm", "wrappers", "options"}
    if set(data) - allowed:
        raise UsageError(f"policy file {path}: unknown keys {sorted(set(data) - allowed)}; allowed: {sorted(allowed)}")
    loader = data.get("loader", "sb3")
    if loader != "sb3" and ":" not in loader:
        raise UsageError(f"policy file {path}: loader must be 'sb3' or 'module:attribute', got {loader!r}")
    if loader == "sb3" and "model" not in data:
        raise UsageError(f"policy file {path}: the sb3 loader needs model = \"file.zip\"")
    wrappers = None
    if "wrappers" in data:
        items = data["wrappers"]
        if not isinstance(items, list) or not all(isinstance(w, dict) and "target" in w for w in items):
            raise UsageError(f"policy file {path}: wrappers must be [[wrappers]] tables with a target")
        wrappers = tuple((w["target"], dict(w.get("kwargs", {}))) for w in items)
    return PolicyFile(
        path=path,
        description=data.get("description", ""),
        loader=loader,
        model=path.parent / data["model"] if "model" in data else None,
        algorithm=data.get("algorithm"),
        wrappers=wrappers,
        options=dict(data.get("options", {})),
    )


def _sb3_class(algorithm: str) -> type:
    """An SB3 (or sb3-contrib) algorithm class by case-insensitive name."""
    for package in ("stable_baselines3", "sb3_contrib"):
        try:
            module = importlib.import_module(package)
        except ImportError:
            continue
        for name in dir(module):
            if name.lower() == algorithm.lower() and isinstance(getattr(module, name), type):
                return getattr(module, name)
    raise UsageError(f"unknown Stable-Baselines3 algorithm {algorithm!r} (is stable-baselines3 installed?)")


def detect_algorithm(path: str | Path) -> str:
    """The algorithm of an SB3 model file, from the module of its saved policy class."""
    try:
        with zipfile.ZipFile(path) as archive:
            data = json.loads(archive.read("data"))
        module = data["policy_class"]["__module__"]  # e.g. "stable_baselines3.sac.policies"
        return module.split(".")[-2].upper()
    except (OSError, KeyError, IndexError, ValueError, zipfile.BadZipFile, AttributeError, TypeError) as err:
        raise UsageError(f"cannot detect the algorithm of {path} ({type(err).__name__}: {err}); "
                         f"name it, e.g. SAC:{path}") from None  # fmt: skip


@functools.lru_cache(maxsize=8)
def _load_sb3(path: str, algorithm: str, digest: str) -> Any:
    """Load (once per process) an SB3 model on the CPU; single-threaded torch, so that results
    do not depend on the number of worker processes."""
    import torch

    torch.set_num_threads(1)
    return _sb3_class(algorithm).load(path, device="cpu")


def _observation_adapter(env: gym.Env, space: gym.Space | None, what: str) -> gym.Env:
    """Wrap ``env`` so that its observations live in ``space`` (the Dict view or the flat one)."""
    from gymnasium import spaces

    from ffarm.environments.wrappers import FLAT_SIZE, FlatObservation

    if space is None or isinstance(space, spaces.Dict):
        return env
    if isinstance(space, spaces.Box) and space.shape == (FLAT_SIZE,):
        return FlatObservation(env)
    raise UsageError(f"{what}: observation space {space} is neither the Dict observation nor the flat "
                     f"{FLAT_SIZE}-vector of ffarm.environments.wrappers.FlatObservation; give a policy.toml with its wrappers")  # fmt: skip


@dataclass(frozen=True)
class PolicySource:
    """Where a policy comes from; picklable, so that worker processes build their own copy.

    ``name``: the label in results (what the user typed); ``kind``: ``"baseline"``,
    ``"registered"`` (a ``policy.toml``), ``"sb3"`` (a model file) or ``"object"``
    (``module:attribute``); ``target``: baseline name, file path or import path;
    ``algorithm``: SB3 class name (sb3 kind); ``fingerprint``: hash of the code or model file.
    """

    name: str
    kind: str
    target: str
    algorithm: str | None = None
    fingerprint: str = ""

    def describe(self) -> dict[str, Any]:
        return asdict(self)

    def build(self, env: gym.Env) -> tuple[Policy, gym.Env]:
        """The policy for this episode and the env (possibly wrapped) it acts on."""
        if self.kind == "baseline":
            from ffarm.control import controllers

            return controllers.make_baseline(self.target, env.unwrapped.nominal_model), env
        if self.kind == "sb3":
            model = _load_sb3(self.target, self.algorithm, self.fingerprint)
            return model, _observation_adapter(env, model.observation_space, self.name)
        if self.kind == "object":
            obj = _import_object(self.target)
            policy = obj if hasattr(obj, "predict") and not isinstance(obj, type) else obj(env)
            if not hasattr(policy, "predict"):
                raise UsageError(f"policy {self.name!r}: {self.target} has no predict method and does not return an object with one")
            return policy, _observation_adapter(env, getattr(policy, "observation_space", None), self.name)
        spec = load_policy_file(self.target)
        env = apply_wrappers(env, spec.wrappers or ())
        if spec.loader == "sb3":
            algorithm = spec.algorithm or detect_algorithm(spec.model)
            model = _load_sb3(str(spec.model), algorithm, self.fingerprint)
            return model, env if spec.wrappers is not None else _observation_adapter(env, model.observation_space, self.name)
        return _import_object(spec.loader)(env, directory=spec.directory, **spec.options), env


def _registered_source(name: str, path: Path) -> PolicySource:
    spec = load_policy_file(path)
    if spec.model is not None and not spec.model.is_file():
        raise FileNotFoundError(f"policy {name!r}: model file {spec.model} is missing")
    digest = hashlib.sha256(path.read_bytes())
    if spec.model is not None:
        digest.update(_file_digest(spec.model).encode())
    for target in [spec.loader if spec.loader != "sb3" else None, *(t for t, _ in spec.wrappers or ())]:
        if target:
            digest.update(_module_digest(target.partition(":")[0]).encode())
    return PolicySource(name, "registered", str(path), spec.algorithm, digest.hexdigest())


def _baseline_digest(name: str) -> str:
    """Hash of the baseline's configuration file ``baselines/<name>.toml``, if any (its code is
    ffarm's own, in :func:`code_fingerprint`)."""
    try:
        config = data_dir("baselines") / f"{name}.toml"
    except FileNotFoundError:
        return "no-config"
    return _file_digest(config) if config.is_file() else "no-config"


def available_policies() -> list[str]:
    """Names ``--policies`` accepts besides files and import paths."""
    names, _ = builtin_baselines()
    return [*names, *(n for n in registered_policies() if n not in names)]


def _unknown_policy(spec: str) -> UsageError:
    names, problem = builtin_baselines()
    listing = ", ".join(available_policies()) or "none"
    note = f" ({problem})" if problem else ""
    return UsageError(f"unknown policy {spec!r}; available: {listing}{note}; or an SB3 model file (path.zip or ALGO:path.zip), "
                      "a folder with a policy.toml, or module:attribute")  # fmt: skip


def resolve_policy(spec: str) -> PolicySource:
    """A :class:`PolicySource` from a ``--policies`` item (see the module docstring)."""
    builtins, _ = builtin_baselines()
    if spec in builtins:
        return PolicySource(spec, "baseline", spec, None, _baseline_digest(spec))
    registered = registered_policies()
    if spec in registered:
        try:
            return _registered_source(spec, registered[spec])
        except FileNotFoundError as err:
            raise UsageError(str(err)) from None
    zipped = re.fullmatch(r"(?:([A-Za-z][A-Za-z0-9_]*):)?(.+\.zip)", spec)
    if zipped:
        path = Path(zipped[2])
        if not path.is_file():
            raise UsageError(f"policy {spec!r}: model file {path} does not exist")
        algorithm = zipped[1] or detect_algorithm(path)
        _sb3_class(algorithm)  # a clear error now rather than in a worker
        return PolicySource(spec, "sb3", str(path), algorithm.upper(), _file_digest(path))
    path = Path(spec)
    if path.is_dir() and (path / POLICY_FILE).is_file():
        path = path / POLICY_FILE
    if path.name == POLICY_FILE and path.is_file():
        try:
            return _registered_source(spec, path)
        except FileNotFoundError as err:
            raise UsageError(str(err)) from None
    if ":" in spec and not path.exists():
        _import_object(spec)
        return PolicySource(spec, "object", spec, None, _module_digest(spec.partition(":")[0]))
    raise _unknown_policy(spec)


def default_policies(warn: Callable[[str], None]) -> list[PolicySource]:
    """Every shipped baseline and every registered policy whose model file exists."""
    builtins, problem = builtin_baselines()
    if problem:
        warn(f"no built-in baselines: {problem}")
    sources = [resolve_policy(name) for name in builtins]
    for name, path in registered_policies().items():
        if name in builtins:
            continue
        try:
            sources.append(_registered_source(name, path))
        except FileNotFoundError as err:
            warn(f"skipping {err}")
    return sources


def resolve_policies(specs: Sequence[str] | None, warn: Callable[[str], None]) -> list[PolicySource]:
    """Policies from ``--policies`` items, or :func:`default_policies`."""
    sources = [resolve_policy(s) for s in specs] if specs else default_policies(warn)
    if not sources:
        raise UsageError("no policies available: give --policies (an SB3 model file, a policy folder or module:attribute)")
    _check_unique("policy", [s.name for s in sources])
    _check_unique("policy file name", [_slug(s.name) for s in sources])
    return sources


# ----------------------------------------------------------------------------------------------
# One episode
class _Recorder(gym.Wrapper):
    """Innermost wrapper: samples the end-effector and target kinematics, the applied voltages
    and the rewards of every step.

    The kinematics are the observation's ``ee_pos``, ``ee_vel``, ``target_pos``, ``target_vel``
    when the scenario has no sensor noise, and are recomputed from the true state otherwise:
    metrics measure the robot, not its sensors. A non-finite action ends the episode as a
    failure (``"non-finite action"``) instead of raising, so that a controller that blows up
    numerically is scored like one that diverges.
    """

    def _sample(self, obs: dict[str, np.ndarray]) -> None:
        base = self.env.unwrapped
        if base.obs_noise:
            state, robot = base.state, base.plant_params.robot
            target_pos, target_vel, _ = base.trajectory(base.time)
            row = (plant.ee_position(robot, state[:5]), plant.ee_velocity(robot, state[:5], state[5:10]), target_pos, target_vel)
        else:
            row = (obs["ee_pos"], obs["ee_vel"], obs["target_pos"], obs["target_vel"])
        self.kinematics.append(np.concatenate(row))

    def reset(self, **kwargs: Any):
        obs, info = self.env.reset(**kwargs)
        self.kinematics: list[np.ndarray] = []  # per sample: x, dx, x_d, dx_d (8)
        self.voltage: list[np.ndarray] = []
        self.saturated: list[np.ndarray] = []
        self.rewards: list[float] = []
        self.termination_reason: str | None = None
        self._last_obs = obs
        self._sample(obs)
        return obs, info

    def step(self, action):
        if not np.all(np.isfinite(action)):
            self.termination_reason = "non-finite action"
            return self._last_obs, 0.0, True, False, {"termination_reason": self.termination_reason}
        obs, reward, terminated, truncated, info = self.env.step(action)
        self._last_obs = obs
        self.voltage.append(info["voltage"])
        self.saturated.append(info["saturated"])
        self.rewards.append(float(reward))
        self.termination_reason = info["termination_reason"]
        self._sample(obs)
        return obs, reward, terminated, truncated, info

    def signals(self, failed: bool) -> metrics.EpisodeSignals:
        n, k = len(self.voltage), np.array(self.kinematics)
        return metrics.EpisodeSignals(
            dt=self.env.unwrapped.dt,
            position_error=np.linalg.norm(k[:, 0:2] - k[:, 4:6], axis=1),
            velocity_error=np.linalg.norm(k[:, 2:4] - k[:, 6:8], axis=1),
            voltage=np.array(self.voltage, dtype=float).reshape(n, 2),
            saturated=np.array(self.saturated, dtype=bool).reshape(n, 2),
            rewards=np.array(self.rewards),
            failed=failed,
        )

    def series(self, signals: metrics.EpisodeSignals, stride: int) -> dict[str, np.ndarray]:
        """Every ``stride``-th sample of the time, the tracking error and the x-y paths (float32)."""
        k = np.array(self.kinematics)[::stride]
        time_axis = np.arange(signals.steps + 1)[::stride] * signals.dt
        data = {"time": time_axis, "position_error": signals.position_error[::stride],
                "ee_pos": k[:, 0:2], "target_pos": k[:, 4:6]}  # fmt: skip
        return {key: value.astype(np.float32) for key, value in data.items()}


def make_env(env_kwargs: dict[str, Any]) -> gym.Env:
    """The scenario's environment, built from exactly its spec arguments (not from the registry,
    where a user's spec may share a shipped scenario's id)."""
    from ffarm.environments.arm import FreeFloatingArmEnv

    return FreeFloatingArmEnv(**env_kwargs)


def series_stride(env_kwargs: dict[str, Any]) -> int:
    """Keep every ``stride``-th sample for the plots: at most :data:`MAX_SERIES_SAMPLES`."""
    env = make_env(env_kwargs).unwrapped
    return max(1, math.ceil((env.max_steps + 1) / MAX_SERIES_SAMPLES))


@dataclass
class EpisodeOutcome:
    """A finished episode: its metrics, how it ended, and the time series kept for plots."""

    metrics: dict[str, Any]
    steps: int
    duration: float
    termination_reason: str | None
    series: dict[str, np.ndarray]


def run_episode(source: PolicySource, env_kwargs: dict[str, Any], seed: int, stride: int = 1) -> EpisodeOutcome:
    """Run one episode of ``source`` on the environment of ``env_kwargs`` from ``seed``."""
    recorder = _Recorder(make_env(env_kwargs))
    policy, env = source.build(recorder)
    try:
        if callable(getattr(policy, "reset", None)):  # the controllers' internal state (SB3 models have none)
            policy.reset()
        obs, _ = env.reset(seed=seed)
        state, first, terminated, truncated = None, True, False, False
        shape = env.action_space.shape
        while not (terminated or truncated):
            action, state = policy.predict(obs, state=state, episode_start=np.array([first]), deterministic=True)
            obs, _, terminated, truncated, _ = env.step(np.asarray(action, dtype=np.float64).reshape(shape))
            first = False
    finally:
        env.close()
    signals = recorder.signals(failed=bool(terminated))
    return EpisodeOutcome(metrics.episode_metrics(signals), signals.steps, signals.duration,
                          recorder.termination_reason if terminated else None, recorder.series(signals, stride))  # fmt: skip


# ----------------------------------------------------------------------------------------------
# Tasks, files, resuming
def _slug(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9._-]+", "_", text).strip("_") or "_"


def _json_safe(value: Any) -> Any:
    """NaN and infinities as ``None`` (strict JSON), numpy scalars as Python numbers."""
    if isinstance(value, dict):
        return {k: _json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_json_safe(v) for v in value]
    if isinstance(value, (np.floating, float)):
        return float(value) if math.isfinite(value) else None
    if isinstance(value, np.integer):
        return int(value)
    if isinstance(value, np.bool_):
        return bool(value)
    return value


def _dumps(data: Any) -> bytes:
    return (json.dumps(_json_safe(data), indent=1, allow_nan=False) + "\n").encode()


@functools.lru_cache(maxsize=1)
def code_fingerprint() -> str:
    """Hash of the source of the ffarm package (simulator, controllers, wrappers, metrics, this
    episode loop): after a change to ffarm, a rerun recomputes its episodes. Only the other
    commands' modules (``ffarm.cli`` and what it dispatches to besides this one) are left out:
    the library never imports them."""
    from ffarm.cli import COMMANDS

    root = Path(__file__).resolve().parent
    commands = {"cli", *(module.removeprefix("ffarm.") for module, _ in COMMANDS.values())} - {__name__.removeprefix("ffarm.")}
    digest = hashlib.sha256()
    for path in sorted(root.rglob("*.py")):
        name = path.relative_to(root).with_suffix("").as_posix().replace("/", ".")
        if name not in commands:
            digest.update(name.encode() + b"\0" + path.read_bytes())
    return digest.hexdigest()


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
        return f"{_slug(self.policy.name)}__{_slug(self.scenario)}__{self.seed}"

    @property
    def config(self) -> dict[str, Any]:
        """Everything the episode's numbers depend on."""
        return {"policy": self.policy.describe(), "scenario": self.scenario, "env": self.env_kwargs,
                "seed": self.seed, "code": self.code}  # fmt: skip

    @property
    def config_hash(self) -> str:
        return hashlib.sha256(json.dumps(_json_safe(self.config), sort_keys=True).encode()).hexdigest()[:16]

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
    atomic_write(task.record_path, _dumps(record))
    return json.loads(_dumps(record))  # exactly what a resumed run reads back


def _progress(total: int, initial: int, enabled: bool):
    from tqdm.auto import tqdm

    return tqdm(total=total, initial=initial, disable=not enabled, unit="episode", desc="ffarm score",
                file=sys.stderr, dynamic_ncols=True)  # fmt: skip


def run_tasks(tasks: Sequence[EpisodeTask], workers: int, progress: bool = True,
              log: Callable[[str], None] = lambda message: None) -> list[dict[str, Any]]:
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
    with _progress(len(tasks), len(records), progress) as bar:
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


# ----------------------------------------------------------------------------------------------
# Aggregates and ranking
def _rank_by(keys: dict[str, tuple]) -> dict[str, int]:
    """Competition ranking (1, 2, 2, 4): equal keys share the best rank."""
    return {name: 1 + sum(other < key for other in keys.values()) for name, key in keys.items()}


def _or_inf(value: float | None) -> float:
    return math.inf if value is None else value


def aggregate_results(records: Sequence[dict[str, Any]], policies: Sequence[str],
                      scenarios: Sequence[str]) -> tuple[list[dict[str, Any]], list[dict[str, Any]]]:
    """``(aggregates, leaderboard)``: per (policy, scenario) statistics with their scenario rank,
    and the overall ranking (see the module docstring)."""
    aggregates = []
    for policy in policies:
        for scenario in scenarios:
            episodes = [r for r in records if r["policy"] == policy and r["scenario"] == scenario]
            if not episodes:
                continue
            stats = metrics.aggregate([r["metrics"] for r in episodes])
            aggregates.append({"policy": policy, "scenario": scenario, "n_episodes": len(episodes),
                               "failure_rate": stats["failed"]["mean"], "metrics": stats})  # fmt: skip
    for scenario in scenarios:
        cells = [a for a in aggregates if a["scenario"] == scenario]
        means = {a["policy"]: _or_inf(a["metrics"][RANKING_METRIC]["mean"]) for a in cells}
        ranks = _rank_by({a["policy"]: (a["failure_rate"], means[a["policy"]]) for a in cells})
        leader = means[min(ranks, key=ranks.get)] if cells else math.inf
        for a in cells:
            a["rank"] = ranks[a["policy"]]
            # The tie-break of the overall ranking: this cell's mean p_pos over the scenario leader's.
            a["relative_" + RANKING_METRIC] = 1.0 if means[a["policy"]] == leader else means[a["policy"]] / leader
    rows = []
    for policy in policies:
        cells = [a for a in aggregates if a["policy"] == policy]
        if not cells:
            continue
        failed = [r["metrics"]["failed"] for r in records if r["policy"] == policy]
        rows.append({"policy": policy, "mean_rank": float(np.mean([a["rank"] for a in cells])),
                     "failure_rate": float(np.mean(failed)), "n_episodes": len(failed),
                     "mean_relative_" + RANKING_METRIC: float(np.mean([a["relative_" + RANKING_METRIC] for a in cells]))})  # fmt: skip
    key = ("mean_rank", "failure_rate", "mean_relative_" + RANKING_METRIC)
    overall = _rank_by({row["policy"]: tuple(row[k] for k in key) for row in rows})
    for row in rows:
        row["rank"] = overall[row["policy"]]
    rows.sort(key=lambda row: (row["rank"], policies.index(row["policy"])))
    return aggregates, [{"rank": row.pop("rank"), **row} for row in rows]


# ----------------------------------------------------------------------------------------------
# Outputs
def _fmt(value: float | None, digits: int = 3) -> str:
    """``digits`` significant digits (``1.00``, ``0.0123``); whole numbers up to a million; scientific notation beyond."""
    if value is None:
        return "-"
    magnitude = abs(value)
    if magnitude == 0:
        return "0"
    if 1e-3 <= magnitude < 10**digits:
        return f"{value:#.{digits}g}".rstrip(".")
    if 10**digits <= magnitude < 1e6:
        return f"{value:.0f}"
    return f"{value:.{digits - 1}e}"


def _cell(stat: dict[str, Any]) -> str:
    if stat["ci95"] is None:
        return _fmt(stat["mean"])
    return f"{_fmt(stat['mean'])} ± {_fmt(stat['ci95'], 2)}"


def _failures(agg: dict[str, Any]) -> str:
    failed = round(agg["failure_rate"] * agg["n_episodes"])
    return f" ({failed}/{agg['n_episodes']} failed)" if failed else ""


def leaderboard_rows(result: ScoreResult) -> tuple[list[str], list[list[str]]]:
    """Header and rows of the overall table: rank, policy, mean p_pos ± CI per scenario, failures, mean rank."""
    cells = {(a["policy"], a["scenario"]): a for a in result.aggregates}
    header = ["Rank", "Policy", *result.scenario_names, "Failure rate", "Mean rank"]
    rows = []
    for row in result.leaderboard:
        rows.append([
            str(row["rank"]), row["policy"],
            *(_cell(cells[row["policy"], s]["metrics"][RANKING_METRIC]) + _failures(cells[row["policy"], s])
              if (row["policy"], s) in cells else "-" for s in result.scenario_names),
            f"{100 * row['failure_rate']:.0f}%", f"{row['mean_rank']:.2f}",
        ])  # fmt: skip
    return header, rows


def format_table(header: Sequence[str], rows: Sequence[Sequence[str]]) -> str:
    """A plain-text table with aligned columns."""
    widths = [max(len(str(c)) for c in column) for column in zip(header, *rows)]
    line = lambda cells: "  ".join(str(c).ljust(w) for c, w in zip(cells, widths)).rstrip()  # noqa: E731
    return "\n".join([line(header), line("-" * w for w in widths), *(line(r) for r in rows)])


def markdown_table(header: Sequence[str], rows: Sequence[Sequence[str]]) -> str:
    out = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    return "\n".join(out + ["| " + " | ".join(r) + " |" for r in rows])


DETAIL_COLUMNS = (  # (metric, heading) of the per-scenario tables of leaderboard.md
    ("p_pos", "p_pos (m s)"), ("p_pos_last5", "p_pos last 5 s (m s)"), ("p_velo", "p_velo (m)"),
    ("rms_error", "RMS error (m)"), ("final_error", "final error (m)"), ("settling_time", "settling time (s)"),
    ("max_voltage", "max voltage (V)"), ("energy", "energy (V² s)"), ("saturation_fraction", "saturated"),
)  # fmt: skip


def leaderboard_markdown(result: ScoreResult) -> str:
    header, rows = leaderboard_rows(result)
    seeds = "; ".join(f"{s}: {_seed_text(result.seeds[s])}" for s in result.scenario_names)
    parts = [
        "# ffarm leaderboard", "",
        f"`{result.command}` (ffarm {result.version}). Seeds: {seeds}.", "",
        f"Cells: mean `{RANKING_METRIC}` = ∫‖x − x_d‖ dt over the whole horizon (m s) ± the half width of its 95% "
        "confidence interval (Student t; none with one episode: scenarios without randomness are deterministic).",
        "",
        "Ranking: in each scenario, fewer failed (terminated) episodes first, then smaller mean p_pos; overall, "
        "by mean scenario rank, then overall failure rate, then mean p_pos relative to each scenario's leader. "
        "Equal keys share a rank.", "",
        markdown_table(header, rows), "",
    ]  # fmt: skip
    cells = {(a["policy"], a["scenario"]): a for a in result.aggregates}
    for scenario in result.scenario_names:
        parts += [f"## {scenario}", "", result.scenarios[scenario]["description"], ""]
        detail_header = ["Rank", "Policy", *(h for _, h in DETAIL_COLUMNS), "failed", "p_pos worst 10%"]
        detail_rows = []
        for a in sorted((cells[p, scenario] for p in result.policy_names if (p, scenario) in cells), key=lambda a: a["rank"]):
            stats = a["metrics"]
            detail_rows.append([str(a["rank"]), a["policy"], *(_cell(stats[m]) for m, _ in DETAIL_COLUMNS),
                                f"{round(a['failure_rate'] * a['n_episodes'])}/{a['n_episodes']}",
                                _fmt(stats[RANKING_METRIC]["cvar10"])])  # fmt: skip
        parts += [markdown_table(detail_header, detail_rows), ""]
    parts += ["Plots: [tracking error](error_vs_time.png), [x-y trajectories](trajectories.png).", ""]
    return "\n".join(parts)


def _seed_text(seeds: Sequence[int]) -> str:
    """Compact seed list: ``[0, 1, 2, 7]`` -> ``"0-2,7"``."""
    runs, out = [], []
    for s in seeds:
        if runs and s == runs[-1][1] + 1:
            runs[-1][1] = s
        else:
            runs.append([s, s])
    for low, high in runs:
        out.append(str(low) if low == high else f"{low}-{high}")
    return ",".join(out)


def write_csv(path: Path, records: Sequence[dict[str, Any]]) -> None:
    buffer = io.StringIO()
    writer = csv.writer(buffer, lineterminator="\n")
    writer.writerow(["policy", "scenario", "seed", "termination_reason", "duration", *metrics.METRIC_KEYS])
    for r in records:
        values = [r["metrics"][k] for k in metrics.METRIC_KEYS]
        writer.writerow([r["policy"], r["scenario"], r["seed"], r["termination_reason"] or "", r["duration"],
                         *("" if v is None else repr(v) if isinstance(v, float) else v for v in values)])  # fmt: skip
    atomic_write(path, buffer.getvalue().encode())


def write_plots(result: ScoreResult, out: Path, tasks: Sequence[EpisodeTask]) -> list[Path]:
    """``error_vs_time.png`` (median over seeds, min-max band) and ``trajectories.png`` (first seed)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    series: dict[tuple[str, str], list[dict[str, np.ndarray]]] = {}
    for task in tasks:
        with np.load(task.series_path) as data:
            series.setdefault((task.policy.name, task.scenario), []).append({k: data[k] for k in data.files})
    colors = {p: plt.cm.tab10(i % 10) for i, p in enumerate(result.policy_names)}
    n = len(result.scenario_names)
    cols = min(3, n)
    rows = math.ceil(n / cols)
    written = []
    for name, draw in (("error_vs_time.png", _draw_errors), ("trajectories.png", _draw_paths)):
        fig, axes = plt.subplots(rows, cols, figsize=(5.2 * cols, 4.2 * rows), squeeze=False)
        for ax, scenario in zip(axes.flat, result.scenario_names):
            for policy in result.policy_names:
                if (policy, scenario) in series:
                    draw(ax, series[policy, scenario], policy, colors[policy])
            ax.set_title(scenario)
        for ax in list(axes.flat)[n:]:
            ax.set_visible(False)
        handles, labels = axes.flat[0].get_legend_handles_labels()
        fig.legend(handles, labels, loc="lower center", ncol=min(len(labels), 6), frameon=False)
        fig.tight_layout(rect=(0, 0.06, 1, 1))
        fig.savefig(out / name, dpi=110)
        plt.close(fig)
        written.append(out / name)
    return written


def _draw_errors(ax, runs: list[dict[str, np.ndarray]], policy: str, color) -> None:
    length = max(len(r["position_error"]) for r in runs)
    time_axis = next(r["time"] for r in runs if len(r["time"]) == length)
    errors = np.full((len(runs), length), np.nan)
    for i, r in enumerate(runs):
        errors[i, : len(r["position_error"])] = r["position_error"]
    ax.semilogy(time_axis, np.nanmedian(errors, axis=0), color=color, label=policy, lw=1.2)
    if len(runs) > 1:
        ax.fill_between(time_axis, np.nanmin(errors, axis=0), np.nanmax(errors, axis=0), color=color, alpha=0.2, lw=0)
    ax.set_xlabel("t (s)")
    ax.set_ylabel("‖x − x_d‖ (m)")


def _draw_paths(ax, runs: list[dict[str, np.ndarray]], policy: str, color) -> None:
    run = runs[0]
    if not ax.lines:
        ax.plot(*run["target_pos"].T, "k--", lw=1, label="desired", zorder=5)
    ax.plot(*run["ee_pos"].T, color=color, lw=1, label=policy)
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")


# ----------------------------------------------------------------------------------------------
# The whole run
@dataclass
class ScoreResult:
    """What a scoring run produced (the content of ``results.json``)."""

    version: str
    command: str
    policies: list[dict[str, Any]]
    scenarios: dict[str, dict[str, Any]]
    seeds: dict[str, list[int]]
    episodes: list[dict[str, Any]]
    aggregates: list[dict[str, Any]]
    leaderboard: list[dict[str, Any]]

    @property
    def policy_names(self) -> list[str]:
        return [p["name"] for p in self.policies]

    @property
    def scenario_names(self) -> list[str]:
        return list(self.scenarios)

    def to_json(self) -> dict[str, Any]:
        keep = ("policy", "scenario", "seed", "metrics", "steps", "duration", "termination_reason")
        return {
            "ffarm_version": self.version, "command": self.command, "policies": self.policies,
            "scenarios": self.scenarios, "seeds": self.seeds, "metric_keys": list(metrics.METRIC_KEYS),
            "ranking": f"per scenario by (failure rate, mean {RANKING_METRIC}); overall by (mean scenario rank, "
                       f"failure rate, mean {RANKING_METRIC} relative to each scenario's leader)",
            "episodes": [{k: r[k] for k in keep} for r in self.episodes],
            "aggregates": self.aggregates, "leaderboard": self.leaderboard,
        }  # fmt: skip


def _scenario_record(scenario: Scenario, env_kwargs: dict[str, Any]) -> dict[str, Any]:
    shipped = scenario.path is not None and scenario.path.parent == data_dir("envs")
    path = f"envs/{scenario.name}.toml" if shipped else str(scenario.path)
    return {"id": scenario.id, "description": scenario.description, "path": path, "env": env_kwargs}


def plan(policies: Sequence[PolicySource], scenarios: Sequence[Scenario], seeds: list[int] | None,
         out: Path, duration: float | None = None) -> tuple[list[EpisodeTask], dict[str, dict[str, Any]], dict[str, list[int]]]:
    """The episode tasks, the scenario records and the seeds per scenario; checks every scenario's arguments."""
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


def score(policies: Sequence[PolicySource], scenarios: Sequence[Scenario], seeds: list[int] | None, out: Path, *,
          workers: int = 1, duration: float | None = None, progress: bool = False, plots: bool = True,
          command: str = "ffarm score", log: Callable[[str], None] = lambda message: None) -> ScoreResult:
    """Run (or resume) the episodes and write ``results.json``, ``results.csv``, ``leaderboard.md`` and the plots to ``out``."""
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
    names = [p.name for p in policies]
    aggregates, leaderboard = aggregate_results(records, names, list(scenario_records))
    result = ScoreResult(__version__, command, [p.describe() for p in policies], scenario_records, seed_map,
                         records, aggregates, leaderboard)  # fmt: skip
    atomic_write(out / "results.json", _dumps(result.to_json()))
    write_csv(out / "results.csv", records)
    atomic_write(out / "leaderboard.md", leaderboard_markdown(result).encode())
    if plots:
        try:
            write_plots(result, out, tasks)
        except ImportError as err:
            log(f"warning: no plots ({err}); install matplotlib (pip install 'ffarm[render]')")
    return result


# ----------------------------------------------------------------------------------------------
# Command line
def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.description = "Evaluate policies on a suite of scenarios and write a leaderboard (see ffarm.evaluation.scoring)."
    parser.add_argument("--policies", metavar="LIST", help="comma-separated: baseline names, registered policies, "
                        "SB3 model files (path.zip, ALGO:path.zip), policy folders or module:attribute "
                        "(default: every shipped baseline and registered policy)")  # fmt: skip
    parser.add_argument("--scenarios", metavar="LIST", help="comma-separated scenario names or .toml spec files (default: the whole suite)")
    parser.add_argument("--seeds", default="auto", metavar="SEEDS",
                        help=f"a count (5 = seeds 0-4), a list with ranges (3,7,9001-9010), or auto (default: seed 0 on "
                        f"deterministic scenarios, {AUTO_SEEDS} seeds on randomized ones)")  # fmt: skip
    parser.add_argument("--out", default=DEFAULT_OUT, metavar="DIR", help=f"output folder; a rerun resumes it (default: {DEFAULT_OUT})")
    parser.add_argument("--workers", type=int, default=None, metavar="N",
                        help="parallel processes (default: the number of CPUs); results do not depend on it")  # fmt: skip
    parser.add_argument("--duration", type=float, default=None, metavar="SECONDS",
                        help="override every scenario's horizon, for quick checks (not comparable with the leaderboard)")  # fmt: skip
    parser.add_argument("--no-plots", action="store_true", help="skip the PNG plots")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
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


def run(args: argparse.Namespace) -> int:
    try:
        if args.list:
            names, problem = builtin_baselines()
            print("baselines:", ", ".join(names) or f"none ({problem})")
            print("registered:", ", ".join(f"{n} ({p})" for n, p in registered_policies().items()) or "none")
            print("scenarios:", ", ".join(scenario_names()))
            return 0
        seeds = parse_seeds(args.seeds)
        workers = (os.cpu_count() or 1) if args.workers is None else args.workers
        if workers < 1:
            raise UsageError(f"--workers must be at least 1, got {workers}")
        if args.duration is not None and not (args.duration > 0 and math.isfinite(args.duration)):
            raise UsageError(f"--duration must be a positive number of seconds, got {args.duration}")
        scenarios = resolve_scenarios(_split(args.scenarios) if args.scenarios else None)
        policies = resolve_policies(_split(args.policies) if args.policies else None, _warn)
        out = Path(args.out)
        if out.exists() and not out.is_dir():
            raise UsageError(f"--out {out} exists and is not a folder")
        start = time.perf_counter()
        result = score(policies, scenarios, seeds, out, workers=workers, duration=args.duration,
                       progress=not args.no_progress, plots=not args.no_plots, command=_command_text(args), log=_warn)  # fmt: skip
    except UsageError as err:
        _warn(f"error: {err}")
        return 2
    except EvaluationError as err:
        _warn(f"evaluation failed: {err}\nfinished episodes are kept in {args.out}/episodes; rerun to resume")
        return 1
    except KeyboardInterrupt:
        _warn(f"interrupted; finished episodes are kept in {args.out}/episodes; rerun to resume")
        return 130
    header, rows = leaderboard_rows(result)
    print(f"\nmean {RANKING_METRIC} (m s) ± 95% CI per scenario; {len(result.episodes)} episodes, "
          f"{time.perf_counter() - start:.0f} s\n")  # fmt: skip
    print(format_table(header, rows))
    print(f"\nwrote {out}/results.json, results.csv, leaderboard.md{'' if args.no_plots else ', error_vs_time.png, trajectories.png'}")
    return 0
