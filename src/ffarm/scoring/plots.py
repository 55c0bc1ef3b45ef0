"""The plots of a scoring run: ``error_vs_time.png``, ``trajectories.png`` and ``pareto.png`` (matplotlib, Agg).

``pareto.png`` shows what a policy pays for its tracking: per scenario, median energy
``int ||u||^2 dt`` (V^2 s) over the seeds against mean ``p_pos`` (m s), one colour and marker per policy
(:func:`styles`, the HTML report's too; hollow for a policy with failed episodes), the Pareto front (the policies no
other beats on both, :func:`ffarm.evaluation.statistics.pareto_front`) joined by a line, and on
a ranked scenario the track's energy budget (its reference's median energy times the budget,
:mod:`ffarm.scoring.tracks`) as a dashed vertical line: a policy right of it is over budget. Energy is on a
symmetric-log axis, linear from 0 to a decade below the smallest positive energy (so the
zero policy's 0 V^2 s shows beside the others), ``p_pos`` on a log axis.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ffarm.evaluation.statistics import pareto_front
from ffarm.files import atomic_write
from ffarm.scoring.result import ScoreResult
from ffarm.scoring.store import episode_key

# 20 colours: matplotlib's tab10 then tab20's light shade of each; with a marker of MARKERS each policy gets its own pair.
COLOURS = (
    "#1f77b4",
    "#ff7f0e",
    "#2ca02c",
    "#d62728",
    "#9467bd",
    "#8c564b",
    "#e377c2",
    "#7f7f7f",
    "#bcbd22",
    "#17becf",
    "#aec7e8",
    "#ffbb78",
    "#98df8a",
    "#ff9896",
    "#c5b0d5",
    "#c49c94",
    "#f7b6d2",
    "#c7c7c7",
    "#dbdb8d",
    "#9edae5",
)
# 7 is prime to 20: policies i and i + 10 (dark, light shade) differ in marker
MARKERS = ("o", "s", "^", "D", "v", "P", "X")


@dataclass(frozen=True)
class Style:
    colour: str  # "#rrggbb"
    marker: str  # a matplotlib marker


def styles(policies: Sequence[str]) -> dict[str, Style]:
    """Each policy's colour and marker, by its place in ``policies``: distinct pairs for up to 140 policies,
    distinct colours for up to 20; the PNG plots and every page of the HTML report use this one mapping."""
    return {p: Style(COLOURS[i % len(COLOURS)], MARKERS[i % len(MARKERS)]) for i, p in enumerate(policies)}


def _grid(plt, n: int):
    cols = min(3, n)
    rows = math.ceil(n / cols)
    fig, axes = plt.subplots(rows, cols, figsize=(5.2 * cols, 4.2 * rows), squeeze=False)
    for ax in list(axes.flat)[n:]:
        ax.set_visible(False)
    return fig, axes


def _save(fig, plt, path: Path, handles, labels) -> Path:
    fig.legend(handles, labels, loc="lower center", ncol=min(len(labels), 6), frameon=False)
    fig.tight_layout(rect=(0, 0.06, 1, 1))
    atomic_write(path, lambda tmp: fig.savefig(tmp, format="png", dpi=110))
    plt.close(fig)
    return path


PLOTS = ("error_vs_time.png", "trajectories.png", "pareto.png")


def series_file(out: Path, policy: str, scenario: str, seed: int) -> Path:
    """Where a scoring run in ``out`` keeps an episode's series (:attr:`ffarm.scoring.store.EpisodeTask.series_path`)."""
    return Path(out) / "episodes" / f"{episode_key(policy, scenario, seed)}.npz"


@dataclass(frozen=True)
class ErrorBand:
    """The position error ``||x - x_d||`` (m) of a cell's episodes against time (s): per sample the median,
    min and max over the ``runs`` episodes, on the longest one's time axis (a run that ended early counts until it ends)."""

    time: np.ndarray
    median: np.ndarray
    low: np.ndarray
    high: np.ndarray
    runs: int


def error_band(paths: Iterable[Path]) -> ErrorBand | None:
    """The :class:`ErrorBand` of the stored series at ``paths``, reading only their ``position_error``
    (and the longest one's ``time``); a series that is missing, unreadable or of one sample (an
    episode that never stepped: a policy that cannot act there) is left out; ``None`` when none is left.
    The PNG plots and the HTML report's error plots both draw it."""
    runs: list[tuple[Path, np.ndarray]] = []
    for path in paths:
        try:
            with np.load(path) as data:
                error = data["position_error"]
        except (OSError, ValueError, KeyError):
            continue
        if len(error) > 1:
            runs.append((path, error))
    if not runs:
        return None
    with np.load(max(runs, key=lambda run: len(run[1]))[0]) as data:  # the first of the longest
        time = data["time"]
    errors = np.full((len(runs), len(time)), np.nan)
    for i, (_, error) in enumerate(runs):
        errors[i, : len(error)] = error
    return ErrorBand(
        time, np.nanmedian(errors, axis=0), np.nanmin(errors, axis=0), np.nanmax(errors, axis=0), len(runs)
    )


def write_plot(name: str, result: ScoreResult, out: Path) -> Path:
    """One of :data:`PLOTS` of the run in ``out`` (its ``episodes`` folder holds the series): ``error_vs_time.png``
    (median over seeds, min-max band), ``trajectories.png`` (each cell's first episode) or ``pareto.png``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    if name not in PLOTS:
        raise ValueError(f"name must be one of {PLOTS}, got {name!r}")
    palette = styles(result.policy_names)
    if name == "pareto.png":
        return write_pareto(result, out / name, palette)
    fig, axes = _grid(plt, len(result.scenario_names))
    for ax, scenario in zip(axes.flat, result.scenario_names):
        for policy in result.policy_names:
            episodes = result.episodes_of(policy, scenario)
            paths = [series_file(out, policy, scenario, e.seed) for e in episodes]
            if name == "error_vs_time.png":
                if (band := error_band(paths)) is not None:
                    _draw_errors(ax, band, policy, palette[policy].colour)
            elif paths:
                _draw_path(ax, paths[0], policy, palette[policy].colour)
        ax.set_title(scenario)
    return _save(fig, plt, out / name, *axes.flat[0].get_legend_handles_labels())


def write_plots(result: ScoreResult, out: Path) -> list[Path]:
    """Every plot of :data:`PLOTS` (:func:`write_plot`)."""
    return [write_plot(name, result, out) for name in PLOTS]


def _draw_errors(ax, band: ErrorBand, policy: str, color) -> None:
    ax.semilogy(band.time, band.median, color=color, label=policy, lw=1.2)
    if band.runs > 1:
        ax.fill_between(band.time, band.low, band.high, color=color, alpha=0.2, lw=0)
    ax.set_xlabel("t (s)")
    ax.set_ylabel("‖x − x_d‖ (m)")


def _draw_path(ax, path: Path, policy: str, color) -> None:
    with np.load(path) as data:
        ee, target = data["ee_pos"], data["target_pos"]
    # A spatial path (3 columns) is drawn on the two inertial axes along which its target moves most.
    shown = [0, 1] if ee.shape[1] == 2 else sorted(int(k) for k in np.argsort(np.ptp(target, axis=0))[-2:])
    if not ax.lines:
        ax.plot(*target[:, shown].T, "k--", lw=1, label="desired", zorder=5)
    ax.plot(*ee[:, shown].T, color=color, lw=1, label=policy)
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel(f"{'xyz'[shown[0]]} (m)")
    ax.set_ylabel(f"{'xyz'[shown[1]]} (m)")


def median_energy(result: ScoreResult, policy: str, scenario: str) -> float:
    """A policy's median energy (V^2 s) over its episodes of ``scenario``."""
    return float(np.median([r.number("energy") for r in result.episodes_of(policy, scenario)]))


def pareto_points(result: ScoreResult, scenario: str) -> tuple[list[str], np.ndarray, np.ndarray]:
    """``(policies, points, failed)`` of one scenario: the policies with episodes there, their
    ``(median energy (V^2 s), mean p_pos (m s))`` and whether any of their episodes failed."""
    cells = [a for a in result.aggregates if a.scenario == scenario]
    points = np.array([[median_energy(result, a.policy, scenario), a.mean("p_pos")] for a in cells], dtype=float)
    return [a.policy for a in cells], points.reshape(-1, 2), np.array([a.n_failed > 0 for a in cells], dtype=bool)


def budget_line(result: ScoreResult, scenario: str) -> float | None:
    """The energy budget (V^2 s) on a ranked scenario: its track's budget times the reference's median energy."""
    for board in result.leaderboard.boards:
        if scenario in board.track.scenarios:
            return board.track.energy_budget * median_energy(result, board.track.reference, scenario)
    return None


def write_pareto(result: ScoreResult, path: Path, palette: dict[str, Style] | None = None) -> Path:
    """``pareto.png`` (module docstring)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.lines import Line2D

    palette = palette or styles(result.policy_names)
    fig, axes = _grid(plt, len(result.scenario_names))
    for ax, scenario in zip(axes.flat, result.scenario_names):
        names, points, failed = pareto_points(result, scenario)
        if not names:
            continue
        front = pareto_front(points)
        line = points[front][np.argsort(points[front][:, 0])]
        ax.plot(line[:, 0], line[:, 1], "k-", lw=0.8, alpha=0.6, zorder=1)
        if (budget := budget_line(result, scenario)) is not None:
            ax.axvline(budget, color="tab:red", ls="--", lw=1.0, zorder=2)
        for name, (energy, p), fail in zip(names, points, failed):
            mark = palette[name]  # hollow where the policy failed episodes
            style = (
                {"facecolors": "none", "edgecolors": mark.colour, "marker": mark.marker, "linewidths": 1.2}
                if fail
                else {"color": mark.colour, "marker": mark.marker}
            )
            ax.scatter([energy], [p], s=45, zorder=3, **style)
        positive = np.append(points[:, 0], budget or 0.0)
        positive = positive[positive > 0]
        if positive.size:
            low, high = int(np.floor(np.log10(positive.min()))), int(np.floor(np.log10(positive.max())))
            ax.set_xscale("symlog", linthresh=10.0 ** (low - 1), linscale=0.5)
            ax.set_xticks([0.0, *(10.0**k for k in range(low, high + 1))])  # none at the threshold, beside 0
        ax.set_yscale("log")
        ax.set_xlabel("median energy ∫‖u‖² dt (V² s)")
        ax.set_ylabel("mean p_pos (m s)")
        ax.set_title(scenario)
    handles = [
        Line2D([], [], color=palette[p].colour, marker=palette[p].marker, ls="", label=p) for p in result.policy_names
    ]
    handles += [
        Line2D([], [], color="k", marker="o", mfc="none", ls="", label="hollow: with failed episodes"),
        Line2D([], [], color="k", lw=0.8, label="Pareto front"),
        Line2D([], [], color="tab:red", ls="--", lw=1.0, label="energy budget"),
    ]
    return _save(fig, plt, path, handles, [h.get_label() for h in handles])
