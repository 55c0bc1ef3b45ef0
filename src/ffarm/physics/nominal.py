"""The prior model a controller is given: the plant's functions at the *nominal* parameters.

As in safe-control-gym, the simulated (true) plant and the model a controller may use are
separate objects. An environment exposes only this one, as ``env.unwrapped.nominal_model``;
controllers never see the true parameters.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ffarm.physics import plant
from ffarm.physics.plant import MotorParams, PlantParams, RobotParams


@dataclass(frozen=True)
class NominalModel:
    """Nominal kinematics, dynamics and motor constants, plus the sampling facts of the env.

    Attributes: ``params`` (the nominal :class:`PlantParams`), ``dt`` (s, control period),
    ``max_voltage`` (V, the action's full scale: normalized action 1 means ``max_voltage``).
    All methods take a leading batch axis like the functions of :mod:`ffarm.physics.plant`.
    """

    params: PlantParams
    dt: float
    max_voltage: float

    @property
    def robot(self) -> RobotParams:
        return self.params.robot

    @property
    def motor(self) -> MotorParams:
        return self.params.motor

    def ee_position(self, g: np.ndarray) -> np.ndarray:
        return plant.ee_position(self.robot, g)

    def ee_jacobian(self, g: np.ndarray) -> np.ndarray:
        return plant.ee_jacobian(self.robot, g)

    def mass_matrix(self, g: np.ndarray) -> np.ndarray:
        return plant.mass_matrix(self.robot, g)

    def coriolis(self, g: np.ndarray, dg: np.ndarray) -> np.ndarray:
        return plant.coriolis(self.robot, g, dg)

    def generalized(self, g: np.ndarray, dg: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(H*, J*, V*)`` at ``(g, dg)``: the paper's ``B0``, ``J0``, ``V0``."""
        return plant.generalized(self.robot, g, dg)

    def voltage_to_action(self, voltage: np.ndarray) -> np.ndarray:
        """Volts to the env's normalized action (not clipped)."""
        return np.asarray(voltage, dtype=float) / self.max_voltage
