"""Scenario registration: one TOML spec per registered environment id, in the repository's ``envs/``
(the role of Gymnasium's ``envs/registration.py``).

A spec names the environment id it registers, a short description, and the keyword
arguments of :class:`ffarm.environments.arm.FreeFloatingArmEnv` (plant, nominal model, trajectory, initial
state, disturbance, horizon, ...). ``load_scenario`` accepts a shipped scenario's name
(``"paper"``) or the path of a user's own spec file, and checks it as it reads it: UTF-8
TOML, known keys, and ``[env]`` arguments the environment accepts (its limits:
:class:`ffarm.environments.config.EnvConfig`), each error naming the file and the key.
Every shipped scenario is registered with ``max_episode_steps = round(duration / dt)``.

For the leaderboard a spec may also say ``track`` (one of :data:`TRACKS`; without it the
scenario is placed by what it observes and drives, :mod:`ffarm.scoring.tracks`),
``ranked = false`` (scored and shown, in no aggregate: the paper's exact case) and
``reference`` (the policy its scores are normalised by, when not its track's).

## Spatial scenarios

A spec with ``track = "spatial"`` is one of ``FreeFloatingArm3D-v0``
(:class:`ffarm.environments.spatial.FreeFloatingArm3DEnv`, the ``spatial`` extra): its ``[env]``
holds that environment's arguments (:data:`SPATIAL_ARGUMENTS`; ``trajectory`` a table with
``kind`` = ``circle``, ``figure8`` or ``rotating``, :func:`ffarm.tasks.spatial.make_spatial_trajectory`),
checked as the file is read without MuJoCo (the keys, the trajectory, the payload and the
horizon; the rest when the environment is made), registered with its own id, entry point and vector entry point and
no mixture. Its arguments always hold ``n_joints`` (the loader adds the default, 7): that is how
the evaluation tells spatial arguments from planar ones (:func:`is_spatial_kwargs`). They are
outside :func:`scenario_names` (the planar suite): :func:`spatial_scenario_names`. ``ffarm score`` runs
both by default (:func:`suite_names`; the spatial ones only with the ``spatial`` extra installed).

## Mixtures

A spec with a ``[mixture]`` table is a distribution of tasks (the environment's ``mixture``
argument, :mod:`ffarm.environments.config`)::

    description = "..."
    training = true            # a training distribution: not in the default suite
    [env]                      # arguments common to every member (optional)
    joint_angle_noise = 0.1
    [[mixture.member]]
    scenario = "uncertain"     # a shipped scenario's name, or a spec path (relative to this file)
    weight = 2.0               # > 0; the member's probability is its share of the total
    name = "uncertain"         # optional: the scenario's name, else the member's index
    env = { base_spin = 0.1 }  # optional

A member's arguments are its scenario's ``[env]``, overridden by this spec's ``[env]``, overridden
by its own ``env``. :func:`load_scenario` resolves them into the environment's arguments, with
the settings every member shares (:data:`ffarm.environments.config.SHARED_KEYS`: ``dt``,
``duration``, ...) moved to the top level, and only those there. Being resolved, a mixture's
arguments hold every member's in full (a scoring run's fingerprint covers them); an argument
given over them (``gym.make``, :meth:`Scenario.make`, ``--duration``, ``--set env.KEY=...``)
reaches every member (:mod:`ffarm.environments.mixture`, Overrides).
``training = true`` keeps a spec out of :func:`scenario_names` (the default suite, the test
scenarios); it is still registered (``FreeFloatingArmTrainMix-v0``) and runs wherever a scenario does.
"""

from __future__ import annotations

import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import gymnasium as gym

from ffarm.checks import known_keys, number
from ffarm.environments.config import CONFIG_ARGUMENTS, MAX_STEPS, SHARED_KEYS, EnvConfig
from ffarm.files import data_dir
from ffarm.physics.payload import PayloadSpec
from ffarm.tasks.spatial import SPATIAL_DT, SPATIAL_DURATION, make_spatial_trajectory

# Through ffarm.environments.registered: an argument given over a mixture's reaches every member.
# By name, as Gymnasium's entry points are: registering loads neither numba nor the kernels.
ENTRY_POINT = "ffarm.environments.registered:make_env"
VECTOR_ENTRY_POINT = "ffarm.environments.registered:make_vector_env"
SPATIAL_ID = "FreeFloatingArm3D-v0"
SPATIAL_ENTRY_POINT = "ffarm.environments.spatial:FreeFloatingArm3DEnv"  # made with the spatial extra (MuJoCo)
SPATIAL_VECTOR_ENTRY_POINT = "ffarm.environments.spatial_vector:FreeFloatingArm3DVectorEnv"
TOP_KEYS = ("id", "description", "track", "ranked", "reference", "training", "env", "mixture")
# The leaderboard's tracks (ffarm.scoring.tracks): a spec may name its own; else its observation and drive place it.
TRACKS = ("state", "output-feedback", "hardware", "spatial")
SPATIAL_TRACK = "spatial"
# FreeFloatingArm3DEnv's arguments but render_mode (tests/test_spatial_suite.py keeps them the constructor's).
SPATIAL_ARGUMENTS = (
    "n_joints",
    "true_params",
    "nominal_params",
    "trajectory",
    "initial_joint_pos",
    "joint_angle_noise",
    "base_spin",
    "param_spread",
    "payload",
    "dt",
    "substeps",
    "max_voltage",
    "duration",
    "error_weight",
    "voltage_weight",
    "max_tracking_error",
    "max_rate",
    "max_current",
)
MEMBER_KEYS = ("scenario", "weight", "name", "env")


def env_config(kwargs: dict[str, Any]) -> EnvConfig:
    """The :class:`ffarm.environments.config.EnvConfig` of environment arguments (``render_mode`` aside)."""
    return EnvConfig(**{k: v for k, v in kwargs.items() if k != "render_mode"})


def spatial_steps(kwargs: Mapping[str, Any]) -> int:
    """Control periods of a spatial episode, ``round(duration / dt)`` of the arguments (the env's defaults)."""
    return round(kwargs.get("duration", SPATIAL_DURATION) / kwargs.get("dt", SPATIAL_DT))


def is_spatial_kwargs(kwargs: Mapping[str, Any]) -> bool:
    """Whether environment arguments are a spatial scenario's: they hold ``n_joints`` (the loader adds it;
    the planar environment has no such argument)."""
    return "n_joints" in kwargs


def episode_steps(kwargs: Mapping[str, Any]) -> int:
    """Control periods of an episode of either environment's arguments."""
    return spatial_steps(kwargs) if is_spatial_kwargs(kwargs) else env_config(dict(kwargs)).max_steps


def control_period(kwargs: Mapping[str, Any]) -> float:
    """The control period (s) of either environment's arguments."""
    return float(kwargs.get("dt", SPATIAL_DT)) if is_spatial_kwargs(kwargs) else env_config(dict(kwargs)).dt


def check_spatial_kwargs(env: dict[str, Any]) -> None:
    """The checks of a spatial spec's ``[env]`` that need no MuJoCo: known keys, the trajectory, the payload,
    the spread and the horizon (``ValueError`` naming the key)."""
    known_keys("[env]", env, SPATIAL_ARGUMENTS)
    if "trajectory" in env:
        make_spatial_trajectory(env["trajectory"])
    PayloadSpec.of(env.get("payload"))
    number("param_spread", env.get("param_spread", 0.0), low=0.0, high=0.5)
    for key in ("dt", "duration"):
        if key in env:
            number(key, env[key], low=0.0, low_open=True)
    steps = spatial_steps(env)
    if not 1 <= steps <= MAX_STEPS:
        raise ValueError(f"duration / dt must give 1 to {MAX_STEPS} control periods, got {steps}")


@dataclass(frozen=True)
class Scenario:
    """A parsed spec: ``name`` (file stem), ``id`` (Gymnasium id), ``description``, ``kwargs``,
    ``reference``: the policy the leaderboard normalises this scenario's scores by, when not its
    track's (a scenario the DSC cannot run, e.g. without velocity sensors, names another),
    ``training``: a training distribution, outside the default suite, ``track``: the leaderboard
    track the spec names (:data:`TRACKS`; ``None``: placed by what it observes and drives,
    :func:`ffarm.scoring.tracks.track_of`), and ``ranked``: whether its scores enter its track's
    aggregate (``ranked = false``: scored and shown beside the ranking, e.g. the paper's exact case)."""

    name: str
    id: str
    description: str
    kwargs: dict[str, Any] = field(default_factory=dict)
    path: Path | None = None
    reference: str | None = None
    training: bool = False
    track: str | None = None
    ranked: bool = True

    @property
    def spatial(self) -> bool:
        """Whether this is a ``FreeFloatingArm3D-v0`` scenario (``track = "spatial"``)."""
        return self.track == SPATIAL_TRACK

    @property
    def max_episode_steps(self) -> int:
        """Control periods of an episode, ``round(duration / dt)`` of the spec's arguments."""
        return spatial_steps(self.kwargs) if self.spatial else env_config(self.kwargs).max_steps

    def _steps(self, overrides: dict[str, Any]) -> int:
        kwargs = {**self.kwargs, **overrides}
        return spatial_steps(kwargs) if self.spatial else env_config(kwargs).max_steps

    def make(self, max_episode_steps: int | None = None, **overrides: Any) -> gym.Env:
        """``gym.make`` this scenario (with Gymnasium's default wrappers); ``overrides`` replace
        spec arguments. Works for unregistered user specs too. The ``TimeLimit`` follows the
        arguments' horizon (a ``duration`` or ``dt`` override included) unless
        ``max_episode_steps`` is given, so it truncates at the step the env does and
        ``TimeAwareObservation`` sees the right horizon."""
        if max_episode_steps is None:
            max_episode_steps = self._steps(overrides)
        return gym.make(self.env_spec(), max_episode_steps=max_episode_steps, **overrides)

    def members(self) -> list[Scenario]:
        """A mixture's members as scenarios of their own (the common arguments under each member's),
        or ``[]`` when this is not a mixture."""
        common = {k: v for k, v in self.kwargs.items() if k != "mixture"}
        return [
            Scenario(
                str(m.get("name", k)),
                "",
                f"member {k} of {self.name} (weight {m['weight']:g})",
                {**common, **{key: v for key, v in m.items() if key not in ("weight", "name")}},
                self.path,
                self.reference,
                track=self.track,
            )
            for k, m in enumerate(self.kwargs.get("mixture") or ())
        ]

    def env_spec(self) -> gym.envs.registration.EnvSpec:
        return gym.envs.registration.EnvSpec(
            id=self.id or f"ffarm-{self.name}-v0",
            entry_point=SPATIAL_ENTRY_POINT if self.spatial else ENTRY_POINT,
            kwargs=self.kwargs,
            max_episode_steps=self.max_episode_steps,
        )


_parsing: list[Path] = []  # the specs being read, outermost first: a mixture whose members lead back to one is refused


def _parse(path: Path) -> Scenario:
    if path.resolve() in _parsing:
        chain = " -> ".join(str(p) for p in [*_parsing[_parsing.index(path.resolve()) :], path.resolve()])
        raise ValueError(f"scenario spec {path}: its mixture members lead back to itself ({chain})")
    _parsing.append(path.resolve())
    try:
        return _parse_text(path)
    finally:
        _parsing.pop()


def _parse_text(path: Path) -> Scenario:
    try:
        text = path.read_bytes().decode("utf-8")
    except UnicodeDecodeError as err:
        raise ValueError(f"scenario spec {path} is not UTF-8 text (byte {err.start}); save it as UTF-8") from None
    except OSError as err:
        raise ValueError(f"scenario spec {path} cannot be read: {err.strerror or err}") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as err:
        raise ValueError(f"scenario spec {path} is not valid TOML: {err}") from err
    unknown = set(data) - set(TOP_KEYS)
    if unknown:
        raise ValueError(
            f"scenario spec {path}: unknown top-level keys {sorted(unknown)}; allowed: {', '.join(TOP_KEYS)}"
        )
    for key in ("id", "description", "reference", "track"):
        if not isinstance(data.get(key, ""), str):
            raise ValueError(f"scenario spec {path}: {key} must be a string, got {data[key]!r}")
    track = data.get("track")
    if track is not None and track not in TRACKS:
        raise ValueError(f"scenario spec {path}: track must be one of {', '.join(TRACKS)}, got {track!r}")
    env = data.get("env", {})
    if not isinstance(env, dict):
        raise ValueError(f"scenario spec {path}: [env] must be a table of environment arguments")
    if "render_mode" in env:
        raise ValueError(
            f"scenario spec {path}: [env] render_mode is not a scenario setting; "
            "pass it when making the env (gym.make(id, render_mode='human'))"
        )
    if "mixture" in env:
        raise ValueError(f"scenario spec {path}: [env] mixture: write a mixture as [[mixture.member]] tables")
    training, ranked = data.get("training", False), data.get("ranked", True)
    for key, value in (("training", training), ("ranked", ranked)):
        if not isinstance(value, bool):
            raise ValueError(f"scenario spec {path}: {key} must be true or false, got {value!r}")
    if track == SPATIAL_TRACK:
        if "mixture" in data:
            raise ValueError(f"scenario spec {path}: a spatial scenario (track = 'spatial') has no [mixture]")
        try:
            check_spatial_kwargs(env)
        except (TypeError, ValueError) as err:
            raise ValueError(f"scenario spec {path}: {err}") from None
        env = {"n_joints": 7, **env}  # what tells the evaluation it is spatial (is_spatial_kwargs)
    else:
        known_keys(f"scenario spec {path}: [env]", env, CONFIG_ARGUMENTS)
        try:
            EnvConfig(**env)  # the environment's own checks and limits, before anything is allocated
        except (TypeError, ValueError) as err:
            raise ValueError(f"scenario spec {path}: [env] {err}") from None
        if "mixture" in data:
            env = _mixture_kwargs(path, data["mixture"], env)
    return Scenario(
        path.stem,
        data.get("id", ""),
        data.get("description", ""),
        env,
        path,
        data.get("reference") or None,
        training,
        track,
        ranked,
    )


def _mixture_kwargs(path: Path, table: Any, env: dict[str, Any]) -> dict[str, Any]:
    """The environment arguments of a ``[mixture]`` table (module docstring): ``env`` with
    ``mixture``, one resolved member per ``[[mixture.member]]``, their shared settings hoisted."""
    if not isinstance(table, dict) or not isinstance(table.get("member"), list) or not table["member"]:
        raise ValueError(f"scenario spec {path}: [mixture] must hold at least one [[mixture.member]] table")
    known_keys(f"scenario spec {path}: [mixture]", table, ("member",))
    members = []
    for k, member in enumerate(table["member"]):
        where = f"scenario spec {path}: [[mixture.member]] {k}"
        if not isinstance(member, dict):
            raise ValueError(f"{where} must be a table of {', '.join(MEMBER_KEYS)}")
        known_keys(where, member, MEMBER_KEYS)
        if "weight" not in member:
            raise ValueError(f"{where}: weight is missing (a positive number: the member's share of the draws)")
        own = member.get("env", {})
        if not isinstance(own, dict):
            raise ValueError(f"{where}: env must be a table of environment arguments, got {own!r}")
        base, name = {}, member.get("name")
        if "scenario" in member:
            ref = member["scenario"]
            if not isinstance(ref, str):
                raise ValueError(f"{where}: scenario must be a scenario's name or a spec path, got {ref!r}")
            spec = path.parent / ref if ref.endswith(".toml") and not Path(ref).is_absolute() else ref
            try:
                scenario = load_scenario(spec)
            except (ValueError, FileNotFoundError) as err:
                raise ValueError(f"{where}: {err}") from None
            if "mixture" in scenario.kwargs:
                raise ValueError(f"{where}: scenario {ref!r} is a mixture itself; nested mixtures are refused")
            if scenario.spatial:
                raise ValueError(f"{where}: scenario {ref!r} is spatial; a mixture's members are planar scenarios")
            base, name = scenario.kwargs, name or scenario.name
        members.append({"weight": member["weight"], "name": str(k) if name is None else name, **base, **env, **own})
    try:  # before the shared settings are hoisted: the error names the member that disagrees
        env_config({**env, "mixture": members})
    except (TypeError, ValueError) as err:
        raise ValueError(f"scenario spec {path}: [mixture] {err}") from None
    for key in SHARED_KEYS:  # every member agrees on them: state them once
        given = [m.pop(key) for m in members if key in m]
        if given:
            env = {**env, key: given[0]}
    # the members hold the others in full: at the top they would be overrides
    return {**{key: value for key, value in env.items() if key in SHARED_KEYS}, "mixture": members}


def spec_names() -> list[str]:
    """Names of every shipped spec: the scenarios and the training distributions."""
    return sorted(p.stem for p in data_dir("envs").glob("*.toml"))


def scenario_names() -> list[str]:
    """Names of the shipped planar scenarios, the default suite (the specs without ``training = true``
    and not spatial: module docstring)."""
    return [name for name in spec_names() if _top(name).get("training") is not True and not _is_spatial(name)]


def spatial_scenario_names() -> list[str]:
    """Names of the shipped spatial scenarios (``track = "spatial"``)."""
    return [name for name in spec_names() if _is_spatial(name)]


def spatial_installed() -> bool:
    """Whether the ``spatial`` extra (MuJoCo) is installed: what ``FreeFloatingArm3D-v0`` needs."""
    import importlib.util

    return importlib.util.find_spec("mujoco") is not None


def suite_names() -> list[str]:
    """The default suite of ``ffarm score``: the planar scenarios (:func:`scenario_names`), then the spatial ones
    (:func:`spatial_scenario_names`) when the ``spatial`` extra is installed (:func:`spatial_installed`)."""
    return scenario_names() + (spatial_scenario_names() if spatial_installed() else [])


def _is_spatial(name: str) -> bool:
    return _top(name).get("track") == SPATIAL_TRACK


def _top(name: str) -> dict[str, Any]:
    """A shipped spec's TOML (empty if unreadable: loading it reports why)."""
    try:
        return tomllib.loads((data_dir("envs") / f"{name}.toml").read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError):
        return {}


def load_scenario(name_or_path: str | Path) -> Scenario:
    """A shipped scenario by name, or a spec file by path (anything ending in ``.toml``)."""
    path = Path(name_or_path)
    if path.suffix == ".toml":
        if not path.is_file():
            raise FileNotFoundError(f"scenario spec file {path} does not exist")
        return _parse(path)
    shipped = data_dir("envs") / f"{name_or_path}.toml"
    if not shipped.is_file():
        raise ValueError(
            f"unknown scenario {str(name_or_path)!r}; available: {', '.join(spec_names())} or a .toml path"
        )
    return _parse(shipped)


def register_all() -> None:
    """Register every shipped scenario's id with Gymnasium (idempotent), with its native vector env
    and ``max_episode_steps = round(duration / dt)`` of its spec.

    ``gym.make(id)`` then adds a ``TimeLimit`` that truncates at the step the env truncates
    itself; ``gym.make_vec(id, num_envs=N)`` builds :class:`ffarm.environments.vector.FreeFloatingArmVectorEnv`
    (which gets the same ``max_episode_steps``). A ``duration`` or ``dt`` given to ``gym.make``
    needs ``max_episode_steps=round(duration / dt)`` with it for a longer episode
    (:meth:`Scenario.make` passes it).
    """
    for name in spec_names():
        scenario = load_scenario(name)
        if scenario.id and scenario.id not in gym.registry:
            gym.register(
                id=scenario.id,
                entry_point=SPATIAL_ENTRY_POINT if scenario.spatial else ENTRY_POINT,
                vector_entry_point=SPATIAL_VECTOR_ENTRY_POINT if scenario.spatial else VECTOR_ENTRY_POINT,
                max_episode_steps=scenario.max_episode_steps,
                kwargs=scenario.kwargs,
            )


def register_spatial() -> None:
    """Register ``FreeFloatingArm3D-v0`` (idempotent). Making it needs the ``spatial`` extra (MuJoCo)."""
    if SPATIAL_ID not in gym.registry:
        gym.register(
            id=SPATIAL_ID,
            entry_point=SPATIAL_ENTRY_POINT,
            vector_entry_point=SPATIAL_VECTOR_ENTRY_POINT,
            max_episode_steps=round(SPATIAL_DURATION / SPATIAL_DT),
        )
