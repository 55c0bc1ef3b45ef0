"""The shipped ``residual-observer`` (baselines/residual-observer/README.md): a PPO velocity residual
on ``dsc-observer`` trained observing positions only, the output-feedback track's learned row. On
validation episodes of ``no-velocity`` it tracks about 30% better than ``dsc-observer``, without a
failure; it runs only where the observation is positions-only (its network's input)."""

from __future__ import annotations

import tomllib

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")

from ffarm.control.policy import MissingObservation
from ffarm.environments.registration import load_scenario
from ffarm.evaluation.batched import run_episodes
from ffarm.evaluation.metrics import episode_metrics
from ffarm.evaluation.rollout import make_env
from ffarm.files import data_dir
from ffarm.policies.sources import resolve_policy

NAME, BASE = "residual-observer", "dsc-observer"
SEEDS = range(20000, 20006)  # validation seeds


def test_its_base_is_dsc_observer_and_it_trained_on_positions_only() -> None:
    folder = data_dir("baselines") / NAME
    residual = tomllib.loads((folder / "policy.toml").read_text())["wrappers"][0]["kwargs"]
    assert residual["base"] == BASE and residual["target"] == "velocity"
    assert '"observation": "positions"' in (folder / "metadata.json").read_text()


def test_on_no_velocity_it_tracks_better_than_dsc_observer_and_runs_nowhere_else() -> None:
    """Measured on these seeds: 0.667-0.726x dsc-observer's p_pos (test seeds 0-49: IQM 0.690)."""
    kwargs = load_scenario("no-velocity").kwargs
    runs = {name: run_episodes(resolve_policy(name).build, kwargs, SEEDS) for name in (NAME, BASE)}
    assert not any(episode.signals.failed for episode in runs[NAME])
    p_pos = {name: np.array([episode_metrics(e.signals)["p_pos"] for e in episodes]) for name, episodes in runs.items()}
    assert np.all(p_pos[NAME] / p_pos[BASE] < 0.75)  # issue 27's output-feedback target is 0.8
    with pytest.raises(MissingObservation):  # the full observation is another input: cannot run
        resolve_policy(NAME).build(make_env(load_scenario("uncertain").kwargs))
