"""What a scoring run produced, as typed records: :class:`ScoreResult`, the content of ``results.json``.

Its layout is described in :mod:`ffarm.scoring.report`, which writes it; :meth:`ScoreResult.from_json`
reads it back (the HTML report, :mod:`ffarm.report`), checking every record (:mod:`ffarm.scoring.records`).
"""

from __future__ import annotations

import functools
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ffarm.evaluation import metrics
from ffarm.files import Json
from ffarm.scoring.leaderboard import Leaderboard
from ffarm.scoring.ranking import RankingSettings, aggregate_results
from ffarm.scoring.records import Cell, EpisodeRecord, PolicyRow, RecordError


@dataclass
class ScoreResult:
    """What a scoring run produced (the content of ``results.json``: :mod:`ffarm.scoring.report`);
    ``ranking``: the settings ``aggregates`` and ``leaderboard`` were computed with."""

    version: str
    command: str
    policies: list[Json]  # PolicySource.describe() of each: JSON, shown as it is
    scenarios: dict[str, Json]  # per scenario name, id, description, path and env: JSON, shown as it is
    seeds: dict[str, list[int]]
    episodes: Sequence[EpisodeRecord]
    aggregates: list[Cell]
    leaderboard: Leaderboard
    ranking: RankingSettings = field(default_factory=RankingSettings)
    files: list[Path] = field(default_factory=list)  # the files written (:func:`write_outputs`); not in results.json

    @property
    def policy_names(self) -> list[str]:
        return [p["name"] for p in self.policies]

    @property
    def scenario_names(self) -> list[str]:
        return list(self.scenarios)

    def aggregate(self, scenarios: Sequence[str] | None = None) -> list[PolicyRow]:
        """The leaderboard rows of :func:`ffarm.scoring.ranking.aggregate_results` pooled over ``scenarios``
        (default: every scenario of the run), whatever their tracks: for a selection or a report of one's own."""
        names = self.scenario_names if scenarios is None else list(scenarios)
        return aggregate_results(self.episodes, self.policy_names, names, self.ranking)[1]

    def cell(self, policy: str, scenario: str) -> Cell | None:
        """The aggregate of ``policy`` on ``scenario``, ``None`` when it has no episode there."""
        return next((a for a in self.aggregates if a.policy == policy and a.scenario == scenario), None)

    @functools.cached_property
    def _by_cell(self) -> dict[tuple[str, str], list[EpisodeRecord]]:
        """The episodes per (policy, scenario), in run order: plots and pages ask per cell."""
        cells: dict[tuple[str, str], list[EpisodeRecord]] = {}
        for e in self.episodes:
            cells.setdefault((e.policy, e.scenario), []).append(e)
        return cells

    def episodes_of(self, policy: str, scenario: str) -> list[EpisodeRecord]:
        return list(self._by_cell.get((policy, scenario), ()))

    def leaderboard_json(self) -> Json:
        """The content of ``leaderboard.json`` (docs/protocol.md)."""
        return {"ffarm_version": self.version, "command": self.command, **self.leaderboard.to_json()}

    def to_json(self) -> Json:
        return {
            "ffarm_version": self.version,
            "command": self.command,
            "policies": self.policies,
            "scenarios": self.scenarios,
            "seeds": self.seeds,
            "metric_keys": list(metrics.METRIC_KEYS),
            "ranking": self.ranking.to_json(),
            "episodes": [EpisodeRecord.to_json(r) for r in self.episodes],  # an episode file's record without its hash
            "aggregates": [a.to_json() for a in self.aggregates],
            **self.leaderboard.to_json(),
        }

    @classmethod
    def from_json(cls, data: Any, where: str = "results.json") -> ScoreResult:
        """The result of :meth:`to_json`'s content ``data`` (a ``results.json``), its records checked;
        :class:`~ffarm.scoring.records.RecordError` naming ``where`` and the field. Keys it does not know are ignored."""
        if not isinstance(data, dict):
            raise RecordError(f"{where}: expected a JSON object, got {type(data).__name__}")
        for key, kind in (
            ("policies", list),
            ("scenarios", dict),
            ("seeds", dict),
            ("episodes", list),
            ("aggregates", list),
            ("tracks", dict),
        ):
            if not isinstance(data.get(key), kind):
                raise RecordError(
                    f"{where}: field {key!r} must be a JSON {'array' if kind is list else 'object'} (written by another ffarm?)"
                )
        try:
            leaderboard = Leaderboard.from_json(data)
            ranking = RankingSettings.from_json(data["ranking"]) if "ranking" in data else RankingSettings()
        except (KeyError, TypeError, ValueError) as err:
            raise RecordError(
                f"{where}: field 'tracks' or 'ranking' is not what ffarm score writes ({type(err).__name__}: {err})"
            ) from None
        return cls(
            str(data.get("ffarm_version", "?")),
            str(data.get("command", "")),
            list(data["policies"]),
            dict(data["scenarios"]),
            {name: list(seeds) for name, seeds in data["seeds"].items()},
            [EpisodeRecord.from_json(e, f"{where}, episode {i}") for i, e in enumerate(data["episodes"])],
            [Cell.from_json(a, f"{where}, aggregate {i}") for i, a in enumerate(data["aggregates"])],
            leaderboard,
            ranking,
        )
