"""The Gymnasium environments: the frozen configuration, the simulation batch, the single and the vector env, wrappers, rendering.

``gym.make("FreeFloatingArm-v0")`` builds :class:`FreeFloatingArmEnv`; ``gym.make_vec(...,
vectorization_mode="vector_entry_point")`` builds :class:`FreeFloatingArmVectorEnv`. Both are
thin shells around :class:`~ffarm.environments.batch.ArmBatch`, built from one
:class:`EnvConfig`.
"""

from ffarm.environments.arm import FreeFloatingArmEnv
from ffarm.environments.config import EnvConfig
from ffarm.environments.vector import FreeFloatingArmVectorEnv
from ffarm.environments.wrappers import ActionRepeat, FlatObservation

__all__ = ["ActionRepeat", "EnvConfig", "FlatObservation", "FreeFloatingArmEnv", "FreeFloatingArmVectorEnv"]
