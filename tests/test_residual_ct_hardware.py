"""The shipped ``residual-ct-hardware`` (baselines/residual-ct-hardware/README.md): a PPO velocity
residual on the hardware-tuned computed torque, trained on ``envs/train-hardware.toml``. On
validation episodes of ``realistic`` it is within the hardware target (below 0.75x the DSC) and
a little behind its own base: the learned part does not help there."""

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

NAME, BASE = "residual-ct-hardware", "computed-torque-tuned-hardware"
SEEDS = range(20000, 20006)  # validation seeds


def test_its_base_is_the_hardware_tuned_computed_torque_and_it_trained_on_the_hardware() -> None:
    folder = data_dir("baselines") / NAME
    residual = tomllib.loads((folder / "policy.toml").read_text())["wrappers"][0]["kwargs"]
    tuned = tomllib.loads((data_dir("baselines") / BASE / "policy.toml").read_text())["options"]
    assert residual["base"] == tuned.pop("controller") == "computed-torque"
    assert residual["base_kwargs"] == tuned
    assert '"scenario": "train-hardware"' in (folder / "metadata.json").read_text()
    members = load_scenario("envs/train-hardware.toml").make().unwrapped._sim.batches
    realistic = load_scenario("realistic").kwargs
    for member in members:  # every member runs realistic's drive and sensors
        for key in ("max_voltage", "current_limit", "encoder_resolution", "measurement_delay", "obs_noise"):
            assert getattr(member.config, key) == realistic[key], key


def test_on_realistic_it_is_within_the_hardware_target_but_behind_its_base() -> None:
    """Measured on these seeds: 0.56-0.78x the DSC's p_pos (mean 0.65), 0.998-1.08x its base's (mean 1.02)."""
    kwargs = load_scenario("realistic").kwargs
    runs = {name: run_episodes(resolve_policy(name).build, kwargs, SEEDS) for name in (NAME, BASE, "dsc")}
    assert not any(episode.signals.failed for episode in runs[NAME])
    p_pos = {name: np.array([episode_metrics(e.signals)["p_pos"] for e in episodes]) for name, episodes in runs.items()}
    assert np.mean(p_pos[NAME] / p_pos["dsc"]) < 0.75  # issue 27's hardware target
    assert 1.0 < np.mean(p_pos[NAME] / p_pos[BASE]) < 1.05  # not better than its base
