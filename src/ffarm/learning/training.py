"""``ffarm train``: residual RL on top of the DSC (or RL from scratch) with Stable-Baselines3.

::

    ffarm train --algo sac --scenario uncertain --timesteps 60000 --seed 0 --out runs/residual-sac

trains a residual policy (:class:`ffarm.learning.residual.ResidualWrapper` on the ``dsc`` base; the
shipped table shifts the DSC's velocity reference, ``residual_target = "voltage"`` adds a
voltage instead) and writes to ``--out``:

* ``model.zip``: the final SB3 model; ``policy.toml``: how ``ffarm score`` loads it (the
  folder is a scorable policy: ``ffarm score --policies DIR``);
* ``metadata.json``: the exact command, seeds, wall time, hyperparameters, versions and the
  evaluation history; ``training_curve.png``: evaluation ``p_pos`` and energy against
  timesteps, with the base controller alone on the same episodes for reference.

Bulky files go to ``--work-dir`` (default ``DIR/work``): checkpoints with their replay
buffers (``--resume`` restarts from the newest), the best model of the periodic
evaluations, Monitor logs and, when ``tensorboard`` is installed, TensorBoard logs.

``--base none`` trains from scratch: the agent's action is the whole normalized voltage and
its observation the flat view of :class:`ffarm.environments.wrappers.FlatObservation`.

## Hyperparameters

Read from ``baselines/hyperparams.toml`` (rl-baselines3-zoo style; ``--hyperparams FILE``
for another file), table ``[residual.<algo>]`` or ``[scratch.<algo>]``; ``--set KEY=VALUE``
(TOML values, dotted keys such as ``policy_kwargs.net_arch=[64,64]``) overrides one entry.
Keys of :data:`FFARM_KEYS` are read here; every other key is a keyword argument of the SB3
algorithm's constructor.

## Exploration that does not wreck the base controller

The residual starts at exactly zero: the final layer of the actor's mean is zeroed, so the
deterministic residual of an untrained agent is 0 and its episodes are the DSC's. The sampling
noise is bounded by the residual scale and ``log_std_init``: without gSDE, SAC's log-std head
gets zero weights and bias ``log_std_init`` (a state-independent std of ``exp(log_std_init)``
in pre-tanh units); with gSDE its ``log_std`` matrix is set to it. The warm-up steps before
``learning_starts`` sample this policy instead of SB3's uniform actions over the whole
``[-scale, scale]`` box (``warmup = "policy"``), and ``actor_burn_in`` can keep the actor's
learning rate at 0 while the critic learns the value of the base controller. TD3 uses a
small Gaussian action noise, PPO ``log_std_init``. ``tests/test_training.py`` checks how much
an untrained agent's exploring episode departs from the DSC's, against uniform actions.

The residual wrapper's training-only reward terms (``residual_penalty``,
``log_error_weight``) and the training horizon (``env.duration``) are hyperparameters too;
the periodic evaluations use the scenario's full horizon and the environment's reward
(with the training ``error_weight`` and ``voltage_weight``), and report ``p_pos`` and energy.

``vec_env = "native"`` trains on one compiled batch (:mod:`ffarm.learning.sb3`): the vector
environment, and for a residual agent the base controller batched as well
(:class:`ffarm.learning.sb3.ResidualSB3VecEnv`), which steps about 39x faster than SB3's
``DummyVecEnv`` of residual wrappers at 64 environments (``ffarm bench``).

## Seeds

``--seed S`` seeds SB3 (torch, numpy, the action space) and the training environments with
``10_000 + 100 S + i`` (environment ``i``), which then continue their own random streams; the
periodic evaluations always replay the same episodes, those of an environment seeded
``20_000``. ``ffarm score`` uses seeds ``0 .. N-1``: no scored episode is ever a training or
validation episode. A resumed run reseeds from ``(S, timestep)`` (reproducible, though not
identical to an uninterrupted run). Same seed, same thread count, same machine: same model.
"""

from __future__ import annotations

import argparse
import copy
import datetime
import functools
import hashlib
import inspect
import json
import math
import os
import platform
import re
import shlex
import sys
import time
import tomllib
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from ffarm.files import atomic_write
from ffarm.tasks.scenarios import Scenario, data_dir, load_scenario

ALGORITHMS = ("sac", "td3", "ppo")
OFF_POLICY = ("sac", "td3")
TRAIN_SEED_BASE = 10_000  # training environments: TRAIN_SEED_BASE + SEED_STRIDE * seed + i
SEED_STRIDE = 100  # so at most SEED_STRIDE training environments
EVAL_SEED = 20_000  # the periodic evaluations replay the episodes of an environment seeded this way
RESUME_SEED_FLOOR = 100_000  # a resumed run's seeds are drawn at or above this
REWARD_KEYS = ("error_weight", "voltage_weight")  # training env arguments the evaluation env shares
DEFAULT_SCENARIO = "uncertain"
HYPERPARAMS_FILE = "hyperparams.toml"
# Keys of a hyperparameter table that ffarm reads (the others go to the SB3 constructor).
FFARM_KEYS = {
    "n_timesteps": "default --timesteps (agent steps, all environments together; with action_repeat k, k control periods each)",
    "n_envs": "number of training environments",
    "vec_env": "'dummy' (one process), 'subproc' (one process per environment) or 'native' (one compiled batch, ffarm.learning.sb3)",
    "residual_target": "'voltage' (u = u_base + scale a) or 'velocity' (the base's velocity reference + scale a) (residual mode)",
    "residual_scale": "residual authority (V, or m/s for a velocity residual): a unit action adds this much (residual mode)",
    "include_base_action": "append the base's normalized voltage to the observation (residual mode)",
    "include_time": "append the time feature exp(-t / 1 s) to the observation (residual mode)",
    "fade_out": "[t_full, t_zero] (s): the residual's authority fades linearly to 0 over this window (residual mode)",
    "action_repeat": "hold each agent action for this many control periods (ffarm.environments.wrappers.ActionRepeat); timesteps count agent steps",
    "residual_penalty": "training reward weight of ||a||^2 per step (residual mode; not used in scoring)",
    "log_error_weight": "training reward weight of log(1 + ||x - x_d|| / log_error_scale) (residual mode)",
    "log_error_scale": "m: where that logarithmic term bends (default 0.01)",
    "zero_init": "zero the actor's final layer, so that the initial policy is the base controller",
    "log_std_init": "SAC: initial log std of the policy (bias of the zeroed log-std head)",
    "warmup": "'policy' (warm-up steps sample the policy) or 'uniform' (SB3's uniform random actions)",
    "actor_burn_in": "off-policy: agent steps during which only the critic learns (actor learning rate 0)",
    "action_noise": "TD3: { kind = 'normal', sigma = ... } in normalized action units",
    "env": "training environment arguments (e.g. duration, voltage_weight) over the scenario's",
    "eval_freq": "evaluate every this many agent steps",
    "n_eval_episodes": "episodes per evaluation (the scenario's full horizon)",
    "checkpoint_freq": "checkpoint every this many agent steps",
}  # fmt: skip
EPISODE_LOG = "evaluations.json"


class TrainingError(ValueError):
    """A bad argument or hyperparameter (``ffarm train`` exits with status 2)."""


# ----------------------------------------------------------------------------------------------
# Hyperparameters
def _parse_value(text: str) -> Any:
    """A ``--set`` value: TOML (``1e-3``, ``[64, 64]``, ``true``, ``"x"``), else the bare string."""
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text


def apply_overrides(table: dict[str, Any], overrides: Sequence[str]) -> dict[str, Any]:
    """``table`` with ``KEY=VALUE`` items applied (dotted keys reach into sub-tables)."""
    table = copy.deepcopy(table)
    for item in overrides:
        key, sep, value = item.partition("=")
        if not sep or not key.strip():
            raise TrainingError(f"--set takes KEY=VALUE (e.g. learning_rate=1e-3), got {item!r}")
        *parents, leaf = key.strip().split(".")
        node = table
        for part in parents:
            node = node.setdefault(part, {})
            if not isinstance(node, dict):
                raise TrainingError(f"--set {key}: {part!r} is not a table")
        node[leaf] = _parse_value(value.strip())
    return table


def load_hyperparams(algo: str, residual: bool, path: str | Path | None = None,
                     overrides: Sequence[str] = ()) -> dict[str, Any]:  # fmt: skip
    """The table ``[residual.<algo>]`` (or ``[scratch.<algo>]``) of the hyperparameter file, with ``overrides``."""
    algo = check_algorithm(algo)
    path = Path(path) if path is not None else data_dir("baselines") / HYPERPARAMS_FILE
    try:
        data = tomllib.loads(path.read_text())
    except OSError as err:
        raise TrainingError(f"--hyperparams: cannot read {path}: {err}") from None
    except tomllib.TOMLDecodeError as err:
        raise TrainingError(f"--hyperparams: {path} is not valid TOML: {err}") from None
    mode = "residual" if residual else "scratch"
    table = data.get(mode, {}).get(algo)
    if not isinstance(table, dict):
        raise TrainingError(f"--hyperparams: {path} has no table [{mode}.{algo}]")
    return apply_overrides(table, overrides)


def check_algorithm(algo: Any) -> str:
    if not isinstance(algo, str) or algo.lower() not in ALGORITHMS:
        raise TrainingError(f"unknown --algo {algo!r}; allowed: {', '.join(ALGORITHMS)}")
    return algo.lower()


# ----------------------------------------------------------------------------------------------
# Configuration
@dataclass
class TrainConfig:
    """Everything a training run depends on (besides the code). See :func:`run` for the flags."""

    algo: str = "sac"
    scenario: str = DEFAULT_SCENARIO
    timesteps: int | None = None  # None: the table's n_timesteps
    seed: int = 0
    out: str = "runs/train"
    work_dir: str | None = None  # None: out/work
    base: str | None = "dsc"  # None: from scratch
    hyperparams: str | None = None  # None: baselines/hyperparams.toml
    overrides: list[str] = field(default_factory=list)
    threads: int = 1
    resume: bool = False
    progress: bool = True
    command: str = ""

    def __post_init__(self) -> None:
        self.algo = check_algorithm(self.algo)
        for name in ("seed", "threads") + (("timesteps",) if self.timesteps is not None else ()):
            value = getattr(self, name)
            low = 0 if name == "seed" else 1
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < low:
                raise TrainingError(f"--{name} must be an integer >= {low}, got {value!r}")
        if self.base is not None:
            from ffarm.control.controllers import BASELINE_NAMES

            if self.base not in BASELINE_NAMES:
                raise TrainingError(f"unknown --base {self.base!r}; allowed: {', '.join(BASELINE_NAMES)} or none")

    @property
    def residual(self) -> bool:
        return self.base is not None

    @property
    def work(self) -> Path:
        return Path(self.work_dir) if self.work_dir else Path(self.out) / "work"


@dataclass(frozen=True)
class Plan:
    """The resolved run: hyperparameters split into ffarm's and SB3's, environments, seeds."""

    config: TrainConfig
    scenario: Scenario
    timesteps: int
    n_envs: int
    vec_env: str
    residual_kwargs: dict[str, Any] | None  # the ResidualWrapper's arguments besides the base (None: from scratch)
    action_repeat: int
    reward_terms: dict[str, float]
    zero_init: bool
    log_std_init: float | None
    warmup: str
    actor_burn_in: int
    action_noise: dict[str, Any] | None
    train_env_kwargs: dict[str, Any]
    eval_env_kwargs: dict[str, Any]
    eval_freq: int
    n_eval_episodes: int
    checkpoint_freq: int
    algo_kwargs: dict[str, Any]
    hyperparams: dict[str, Any]

    @property
    def residual_scale(self) -> float | None:
        return None if self.residual_kwargs is None else self.residual_kwargs["scale"]

    @property
    def sb3_seed(self) -> int:
        return TRAIN_SEED_BASE + SEED_STRIDE * self.config.seed


def _positive_int(table: dict[str, Any], key: str, default: int) -> int:
    value = table.get(key, default)
    if isinstance(value, bool) or not isinstance(value, int) or value < 1:
        raise TrainingError(f"hyperparameter {key} must be a positive integer, got {value!r}")
    return value


def _nonnegative_number(table: dict[str, Any], key: str, default: float) -> float:
    value = table.get(key, default)
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not (math.isfinite(value) and value >= 0):
        raise TrainingError(f"hyperparameter {key} must be a non-negative number, got {value!r}")
    return float(value)


def _nonnegative_int(table: dict[str, Any], key: str, default: int) -> int:
    value = table.get(key, default)
    if isinstance(value, bool) or not isinstance(value, int) or value < 0:
        raise TrainingError(f"hyperparameter {key} must be a non-negative integer, got {value!r}")
    return value


def make_plan(config: TrainConfig) -> Plan:
    """Resolve ``config`` against the hyperparameter file and the scenario; every error names its argument."""
    table = load_hyperparams(config.algo, config.residual, config.hyperparams, config.overrides)
    try:
        scenario = load_scenario(config.scenario)
    except (ValueError, FileNotFoundError) as err:
        raise TrainingError(f"--scenario: {err}") from None
    ffarm_keys = {k: table[k] for k in table if k in FFARM_KEYS}
    algo_kwargs = {k: v for k, v in table.items() if k not in FFARM_KEYS}
    cls = algorithm_class(config.algo)
    accepted = set(inspect.signature(cls.__init__).parameters) - {"self", "env", "seed", "device", "verbose", "tensorboard_log"}
    unknown = sorted(set(algo_kwargs) - accepted)
    if unknown:
        raise TrainingError(f"hyperparameter(s) {unknown} are neither ffarm keys ({', '.join(FFARM_KEYS)}) "
                            f"nor arguments of {cls.__name__}")  # fmt: skip
    algo_kwargs.setdefault("policy", "MlpPolicy")
    timesteps = config.timesteps if config.timesteps is not None else _positive_int(ffarm_keys, "n_timesteps", 100_000)
    n_envs = _positive_int(ffarm_keys, "n_envs", 1)
    if n_envs > SEED_STRIDE:
        raise TrainingError(f"hyperparameter n_envs must be at most {SEED_STRIDE}, got {n_envs}")
    vec_env = ffarm_keys.get("vec_env", "dummy")
    if vec_env not in ("dummy", "subproc", "native"):
        raise TrainingError(f"hyperparameter vec_env must be 'dummy', 'subproc' or 'native', got {vec_env!r}")
    warmup = ffarm_keys.get("warmup", "policy" if config.residual else "uniform")
    if warmup not in ("policy", "uniform"):
        raise TrainingError(f"hyperparameter warmup must be 'policy' or 'uniform', got {warmup!r}")
    residual_kwargs = None
    if config.residual:
        from ffarm.learning.residual import ResidualWrapper

        given = {"target": "residual_target", "scale": "residual_scale", "include_base_action": "include_base_action",
                 "include_time": "include_time", "fade_out": "fade_out"}  # wrapper argument: hyperparameter
        present = {arg: key for arg, key in given.items() if key in ffarm_keys}
        try:  # the wrapper's own checks and defaults (None has no TOML spelling: a key is given or absent)
            probe = ResidualWrapper(scenario.make(), base="zero", **{arg: ffarm_keys[key] for arg, key in present.items()})
        except (TypeError, ValueError) as err:
            # The wrapper's messages start with its argument's name: say which hyperparameter that is.
            key = next((key for arg, key in present.items() if str(err).startswith(arg)), "of the residual wrapper")
            raise TrainingError(f"hyperparameter {key}: {err}") from None
        residual_kwargs = {"target": probe.target, "scale": probe.scale, "include_base_action": probe.include_base_action,
                           "include_time": probe.include_time}  # fmt: skip
        if probe.fade_out is not None:
            residual_kwargs["fade_out"] = list(probe.fade_out)
        probe.close()
    action_repeat = _positive_int(ffarm_keys, "action_repeat", 1)
    if action_repeat > 1 and vec_env == "native" and not config.residual:
        raise TrainingError("hyperparameter action_repeat > 1 needs vec_env 'dummy' or 'subproc' with --base none "
                            "(the native scratch VecEnv steps one control period at a time)")
    log_std_init = ffarm_keys.get("log_std_init")
    if log_std_init is not None and (isinstance(log_std_init, bool) or not isinstance(log_std_init, (int, float))):
        raise TrainingError(f"hyperparameter log_std_init must be a number, got {log_std_init!r}")
    env_table = ffarm_keys.get("env", {})
    if not isinstance(env_table, dict):
        raise TrainingError("hyperparameter env must be a table of environment arguments")
    train_env_kwargs = dict(env_table)
    eval_env_kwargs = {k: v for k, v in env_table.items() if k in REWARD_KEYS}
    for what, kwargs in (("training", train_env_kwargs), ("evaluation", eval_env_kwargs)):
        try:
            scenario.make(**kwargs).close()  # validates the arguments now, with the env's own message
        except (TypeError, ValueError) as err:
            raise TrainingError(f"hyperparameter env ({what} environment): {err}") from None
    noise = ffarm_keys.get("action_noise")
    if noise is not None and not (isinstance(noise, dict) and noise.get("kind", "normal") == "normal"
                                  and isinstance(noise.get("sigma"), (int, float))):  # fmt: skip
        raise TrainingError(f"hyperparameter action_noise must be {{ kind = 'normal', sigma = number }}, got {noise!r}")
    return Plan(
        config=config, scenario=scenario, timesteps=timesteps, n_envs=n_envs, vec_env=vec_env,
        residual_kwargs=residual_kwargs, action_repeat=action_repeat,
        reward_terms={key: _nonnegative_number(ffarm_keys, key, default) for key, default in
                      (("residual_penalty", 0.0), ("log_error_weight", 0.0), ("log_error_scale", 0.01))},
        zero_init=bool(ffarm_keys.get("zero_init", config.residual)), log_std_init=log_std_init, warmup=warmup,
        actor_burn_in=_nonnegative_int(ffarm_keys, "actor_burn_in", 0),
        action_noise=noise, train_env_kwargs=train_env_kwargs, eval_env_kwargs=eval_env_kwargs,
        eval_freq=_positive_int(ffarm_keys, "eval_freq", 10_000),
        n_eval_episodes=_positive_int(ffarm_keys, "n_eval_episodes", 4),
        checkpoint_freq=_positive_int(ffarm_keys, "checkpoint_freq", 10_000),
        algo_kwargs=algo_kwargs, hyperparams=table,
    )  # fmt: skip


# ----------------------------------------------------------------------------------------------
# Environments
def wrapper_chain(base: str | None, residual_kwargs: dict[str, Any] | None,
                  action_repeat: int = 1) -> list[tuple[str, dict[str, Any]]]:  # fmt: skip
    """The wrappers, innermost first, between the scenario's env and the agent: the residual
    wrapper on ``base`` (or, from scratch, the flat view), then the action repeat if > 1. The
    same list is written to ``policy.toml``'s ``[[wrappers]]``, so ``ffarm score`` rebuilds it."""
    chain = [("ffarm.environments.wrappers:FlatObservation", {})] if base is None else \
        [("ffarm.learning.residual:ResidualWrapper", {"base": base, **(residual_kwargs or {})})]
    if action_repeat > 1:
        chain.append(("ffarm.environments.wrappers:ActionRepeat", {"repeat": action_repeat}))
    return chain


def build_env(scenario: Scenario, env_kwargs: dict[str, Any], chain: Sequence[tuple[str, dict[str, Any]]],
              reward_terms: dict[str, float] | None = None) -> gym.Env:  # fmt: skip
    """One training or evaluation environment: the scenario's env inside the wrappers of
    :func:`wrapper_chain`; ``reward_terms`` are the residual wrapper's training-only reward terms."""
    from ffarm.evaluation.scoring import apply_wrappers

    chain = [(target, {**kwargs, **(reward_terms or {})} if target == "ffarm.learning.residual:ResidualWrapper" else kwargs)
             for target, kwargs in chain]  # fmt: skip
    return apply_wrappers(scenario.make(**env_kwargs), chain)


def policy_wrappers(plan: Plan) -> list[tuple[str, dict[str, Any]]]:
    """The ``[[wrappers]]`` of ``policy.toml``: what ``ffarm score`` puts around the scenario's env."""
    return wrapper_chain(plan.config.base, plan.residual_kwargs, plan.action_repeat)


def make_vec(scenario: Scenario, env_kwargs: dict[str, Any], n_envs: int, chain: Sequence[tuple[str, dict[str, Any]]],
             monitor_dir: Path | None = None, vec_env: str = "dummy", reward_terms: dict[str, float] | None = None):  # fmt: skip
    """An SB3 ``VecEnv`` of ``n_envs`` Monitor-wrapped :func:`build_env` environments (unseeded: the algorithm seeds it)."""
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv

    if monitor_dir is not None:
        monitor_dir.mkdir(parents=True, exist_ok=True)
    if vec_env == "native":  # all training envs as rows of one compiled batch, the base controller batched too (ffarm.learning.sb3)
        from stable_baselines3.common.vec_env import VecMonitor

        from ffarm.learning.sb3 import FreeFloatingArmSB3VecEnv, ResidualSB3VecEnv
        from ffarm.environments.vector import FreeFloatingArmVectorEnv

        batch = FreeFloatingArmVectorEnv(n_envs, autoreset_mode="same_step", **{**scenario.kwargs, **env_kwargs})
        kwargs = dict(chain)
        if "ffarm.learning.residual:ResidualWrapper" in kwargs:
            repeat = kwargs.get("ffarm.environments.wrappers:ActionRepeat", {}).get("repeat", 1)
            venv = ResidualSB3VecEnv(batch, repeat=repeat, **kwargs["ffarm.learning.residual:ResidualWrapper"], **(reward_terms or {}))
        else:
            venv = FreeFloatingArmSB3VecEnv(batch)
        return VecMonitor(venv, None if monitor_dir is None else str(monitor_dir / "native"))
    thunk = functools.partial(build_env, scenario, env_kwargs, chain, reward_terms)
    return make_vec_env(thunk, n_envs=n_envs, monitor_dir=None if monitor_dir is None else str(monitor_dir),
                        vec_env_cls=SubprocVecEnv if vec_env == "subproc" else DummyVecEnv)  # fmt: skip


def plan_vec(plan: Plan, env_kwargs: dict[str, Any], n_envs: int, monitor_dir: Path | None = None,
             vec_env: str = "dummy", reward_terms: dict[str, float] | None = None):  # fmt: skip
    """:func:`make_vec` with the plan's scenario and wrappers."""
    return make_vec(plan.scenario, env_kwargs, n_envs, policy_wrappers(plan), monitor_dir, vec_env, reward_terms)


# ----------------------------------------------------------------------------------------------
# Algorithms
class PolicyWarmup:
    """Mixin for SB3's off-policy algorithms: warm-up steps (before ``learning_starts``) sample the
    current policy -- for a fresh residual agent, the base controller plus a little noise --
    instead of uniform random actions over the whole action box."""

    def _sample_action(self, learning_starts: int, action_noise: Any = None, n_envs: int = 1):
        return super()._sample_action(0, action_noise, n_envs)  # type: ignore[misc]


class ActorBurnIn:
    """Mixin for SB3's off-policy algorithms: the actor's learning rate is 0 until
    ``actor_burn_in`` environment steps, so that the critic first learns the value of the base
    controller (residual policy learning's burn-in) instead of the actor chasing an untrained
    critic away from it. Everything else (critic, entropy coefficient) trains as usual."""

    actor_burn_in: int = 0

    def _update_learning_rate(self, optimizers: Any) -> None:
        super()._update_learning_rate(optimizers)  # type: ignore[misc]
        if self.num_timesteps < self.actor_burn_in:  # type: ignore[attr-defined]
            for group in self.actor.optimizer.param_groups:  # type: ignore[attr-defined]
                group["lr"] = 0.0


def algorithm_class(algo: str, warmup: str = "uniform", actor_burn_in: int = 0) -> type:
    """The SB3 class of ``algo``, with :class:`PolicyWarmup` when ``warmup == "policy"`` and
    :class:`ActorBurnIn` when ``actor_burn_in > 0`` (off-policy algorithms only).

    Saved models are plain SB3 files: ``SAC.load`` reads them, whichever class trained them.
    """
    import stable_baselines3

    algo = check_algorithm(algo)
    cls = getattr(stable_baselines3, algo.upper())
    if algo not in OFF_POLICY:
        return cls
    mixins = ((PolicyWarmup,) if warmup == "policy" else ()) + ((ActorBurnIn,) if actor_burn_in > 0 else ())
    if not mixins:
        return cls
    return type(cls.__name__, (*mixins, cls), {"__module__": __name__, "actor_burn_in": int(actor_burn_in)})


def _policy_kwargs(kwargs: dict[str, Any]) -> dict[str, Any]:
    """Turn the readable ``policy_kwargs`` of the file into SB3's (``activation_fn = "ReLU"`` -> ``torch.nn.ReLU``)."""
    import torch

    out = dict(kwargs)
    if isinstance(out.get("activation_fn"), str):
        name = out["activation_fn"]
        if not isinstance(getattr(torch.nn, name, None), type):
            raise TrainingError(f"hyperparameter policy_kwargs.activation_fn: torch.nn has no {name!r}")
        out["activation_fn"] = getattr(torch.nn, name)
    return out


def _last_linear(module: Any) -> Any:
    """The last ``torch.nn.Linear`` of ``module`` (itself, or the last one inside a ``Sequential``)."""
    import torch

    layers = [m for m in module.modules() if isinstance(m, torch.nn.Linear)]
    if not layers:
        raise TypeError(f"no linear layer in {module}")
    return layers[-1]


def zero_final_layer(model: Any, log_std_init: float | None = None) -> None:
    """Zero the actor's last layer so that the deterministic action is exactly 0 (the base controller alone).

    SAC: the mean head ``actor.mu``; without gSDE the log-std head gets zero weights and bias
    ``log_std_init`` (a state-independent initial std), with gSDE ``actor.log_std`` is set to
    it. TD3: the last linear layer of ``actor.mu``, copied to the target actor. PPO: the
    ``action_net``, and ``log_std`` set to ``log_std_init``.
    """
    import torch
    from stable_baselines3 import PPO, SAC, TD3

    with torch.no_grad():
        if isinstance(model, SAC):
            actor = model.policy.actor
            mean = _last_linear(actor.mu)  # a Linear, or Linear + Hardtanh with gSDE
            mean.weight.zero_()
            mean.bias.zero_()
            if log_std_init is not None:
                if isinstance(actor.log_std, torch.nn.Linear):
                    actor.log_std.weight.zero_()
                    actor.log_std.bias.fill_(log_std_init)
                else:
                    actor.log_std.fill_(log_std_init)
        elif isinstance(model, TD3):
            last = _last_linear(model.policy.actor.mu)
            last.weight.zero_()
            last.bias.zero_()
            model.policy.actor_target.load_state_dict(model.policy.actor.state_dict())
        elif isinstance(model, PPO):
            model.policy.action_net.weight.zero_()
            model.policy.action_net.bias.zero_()
            if log_std_init is not None:
                model.policy.log_std.fill_(log_std_init)
        else:
            raise TypeError(f"zero_final_layer supports SAC, TD3 and PPO, got {type(model).__name__}")


def build_model(plan: Plan, env: Any, tensorboard_log: str | None = None) -> Any:
    """A fresh SB3 model for ``plan`` on ``env``, seeded, on the CPU, its residual zeroed if asked."""
    kwargs = dict(plan.algo_kwargs)
    if "policy_kwargs" in kwargs:
        kwargs["policy_kwargs"] = _policy_kwargs(kwargs["policy_kwargs"])
    if plan.action_noise is not None:
        from stable_baselines3.common.noise import NormalActionNoise

        kwargs["action_noise"] = NormalActionNoise(np.zeros(2), float(plan.action_noise["sigma"]) * np.ones(2))
    cls = algorithm_class(plan.config.algo, plan.warmup, plan.actor_burn_in)
    try:
        model = cls(env=env, seed=plan.sb3_seed, device="cpu", verbose=0, tensorboard_log=tensorboard_log, **kwargs)
    except (TypeError, ValueError, AssertionError) as err:
        raise TrainingError(f"{cls.__name__} rejected the hyperparameters: {type(err).__name__}: {err}") from None
    if plan.zero_init:
        zero_final_layer(model, plan.log_std_init)
    return model


# ----------------------------------------------------------------------------------------------
# Files
def save_model(model: Any, path: Path) -> None:
    """``model.save`` to ``path`` (a ``.zip``) atomically."""
    atomic_write(path, model.save)


def _json_bytes(data: Any) -> bytes:
    def default(value: Any) -> Any:
        if isinstance(value, np.generic):
            return value.item()
        if isinstance(value, np.ndarray):
            return value.tolist()
        if isinstance(value, Path):
            return str(value)
        return repr(value)

    return (json.dumps(data, indent=1, default=default) + "\n").encode()


def _toml_value(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, (int, float)):
        return repr(value)
    if isinstance(value, str):
        return json.dumps(value)  # a TOML basic string
    if isinstance(value, dict):
        return "{ " + ", ".join(f"{k} = {_toml_value(v)}" for k, v in value.items()) + " }" if value else "{}"
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    raise TypeError(f"cannot write {value!r} to TOML")


def policy_toml(plan: Plan, description: str) -> str:
    """The ``policy.toml`` that makes the output folder a policy ``ffarm score`` loads."""
    lines = [f"description = {_toml_value(description)}", 'loader = "sb3"', 'model = "model.zip"',
             f"algorithm = {_toml_value(plan.config.algo.upper())}"]  # fmt: skip
    for target, kwargs in policy_wrappers(plan):
        lines += ["", "[[wrappers]]", f"target = {_toml_value(target)}", f"kwargs = {_toml_value(kwargs)}"]
    return "\n".join(lines) + "\n"


def base_fingerprint(base: str | None) -> str | None:
    """Hash of the base controller's code and configuration (to tell whether it changed since training)."""
    if base is None:
        return None
    import ffarm.control.controllers

    digest = hashlib.sha256(Path(ffarm.control.controllers.__file__).read_bytes())
    config = data_dir("baselines") / f"{base}.toml"
    if config.is_file():
        digest.update(config.read_bytes())
    return digest.hexdigest()


def latest_checkpoint(directory: Path, off_policy: bool) -> tuple[Path, Path | None, int] | None:
    """``(model, replay buffer, timesteps)`` of the newest complete checkpoint in ``directory``."""
    found = []  # model files are written last, so a listed model is complete
    for path in directory.glob("model_*_steps.zip"):
        match = re.fullmatch(r"model_(\d+)_steps\.zip", path.name)
        if not match:
            continue
        steps = int(match[1])
        buffer = directory / f"model_replay_buffer_{steps}_steps.pkl"
        if off_policy and not buffer.is_file():
            continue
        found.append((steps, path, buffer if off_policy else None))
    if not found:
        return None
    steps, path, buffer = max(found)
    return path, buffer, steps


# ----------------------------------------------------------------------------------------------
# Callbacks
def accumulate(running: dict[str, float], info: dict[str, Any], dt: float) -> None:
    """Add one agent step's ``p_pos`` (m s) and energy (V^2 s) to ``running``: every control
    period's, from ``info["step_infos"]`` under :class:`ffarm.environments.wrappers.ActionRepeat`."""
    for period in info.get("step_infos", (info,)):
        running["p_pos"] += dt * float(period["tracking_error"])
        running["energy"] += dt * float(np.sum(np.square(period["voltage"])))


def _callbacks():
    """The callback classes (defined lazily: SB3 is an optional dependency of ffarm)."""
    from stable_baselines3.common.callbacks import CheckpointCallback, EvalCallback

    class TrackingEvalCallback(EvalCallback):
        """SB3's ``EvalCallback``, replaying the same episodes at every evaluation and recording
        each episode's ``p_pos`` (m s: ``dt * sum ||x - x_d||`` over the steps), energy (V^2 s:
        ``dt * sum ||u||^2``) and failure besides its return. The history goes to
        ``history`` (and, atomically, to ``log_file``); the best model by mean return to
        ``best_path``. A fresh run is evaluated once before its first step (for a residual agent:
        the base controller alone, which becomes ``reference`` when none is given);
        ``evaluate_now()`` evaluates outside the schedule."""

        def __init__(self, eval_env: Any, *, dt: float, eval_seed: int, log_file: Path, best_path: Path,
                     history: list[dict[str, Any]] | None = None, reference: dict[str, Any] | None = None,
                     base_name: str = "base", **kwargs: Any) -> None:  # fmt: skip
            super().__init__(eval_env, log_path=None, best_model_save_path=None, verbose=0, **kwargs)
            self.dt, self.eval_seed, self.log_file, self.best_path = dt, eval_seed, log_file, best_path
            self.history = list(history or [])
            self.reference, self.base_name = reference, base_name
            if self.history:
                self.best_mean_reward = max(h["mean_reward"] for h in self.history)
            self._episodes: list[dict[str, Any]] = []
            self._running = {"p_pos": 0.0, "energy": 0.0}

        def _log_success_callback(self, locals_: dict[str, Any], globals_: dict[str, Any]) -> None:
            super()._log_success_callback(locals_, globals_)
            info = locals_["info"]
            accumulate(self._running, info, self.dt)
            if locals_["done"]:
                failed = not info.get("TimeLimit.truncated", False)
                self._episodes.append({**self._running, "failed": failed})
                self._running = {"p_pos": 0.0, "energy": 0.0}

        def _on_training_start(self) -> None:
            super()._on_training_start()
            if self.num_timesteps == 0 and not self.history:
                self.evaluate_now()
                if self.reference is None:
                    first = self.history[0]
                    self.reference = {"policy": self.base_name, **{k: first[k] for k in ("mean_reward", "p_pos", "energy", "failed")}}
                    atomic_write(self.log_file, _json_bytes({"reference": self.reference, "evaluations": self.history}))

        def evaluate_now(self) -> None:
            self.n_calls = self.eval_freq  # the schedule's condition holds for this one call
            self._on_step()
            self.n_calls = 0

        def _on_step(self) -> bool:
            if not (self.eval_freq > 0 and self.n_calls % self.eval_freq == 0):
                return True
            self.eval_env.seed(self.eval_seed)  # the same episodes at every evaluation
            self._episodes = []
            best_before = self.best_mean_reward
            start = time.perf_counter()
            keep_going = super()._on_step()
            episodes = self._episodes
            entry = {
                "timesteps": int(self.num_timesteps), "mean_reward": self.last_mean_reward,
                "p_pos": [e["p_pos"] for e in episodes], "energy": [e["energy"] for e in episodes],
                "failed": [e["failed"] for e in episodes], "wall_time": time.perf_counter() - start,
            }  # fmt: skip
            self.history = [h for h in self.history if h["timesteps"] != entry["timesteps"]] + [entry]
            self.logger.record("eval/p_pos", float(np.mean(entry["p_pos"])))
            self.logger.record("eval/energy", float(np.mean(entry["energy"])))
            self.logger.record("eval/failure_rate", float(np.mean(entry["failed"])))
            if self.best_mean_reward > best_before:
                save_model(self.model, self.best_path)
            atomic_write(self.log_file, _json_bytes({"reference": self.reference, "evaluations": self.history}))
            return keep_going

    class AtomicCheckpointCallback(CheckpointCallback):
        """SB3's ``CheckpointCallback`` writing through temporary files: the replay buffer first,
        then the model, whose presence marks a complete checkpoint."""

        def save_now(self) -> None:
            directory = Path(self.save_path)
            steps = self.num_timesteps
            if self.save_replay_buffer and getattr(self.model, "replay_buffer", None) is not None:
                buffer = directory / f"{self.name_prefix}_replay_buffer_{steps}_steps.pkl"
                tmp = buffer.with_name(f".{buffer.stem}.{os.getpid()}.tmp.pkl")
                self.model.save_replay_buffer(tmp)
                os.replace(tmp, buffer)
            save_model(self.model, directory / f"{self.name_prefix}_{steps}_steps.zip")
            # Replay buffers are large (the whole preallocated buffer): keep only the newest.
            for old in directory.glob(f"{self.name_prefix}_replay_buffer_*_steps.pkl"):
                if old.name != f"{self.name_prefix}_replay_buffer_{steps}_steps.pkl":
                    old.unlink()

        def _on_step(self) -> bool:
            if self.n_calls % self.save_freq == 0:
                self.save_now()
            return True

    return TrackingEvalCallback, AtomicCheckpointCallback


# ----------------------------------------------------------------------------------------------
# Training
class ZeroAction:
    """A policy-like object whose action is always 0: through the residual wrapper, the base alone."""

    def predict(self, observation: np.ndarray, state: Any = None, episode_start: Any = None,
                deterministic: bool = True) -> tuple[np.ndarray, None]:  # fmt: skip
        return np.zeros((len(observation), 2), dtype=np.float32), None


def reference_evaluation(plan: Plan) -> dict[str, Any] | None:
    """The base controller alone on the evaluation episodes (``None`` without a base)."""
    from stable_baselines3.common.evaluation import evaluate_policy

    base = plan.config.base or "dsc"
    env = make_vec(plan.scenario, plan.eval_env_kwargs, 1, wrapper_chain(base, {"scale": 1.0}))
    env.seed(EVAL_SEED)
    dt = env.get_attr("unwrapped")[0].dt
    totals: list[dict[str, float]] = []
    running = {"p_pos": 0.0, "energy": 0.0}

    def collect(locals_: dict[str, Any], globals_: dict[str, Any]) -> None:
        info = locals_["info"]
        accumulate(running, info, dt)
        if locals_["done"]:
            totals.append(dict(running, failed=not info.get("TimeLimit.truncated", False)))
            running.update(p_pos=0.0, energy=0.0)

    rewards, _ = evaluate_policy(ZeroAction(), env, n_eval_episodes=plan.n_eval_episodes, return_episode_rewards=True,
                                 warn=False, callback=collect)  # fmt: skip
    env.close()
    return {"policy": base, "mean_reward": float(np.mean(rewards)), "p_pos": [t["p_pos"] for t in totals],
            "energy": [t["energy"] for t in totals], "failed": [t["failed"] for t in totals]}  # fmt: skip


@dataclass
class TrainResult:
    model_path: Path
    timesteps: int
    wall_time: float
    metadata: dict[str, Any]


def _versions() -> dict[str, str]:
    import stable_baselines3
    import torch

    from ffarm import __version__

    return {"ffarm": __version__, "stable_baselines3": stable_baselines3.__version__, "torch": torch.__version__,
            "gymnasium": gym.__version__, "numpy": np.__version__, "python": platform.python_version()}  # fmt: skip


def _tensorboard_dir(work: Path) -> str | None:
    try:
        import tensorboard  # noqa: F401
    except ImportError:
        return None
    return str(work / "tensorboard")


def _progress_available() -> bool:
    try:
        import rich  # noqa: F401
        import tqdm  # noqa: F401
    except ImportError:
        return False
    return True


def train(config: TrainConfig, log: Callable[[str], None] = print) -> TrainResult:
    """Train (or resume) the run described by ``config``; write the model, policy file, metadata and curve."""
    import torch

    started = time.perf_counter()  # wall time of this segment: setup, reference, training, evaluations, files
    plan = make_plan(config)
    torch.set_num_threads(config.threads)
    out, work = Path(config.out), config.work
    out.mkdir(parents=True, exist_ok=True)
    (work / "checkpoints").mkdir(parents=True, exist_ok=True)
    meta_path = out / "metadata.json"
    previous = json.loads(meta_path.read_text()) if config.resume and meta_path.is_file() else {}
    history_path = out / EPISODE_LOG
    history = json.loads(history_path.read_text()) if config.resume and history_path.is_file() else {}

    checkpoint = latest_checkpoint(work / "checkpoints", config.algo in OFF_POLICY) if config.resume else None
    if config.resume and checkpoint is None:
        log(f"ffarm train: --resume: no checkpoint in {work / 'checkpoints'}; starting afresh")
    train_env = plan_vec(plan, plan.train_env_kwargs, plan.n_envs, work / "monitor", plan.vec_env,
                         plan.reward_terms if config.residual else None)  # fmt: skip
    tb = _tensorboard_dir(work)
    if checkpoint is None:
        model = build_model(plan, train_env, tb)
        start_steps = 0
    else:
        path, buffer, start_steps = checkpoint
        model = algorithm_class(config.algo, plan.warmup, plan.actor_burn_in).load(path, env=train_env, device="cpu", tensorboard_log=tb)
        if buffer is not None:
            model.load_replay_buffer(buffer)
        seed = int(np.random.SeedSequence([plan.sb3_seed, start_steps]).generate_state(1)[0]) % 2**30 + RESUME_SEED_FLOOR
        model.set_random_seed(seed)
        log(f"ffarm train: resuming from {path.name} at timestep {model.num_timesteps}")
    # The base alone on the evaluation episodes: a residual agent's initial evaluation is exactly
    # that (zero residual); a scratch agent's reference is run separately.
    reference = history.get("reference") or (None if config.residual else reference_evaluation(plan))
    eval_env = plan_vec(plan, plan.eval_env_kwargs, 1)
    dt = float(eval_env.get_attr("unwrapped")[0].dt)
    TrackingEvalCallback, AtomicCheckpointCallback = _callbacks()
    evaluations = [h for h in history.get("evaluations", []) if h["timesteps"] <= start_steps]
    eval_cb = TrackingEvalCallback(eval_env, dt=dt, eval_seed=EVAL_SEED, log_file=history_path,
                                   best_path=work / "best_model.zip", history=evaluations, reference=reference, base_name=config.base or "dsc",
                                   n_eval_episodes=plan.n_eval_episodes, eval_freq=max(plan.eval_freq // plan.n_envs, 1))  # fmt: skip
    checkpoint_cb = AtomicCheckpointCallback(max(plan.checkpoint_freq // plan.n_envs, 1), str(work / "checkpoints"),
                                             name_prefix="model", save_replay_buffer=config.algo in OFF_POLICY)  # fmt: skip
    remaining = plan.timesteps - start_steps
    progress = config.progress and _progress_available()
    status = "finished"
    try:
        if remaining > 0:
            from stable_baselines3.common.callbacks import CallbackList

            callbacks = CallbackList([eval_cb, checkpoint_cb])
            model.learn(remaining, callback=callbacks, reset_num_timesteps=start_steps == 0, progress_bar=progress,
                        tb_log_name=f"{config.algo}_{config.seed}")  # fmt: skip
    except KeyboardInterrupt:
        status = "interrupted"
        checkpoint_cb.save_now()
        log(f"ffarm train: interrupted at timestep {model.num_timesteps}; checkpoint saved, rerun with --resume")
    finally:
        train_env.close()
    segments = [*previous.get("segments", []), {"from_timestep": start_steps, "to_timestep": int(model.num_timesteps),
                                                 "wall_time_s": None, "status": status}]  # fmt: skip
    if status == "finished":
        if not eval_cb.history or eval_cb.history[-1]["timesteps"] != model.num_timesteps:
            eval_cb.evaluate_now()  # the final model's evaluation
        save_model(model, out / "model.zip")
        from ffarm.learning.residual import UNITS

        target = plan.residual_kwargs["target"] if plan.residual_kwargs else ""
        description = (f"{config.algo.upper()} {target} residual on the '{config.base}' baseline, scale "
                       f"{plan.residual_scale:g} {UNITS.get(target, '')}"
                       if config.residual else f"{config.algo.upper()} from scratch (no base controller)")  # fmt: skip
        atomic_write(out / "policy.toml", policy_toml(plan, f"{description}; trained on '{plan.scenario.name}' "
                                                           f"with ffarm train (see metadata.json)").encode())  # fmt: skip
    eval_env.close()
    segments[-1]["wall_time_s"] = time.perf_counter() - started
    metadata = {
        "command": config.command or None,
        "status": status,
        "algorithm": config.algo.upper(),
        "mode": "residual" if config.residual else "scratch",
        "base": config.base,
        "base_fingerprint": base_fingerprint(config.base),
        "scenario": plan.scenario.name,
        "seed": config.seed,
        "seeds": {
            "sb3": plan.sb3_seed,
            "training_envs": [plan.sb3_seed + i for i in range(plan.n_envs)],
            "evaluation_env": EVAL_SEED,
            "note": "training environments are seeded once and continue their own random streams; the periodic "
                    f"evaluations replay an environment seeded {EVAL_SEED}; ffarm score uses seeds 0..N-1, never used here",
        },  # fmt: skip
        "timesteps": int(model.num_timesteps),
        "wall_time_s": float(sum(s["wall_time_s"] for s in segments)),
        "segments": segments,
        "threads": config.threads,
        "n_envs": plan.n_envs,
        "vec_env": plan.vec_env,
        "residual_wrapper": plan.residual_kwargs,
        "action_repeat": plan.action_repeat,
        "train_env_kwargs": plan.train_env_kwargs,
        "eval_env_kwargs": plan.eval_env_kwargs,
        "hyperparams": plan.hyperparams,
        "hyperparams_file": str(config.hyperparams or f"baselines/{HYPERPARAMS_FILE}"),
        "reference": eval_cb.reference,
        "final_evaluation": eval_cb.history[-1] if eval_cb.history else None,
        "versions": _versions(),
        "machine": {"platform": platform.platform(), "cpus": os.cpu_count()},
        "finished_at": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
    }
    atomic_write(meta_path, _json_bytes(metadata))
    if status == "finished":
        try:
            plot_training_curve(out / EPISODE_LOG, out / "training_curve.png", title=f"{config.algo.upper()} "
                                f"{metadata['mode']} on {plan.scenario.name}, seed {config.seed}")  # fmt: skip
        except ImportError as err:
            log(f"ffarm train: no training curve ({err}); install matplotlib")
    return TrainResult(out / "model.zip", int(model.num_timesteps), metadata["wall_time_s"], metadata)


def plot_training_curve(history_file: Path, png: Path, title: str = "") -> None:
    """Evaluation ``p_pos`` and energy (mean and range over the episodes) against timesteps, and
    the base controller alone on the same episodes."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    data = json.loads(Path(history_file).read_text())
    runs = sorted(data["evaluations"], key=lambda h: h["timesteps"])
    steps = np.array([h["timesteps"] for h in runs])
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.8))
    for ax, key, label in ((axes[0], "p_pos", "p_pos (m s)"), (axes[1], "energy", "energy (V² s)")):
        values = [np.asarray(h[key]) for h in runs]
        ax.plot(steps, [v.mean() for v in values], "o-", ms=3, label="agent (mean)")
        ax.fill_between(steps, [v.min() for v in values], [v.max() for v in values], alpha=0.2, lw=0, label="agent (range)")
        if data.get("reference"):
            ref = np.asarray(data["reference"][key])
            ax.axhline(ref.mean(), color="k", ls="--", lw=1, label=f"{data['reference']['policy']} alone")
        ax.xaxis.set_major_formatter(matplotlib.ticker.FuncFormatter(lambda x, _: f"{x / 1000:g}k"))
        ax.set_xlabel("timesteps")
        ax.set_ylabel(label)
        if key == "energy":  # a diverging or chattering episode costs orders of magnitude more energy
            ax.set_yscale("log")
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8)
    fig.suptitle(title + f" (evaluation: {len(runs[0]['p_pos']) if runs else 0} held-out episodes)", fontsize=10)
    fig.tight_layout()
    tmp = png.with_name(f".{png.stem}.{os.getpid()}.tmp.png")
    fig.savefig(tmp, dpi=110)
    plt.close(fig)
    os.replace(tmp, png)


# ----------------------------------------------------------------------------------------------
# Command line
def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.description = "Train a residual RL policy on top of the DSC (or from scratch) with Stable-Baselines3 (see ffarm.learning.training)."
    parser.add_argument("--algo", default="sac", help=f"algorithm: {', '.join(ALGORITHMS)} (default: sac)")
    parser.add_argument("--scenario", default=DEFAULT_SCENARIO, help=f"scenario name or .toml spec (default: {DEFAULT_SCENARIO})")
    parser.add_argument("--timesteps", type=int, default=None, metavar="N", help="agent steps, over all environments (default: the table's n_timesteps)")
    parser.add_argument("--seed", type=int, default=0, metavar="S", help="seed (training envs use 10000 + 100 S + i; default 0)")
    parser.add_argument("--out", required=True, metavar="DIR", help="output folder: model.zip, policy.toml, metadata.json, training_curve.png")
    parser.add_argument("--work-dir", default=None, metavar="DIR", help="checkpoints, best model, logs (default: OUT/work)")
    parser.add_argument("--base", default="dsc", metavar="NAME", help="base controller of the residual, or 'none' to learn from scratch (default: dsc)")
    parser.add_argument("--hyperparams", default=None, metavar="FILE", help=f"hyperparameter file (default: baselines/{HYPERPARAMS_FILE})")
    parser.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                        help="override a hyperparameter (TOML value; dotted keys, e.g. env.duration=5); repeatable")  # fmt: skip
    parser.add_argument("--threads", type=int, default=1, metavar="N", help="torch threads (default 1; results depend on it)")
    parser.add_argument("--resume", action="store_true", help="continue from the newest checkpoint in the work folder")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")


def command_text(args: argparse.Namespace) -> str:
    """The ``ffarm train`` command that reproduces ``args`` (every option spelled out)."""
    parts = ["ffarm train", "--algo", args.algo, "--scenario", args.scenario]
    if args.timesteps is not None:
        parts += ["--timesteps", str(args.timesteps)]
    parts += ["--seed", str(args.seed), "--out", args.out]
    if args.work_dir:
        parts += ["--work-dir", args.work_dir]
    if args.base != "dsc":
        parts += ["--base", args.base]
    if args.hyperparams:
        parts += ["--hyperparams", args.hyperparams]
    for item in args.overrides:
        parts += ["--set", item]
    if args.threads != 1:
        parts += ["--threads", str(args.threads)]
    return " ".join(parts[:2] + [shlex.quote(p) for p in parts[2:]])


def run(args: argparse.Namespace) -> int:
    try:
        config = TrainConfig(
            algo=args.algo, scenario=args.scenario, timesteps=args.timesteps, seed=args.seed, out=args.out,
            work_dir=args.work_dir, base=None if args.base.lower() == "none" else args.base,
            hyperparams=args.hyperparams, overrides=list(args.overrides), threads=args.threads, resume=args.resume,
            progress=not args.no_progress, command=command_text(args),
        )  # fmt: skip
        result = train(config, log=lambda message: print(message, file=sys.stderr))
    except TrainingError as err:
        print(f"ffarm train: error: {err}", file=sys.stderr)
        return 2
    meta = result.metadata
    if meta["status"] != "finished":
        return 130
    final, ref = meta["final_evaluation"], meta["reference"]
    line = f"ffarm train: {result.timesteps} timesteps in {result.wall_time:.0f} s -> {result.model_path}"
    if final and ref:
        line += (f"; evaluation p_pos {np.mean(final['p_pos']):.4g} m s, energy {np.mean(final['energy']):.4g} V² s "
                 f"({ref['policy']} alone: {np.mean(ref['p_pos']):.4g} m s, {np.mean(ref['energy']):.4g} V² s)")  # fmt: skip
    print(line)
    return 0
