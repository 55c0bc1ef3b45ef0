"""``ffarm bench``: ffarm's speed against peer environments, measured in one run.

::

    ffarm bench                      # about a minute; prints the table
    ffarm bench --out docs/bench.md  # also writes it as Markdown
    ffarm bench --num-envs 1024 --seconds 2

What is measured (every rate is the best of ``--repeats`` rounds, rows measured round-robin,
so that a noisy neighbour on the machine slows all rows alike rather than one):

* Single environments from ``gym.make`` with their default wrappers, stepped with random
  actions drawn beforehand from the action space (the sampler is not timed), resetting when
  an episode ends: ``FreeFloatingArm-v0`` at its default accuracy (4 RK4 substeps) against
  Gymnasium's ``Pendulum-v1`` and MuJoCo's ``Reacher-v5`` (needs ``mujoco``: ``pip install
  ffarm[bench]``). Also ``substeps=8``, the former default, more accurate. And the spatial
  robot, ``FreeFloatingArm3D-v0`` (7 joints; the ``spatial`` extra), against MuJoCo's 7-joint
  ``Pusher-v5``, and its native vector env at ``N = min(--num-envs, 1024)``; their notes say which share
  of a step is the compiled kernel (:mod:`ffarm.physics.spatial.kernels`) and which the Python around it.
* The native vector environment (``gym.make_vec(..., vectorization_mode="vector_entry_point")``)
  at ``N = --num-envs`` against Gymnasium's ``CartPoleVectorEnv`` at the same ``N``, in
  environment steps per second, with autoreset; at the default substeps and at 8.
* Stable-Baselines3 (if installed): the ``VecEnv`` adapter of :mod:`ffarm.learning.sb3` over the
  native vector env against SB3's ``DummyVecEnv`` of single ``FlatObservation`` envs, both
  at ``min(N, 64)`` environments, what ``ffarm train`` would step; likewise the batched
  residual ``VecEnv`` (:class:`ffarm.learning.sb3.ResidualSB3VecEnv`: plant and DSC batched) against a
  ``DummyVecEnv`` of :class:`ffarm.learning.residual.ResidualWrapper` envs (one DSC each).
* The closed loop of the paper's controller (compiled, :mod:`ffarm.control.dsc_kernel`), in
  simulated seconds per wall-clock second (all environments together, i.e. times real time):
  a user's loop ``action, _ = policy.predict(obs); obs, *_ = env.step(action)`` with
  ``env = gym.make(...)`` and ``policy = make_baseline("dsc", model)``, and the batched DSC
  (``n_envs=N``) driving the vector environment.
* The kernels' compile time: importing and first stepping with an empty numba cache
  (the first use on a machine), then with the cache filled (every later process).
* The leaderboard: the wall time and episodes per second of ``ffarm score`` on the whole default
  suite (every shipped policy, 50 seeds on each stochastic scenario; what ``make score`` runs,
  without the plots), in a fresh output folder, after the rows above have filled the numba
  cache (``--no-score`` skips it).

Speed claims about ffarm come from this command only, as ratios against peers measured in the
same run; the README's table is its ``--out`` file. Rows that existed in the previous release
also print its figure (:data:`PREVIOUS`, measured by this command on the same machine before
the compiled DSC and the 4-substep default), and the ratio to it: across runs, so only large
ratios mean anything.
"""

from __future__ import annotations

import contextlib
import importlib.metadata
import importlib.util
import os
import platform
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from ffarm.speed.rates import Row, batched_rate, single_env_rate, vector_env_rate
from ffarm.speed.spatial_bench import PUSHER, SPATIAL_SINGLE, SPATIAL_VECTOR_N, spatial_rows

DEFAULT_ID = "FreeFloatingArm-v0"
SB3_ENVS = 64  # environments of the SB3 rows: a typical n_envs for training
PREVIOUS_N = 4096  # the N of the previous release's batched figures
# The previous release's figures (docs/bench.md of ffarm 0.1.0, numpy DSC), by row name; rows naming "{n}"
# apply only at N = PREVIOUS_N. The env rows are the old rows at today's settings (its substeps=4 rows
# for today's default); the DSC and SB3 rows then ran at the old default, substeps=8.
PREVIOUS: dict[str, float] = {
    f"{DEFAULT_ID} (single, default accuracy)": 73_361,
    f"{DEFAULT_ID} (single, substeps=8)": 71_208,
    f"{DEFAULT_ID} vector, N={{n}}": 2_215_693,
    f"{DEFAULT_ID} vector, N={{n}}, substeps=8": 1_244_494,
    f"SB3 VecEnv adapter over the vector env, N={SB3_ENVS}": 335_226,
    f"SB3 DummyVecEnv of single envs, N={SB3_ENVS}": 28_844,
    f"SB3 residual VecEnv (env and DSC batched), N={SB3_ENVS}": 79_080,
    f"SB3 DummyVecEnv of ResidualWrapper envs, N={SB3_ENVS}": 2_043,
    "Closed loop: DSC + plant, 1 env": 28.2,
    "Closed loop: batched DSC + plant, N={n}": 3_064,
}


# ----------------------------------------------------------------------------------------------
# Measurements: each takes the seconds it may run and returns a rate.


def _sb3_rate(make: Callable[[], Any]) -> Callable[[float], float]:
    """Environment steps per second of an SB3 ``VecEnv`` under random actions."""
    venv = make()
    venv.seed(0)
    venv.reset()
    rng = np.random.default_rng(0)
    actions = [rng.uniform(-1, 1, (venv.num_envs, 2)).astype(np.float32) for _ in range(8)]
    return batched_rate(venv.step, actions, venv.num_envs)


def _closed_loop_rate(env_id: str, n: int) -> Callable[[float], float]:
    """Simulated seconds per wall second of the DSC and ``n`` plants (a single env when ``n == 1``)."""
    from ffarm.control import make_baseline
    from ffarm.environments.arm import FreeFloatingArmEnv
    from ffarm.environments.vector import FreeFloatingArmVectorEnv

    env = gym.make(env_id) if n == 1 else gym.make_vec(env_id, num_envs=n, vectorization_mode="vector_entry_point")
    core = env.unwrapped
    assert isinstance(core, (FreeFloatingArmEnv, FreeFloatingArmVectorEnv))  # env_id is a FreeFloatingArm id
    model = core.nominal_model
    policy = make_baseline("dsc", model, n_envs=n)
    obs, _ = env.reset(seed=0)
    for _ in range(3):
        obs = env.step(policy.predict(obs)[0])[0]

    def measure(seconds: float) -> float:
        nonlocal obs
        steps, start = 0, time.perf_counter()
        while True:
            for _ in range(16):
                obs, _, terminated, truncated, _ = env.step(policy.predict(obs)[0])
                if n == 1 and (terminated or truncated):
                    obs, _ = env.reset()
            steps += 16
            elapsed = time.perf_counter() - start
            if elapsed >= seconds:
                return steps * n * model.dt / elapsed

    return measure


def compile_times(num_envs: int = 64) -> tuple[float, float]:
    """Seconds to import ffarm and step a single and a vector env: with an empty numba cache, then a filled one."""
    code = (
        "import time; t = time.perf_counter(); import numpy as np, gymnasium as gym, ffarm; "
        f"e = gym.make({DEFAULT_ID!r}); e.reset(seed=0); e.step(np.zeros(2)); "
        f"v = gym.make_vec({DEFAULT_ID!r}, num_envs={num_envs}, vectorization_mode='vector_entry_point'); "
        f"v.reset(seed=0); v.step(np.zeros(({num_envs}, 2))); print(time.perf_counter() - t)"
    )
    with tempfile.TemporaryDirectory() as cache:
        env = {**os.environ, "NUMBA_CACHE_DIR": cache}
        cold, warm = (
            float(
                subprocess.run([sys.executable, "-c", code], env=env, check=True, capture_output=True, text=True).stdout
            )
            for _ in range(2)
        )
    return cold, warm


# The previous release's default ``ffarm score``: 216 episodes (20 seeds on the stochastic
# scenario), each alone through the Python loop, 155 s on this machine with the cache warm.
PREVIOUS_SCORE = (155.0, 216)


def score_time() -> tuple[float, int]:
    """Wall time (s) and episode count of the default ``ffarm score`` in a fresh folder, as a user runs it."""
    import json

    with tempfile.TemporaryDirectory() as out:
        start = time.perf_counter()
        command = f"import sys; from ffarm.cli import main; sys.exit(main(['score', '--out', {out!r}, '--no-plots', '--no-progress']))"
        subprocess.run([sys.executable, "-c", command], check=True, capture_output=True, text=True)
        elapsed = time.perf_counter() - start
        episodes = len(json.loads((Path(out) / "results.json").read_text())["episodes"])
    return elapsed, episodes


# ----------------------------------------------------------------------------------------------


def machine_info() -> dict[str, str]:
    """CPU model and cores, OS, and the versions that matter for speed."""
    cpu = platform.processor() or "unknown"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    usable = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    versions = []
    for package in ("ffarm", "numpy", "numba", "gymnasium", "mujoco"):
        with contextlib.suppress(importlib.metadata.PackageNotFoundError):
            versions.append(f"{package} {importlib.metadata.version(package)}")
    import numba

    load = ", ".join(f"{x:.1f}" for x in os.getloadavg()) if hasattr(os, "getloadavg") else "unknown"
    return {
        "CPU": f"{cpu}, {os.cpu_count()} logical cores ({usable} usable)",
        "Load average (1, 5, 15 min) at the start": load,
        "System": f"{platform.system()} {platform.release()}, Python {platform.python_version()}",
        "Versions": ", ".join(versions),
        "Numba threads": f"{numba.get_num_threads()} ({numba.config.THREADING_LAYER} threading layer requested)",  # type: ignore[attr-defined]  # numba.config sets its options at import
    }


def build_rows(n: int) -> list[Row]:
    """Every row of the benchmark; rows whose peer is not installed get no ``measure``."""

    def make_vec(**kwargs: Any) -> Callable[[], Any]:
        return lambda: gym.make_vec(DEFAULT_ID, num_envs=n, vectorization_mode="vector_entry_point", **kwargs)

    has_mujoco = importlib.util.find_spec("mujoco") is not None
    reacher = single_env_rate(lambda: gym.make("Reacher-v5")) if has_mujoco else None
    pusher = single_env_rate(lambda: gym.make("Pusher-v5")) if has_mujoco else None
    spatial = spatial_rows(min(n, SPATIAL_VECTOR_N)) if has_mujoco else None  # the spatial extra's plant
    n_sb3 = min(n, SB3_ENVS)
    sb3_rows = []
    if importlib.util.find_spec("stable_baselines3") is not None:
        from stable_baselines3.common.vec_env import DummyVecEnv

        from ffarm.environments.wrappers import FlatObservation
        from ffarm.learning.residual import ResidualWrapper
        from ffarm.learning.sb3 import ResidualSB3VecEnv, make_sb3_vec_env

        def residual_batch() -> ResidualSB3VecEnv:
            batch = gym.make_vec(
                DEFAULT_ID, num_envs=n_sb3, vectorization_mode="vector_entry_point", autoreset_mode="same_step"
            )
            return ResidualSB3VecEnv(batch.unwrapped)

        dummy = f"SB3 DummyVecEnv of single envs, N={n_sb3}"
        dummy_residual = f"SB3 DummyVecEnv of ResidualWrapper envs, N={n_sb3}"
        sb3_rows = [
            Row(
                f"SB3 VecEnv adapter over the vector env, N={n_sb3}",
                "env-steps/s",
                _sb3_rate(lambda: make_sb3_vec_env(DEFAULT_ID, n_sb3)),
                peers=(dummy,),
                note="flat observations",
            ),
            Row(
                dummy,
                "env-steps/s",
                _sb3_rate(lambda: DummyVecEnv([lambda: FlatObservation(gym.make(DEFAULT_ID))] * n_sb3)),
                note="flat observations",
            ),
            Row(
                f"SB3 residual VecEnv (env and DSC batched), N={n_sb3}",
                "env-steps/s",
                _sb3_rate(residual_batch),
                peers=(dummy_residual,),
                note="voltage residual on the dsc",
            ),
            Row(
                dummy_residual,
                "env-steps/s",
                _sb3_rate(lambda: DummyVecEnv([lambda: ResidualWrapper(gym.make(DEFAULT_ID))] * n_sb3)),
                note="voltage residual on the dsc",
            ),
        ]
    rows = [
        Row(
            f"{DEFAULT_ID} (single, default accuracy)",
            "steps/s",
            single_env_rate(lambda: gym.make(DEFAULT_ID)),
            peers=("Pendulum-v1 (single)", "Reacher-v5 (MuJoCo, single)"),
            note="substeps=4",
        ),
        Row(
            f"{DEFAULT_ID} (single, substeps=8)",
            "steps/s",
            single_env_rate(lambda: gym.make(DEFAULT_ID, substeps=8)),
            peers=("Pendulum-v1 (single)", "Reacher-v5 (MuJoCo, single)"),
            note="more accurate (the former default)",
        ),
        Row("Pendulum-v1 (single)", "steps/s", single_env_rate(lambda: gym.make("Pendulum-v1"))),
        Row(
            "Reacher-v5 (MuJoCo, single)",
            "steps/s",
            reacher,
            note="" if reacher else "mujoco not installed: pip install ffarm[bench]",
        ),
        *(spatial or [Row(SPATIAL_SINGLE, "steps/s", None, note="mujoco not installed: pip install ffarm[spatial]")]),
        Row(
            PUSHER,
            "steps/s",
            pusher,
            note="a 7-joint arm; dt 0.05 s, 5 MuJoCo steps"
            if pusher
            else "mujoco not installed: pip install ffarm[bench]",
        ),
        Row(
            f"{DEFAULT_ID} vector, N={n}",
            "env-steps/s",
            vector_env_rate(make_vec()),
            peers=(f"CartPoleVectorEnv, N={n}",),
            note="default substeps=4",
        ),
        Row(
            f"{DEFAULT_ID} vector, N={n}, substeps=8",
            "env-steps/s",
            vector_env_rate(make_vec(substeps=8)),
            peers=(f"CartPoleVectorEnv, N={n}",),
            note="more accurate (the former default)",
        ),
        Row(
            f"CartPoleVectorEnv, N={n}",
            "env-steps/s",
            vector_env_rate(lambda: gym.make_vec("CartPole-v1", num_envs=n, vectorization_mode="vector_entry_point")),
        ),
        *sb3_rows,
        Row(
            "Closed loop: DSC + plant, 1 env",
            "sim s / wall s",
            _closed_loop_rate(DEFAULT_ID, 1),
            note="policy.predict then env.step, gym.make's wrappers",
        ),
        Row(
            f"Closed loop: batched DSC + plant, N={n}",
            "sim s / wall s",
            _closed_loop_rate(DEFAULT_ID, n),
            note="the batched DSC on the vector env",
        ),
    ]
    previous = {name.format(n=PREVIOUS_N): rate for name, rate in PREVIOUS.items()}
    for row in rows:
        row.previous = previous.get(row.name)
    return rows


def _format(rate: float) -> str:
    return f"{rate:,.0f}" if rate >= 100 else f"{rate:,.1f}"


def report(
    rows: list[Row],
    info: dict[str, str],
    compile_s: tuple[float, float] | None,
    settings: str,
    score_s: tuple[float, int] | None = None,
) -> str:
    """The Markdown report: machine, the table of rates, the ratios to peers, compile time."""
    by_name = {row.name: row for row in rows}
    rates = ["| Measurement | Rate | Unit | Previous release | Note |", "|---|---:|---|---:|---|"]
    rates += [
        f"| {row.name} | {_format(row.rate) if row.measure else '-'} | {row.unit} | "
        f"{'' if row.previous is None else _format(row.previous)} | {row.note} |"
        for row in rows
    ]
    ratios = ["| ffarm | Peer (same run) | Ratio |", "|---|---|---:|"]
    for row in rows:
        for name in row.peers:
            peer = by_name[name]
            ratio = f"{row.rate / peer.rate:.2f}x" if row.measure and peer.measure and peer.rate else "not measured"
            ratios.append(f"| {row.name} | {name} | {ratio} |")
    against = ["| ffarm | Previous release | This run | Ratio |", "|---|---:|---:|---:|"]
    against += [
        f"| {row.name} | {_format(row.previous)} | {_format(row.rate) if row.measure else '-'} | "
        f"{f'{row.rate / row.previous:.2f}x' if row.measure else 'not measured'} |"
        for row in rows
        if row.previous is not None
    ]
    machine = [f"- {key}: {value}" for key, value in info.items()]
    lines = ["Measured on:", *machine, f"- Settings: {settings}", "", *rates, "", *ratios]
    if len(against) > 2:
        lines += [
            "",
            "Against the previous release's figures (measured by this command before the compiled DSC "
            "and the 4-substep default, on the same machine; another run, so only large ratios count):",
            "",
            *against,
        ]
    if compile_s:
        lines += [
            "",
            f"Kernel compile time (import, then the first step of a single and a vector env): "
            f"{compile_s[0]:.1f} s with an empty numba cache (first use on a machine), {compile_s[1]:.1f} s cached.",
        ]
    if score_s:
        (wall, episodes), (old_wall, old_episodes) = score_s, PREVIOUS_SCORE
        lines += [
            "",
            f"Leaderboard (`ffarm score`, the default suite, {os.cpu_count()} worker processes, no plots): "
            f"{episodes} episodes in {wall:.1f} s, {episodes / wall:.1f} episodes/s; previous release "
            f"{old_episodes} episodes in {old_wall:.0f} s, {old_episodes / old_wall:.1f} episodes/s "
            f"({episodes / wall / (old_episodes / old_wall):.0f}x the episode rate).",
        ]
    return "\n".join(lines) + "\n"


def run_bench(
    num_envs: int = 4096,
    seconds: float = 1.0,
    repeats: int = 3,
    measure_compile: bool = True,
    measure_score: bool = True,
) -> str:
    """Measure every row (best of ``repeats`` rounds of ``seconds`` each) and return the Markdown report."""
    import ffarm  # noqa: F401  (registers the environments)

    info = machine_info()
    compile_s = compile_times() if measure_compile else None
    rows = build_rows(num_envs)
    for _ in range(repeats):
        for row in rows:
            if row.measure:
                row.rate = max(row.rate, row.measure(seconds))
    settings = f"best of {repeats} rounds of {seconds:g} s per row, N = {num_envs}"
    return report(rows, info, compile_s, settings, score_time() if measure_score else None)
