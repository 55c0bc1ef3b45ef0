"""Replays: a scored episode rerun to draw the robot, frame by frame.

The series ``ffarm score`` stores hold the end-effector and target paths and the error, not the
base and joint angles a drawing of the arm needs; storing those for every episode would grow
every file for the few episodes a report shows. So the report reruns the chosen episodes
(same policy, environment arguments and seed), those of one policy on one scenario as one batch
of the scoring run's own loop (:func:`ffarm.evaluation.batched.rollout_batch`, which samples the
true configuration ``g = (x0, y0, th0, q1, q2)`` each control period when asked), a policy
that cannot run batched episode by episode (:func:`ffarm.evaluation.rollout.rollout` with a
wrapper that samples ``g``), and checks the rerun's end-effector path
against the stored one (a mismatch means stale episodes: the replay says so). A replay is
cached in ``report/replays/`` under its episode's ``config_hash``: a rebuild reruns nothing.
"""

from __future__ import annotations

import functools
import json
import multiprocessing
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from ffarm.environments.arm import FreeFloatingArmEnv
from ffarm.evaluation.batched import build_batched, rollout_batch
from ffarm.evaluation.rollout import Episode, rollout
from ffarm.files import atomic_write, json_bytes
from ffarm.physics import plant
from ffarm.policies.sources import PolicySource
from ffarm.scoring.store import series_stride

MAX_FRAMES = 400  # frames kept per replay (the page's animation and traces)


def _arm(env: gym.Env) -> FreeFloatingArmEnv:
    core = env.unwrapped
    assert isinstance(core, FreeFloatingArmEnv)  # a scenario's environment
    return core


class _ConfigurationTap(gym.Wrapper):
    """Samples the true configuration ``g`` after the reset and after every control period."""

    def reset(self, **kwargs: Any):
        result = self.env.reset(**kwargs)
        self.rows = [np.array(_arm(self.env).state[:5], dtype=float)]
        return result

    def step(self, action):
        result = self.env.step(action)
        self.rows.append(np.array(_arm(self.env).state[:5], dtype=float))
        return result


def run_replay(
    source: PolicySource, env_kwargs: dict[str, Any], seed: int, stored_ee: np.ndarray | None = None
) -> dict[str, Any]:
    """Rerun one episode alone (:func:`ffarm.evaluation.rollout.rollout`); its frames (:func:`frames`)."""
    taps: list[_ConfigurationTap] = []

    def build(env: gym.Env):
        taps.append(_ConfigurationTap(env))
        return source.build(taps[-1])

    episode = rollout(build, env_kwargs, seed)  # it calls build first: taps has the one tap
    n = len(episode.ee_pos)
    sampled = getattr(taps[-1], "rows", [])  # none when the policy cannot run (unstepped)
    rows = np.array(sampled[:n]) if len(sampled) >= n else np.zeros((0, 5))
    return frames(episode, rows, _arm(taps[-1]).plant_params.robot, env_kwargs, seed, stored_ee)


def run_replays_batched(
    source: PolicySource, env_kwargs: dict[str, Any], seeds: Sequence[int], stored: Sequence[np.ndarray | None]
) -> list[dict[str, Any]]:
    """Rerun the episodes of ``seeds`` as one batch (:func:`ffarm.evaluation.batched.rollout_batch`, the
    scoring run's loop) when the policy can run batched, else one by one; their frames (:func:`frames`)."""
    policy = build_batched(source.build, env_kwargs, len(seeds))
    if policy is None:
        return [run_replay(source, env_kwargs, seed, ee) for seed, ee in zip(seeds, stored)]
    episodes = rollout_batch(policy, env_kwargs, seeds, configuration=True)
    return [
        frames(episode, np.asarray(episode.configuration), episode.robot, env_kwargs, seed, ee)
        for episode, seed, ee in zip(episodes, seeds, stored)
    ]


def frames(
    episode: Episode,
    rows: np.ndarray,
    robot: plant.RobotParams,
    env_kwargs: dict[str, Any],
    seed: int,
    stored_ee: np.ndarray | None = None,
) -> dict[str, Any]:
    """An episode's frames as JSON-ready lists (at most :data:`MAX_FRAMES`), from its true configurations
    ``rows`` ``(N + 1, 5)`` and ``robot``: ``t`` (s), ``base`` (x, y, th0), ``joints`` (joint 1, joint 2,
    end-effector; m), ``target`` (m), ``error`` (m), ``voltage`` (V, per period, so one fewer) and
    ``base_size`` (m); ``matches``: whether the end-effector path equals ``stored_ee`` (the stored
    series' ``ee_pos``), ``None`` without one."""
    n = len(episode.ee_pos)
    matches = None
    if stored_ee is not None and len(stored_ee):
        rerun = episode.ee_pos[:: series_stride(env_kwargs)].astype(np.float32)
        matches = bool(rerun.shape == stored_ee.shape and np.allclose(rerun, stored_ee, atol=1e-5))
    step = max(1, int(np.ceil(n / MAX_FRAMES)))
    keep = np.arange(0, n, step)
    voltage, shown = episode.signals.voltage, rows[keep[keep < len(rows)]]
    return {
        "seed": seed,
        "t": np.round(episode.time[keep], 4).tolist(),
        "base": np.round(shown[:, :3], 5).tolist(),
        "joints": np.round(plant.joint_positions(robot, shown) if len(shown) else shown, 5).tolist(),
        "target": np.round(episode.target_pos[keep], 5).tolist(),
        "error": np.round(episode.signals.position_error[keep], 6).tolist(),
        "voltage": np.round(voltage[keep[keep < len(voltage)]], 3).tolist(),
        "voltage_bound": episode.signals.voltage_bound,
        "base_size": float(robot.b0),
        "failed": episode.signals.failed,
        "termination_reason": episode.signals.termination_reason,
        "matches": matches,
    }


@dataclass(frozen=True)
class ReplayTask:
    """One episode to replay; picklable, for worker processes. ``key``: its cache file's stem;
    ``config_hash``: the stored episode's (a cached replay of another hash is stale)."""

    key: str
    config_hash: str | None
    source: PolicySource
    env_kwargs: dict[str, Any]
    seed: int
    stored_ee: np.ndarray | None

    def run(self) -> dict[str, Any]:
        return run_replay(self.source, self.env_kwargs, self.seed, self.stored_ee)


def run_group(tasks: Sequence[ReplayTask]) -> list[dict[str, Any]]:
    """The replays of tasks of one policy on one scenario, as one batch (:func:`run_replays_batched`)."""
    first = tasks[0]
    return run_replays_batched(first.source, first.env_kwargs, [t.seed for t in tasks], [t.stored_ee for t in tasks])


def _cached(cache: Path, task: ReplayTask) -> dict[str, Any] | None:
    try:
        cached = json.loads((cache / f"{task.key}.json").read_text())
        return (
            cached["replay"] if task.config_hash is not None and cached.get("config_hash") == task.config_hash else None
        )
    except (OSError, ValueError, AttributeError, KeyError, TypeError):
        return None


def run_replays(
    tasks: Sequence[ReplayTask], cache: Path, workers: int = 1, log: Callable[[str], None] = lambda message: None
) -> dict[str, dict[str, Any] | None]:
    """Each task's replay by ``key``: from ``cache`` when it holds one for the same episode, else
    rerun (in ``workers`` spawned processes when more than one) and cached; ``None`` for the
    episodes of a policy that cannot be rebuilt here (a missing model file or extra: ``log`` says why, once)."""
    results = {task.key: _cached(cache, task) for task in tasks}
    todo = [task for task in tasks if results[task.key] is None]
    if not todo:
        return results
    groups: dict[tuple[str, str], list[ReplayTask]] = {}  # per policy and scenario: one batch each
    for task in todo:
        groups.setdefault((task.source.name, json.dumps(task.env_kwargs, sort_keys=True)), []).append(task)
    log(
        f"rerunning {len(todo)} episode(s) for the replays in {len(groups)} batch(es) ({len(tasks) - len(todo)} cached)"
    )
    broken: set[str] = set()

    def finish(group: list[ReplayTask], compute: Callable[[], list[dict[str, Any]]]) -> None:
        name = group[0].source.name
        if name in broken:
            return
        try:
            replays = compute()
        except Exception as err:
            broken.add(name)
            log(f"warning: no replays of {name}: {type(err).__name__}: {err}")
            return
        for task, replay in zip(group, replays):
            atomic_write(cache / f"{task.key}.json", json_bytes({"config_hash": task.config_hash, "replay": replay}))
            results[task.key] = replay

    jobs = list(groups.values())
    if workers <= 1 or len(jobs) == 1:
        for group in jobs:
            finish(group, functools.partial(run_group, group))
        return results
    context = multiprocessing.get_context("spawn")  # as ffarm score's workers: no fork of a process with threads
    with ProcessPoolExecutor(max_workers=min(workers, len(jobs)), mp_context=context) as pool:
        for group, future in [(group, pool.submit(run_group, group)) for group in jobs]:
            finish(group, future.result)
    return results
