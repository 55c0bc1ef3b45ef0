"""The entry points of the registered ids: the environments of :func:`ffarm.environments.mixture.with_overrides`
(an argument given over a mixture's reaches every member)."""

from __future__ import annotations

from typing import Any

from ffarm.environments.arm import FreeFloatingArmEnv
from ffarm.environments.mixture import with_overrides
from ffarm.environments.vector import FreeFloatingArmVectorEnv


def make_env(**kwargs: Any) -> FreeFloatingArmEnv:
    """``gym.make``'s: :class:`~ffarm.environments.arm.FreeFloatingArmEnv` of :func:`with_overrides`."""
    return FreeFloatingArmEnv(**with_overrides(kwargs))


def make_vector_env(num_envs: int = 1, **kwargs: Any) -> FreeFloatingArmVectorEnv:
    """``gym.make_vec``'s: :class:`~ffarm.environments.vector.FreeFloatingArmVectorEnv` of :func:`with_overrides`."""
    return FreeFloatingArmVectorEnv(num_envs, **with_overrides(kwargs))


make_env.metadata = FreeFloatingArmEnv.metadata  # type: ignore[attr-defined]  # what gym.make reads off an entry point
