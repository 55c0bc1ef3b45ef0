"""The sensors between the simulation and the observation: which keys are observed, encoder quantisation, measurement delay.

The step kernels write the measurement of the state they reach (``obs_noise`` already added,
:mod:`ffarm.physics.kernels`); :class:`Sensors` turns those rows into what the controller
observes, for the single and the vector environment alike (both run it inside
:class:`ffarm.environments.batch.ArmBatch`):

1. **Encoder quantisation** (``encoder_resolution`` counts per revolution, 0 = ideal): the
   base attitude ``th0`` (``base_pose[2]``) and the joint angles ``q`` (``joint_pos``) are
   rounded to the nearest multiple of ``2 pi / counts`` (a mid-tread quantiser: error within
   half a count), after the noise. Nothing else is quantised: the end-effector position
   comes from a camera or an IMU (the paper's Remark 2), the base position from navigation,
   the torques from current sensors, and the rates of the full observation from their own
   sensors (tachometers, gyros).
2. **Measurement delay** (``measurement_delay`` control periods, 0 = none): every sensor key
   (:data:`ffarm.physics.layout.MEASURED_KEYS`) is the measurement of ``measurement_delay``
   periods earlier, ``obs_k = m_{max(k - d, 0)}``; the first observations of an episode
   repeat its start state's measurement. The target and the clock are the controller's own
   and are not delayed.
3. **Observed keys** (``observation``): ``"full"`` (every key of
   :data:`~ffarm.physics.layout.OBSERVATION_KEYS`) or ``"positions"`` (:data:`POSITION_KEYS`:
   positions, torques, target and time, no velocity, acceleration or torque rate): the
   environments cut the rows into the ``Dict`` of these keys.

The reward, the termination and the scored metrics stay those of the true state (the
kernels compute them before this stage; :mod:`ffarm.evaluation.rollout` samples the true state
whenever :attr:`ffarm.environments.config.EnvConfig.true_kinematics_observed` is false).
"""

from __future__ import annotations

import math

import numpy as np

from ffarm.physics import layout
from ffarm.physics.layout import MEASURED_KEYS, OBS_SLICES, OBSERVATION_KEYS

# The Dict observation's keys per ``observation`` setting. "positions" keeps what position,
# torque (current) sensors, the reference and the clock give; the target's derivatives are
# the reference's, known to the controller, not measured.
POSITION_KEYS = ("ee_pos", "target_pos", "target_vel", "target_acc", "base_pose", "joint_pos", "torque", "time")
OBSERVATIONS: dict[str, tuple[str, ...]] = {"full": tuple(OBSERVATION_KEYS), "positions": POSITION_KEYS}
VELOCITY_KEYS = tuple(key for key in OBSERVATION_KEYS if key not in POSITION_KEYS)  # what "positions" drops

ANGLE_COLUMNS = np.array([layout.OBS_BASE_POSE + 2, layout.OBS_JOINT_POS, layout.OBS_JOINT_POS + 1])  # th0, q1, q2
MEASURED_COLUMNS = np.concatenate([np.arange(layout.OBS_SIZE)[OBS_SLICES[key]] for key in MEASURED_KEYS])
MAX_DELAY = 100  # control periods: the delay line holds that many measurements per environment
MAX_RESOLUTION = 2**32  # counts per revolution (a 32-bit encoder)


def quantisation_step(counts: int) -> float:
    """The angle step ``2 pi / counts`` (rad) of an encoder, 0 for an ideal one (``counts = 0``)."""
    return 2.0 * math.pi / counts if counts else 0.0


class Sensors:
    """Quantisation and delay of ``n`` environments' measurement rows (module docstring), in place.

    ``counts``: encoder counts per revolution (0: ideal); ``delay``: control periods (0: none).
    The delay line ``past`` ``(n, delay, len(MEASURED_COLUMNS))`` holds each environment's last
    ``delay`` measurements, the one of period ``k`` in slot ``k % delay``.
    """

    def __init__(self, counts: int, delay: int, n: int) -> None:
        self.step = quantisation_step(counts)
        self.delay = int(delay)
        self.past = np.zeros((n, self.delay, len(MEASURED_COLUMNS)))

    def _quantise(self, obs: np.ndarray, rows: np.ndarray) -> None:
        if self.step:
            where = np.ix_(rows, ANGLE_COLUMNS)
            obs[where] = self.step * np.round(obs[where] / self.step)

    def reset(self, rows: np.ndarray, obs: np.ndarray) -> None:
        """Start the episodes of ``rows`` from their measurement rows ``obs`` ``(len(rows), size)``."""
        self._quantise(obs, np.arange(len(rows)))
        if self.delay:
            self.past[rows] = obs[:, None, MEASURED_COLUMNS]  # the start's measurement until d periods have run

    def observe(self, obs: np.ndarray, rows: np.ndarray, steps: np.ndarray) -> None:
        """Turn the measurements of ``rows`` (rows of ``obs``, now at periods ``steps[rows]``) into observations."""
        self._quantise(obs, rows)
        if self.delay:
            slots = steps[rows] % self.delay
            where = np.ix_(rows, MEASURED_COLUMNS)
            now = obs[where]
            obs[where] = self.past[rows, slots]  # the measurement of period k - d
            self.past[rows, slots] = now


__all__ = [
    "MAX_DELAY",
    "MAX_RESOLUTION",
    "OBSERVATIONS",
    "POSITION_KEYS",
    "VELOCITY_KEYS",
    "Sensors",
    "quantisation_step",
]
