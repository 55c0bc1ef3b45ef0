"""The typed records at the store's boundary: a round trip through JSON is the identity, a malformed record a clear error."""

from __future__ import annotations

import json
import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from test_ranking import synthetic_result

from ffarm.evaluation import metrics
from ffarm.files import json_bytes
from ffarm.policies.sources import resolve_policy
from ffarm.scoring.records import Cell, EpisodeRecord, Estimate, RecordError, Stat, StoredEpisode
from ffarm.scoring.result import ScoreResult
from ffarm.scoring.store import EpisodeTask, execute

METRICS = {key: float(k) for k, key in enumerate(metrics.METRIC_KEYS)} | {"failed": False, "settling_time": None}


def stored(member: str | None = None) -> StoredEpisode:
    return StoredEpisode(
        policy="dsc",
        scenario="mix",
        member=member,
        seed=3,
        metrics=dict(METRICS),
        steps=12,
        duration=0.12,
        termination_reason=None,
        config_hash="0123456789abcdef",
        config={"seed": 3},
        wall_time=0.5,
        batch_size=4,
    )


def through_json(data: dict) -> dict:
    return json.loads(json_bytes(data))


@pytest.mark.parametrize("member", [None, "light"])
def test_an_episode_record_goes_through_json_unchanged_and_keeps_the_files_layout(member):
    record = stored(member)
    data = through_json(record.to_json())
    assert StoredEpisode.from_json(data) == record
    keys = ["policy", "scenario", "seed", "metrics", "steps", "duration", "termination_reason"]
    keys[2:2] = [] if member is None else ["member"]  # only a mixture's record has the key, after the scenario
    assert list(data) == [*keys, "config_hash", "config", "wall_time", "batch_size"]
    assert EpisodeRecord.from_json(data) == record.episode() and list(record.episode().to_json()) == keys


def test_a_cell_and_an_estimate_go_through_json_unchanged():
    stats = {key: Stat(1.5, 0.25, 4, 2.0 if key in metrics.ERROR_METRICS else None) for key in metrics.METRIC_KEYS}
    cell = Cell(
        policy="dsc",
        scenario="s",
        n_episodes=4,
        n_failed=1,
        failure_rate=0.25,
        metrics=stats,
        runs=True,
        normalized_p_pos=Estimate(1.0, (0.9, 1.1)),
        improvement_probability=None,
        rank=2,
    )
    data = through_json(cell.to_json())
    assert Cell.from_json(data) == cell
    assert "cvar10" in data["metrics"]["p_pos"] and "cvar10" not in data["metrics"]["energy"]  # as summarize writes


def test_a_results_file_reads_back_as_the_result_that_wrote_it():
    result = synthetic_result()
    data = through_json(result.to_json())
    again = ScoreResult.from_json(data)
    assert again.aggregates == result.aggregates and again.leaderboard == result.leaderboard
    assert [e.to_json() for e in again.episodes] == [EpisodeRecord.to_json(e) for e in result.episodes]
    assert through_json(again.to_json()) == data


@pytest.mark.parametrize(
    "change, field",
    [
        (lambda d: d.pop("seed"), "no field 'seed'"),
        (lambda d: d.update(seed="3"), "field 'seed' must be int, got '3'"),
        (lambda d: d.update(seed=True), "field 'seed' must be int"),
        (lambda d: d.update(duration=None), "field 'duration' must be int or float"),
        (lambda d: d.update(member=2), "field 'member' must be str"),
        (lambda d: d["metrics"].pop("p_pos"), "field 'metrics' lacks p_pos"),
        (lambda d: d["metrics"].update(energy="a lot"), "metric 'energy' must be a number or null"),
        (lambda d: d.update(config_hash=None), "field 'config_hash' must be str"),
    ],
)
def test_a_malformed_episode_record_is_an_error_naming_the_file_and_the_field(change, field):
    data = through_json(stored().to_json())
    change(data)
    with pytest.raises(RecordError, match=r"^episodes/dsc__mix__3\.json: " + field.replace("(", r"\(")):
        StoredEpisode.from_json(data, "episodes/dsc__mix__3.json")


def test_a_malformed_aggregate_or_results_file_names_the_field():
    data = through_json(synthetic_result().to_json())
    data["aggregates"][1]["metrics"]["p_pos"]["n"] = 1.5
    with pytest.raises(RecordError, match=r"^out/results\.json, aggregate 1, metric 'p_pos': field 'n' must be int"):
        ScoreResult.from_json(data, "out/results.json")
    data = through_json(synthetic_result().to_json())
    data["aggregates"][0]["normalized_p_pos"]["ci95"] = [1.0]
    with pytest.raises(RecordError, match=r"aggregate 0, field 'normalized_p_pos': field 'ci95' must be \[low, high\]"):
        ScoreResult.from_json(data, "out/results.json")
    with pytest.raises(RecordError, match=r"results\.json: field 'episodes' must be a JSON array"):
        ScoreResult.from_json({**data, "episodes": None})


def test_the_store_recomputes_an_episode_whose_record_is_malformed(tmp_path):
    task = EpisodeTask(resolve_policy("zero"), "paper", {"duration": 0.05}, 0, 1, str(tmp_path), "code")
    written = execute(task)
    assert task.stored() == ("done", written) and written.steps == 5 and math.isfinite(written.wall_time)
    data = json.loads(task.record_path.read_text())
    assert StoredEpisode.from_json(data) == written
    data["steps"] = "5"  # valid JSON, the right hash, a field of the wrong type
    task.record_path.write_text(json.dumps(data))
    assert task.stored() == ("unreadable", None)
    again = execute(task)  # rewritten, with the same numbers (only the wall time differs)
    assert again == replace(written, wall_time=again.wall_time) and task.stored() == ("done", again)
    np.testing.assert_array_equal(np.load(task.series_path)["time"].shape, (6,))


SHIPPED = Path(__file__).resolve().parents[1] / "baselines" / "leaderboard" / "results.json"


@pytest.mark.skipif(not SHIPPED.is_file(), reason="no shipped results.json")
def test_the_shipped_results_of_the_previous_release_read_and_write_back_byte_for_byte():
    text = SHIPPED.read_bytes()
    result = ScoreResult.from_json(json.loads(text), str(SHIPPED))
    assert len(result.episodes) == sum(len(seeds) * len(result.policies) for seeds in result.seeds.values())
    assert json_bytes(result.to_json()) == text
