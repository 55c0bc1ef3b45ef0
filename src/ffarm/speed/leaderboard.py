"""``ffarm bench --leaderboard``: the whole leaderboard as a user runs it, timed, with its memory.

One ``ffarm score`` (the default suite, every shipped policy, its plots and the HTML report with
its replays: what ``make score`` runs) in a fresh folder, as a child process. Measured:

* wall time, and CPU time (user + system, of the process and every worker it waited for), from
  the start of the process to its end, and the part of it that the PNG plots and the HTML report took
  (from the line saying the scores are written to the line saying the report is: ``ffarm score``
  draws both at once, in the report's processes);
* episodes per second per policy: its episodes over the wall time its batches took in the
  workers (each record's ``wall_time``, a batch's time shared among its episodes);
* peak resident memory, two ways, sampled every :data:`SAMPLE_PERIOD` s from ``/proc`` (Linux;
  elsewhere not measured): the largest sum of ``VmRSS`` over the process and its descendants
  (workers), which counts a page shared by several processes (the libraries they all load: torch,
  numpy, numba's code) once per process, and the largest sum of ``Pss`` (``smaps_rollup``: a
  shared page divided among the processes sharing it), what the run takes from the machine;
* a floor under the wall time: the spatial robot's compiled kernel alone, timed in the bench's own process
  after the run (:func:`spatial_period_cost`, on a batch of :data:`FLOOR_ROWS` rows as a score run's seeds
  of one scenario are), times the spatial periods the run stepped, over the CPUs. No Python, policy or plot
  is in it: however the machinery around the kernel is made faster, the board cannot finish sooner than
  that without a faster kernel or fewer spatial episodes.
"""

from __future__ import annotations

import json
import os
import resource
import subprocess
import sys
import tempfile
import threading
import time
from collections import defaultdict
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

from ffarm.files import Json

SAMPLE_PERIOD = 0.2  # s between two readings of the process tree's memory
FLOOR_ROWS = 50  # rows of the batch the spatial kernel's floor is timed on: one scenario's 50 test seeds
FLOOR_ROUNDS, FLOOR_SECONDS = 3, 0.5  # rounds of about this much CPU time each; the floor takes the fastest
PROC = Path("/proc")


def _children(pid: int) -> list[int]:
    try:
        return [int(c) for t in (PROC / str(pid) / "task").iterdir() for c in (t / "children").read_text().split()]
    except OSError:
        return []


def _field(pid: int, file: str, name: str) -> int:
    """The ``name:`` line of ``/proc/PID/file`` in bytes (it is in kB there); 0 once the process is gone."""
    try:
        for line in (PROC / str(pid) / file).read_text().splitlines():
            if line.startswith(name + ":"):
                return int(line.split()[1]) * 1024
    except OSError:
        pass
    return 0


def tree_memory(pid: int) -> tuple[int, int]:
    """``(resident, proportional)`` bytes of ``pid`` and all its descendants now: the sums of their
    ``VmRSS`` and of their ``Pss`` (module docstring)."""
    rss, pss, todo = 0, 0, [pid]
    while todo:
        current = todo.pop()
        rss += _field(current, "status", "VmRSS")
        pss += _field(current, "smaps_rollup", "Pss")
        todo += _children(current)
    return rss, pss


@dataclass
class LeaderboardRun:
    """What :func:`measure` measured."""

    wall: float  # s, the whole ffarm score run
    cpu: float  # s, user + system of the run and its workers
    episodes: int
    peak_rss: int | None  # bytes, None where /proc is missing
    peak_pss: int | None  # bytes, None where /proc is missing
    per_policy: dict[str, tuple[int, float]] = field(default_factory=dict)  # name -> (episodes, s in batches)
    report: float | None = None  # s of the wall time spent on the PNG plots and the HTML report
    spatial_periods: dict[int, int] = field(default_factory=dict)  # joints -> spatial row-periods the run stepped
    period_cost: dict[int, float] = field(default_factory=dict)  # joints -> CPU s of the kernel per row-period

    @property
    def floor_cpu(self) -> float | None:
        """CPU s the spatial kernel alone needs for the run's spatial periods (None: no spatial episode)."""
        if not self.period_cost:
            return None
        return sum(periods * self.period_cost[n] for n, periods in self.spatial_periods.items())

    @property
    def floor(self) -> float | None:
        """s of wall time that :attr:`floor_cpu` takes at the least, on this machine's CPUs."""
        return None if self.floor_cpu is None else self.floor_cpu / (os.cpu_count() or 1)

    def lines(self) -> list[str]:
        memory = (
            "not measured"
            if self.peak_rss is None or self.peak_pss is None
            else f"{self.peak_rss / 2**30:.2f} GB summed over the processes, {self.peak_pss / 2**30:.2f} GB "
            "proportional (a page that processes share counted once)"
        )
        report = "" if self.report is None else f" (of which the PNG plots and the HTML report {self.report:.1f} s)"
        rows = ["| Policy | Episodes | Batch time (s) | Episodes/s |", "|---|---:|---:|---:|"]
        rows += [
            f"| {name} | {n} | {seconds:.1f} | {n / seconds if seconds else float('inf'):,.1f} |"
            for name, (n, seconds) in sorted(self.per_policy.items(), key=lambda item: -item[1][1])
        ]
        floor, cpu, wall = [], self.floor_cpu, self.floor
        if cpu is not None and wall is not None:
            costs = ", ".join(
                f"{self.spatial_periods[n]:,} row-periods of {n} joints at {self.period_cost[n] * 1e6:.1f} us"
                for n in sorted(self.spatial_periods)
            )
            floor = [
                "",
                f"Floor: the spatial kernel alone, timed after the run on a batch of {FLOOR_ROWS} rows ({costs}), "
                f"needs {cpu:.1f} s of CPU, so at least {wall:.1f} s of wall "
                f"time on {os.cpu_count()} CPUs, before any Python, policy or plot.",
            ]
        return [
            f"Leaderboard (`ffarm score` on the default suite, plots and HTML report, {os.cpu_count()} CPUs): "
            f"{self.episodes} episodes in {self.wall:.1f} s wall{report}, {self.cpu:.1f} s CPU (user + system), "
            f"{self.episodes / self.wall:.1f} episodes/s; peak resident memory {memory}.",
            "",
            *rows,
            *floor,
        ]


def measure(args: tuple[str, ...] = ()) -> LeaderboardRun:
    """Run ``ffarm score --out TMP --no-progress *args`` in a child process and measure it (module docstring)."""
    with tempfile.TemporaryDirectory() as folder:
        out = Path(folder) / "score"
        argv = ["score", "--out", str(out), "--no-progress", *args]
        command = [sys.executable, "-c", f"import sys; from ffarm.cli import main; sys.exit(main({argv!r}))"]
        before = resource.getrusage(resource.RUSAGE_CHILDREN)
        start = time.perf_counter()
        child = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        peak, stop = [0, 0], threading.Event()

        def sample() -> None:
            while not stop.wait(SAMPLE_PERIOD):
                peak[:] = map(max, peak, tree_memory(child.pid))

        sampler = threading.Thread(target=sample, daemon=True)
        sampler.start()
        written: dict[str, float] = {}  # when the child said it wrote the scores, then the report
        assert child.stdout is not None
        output = []
        for line in child.stdout:
            output.append(line)
            for what, marker in (("scores", "results.json"), ("report", "index.html")):
                if line.startswith("wrote ") and marker in line:
                    written.setdefault(what, time.perf_counter())
        code = child.wait()
        wall = time.perf_counter() - start
        stop.set()
        sampler.join()
        if code:
            raise RuntimeError(f"ffarm score failed ({code}):\n{''.join(output[-20:])}")
        after = resource.getrusage(resource.RUSAGE_CHILDREN)
        cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
        episodes = len(json.loads((out / "results.json").read_text())["episodes"])
        records = _records(out / "episodes")
        times, periods = policy_times(records), spatial_periods(records)
    return LeaderboardRun(
        wall,
        cpu,
        episodes,
        peak[0] if PROC.is_dir() else None,
        peak[1] if PROC.is_dir() else None,
        times,
        written["report"] - written["scores"] if {"report", "scores"} <= set(written) else None,
        periods,
        {n: spatial_period_cost(n) for n in periods},
    )


def _records(episodes: Path) -> list[Json]:
    """The episode records in a score run's ``episodes`` folder."""
    return [json.loads(path.read_text()) for path in episodes.glob("*.json")]


def policy_times(records: Sequence[Json]) -> dict[str, tuple[int, float]]:
    """Per policy, its episodes among a score run's ``records`` and the seconds their batches took (the
    records' ``wall_time``)."""
    totals: dict[str, list[float]] = defaultdict(lambda: [0, 0.0])
    for record in records:
        totals[record["policy"]][0] += 1
        totals[record["policy"]][1] += record["wall_time"]
    return {name: (int(n), seconds) for name, (n, seconds) in totals.items()}


def spatial_periods(records: Sequence[Json]) -> dict[int, int]:
    """Per number of joints, the control periods that a score run's spatial episodes stepped (each record's
    ``steps``; a policy that cannot run there steps none)."""
    from ffarm.environments.registration import is_spatial_kwargs  # here, as the kernel below: gymnasium's import

    totals: dict[int, int] = defaultdict(int)
    for record in records:
        if is_spatial_kwargs(env := record["config"]["env"]):
            totals[int(env["n_joints"])] += int(record["steps"])
    return {n: periods for n, periods in totals.items() if periods}


def spatial_period_cost(n_joints: int) -> float:
    """CPU seconds per row and control period of the spatial kernel (one ``SpatialBatch.step``: 4 RK4 substeps,
    the projection and the observation, in one compiled call) on :data:`FLOOR_ROWS` rows of ``n_joints`` joints
    at the default settings: the fastest of :data:`FLOOR_ROUNDS` rounds."""
    import numpy as np

    from ffarm.environments.spatial_vector import FreeFloatingArm3DVectorEnv

    venv = FreeFloatingArm3DVectorEnv(FLOOR_ROWS, autoreset_mode="disabled", n_joints=n_joints)
    zeros, best = np.zeros((FLOOR_ROWS, n_joints)), float("inf")
    venv.batch.step(zeros)  # compiled before the clock starts
    for round_ in range(FLOOR_ROUNDS):
        venv.reset(seed=list(range(round_ * FLOOR_ROWS, (round_ + 1) * FLOOR_ROWS)))
        periods, start = 0, time.process_time()
        while (spent := time.process_time() - start) < FLOOR_SECONDS:
            venv.batch.step(zeros)
            periods += 1
        best = min(best, spent / (periods * FLOOR_ROWS))
    venv.close()
    return best
