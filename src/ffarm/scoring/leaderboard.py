"""Each track's ranking: within the actuation budget first, unconstrained beside it; ``leaderboard.json``.

A track (:mod:`ffarm.scoring.tracks`) is ranked by the aggregate of
:func:`ffarm.scoring.ranking.aggregate_results` over its ranked scenarios only, normalised by
its reference. Every policy of the run gets one :class:`TrackRow` per track, in one of three states:

- ``ranked``: it runs on every scenario of the track and keeps the energy budget on each;
  ranked by its score (competition ranks: equal keys share a rank);
- ``over budget``: it runs everywhere but spends more than the budget on some scenario; listed
  with its score below every ranked policy, never ranked above one that keeps the budget;
- ``cannot run``: on some scenario of the track it cannot act (it fails to build, or needs an
  observation key the scenario lacks): listed last with its coverage, no score. No aggregate
  averages a can't-run failure.

Beside it the *unconstrained* ranking orders every policy that runs everywhere by its score
alone. ``leaderboard.json`` (:meth:`Leaderboard.to_json`; its layout in docs/protocol.md) holds
both for every track.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

from ffarm.evaluation.statistics import TIE_TOLERANCE
from ffarm.files import Json
from ffarm.scoring.ranking import RankingSettings, aggregate_results, rank_rows
from ffarm.scoring.records import EpisodeRecord, Estimate
from ffarm.scoring.tracks import Track, energy_ratios

RANKED, OVER_BUDGET, CANNOT_RUN = "ranked", "over budget", "cannot run"


@dataclass(frozen=True)
class TrackRow:
    """One policy in one track: ``rank`` in the budgeted ranking (``None`` unless ``status`` is
    ``ranked``), ``unconstrained_rank`` (``None`` where it cannot run), ``score`` (the aggregate
    ``p_pos`` over the reference's; ``None`` where it cannot run), ``energy_ratio`` (per ranked
    scenario it runs on, its median energy over the reference's), ``coverage`` (scenarios it runs
    on, scenarios), failures and the probability of beating the reference (``None`` for the reference)."""

    policy: str
    status: str
    rank: int | None
    unconstrained_rank: int | None
    score: Estimate | None
    improvement: Estimate | None
    energy_ratio: dict[str, float]
    coverage: tuple[int, int]
    failure_rate: float
    n_failed: int
    n_episodes: int

    @property
    def within_budget(self) -> bool:
        return self.status == RANKED

    @classmethod
    def from_json(cls, row: Json, unconstrained_rank: int | None) -> TrackRow:
        """The row of :meth:`to_json` (a ``ranking`` entry), with its rank in the ``unconstrained`` list."""
        score = None if row["score"] is None else Estimate.of({"value": row["score"], "ci95": row["ci"]}, "score")
        return cls(
            row["policy"],
            row["status"],
            row["rank"],
            unconstrained_rank,
            score,
            Estimate.of(row["improvement_probability"]),
            dict(row["energy_ratio"]),
            tuple(row["coverage"]),
            row["failure_rate"],
            row["n_failed"],
            row["n_episodes"],
        )

    def to_json(self, unconstrained: bool = False) -> Json:
        return {
            "policy": self.policy,
            "rank": self.unconstrained_rank if unconstrained else self.rank,
            "status": self.status,
            "score": None if self.score is None else self.score.value,
            "ci": None if self.score is None or self.score.ci95 is None else list(self.score.ci95),
            "within_budget": self.within_budget,
            "coverage": list(self.coverage),
            "energy_ratio": self.energy_ratio,
            "failure_rate": self.failure_rate,
            "n_failed": self.n_failed,
            "n_episodes": self.n_episodes,
            "improvement_probability": None if self.improvement is None else self.improvement.to_json(),
        }


@dataclass(frozen=True)
class TrackBoard:
    """A track and its rows, in the budgeted ranking's order (ranked, then over budget, then cannot run)."""

    track: Track
    rows: tuple[TrackRow, ...]

    @property
    def best(self) -> TrackRow | None:
        """The first policy of the budgeted ranking, ``None`` when no policy keeps the budget."""
        return self.rows[0] if self.rows and self.rows[0].status == RANKED else None

    def row(self, policy: str) -> TrackRow:
        return next(r for r in self.rows if r.policy == policy)

    def unconstrained(self) -> list[TrackRow]:
        """The rows by their unconstrained rank (the policies that cannot run last)."""
        last = len(self.rows) + 1
        return sorted(self.rows, key=lambda r: last if r.unconstrained_rank is None else r.unconstrained_rank)

    @classmethod
    def from_json(cls, name: str, data: Json) -> TrackBoard:
        track = Track(
            name, tuple(data["scenarios"]), tuple(data["unranked_scenarios"]), data["reference"], data["energy_budget"]
        )
        free = {row["policy"]: row["rank"] for row in data["unconstrained"]}
        return cls(track, tuple(TrackRow.from_json(row, free[row["policy"]]) for row in data["ranking"]))

    def to_json(self) -> Json:
        t = self.track
        return {
            "description": t.description,
            "scenarios": list(t.scenarios),
            "unranked_scenarios": list(t.unranked),
            "reference": t.reference,
            "energy_budget": t.energy_budget,
            "ranking": [r.to_json() for r in self.rows],
            "unconstrained": [r.to_json(unconstrained=True) for r in self.unconstrained()],
        }


def rank_track(
    records: Sequence[EpisodeRecord], policies: Sequence[str], track: Track, settings: RankingSettings
) -> TrackBoard:
    """The :class:`TrackBoard` of ``track`` from a run's episode records (module docstring)."""
    references = {s: settings.reference_for(s) for s in track.scenarios}
    _, rows = aggregate_results(records, policies, track.scenarios, settings)
    budgeted: dict[str, tuple[str, dict[str, float]]] = {}
    for row in rows:
        ratios = energy_ratios(records, row.policy, references) if row.rank is not None else {}
        status = (
            CANNOT_RUN if row.rank is None else RANKED if max(ratios.values()) <= track.energy_budget else OVER_BUDGET
        )
        budgeted[row.policy] = status, ratios
    inside = rank_rows([row for row in rows if budgeted[row.policy][0] == RANKED])
    out = []
    for row in rows:  # ordered by the unconstrained rank: the budgeted order keeps it within each status
        status, ratios = budgeted[row.policy]
        out.append(
            TrackRow(
                row.policy,
                status,
                inside.get(row.policy),
                row.rank,
                row.normalized_p_pos,
                row.improvement_probability,
                ratios,
                row.coverage,
                row.failure_rate,
                row.n_failed,
                row.n_episodes,
            )
        )
    order = (RANKED, OVER_BUDGET, CANNOT_RUN)
    return TrackBoard(track, tuple(sorted(out, key=lambda r: (order.index(r.status), r.rank or 0))))


@dataclass(frozen=True)
class Leaderboard:
    """Every track's board of a scoring run: the content of ``leaderboard.json``."""

    boards: tuple[TrackBoard, ...]

    def board(self, track: str) -> TrackBoard:
        return next(b for b in self.boards if b.track.name == track)

    def to_json(self) -> Json:
        return {"tie_tolerance": TIE_TOLERANCE, "tracks": {b.track.name: b.to_json() for b in self.boards}}

    @classmethod
    def from_json(cls, data: Json) -> Leaderboard:
        """The leaderboard of a ``leaderboard.json`` (or ``results.json``) file's content."""
        return cls(tuple(TrackBoard.from_json(name, board) for name, board in data["tracks"].items()))


def rank_tracks(
    records: Sequence[EpisodeRecord], policies: Sequence[str], tracks: Sequence[Track], settings: RankingSettings
) -> Leaderboard:
    """:func:`rank_track` of each track with ranked scenarios (a track of unranked ones only has no ranking)."""
    return Leaderboard(tuple(rank_track(records, policies, t, settings) for t in tracks if t.scenarios))


def _score_text(score: Estimate | None) -> str:
    return "-" if score is None else score.text(lambda value: f"{value:#.3g}")


README_TRACKS = ("state", "spatial")  # the tracks whose ranking the README shows (the others: docs/leaderboard.md)


def readme_block(leaderboard: Leaderboard) -> str:
    """The README's headline (Markdown): one sentence per track on who is best within its budget and by how
    much, then the rankings of the :data:`README_TRACKS`, the policies that cannot run on a track named in one line
    under its table (``tests/test_readme.py`` checks the README holds it for the shipped ``leaderboard.json``;
    ``scripts/readme.py`` writes it)."""
    lines = [f"- {headline(board)}." for board in leaderboard.boards]
    for board in (b for b in leaderboard.boards if b.track.name in README_TRACKS):
        ref = board.track.reference
        lines += [
            "",
            f"{board.track.name.capitalize()} track ({', '.join(board.track.scenarios)}):",
            "",
            f"| Rank | Policy | p_pos / {ref} [95% CI] | P(better than {ref}) | Energy / {ref}, largest | Failed episodes |",
            "|---|---|---|---|---|---|",
        ]
        blocked = [r.policy for r in board.rows if r.status == CANNOT_RUN]
        for row in (r for r in board.rows if r.policy not in blocked):
            energy = f"{max(row.energy_ratio.values()):.2f}x" if row.energy_ratio else "-"
            better = "-" if row.improvement is None else f"{row.improvement.value:.2f}"
            lines.append(
                f"| {row.rank if row.rank is not None else row.status} | {row.policy} | {_score_text(row.score)} | "
                f"{better} | {energy} | {row.n_failed}/{row.n_episodes} |"
            )
        if blocked:
            lines += ["", f"Cannot run there: {', '.join(blocked)}."]
    return "\n".join(lines)


def headline(board: TrackBoard) -> str:
    """One line: the best policy within the track's budget, its score and interval, and what that means."""
    t, best = board.track, board.best
    scope = f"{t.name} track ({len(t.scenarios)} scenario{'s' * (len(t.scenarios) > 1)}, {t.description})"
    if best is None or best.score is None:
        return f"{scope}: no policy keeps the {t.energy_budget:g}x energy budget"
    change = best.score.value - 1.0
    versus = (
        f"{abs(change):.0%} {'below' if change < 0 else 'above'} {t.reference}'s"
        if abs(change) >= 0.005
        else f"as good as {t.reference}"
    )
    tied = [r.policy for r in board.rows[1:] if r.rank == best.rank]
    name = best.policy + (f" (tied with {', '.join(tied)})" if tied else "")
    close = [r for r in board.rows[1 + len(tied) :] if r.status == RANKED and _overlap(best.score, r.score)]
    within = "".join(f"; {r.policy} {_score_text(r.score)} is within its interval" for r in close)
    return (
        f"{scope}: best within the {t.energy_budget:g}x energy budget is {name}, p_pos / {t.reference} "
        f"{_score_text(best.score)} ({versus}){within}"
    )


def _overlap(a: Estimate, b: Estimate | None) -> bool:
    """Whether two scores' 95% intervals overlap (a single episode's score is its own interval)."""
    if b is None:
        return False
    low_a, high_a = a.ci95 or (a.value, a.value)
    low_b, high_b = b.ci95 or (b.value, b.value)
    return low_b <= high_a and low_a <= high_b
