"""The spatial robot's rows of ``ffarm bench`` (:mod:`ffarm.speed.bench`): ``FreeFloatingArm3D-v0`` single, against
MuJoCo's 7-joint ``Pusher-v5`` in the same run, and its native vector env, each noting where its step time goes."""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

import gymnasium as gym
import numpy as np

from ffarm.speed.rates import Row, single_env_rate, vector_env_rate

SPATIAL_ID = "FreeFloatingArm3D-v0"  # the spatial robot (docs/model.md, section 9), against Gymnasium's 7-joint Pusher
PUSHER = "Pusher-v5 (MuJoCo, single)"
SPATIAL_SINGLE = f"{SPATIAL_ID} (single, 7 joints)"
SPATIAL_VECTOR_N = 1024  # the spatial vector env's N (a step costs about 100 times the planar one's)


def _kernel_share(row: Row, env: Any, step: Callable[[], Any], what: str) -> None:
    """Run ``step`` for about 0.3 s of CPU time with the spatial env's compiled step timed apart; write the kernel's
    share into ``row.note`` (the rest is the Python around it: checks, observation and info dicts, wrappers).
    CPU time (every thread of the process), not wall time: on a shared machine a descheduled process would
    otherwise charge its waits to whatever it was running."""
    batch = env.unwrapped.batch
    kernel, spent = batch._kernel, [0.0]

    def timed(*args: Any) -> Any:
        start = time.process_time()
        out = kernel(*args)
        spent[0] += time.process_time() - start
        return out

    batch._kernel = timed
    start = time.process_time()
    while time.process_time() - start < 0.3:
        step()
    total = time.process_time() - start
    batch._kernel = kernel
    row.note = f"{what}; {spent[0] / total:.0%} of the CPU time in the compiled kernel, the rest Python around it"


def spatial_rows(n: int) -> tuple[Row, Row]:
    """The spatial robot's single env and vector env (``n`` rows) rows, each noting where its time goes."""
    single_row = Row(SPATIAL_SINGLE, "steps/s", None, peers=(PUSHER,))
    vector_row = Row(f"{SPATIAL_ID} vector, N={n}", "env-steps/s", None, peers=(SPATIAL_SINGLE,))
    single_measure = single_env_rate(lambda: gym.make(SPATIAL_ID))
    vector = gym.make_vec(SPATIAL_ID, num_envs=n, vectorization_mode="vector_entry_point")
    vector_measure = vector_env_rate(lambda: vector)
    env = gym.make(SPATIAL_ID)
    env.reset(seed=0)
    zeros, vector_zeros = np.zeros(7), np.zeros((n, 7))
    what = "dt 0.01 s, 4 RK4 substeps, one compiled call per step"

    def single_step() -> None:
        if any(env.step(zeros)[2:4]):
            env.reset()

    def single(seconds: float) -> float:
        _kernel_share(single_row, env, single_step, what)
        return single_measure(seconds)

    def batched(seconds: float) -> float:
        _kernel_share(vector_row, vector, lambda: vector.step(vector_zeros), "one compiled call for all rows")
        return vector_measure(seconds)

    single_row.measure, vector_row.measure = single, batched
    return single_row, vector_row
