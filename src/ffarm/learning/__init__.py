"""Learning: residual RL on top of the DSC (or RL from scratch) with Stable-Baselines3.

* :mod:`~ffarm.learning.residual`: :class:`ResidualWrapper`, the residual agent's environment;
* :mod:`~ffarm.learning.sb3`: SB3 ``VecEnv`` adapters of the native vector environment;
* :mod:`~ffarm.learning.hyperparams`: the hyperparameter file, :class:`TrainConfig`, :class:`Plan`, the seeds;
* :mod:`~ffarm.learning.domains`: the allowed values of the SB3 hyperparameters;
* :mod:`~ffarm.learning.envs`: the wrapper chain and the training ``VecEnv``;
* :mod:`~ffarm.learning.algorithms`: zeroed residual, policy warm-up, actor burn-in, model building;
* :mod:`~ffarm.learning.callbacks`: the periodic evaluations (on the one rollout) and checkpoints;
* :mod:`~ffarm.learning.training`: :func:`train`, resuming, the output files and the training curve;
* :mod:`~ffarm.learning.zoo`: rl-baselines3-zoo's ``--conf-file`` for ffarm's environments.

The names below are imported on first use (PEP 562 ``__getattr__``): ``import ffarm.learning``
loads neither torch nor SB3, which are the optional extra ``rl``.
"""

from __future__ import annotations

import importlib
from typing import Any

_EXPORTS = {
    "ResidualWrapper": "residual",
    "FreeFloatingArmSB3VecEnv": "sb3",
    "ResidualSB3VecEnv": "sb3",
    "make_sb3_vec_env": "sb3",
    "ALGORITHMS": "hyperparams",
    "FFARM_KEYS": "hyperparams",
    "Plan": "hyperparams",
    "TrainConfig": "hyperparams",
    "TrainingError": "hyperparams",
    "apply_overrides": "hyperparams",
    "load_hyperparams": "hyperparams",
    "make_plan": "hyperparams",
    "build_env": "envs",
    "make_vec": "envs",
    "plan_vec": "envs",
    "policy_wrappers": "envs",
    "wrapper_chain": "envs",
    "ActorBurnIn": "algorithms",
    "PolicyWarmup": "algorithms",
    "algorithm_class": "algorithms",
    "build_model": "algorithms",
    "zero_final_layer": "algorithms",
    "AtomicCheckpointCallback": "callbacks",
    "EvaluationCallback": "callbacks",
    "Evaluations": "callbacks",
    "evaluate": "callbacks",
    "TrainResult": "training",
    "latest_checkpoint": "training",
    "plot_training_curve": "training",
    "policy_toml": "training",
    "train": "training",
}
__all__ = sorted(_EXPORTS)


def __getattr__(name: str) -> Any:
    if name not in _EXPORTS:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    return getattr(importlib.import_module(f"{__name__}.{_EXPORTS[name]}"), name)


def __dir__() -> list[str]:
    return sorted({*globals(), *_EXPORTS})
