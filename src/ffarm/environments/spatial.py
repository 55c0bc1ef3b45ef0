"""``FreeFloatingArm3D-v0``: the spatial free-floating robot as a Gymnasium environment (needs the ``spatial`` extra)."""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from ffarm.checks import number
from ffarm.environments.batch import actions_array
from ffarm.environments.spatial_batch import (
    CFG_KEYS,
    STEP_BAD_ACTION,
    SpatialBatch,
    info_values,
    observation_sizes,
    observation_slices,
)
from ffarm.physics.layout import NOT_DONE, REASONS
from ffarm.physics.payload import Payload, PayloadSpec
from ffarm.physics.spatial.episode import capture, perturbed, with_payload
from ffarm.physics.spatial.kernels import pack_params
from ffarm.physics.spatial.params import N_JOINT_VARIANTS, SpatialPlantParams, spatial_preset
from ffarm.physics.spatial.plant import BASE_QVEL, SpatialPlant
from ffarm.tasks.spatial import SPATIAL_DT, SPATIAL_DURATION, SpatialTrajectory, make_spatial_trajectory

# The start pose: the iiwa's elbow bent, the flange in front of the arm, 0.25-0.3 m from the circle's start.
HOME_7 = (0.0, 0.6, 0.0, -1.5, 0.0, 0.6, 0.0)


def observation(row: np.ndarray, slices: list[tuple[str, slice]]) -> dict[str, np.ndarray]:
    """The Dict observation of a batch's observation row (1-D) or rows (2-D: a leading batch axis), each entry
    a new array (``slices``: :func:`~ffarm.environments.spatial_batch.observation_slices`)."""
    if row.ndim == 1:
        row = row.copy()  # one copy; the entries are its parts
        return {key: row[columns] for key, columns in slices}
    return {key: np.ascontiguousarray(row[:, columns]) for key, columns in slices}


def check_params(value: SpatialPlantParams | str, n_joints: int, name: str) -> SpatialPlantParams:
    """``value`` (a parameter set or a preset's name) as a :class:`SpatialPlantParams` of ``n_joints``, or an
    error naming ``name`` and what is allowed."""
    if isinstance(value, str):
        return spatial_preset(value, n_joints)
    if not isinstance(value, SpatialPlantParams):
        raise TypeError(f"{name} must be a SpatialPlantParams or a preset name ('true', 'nominal'), got {value!r}")
    if value.n_joints != n_joints:
        raise ValueError(f"{name} has {value.n_joints} joints but n_joints is {n_joints}")
    return value


def grasped(plant: SpatialPlant, payload: Payload, state: np.ndarray) -> tuple[SpatialPlant, np.ndarray]:
    """The plant robot + ``payload`` and the state just after ``plant`` grasps it in ``state``
    (:func:`ffarm.physics.spatial.episode.capture`)."""
    after = SpatialPlant(with_payload(plant.params, payload))
    return after, capture(plant, after, state)


def _positive(name: str, value: float) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not (np.isfinite(value) and value > 0):
        raise ValueError(f"{name} must be a positive finite number, got {value!r}")
    return float(value)


class FreeFloatingArm3DEnv(gym.Env):
    """A spatial free-floating space robot (a 100 kg cube spacecraft and a KUKA iiwa 14 arm) tracking a 3-D circle.

    The base has six unactuated degrees of freedom; a DC motor drives each of the ``n_joints``
    joints (7, or 6 with the iiwa's joint 7 locked). Actions are armature voltages. The simulated
    plant is the *true* parameter set; ``nominal_params`` (``env.unwrapped.nominal_params``, and
    its dynamics ``env.unwrapped.nominal_plant``) is all a controller may know. Model and conventions: docs/model.md, section 9. Each control
    period integrates the mechanics (1) and the motors (3) with ``substeps`` RK4 steps under the held
    voltage, in one compiled call (:mod:`ffarm.physics.spatial.kernels`, checked against MuJoCo's
    :class:`ffarm.physics.spatial.plant.SpatialPlant`); MuJoCo renders.

    ## Action Space

    ``Box(-1, 1, (n_joints,), float32)``: normalized armature voltages, scaled by ``max_voltage``;
    out-of-range actions are clipped (``info["action_clipped"]``); NaN, infinities or the wrong
    shape raise ``ValueError``, what is not real numbers ``TypeError``, before the step.

    ## Observation Space

    A ``Dict`` of ``float64`` boxes (n = ``n_joints``):

    | Key | Size | Unit | Meaning |
    |-----|------|------|---------|
    | ee_pos | 3 | m | end-effector position x (inertial frame) |
    | ee_vel | 3 | m/s | end-effector velocity dx |
    | target_pos | 3 | m | desired position x_d(t) |
    | target_vel | 3 | m/s | desired velocity |
    | target_acc | 3 | m/s^2 | desired acceleration |
    | base_pos | 3 | m | base centre of mass r0 |
    | base_quat | 4 | - | base attitude, unit quaternion (w, x, y, z), base to inertial |
    | base_vel | 3 | m/s | base velocity, inertial frame |
    | base_ang_vel | 3 | rad/s | base angular velocity, base frame |
    | joint_pos | n | rad | joint angles q |
    | joint_vel | n | rad/s | joint rates dq |
    | torque | n | N m | joint torques tau = gear k_tau i |
    | time | 1 | s | time since reset |

    ## Rewards

    The planar environment's rule: per step ``-(error_weight * min(||x - x_d||, max_tracking_error)
    + voltage_weight * ||u / max_voltage||^2)``, plus on termination ``-(error_weight *
    max_tracking_error + n voltage_weight) * (max_steps - k)`` at step ``k``: every step not run
    is charged the worst reward a step can pay, so failing never raises the return.

    ## Starting State

    The base at the origin, unrotated; joint angles ``initial_joint_pos`` (by default ``HOME_7``,
    its first 6 for 6 joints) plus a uniform offset of half width ``joint_angle_noise`` (rad);
    zero joint rates and currents. The base at rest, or turning at ``base_spin`` (rad/s, base
    frame) with the velocity that makes the linear momentum zero (a tumbling spacecraft: the
    angular momentum is not zero, so the zero-momentum ``J*`` is wrong throughout). Drawn from the
    seed (``self.np_random``), in this order: with ``param_spread`` every true parameter times
    ``U(1 - s, 1 + s)`` (:func:`ffarm.physics.spatial.episode.perturbed`; ``env.unwrapped.plant.params``),
    a random ``payload`` (from a generator spawned from the episode's, so that it changes no other
    draw), the joint offsets.

    ## Payload

    ``payload`` (a :class:`ffarm.physics.payload.PayloadSpec` or its table: ``capture_time`` s,
    ``mass`` kg, ``offset`` m, ``radius`` m, each a number or ``[low, high]``): at the start of the
    first control period at or after ``capture_time`` the last link grasps a solid sphere at rest,
    centred ``offset`` beyond the flange; the true plant becomes robot + payload and the velocities
    jump so that the momentum is conserved (:mod:`ffarm.physics.spatial.episode`); the nominal
    model is not told. ``env.unwrapped.payload`` is the episode's payload.

    ## Episode End

    Truncation after ``duration`` s (registered with ``max_episode_steps = 2000``: 20 s at 100 Hz).
    Termination (``info["termination_code"]``, ``ffarm.TERMINATION_REASONS``): 1 a non-finite
    state (the state before the period is kept), 2 a runaway state (a joint rate or a base
    angular rate over ``max_rate`` rad/s, a current over ``max_current`` A), 3 the end-effector
    farther than ``max_tracking_error`` m from the target.

    ## Info

    ``voltage`` (V, applied), ``action_clipped``, ``tracking_error`` (m), ``momentum`` (linear
    kg m/s, then angular about the inertial origin kg m^2/s), ``reward_tracking``,
    ``reward_voltage``, ``reward_termination``, ``time`` (s), ``termination_code``; every key in
    every ``reset`` and ``step``.

    ## Arguments

    | Argument | Default | Meaning |
    |----------|---------|---------|
    | render_mode | None | "rgb_array" (MuJoCo's offscreen renderer) |
    | n_joints | 7 | 7, or 6 (joint 7 locked) |
    | true_params | "true" | simulated plant: SpatialPlantParams or preset name |
    | nominal_params | "nominal" | model given to controllers: SpatialPlantParams or preset name |
    | trajectory | None | a Circle3D, Figure8_3D, Rotating3D or its table with kind (None: Circle3D()) |
    | initial_joint_pos | HOME_7 | start joint angles (rad) |
    | joint_angle_noise | 0.0 | half width of the uniform start offsets (rad) |
    | base_spin | None | initial base angular velocity (rad/s, base frame, 3 numbers, zero linear momentum) |
    | param_spread | 0.0 | per-episode factor U(1 - s, 1 + s) on every true parameter, s in [0, 0.5] |
    | payload | None | a payload grasped mid-episode: PayloadSpec or table (section Payload) |
    | dt | 0.01 | control period (s) |
    | substeps | 4 | RK4 steps per control period |
    | max_voltage | 48.0 | voltage of a unit action (V): the maxon RE 30 supply of the planar "realistic" scenario |
    | duration | 20.0 | episode length before truncation (s) |
    | error_weight | 1.0 | reward weight of the tracking error (1/m) |
    | voltage_weight | 0.01 | reward weight of the squared normalized voltage |
    | max_tracking_error | 1.5 | termination bound on the tracking error (m) |
    | max_rate | 30.0 | termination bound on joint and base angular rates (rad/s), above the motors' no-load 24 rad/s at 48 V |
    | max_current | 1000.0 | termination bound on motor currents (A) |

    ## Version History

    * v0, ffarm 0.6: initial version; ffarm 0.9: the figure-eight and rotating targets, ``base_spin``,
      ``param_spread`` and ``payload`` (defaults unchanged), stepped by a compiled kernel (the same
      trajectories to rounding, 1e-12) and a native vector env.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 50}

    def __init__(
        self,
        render_mode: str | None = None,
        n_joints: int = 7,
        true_params: SpatialPlantParams | str = "true",
        nominal_params: SpatialPlantParams | str = "nominal",
        trajectory: SpatialTrajectory | str | dict | None = None,
        initial_joint_pos: tuple[float, ...] | None = None,
        joint_angle_noise: float = 0.0,
        base_spin: tuple[float, float, float] | None = None,
        param_spread: float = 0.0,
        payload: PayloadSpec | dict | None = None,
        dt: float = SPATIAL_DT,
        substeps: int = 4,
        max_voltage: float = 48.0,
        duration: float = SPATIAL_DURATION,
        error_weight: float = 1.0,
        voltage_weight: float = 0.01,
        max_tracking_error: float = 1.5,
        max_rate: float = 30.0,
        max_current: float = 1000.0,
    ) -> None:
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be None or one of {self.metadata['render_modes']}, got {render_mode!r}")
        if n_joints not in N_JOINT_VARIANTS:
            raise ValueError(f"n_joints must be one of {N_JOINT_VARIANTS}, got {n_joints!r}")
        if isinstance(substeps, bool) or not isinstance(substeps, int) or substeps < 1:
            raise ValueError(f"substeps must be a positive integer, got {substeps!r}")
        if isinstance(joint_angle_noise, bool) or not (0.0 <= joint_angle_noise <= np.pi):
            raise ValueError(f"joint_angle_noise must be in [0, pi] rad, got {joint_angle_noise!r}")
        self.render_mode = render_mode
        self.n = n_joints
        self.true_params = check_params(true_params, n_joints, "true_params")
        self.nominal_params = check_params(nominal_params, n_joints, "nominal_params")
        self.trajectory = make_spatial_trajectory("circle" if trajectory is None else trajectory)
        self.base_spin = np.zeros(3) if base_spin is None else np.asarray(base_spin, dtype=float)
        if self.base_spin.shape != (3,) or not np.all(np.abs(self.base_spin) <= 10.0):
            raise ValueError(f"base_spin must be 3 angular rates in [-10, 10] rad/s (base frame), got {base_spin!r}")
        self.param_spread = float(number("param_spread", param_spread, low=0.0, high=0.5))
        self.payload_spec = PayloadSpec.of(payload)
        start = HOME_7[:n_joints] if initial_joint_pos is None else initial_joint_pos
        self.initial_joint_pos = np.asarray(start, dtype=float)
        if self.initial_joint_pos.shape != (n_joints,) or not np.all(np.isfinite(self.initial_joint_pos)):
            raise ValueError(f"initial_joint_pos must be {n_joints} finite angles (rad), got {initial_joint_pos!r}")
        self.joint_angle_noise = float(joint_angle_noise)
        self.dt, self.substeps = _positive("dt", dt), substeps
        self.max_voltage, self.duration = _positive("max_voltage", max_voltage), _positive("duration", duration)
        self.error_weight = _positive("error_weight", error_weight)
        self.voltage_weight = _positive("voltage_weight", voltage_weight)
        self.max_tracking_error = _positive("max_tracking_error", max_tracking_error)
        self.max_rate, self.max_current = _positive("max_rate", max_rate), _positive("max_current", max_current)
        self.max_steps = round(self.duration / self.dt)
        self._true_plant = SpatialPlant(self.true_params)
        # MuJoCo: rendering, and M, c, J for whoever asks; this episode's true plant (drawn, then with the payload)
        self.plant = self._true_plant
        self.payload: Payload | None = None
        self._capture_step = -1 if self.payload_spec is None else self.payload_spec.capture_step(self.dt)
        self._grasped = True
        self.batch = SpatialBatch(self.true_params, 1, self.trajectory, self.settings())
        self._slices = observation_slices(n_joints)
        self.action_space = spaces.Box(-1.0, 1.0, (n_joints,), np.float32)
        bounds = {"base_quat": 1.0}
        self.observation_space = spaces.Dict(
            {
                key: spaces.Box(-bounds.get(key, np.inf), bounds.get(key, np.inf), (size,), np.float64)
                for key, size in observation_sizes(n_joints).items()
            }
        )
        self.batch.reset_rows(np.array([0]), self.plant.state(self.initial_joint_pos)[None])
        self._renderer: Any = None
        self._nominal_plant: SpatialPlant | None = None

    def settings(self) -> dict[str, float]:
        """The settings a :class:`~ffarm.environments.spatial_batch.SpatialBatch` of this environment needs."""
        return {key: float(getattr(self, key)) for key in CFG_KEYS.split()}

    @property
    def state(self) -> np.ndarray:
        """The plant's state ``(qpos, qvel, i)`` (a view: writing it sets the state)."""
        return self.batch.S[0]

    @state.setter
    def state(self, value: np.ndarray) -> None:
        self.batch.S[0] = value

    @property
    def steps(self) -> int:
        """Control periods since the reset."""
        return int(self.batch.steps[0])

    @property
    def _code(self) -> int:
        return int(self.batch.codes[0])

    @property
    def time(self) -> float:
        return self.steps * self.dt

    @property
    def nominal_plant(self) -> SpatialPlant:
        """The nominal model's own plant (its ``mass_matrix``, ``bias``, ``tip_jacobian``): all a controller may use."""
        if self._nominal_plant is None:
            self._nominal_plant = SpatialPlant(self.nominal_params)
        return self._nominal_plant

    @property
    def termination_reason(self) -> str | None:
        """Why the last step terminated (``ffarm.TERMINATION_REASONS``), else None."""
        return REASONS[self._code]

    def reset(self, *, seed: int | None = None, options: dict | None = None) -> tuple[dict[str, np.ndarray], dict]:
        if options:
            raise ValueError(f"reset takes no options, got {sorted(options)}")
        super().reset(seed=seed)
        plant, self.payload, start = self.draw_episode(self.np_random)
        self._use(plant)
        self._grasped = self.payload is None or self.payload.mass == 0.0
        self.batch.reset_rows(np.array([0]), start[None])
        return observation(self.batch.obs[0], self._slices), self._info()

    def draw_episode(
        self, rng: np.random.Generator, true_plant: SpatialPlant | None = None
    ) -> tuple[SpatialPlant, Payload | None, np.ndarray]:
        """An episode's true plant, payload and start state drawn from ``rng`` (Starting State in the class
        docstring; ``true_plant``: the plant before the spread, by default ``true_params``'). The vector
        environment draws each row's with this code from the row's generator."""
        plant = self._true_plant if true_plant is None else true_plant
        if self.param_spread:
            plant = SpatialPlant(perturbed(plant.params, self.param_spread, rng))
        payload, spec = None, self.payload_spec
        if spec is not None:  # a random payload from a child generator: every other draw is as without one
            payload = spec.draw(rng.spawn(1)[0] if spec.random else None)
        offset = rng.uniform(-self.joint_angle_noise, self.joint_angle_noise, self.n)
        return plant, payload, self._start(plant, self.initial_joint_pos + offset)

    def _start(self, plant: SpatialPlant, joint_pos: np.ndarray) -> np.ndarray:
        """The start state at ``joint_pos``: at rest, or the base turning at ``base_spin`` with zero linear momentum."""
        state = plant.state(joint_pos)
        if np.any(self.base_spin):
            qpos, qvel, _ = plant.split(state)
            qvel[3:BASE_QVEL] = self.base_spin
            m = plant.mass_matrix(qpos)  # the linear rows: m v0 + M_vw w0 = p = 0 (the joints at rest)
            qvel[:3] = -np.linalg.solve(m[:3, :3], m[:3, 3:BASE_QVEL] @ self.base_spin)
        return state

    def _grasp(self) -> None:
        """The payload's capture, once, at the start of its control period (``Payload`` in the class docstring)."""
        if self._grasped or self.steps < self._capture_step:
            return
        assert self.payload is not None
        after, self.state = grasped(self.plant, self.payload, self.state)
        self._use(after)
        self._grasped = True

    def _use(self, plant: SpatialPlant) -> None:
        """Simulate ``plant`` from now on: the batch's packed parameters and the MuJoCo plant."""
        if plant is not self.plant:
            self.plant = plant
            self.batch.P[0] = pack_params(plant.params)

    def step(self, action: Any) -> tuple[dict[str, np.ndarray], float, bool, bool, dict]:
        action = actions_array(action, (self.n,), "action")
        if np.all(np.isfinite(action)):  # a refused step changes nothing
            self._grasp()
        if self.batch.step(action[None]) == STEP_BAD_ACTION:
            raise ValueError(f"action must be finite normalized voltages, got {action!r}")
        terminated = self._code != NOT_DONE
        truncated = not terminated and self.steps >= self.max_steps
        info = self._info()
        reward = info["reward_tracking"] + info["reward_voltage"] + info["reward_termination"]
        return observation(self.batch.obs[0], self._slices), reward, terminated, truncated, info

    def _info(self) -> dict:
        values = info_values(self.batch.aux[0].copy(), self.n)  # after a reset: zero voltages, clip flag, rewards
        info: dict[str, Any] = {key: value.item() if value.ndim == 0 else value for key, value in values.items()}
        info["time"], info["termination_code"] = self.time, self._code
        return info

    def render(self) -> np.ndarray | None:
        if self.render_mode is None:
            gym.logger.warn("render() called without a render_mode; pass render_mode='rgb_array' to gym.make.")
            return None
        from ffarm.environments.spatial_render import SpatialRenderer

        if self._renderer is not None and self._renderer.plant is not self.plant:  # a drawn or grasping plant
            self.close()
        if self._renderer is None:
            self._renderer = SpatialRenderer(self.plant)
        qpos, qvel, _ = self.plant.split(self.state)
        path = self.trajectory(np.linspace(0.0, self.duration, 200))[0]
        return self._renderer.draw(qpos, qvel, path, self.trajectory(self.time)[0])

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None
