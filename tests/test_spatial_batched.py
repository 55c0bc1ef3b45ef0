"""A spatial scenario's seeds as one batch on the vector env (``ffarm score``'s path) against the episodes run one
by one (:func:`ffarm.evaluation.spatial.spatial_rollout`): every sample, voltage, reward and metric, bit for bit."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

pytest.importorskip("mujoco", reason="the spatial extra is not installed (pip install ffarm[spatial])")

from ffarm.environments.registration import load_scenario
from ffarm.evaluation.batched import build_batched, run_episodes
from ffarm.evaluation.metrics import episode_metrics
from ffarm.evaluation.rollout import rollout
from ffarm.evaluation.spatial import spatial_rollout, spatial_rollout_batch
from ffarm.policies.sources import resolve_policy

SEEDS = [3, 40, 7]


def short(name: str, duration: float = 0.6) -> dict:
    """The scenario's arguments over ``duration`` s; a payload grasped half way."""
    kwargs = {**load_scenario(name).kwargs, "duration": duration}
    if "payload" in kwargs:
        kwargs["payload"] = {**kwargs["payload"], "capture_time": duration / 2}
    return kwargs


def assert_same(a, b, what: str) -> None:
    for field in dataclasses.fields(a):
        x, y = getattr(a, field.name), getattr(b, field.name)
        if isinstance(x, np.ndarray):
            assert x.dtype == np.asarray(y).dtype and np.array_equal(x, y), (what, field.name)
        else:
            assert x == y, (what, field.name, x, y)


@pytest.mark.parametrize(
    ("scenario", "policy"),
    [
        ("spatial-circle", "dsc"),
        ("spatial-figure8", "computed-torque"),
        ("spatial-uncertain", "transpose-jacobian"),
        ("spatial-tumbling", "dsc"),
        ("spatial-payload", "dsc"),
        ("spatial-payload", "computed-torque"),
    ],
)
def test_a_batch_is_the_episodes_one_by_one(scenario: str, policy: str) -> None:
    kwargs = short(scenario)
    build = resolve_policy(policy).build
    batched = build_batched(build, kwargs, len(SEEDS))
    assert batched is not None  # the spatial controllers take batches
    runs = spatial_rollout_batch(batched, kwargs, SEEDS)
    for seed, run in zip(SEEDS, runs):
        alone = spatial_rollout(build, kwargs, seed)
        assert_same(run, alone, f"{scenario} {policy} seed {seed}")  # samples, params, failure, bounds
        assert len(run.rewards) == 60 and not run.failed
    if "payload" in kwargs:  # the grasp happened in the batch: the velocities jumped, not the positions
        assert runs[0].params == spatial_rollout(build, kwargs, SEEDS[0]).params
    if kwargs.get("param_spread"):
        assert runs[0].params != runs[1].params
    # ffarm score's path: the same metrics
    episodes = run_episodes(build, kwargs, SEEDS)
    for seed, episode in zip(SEEDS, episodes):
        one = rollout(build, kwargs, seed)
        assert episode_metrics(episode.signals) == episode_metrics(one.signals)
        assert_same(episode.signals, one.signals, f"signals seed {seed}")


def test_rows_that_fail_stop_where_their_episode_ends() -> None:
    """A tight tracking bound and a large start offset: some rows terminate early, the others run on."""
    kwargs = {**short("spatial-circle", 1.0), "max_tracking_error": 0.3, "joint_angle_noise": 0.4}
    seeds = list(range(20_000, 20_008))
    build = resolve_policy("transpose-jacobian").build
    runs = spatial_rollout_batch(build_batched(build, kwargs, len(seeds)), kwargs, seeds)
    lengths = {len(run.rewards) for run in runs}
    assert any(run.failed for run in runs) and any(not run.failed for run in runs), lengths
    for seed, run in zip(seeds, runs):
        alone = spatial_rollout(build, kwargs, seed)
        assert_same(run, alone, f"seed {seed}")
        assert len(run.qpos) == len(run.rewards) + 1


class OneRow:
    """A user's policy that takes one observation only: it keeps the one-by-one path."""

    def predict(self, obs, state=None, episode_start=None, deterministic=True):
        assert obs["time"].shape == (1,)
        return np.zeros(7, dtype=np.float32), None


def test_a_single_observation_policy_runs_one_by_one() -> None:
    kwargs = short("spatial-circle", 0.2)
    build = lambda env: (OneRow(), env)  # noqa: E731
    assert build_batched(build, kwargs, 2) is None
    episodes = run_episodes(build, kwargs, [1, 2])
    assert [len(e.signals.rewards) for e in episodes] == [20, 20]
