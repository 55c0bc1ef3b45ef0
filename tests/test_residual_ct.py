"""The shipped ``residual-ct`` (baselines/residual-ct/README.md): a PPO velocity residual on the tuned
computed torque. Its base is that row, with that row's gains, and on validation episodes it tracks
better than the row alone, by a few percent, not by the 10% issue 27 asked for."""

from __future__ import annotations

import tomllib

import pytest

pytest.importorskip("stable_baselines3")

from ffarm.environments.registration import load_scenario
from ffarm.evaluation.batched import run_episodes
from ffarm.evaluation.metrics import episode_metrics
from ffarm.files import data_dir
from ffarm.policies.sources import resolve_policy

BASE = "computed-torque-tuned"
SEEDS = range(20000, 20004)  # validation seeds


def test_its_base_is_the_tuned_computed_torque() -> None:
    residual = tomllib.loads((data_dir("baselines") / "residual-ct" / "policy.toml").read_text())["wrappers"][0]
    tuned = tomllib.loads((data_dir("baselines") / BASE / "policy.toml").read_text())["options"]
    assert residual["kwargs"]["base"] == tuned.pop("controller") == "computed-torque"
    assert residual["kwargs"]["base_kwargs"] == tuned
    assert residual["kwargs"]["target"] == "velocity" and residual["kwargs"]["fade_out"] == [3.0, 5.0]


@pytest.mark.parametrize("scenario", ["paper-spread", "tumbling"])
def test_it_tracks_better_than_its_base_but_not_by_ten_percent(scenario: str) -> None:
    """Measured on these seeds: p_pos / computed-torque-tuned's 0.948-0.954 on both (test seeds 0-49: 0.95)."""
    kwargs = load_scenario(scenario).kwargs
    learned, base = (run_episodes(resolve_policy(name).build, kwargs, SEEDS) for name in ("residual-ct", BASE))
    assert not any(episode.signals.failed for episode in learned)
    ratios = [episode_metrics(a.signals)["p_pos"] / episode_metrics(b.signals)["p_pos"] for a, b in zip(learned, base)]
    assert all(0.93 < r < 0.97 for r in ratios), ratios  # 10% better would be 0.90
