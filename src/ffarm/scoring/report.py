"""The outputs of a scoring run: ``results.json``, ``results.csv``, ``leaderboard.md``, ``leaderboard.json``, the tables and the plots.

## ``results.json``

- ``ffarm_version``, ``command``: the package version and the command line.
- ``policies``: per policy, :meth:`ffarm.policies.sources.PolicySource.describe` (``name``, ...).
- ``scenarios``: per scenario name, ``id``, ``description``, ``path``, ``env`` (the environment arguments).
- ``seeds``: per scenario name, the seeds run. ``metric_keys``: :data:`ffarm.evaluation.metrics.METRIC_KEYS`.
- ``ranking``: how the ranking was made, :meth:`ffarm.scoring.ranking.RankingSettings.to_json`:
  ``rule``, ``reference`` (the default policy the scores are normalised by), ``scenario_references``
  (the scenarios of another), ``statistic``, ``interval``, ``n_resamples``, ``bootstrap_seed``.
- ``episodes``: per episode, ``policy``, ``scenario``, on a mixture ``member`` (the member the
  episode drew; no such key on other scenarios), ``seed``, ``metrics``, ``steps``, ``duration``
  (s), ``termination_reason``.
- ``aggregates``: per (policy, scenario), ``policy``, ``scenario``, ``n_episodes``, ``n_failed``,
  ``failure_rate``, ``metrics`` (per metric ``mean``, ``ci95`` (the Student-t half width), ``n``,
  and ``cvar10`` for the errors), ``rank`` (in the scenario), ``runs`` (false where the policy
  cannot act on the scenario), ``normalized_p_pos``, ``improvement_probability``.
- ``tie_tolerance`` and ``tracks``: per track its scenarios, reference, energy budget and two
  rankings, as in ``leaderboard.json`` (:mod:`ffarm.scoring.leaderboard`; docs/protocol.md).

``normalized_p_pos`` and ``improvement_probability`` are ``{"value", "ci95"}``, ``ci95`` the 95%
stratified-bootstrap interval ``[low, high]`` (``None`` in a scenario of one seed): the IQM over
the scenario's seeds of ``p_pos`` over the reference's ``p_pos`` on the same seed, and the
share of seeds on which the episode beats the reference's (ties counting half); ``None`` where
the policy cannot run, and the latter also for the reference itself. Unknown values (a settling
time never reached) are ``null``. ``leaderboard.json`` holds ``ffarm_version``, ``command``,
``tie_tolerance`` and ``tracks``.

## ``results.csv``

One row per episode: ``policy``, ``scenario``, ``member`` (empty off a mixture), ``seed``,
``termination_reason`` (empty for a survivor), ``duration`` (s), then the metrics of
:data:`ffarm.evaluation.metrics.METRIC_KEYS` (empty when unknown). The ``member`` column is
always there, so that every run's file has the same columns (two runs' files concatenate, and
a script reading ``member`` works on any run).
"""

from __future__ import annotations

import csv
import io
from collections.abc import Callable, Sequence
from pathlib import Path

from ffarm.evaluation import metrics
from ffarm.evaluation.seeds import seed_text, split_text
from ffarm.evaluation.statistics import TIE_TOLERANCE
from ffarm.files import atomic_write, json_bytes
from ffarm.scoring.leaderboard import CANNOT_RUN, OVER_BUDGET, TrackBoard, TrackRow, headline
from ffarm.scoring.plots import write_plots
from ffarm.scoring.ranking import RANKING_METRIC
from ffarm.scoring.records import Cell, EpisodeRecord, Estimate, Stat
from ffarm.scoring.result import ScoreResult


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


def _cell(stat: Stat) -> str:
    if stat.ci95 is None:
        return _fmt(stat.mean)
    return f"{_fmt(stat.mean)} ± {_fmt(stat.ci95, 2)}"


def _failures(agg: Cell) -> str:
    return f" ({agg.n_failed}/{agg.n_episodes} failed)" if agg.n_failed else ""


def _probability(value: float) -> str:
    return f"{value:.2f}"


def _percent(rate: float) -> str:
    return "0%" if rate == 0 else f"{100 * rate:.1f}%" if rate < 0.1 else f"{100 * rate:.0f}%"


def _column(result: ScoreResult, scenario: str) -> str:
    """A scenario's column heading: its name, and "1 episode" where it ran once (a deterministic scenario)."""
    return f"{scenario} (1 episode)" if len(result.seeds[scenario]) == 1 else scenario


def _rank(row: TrackRow) -> str:
    return str(row.rank) if row.rank is not None else row.status


def _energy(row: TrackRow) -> str:
    """The largest median-energy ratio over the track's scenarios, and where."""
    if not row.energy_ratio:
        return "-"
    scenario = max(row.energy_ratio, key=row.energy_ratio.__getitem__)
    return (
        f"{_fmt(row.energy_ratio[scenario], 2)}x ({scenario})"
        if len(row.energy_ratio) > 1
        else f"{_fmt(row.energy_ratio[scenario], 2)}x"
    )


def _estimate(estimate: Estimate | None, fmt: Callable[[float], str] = _fmt) -> str:
    return "-" if estimate is None else estimate.text(fmt)


def track_rows(result: ScoreResult, board: TrackBoard) -> tuple[list[str], list[list[str]]]:
    """Header and rows of a track's table, in its budgeted order: rank (or "over budget", "cannot run"),
    policy, mean p_pos per ranked scenario (with failures) and per unranked one (the paper case), the
    largest energy ratio, failure rate, the aggregate score and the probability of beating the reference."""
    cells = {(a.policy, a.scenario): a for a in result.aggregates}
    t = board.track
    header = [
        "Rank",
        "Policy",
        *(_column(result, s) for s in t.scenarios),
        *(f"{s} case (unranked)" for s in t.unranked),
        f"Energy / {t.reference} (max)",
        "Failure rate",
        f"{RANKING_METRIC} / {t.reference} [95% CI]",
        f"P(better than {t.reference}) [95% CI]",
    ]
    rows = []
    for row in board.rows:
        scenario_cells = [_scenario_cell(cells[row.policy, s]) for s in (*t.scenarios, *t.unranked)]
        rows.append(
            [
                _rank(row),
                row.policy,
                *scenario_cells,
                _energy(row),
                _percent(row.failure_rate),
                _estimate(row.score),
                _estimate(row.improvement, _probability),
            ]
        )
    return header, rows


def _scenario_cell(agg: Cell) -> str:
    if not agg.runs:
        return "cannot run"
    return _fmt(agg.mean(RANKING_METRIC)) + _failures(agg)


def unconstrained_rows(board: TrackBoard) -> tuple[list[str], list[list[str]]]:
    """Header and rows of a track's unconstrained ranking: by score alone, the budget shown beside it."""
    t = board.track
    header = [
        "Rank",
        "Policy",
        f"{RANKING_METRIC} / {t.reference} [95% CI]",
        f"Energy / {t.reference} (max)",
        f"Within {t.energy_budget:g}x budget",
    ]
    rows = [
        [
            str(r.unconstrained_rank) if r.unconstrained_rank is not None else CANNOT_RUN,
            r.policy,
            _estimate(r.score),
            _energy(r),
            "-" if r.status == CANNOT_RUN else "no" if r.status == OVER_BUDGET else "yes",
        ]
        for r in board.unconstrained()
    ]
    return header, rows


def summary_rows(board: TrackBoard) -> tuple[list[str], list[list[str]]]:
    """Header and rows of a track's table without the per-scenario columns (for a terminal)."""
    t = board.track
    header = ["Rank", "Policy", f"{RANKING_METRIC}/{t.reference} [95% CI]", "P(better)", "Energy", "Failed"]
    rows = [
        [
            _rank(r),
            r.policy,
            _estimate(r.score),
            "-" if r.improvement is None else _probability(r.improvement.value),
            f"{_fmt(max(r.energy_ratio.values()), 2)}x" if r.energy_ratio else "-",
            f"{r.n_failed}/{r.n_episodes}",
        ]
        for r in board.rows
    ]
    return header, rows


def format_table(
    header: Sequence[str], rows: Sequence[Sequence[str]], width: int | None = None, shrink: int = 1
) -> str:
    """A plain-text table with aligned columns; with ``width``, column ``shrink`` (the policy
    names) is cut (ending in ``…``) as far as needed for the lines to fit ``width`` characters."""
    widths = [max(len(str(c)) for c in column) for column in zip(header, *rows)]
    if width is not None:
        excess = sum(widths) + 2 * (len(widths) - 1) - width
        if excess > 0:
            widths[shrink] = max(len(header[shrink]), widths[shrink] - excess)
    cut = lambda text, w: text if len(text) <= w else text[: w - 1] + "…"  # noqa: E731
    line = lambda cells: "  ".join(cut(str(c), w).ljust(w) for c, w in zip(cells, widths)).rstrip()  # noqa: E731
    return "\n".join([line(header), line("-" * w for w in widths), *(line(r) for r in rows)])


def markdown_table(header: Sequence[str], rows: Sequence[Sequence[str]]) -> str:
    out = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    return "\n".join(out + ["| " + " | ".join(r) + " |" for r in rows])


DETAIL_COLUMNS = (  # (metric, heading) of the per-scenario tables of leaderboard.md, after the normalised score
    ("p_pos", "p_pos (m s)"),
    ("p_pos_last5", "p_pos last 5 s (m s)"),
    ("final_error", "final error (m)"),
    ("settling_time", "settling time (s)"),
    ("max_voltage", "peak voltage (V)"),
    ("energy", "energy (V² s)"),
    ("p_velo", "p_velo (m)"),
    ("rms_error", "RMS error (m)"),
    ("saturation_fraction", "saturated"),
)


def detail_rows(result: ScoreResult, scenario: str) -> tuple[list[str], list[list[str]]]:
    """Header and rows of a scenario's table, by its rank: the normalised score (IQM over seeds
    [95% CI]), the metrics (mean ± 95% CI half width), failures, mean failure time, worst 10% of p_pos."""
    header = [
        "Rank",
        "Policy",
        f"p_pos / {result.ranking.reference_for(scenario)} (IQM)",
        *(h for _, h in DETAIL_COLUMNS),
        "failed",
        "failure time (s)",
        "p_pos worst 10%",
    ]
    cells = sorted(
        (a for a in result.aggregates if a.scenario == scenario),
        key=lambda a: (a.rank, result.policy_names.index(a.policy)),
    )
    rows = []
    for a in cells:
        stats = a.metrics
        values = []
        for m, _ in DETAIL_COLUMNS:
            text = _cell(stats[m])
            if 0 < stats[m].n < a.n_episodes:  # settling time: only the episodes that settled have one
                text += f" ({stats[m].n}/{a.n_episodes})"
            values.append(text)
        score = CANNOT_RUN if a.normalized_p_pos is None else a.normalized_p_pos.text(_fmt)
        rows.append(
            [
                str(a.rank),
                a.policy,
                score,
                *values,
                f"{a.n_failed}/{a.n_episodes}",
                _fmt(stats["failure_time"].mean),
                _fmt(stats[RANKING_METRIC].cvar10),
            ]
        )
    return header, rows


def leaderboard_markdown(result: ScoreResult) -> str:
    seeds = "; ".join(f"{s}: {seed_text(result.seeds[s])}" for s in result.scenario_names)
    parts = [
        "# ffarm leaderboard",
        "",
        f"`{result.command}` (ffarm {result.version}). Seeds ({split_text([x for v in result.seeds.values() for x in v])}): "
        f"{seeds}.",
        "",
        *(f"- {headline(board)}." for board in result.leaderboard.boards),
        "",
        "Each track ranks the policies that get its sensors and drive, by `p_pos / reference`, lower first: each "
        f"episode's {RANKING_METRIC} (∫‖x − x_d‖ dt over the horizon, m s) over the track reference's on the same "
        "scenario and seed, its interquartile mean (IQM) over each scenario's seeds, then the mean over the track's "
        "ranked scenarios (each weighs the same). Ranked: within the track's energy budget on every scenario (median "
        "energy ∫‖u‖² dt at most the budget times the reference's on the same seeds); over budget: listed with its "
        "score below the ranked ones; cannot run: it cannot act on a scenario of the track (no score). Scenario cells: "
        "mean p_pos (m s), with the failed episodes, scored at the bound. P(better than the reference): the share of "
        f"seeds on which an episode beats the reference's on the same seed, ties (within a relative "
        f"{TIE_TOLERANCE:g}) counting half, averaged over the scenarios. Intervals: 95% stratified bootstrap (seeds "
        f"resampled within each scenario, {result.ranking.n_resamples} resamples, seed {result.ranking.seed}, percentile "
        "interval). Equal scores go to fewer, then later, failures. Rules and why: docs/protocol.md.",
        "",
    ]
    for board in result.leaderboard.boards:
        t = board.track
        parts += [
            f"## Track {t.name}: {t.description}",
            "",
            f"Reference {t.reference}; energy budget {t.energy_budget:g}x its median energy on each scenario.",
            "",
            markdown_table(*track_rows(result, board)),
            "",
            "Unconstrained: by score alone.",
            "",
            markdown_table(*unconstrained_rows(board)),
            "",
        ]
    for scenario in result.scenario_names:
        parts += [
            f"## {scenario}",
            "",
            result.scenarios[scenario]["description"],
            "",
            "Ranked by failed episodes (fewer first), mean p_pos, then later failures; cells: mean ± the half width of its 95% "
            "confidence interval (Student t; none with one episode).",
            "",
        ]
        parts += [markdown_table(*detail_rows(result, scenario)), ""]
    parts += [
        "Plots: [tracking error](error_vs_time.png), [x-y trajectories](trajectories.png), "
        "[tracking vs energy, Pareto front and budget](pareto.png).",
        "",
    ]
    return "\n".join(parts)


def write_csv(path: Path, records: Sequence[EpisodeRecord]) -> None:
    buffer = io.StringIO()
    writer = csv.writer(buffer, lineterminator="\n")
    writer.writerow(["policy", "scenario", "member", "seed", "termination_reason", "duration", *metrics.METRIC_KEYS])
    for r in records:
        values = [r.metrics[k] for k in metrics.METRIC_KEYS]
        cells = [r.policy, r.scenario, r.member or "", r.seed, r.termination_reason or "", r.duration]
        writer.writerow([*cells, *("" if v is None else repr(v) if isinstance(v, float) else v for v in values)])
    atomic_write(path, buffer.getvalue())


def write_outputs(
    result: ScoreResult, out: Path, plots: bool = True, log: Callable[[str], None] = lambda message: None
) -> list[Path]:
    """Write ``results.json``, ``results.csv``, ``leaderboard.md`` and (with ``plots``) the PNG
    plots of :data:`PLOTS` to ``out``; the files written (without matplotlib, no plots, and ``log`` says so)."""
    written = [out / "results.json", out / "results.csv", out / "leaderboard.md", out / "leaderboard.json"]
    atomic_write(written[0], json_bytes(result.to_json()))
    write_csv(written[1], result.episodes)
    atomic_write(written[2], leaderboard_markdown(result))
    atomic_write(written[3], json_bytes(result.leaderboard_json()))
    if plots:
        try:
            written += write_plots(result, out)
        except ImportError as err:
            log(f"warning: no plots ({err}); install matplotlib (pip install 'ffarm[render]')")
    return written
