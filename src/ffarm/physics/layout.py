"""The flat row layouts the compiled kernels write and the environments read: one definition each.

The step kernels of :mod:`ffarm.physics.kernels` write each environment's observation into a
row of :data:`OBS_SIZE` numbers and its info quantities into a row of :data:`AUX_SIZE`; the
environments cut those rows into Gymnasium's ``Dict`` observation and ``info``. Both read the
offsets below, so the order of a key is decided here and nowhere else. Offsets are plain
module-level integers, which numba compiles in as constants.
"""

from __future__ import annotations

import itertools


def _offsets(sizes: dict[str, int]) -> dict[str, slice]:
    """Consecutive ``slice``s for keys of the given sizes, in order."""
    starts = itertools.accumulate(sizes.values(), initial=0)
    return {key: slice(start, start + size) for (key, size), start in zip(sizes.items(), starts)}


# ----------------------------------------------------------------------------------------------
# Observation row: the keys of the Dict observation, their sizes, in the docstring table's order.
OBSERVATION_KEYS: dict[str, int] = {
    "ee_pos": 2,
    "ee_vel": 2,
    "target_pos": 2,
    "target_vel": 2,
    "target_acc": 2,
    "base_pose": 3,
    "base_vel": 3,
    "joint_pos": 2,
    "joint_vel": 2,
    "joint_acc": 2,
    "torque": 2,
    "torque_rate": 2,
    "time": 1,
}
OBS_SLICES: dict[str, slice] = _offsets(OBSERVATION_KEYS)
OBS_SIZE = sum(OBSERVATION_KEYS.values())
OBS_EE_POS = OBS_SLICES["ee_pos"].start  # ee_pos, ee_vel are consecutive
OBS_TARGET = OBS_SLICES["target_pos"].start  # target_pos, target_vel, target_acc are consecutive
OBS_BASE_POSE = OBS_SLICES["base_pose"].start
OBS_BASE_VEL = OBS_SLICES["base_vel"].start
OBS_JOINT_POS = OBS_SLICES["joint_pos"].start
OBS_JOINT_VEL = OBS_SLICES["joint_vel"].start
OBS_JOINT_ACC = OBS_SLICES["joint_acc"].start
OBS_TORQUE = OBS_SLICES["torque"].start
OBS_TORQUE_RATE = OBS_SLICES["torque_rate"].start
OBS_TIME = OBS_SLICES["time"].start

# Keys that come from sensors and so receive observation noise; the target and the clock do not.
# Their noise is drawn as one vector of NOISE_SIZE numbers, in this order: the entries of
# ee_pos, ee_vel, then those of base_pose .. torque_rate.
MEASURED_KEYS = (
    "ee_pos",
    "ee_vel",
    "base_pose",
    "base_vel",
    "joint_pos",
    "joint_vel",
    "joint_acc",
    "torque",
    "torque_rate",
)
NOISE_SIZE = sum(OBSERVATION_KEYS[k] for k in MEASURED_KEYS)

# ----------------------------------------------------------------------------------------------
# Auxiliary row: the numeric info quantities of a step, with their sizes and kinds
# ("float", "bool", "array", "bool array"; flags are stored as 0.0 / 1.0).
INFO_KEYS: dict[str, tuple[int, str]] = {
    "reward_tracking": (1, "float"),
    "reward_voltage": (1, "float"),
    "reward_termination": (1, "float"),
    "tracking_error": (1, "float"),
    "momentum": (3, "array"),
    "voltage": (2, "array"),
    "disturbance": (2, "array"),
    "saturated": (2, "bool array"),
    "action_clipped": (1, "bool"),
    "time": (1, "float"),
}
AUX_SLICES: dict[str, slice] = _offsets({key: size for key, (size, _) in INFO_KEYS.items()})
AUX_SIZE = sum(size for size, _ in INFO_KEYS.values())
AUX_REWARD_TRACKING = AUX_SLICES["reward_tracking"].start
AUX_REWARD_VOLTAGE = AUX_SLICES["reward_voltage"].start
AUX_REWARD_TERMINATION = AUX_SLICES["reward_termination"].start
AUX_ERROR = AUX_SLICES["tracking_error"].start
AUX_MOMENTUM = AUX_SLICES["momentum"].start
AUX_VOLTAGE = AUX_SLICES["voltage"].start
AUX_DISTURBANCE = AUX_SLICES["disturbance"].start
AUX_SATURATED = AUX_SLICES["saturated"].start
AUX_CLIPPED = AUX_SLICES["action_clipped"].start
AUX_TIME = AUX_SLICES["time"].start

# ----------------------------------------------------------------------------------------------
# Configuration vector of the step kernels (one per batch).
# ``max_steps`` is the horizon in control periods, which the termination charge of the reward needs;
# ``current_limit`` (A) and ``drive_supply`` (V) are the motor drive's (plant.Drive; inf and inf: the ideal drive).
CONFIG_KEYS = (
    "dt",
    "substeps",
    "max_voltage",
    "obs_noise",
    "error_weight",
    "voltage_weight",
    "max_tracking_error",
    "max_rate",
    "max_current",
    "max_steps",
    "current_limit",
    "drive_supply",
)
(
    CFG_DT,
    CFG_SUBSTEPS,
    CFG_MAX_VOLTAGE,
    CFG_OBS_NOISE,
    CFG_ERROR_WEIGHT,
    CFG_VOLTAGE_WEIGHT,
    CFG_MAX_ERROR,
    CFG_MAX_RATE,
    CFG_MAX_CURRENT,
    CFG_MAX_STEPS,
    CFG_CURRENT_LIMIT,
    CFG_DRIVE_SUPPLY,
) = range(len(CONFIG_KEYS))
N_CONFIG = len(CONFIG_KEYS)

# Termination codes written by the step kernels (the environments' ``info["termination_code"]``),
# and the reason of each (``ffarm.TERMINATION_REASONS``; None: the episode goes on or was truncated).
NOT_DONE, NON_FINITE, RUNAWAY, TRACKING_BOUND = 0, 1, 2, 3
REASONS = {
    NOT_DONE: None,
    NON_FINITE: "non-finite state",
    RUNAWAY: "runaway state",
    TRACKING_BOUND: "tracking error bound",
}
