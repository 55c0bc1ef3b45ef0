"""examples/behaviour_cloning.py: a clone of the DSC trained on its Minari dataset, then scored by ffarm score."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import numpy as np
import pytest

from ffarm import cli

pytest.importorskip("minari")
pytest.importorskip("jax", reason="Minari's DataCollector needs jax (minari[create], the data extra)")
pytest.importorskip("stable_baselines3")

EXAMPLE = Path(__file__).resolve().parents[1] / "examples" / "behaviour_cloning.py"


def _example():
    spec = importlib.util.spec_from_file_location("behaviour_cloning", EXAMPLE)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_the_clone_fits_the_dsc_and_ffarm_score_scores_it(tmp_path, capsys):
    example = _example()
    out = tmp_path / "bc"
    assert example.main(["--out", str(out), "--seeds", "10000-10002", "--duration", "1", "--epochs", "5"]) == 0
    x, y = example.samples(out / "datasets", "ffarm/uncertain/dsc-v0")
    assert x.shape == (300, 25) and y.shape == (300, 2)
    _, losses = example.clone(x, y, "uncertain", epochs=5)
    # better than the mean action: it learned the map
    assert losses[-1] < 0.5 * float(np.mean((y - y.mean(axis=0)) ** 2))
    assert losses[-1] < losses[0]
    args = [
        "score",
        "--policies",
        f"{out},dsc",
        "--scenarios",
        "uncertain",
        "--seeds",
        "0-1",
        "--duration",
        "1",
        "--out",
        str(tmp_path / "score"),
        "--no-progress",
        "--no-plots",
        "--no-report",
        "--workers",
        "1",
    ]
    assert cli.main(args) == 0
    results = json.loads((tmp_path / "score" / "results.json").read_text())
    clone = [e for e in results["episodes"] if e["policy"] != "dsc"]
    assert len(clone) == 2 and all(np.isfinite(e["metrics"]["p_pos"]) for e in clone)
