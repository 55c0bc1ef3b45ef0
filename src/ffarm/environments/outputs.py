"""The environments' spaces and their outputs: from the kernel's flat rows to Gymnasium's observation and info.

The single and the vector environment (:mod:`ffarm.environments.arm`, :mod:`ffarm.environments.vector`)
cut the kernel's observation rows ``(..., 27)`` and aux rows ``(..., 14)``
(:mod:`ffarm.physics.layout`) into their observations and infos here, batched rows or one.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from gymnasium import spaces

from ffarm.environments.wrappers import flat_size, flatten_observation
from ffarm.physics import layout
from ffarm.physics.layout import INFO_KEYS, OBS_SLICES, OBSERVATION_KEYS


def action_space() -> spaces.Box:
    """Normalized armature voltages ``u / max_voltage``, two motors."""
    return spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32)


OBSERVATION_FORMATS = ("dict", "flat")


def check_observation_format(value: Any) -> str:
    """``value`` if it is one of :data:`OBSERVATION_FORMATS`, else ``ValueError`` naming the argument."""
    if not isinstance(value, str) or value not in OBSERVATION_FORMATS:
        raise ValueError(f"observation_format must be one of {list(OBSERVATION_FORMATS)}, got {value!r}")
    return value


def observation_space(
    keys: tuple[str, ...] = tuple(OBSERVATION_KEYS), observation_format: str = "dict"
) -> spaces.Space:
    """The Dict observation of ``keys`` (of :data:`ffarm.physics.layout.OBSERVATION_KEYS`), unbounded ``float64``
    boxes; with ``observation_format="flat"`` the ``float32`` Box of its flat view (``FlatObservation``'s)."""
    space = spaces.Dict({k: spaces.Box(-np.inf, np.inf, shape=(OBSERVATION_KEYS[k],), dtype=np.float64) for k in keys})
    if observation_format == "flat":
        return spaces.Box(-np.inf, np.inf, shape=(flat_size(space),), dtype=np.float32)
    return space


def observation_dict(obs: np.ndarray, keys: tuple[str, ...] = tuple(OBSERVATION_KEYS)) -> dict[str, np.ndarray]:
    """The Dict observation of ``keys`` from flat observation rows ``(..., 27)``: views, one per key."""
    return {key: obs[..., OBS_SLICES[key]] for key in keys}


def make_observation(
    obs: np.ndarray, keys: tuple[str, ...], observation_format: str
) -> dict[str, np.ndarray] | np.ndarray:
    """The observation of ``observation_format`` from observation rows ``(..., 27)``: the Dict of
    :func:`observation_dict` (views of ``obs``) or, ``"flat"``, its flat view (a new array)."""
    obs_dict = observation_dict(obs, keys)
    return flatten_observation(obs_dict) if observation_format == "flat" else obs_dict


# The info quantities of a step in the order of the docstring's Info section: (key, where in the
# aux row, kind) from ffarm.physics.layout.
_INFO_ORDER = (
    "time",
    "voltage",
    "disturbance",
    "saturated",
    "action_clipped",
    "tracking_error",
    "momentum",
    "reward_tracking",
    "reward_voltage",
    "reward_termination",
)
INFO_LAYOUT: tuple[tuple[str, int | slice, str], ...] = tuple(
    (
        key,
        layout.AUX_SLICES[key].start if INFO_KEYS[key][1] in ("float", "bool") else layout.AUX_SLICES[key],
        INFO_KEYS[key][1],
    )
    for key in _INFO_ORDER
)


def info_values(aux: np.ndarray) -> dict[str, np.ndarray]:
    """Every numeric ``info`` quantity of a step from aux rows ``(n, 14)``, batched (views where possible).

    In the order of the env docstring's Info section; ``termination_code`` comes from the
    kernel's codes instead.
    """
    return {key: aux[:, where] > 0.5 if kind.startswith("bool") else aux[:, where] for key, where, kind in INFO_LAYOUT}


def step_info(aux: np.ndarray, code: int) -> dict[str, Any]:
    """``info`` of one environment's aux row and termination code, as Python scalars and arrays
    (of a ``reset`` too: its aux row and code ``NOT_DONE``)."""
    values = aux.tolist()
    info: dict[str, Any] = {}
    for key, where, kind in INFO_LAYOUT:
        if kind == "float":
            info[key] = values[where]
        elif kind == "bool":
            info[key] = values[where] > 0.5
        else:
            info[key] = aux[where] > 0.5 if kind == "bool array" else aux[where]
    info["termination_code"] = code
    return info
