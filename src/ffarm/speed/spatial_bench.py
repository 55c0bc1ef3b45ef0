"""The spatial robot's rows of ``ffarm bench`` (:mod:`ffarm.speed.bench`): ``FreeFloatingArm3D-v0`` single, against
MuJoCo's 7-joint ``Pusher-v5`` in the same run, and its native vector env, each noting where its step time goes;
and the spatial DSC (:mod:`ffarm.control.spatial`) in the loop, on the single env and batched on the vector env."""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

import gymnasium as gym
import numpy as np

from ffarm.speed.rates import Row, batched_rate, single_env_rate, vector_env_rate

SPATIAL_ID = "FreeFloatingArm3D-v0"  # the spatial robot (docs/model.md, section 9), against Gymnasium's 7-joint Pusher
PUSHER = "Pusher-v5 (MuJoCo, single)"
SPATIAL_SINGLE = f"{SPATIAL_ID} (single, 7 joints)"
SPATIAL_VECTOR_N = 1024  # the spatial vector env's N (a step costs about 100 times the planar one's)
SPATIAL_LOOP_N = 50  # the batched closed loop's N: a score run's seeds of one scenario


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


def closed_loop(n: int | None) -> Callable[[float], float]:
    """Env-steps per second of the spatial DSC driving ``FreeFloatingArm3D-v0``: the single env (``n`` None), or
    the vector env of ``n`` rows with one batched DSC (autoresets: the DSC restarts the rows whose time went back)."""
    from ffarm.control.spatial import make_spatial_baseline  # here: it needs MuJoCo (the spatial extra)

    if n is None:
        env: Any = gym.make(SPATIAL_ID)
    else:
        env = gym.make_vec(SPATIAL_ID, num_envs=n, vectorization_mode="vector_entry_point")
    policy = make_spatial_baseline("dsc", env.unwrapped, n_envs=n or 1)
    obs = [env.reset(seed=20_000)[0]]

    def step(_: Any) -> None:
        out = env.step(policy.predict(obs[0])[0])
        obs[0] = env.reset()[0] if n is None and any(out[2:4]) else out[0]

    for _ in range(3):  # warm up: compilation, first calls
        step(None)
    return batched_rate(step, [None] * 50, n or 1)


def spatial_rows(n: int) -> tuple[Row, ...]:
    """The spatial robot's single env and vector env (``n`` rows) rows, each noting where its time goes, and the
    spatial DSC's closed loops (single, and batched at ``min(n, SPATIAL_LOOP_N)`` rows)."""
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
    loop_n = min(n, SPATIAL_LOOP_N)
    note = "a decision and a step per period; the DSC's model in one compiled call (generalized_rows)"
    loops = (
        Row("Closed loop: spatial DSC + FreeFloatingArm3D-v0, 1 env", "steps/s", closed_loop(None), note=note),
        Row(
            f"Closed loop: batched spatial DSC + FreeFloatingArm3D-v0 vector, N={loop_n}",
            "env-steps/s",
            closed_loop(loop_n),
            note=note,
        ),
    )
    return single_row, vector_row, *loops
