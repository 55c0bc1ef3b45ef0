"""Learning curves against wall time of a training sweep's seeds (``ffarm train --seeds ...``).

::

    python scripts/learning_curves.py runs/ppo-scratch baselines/ppo-scratch/learning_curves.png

Left: the periodic evaluations' mean ``p_pos`` (m s; validation episodes, ``evaluations.json``)
against the wall time since the run started (``elapsed``), the base controller alone on the same
episodes dashed. Right: the training episodes' return (the Monitor log ``work/monitor``, with the
training-only reward terms, a moving mean over 1 000 episodes) against the Monitor's wall time.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from ffarm.files import atomic_write


def monitor_curve(run: Path, window: int = 1000) -> tuple[np.ndarray, np.ndarray]:
    """(wall time s, moving mean return) of the run's training episodes."""
    files = sorted((run / "work" / "monitor").glob("*.monitor.csv"))
    if not files:
        return np.array([]), np.array([])
    data = np.loadtxt(files[0], delimiter=",", skiprows=2, ndmin=2)
    returns, times = data[:, 0], data[:, 2]
    k = min(window, len(returns))
    mean = np.convolve(returns, np.ones(k) / k, mode="valid")
    return times[k - 1 :], mean


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("sweep", type=Path, help="the sweep's --out folder (holding seed-S/ folders)")
    parser.add_argument("png", type=Path)
    args = parser.parse_args()
    runs = sorted(args.sweep.glob("seed-*"), key=lambda p: int(p.name.split("-")[1]))
    fig, (left, right) = plt.subplots(1, 2, figsize=(11, 4))
    reference = None
    for run in runs:
        data = json.loads((run / "evaluations.json").read_text())
        history = sorted(data["evaluations"], key=lambda h: h["timesteps"])
        reference = data.get("reference") or reference
        elapsed = [h.get("elapsed", np.nan) / 60 for h in history]
        left.plot(elapsed, [np.mean(h["p_pos"]) for h in history], "o-", ms=3, label=run.name)
        t, mean = monitor_curve(run)
        right.plot(t / 60, mean, label=run.name)
    if reference:
        left.axhline(np.mean(reference["p_pos"]), color="k", ls="--", lw=1, label=f"{reference['policy']} alone")
    episodes = len(reference["p_pos"]) if reference else 0
    left.set(
        xlabel="wall time (min)",
        ylabel="mean p_pos (m s)",
        yscale="log",
        title=f"evaluations ({episodes} validation episodes, 30 s)",
    )
    right.set(
        xlabel="wall time (min)",
        ylabel="training return (with its training-only terms)",
        title="training episodes (moving mean of 1000)",
    )
    for ax in (left, right):
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    fig.tight_layout()
    atomic_write(args.png, lambda tmp: fig.savefig(tmp, dpi=110))


if __name__ == "__main__":
    main()
