"""The shipped ``computed-torque-scheduled`` (baselines/computed-torque-scheduled/README.md): computed
torque with a two-phase gain schedule, its six parameters tuned by ``ffarm tune`` within the energy
budget. Why a schedule pays: with constant gains, the start's transient takes most of the energy and
most of ``p_pos``, so the gains that keep it within the budget leave a tracking error for the rest of
the episode."""

from __future__ import annotations

import json
import tomllib

import numpy as np
import pytest

from ffarm.control import load_baseline_config
from ffarm.environments.registration import load_scenario
from ffarm.evaluation.batched import run_episodes
from ffarm.evaluation.metrics import episode_metrics
from ffarm.files import data_dir
from ffarm.policies.sources import resolve_policy

NAME, CONSTANT = "computed-torque-scheduled", "computed-torque-tuned"
SEEDS = range(20000, 20016)  # validation seeds


def test_the_policy_is_the_best_trial_of_its_study_over_the_searched_space() -> None:
    folder = data_dir("baselines") / NAME
    options = tomllib.loads((folder / "policy.toml").read_text())["options"]
    study = json.loads((folder / "tune.json").read_text())
    searched = load_baseline_config(folder / f"{NAME}.toml").search
    assert set(searched) == set(study["best"]["parameters"]) >= {"kp_late_factor", "kd_late_factor", "t_switch"}
    assert {key: options[key] for key in searched} == study["best"]["parameters"]
    assert options["kp_late_factor"] > 1.0  # the tuned gains do change at t_switch


def test_with_constant_gains_the_start_takes_most_of_the_energy_and_of_p_pos() -> None:
    """Measured over seeds 20000-20009: 93% of the energy and 76% of p_pos in the first second, the
    first two periods at the full voltage; the schedule's gentle torque loop starts at 119 V."""
    kwargs = load_scenario("tumbling").kwargs
    (constant,), (scheduled,) = (run_episodes(resolve_policy(name).build, kwargs, [20000]) for name in (CONSTANT, NAME))
    s = constant.signals
    first = round(1.0 / s.dt)
    energy = np.sum(s.voltage**2, axis=1)
    assert energy[:first].sum() > 0.85 * energy.sum()
    assert s.position_error[:first].sum() > 0.7 * s.position_error[:-1].sum()
    assert s.saturated[:2].any(axis=1).all()
    assert np.abs(scheduled.signals.voltage[:2]).max() < 0.5 * s.voltage_bound


@pytest.mark.parametrize("scenario", ["paper-spread", "tumbling"])
def test_it_tracks_better_than_the_constant_gains_within_the_budget(scenario: str) -> None:
    """Measured on these seeds: p_pos / computed-torque-tuned's 0.767-0.821 (paper-spread), 0.762-0.820
    (tumbling); median energy / the DSC's 1.56x and 1.86x (tumbling: 2.01x on the first four seeds alone)."""
    kwargs = load_scenario(scenario).kwargs
    scheduled, constant, dsc = (
        [episode_metrics(e.signals) for e in run_episodes(resolve_policy(name).build, kwargs, SEEDS)]
        for name in (NAME, CONSTANT, "dsc")
    )
    assert not any(m["failed"] for m in scheduled)
    ratios = np.array([a["p_pos"] / b["p_pos"] for a, b in zip(scheduled, constant)])
    assert np.all(ratios < 0.9), ratios
    energy = np.median([m["energy"] for m in scheduled]) / np.median([m["energy"] for m in dsc])
    assert energy < 2.0, energy
