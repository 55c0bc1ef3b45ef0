"""Where the policies of a scoring run come from: names, ``policy.toml`` files, SB3 models, import paths.

``--policies`` takes a comma-separated list of

* a shipped baseline (``ffarm.control.BASELINE_NAMES``), built per episode with
  ``make_baseline(name, env.unwrapped.nominal_model)``;
* a registered policy: a folder ``baselines/<name>/`` holding a ``policy.toml`` (see
  :class:`PolicyFile`); any folder or ``policy.toml`` path works the same way;
* a Stable-Baselines3 model file, ``path.zip`` (algorithm read from the file) or
  ``ALGO:path.zip`` (e.g. ``SAC:runs/model.zip``); a model whose observation space is the flat
  25-vector gets :class:`ffarm.environments.wrappers.FlatObservation`, a ``Dict`` model the raw observation;
* ``module:attribute``: an object with SB3's ``predict``, or a callable (class or factory)
  that takes the environment and returns one (``Class(env)``). It sees the ``Dict`` observation (or the flat
  one if it has a flat ``observation_space``); a ``reset()`` method is called before each
  episode. An action that is not two real numbers (``None``, a string, another shape) or
  not finite fails the episode (:func:`ffarm.evaluation.rollout.action_array`).

By default every shipped baseline and every registered policy whose model file exists and
whose packages are installed: the others are skipped with a warning (the learned ones need
stable-baselines3 and torch, ``pip install 'ffarm[rl]'``); asked for by name, a missing model
or package is an error saying the same. The algorithm of a bare ``path.zip`` is read from the
file (:func:`algorithm_from_data`: SB3 records none by name).

An SB3 model is loaded without unpickling anything from its file (:mod:`ffarm.policies.sb3_files`);
a file that would need it is refused unless ``trust`` (``ffarm score --trust``). A
``module:attribute`` policy, a ``policy.toml``'s ``loader`` and its ``[[wrappers]]`` targets are
imported: that runs installed code (or the current folder's, for ``module:attribute``).

A :class:`PolicySource` is what a worker process needs to build its own copy of the policy,
and carries a fingerprint of the policy's configuration, model file or module, so that a
resumed run recomputes the episodes of a changed policy.

A policy that cannot act on a scenario's observation (a baseline reading velocities on a
positions-only one, an SB3 model whose observation space the scenario does not give) raises
:class:`ffarm.control.MissingObservation` when built for it; ``ffarm score`` then scores its
episodes on that scenario as failures at ``t = 0`` (:func:`ffarm.evaluation.rollout.rollout`).

Batched evaluation: ``ffarm score`` runs all seeds of a scenario as one batch when the built
policy takes batched observations (ffarm's controllers, SB3 models, objects with ``batched =
True``) and every wrapper between it and the environment has a ``batched_policy`` method
(the shipped ``FlatObservation``, ``ActionRepeat`` and ``ResidualWrapper`` do); otherwise
episode by episode. The numbers are the same; :mod:`ffarm.evaluation.batched` has the rule.
"""

from __future__ import annotations

import functools
import hashlib
import importlib
import pkgutil
import re
import tomllib
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import gymnasium as gym

from ffarm.control import BASELINE_NAMES
from ffarm.control.policy import MissingObservation
from ffarm.environments.arm import FreeFloatingArmEnv
from ffarm.evaluation.errors import UsageError, check_unique
from ffarm.evaluation.rollout import SupportsPredict
from ffarm.evaluation.run_control import policy_error
from ffarm.files import Json, Kwargs, data_dir
from ffarm.policies.sb3_files import check_model, load_model, read_data

POLICY_FILE = "policy.toml"


def import_object(target: str) -> Any:
    """``"package.module:attr.sub"`` -> the object (:func:`pkgutil.resolve_name`), or a :class:`UsageError` saying why not."""
    module_name, _, attr = target.partition(":")
    if not module_name or not attr:
        raise UsageError(f"{target!r} is not of the form module:attribute")
    try:
        return pkgutil.resolve_name(target)
    except BaseException as err:
        if not policy_error(err):
            raise
        raise UsageError(f"cannot import {target!r}: {type(err).__name__}: {err}") from None


def apply_wrappers(env: gym.Env, wrappers: Sequence[tuple[str, Kwargs]]) -> gym.Env:
    """``env`` inside ``wrappers``, innermost first: ``(module:attribute, kwargs)`` pairs, as in
    ``policy.toml``'s ``[[wrappers]]``."""
    for target, kwargs in wrappers:
        env = import_object(target)(env, **kwargs)
    return env


def _file_digest(path: str | Path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def _module_digest(module_name: str) -> str:
    source = getattr(importlib.import_module(module_name), "__file__", None)
    return _file_digest(source) if source and Path(source).is_file() else "no-source"


def registered_policies() -> dict[str, Path]:
    """Policies registered in the shipped ``baselines/<name>/policy.toml`` files."""
    try:
        root = data_dir("baselines")
    except FileNotFoundError:
        return {}
    return {p.parent.name: p for p in sorted(root.glob(f"*/{POLICY_FILE}"))}


# ----------------------------------------------------------------------------------------------
# policy.toml and SB3 model files
@dataclass(frozen=True)
class PolicyFile:
    """A parsed ``policy.toml``.

    ::

        description = "SAC residual on the paper's DSC"
        loader = "sb3"              # "sb3" (default), or "module:attribute" of a factory
        model = "model.zip"         # relative to the folder; the sb3 loader needs it
        algorithm = "SAC"           # sb3 only; read from the model file when left out
        [[wrappers]]                # applied to the env in order (the first is innermost)
        target = "ffarm.environments.wrappers:FlatObservation"
        kwargs = {}
        [options]                   # keyword arguments of a factory loader

    A factory is called as ``factory(env, directory=folder, **options)`` on the wrapped env and
    returns a policy. With the sb3 loader and no ``wrappers`` key, the observation wrapper is
    chosen from the model's observation space, as for a bare ``.zip``. A wrapper class of your
    own runs in ``ffarm score``'s batched loop if it has ``batched_policy(agent, num_envs)``
    (see :mod:`ffarm.environments.wrappers`), else the policy runs episode by episode.
    """

    path: Path
    description: str = ""
    loader: str = "sb3"
    model: Path | None = None
    algorithm: str | None = None
    wrappers: tuple[tuple[str, Kwargs], ...] | None = None
    options: Kwargs = field(default_factory=dict)

    @property
    def directory(self) -> Path:
        return self.path.parent


def load_policy_file(path: str | Path) -> PolicyFile:
    """Parse and check a ``policy.toml`` (see :class:`PolicyFile`)."""
    path = Path(path)
    try:
        data = tomllib.loads(path.read_text())
    except (OSError, tomllib.TOMLDecodeError) as err:
        raise UsageError(f"cannot read policy file {path}: {err}") from None
    allowed = {"description", "loader", "model", "algorithm", "wrappers", "options"}
    if set(data) - allowed:
        raise UsageError(f"policy file {path}: unknown keys {sorted(set(data) - allowed)}; allowed: {sorted(allowed)}")
    loader = data.get("loader", "sb3")
    if loader != "sb3" and ":" not in loader:
        raise UsageError(f"policy file {path}: loader must be 'sb3' or 'module:attribute', got {loader!r}")
    if loader == "sb3" and "model" not in data:
        raise UsageError(f'policy file {path}: the sb3 loader needs model = "file.zip"')
    wrappers = None
    if "wrappers" in data:
        items = data["wrappers"]
        if not isinstance(items, list) or not all(isinstance(w, dict) and "target" in w for w in items):
            raise UsageError(f"policy file {path}: wrappers must be [[wrappers]] tables with a target")
        wrappers = tuple((w["target"], dict(w.get("kwargs", {}))) for w in items)
    return PolicyFile(
        path=path,
        description=data.get("description", ""),
        loader=loader,
        model=path.parent / data["model"] if "model" in data else None,
        algorithm=data.get("algorithm"),
        wrappers=wrappers,
        options=dict(data.get("options", {})),
    )


def _sb3_class(algorithm: str) -> type:
    """An SB3 (or sb3-contrib) algorithm class by case-insensitive name."""
    for package in ("stable_baselines3", "sb3_contrib"):
        try:
            module = importlib.import_module(package)
        except ImportError:
            continue
        for name in dir(module):
            if name.lower() == algorithm.lower() and isinstance(getattr(module, name), type):
                return getattr(module, name)
    raise UsageError(f"unknown Stable-Baselines3 algorithm {algorithm!r} (is stable-baselines3 installed?)")


# SB3 saves no algorithm name. The off-policy algorithms have their own policy classes, whose
# module names them (``stable_baselines3.sac.policies``); the on-policy ones share
# ``stable_baselines3.common.policies`` and differ in the hyperparameters the file keeps.
ON_POLICY_KEYS = (
    ("TRPO", {"cg_max_steps", "n_critic_updates"}),
    ("PPO", {"clip_range", "n_epochs"}),
    ("A2C", {"n_steps", "gae_lambda"}),
)
SHARED_MODULES = {"recurrent": "RecurrentPPO", "maskable": "MaskablePPO"}  # sb3_contrib.common.<x>.policies
# TD3's policy class with what DDPG sets (noise clipped to 0)
DDPG_SETTINGS = {"policy_delay": 1, "target_noise_clip": 0.0}


def algorithm_from_data(data: Json) -> str | None:
    """The algorithm of an SB3 model from its saved ``data`` (the JSON inside the ``.zip``), or ``None``."""
    package, *middle, last = data["policy_class"]["__module__"].split(".")  # e.g. stable_baselines3.sac.policies
    if package not in ("stable_baselines3", "sb3_contrib") or last != "policies" or not middle:
        return None
    if middle[0] != "common":
        if middle[0] == "td3" and all(data.get(key) == value for key, value in DDPG_SETTINGS.items()):
            return "DDPG"  # loads as TD3 too, with the same actions
        return middle[0].upper()
    if len(middle) == 2:
        return SHARED_MODULES.get(middle[1])
    return next((name for name, keys in ON_POLICY_KEYS if keys <= data.keys()), None)


def detect_algorithm(path: str | Path) -> str:
    """The algorithm of an SB3 model file (:func:`algorithm_from_data`), or a :class:`UsageError` saying to name it."""
    try:
        data = read_data(path)
    except ValueError as err:
        raise UsageError(f"policy model: {err}") from None
    try:
        algorithm = algorithm_from_data(data)
        if algorithm is None:
            raise ValueError(f"policy class {data['policy_class'].get('__module__')} of no known algorithm")
        return algorithm
    except (KeyError, IndexError, ValueError, AttributeError, TypeError) as err:
        raise UsageError(
            f"cannot detect the algorithm of {path} ({type(err).__name__}: {err}); name it, e.g. SAC:{path}"
        ) from None


def _check_model(path: str | Path, trust: bool) -> None:
    """:class:`UsageError` for a model file that is damaged, or that needs unpickling without ``trust`` (naming ``--trust``)."""
    try:
        check_model(path, trust)
    except ValueError as err:
        raise UsageError(str(err)) from None


@functools.lru_cache(maxsize=8)
def _load_sb3(path: str, algorithm: str, digest: str, trust: bool = False) -> Any:
    """Load (once per process and file content) an SB3 model on the CPU, without unpickling
    (:mod:`ffarm.policies.sb3_files`) unless ``trust``; single-threaded torch, so that results
    do not depend on the number of worker processes."""
    import torch

    torch.set_num_threads(1)
    return load_model(_sb3_class(algorithm), path, trust)


def _observation_adapter(env: gym.Env, space: gym.Space | None, what: str) -> gym.Env:
    """Wrap ``env`` so that its observations live in ``space`` (the Dict view or the flat one)."""
    from gymnasium import spaces

    from ffarm.environments.wrappers import FLAT_SIZE, FlatObservation

    if space is None or isinstance(space, spaces.Dict):
        return env
    if isinstance(space, spaces.Box) and space.shape == (FLAT_SIZE,):
        return FlatObservation(env)
    raise UsageError(
        f"{what}: observation space {space} is neither the Dict observation nor the flat "
        f"{FLAT_SIZE}-vector of ffarm.environments.wrappers.FlatObservation; give a policy.toml with its wrappers"
    )


def _fitting(model: Any, env: gym.Env, name: str) -> gym.Env:
    """``env`` if it gives the observations SB3 ``model`` takes, else :class:`MissingObservation`
    (e.g. a model trained on the full observation, on a positions-only one: a smaller flat vector)."""
    want, have = model.observation_space, env.observation_space
    keys = lambda space: sorted(getattr(space, "spaces", {}))  # noqa: E731
    if want.shape != have.shape or keys(want) != keys(have):
        raise MissingObservation(
            f"policy {name!r}: its model takes observations {want}, this environment gives {have} "
            f"(observing {keys(env.unwrapped.observation_space)})"
        )
    return env


# ----------------------------------------------------------------------------------------------
# Policy sources
@dataclass(frozen=True)
class PolicySource:
    """Where a policy comes from; picklable, so that worker processes build their own copy.

    ``name``: the label in results (what the user typed); ``kind``: ``"baseline"``,
    ``"registered"`` (a ``policy.toml``), ``"sb3"`` (a model file) or ``"object"``
    (``module:attribute``); ``target``: baseline name, file path or import path;
    ``algorithm``: SB3 class name (sb3 kind); ``fingerprint``: hash of the configuration, model file or module;
    ``trusted``: its SB3 model may be unpickled (``--trust``; it changes no number, so it is not described).
    """

    name: str
    kind: str
    target: str
    algorithm: str | None = None
    fingerprint: str = ""
    trusted: bool = False

    def describe(self) -> Json:
        return {key: value for key, value in asdict(self).items() if key != "trusted"}

    def build(self, env: gym.Env) -> tuple[SupportsPredict, gym.Env]:
        """The policy for this episode and the env (possibly wrapped) it acts on: the ``build`` of
        :func:`ffarm.evaluation.rollout.rollout`."""
        if self.kind == "baseline":
            from ffarm import control as controllers

            core = env.unwrapped
            if hasattr(core, "nominal_plant"):  # FreeFloatingArm3D-v0: the spatial controller of that name
                return _spatial_baseline(self.target, core), env
            assert isinstance(core, FreeFloatingArmEnv), f"policy {self.name!r} runs on ffarm's environments"
            policy = controllers.make_baseline(self.target, core.nominal_model)
            policy.check_observation_space(env.observation_space)  # MissingObservation: scored as failures
            return policy, env
        if self.kind == "sb3":
            model = _load_sb3(self.target, self.algorithm, self.fingerprint, self.trusted)
            return model, _fitting(model, _observation_adapter(env, model.observation_space, self.name), self.name)
        if self.kind == "object":
            obj = import_object(self.target)
            policy = obj if hasattr(obj, "predict") and not isinstance(obj, type) else obj(env)
            if not hasattr(policy, "predict"):
                raise UsageError(
                    f"policy {self.name!r}: {self.target} has no predict method and does not return an object with one"
                )
            return policy, _observation_adapter(env, getattr(policy, "observation_space", None), self.name)
        spec = load_policy_file(self.target)
        env = apply_wrappers(env, spec.wrappers or ())
        if spec.loader == "sb3":
            assert spec.model is not None  # load_policy_file requires a model for the sb3 loader
            algorithm = spec.algorithm or detect_algorithm(spec.model)
            model = _load_sb3(str(spec.model), algorithm, self.fingerprint, self.trusted)
            env = env if spec.wrappers is not None else _observation_adapter(env, model.observation_space, self.name)
            return model, _fitting(model, env, self.name)
        return import_object(spec.loader)(env, directory=spec.directory, **spec.options), env


def _spatial_baseline(name: str, env: gym.Env) -> SupportsPredict:
    """The spatial controller ``name`` (:data:`ffarm.control.spatial.SPATIAL_CONTROLLERS`, default gains) on
    ``env``'s nominal plant; a baseline without a spatial version cannot run there (:class:`MissingObservation`,
    naming those there are: ``ffarm score`` scores it as "cannot run" on the spatial track)."""
    from ffarm.control.spatial import SPATIAL_CONTROLLERS, make_spatial_baseline

    if name not in SPATIAL_CONTROLLERS:
        raise MissingObservation(
            f"baseline {name!r} has no spatial version; on FreeFloatingArm3D-v0: {', '.join(SPATIAL_CONTROLLERS)}"
        )
    return make_spatial_baseline(name, env)


RL_EXTRA = "pip install 'ffarm[rl]'"  # what brings stable-baselines3 and torch
RL_MODULES = ("stable_baselines3", "torch")


class MissingExtra(UsageError):
    """A policy needs stable-baselines3 and torch, which are not installed (the ``rl`` extra)."""

    def __init__(self, name: str, err: ImportError) -> None:
        self.reason = f"{type(err).__name__}: {err}"
        super().__init__(
            f"policy {name!r} needs stable-baselines3 and torch ({self.reason}); install them with {RL_EXTRA}"
        )


def _require_sb3(name: str) -> None:
    """Raise :class:`MissingExtra` when SB3 models cannot be loaded here."""
    try:
        importlib.import_module("stable_baselines3")  # imports torch
    except ImportError as err:
        raise MissingExtra(name, err) from None


def _registered_source(name: str, path: Path, trust: bool = False) -> PolicySource:
    spec = load_policy_file(path)
    if spec.model is not None and not spec.model.is_file():
        raise FileNotFoundError(f"policy {name!r}: model file {spec.model} is missing")
    if spec.loader == "sb3":
        _require_sb3(name)
        assert spec.model is not None  # load_policy_file requires a model for the sb3 loader
        _check_model(spec.model, trust)
    digest = hashlib.sha256(path.read_bytes())
    if spec.model is not None:
        digest.update(_file_digest(spec.model).encode())
    for what, target in [
        ("loader", spec.loader if spec.loader != "sb3" else None),
        *(("wrapper", t) for t, _ in spec.wrappers or ()),
    ]:
        if target:
            try:
                digest.update(_module_digest(target.partition(":")[0]).encode())
            except BaseException as err:
                if isinstance(err, ImportError) and err.name in RL_MODULES:
                    raise MissingExtra(name, err) from None
                if not policy_error(err):
                    raise
                raise UsageError(
                    f"policy file {path}: cannot import the {what} {target!r}: {type(err).__name__}: {err}"
                ) from None
    return PolicySource(name, "registered", str(path), spec.algorithm, digest.hexdigest(), trust)


def _baseline_digest(name: str) -> str:
    """Hash of the baseline's configuration file ``baselines/<name>.toml``, if any (its code is
    ffarm's own, in :func:`ffarm.scoring.store.code_fingerprint`)."""
    try:
        config = data_dir("baselines") / f"{name}.toml"
    except FileNotFoundError:
        return "no-config"
    return _file_digest(config) if config.is_file() else "no-config"


def available_policies() -> list[str]:
    """Names ``--policies`` accepts besides files and import paths."""
    return [*BASELINE_NAMES, *(n for n in registered_policies() if n not in BASELINE_NAMES)]


def _unknown_policy(spec: str) -> UsageError:
    return UsageError(
        f"unknown policy {spec!r}; available: {', '.join(available_policies())}; or an SB3 model file "
        "(path.zip or ALGO:path.zip), a folder with a policy.toml, or module:attribute"
    )


def resolve_policy(spec: str, trust: bool = False) -> PolicySource:
    """A :class:`PolicySource` from a ``--policies`` item (see the module docstring); ``trust``: its SB3
    model may be unpickled (:mod:`ffarm.policies.sb3_files`), else one that needs it is refused."""
    if spec in BASELINE_NAMES:
        return PolicySource(spec, "baseline", spec, None, _baseline_digest(spec))
    registered = registered_policies()
    if spec in registered:
        try:
            return _registered_source(spec, registered[spec], trust)
        except FileNotFoundError as err:
            raise UsageError(str(err)) from None
    zipped = re.fullmatch(r"(?:([A-Za-z][A-Za-z0-9_]*):)?(.+\.zip)", spec)
    if zipped:
        path = Path(zipped[2])
        if not path.is_file():
            raise UsageError(f"policy {spec!r}: model file {path} does not exist")
        algorithm = zipped[1] or detect_algorithm(path)
        _require_sb3(spec)
        _sb3_class(algorithm)  # a clear error now rather than in a worker
        _check_model(path, trust)
        return PolicySource(spec, "sb3", str(path), algorithm.upper(), _file_digest(path), trust)
    path = Path(spec)
    if path.is_dir() and (path / POLICY_FILE).is_file():
        path = path / POLICY_FILE
    if path.name == POLICY_FILE and path.is_file():
        try:
            return _registered_source(spec, path, trust)
        except FileNotFoundError as err:
            raise UsageError(str(err)) from None
    if ":" in spec and not path.exists():
        import_object(spec)
        return PolicySource(spec, "object", spec, None, _module_digest(spec.partition(":")[0]))
    raise _unknown_policy(spec)


def default_policies(warn: Callable[[str], None]) -> list[PolicySource]:
    """Every shipped baseline and every registered policy whose model file exists and whose
    packages are installed (the others are skipped, and ``warn`` says why and what to install)."""
    sources, need_rl, why = [resolve_policy(name) for name in BASELINE_NAMES], [], ""
    for name, path in registered_policies().items():
        if name in BASELINE_NAMES:
            continue
        try:
            sources.append(_registered_source(name, path))
        except FileNotFoundError as err:
            warn(f"skipping {err}")
        except MissingExtra as err:
            need_rl.append(name)
            why = err.reason
    if need_rl:
        warn(
            f"skipping the learned policies {', '.join(need_rl)}: they need stable-baselines3 and torch ({why}); "
            f"install them with {RL_EXTRA}"
        )
    return sources


def resolve_policies(
    specs: Sequence[str] | None, warn: Callable[[str], None], trust: bool = False
) -> list[PolicySource]:
    """Policies from ``--policies`` items (``trust``: as for :func:`resolve_policy`), or :func:`default_policies`."""
    sources = [resolve_policy(s, trust) for s in specs] if specs else default_policies(warn)
    check_unique("policy", [s.name for s in sources])
    return sources
