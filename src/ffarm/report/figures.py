"""The report's plots: per scenario, the Pareto plot and the error against time, as SVG (matplotlib).

Why matplotlib SVG images rather than an interactive JavaScript library: ffarm already plots
with matplotlib (``ffarm score``'s PNGs, the paper's figures), an SVG is one small file that any
browser shows offline with nothing to ship, and it stays sharp when zoomed. The page's
interactive parts (sorting, replays) are a few lines of the report's own script.
"""

from __future__ import annotations

import functools
import io
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

from ffarm.files import atomic_write
from ffarm.jobs import Done, Job, Runner
from ffarm.report.data import Results, Style, styles
from ffarm.scoring.plots import error_band, write_plot


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    plt.rcParams["svg.hashsalt"] = (
        "ffarm"  # the same SVG for the same data: rebuilding a report changes no file needlessly
    )
    return plt


def _save(fig, path: Path) -> Path:
    buffer = io.StringIO()
    fig.savefig(buffer, format="svg", bbox_inches="tight", metadata={"Date": None})
    _pyplot().close(fig)
    atomic_write(path, buffer.getvalue())
    return path


def _legend(ax, n: int) -> None:
    if not ax.get_legend_handles_labels()[0]:
        return  # nothing drawn (no episode series stored)
    ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8, frameon=False, ncol=1 if n <= 22 else 2)


def pareto_svg(data: Results, scenario: str, styles: dict[str, Style], path: Path) -> Path:
    """Mean ``p_pos`` against mean energy of every policy on ``scenario``, hollow for a policy with
    failed episodes, and the track's energy budget (its ``energy_budget`` times the track
    reference's energy here) as a dashed vertical line."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(7.5, 4.6))
    energies = []
    for policy in data.policy_names:
        agg = data.aggregate(policy, scenario)
        if agg is None:
            continue
        energy, p_pos = agg.mean("energy"), agg.mean("p_pos")
        if energy is None or p_pos is None:  # no episode with a value: no point
            continue
        style = styles[policy]
        face = "none" if agg.n_failed else style.colour
        ax.scatter(
            [energy],
            [p_pos],
            s=55,
            marker=style.marker,
            facecolors=face,
            edgecolors=style.colour,
            linewidths=1.4,
            zorder=3,
            label=policy + (" (failures)" if agg.n_failed else ""),
        )
        energies.append(energy)
    track = data.track_of(scenario)
    if track is not None:
        info = data.tracks[track]
        reference = data.aggregate(str(info.get("reference")), scenario)
        budget = info.get("energy_budget")
        if (
            reference is not None
            and isinstance(budget, (int, float))
            and (mean := reference.mean("energy")) is not None
        ):
            line = budget * mean
            ax.axvline(
                line, color="k", ls="--", lw=1, zorder=1, label=f"budget: {budget:g} x {info['reference']}'s energy"
            )
            energies.append(line)
    positive = [e for e in energies if e > 0]
    if positive:  # symmetric-log: the zero policy's 0 V^2 s shows beside the others
        ax.set_xscale("symlog", linthresh=10.0 ** (np.floor(np.log10(min(positive))) - 1), linscale=0.5)
        ax.set_xlim(0.0, 3.0 * max(positive))
    ax.set_yscale("log")
    ax.set_xlabel("mean energy ∫‖u‖² dt (V² s)")
    ax.set_ylabel("mean p_pos (m s)")
    ax.set_title(f"{scenario}: tracking against energy")
    ax.grid(True, which="major", alpha=0.3)
    _legend(ax, len(energies))
    return _save(fig, path)


def error_svg(data: Results, scenario: str, styles: dict[str, Style], path: Path) -> Path:
    """The position error against time of every policy on ``scenario``: the median over seeds, the min-max band
    (:func:`ffarm.scoring.plots.error_band`, as ``ffarm score``'s ``error_vs_time.png``)."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(7.5, 4.6))
    for policy in data.policy_names:
        band = error_band(data.series_path(policy, scenario, e.seed) for e in data.episodes(policy, scenario))
        if band is None:  # no stepped episode (a policy that cannot run there): no curve
            continue
        style = styles[policy]
        ax.semilogy(
            band.time,
            band.median,
            color=style.colour,
            marker=style.marker,
            markevery=max(1, len(band.time) // 8),
            ms=5,
            lw=1.2,
            label=policy,
        )
        if band.runs > 1:
            ax.fill_between(band.time, band.low, band.high, color=style.colour, alpha=0.15, lw=0)
    ax.set_xlabel("t (s)")
    ax.set_ylabel("‖x − x_d‖ (m)")
    ax.set_title(f"{scenario}: position error (median over seeds, min-max band)")
    ax.grid(True, which="major", alpha=0.3)
    _legend(ax, len(data.policy_names))
    return _save(fig, path)


def scenario_plots(
    data: Results, paths: Mapping[str, tuple[Path, Path]], workers: int = 1, pngs: Sequence[str] = ()
) -> None:
    """Per scenario, its Pareto plot and its error against time at ``paths[scenario]``, and the PNG plots
    ``pngs`` of ``ffarm score`` (names of :data:`ffarm.scoring.plots.PLOTS`, into the results folder), serially or
    in ``workers`` processes of the job runner (:mod:`ffarm.jobs`: a Ctrl-C or a killed parent
    leaves none behind); each reads the results folder once, and the files are the same either way."""
    if workers <= 1 or len(paths) + len(pngs) <= 1:
        for scenario, (pareto, error) in paths.items():
            _draw_scenario(data, scenario, pareto, error)
        for name in pngs:
            write_plot(name, data.results, data.folder)
        return
    jobs = [Job(s, _plot_scenario, (str(data.folder), s, *p)) for s, p in paths.items()]
    jobs += [Job(name, _plot_png, (str(data.folder), name)) for name in pngs]

    def raise_error(done: Done[str]) -> None:
        if done.error is not None:
            raise done.error

    # the PNGs first: each is a grid of every scenario, the longest jobs
    with Runner("processes", min(workers, len(jobs))) as runner:
        runner.run(jobs[len(paths) :] + jobs[: len(paths)], raise_error)


@functools.lru_cache(maxsize=1)
def _results(folder: str) -> Results:
    return Results.load(folder)


def _draw_scenario(data: Results, scenario: str, pareto: Path, error: Path) -> None:
    """One scenario's two plots."""
    palette = styles(data.policy_names)
    pareto_svg(data, scenario, palette, pareto)
    error_svg(data, scenario, palette, error)


def _plot_scenario(folder: str, scenario: str, pareto: Path, error: Path) -> None:
    """A job: :func:`_draw_scenario` on the results folder, read once per process."""
    _draw_scenario(_results(folder), scenario, pareto, error)


def _plot_png(folder: str, name: str) -> None:
    """A job: one PNG plot of ``ffarm score`` (:func:`ffarm.scoring.plots.write_plot`) into the results folder."""
    data = _results(folder)
    write_plot(name, data.results, data.folder)
