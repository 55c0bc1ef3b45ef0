"""What the report reads: ``leaderboard.json``, ``results.json``, the stored episode series, and
each policy's style (colour and marker) and configuration text."""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ffarm.files import Json
from ffarm.scoring.plots import COLOURS, MARKERS, Style, series_file, styles  # noqa: F401 - one palette for the PNGs and the report
from ffarm.scoring.records import Cell, EpisodeRecord, RecordError, StoredEpisode
from ffarm.scoring.replays import chosen_seeds
from ffarm.scoring.result import ScoreResult

TRACKS = ("state", "output-feedback", "hardware")  # leaderboard.json's tracks, in the order the index shows them


class ReportError(ValueError):
    """A results folder the report cannot be built from (the message says what is missing)."""


def _read_json(path: Path, what: str) -> dict[str, Any]:
    try:
        data = json.loads(path.read_text())
    except FileNotFoundError:
        raise ReportError(f"{path} not found: {what}") from None
    except ValueError as err:
        raise ReportError(f"{path} is not JSON ({err})") from None
    if not isinstance(data, dict):
        raise ReportError(f"{path}: expected a JSON object, got {type(data).__name__}")
    return data


@dataclass
class Results:
    """A results folder: ``results.json`` (``results``), ``leaderboard.json``'s tracks (``tracks``) and the episodes' folder."""

    folder: Path
    results: ScoreResult  # results.json, its records typed (ScoreResult.from_json)
    tracks: dict[str, Json]  # leaderboard.json's tracks: JSON, shown as they are

    @classmethod
    def load(cls, folder: str | Path) -> Results:
        """Read ``folder``; :class:`ReportError` when ``results.json`` or ``leaderboard.json`` is missing or malformed.
        Keys the report does not know are ignored (the files may grow)."""
        folder = Path(folder)
        if not folder.is_dir():
            raise ReportError(f"{folder} is not a folder (expected the --out folder of ffarm score)")
        results = _read_json(folder / "results.json", "run ffarm score --out DIR first")
        board = _read_json(
            folder / "leaderboard.json",
            "the per-track leaderboard that ffarm score writes beside "
            "results.json; rerun ffarm score with this --out to write it",
        )
        tracks = board.get("tracks")
        if not isinstance(tracks, dict) or not tracks:
            raise ReportError(
                f"{folder / 'leaderboard.json'}: expected a non-empty object 'tracks', got {tracks!r:.80}"
            )
        for name, track in tracks.items():
            for key in ("scenarios", "ranking"):
                if not isinstance(track.get(key), list):
                    raise ReportError(f"{folder / 'leaderboard.json'}: track {name!r} has no list {key!r}")
        try:
            parsed = ScoreResult.from_json(results, str(folder / "results.json"))
        except RecordError as err:
            raise ReportError(str(err)) from None
        order = [t for t in TRACKS if t in tracks] + [t for t in tracks if t not in TRACKS]
        return cls(folder, parsed, {t: tracks[t] for t in order})

    @property
    def policy_names(self) -> list[str]:
        return self.results.policy_names

    @property
    def scenario_names(self) -> list[str]:
        return self.results.scenario_names

    def track_of(self, scenario: str) -> str | None:
        return next((name for name, track in self.tracks.items() if scenario in track["scenarios"]), None)

    def aggregate(self, policy: str, scenario: str) -> Cell | None:
        return self.results.cell(policy, scenario)

    def episodes(self, policy: str, scenario: str) -> list[EpisodeRecord]:
        return self.results.episodes_of(policy, scenario)

    def episode(self, policy: str, scenario: str, seed: int) -> EpisodeRecord | None:
        """The record of one episode of ``results.json``, ``None`` if the run has none."""
        return next((e for e in self.episodes(policy, scenario) if e.seed == seed), None)

    def series_path(self, policy: str, scenario: str, seed: int) -> Path:
        """Where ``ffarm score`` keeps the episode's series (:attr:`ffarm.scoring.store.EpisodeTask.series_path`)."""
        return series_file(self.folder, policy, scenario, seed)

    def series(self, policy: str, scenario: str, seed: int) -> dict[str, np.ndarray] | None:
        """The stored series of one episode (``time``, ``position_error``, ``ee_pos``, ``target_pos``), ``None`` if absent."""
        try:
            with np.load(self.series_path(policy, scenario, seed)) as data:
                return {key: data[key] for key in data.files}
        except (OSError, ValueError):
            return None

    def record(self, policy: str, scenario: str, seed: int) -> StoredEpisode | None:
        """The episode's stored record (``config_hash`` names exactly what it ran), ``None`` if absent or malformed."""
        path = self.series_path(policy, scenario, seed).with_suffix(".json")
        try:
            return StoredEpisode.from_json(json.loads(path.read_text()), str(path))
        except (OSError, ValueError):  # RecordError is a ValueError
            return None

    def chosen_seeds(self, policy: str, scenario: str) -> dict[str, int]:
        """The episodes a policy page replays (:func:`ffarm.scoring.replays.chosen_seeds`): the median and the worst seed by ``p_pos``."""
        return chosen_seeds({e.seed: e.number("p_pos") for e in self.episodes(policy, scenario)})


def policy_configuration(description: Json) -> tuple[str, str]:
    """``(where, text)``: the file a policy came from and its text (its TOML), or what it is when it has no such file."""
    from ffarm.files import data_dir

    kind, target = description.get("kind"), str(description.get("target"))
    if kind == "baseline":
        path = data_dir("baselines") / f"{target}.toml"
    elif kind == "registered":
        path = Path(target)
    else:
        what = {"sb3": f"SB3 model file ({description.get('algorithm')})", "object": "Python object"}.get(
            str(kind), str(kind)
        )
        return target, f"# {what}: {target}"
    try:
        return str(path), path.read_text()
    except OSError as err:
        return str(path), f"# not readable here: {err}"
