"""Scenario specs: one TOML file per registered environment id, in the repository's ``envs/``.

A spec names the environment id it registers, a short description, and the keyword
arguments of :class:`ffarm.environments.arm.FreeFloatingArmEnv` (plant, nominal model, trajectory, initial
state, disturbance, horizon, ...). ``load_scenario`` accepts a shipped scenario's name
(``"paper"``) or the path of a user's own spec file.
"""

from __future__ import annotations

import tomllib
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

import gymnasium as gym

ENTRY_POINT = "ffarm.environments.arm:FreeFloatingArmEnv"
VECTOR_ENTRY_POINT = "ffarm.environments.vector:FreeFloatingArmVectorEnv"


def data_dir(name: str) -> Path:
    """A data folder shipped with ffarm (``envs`` or ``baselines``).

    A built wheel carries them inside the package (``ffarm/_data``); an editable install or a
    source checkout reads them from the repository's top level.
    """
    packaged = Path(str(resources.files("ffarm"))) / "_data" / name
    if packaged.is_dir():
        return packaged
    checkout = Path(__file__).resolve().parents[3] / name
    if checkout.is_dir():
        return checkout
    raise FileNotFoundError(f"ffarm's {name}/ folder is missing: looked in {packaged} and {checkout}")


@dataclass(frozen=True)
class Scenario:
    """A parsed spec: ``name`` (file stem), ``id`` (Gymnasium id), ``description``, ``kwargs``."""

    name: str
    id: str
    description: str
    kwargs: dict[str, Any] = field(default_factory=dict)
    path: Path | None = None

    def make(self, **overrides: Any) -> gym.Env:
        """``gym.make`` this scenario (with Gymnasium's default wrappers); ``overrides`` replace
        spec arguments. Works for unregistered user specs too."""
        return gym.make(self.env_spec(), **overrides)

    def env_spec(self) -> gym.envs.registration.EnvSpec:
        return gym.envs.registration.EnvSpec(id=self.id or f"ffarm-{self.name}-v0", entry_point=ENTRY_POINT, kwargs=self.kwargs)


def _parse(path: Path) -> Scenario:
    try:
        data = tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as err:
        raise ValueError(f"scenario spec {path} is not valid TOML: {err}") from err
    unknown = set(data) - {"id", "description", "env"}
    if unknown:
        raise ValueError(f"scenario spec {path}: unknown top-level keys {sorted(unknown)}; allowed: id, description, env")
    if not isinstance(data.get("env", {}), dict):
        raise ValueError(f"scenario spec {path}: [env] must be a table of environment arguments")
    return Scenario(path.stem, data.get("id", ""), data.get("description", ""), data.get("env", {}), path)


def scenario_names() -> list[str]:
    """Names of the shipped scenarios."""
    return sorted(p.stem for p in data_dir("envs").glob("*.toml"))


def load_scenario(name_or_path: str | Path) -> Scenario:
    """A shipped scenario by name, or a spec file by path (anything ending in ``.toml``)."""
    path = Path(name_or_path)
    if path.suffix == ".toml":
        if not path.is_file():
            raise FileNotFoundError(f"scenario spec file {path} does not exist")
        return _parse(path)
    shipped = data_dir("envs") / f"{name_or_path}.toml"
    if not shipped.is_file():
        raise ValueError(f"unknown scenario {str(name_or_path)!r}; available: {', '.join(scenario_names())} or a .toml path")
    return _parse(shipped)


def register_all() -> None:
    """Register every shipped scenario's id with Gymnasium (idempotent), with its native vector env.

    ``gym.make_vec(id, num_envs=N)`` then builds :class:`ffarm.environments.vector.FreeFloatingArmVectorEnv`.
    """
    for name in scenario_names():
        scenario = load_scenario(name)
        if scenario.id and scenario.id not in gym.registry:
            gym.register(id=scenario.id, entry_point=ENTRY_POINT, vector_entry_point=VECTOR_ENTRY_POINT,
                         kwargs=scenario.kwargs)
