"""What a training run is: the hyperparameter file, ``--set`` overrides, :class:`TrainConfig`
(the user's choices) and :class:`Plan` (those choices resolved and checked), and the seeds.

## Hyperparameters

Read from ``baselines/hyperparams.toml`` (rl-baselines3-zoo style; ``--hyperparams FILE``
for another file), table ``[residual.<algo>]`` or ``[scratch.<algo>]``; ``--set KEY=VALUE``
(TOML values, dotted keys such as ``policy_kwargs.net_arch=[64,64]``) overrides one entry.
Keys of :data:`FFARM_KEYS` are read by ffarm; every other key is a keyword argument of the SB3
algorithm's constructor, checked against its signature before anything is built, and so are
the values with a known domain (``gamma`` in (0, 1], ``batch_size >= 1``, every number finite:
:mod:`ffarm.learning.domains`). A table's ``search`` sub-table (``[residual.ppo.search]``) holds
the ranges ``ffarm tune rl:<algo>`` searches (:mod:`ffarm.tuning.space`), not a hyperparameter:
:func:`load_hyperparams` leaves it out and :func:`load_search` reads it.

The residual wrapper's training-only reward terms (``residual_penalty``,
``log_error_weight``) and the training horizon (``env.duration``) are hyperparameters too;
the periodic evaluations use the scenario's full horizon and the environment's reward (with
the training ``error_weight`` and ``voltage_weight``).

## Seeds

The protocol's splits (:mod:`ffarm.evaluation.seeds`, docs/protocol.md): training seeds for
training, validation seeds for choosing, test seeds (0-9999) for scoring only. ``--seed S``
seeds SB3 (torch, numpy, the action space) and the training environments with
``10_000 + 100 S + i`` (environment ``i``; ``30_000 + 100 (S - 100) + i`` from ``S = 100`` on,
so always training seeds), which then continue their own random streams. With more than 100
environments a seed's block grows to ``B = 100 ceil(n_envs / 100)`` seeds: ``10_000 + B S``
while the block fits below 20_000, then ``30_000 + B (S - 10_000 // B)`` (:func:`training_seed`),
so every environment seed is a training seed, the seeds of two ``--seed`` values with the same
``n_envs`` are disjoint, and a run of at most 100 environments keeps the seeds it always had
(SB3 needs them below 2^32: a larger ``--seed`` is refused). The periodic
evaluations, which choose the best checkpoint, replay the same validation episodes: seeds
``20_000 + j`` for episode ``j``, or ``--eval-seeds``, which refuses any seed outside the
validation split. No scored episode is ever a training or validation episode. A resumed run
reseeds from ``(S, timestep)`` (reproducible, though not identical to an uninterrupted run).
Same seed, same thread count, same machine: same model.

Nothing here imports torch or Stable-Baselines3 at import time (SB3 is the optional extra
``rl``): :func:`make_plan` imports SB3 only to read the algorithm's constructor signature.
"""

from __future__ import annotations

import copy
import inspect
import math
import tomllib
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ffarm.environments.registration import Scenario, load_scenario
from ffarm.evaluation.errors import UsageError
from ffarm.evaluation.seeds import TRAINING_FROM, TRAINING_SEEDS, check_split, parse_seeds
from ffarm.files import Json, Kwargs, data_dir
from ffarm.learning.domains import DomainError, check_domains
from ffarm.physics.nominal import NominalModel

ALGORITHMS = ("sac", "td3", "ppo")
OFF_POLICY = ("sac", "td3")
TRAIN_SEED_BASE = 10_000  # training environments: TRAIN_SEED_BASE + block * seed + i (training_seed)
SEED_STRIDE = 100  # a seed's block of environment seeds: the smallest multiple of this that holds n_envs
MAX_ENV_SEED = 2**32 - 1  # numpy.random.seed (SB3's set_random_seed) takes seeds below 2^32
EVAL_SEED = 20_000  # evaluation episode j is reset with seed EVAL_SEED + j
RESUME_SEED_FLOOR = 100_000  # a resumed run's seeds are drawn at or above this
# Training env arguments the evaluation env shares: the reward's weights, and what the agent observes
# (its network's input: a positions-only agent cannot be evaluated on the full observation). The
# others (the horizon, the spreads) are the scenario's own in evaluation.
SHARED_WITH_EVALUATION = ("error_weight", "voltage_weight", "observation")
DEFAULT_SCENARIO = "uncertain"
HYPERPARAMS_FILE = "hyperparams.toml"
SEARCH_TABLE = "search"  # [<mode>.<algo>.search]: ffarm tune's ranges, not a hyperparameter
RESIDUAL_WRAPPER = "ffarm.learning.residual:ResidualWrapper"  # the policy.toml target of the residual wrapper
SPATIAL_RESIDUAL_WRAPPER = "ffarm.learning.spatial:SpatialResidualWrapper"  # and of the spatial one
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
    "base_kwargs": "the base's gains or options over its baselines/<base>.toml, e.g. a tuned row's (residual mode)",
    "normalize_reward": "scale the training rewards by a running std of the discounted return (SB3 VecNormalize, norm_obs off)",
    "action_repeat": "hold each agent action for this many control periods (ffarm.environments.wrappers.ActionRepeat); timesteps count agent steps",
    "residual_penalty": "training reward weight of ||a||^2 per step (residual mode; not used in scoring)",
    "log_error_weight": "training reward weight of log(1 + ||x - x_d|| / log_error_scale) (residual mode, or scratch on vec_env 'native')",
    "log_error_scale": "m: where that logarithmic term bends (default 0.01)",
    "zero_init": "zero the actor's final layer, so that the initial policy is the base controller",
    "log_std_init": "SAC: initial log std of the policy (bias of the zeroed log-std head)",
    "warmup": "'policy' (warm-up steps sample the policy) or 'uniform' (SB3's uniform random actions)",
    "actor_burn_in": "off-policy: agent steps during which only the critic learns (actor learning rate 0)",
    "action_noise": "TD3: { kind = 'normal', sigma = ... } in normalized action units",
    "env": "training environment arguments (e.g. duration, voltage_weight) over the scenario's",
    "eval_freq": "evaluate every this many agent steps",
    "n_eval_episodes": "episodes per evaluation (the scenario's full horizon; --eval-seeds overrides)",
    "checkpoint_freq": "checkpoint every this many agent steps",
}


class TrainingError(ValueError):
    """A bad argument or hyperparameter (``ffarm train`` exits with status 2)."""


def _parse_value(text: str) -> Any:
    """A ``--set`` value: TOML (``1e-3``, ``[64, 64]``, ``true``, ``"x"``), else the bare string."""
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text


def apply_overrides(table: Json, overrides: Sequence[str]) -> Json:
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


def check_algorithm(algo: Any) -> str:
    if not isinstance(algo, str) or algo.lower() not in ALGORITHMS:
        raise TrainingError(f"unknown --algo {algo!r}; allowed: {', '.join(ALGORITHMS)}")
    return algo.lower()


def load_hyperparams(
    algo: str, residual: bool, path: str | Path | None = None, overrides: Sequence[str] = (), spatial: bool = False
) -> Json:
    """The table ``[residual.<algo>]`` (or ``[scratch.<algo>]``; ``[residual_spatial.<algo>]`` on a
    spatial scenario) of the hyperparameter file, with ``overrides``, without its ``search`` sub-table."""
    table = _read_table(algo, residual, path, spatial)
    return apply_overrides({key: value for key, value in table.items() if key != SEARCH_TABLE}, overrides)


def load_search(algo: str, residual: bool, path: str | Path | None = None, spatial: bool = False) -> Json:
    """The ``search`` sub-table of ``[residual.<algo>]`` (or ``[scratch.<algo>]``, ``[residual_spatial.<algo>]``):
    ``ffarm tune``'s ranges, or ``{}``."""
    return dict(_read_table(algo, residual, path, spatial).get(SEARCH_TABLE, {}))


def table_name(algo: str, residual: bool, spatial: bool = False) -> str:
    """The name of the table :func:`load_hyperparams` reads, e.g. ``residual.ppo`` (``residual_spatial.ppo``)."""
    return f"{'residual_spatial' if spatial else 'residual' if residual else 'scratch'}.{algo}"


def _read_table(algo: str, residual: bool, path: str | Path | None, spatial: bool = False) -> Json:
    algo = check_algorithm(algo)
    path = Path(path) if path is not None else data_dir("baselines") / HYPERPARAMS_FILE
    try:
        data = tomllib.loads(path.read_text())
    except OSError as err:
        raise TrainingError(f"--hyperparams: cannot read {path}: {err}") from None
    except tomllib.TOMLDecodeError as err:
        raise TrainingError(f"--hyperparams: {path} is not valid TOML: {err}") from None
    mode = table_name(algo, residual, spatial).partition(".")[0]  # no spatial scratch yet
    table = data.get(mode, {}).get(algo)
    if not isinstance(table, dict):
        offered = sorted(data.get(mode, {})) if spatial else []
        hint = f" (on a spatial scenario: --algo {' or '.join(offered)})" if offered else ""
        raise TrainingError(f"--hyperparams: {path} has no table [{mode}.{algo}]{hint}")
    return table


# ----------------------------------------------------------------------------------------------
@dataclass
class TrainConfig:
    """Everything a training run depends on (besides the code): the options of ``ffarm train``,
    whose defaults are these (:mod:`ffarm.cli.train` reads them from here)."""

    algo: str = "sac"  # one of ALGORITHMS
    scenario: str = DEFAULT_SCENARIO  # scenario name or .toml spec
    timesteps: int | None = None  # agent steps over all environments; None: the table's n_timesteps
    seed: int = 0
    out: str = "runs/train"  # model.zip, policy.toml, metadata.json, evaluations.json, training_curve.png
    work_dir: str | None = None  # checkpoints, best model, logs; None: out/work
    tensorboard: str | None = None  # TensorBoard log folder; None: WORK/tensorboard when tensorboard is installed
    base: str | None = "dsc"  # base controller of the residual; None: from scratch
    hyperparams: str | None = None  # None: baselines/hyperparams.toml
    overrides: list[str] = field(default_factory=list)  # KEY=VALUE items (--set)
    threads: int = 1  # torch threads (results depend on it)
    resume: bool = False  # continue from the newest checkpoint in the work folder
    overwrite: bool = False  # replace the files ffarm train wrote to a non-empty --out (and the work folder)
    eval_seeds: str | None = None  # validation seeds of the periodic evaluations (--seeds syntax); None: EVAL_SEED + j
    progress: bool = True  # progress bar
    command: str = ""  # the command line that started the run, for the metadata

    def __post_init__(self) -> None:
        self.algo = check_algorithm(self.algo)
        for name in ("seed", "threads") + (("timesteps",) if self.timesteps is not None else ()):
            value = getattr(self, name)
            low = 0 if name == "seed" else 1
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < low:
                raise TrainingError(f"--{name} must be an integer >= {low}, got {value!r}")
        if self.base is not None:
            from ffarm.control import BASELINE_NAMES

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
    residual_kwargs: Kwargs | None  # the ResidualWrapper's arguments besides the base (None: from scratch)
    action_repeat: int
    normalize_reward: bool
    reward_terms: dict[str, float]
    zero_init: bool
    log_std_init: float | None
    warmup: str
    actor_burn_in: int
    action_noise: Kwargs | None
    train_env_kwargs: Kwargs
    eval_env_kwargs: Kwargs
    eval_freq: int
    n_eval_episodes: int
    checkpoint_freq: int
    algo_kwargs: Kwargs
    hyperparams: Json

    @property
    def residual_scale(self) -> float | None:
        return None if self.residual_kwargs is None else self.residual_kwargs["scale"]

    eval_seeds: list[int]  # validation seeds of the periodic evaluations

    @property
    def sb3_seed(self) -> int:
        return training_seed(self.config.seed, self.n_envs)


def training_seed(seed: int, n_envs: int = SEED_STRIDE) -> int:
    """The first training-environment seed of ``--seed`` ``seed`` with ``n_envs`` environments
    (environment ``i`` gets this ``+ i``), in blocks of ``B = 100 ceil(n_envs / 100)`` seeds:
    ``10_000 + B S`` while the block fits below 20_000, then ``30_000 + B (S - 10_000 // B)``.
    With ``B = 100`` (``n_envs <= 100``) this is the mapping of every earlier run."""
    if isinstance(n_envs, bool) or not isinstance(n_envs, int) or n_envs < 1:
        raise TrainingError(f"n_envs must be a positive integer, got {n_envs!r}")
    block = SEED_STRIDE * -(-n_envs // SEED_STRIDE)
    low_blocks = (TRAINING_SEEDS.stop - TRAIN_SEED_BASE) // block  # whole blocks in 10_000-19_999
    first = TRAIN_SEED_BASE + block * seed if seed < low_blocks else TRAINING_FROM + block * (seed - low_blocks)
    if first + n_envs - 1 > MAX_ENV_SEED:
        raise TrainingError(
            f"--seed {seed} with n_envs = {n_envs} would seed the training environments up to "
            f"{first + n_envs - 1}, above {MAX_ENV_SEED} (numpy's largest seed): give a smaller "
            "--seed or fewer environments"
        )
    return first


def _eval_seeds(config: TrainConfig, n_episodes: int) -> list[int]:
    """``--eval-seeds`` (validation seeds only), or ``EVAL_SEED + j`` for ``n_episodes`` episodes."""
    if config.eval_seeds is None:
        return [EVAL_SEED + j for j in range(n_episodes)]
    try:
        seeds = parse_seeds(config.eval_seeds)
        if seeds is None:
            raise UsageError("'auto' is for ffarm score; give validation seeds, e.g. 20000-20009")
        check_split(seeds, "validation", "--eval-seeds (checkpoint selection)")
    except (UsageError, ValueError) as err:
        raise TrainingError(str(err).removeprefix("--seeds: ")) from None
    return seeds


def _positive_int(table: Json, key: str, default: int) -> int:
    value = table.get(key, default)
    if isinstance(value, bool) or not isinstance(value, int) or value < 1:
        raise TrainingError(f"hyperparameter {key} must be a positive integer, got {value!r}")
    return value


def _nonnegative_int(table: Json, key: str, default: int) -> int:
    value = table.get(key, default)
    if isinstance(value, bool) or not isinstance(value, int) or value < 0:
        raise TrainingError(f"hyperparameter {key} must be a non-negative integer, got {value!r}")
    return value


def _nonnegative_number(table: Json, key: str, default: float) -> float:
    value = table.get(key, default)
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not (math.isfinite(value) and value >= 0):
        raise TrainingError(f"hyperparameter {key} must be a non-negative number, got {value!r}")
    return float(value)


def _check_algo_kwargs(algo: str, algo_kwargs: Kwargs) -> None:
    """Every key that is not ffarm's must be an argument of the SB3 algorithm's constructor."""
    import stable_baselines3

    cls = getattr(stable_baselines3, algo.upper())
    accepted = set(inspect.signature(cls.__init__).parameters) - {
        "self",
        "env",
        "seed",
        "device",
        "verbose",
        "tensorboard_log",
    }
    unknown = sorted(set(algo_kwargs) - accepted)
    if unknown:
        raise TrainingError(
            f"hyperparameter(s) {unknown} are neither ffarm keys ({', '.join(FFARM_KEYS)}) "
            f"nor arguments of {cls.__name__}"
        )


def _base_kwargs(base: str, nominal: NominalModel, value: Any) -> Kwargs:
    """The ``base_kwargs`` table, checked by building the base with it on the scenario's ``nominal`` model."""
    from ffarm.control import make_baseline

    if not isinstance(value, dict):
        raise TrainingError(f"hyperparameter base_kwargs must be a table of {base!r}'s gains or options, got {value!r}")
    try:
        make_baseline(base, nominal, **value)
    except (TypeError, ValueError) as err:
        raise TrainingError(f"hyperparameter base_kwargs: {err}") from None
    return dict(value)


def _residual_kwargs(scenario: Scenario, ffarm_keys: Kwargs, base: str) -> Kwargs:
    """The ResidualWrapper's arguments (besides the base and the reward terms), checked and
    completed with its defaults by building one (the spatial wrapper on a spatial scenario)."""
    from ffarm.environments.arm import FreeFloatingArmEnv
    from ffarm.learning.residual import ResidualWrapper

    given = {
        "target": "residual_target",
        "scale": "residual_scale",
        "include_base_action": "include_base_action",
        "include_time": "include_time",
        "fade_out": "fade_out",
    }  # wrapper argument: hyperparameter
    present = {arg: key for arg, key in given.items() if key in ffarm_keys}
    try:  # the wrapper's own checks and defaults (None has no TOML spelling: a key is given or absent)
        given_kwargs = {arg: ffarm_keys[key] for arg, key in present.items()}
        probe: Any
        if scenario.spatial:  # built with the base's gains: they are checked too
            from ffarm.learning.spatial import SpatialResidualWrapper

            probe = SpatialResidualWrapper(
                scenario.make(), base, base_kwargs=ffarm_keys.get("base_kwargs"), **given_kwargs
            )
        else:
            probe = ResidualWrapper(scenario.make(), base="zero", **given_kwargs)
    except (TypeError, ValueError) as err:
        # The wrapper's messages start with its argument's name: say which hyperparameter that is.
        key = next((key for arg, key in present.items() if str(err).startswith(arg)), "of the residual wrapper")
        raise TrainingError(f"hyperparameter {key}: {err}") from None
    kwargs = {
        "target": probe.target,
        "scale": probe.scale,
        "include_base_action": probe.include_base_action,
        "include_time": probe.include_time,
    }
    if probe.fade_out is not None:
        kwargs["fade_out"] = list(probe.fade_out)
    core = probe.unwrapped
    if scenario.spatial:
        if ffarm_keys.get("base_kwargs"):
            kwargs["base_kwargs"] = dict(ffarm_keys["base_kwargs"])
        probe.close()
        return kwargs
    try:
        assert isinstance(core, FreeFloatingArmEnv)  # a scenario's environment
        if ffarm_keys.get("base_kwargs"):
            kwargs["base_kwargs"] = _base_kwargs(base, core.nominal_model, ffarm_keys["base_kwargs"])
    finally:
        probe.close()
    return kwargs


def make_plan(config: TrainConfig) -> Plan:
    """Resolve ``config`` against the hyperparameter file and the scenario; every error names its argument."""
    try:
        scenario = load_scenario(config.scenario)
    except (ValueError, FileNotFoundError) as err:
        raise TrainingError(f"--scenario: {err}") from None
    table = load_hyperparams(config.algo, config.residual, config.hyperparams, config.overrides, scenario.spatial)
    ffarm_keys = {k: table[k] for k in table if k in FFARM_KEYS}
    algo_kwargs = {k: v for k, v in table.items() if k not in FFARM_KEYS}
    _check_algo_kwargs(config.algo, algo_kwargs)
    try:
        check_domains(config.algo, table)
    except DomainError as err:
        raise TrainingError(str(err)) from None
    algo_kwargs.setdefault("policy", "MlpPolicy")
    timesteps = config.timesteps if config.timesteps is not None else _positive_int(ffarm_keys, "n_timesteps", 100_000)
    n_envs = _positive_int(ffarm_keys, "n_envs", 1)
    training_seed(config.seed, n_envs)  # refuses a --seed beyond numpy's seeds now
    vec_env = ffarm_keys.get("vec_env", "dummy")
    if vec_env not in ("dummy", "subproc", "native"):
        raise TrainingError(f"hyperparameter vec_env must be 'dummy', 'subproc' or 'native', got {vec_env!r}")
    warmup = ffarm_keys.get("warmup", "policy" if config.residual else "uniform")
    if warmup not in ("policy", "uniform"):
        raise TrainingError(f"hyperparameter warmup must be 'policy' or 'uniform', got {warmup!r}")
    action_repeat = _positive_int(ffarm_keys, "action_repeat", 1)
    if scenario.spatial:  # what the spatial residual cannot train, before a wrapper is built
        from ffarm.learning.spatial import check_spatial_run

        try:
            check_spatial_run(config.base, vec_env, action_repeat)
        except ValueError as err:
            raise TrainingError(str(err)) from None
    residual_kwargs = _residual_kwargs(scenario, ffarm_keys, config.base) if config.base is not None else None
    if not config.residual and vec_env != "native" and ffarm_keys.get("log_error_weight"):
        raise TrainingError(
            "hyperparameter log_error_weight needs a base controller or vec_env 'native' with --base none"
        )
    normalize_reward = ffarm_keys.get("normalize_reward", False)
    if not isinstance(normalize_reward, bool):
        raise TrainingError(f"hyperparameter normalize_reward must be true or false, got {normalize_reward!r}")
    log_std_init = ffarm_keys.get("log_std_init")
    if log_std_init is not None and (isinstance(log_std_init, bool) or not isinstance(log_std_init, (int, float))):
        raise TrainingError(f"hyperparameter log_std_init must be a number, got {log_std_init!r}")
    env_table = ffarm_keys.get("env", {})
    if not isinstance(env_table, dict):
        raise TrainingError("hyperparameter env must be a table of environment arguments")
    train_env_kwargs = dict(env_table)
    eval_env_kwargs = {k: v for k, v in env_table.items() if k in SHARED_WITH_EVALUATION}
    for what, kwargs in (("training", train_env_kwargs), ("evaluation", eval_env_kwargs)):
        try:
            scenario.make(**kwargs).close()  # validates the arguments now, with the env's own message
        except (TypeError, ValueError) as err:
            raise TrainingError(f"hyperparameter env ({what} environment): {err}") from None
    noise = ffarm_keys.get("action_noise")
    if noise is not None and not (
        isinstance(noise, dict)
        and noise.get("kind", "normal") == "normal"
        and isinstance(noise.get("sigma"), (int, float))
    ):
        raise TrainingError(f"hyperparameter action_noise must be {{ kind = 'normal', sigma = number }}, got {noise!r}")
    eval_seeds = _eval_seeds(config, _positive_int(ffarm_keys, "n_eval_episodes", 4))
    return Plan(
        config=config,
        scenario=scenario,
        timesteps=timesteps,
        n_envs=n_envs,
        vec_env=vec_env,
        residual_kwargs=residual_kwargs,
        action_repeat=action_repeat,
        normalize_reward=normalize_reward,
        reward_terms={
            key: _nonnegative_number(ffarm_keys, key, default)
            for key, default in (("residual_penalty", 0.0), ("log_error_weight", 0.0), ("log_error_scale", 0.01))
        },
        zero_init=bool(ffarm_keys.get("zero_init", config.residual)),
        log_std_init=log_std_init,
        warmup=warmup,
        actor_burn_in=_nonnegative_int(ffarm_keys, "actor_burn_in", 0),
        action_noise=noise,
        train_env_kwargs=train_env_kwargs,
        eval_env_kwargs=eval_env_kwargs,
        eval_freq=_positive_int(ffarm_keys, "eval_freq", 10_000),
        n_eval_episodes=len(eval_seeds),
        eval_seeds=eval_seeds,
        checkpoint_freq=_positive_int(ffarm_keys, "checkpoint_freq", 10_000),
        algo_kwargs=algo_kwargs,
        hyperparams=table,
    )
