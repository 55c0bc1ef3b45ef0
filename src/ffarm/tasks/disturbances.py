"""Additive voltage disturbances ``d(t)`` (V) on the motors' armature circuits, by name."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np


def paper_disturbance(t: float | np.ndarray) -> np.ndarray:
    """The additive voltage disturbance of Figure 5: ``d(t) = (1.5 e^{-2t}, 0.3 cos t)`` (V), shape ``(..., 2)``."""
    t = np.asarray(t, dtype=float)
    return np.stack([1.5 * np.exp(-2.0 * t), 0.3 * np.cos(t)], axis=-1)


DISTURBANCES: dict[str, Callable[[np.ndarray], np.ndarray] | None] = {"none": None, "paper": paper_disturbance}
