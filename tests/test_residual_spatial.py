"""The shipped ``residual-spatial`` (baselines/residual-spatial/README.md): a PPO velocity residual on the spatial
DSC, trained on ``spatial-uncertain``. On validation episodes of the spatial scenarios it runs batched, fails
nothing, stays within the energy budget and tracks worse than its base: the learned part does not help there."""

from __future__ import annotations

import tomllib

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")
pytest.importorskip("mujoco", reason="the spatial extra is not installed (pip install ffarm[spatial])")

from ffarm.environments.registration import load_scenario
from ffarm.evaluation.batched import build_batched, run_episodes
from ffarm.evaluation.metrics import episode_metrics
from ffarm.files import data_dir
from ffarm.learning.spatial import SpatialResidualAgent
from ffarm.policies.sources import resolve_policy

NAME = "residual-spatial"
SEEDS = range(20000, 20004)  # validation seeds


def test_it_is_the_shipped_tables_velocity_residual_trained_on_spatial_uncertain() -> None:
    folder = data_dir("baselines") / NAME
    residual = tomllib.loads((folder / "policy.toml").read_text())["wrappers"][0]
    assert residual["target"] == "ffarm.learning.spatial:SpatialResidualWrapper"
    assert residual["kwargs"] == {
        "base": "dsc",
        "target": "velocity",
        "scale": 0.2,
        "include_base_action": False,
        "include_time": True,
        "fade_out": [3.0, 5.0],
    }
    assert '"scenario": "spatial-uncertain"' in (folder / "metadata.json").read_text()


@pytest.mark.parametrize("scenario", ["spatial-uncertain", "spatial-figure8"])
def test_on_validation_seeds_it_is_behind_its_base_within_the_budget(scenario: str) -> None:
    """Measured on these seeds: 1.10-1.14x the DSC's p_pos on spatial-uncertain, 1.26-1.32x on spatial-figure8,
    1.03-1.08x its energy."""
    kwargs = load_scenario(scenario).kwargs
    source = resolve_policy(NAME)
    assert isinstance(build_batched(source.build, kwargs, len(SEEDS)), SpatialResidualAgent)  # one batch, as scored
    runs = {name: run_episodes(resolve_policy(name).build, kwargs, SEEDS) for name in (NAME, "dsc")}
    assert not any(episode.signals.failed for episode in runs[NAME])
    metrics = {name: [episode_metrics(e.signals) for e in episodes] for name, episodes in runs.items()}
    ratio = lambda key: np.array([m[key] for m in metrics[NAME]]) / [m[key] for m in metrics["dsc"]]  # noqa: E731
    assert 1.0 < np.mean(ratio("p_pos")) < 1.5  # worse than the DSC it corrects
    assert np.median(ratio("energy")) < 2.0  # the spatial track's budget
