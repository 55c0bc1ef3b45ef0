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
kept in ``report/replays/`` under its episode's ``config_hash`` (:mod:`ffarm.scoring.replays`):
``ffarm score`` writes those of the episodes it ran in whole cells as it runs them, and a
rebuild reruns nothing.
"""

from __future__ import annotations

import functools
import json
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from ffarm.environments.arm import FreeFloatingArmEnv
from ffarm.environments.registration import is_spatial_kwargs
from ffarm.evaluation.batched import build_batched, rollout_batch
from ffarm.evaluation.rollout import rollout
from ffarm.jobs import Done, Job, Runner
from ffarm.policies.sources import PolicySource
from ffarm.scoring.replays import frames, read_replay, write_replay
from ffarm.scoring.store import series_stride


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
    return frames(episode, rows, _arm(taps[-1]).plant_params.robot, seed, series_stride(env_kwargs), stored_ee)


def run_replays_batched(
    source: PolicySource, env_kwargs: dict[str, Any], seeds: Sequence[int], stored: Sequence[np.ndarray | None]
) -> list[dict[str, Any]]:
    """Rerun the episodes of ``seeds`` as one batch (:func:`ffarm.evaluation.batched.rollout_batch`, the
    scoring run's loop) when the policy can run batched, else one by one; their frames (:func:`frames`)."""
    policy = build_batched(source.build, env_kwargs, len(seeds))
    if policy is None:
        return [run_replay(source, env_kwargs, seed, ee) for seed, ee in zip(seeds, stored)]
    episodes = rollout_batch(policy, env_kwargs, seeds, configuration=True)
    stride = series_stride(env_kwargs)
    return [
        frames(episode, np.asarray(episode.configuration), episode.robot, seed, stride, ee)
        for episode, seed, ee in zip(episodes, seeds, stored)
    ]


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


def run_replays(
    tasks: Sequence[ReplayTask], cache: Path, workers: int = 1, log: Callable[[str], None] = lambda message: None
) -> dict[str, dict[str, Any] | None]:
    """Each task's replay by ``key``: from ``cache`` when it holds one for the same episode, else
    rerun (in ``workers`` spawned processes when more than one) and cached; ``None`` for the
    episodes of a policy that cannot be rebuilt here (a missing model file or extra: ``log`` says why, once)
    and for spatial episodes (the replay draws the planar robot)."""
    results = {task.key: read_replay(cache / f"{task.key}.json", task.config_hash) for task in tasks}
    spatial = [task for task in tasks if is_spatial_kwargs(task.env_kwargs)]
    if spatial:
        log(f"no replays of {len(spatial)} spatial episode(s): the replay draws the planar robot")
    todo = [task for task in tasks if results[task.key] is None and task not in spatial]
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
            write_replay(cache / f"{task.key}.json", task.config_hash, replay)
            results[task.key] = replay

    jobs = list(groups.values())
    if workers <= 1 or len(jobs) == 1:
        for group in jobs:
            finish(group, functools.partial(run_group, group))
        return results

    def collect(done: Done[int]) -> None:
        def value() -> list[dict[str, Any]]:
            if done.error is not None:
                raise done.error
            return done.value

        finish(jobs[done.key], value)

    # the job runner's processes (ffarm.jobs): a Ctrl-C, or a killed parent, leaves no worker behind
    with Runner("processes", min(workers, len(jobs))) as runner:
        runner.run([Job(k, run_group, (group,)) for k, group in enumerate(jobs)], collect)
    return results
