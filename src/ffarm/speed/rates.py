"""The measurements ``ffarm bench`` (:mod:`ffarm.speed.bench`, :mod:`ffarm.speed.spatial_bench`) is made of: a
:class:`Row` and the rates of single and vector environments, each a function of the seconds it may run."""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import gymnasium as gym


@dataclass
class Row:
    """One measurement: ``rate`` (``unit``), the best over rounds; ``peers`` name the rows it is compared with."""

    name: str
    unit: str
    measure: Callable[[float], float] | None
    peers: tuple[str, ...] = ()
    note: str = ""
    rate: float = 0.0
    previous: float | None = None  # the previous release's figure for this row (PREVIOUS), if any


def single_env_rate(make: Callable[[], gym.Env]) -> Callable[[float], float]:
    env = make()
    env.reset(seed=0)
    env.action_space.seed(0)
    actions = [env.action_space.sample() for _ in range(256)]
    for k in range(100):  # warm up: first-call costs (compilation, checker wrappers)
        if any(env.step(actions[k])[2:4]):
            env.reset()

    def measure(seconds: float) -> float:
        steps, start = 0, time.perf_counter()
        while True:
            for a in actions:
                _, _, terminated, truncated, _ = env.step(a)
                if terminated or truncated:
                    env.reset()
            steps += len(actions)
            elapsed = time.perf_counter() - start
            if elapsed >= seconds:
                return steps / elapsed

    return measure


def batched_rate(step: Callable[[Any], Any], actions: list[Any], num_envs: int) -> Callable[[float], float]:
    """A measurement of env-steps per second: ``step`` cycles through ``actions`` for ``seconds``."""

    def measure(seconds: float) -> float:
        steps, start = 0, time.perf_counter()
        while True:
            for a in actions:
                step(a)
            steps += len(actions)
            elapsed = time.perf_counter() - start
            if elapsed >= seconds:
                return steps * num_envs / elapsed

    return measure


def vector_env_rate(make: Callable[[], Any]) -> Callable[[float], float]:
    env = make()
    env.reset(seed=0)
    env.action_space.seed(0)
    actions = [env.action_space.sample() for _ in range(8)]
    for a in actions[:3]:
        env.step(a)
    return batched_rate(env.step, actions, env.num_envs)
