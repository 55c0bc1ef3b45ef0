"""The Gymnasium environments: the frozen configuration, the simulation batch, the single and the vector env, wrappers, rendering.

``gym.make("FreeFloatingArm-v0")`` builds :class:`FreeFloatingArmEnv`; ``gym.make_vec(...,
vectorization_mode="vector_entry_point")`` builds :class:`FreeFloatingArmVectorEnv`. Both are
thin shells around :class:`~ffarm.environments.batch.ArmBatch`, built from one
:class:`EnvConfig`.

The names below are imported on first use, so that reading :mod:`ffarm.environments.config`
(``import ffarm`` checks the scenario specs with it) does not load numba and the kernels.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from ffarm.environments.arm import FreeFloatingArmEnv
    from ffarm.environments.config import EnvConfig
    from ffarm.environments.vector import FreeFloatingArmVectorEnv
    from ffarm.environments.wrappers import ActionRepeat, FlatObservation

_HOMES = {
    "ActionRepeat": "wrappers",
    "EnvConfig": "config",
    "FlatObservation": "wrappers",
    "FreeFloatingArmEnv": "arm",
    "FreeFloatingArmVectorEnv": "vector",
}


def __getattr__(name: str) -> Any:
    if name in _HOMES:
        return getattr(importlib.import_module(f"ffarm.environments.{_HOMES[name]}"), name)
    raise AttributeError(f"module 'ffarm.environments' has no attribute {name!r}")


__all__ = ["ActionRepeat", "EnvConfig", "FlatObservation", "FreeFloatingArmEnv", "FreeFloatingArmVectorEnv"]
