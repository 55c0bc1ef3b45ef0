"""The shipped ``ppo-scratch-budget`` (baselines/ppo-scratch-budget/README.md): PPO from scratch, the
whole voltage, trained on ``train-mix`` with 30-s episodes and the voltage charged 4 times. Issue 27's
item 4: within the state track's energy budget (2x the DSC's median energy) and without a failure,
``tumbling`` included, where ``ppo-scratch`` fails every episode; it tracks several times worse than
the DSC (the price of that budget, its README)."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")

from ffarm.environments.registration import load_scenario
from ffarm.evaluation.batched import run_episodes
from ffarm.evaluation.metrics import episode_metrics
from ffarm.policies.sources import resolve_policy

NAME = "ppo-scratch-budget"
SEEDS = range(20000, 20004)  # validation seeds


@pytest.mark.parametrize("scenario", ["tumbling", "uncertain"])
def test_within_the_energy_budget_without_a_failure_where_ppo_scratch_fails_or_spends_more(scenario: str) -> None:
    kwargs = load_scenario(scenario).kwargs
    runs = {name: run_episodes(resolve_policy(name).build, kwargs, SEEDS) for name in (NAME, "dsc", "ppo-scratch")}
    metrics = {name: [episode_metrics(e.signals) for e in episodes] for name, episodes in runs.items()}
    energy = {name: np.median([m["energy"] for m in rows]) for name, rows in metrics.items()}
    assert not any(e.signals.failed for e in runs[NAME])
    assert energy[NAME] <= 2.0 * energy["dsc"]  # the state track's budget
    # ppo-scratch, on the same seeds: fails tumbling, and spends over the budget on uncertain
    assert any(e.signals.failed for e in runs["ppo-scratch"]) or energy["ppo-scratch"] > 2.0 * energy["dsc"]
    # the price: it tracks worse than the DSC on every seed
    p_pos = {name: np.array([m["p_pos"] for m in rows]) for name, rows in metrics.items()}
    assert np.all(p_pos[NAME] > p_pos["dsc"])
