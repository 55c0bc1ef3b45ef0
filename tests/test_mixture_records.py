"""The records of ``ffarm score`` on a mixture name the member each episode drew (``member``, as
the name of the env's ``info["member"]``), on the batched and the one-by-one path, in the episode files,
``results.json`` and ``results.csv``; other scenarios' records have no such key; a record whose
``member`` is not a string is recomputed."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

import ffarm  # noqa: F401  (registers the scenarios)
from ffarm import cli
from ffarm.environments.registration import load_scenario
from ffarm.files import data_dir
from ffarm.policies import resolve_policy
from ffarm.scoring.pipeline import plan
from ffarm.scoring.records import StoredEpisode

HERE = __name__  # the module name the policy below is imported under
SEEDS = range(20_000, 20_006)  # validation seeds; they draw five of train-mix's six members
TRAIN_MIX = data_dir("envs") / "train-mix.toml"
DURATION = "4.0"  # s: the shortest train-mix allows (its payload member grasps at 4 s)


class JointDamping:
    """A user's policy of one observation at a time (no ``batched`` flag): scored one by one."""

    def __init__(self, env) -> None:
        pass

    def predict(self, observation, state=None, episode_start=None, deterministic=True):
        return np.clip(-0.5 * np.asarray(observation["joint_vel"]), -1, 1), state


@pytest.fixture(scope="module")
def scored(tmp_path_factory) -> Path:
    """dsc (batched) and JointDamping (one by one) on uncertain and train-mix, :data:`DURATION` s, :data:`SEEDS`."""
    out = tmp_path_factory.mktemp("score")
    seeds = f"{SEEDS[0]}-{SEEDS[-1]}"
    assert (
        cli.main(
            [
                "score",
                "--out",
                str(out),
                "--no-progress",
                "--no-plots",
                "--workers",
                "1",
                "--duration",
                DURATION,
                "--policies",
                f"dsc,{HERE}:JointDamping",
                "--scenarios",
                f"uncertain,{TRAIN_MIX}",
                "--seeds",
                seeds,
            ]
        )
        == 0
    )
    return out


def records(out: Path) -> list[dict]:
    return [json.loads(path.read_text()) for path in sorted((out / "episodes").glob("*.json"))]


def test_a_mixture_episode_records_the_member_the_env_reports_on_both_paths(scored):
    env = gym.make("FreeFloatingArmTrainMix-v0")
    drawn = {seed: env.unwrapped.config.mixture[env.reset(seed=seed)[1]["member"]].name for seed in SEEDS}
    assert len(set(drawn.values())) > 1  # the seeds tell a wrong member apart
    mix = [r for r in records(scored) if r["scenario"] == "train-mix"]
    sizes = {r["policy"]: r["batch_size"] for r in mix}
    assert sizes == {"dsc": len(SEEDS), f"{HERE}:JointDamping": 1}  # the batched and the one-by-one path
    assert sorted((r["policy"], r["seed"], r["member"]) for r in mix) == sorted(
        (policy, seed, member) for policy in sizes for seed, member in drawn.items()
    )
    data = json.loads((scored / "results.json").read_text())
    episodes = [e for e in data["episodes"] if e["scenario"] == "train-mix"]
    assert sorted((e["policy"], e["seed"], e["member"]) for e in episodes) == sorted(
        (r["policy"], r["seed"], r["member"]) for r in mix
    )
    with open(scored / "results.csv") as f:
        rows = [row for row in csv.DictReader(f) if row["scenario"] == "train-mix"]
    assert sorted((row["policy"], int(row["seed"]), row["member"]) for row in rows) == sorted(
        (r["policy"], r["seed"], r["member"]) for r in mix
    )


def test_other_scenarios_records_have_no_member(scored):
    plain = [r for r in records(scored) if r["scenario"] == "uncertain"]
    assert len(plain) == 2 * len(SEEDS) and not any("member" in r for r in plain)
    data = json.loads((scored / "results.json").read_text())
    assert not any("member" in e for e in data["episodes"] if e["scenario"] == "uncertain")
    with open(scored / "results.csv") as f:
        assert {row["member"] for row in csv.DictReader(f) if row["scenario"] == "uncertain"} == {""}


def test_a_record_without_member_is_whole_and_a_non_string_member_is_not(scored):
    policies = [resolve_policy("dsc"), resolve_policy(f"{HERE}:JointDamping")]
    tasks = plan(
        policies, [load_scenario("uncertain"), load_scenario(TRAIN_MIX)], list(SEEDS), scored, float(DURATION)
    )[0]
    assert {task.stored()[0] for task in tasks} == {"done"}
    task = next(t for t in tasks if t.scenario == "train-mix")
    text = task.record_path.read_bytes()
    record = json.loads(text)
    try:
        for member in (7, None, ["paper"]):
            task.record_path.write_text(json.dumps({**record, "member": member}))
            assert task.stored() == ("unreadable", None), member
        del record["member"]  # as records were written before they had one
        task.record_path.write_text(json.dumps(record))
        assert task.stored() == ("done", StoredEpisode.from_json(record))
        assert task.stored()[1].member is None and StoredEpisode.from_json(json.loads(text)).member is not None
    finally:
        task.record_path.write_bytes(text)  # the module's other tests read it
