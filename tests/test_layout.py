"""The package's shape: layers import only downward, no import cycle, small documented modules,
and one observation layout shared by the kernels and the environments.

The same layer check from a shell: ``lint-imports`` (its contract is in ``pyproject.toml``).
"""

from __future__ import annotations

import ast
import re
import tomllib
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

import ffarm
from ffarm.physics import layout, plant

grimp = pytest.importorskip("grimp")
importlinter_cli = pytest.importorskip("importlinter.cli")

PACKAGE = Path(ffarm.__file__).resolve().parent
PYPROJECT = PACKAGE.parents[1] / "pyproject.toml"
MAX_LINES = 500


def test_layers_import_only_downward():
    assert PYPROJECT.is_file(), "run the tests from a source checkout"
    assert importlinter_cli.lint_imports(config_filename=str(PYPROJECT), no_cache=True, no_logo=True) == 0


def test_no_import_cycle():
    graph = grimp.build_graph("ffarm")
    cycles = []
    for module in sorted(graph.modules):
        for imported in graph.find_modules_directly_imported_by(module):
            back = graph.find_shortest_chain(importer=imported, imported=module)
            if back is not None:
                cycles.append((module, *back))
    assert cycles == [], f"import cycles: {cycles}"


def _layer(module: str, layers: list[list[str]]) -> int:
    """The index of ``module``'s layer in the contract (0: the top)."""
    top = ".".join(module.split(".")[:2])
    return next(k for k, layer in enumerate(layers) if top in layer)


def test_no_module_names_a_module_of_a_higher_layer():
    """What the layer contract cannot see: a module named in a string (an entry point, ``pkgutil.resolve_name``,
    ``importlib.import_module``) is on the naming module's layer or below."""
    contract = tomllib.loads(PYPROJECT.read_text())["tool"]["importlinter"]["contracts"][0]
    layers = [[name.strip() for name in entry.split("|")] for entry in contract["layers"]]
    named = re.compile(r"^(ffarm(?:\.\w+)+)(?::[\w.]+)?$")
    upward = []
    for path in _modules():
        importer = ".".join(("ffarm", *path.relative_to(PACKAGE).with_suffix("").parts))
        for node in ast.walk(ast.parse(path.read_text())):
            match = named.match(node.value) if isinstance(node, ast.Constant) and isinstance(node.value, str) else None
            if match and _layer(match[1], layers) < _layer(importer, layers):
                upward.append(f"{importer} names {node.value}")
    assert upward == []
    assert _layer("ffarm.environments.config", layers) < _layer("ffarm.tasks.trajectories", layers)


def _modules() -> list[Path]:
    return sorted(PACKAGE.rglob("*.py"))


@pytest.mark.parametrize("path", _modules(), ids=lambda p: p.relative_to(PACKAGE).as_posix())
def test_every_module_is_small_and_says_what_it_is_for(path: Path):
    source = path.read_text()
    assert len(source.splitlines()) <= MAX_LINES
    docstring = ast.get_docstring(ast.parse(source))
    assert docstring and len(docstring.split()) >= 4, "a module begins with a docstring that says what it is for"


def test_environment_reads_the_kernels_rows_through_the_one_layout():
    """Each key of the Dict observation holds the quantity the layout names, from the true state."""
    env = gym.make("FreeFloatingArm-v0").unwrapped
    env.reset(seed=0)
    for _ in range(3):
        obs, _, _, _, info = env.step(np.array([0.3, -0.2], dtype=np.float32))
    assert list(obs) == list(layout.OBSERVATION_KEYS)
    assert sum(layout.OBSERVATION_KEYS.values()) == layout.OBS_SIZE
    s, robot, motor = env.state, env.plant_params.robot, env.plant_params.motor
    np.testing.assert_allclose(obs["ee_pos"], plant.ee_position(robot, s[:5]), rtol=1e-12)
    np.testing.assert_allclose(obs["ee_vel"], plant.ee_velocity(robot, s[:5], s[5:10]), rtol=1e-12, atol=1e-15)
    np.testing.assert_array_equal(obs["base_pose"], s[0:3])
    np.testing.assert_array_equal(obs["base_vel"], s[5:8])
    np.testing.assert_array_equal(obs["joint_pos"], s[3:5])
    np.testing.assert_array_equal(obs["joint_vel"], s[8:10])
    np.testing.assert_allclose(obs["torque"], plant.torque(motor, s[10:12]), rtol=1e-12)
    np.testing.assert_allclose(obs["target_pos"], env.trajectory(0.03)[0], rtol=1e-12)
    assert obs["time"][0] == pytest.approx(0.03)
    assert info["tracking_error"] == pytest.approx(np.linalg.norm(obs["ee_pos"] - obs["target_pos"]), rel=1e-12)
    assert info["voltage"] == pytest.approx(np.array([0.3, -0.2]) * env.max_voltage, rel=1e-6)


@pytest.mark.parametrize("old", ["ffarm.controllers", "ffarm.wrappers", "ffarm.sb3"])
def test_the_flat_layout_aliases_are_gone_in_0_5(old):
    """ffarm 0.1's aliases warned for three releases and were removed in 0.5.0 (CHANGELOG.md)."""
    import importlib

    with pytest.raises(ModuleNotFoundError):
        importlib.import_module(old)
