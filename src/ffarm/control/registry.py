"""The named baselines: ``baselines/<name>.toml`` configs (controller, gains, options, search ranges) and :func:`make_baseline`.

A baseline config::

    controller = "dsc"              # a kind of CONTROLLERS
    description = "..."
    [gains]                         # fields of the kind's gain dataclass
    k1 = 1.0
    [options]                       # fields of its option dataclass, if any
    neural = true
    [search]                        # ranges `ffarm tune` searches (ffarm.tuning.space checks them)
    k1 = { low = 0.3, high = 10.0, log = true }
    [spatial.gains]                 # optional: the spatial controller of that name (FreeFloatingArm3D-v0) ...
    [spatial.search]                # ... and the ranges `ffarm tune` searches on spatial scenarios
    k1 = { low = 0.1, high = 10.0, log = true }

``load_baseline_config(name, robot="spatial")`` reads the ``[spatial]`` table: a config of the spatial
controller of that name (:data:`ffarm.control.spatial.SPATIAL_CONTROLLERS`, its gains dataclass's defaults
under ``[spatial.gains]``), whose :meth:`BaselineConfig.parameters` hold ``robot = "spatial"`` beside the
gains, so that :func:`configured_policy` builds it on the spatial robot (and refuses the planar one).

A tuned controller (``ffarm tune``'s output) is a ``policy.toml`` folder whose loader is
:func:`configured_policy`, with every parameter written out, so that it does not depend on the
shipped config it was tuned from.
"""

from __future__ import annotations

import dataclasses
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import gymnasium as gym

from ffarm.checks import known_keys
from ffarm.control.computed_torque import ComputedTorqueController, ComputedTorqueGains
from ffarm.control.dsc import DSCController, DSCGains, DSCOptions
from ffarm.control.observer import DSCObserverController, ObserverGains
from ffarm.control.policy import Policy, ZeroPolicy, other_robot
from ffarm.control.task_space import (
    ApproximateJacobianController,
    ApproximateJacobianGains,
    InverseJacobianController,
    InverseJacobianGains,
    TransposeJacobianController,
    TransposeJacobianGains,
)
from ffarm.environments.arm import FreeFloatingArmEnv
from ffarm.files import data_dir
from ffarm.physics.nominal import NominalModel

BASELINE_NAMES: tuple[str, ...] = (
    "dsc",
    "dsc-conventional",
    "dsc-no-nn",
    "computed-torque",
    "zero",
    "transpose-jacobian",
    "approximate-jacobian",
    "inverse-jacobian",
    "dsc-observer",
)


@dataclass(frozen=True)
class ControllerKind:
    """How a config's ``controller`` is built: ``policy(model, n_envs, *(cls(**fields) for cls in parameters))``."""

    policy: type  # a Policy on the planar robot; a SpatialPolicy (ffarm.control.spatial) on the spatial one
    parameters: tuple[type, ...] = ()  # dataclasses whose fields are the config's gains and options

    def names(self) -> set[str]:
        return {f.name for cls in self.parameters for f in dataclasses.fields(cls)}

    def defaults(self) -> dict[str, Any]:
        """Every parameter at its dataclass default."""
        return {name: value for cls in self.parameters for name, value in dataclasses.asdict(cls()).items()}


CONTROLLERS: dict[str, ControllerKind] = {
    "dsc": ControllerKind(DSCController, (DSCGains, DSCOptions)),
    "computed-torque": ControllerKind(ComputedTorqueController, (ComputedTorqueGains,)),
    "zero": ControllerKind(ZeroPolicy),
    "dsc-observer": ControllerKind(DSCObserverController, (DSCGains, DSCOptions, ObserverGains)),
    "transpose-jacobian": ControllerKind(TransposeJacobianController, (TransposeJacobianGains,)),
    "approximate-jacobian": ControllerKind(ApproximateJacobianController, (ApproximateJacobianGains,)),
    "inverse-jacobian": ControllerKind(InverseJacobianController, (InverseJacobianGains,)),
}
CONTROLLER_KINDS = tuple(CONTROLLERS)
ROBOTS = ("planar", "spatial")


def spatial_kind(controller: str) -> ControllerKind:
    """The spatial controller ``controller`` as a kind (its gains dataclass); the ``spatial`` extra's MuJoCo is imported."""
    from ffarm.control.spatial import SPATIAL_CONTROLLERS

    cls = SPATIAL_CONTROLLERS[controller]
    return ControllerKind(cls, (cls.gains_class,))


@dataclass(frozen=True)
class BaselineConfig:
    """A parsed ``baselines/<name>.toml``: which controller, its gains, options and search ranges."""

    name: str
    controller: str
    description: str
    gains: dict[str, Any]
    options: dict[str, Any]
    path: Path | None = None
    search: dict[str, Any] = dataclasses.field(default_factory=dict)  # parameter -> range table (ffarm.tuning.space)
    robot: str = "planar"  # or "spatial": the config's [spatial] table (module docstring)

    @property
    def kind(self) -> ControllerKind:
        return spatial_kind(self.controller) if self.robot == "spatial" else CONTROLLERS[self.controller]

    @property
    def search_table(self) -> str:
        """Where :attr:`search` is written in the config: ``[search]`` or ``[spatial.search]``."""
        return "[spatial.search]" if self.robot == "spatial" else "[search]"

    def parameters(self) -> dict[str, Any]:
        """Every parameter of the controller: the kind's defaults, then the config's gains and options (and
        ``robot = "spatial"`` for a spatial config: what :func:`configured_policy` builds it from)."""
        robot = {"robot": self.robot} if self.robot != "planar" else {}
        return {**self.kind.defaults(), **self.gains, **self.options, **robot}


def load_baseline_config(name_or_path: str | Path, robot: str = "planar") -> BaselineConfig:
    """Read a shipped baseline by name (``"dsc"``) or a user's config file by ``.toml`` path; ``robot="spatial"``:
    its ``[spatial]`` table, the spatial controller of that name (module docstring)."""
    if robot not in ROBOTS:
        raise ValueError(f"robot must be one of {ROBOTS}, got {robot!r}")
    path = Path(name_or_path)
    if path.suffix != ".toml":
        if name_or_path not in BASELINE_NAMES:
            raise ValueError(f"unknown baseline {name_or_path!r}; available: {', '.join(BASELINE_NAMES)}")
        path = data_dir("baselines") / f"{name_or_path}.toml"
    if not path.is_file():
        raise FileNotFoundError(f"baseline config {path} does not exist")
    try:
        data = tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as err:
        raise ValueError(f"baseline config {path} is not valid TOML: {err}") from err
    known_keys(f"baseline config {path}", data, ("controller", "description", "gains", "options", "search", "spatial"))
    controller = data.get("controller")
    if controller not in CONTROLLERS:
        raise ValueError(f"baseline config {path}: controller must be one of {CONTROLLER_KINDS}, got {controller!r}")
    table = data
    if robot == "spatial":
        from ffarm.control.spatial import SPATIAL_CONTROLLERS

        table = data.get("spatial", {})
        if controller not in SPATIAL_CONTROLLERS or not isinstance(table, dict) or not table:
            raise ValueError(
                f"baseline {path.stem!r} has no spatial version (a [spatial] table, for a controller of "
                f"FreeFloatingArm3D-v0); the baselines with one: {', '.join(sorted(SPATIAL_CONTROLLERS))}"
            )
        known_keys(f"baseline config {path}: [spatial]", table, ("gains", "search"))
    config = BaselineConfig(
        path.stem,
        controller,
        data.get("description", ""),
        dict(table.get("gains", {})),
        dict(table.get("options", {})) if robot == "planar" else {},
        path,
        dict(table.get("search", {})),
        robot,
    )
    _check_names(config, set(config.gains) | set(config.options))
    known_keys(f"baseline config {path}: {config.search_table}", config.search, config.kind.names())
    return config


def _check_names(config: BaselineConfig, names: set[str]) -> None:
    allowed = config.kind.names()
    unknown = names - allowed
    if unknown:
        raise ValueError(
            f"baseline {config.name!r} ({config.controller}) has no parameter(s) {sorted(unknown)}; "
            f"allowed: {', '.join(sorted(allowed)) or 'none'}"
        )


def build_policy(config: BaselineConfig, model: NominalModel, n_envs: int = 1, **overrides: Any) -> Policy:
    """The policy a :class:`BaselineConfig` describes; ``overrides`` replace gains or options by name."""
    _check_names(config, set(overrides))
    kind = CONTROLLERS[config.controller]
    merged = {**config.gains, **config.options, **overrides}
    fields = [{f.name: merged[f.name] for f in dataclasses.fields(cls) if f.name in merged} for cls in kind.parameters]
    return kind.policy(model, n_envs, *(cls(**values) for cls, values in zip(kind.parameters, fields)))


def make_baseline(name: str, model: NominalModel, n_envs: int = 1, **overrides: Any) -> Policy:
    """A named baseline of :data:`BASELINE_NAMES` for ``n_envs`` environments.

    ``model`` is ``env.unwrapped.nominal_model``; ``overrides`` replace the config's gains or
    options, e.g. ``make_baseline("dsc", model, k1=3.0)``. An unknown name or parameter
    raises ``ValueError`` listing what is available.
    """
    if name not in BASELINE_NAMES:
        raise ValueError(f"unknown baseline {name!r}; available: {', '.join(BASELINE_NAMES)}")
    return build_policy(load_baseline_config(name), model, n_envs, **overrides)


def configured_policy(
    env: gym.Env,
    directory: Path | None = None,
    *,
    controller: str,
    description: str = "",
    robot: str = "planar",
    **parameters: Any,
) -> Any:
    """A ``policy.toml`` factory: the ``controller`` kind with exactly ``parameters`` (its gains and options).

    ``ffarm tune`` writes its result as such a file (``loader = "ffarm.control:configured_policy"``,
    ``[options]`` holding ``controller`` and every parameter), so the tuned policy stays what
    was tuned when a shipped config changes. ``directory`` (the folder) is unused. ``robot = "spatial"``: the
    spatial controller of that name with these gains (:func:`ffarm.control.spatial.make_spatial_baseline`).
    On the other robot's environment it cannot run (:class:`MissingObservation`, scored as "cannot run").
    """
    if robot not in ROBOTS:
        raise ValueError(f"robot must be one of {ROBOTS}, got {robot!r}")
    if controller not in CONTROLLERS:
        raise ValueError(f"controller must be one of {CONTROLLER_KINDS}, got {controller!r}")
    core = env.unwrapped
    spatial = not isinstance(core, FreeFloatingArmEnv)  # FreeFloatingArm3D-v0
    if spatial != (robot == "spatial"):
        raise other_robot(f"configured {controller}", spatial=robot == "spatial")
    if spatial:
        from ffarm.control.spatial import make_spatial_baseline

        return make_spatial_baseline(controller, env, **parameters)
    config = BaselineConfig(f"configured {controller}", controller, description, {}, {})
    assert isinstance(core, FreeFloatingArmEnv)  # not spatial
    policy = build_policy(config, core.nominal_model, **parameters)
    policy.check_observation_space(env.observation_space)  # e.g. a DSC on a positions-only observation
    return policy
