"""The shipped ``residual-ct-scheduled`` (baselines/residual-ct-scheduled/README.md): residual-ct-weighted's
recipe on ``computed-torque-scheduled``. On validation episodes it tracks a few percent better than that
base and far better than the constant-gain ``computed-torque-tuned``: most of its lead is its base's."""

from __future__ import annotations

import tomllib

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")

from ffarm.environments.registration import load_scenario
from ffarm.evaluation.batched import run_episodes
from ffarm.evaluation.metrics import episode_metrics
from ffarm.files import data_dir
from ffarm.policies.sources import resolve_policy
from ffarm.scoring.compare import compare
from ffarm.scoring.records import Estimate
from ffarm.scoring.result import ScoreResult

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


def _against(result: ScoreResult, policy: str, reference: str) -> dict[str, Estimate]:
    """``ffarm compare baselines/leaderboard POLICY REFERENCE --track state``'s ratios, per scenario."""
    scenarios = result.leaderboard.board("state").track.scenarios
    return {s.scenario: s.ratio for s in compare(result, policy, reference, scenarios).scenarios}


@pytest.mark.parametrize(
    ("policy", "reference", "low", "high"),
    [(NAME, CONSTANT, 0.654, 0.807), (NAME, BASE, 0.924, 0.992), (BASE, CONSTANT, 0.661, 0.833)],
)
def test_the_readmes_paired_ratios_are_the_shipped_leaderboards(
    shipped: ScoreResult, policy: str, reference: str, low: float, high: float
) -> None:
    """README.md and the two folders' READMEs quote these ranges (test seeds 0-49): keep them in step."""
    ratios = [r.value for r in _against(shipped, policy, reference).values()]
    assert (round(min(ratios), 3), round(max(ratios), 3)) == (low, high)


@pytest.mark.parametrize("reference", [CONSTANT, BASE])
def test_the_folders_test_seed_table_is_ffarm_compares_output(shipped: ScoreResult, reference: str) -> None:
    readme = (data_dir("baselines") / NAME / "README.md").read_text()
    row = next(line for line in readme.splitlines() if line.startswith(f"| `{reference}` |"))
    ratios = _against(shipped, NAME, reference)
    shown = [f"{ratios[s].value:.3f} [{ratios[s].ci95[0]:.3f}, {ratios[s].ci95[1]:.3f}]" for s in STATE_TRACK]
    assert row == f"| `{reference}` | {' | '.join(shown)} |"
