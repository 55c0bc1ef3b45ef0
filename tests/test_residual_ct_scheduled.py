"""The shipped ``residual-ct-scheduled`` (baselines/residual-ct-scheduled/README.md): residual-ct-weighted's
recipe on ``computed-torque-scheduled``. On validation episodes it tracks a few percent better than that
base and far better than the constant-gain ``computed-torque-tuned``: most of its lead is its base's."""

from __future__ import annotations

import json
import tomllib

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")

from ffarm.environments.registration import load_scenario
from ffarm.evaluation.batched import run_episodes
from ffarm.evaluation.metrics import episode_metrics
from ffarm.evaluation.statistics import iqm
from ffarm.files import data_dir
from ffarm.policies.sources import resolve_policy

NAME, BASE, CONSTANT = "residual-ct-scheduled", "computed-torque-scheduled", "computed-torque-tuned"
SEEDS = range(20000, 20004)  # validation seeds
STATE_TRACK = ("paper-spread", "paper-disturbed", "uncertain", "tumbling", "figure8", "payload")


def test_its_base_is_the_scheduled_computed_torque_and_its_recipe_residual_ct_weighted() -> None:
    def residual(name: str) -> dict:
        return tomllib.loads((data_dir("baselines") / name / "policy.toml").read_text())["wrappers"][0]["kwargs"]

    mine, weighted = residual(NAME), residual("residual-ct-weighted")
    scheduled = tomllib.loads((data_dir("baselines") / BASE / "policy.toml").read_text())["options"]
    assert mine.pop("base_kwargs") == {k: v for k, v in scheduled.items() if k != "controller"}
    weighted.pop("base_kwargs")
    assert mine == weighted
    assert '"scenario": "train-mix-hard"' in (data_dir("baselines") / NAME / "metadata.json").read_text()


def test_it_beats_its_base_by_a_little_and_the_constant_gains_by_much_more() -> None:
    """Measured on these seeds of paper-spread: p_pos / computed-torque-scheduled's 0.927-0.937,
    / computed-torque-tuned's 0.731-0.744."""
    kwargs = load_scenario("paper-spread").kwargs
    learned, base, constant = (
        [episode_metrics(e.signals)["p_pos"] for e in run_episodes(resolve_policy(name).build, kwargs, SEEDS)]
        for name in (NAME, BASE, CONSTANT)
    )
    to_base, to_constant = np.divide(learned, base), np.divide(learned, constant)
    assert np.all((to_base > 0.85) & (to_base < 1.0)), to_base
    assert np.all(to_constant < 0.8), to_constant


def _paired_iqms(policy: str, reference: str) -> dict[str, float]:
    """Per state-track scenario, the IQM over the shipped leaderboard's test seeds of ``p_pos`` over
    ``reference``'s on the same seed."""
    episodes = json.loads((data_dir("baselines") / "leaderboard" / "results.json").read_text())["episodes"]
    p_pos = {(e["policy"], e["scenario"], e["seed"]): e["metrics"]["p_pos"] for e in episodes}
    return {
        scenario: iqm([p_pos[policy, scenario, seed] / p_pos[reference, scenario, seed] for seed in range(50)])
        for scenario in STATE_TRACK
    }


@pytest.mark.parametrize(
    ("policy", "reference", "low", "high"),
    [(NAME, CONSTANT, 0.654, 0.807), (NAME, BASE, 0.924, 0.992), (BASE, CONSTANT, 0.661, 0.833)],
)
def test_the_readmes_paired_ratios_are_the_shipped_leaderboards(
    policy: str, reference: str, low: float, high: float
) -> None:
    """README.md and the two folders' READMEs quote these ranges (test seeds 0-49): keep them in step."""
    ratios = _paired_iqms(policy, reference).values()
    assert (round(min(ratios), 3), round(max(ratios), 3)) == (low, high)
