"""Loading a Stable-Baselines3 ``.zip`` without running code from it.

SB3 keeps in the zip's ``data`` JSON, under a ``":serialized:"`` key, a cloudpickle of every
attribute JSON cannot hold (the policy class, the spaces, the schedules, the buffers' classes,
the last observation); ``BaseAlgorithm.load`` unpickles them, and unpickling runs whatever code
the file asks for. The weights (``*.pth``) are read first with ``torch.load(...,
weights_only=True)``, which refuses code (as recent SB3 versions load them too).

:func:`safe_custom_objects` gives SB3's ``custom_objects`` (values it uses *instead of*
unpickling) for every serialized key, rebuilt from the plain fields beside it:

| key | rebuilt as |
|-----|------------|
| ``policy_class``, ``rollout_buffer_class``, ``replay_buffer_class`` | the class its ``__module__`` and ``__init__`` name, imported from stable-baselines3 or sb3-contrib only |
| ``observation_space``, ``action_space`` | a ``Box`` of the recorded dtype, shape and bounds (ffarm then checks it against the scenario's) |
| ``lr_schedule``, ``clip_range``, ``clip_range_vf`` | a constant (the recorded ``ConstantSchedule`` value, else 0): schedules only drive training |
| ``train_freq``, ``action_noise``, ``_last_obs`` and the other state of a run | training-only: a default, or ``None`` |

A serialized key outside this table (or a class from another package, a space other than a
``Box``) is :class:`UnsafeModel`: ``ffarm score`` refuses the file unless ``--trust`` (SB3's
own loading, which unpickles). The shipped models need no ``--trust``.
"""

from __future__ import annotations

import importlib
import io
import json
import re
import zipfile
import zlib
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from ffarm.files import Json, Kwargs

if TYPE_CHECKING:  # the rl extra; the loaders import it when they run
    from stable_baselines3.common.base_class import BaseAlgorithm

SERIALIZED = ":serialized:"
CLASS_KEYS = ("policy_class", "rollout_buffer_class", "replay_buffer_class")
SPACE_KEYS = ("observation_space", "action_space")
SCHEDULE_KEYS = ("lr_schedule", "clip_range", "clip_range_vf")
STATE_KEYS = (
    "_last_obs",
    "_last_episode_starts",
    "_last_original_obs",
    "ep_info_buffer",
    "ep_success_buffer",
    "action_noise",
)  # a training run's state: None (learn() would rebuild it)
SB3_PACKAGES = ("stable_baselines3", "sb3_contrib")
TRUST_HINT = "--trust loads it as Stable-Baselines3 does, running that code: only for a file you trust"


class UnsafeModel(ValueError):
    """An SB3 file that cannot be loaded without unpickling part of it."""


def read_data(path: str | Path) -> Json:
    """The ``data`` JSON of SB3 zip ``path``, after checking every member's CRC; ``ValueError`` saying what is wrong."""
    try:
        with zipfile.ZipFile(path) as archive:
            for name in archive.namelist():  # reading a member whole checks its CRC
                try:
                    archive.read(name)
                except (zipfile.BadZipFile, zlib.error, EOFError) as err:
                    raise ValueError(
                        f"{path} is damaged: {name} fails its CRC check ({err}; download or copy it again)"
                    ) from None
            data = json.loads(archive.read("data"))
    except zipfile.BadZipFile as err:
        raise ValueError(
            f"{path} is not a zip file ({err}); an SB3 model is the .zip that model.save() writes"
        ) from None
    except KeyError:
        raise ValueError(f"{path} has no 'data' member: not a Stable-Baselines3 model file") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
        raise ValueError(f"cannot read {path}: {type(err).__name__}: {err}") from None
    if not isinstance(data, dict):
        raise ValueError(f"{path}: its 'data' member is not a JSON object: not a Stable-Baselines3 model file")
    return data


def _class(key: str, item: Json) -> type:
    module, init = item.get("__module__", ""), str(item.get("__init__", ""))
    match = re.match(r"<function (\w+)\.__init__ at ", init)
    if module.partition(".")[0] not in SB3_PACKAGES or not match:
        raise UnsafeModel(
            f"{key} is a class of {module or 'an unnamed module'}, not of stable-baselines3 or sb3-contrib"
        )
    try:
        cls = getattr(importlib.import_module(module), match[1])
    except (ImportError, AttributeError) as err:
        raise UnsafeModel(f"{key}: {module}.{match[1]} does not import here ({err})") from None
    if not isinstance(cls, type):
        raise UnsafeModel(f"{key}: {module}.{match[1]} is not a class")
    return cls


def _array(text: Any, shape: tuple[int, ...], dtype: np.dtype) -> np.ndarray:
    values = str(text).replace("[", " ").replace("]", " ").split()
    return np.array([float(v) for v in values], dtype=dtype).reshape(shape)


def _space(key: str, item: Json) -> Any:
    from gymnasium import spaces

    if item.get(":type:") != "<class 'gymnasium.spaces.box.Box'>":
        raise UnsafeModel(f"{key} is a {item.get(':type:')}, not a gymnasium Box")
    try:
        dtype, shape = np.dtype(item["dtype"]), tuple(int(n) for n in item["_shape"])
        return spaces.Box(_array(item["low"], shape, dtype), _array(item["high"], shape, dtype), shape, dtype)
    except (KeyError, TypeError, ValueError) as err:
        raise UnsafeModel(f"{key}: its bounds do not read back ({type(err).__name__}: {err})") from None


def _schedule(item: Json) -> Any:
    from stable_baselines3.common.utils import ConstantSchedule

    match = re.fullmatch(r"ConstantSchedule\(val=([-+0-9.eE]+|inf|nan)\)", str(item.get("value_schedule", "")))
    return ConstantSchedule(float(match[1]) if match else 0.0)


def safe_custom_objects(data: Json) -> Kwargs:
    """SB3's ``custom_objects`` for every serialized key of ``data`` (module docstring); :class:`UnsafeModel`
    naming the keys that need unpickling."""
    objects: Kwargs = {}
    unsafe: list[str] = []
    for key, item in data.items():
        if not (isinstance(item, dict) and SERIALIZED in item):
            continue
        try:
            if key in CLASS_KEYS:
                objects[key] = _class(key, item)
            elif key in SPACE_KEYS:
                objects[key] = _space(key, item)
            elif key in SCHEDULE_KEYS:
                objects[key] = _schedule(item)
            elif key == "train_freq":
                objects[key] = (1, "step")  # converted by SB3 to TrainFreq; only train() reads it
            elif key in STATE_KEYS:
                objects[key] = None
            else:
                raise UnsafeModel(f"{key} is a pickled {item.get(':type:', 'object')}")
        except UnsafeModel as err:
            unsafe.append(str(err))
    if unsafe:
        raise UnsafeModel("; ".join(unsafe))
    return objects


def _check_weights(path: str | Path) -> None:
    """:class:`UnsafeModel` unless every ``*.pth`` member of ``path`` loads with ``torch.load(weights_only=True)``."""
    import torch

    with zipfile.ZipFile(path) as archive:
        for name in (n for n in archive.namelist() if n.endswith(".pth")):
            try:
                torch.load(io.BytesIO(archive.read(name)), map_location="cpu", weights_only=True)
            except Exception as err:
                raise UnsafeModel(
                    f"{name} is not plain weights ({type(err).__name__}: {str(err).splitlines()[0]})"
                ) from None


def safe_objects(path: str | Path) -> Kwargs:
    """SB3's ``custom_objects`` for ``path`` (:func:`safe_custom_objects`), after checking its weights;
    :class:`UnsafeModel` naming ``--trust`` when the file holds code."""
    try:
        objects = safe_custom_objects(read_data(path))
        _check_weights(path)
    except UnsafeModel as err:
        raise UnsafeModel(
            f"model file {path} holds pickled Python objects that loading would run ({err}); "
            f"ffarm loads models without them; {TRUST_HINT}"
        ) from None
    return objects


def check_model(path: str | Path, trust: bool) -> None:
    """``ValueError`` (:class:`UnsafeModel` naming ``--trust``) for a file that cannot be loaded: damaged, or
    needing unpickling without ``trust``."""
    if trust:
        read_data(path)
    else:
        safe_objects(path)


def load_model(cls: type[BaseAlgorithm], path: str | Path, trust: bool) -> Any:
    """``cls.load(path)`` on the CPU: without unpickling anything (module docstring) unless ``trust``."""
    return cls.load(path, device="cpu", custom_objects=None if trust else safe_objects(path))
