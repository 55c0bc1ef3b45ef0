"""The named baselines: ``baselines/<name>.toml`` configs (controller, gains, options) and :func:`make_baseline`."""

from __future__ import annotations

import dataclasses
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ffarm.checks import known_keys
from ffarm.control.computed_torque import ComputedTorqueController, ComputedTorqueGains
from ffarm.control.dsc import DSCController, DSCGains, DSCOptions
from ffarm.control.policy import Policy, ZeroPolicy
from ffarm.physics.nominal import NominalModel
from ffarm.tasks.scenarios import data_dir

BASELINE_NAMES: tuple[str, ...] = ("dsc", "dsc-conventional", "dsc-no-nn", "computed-torque", "zero")
CONTROLLER_KINDS = ("dsc", "computed-torque", "zero")


@dataclass(frozen=True)
class BaselineConfig:
    """A parsed ``baselines/<name>.toml``: which controller, its gains and options."""

    name: str
    controller: str
    description: str
    gains: dict[str, Any]
    options: dict[str, Any]
    path: Path | None = None


def load_baseline_config(name_or_path: str | Path) -> BaselineConfig:
    """Read a shipped baseline by name (``"dsc"``) or a user's config file by ``.toml`` path."""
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
    known_keys(f"baseline config {path}", data, ("controller", "description", "gains", "options"))
    controller = data.get("controller")
    if controller not in CONTROLLER_KINDS:
        raise ValueError(f"baseline config {path}: controller must be one of {CONTROLLER_KINDS}, got {controller!r}")
    return BaselineConfig(path.stem, controller, data.get("description", ""), dict(data.get("gains", {})),
                          dict(data.get("options", {})), path)  # fmt: skip


def _field_names(cls: type) -> set[str]:
    return {f.name for f in dataclasses.fields(cls)}


def build_policy(config: BaselineConfig, model: NominalModel, n_envs: int = 1, **overrides: Any) -> Policy:
    """The policy a :class:`BaselineConfig` describes; ``overrides`` replace gains or options by name."""
    if config.controller == "zero":
        allowed: set[str] = set()
    elif config.controller == "dsc":
        allowed = _field_names(DSCGains) | _field_names(DSCOptions)
    else:
        allowed = _field_names(ComputedTorqueGains)
    unknown = (set(overrides) | set(config.gains) | set(config.options)) - allowed
    if unknown:
        raise ValueError(
            f"baseline {config.name!r} ({config.controller}) has no parameter(s) {sorted(unknown)}; "
            f"allowed: {', '.join(sorted(allowed)) or 'none'}"
        )
    merged = {**config.gains, **config.options, **overrides}
    if config.controller == "zero":
        return ZeroPolicy(model, n_envs)
    if config.controller == "dsc":
        gains = DSCGains(**{k: v for k, v in merged.items() if k in _field_names(DSCGains)})
        options = DSCOptions(**{k: v for k, v in merged.items() if k in _field_names(DSCOptions)})
        return DSCController(model, n_envs, gains, options)
    return ComputedTorqueController(model, n_envs, ComputedTorqueGains(**merged))


def make_baseline(name: str, model: NominalModel, n_envs: int = 1, **overrides: Any) -> Policy:
    """A named baseline of :data:`BASELINE_NAMES` for ``n_envs`` environments.

    ``model`` is ``env.unwrapped.nominal_model``; ``overrides`` replace the config's gains or
    options, e.g. ``make_baseline("dsc", model, k1=3.0)``. An unknown name or parameter
    raises ``ValueError`` listing what is available.
    """
    if name not in BASELINE_NAMES:
        raise ValueError(f"unknown baseline {name!r}; available: {', '.join(BASELINE_NAMES)}")
    return build_policy(load_baseline_config(name), model, n_envs, **overrides)
