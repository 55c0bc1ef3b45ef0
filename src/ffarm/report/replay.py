"""Replays: a scored episode rerun to draw the robot, frame by frame.

The series ``ffarm score`` stores hold the end-effector and target paths and the error, not the
base and joint angles a drawing of the arm needs; storing those for every episode would grow
every file for the few episodes a report shows. So the report reruns the chosen episodes
(same policy, environment arguments and seed: :func:`ffarm.evaluation.rollout.rollout`, whose
numbers are those of the scoring run) with a wrapper that samples the true configuration
``g = (x0, y0, th0, q1, q2)`` each control period, and checks the rerun's end-effector path
against the stored one (a mismatch means stale episodes: the replay says so). A replay is
cached in ``report/replays/`` under its episode's ``config_hash``: a rebuild reruns nothing.
"""

from __future__ import annotations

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
from ffarm.evaluation.rollout import rollout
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
    """Rerun one episode; its frames as JSON-ready lists (at most :data:`MAX_FRAMES`): ``t`` (s),
    ``base`` (x, y, th0), ``joints`` (joint 1, joint 2, end-effector; m), ``target`` (m),
    ``error`` (m), ``voltage`` (V, per period, so one fewer) and ``base_size`` (m);
    ``matches``: whether the end-effector path equals ``stored_ee`` (the stored series' ``ee_pos``),
    ``None`` without one."""
    taps: list[_ConfigurationTap] = []

    def build(env: gym.Env):
        taps.append(_ConfigurationTap(env))
        return source.build(taps[-1])

    episode = rollout(build, env_kwargs, seed)  # it calls build first: taps has the one tap
    n, robot = len(episode.ee_pos), _arm(taps[-1]).plant_params.robot
    sampled = getattr(taps[-1], "rows", [])  # none when the policy cannot run (unstepped)
    rows = np.array(sampled[:n]) if len(sampled) >= n else np.zeros((0, 5))
    matches = None
    if stored_ee is not None and len(stored_ee):
        rerun = episode.ee_pos[:: series_stride(env_kwargs)].astype(np.float32)
        matches = bool(rerun.shape == stored_ee.shape and np.allclose(rerun, stored_ee, atol=1e-5))
    step = max(1, int(np.ceil(n / MAX_FRAMES)))
    keep = np.arange(0, n, step)
    voltage, frames = episode.signals.voltage, rows[keep[keep < len(rows)]]
    return {
        "seed": seed,
        "t": np.round(episode.time[keep], 4).tolist(),
        "base": np.round(frames[:, :3], 5).tolist(),
        "joints": np.round(plant.joint_positions(robot, frames) if len(frames) else frames, 5).tolist(),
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
    log(f"rerunning {len(todo)} episode(s) for the replays ({len(tasks) - len(todo)} cached)")
    broken: set[str] = set()

    def finish(task: ReplayTask, compute: Callable[[], dict[str, Any]]) -> None:
        if task.source.name in broken:
            return
        try:
            replay = compute()
        except Exception as err:
            broken.add(task.source.name)
            log(f"warning: no replays of {task.source.name}: {type(err).__name__}: {err}")
            return
        atomic_write(cache / f"{task.key}.json", json_bytes({"config_hash": task.config_hash, "replay": replay}))
        results[task.key] = replay

    if workers <= 1 or len(todo) == 1:
        for task in todo:
            finish(task, task.run)
        return results
    context = multiprocessing.get_context("spawn")  # as ffarm score's workers: no fork of a process with threads
    with ProcessPoolExecutor(max_workers=min(workers, len(todo)), mp_context=context) as pool:
        for task, future in [(task, pool.submit(task.run)) for task in todo]:
            finish(task, future.result)
    return results
