"""Fixtures shared by several test modules."""

from __future__ import annotations

import json
import os

import pytest

# MuJoCo picks its OpenGL backend when first imported, by any test module of a worker (Reacher-v5 in
# test_bench.py, the spatial plant): headless, only EGL gives FreeFloatingArm3D-v0 its rgb_array frames.
if not os.environ.get("MUJOCO_GL") and not os.environ.get("DISPLAY"):
    os.environ["MUJOCO_GL"] = "egl"


@pytest.fixture(scope="module")
def ray_module():
    """A local 2-CPU Ray for the module's tests (mark them ``xdist_group("ray")``), shut down after."""
    ray = pytest.importorskip("ray")
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False, configure_logging=False)
    yield ray
    ray.shutdown()


@pytest.fixture(scope="session")
def shipped():
    """The shipped leaderboard's run, ``baselines/leaderboard/results.json`` (test seeds 0-49), a
    :class:`~ffarm.scoring.result.ScoreResult` (imported here: ffarm only after MUJOCO_GL is set)."""
    from ffarm.files import data_dir
    from ffarm.scoring.result import ScoreResult

    return ScoreResult.from_json(json.loads((data_dir("baselines") / "leaderboard" / "results.json").read_text()))
