"""``ffarm tune`` on the spatial suite: a baseline's ``[spatial]`` table, the spatial controller of that name."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("mujoco", reason="the spatial extra is not installed (pip install ffarm[spatial])")
pytest.importorskip("optuna")

from ffarm import cli
from ffarm.control import load_baseline_config
from ffarm.control.spatial import SPATIAL_CONTROLLERS, make_spatial_baseline
from ffarm.environments.registration import load_scenario
from ffarm.evaluation.batched import run_episodes
from ffarm.evaluation.metrics import episode_metrics
from ffarm.policies.sources import resolve_policy


@pytest.mark.parametrize("name", ["dsc", "computed-torque", "transpose-jacobian"])
def test_a_spatial_config_is_the_spatial_controller_at_its_defaults(name: str) -> None:
    config = load_baseline_config(name, robot="spatial")
    gains = SPATIAL_CONTROLLERS[name].gains_class
    assert config.parameters() == {**dataclasses.asdict(gains()), "robot": "spatial"}
    assert config.search and set(config.search) <= {f.name for f in dataclasses.fields(gains)}
    for key, table in config.search.items():  # trial 0 (the untuned controller) lies in the space
        assert table["low"] < config.parameters()[key] < table["high"], key


@pytest.mark.parametrize("name", ["zero", "dsc-observer", "dsc-no-nn"])
def test_a_baseline_without_a_spatial_version_is_a_clear_error(name: str) -> None:
    with pytest.raises(ValueError, match=rf"baseline '{name}' has no spatial version.*computed-torque, dsc"):
        load_baseline_config(name, robot="spatial")


def test_ffarm_tune_on_spatial_scenarios_writes_a_spatial_policy(tmp_path: Path, capsys) -> None:
    """A short study of the spatial computed torque: its folder holds the best trial's gains with robot = "spatial";
    ``ffarm score`` runs it on the spatial robot as the controller with those gains (the same episodes), and scores
    it "cannot run" on the planar one."""
    out = tmp_path / "ct"
    argv = ["tune", "computed-torque", "--scenario", "spatial-circle", "--trials", "3", "--seeds", "10000-10001"]
    argv += ["--validation-seeds", "20000-20001", "--duration", "0.3", "--out", str(out), "--no-progress", "--no-plots"]
    assert cli.main(argv) == 0
    summary = json.loads((out / "tune.json").read_text())
    parameters = summary["parameters"]
    assert parameters["robot"] == "spatial" and set(parameters) - {"robot"} == {
        f.name for f in dataclasses.fields(SPATIAL_CONTROLLERS["computed-torque"].gains_class)
    }
    assert 'robot = "spatial"' in (out / "policy.toml").read_text()
    kwargs = {**load_scenario("spatial-circle").kwargs, "duration": 0.3}
    tuned = run_episodes(resolve_policy(str(out)).build, kwargs, [0, 1])
    gains = {k: v for k, v in parameters.items() if k != "robot"}
    own = run_episodes(lambda env: (make_spatial_baseline("computed-torque", env, **gains), env), kwargs, [0, 1])
    for a, b in zip(tuned, own):
        assert np.array_equal(a.signals.voltage, b.signals.voltage) and not a.signals.failed
    planar = {**load_scenario("uncertain").kwargs, "duration": 0.2}
    (episode,) = run_episodes(resolve_policy(str(out)).build, planar, [0])
    assert episode.signals.failed and episode.signals.termination_reason.startswith("cannot run: configured")
    assert episode_metrics(episode.signals)["failed"]


def test_one_study_tunes_one_robot(tmp_path: Path, capsys) -> None:
    argv = ["tune", "dsc", "--scenario", "spatial-circle,uncertain", "--trials", "1", "--out", str(tmp_path / "x")]
    assert cli.main(argv) == 2
    assert (
        "one study tunes one robot's controller; spatial spatial-circle with planar uncertain"
        in capsys.readouterr().err
    )
