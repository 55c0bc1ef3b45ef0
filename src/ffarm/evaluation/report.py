"""The outputs of a scoring run: ``results.json``, ``results.csv``, ``leaderboard.md``, the tables and the plots."""

from __future__ import annotations

import csv
import io
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ffarm.evaluation import metrics
from ffarm.evaluation.ranking import RANKING_METRIC, RANKING_RULE
from ffarm.evaluation.seeds import seed_text
from ffarm.evaluation.store import EpisodeTask
from ffarm.files import atomic_write, json_bytes


@dataclass
class ScoreResult:
    """What a scoring run produced (the content of ``results.json``)."""

    version: str
    command: str
    policies: list[dict[str, Any]]
    scenarios: dict[str, dict[str, Any]]
    seeds: dict[str, list[int]]
    episodes: list[dict[str, Any]]
    aggregates: list[dict[str, Any]]
    leaderboard: list[dict[str, Any]]

    @property
    def policy_names(self) -> list[str]:
        return [p["name"] for p in self.policies]

    @property
    def scenario_names(self) -> list[str]:
        return list(self.scenarios)

    def to_json(self) -> dict[str, Any]:
        keep = ("policy", "scenario", "seed", "metrics", "steps", "duration", "termination_reason")
        return {
            "ffarm_version": self.version, "command": self.command, "policies": self.policies,
            "scenarios": self.scenarios, "seeds": self.seeds, "metric_keys": list(metrics.METRIC_KEYS),
            "ranking": RANKING_RULE,
            "episodes": [{k: r[k] for k in keep} for r in self.episodes],
            "aggregates": self.aggregates, "leaderboard": self.leaderboard,
        }  # fmt: skip


# ----------------------------------------------------------------------------------------------
# Tables
def _fmt(value: float | None, digits: int = 3) -> str:
    """``digits`` significant digits (``1.00``, ``0.0123``); whole numbers up to a million; scientific notation beyond."""
    if value is None:
        return "-"
    magnitude = abs(value)
    if magnitude == 0:
        return "0"
    if 1e-3 <= magnitude < 10**digits:
        return f"{value:#.{digits}g}".rstrip(".")
    if 10**digits <= magnitude < 1e6:
        return f"{value:.0f}"
    return f"{value:.{digits - 1}e}"


def _cell(stat: dict[str, Any]) -> str:
    if stat["ci95"] is None:
        return _fmt(stat["mean"])
    return f"{_fmt(stat['mean'])} ± {_fmt(stat['ci95'], 2)}"


def _failures(agg: dict[str, Any]) -> str:
    failed = round(agg["failure_rate"] * agg["n_episodes"])
    return f" ({failed}/{agg['n_episodes']} failed)" if failed else ""


def leaderboard_rows(result: ScoreResult) -> tuple[list[str], list[list[str]]]:
    """Header and rows of the overall table: rank, policy, mean p_pos ± CI per scenario, failures, mean rank."""
    cells = {(a["policy"], a["scenario"]): a for a in result.aggregates}
    header = ["Rank", "Policy", *result.scenario_names, "Failure rate", "Mean rank"]
    rows = []
    for row in result.leaderboard:
        rows.append([
            str(row["rank"]), row["policy"],
            *(_cell(cells[row["policy"], s]["metrics"][RANKING_METRIC]) + _failures(cells[row["policy"], s])
              if (row["policy"], s) in cells else "-" for s in result.scenario_names),
            f"{100 * row['failure_rate']:.0f}%", f"{row['mean_rank']:.2f}",
        ])  # fmt: skip
    return header, rows


def format_table(header: Sequence[str], rows: Sequence[Sequence[str]]) -> str:
    """A plain-text table with aligned columns."""
    widths = [max(len(str(c)) for c in column) for column in zip(header, *rows)]
    line = lambda cells: "  ".join(str(c).ljust(w) for c, w in zip(cells, widths)).rstrip()  # noqa: E731
    return "\n".join([line(header), line("-" * w for w in widths), *(line(r) for r in rows)])


def markdown_table(header: Sequence[str], rows: Sequence[Sequence[str]]) -> str:
    out = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    return "\n".join(out + ["| " + " | ".join(r) + " |" for r in rows])


DETAIL_COLUMNS = (  # (metric, heading) of the per-scenario tables of leaderboard.md
    ("p_pos", "p_pos (m s)"), ("p_pos_last5", "p_pos last 5 s (m s)"), ("p_velo", "p_velo (m)"),
    ("rms_error", "RMS error (m)"), ("final_error", "final error (m)"), ("settling_time", "settling time (s)"),
    ("max_voltage", "max voltage (V)"), ("energy", "energy (V² s)"), ("saturation_fraction", "saturated"),
)  # fmt: skip


def leaderboard_markdown(result: ScoreResult) -> str:
    header, rows = leaderboard_rows(result)
    seeds = "; ".join(f"{s}: {seed_text(result.seeds[s])}" for s in result.scenario_names)
    parts = [
        "# ffarm leaderboard", "",
        f"`{result.command}` (ffarm {result.version}). Seeds: {seeds}.", "",
        f"Cells: mean `{RANKING_METRIC}` = ∫‖x − x_d‖ dt over the whole horizon (m s) ± the half width of its 95% "
        "confidence interval (Student t; none with one episode: scenarios without randomness are deterministic).",
        "",
        "Ranking: in each scenario, fewer failed (terminated) episodes first, then smaller mean p_pos; overall, "
        "by mean scenario rank, then overall failure rate, then mean p_pos relative to each scenario's leader. "
        "Equal keys share a rank.", "",
        markdown_table(header, rows), "",
    ]  # fmt: skip
    cells = {(a["policy"], a["scenario"]): a for a in result.aggregates}
    for scenario in result.scenario_names:
        parts += [f"## {scenario}", "", result.scenarios[scenario]["description"], ""]
        detail_header = ["Rank", "Policy", *(h for _, h in DETAIL_COLUMNS), "failed", "p_pos worst 10%"]
        detail_rows = []
        for a in sorted((cells[p, scenario] for p in result.policy_names if (p, scenario) in cells), key=lambda a: a["rank"]):
            stats = a["metrics"]
            detail_rows.append([str(a["rank"]), a["policy"], *(_cell(stats[m]) for m, _ in DETAIL_COLUMNS),
                                f"{round(a['failure_rate'] * a['n_episodes'])}/{a['n_episodes']}",
                                _fmt(stats[RANKING_METRIC]["cvar10"])])  # fmt: skip
        parts += [markdown_table(detail_header, detail_rows), ""]
    parts += ["Plots: [tracking error](error_vs_time.png), [x-y trajectories](trajectories.png).", ""]
    return "\n".join(parts)


def write_csv(path: Path, records: Sequence[dict[str, Any]]) -> None:
    buffer = io.StringIO()
    writer = csv.writer(buffer, lineterminator="\n")
    writer.writerow(["policy", "scenario", "seed", "termination_reason", "duration", *metrics.METRIC_KEYS])
    for r in records:
        values = [r["metrics"][k] for k in metrics.METRIC_KEYS]
        writer.writerow([r["policy"], r["scenario"], r["seed"], r["termination_reason"] or "", r["duration"],
                         *("" if v is None else repr(v) if isinstance(v, float) else v for v in values)])  # fmt: skip
    atomic_write(path, buffer.getvalue())


# ----------------------------------------------------------------------------------------------
# Plots
def write_plots(result: ScoreResult, out: Path, tasks: Sequence[EpisodeTask]) -> list[Path]:
    """``error_vs_time.png`` (median over seeds, min-max band) and ``trajectories.png`` (first seed)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    series: dict[tuple[str, str], list[dict[str, np.ndarray]]] = {}
    for task in tasks:
        with np.load(task.series_path) as data:
            series.setdefault((task.policy.name, task.scenario), []).append({k: data[k] for k in data.files})
    colors = {p: plt.cm.tab10(i % 10) for i, p in enumerate(result.policy_names)}
    n = len(result.scenario_names)
    cols = min(3, n)
    rows = math.ceil(n / cols)
    written = []
    for name, draw in (("error_vs_time.png", _draw_errors), ("trajectories.png", _draw_paths)):
        fig, axes = plt.subplots(rows, cols, figsize=(5.2 * cols, 4.2 * rows), squeeze=False)
        for ax, scenario in zip(axes.flat, result.scenario_names):
            for policy in result.policy_names:
                if (policy, scenario) in series:
                    draw(ax, series[policy, scenario], policy, colors[policy])
            ax.set_title(scenario)
        for ax in list(axes.flat)[n:]:
            ax.set_visible(False)
        handles, labels = axes.flat[0].get_legend_handles_labels()
        fig.legend(handles, labels, loc="lower center", ncol=min(len(labels), 6), frameon=False)
        fig.tight_layout(rect=(0, 0.06, 1, 1))
        atomic_write(out / name, lambda tmp: fig.savefig(tmp, format="png", dpi=110))
        plt.close(fig)
        written.append(out / name)
    return written


def _draw_errors(ax, runs: list[dict[str, np.ndarray]], policy: str, color) -> None:
    length = max(len(r["position_error"]) for r in runs)
    time_axis = next(r["time"] for r in runs if len(r["time"]) == length)
    errors = np.full((len(runs), length), np.nan)
    for i, r in enumerate(runs):
        errors[i, : len(r["position_error"])] = r["position_error"]
    ax.semilogy(time_axis, np.nanmedian(errors, axis=0), color=color, label=policy, lw=1.2)
    if len(runs) > 1:
        ax.fill_between(time_axis, np.nanmin(errors, axis=0), np.nanmax(errors, axis=0), color=color, alpha=0.2, lw=0)
    ax.set_xlabel("t (s)")
    ax.set_ylabel("‖x − x_d‖ (m)")


def _draw_paths(ax, runs: list[dict[str, np.ndarray]], policy: str, color) -> None:
    run = runs[0]
    if not ax.lines:
        ax.plot(*run["target_pos"].T, "k--", lw=1, label="desired", zorder=5)
    ax.plot(*run["ee_pos"].T, color=color, lw=1, label=policy)
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")


def write_outputs(result: ScoreResult, out: Path, tasks: Sequence[EpisodeTask], plots: bool = True,
                  log: Callable[[str], None] = lambda message: None) -> None:  # fmt: skip
    """``results.json``, ``results.csv``, ``leaderboard.md`` and (with ``plots``) the PNG plots in ``out``."""
    atomic_write(out / "results.json", json_bytes(result.to_json()))
    write_csv(out / "results.csv", result.episodes)
    atomic_write(out / "leaderboard.md", leaderboard_markdown(result))
    if plots:
        try:
            write_plots(result, out, tasks)
        except ImportError as err:
            log(f"warning: no plots ({err}); install matplotlib (pip install 'ffarm[render]')")
