"""``FreeFloatingArm-v0``: the Gymnasium environment, a thin shell around :mod:`ffarm.plant`."""

from __future__ import annotations

import math
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from ffarm import plant
from ffarm.model import NominalModel
from ffarm.plant import NOMINAL_PARAMS, TRUE_PARAMS, PlantParams
from ffarm.trajectories import Trajectory, make_trajectory

PAPER_INITIAL_G = (0.0, 0.0, 0.0, -2.0, 2.0)

# Measured keys of the observation, with their sizes, in the order of the docstring's table.
OBSERVATION_KEYS = {
    "ee_pos": 2, "ee_vel": 2, "target_pos": 2, "target_vel": 2, "target_acc": 2,
    "base_pose": 3, "base_vel": 3, "joint_pos": 2, "joint_vel": 2, "joint_acc": 2,
    "torque": 2, "torque_rate": 2, "time": 1,
}  # fmt: skip
# Keys that come from sensors and so receive observation noise (the target and the clock do not).
MEASURED_KEYS = ("ee_pos", "ee_vel", "base_pose", "base_vel", "joint_pos", "joint_vel", "joint_acc", "torque", "torque_rate")


def paper_disturbance(t: float) -> np.ndarray:
    """The additive voltage disturbance of Figure 5: ``d(t) = (1.5 e^{-2t}, 0.3 cos t)`` (V)."""
    return np.array([1.5 * math.exp(-2.0 * t), 0.3 * math.cos(t)])


DISTURBANCES = {"none": None, "paper": paper_disturbance}


def _number(name: str, value: Any, *, low: float = -math.inf, high: float = math.inf,
            low_open: bool = False, integer: bool = False) -> float:
    """Validate a scalar argument; the error names the argument and the allowed range."""
    kind = "an integer" if integer else "a number"
    ok_type = isinstance(value, (int, np.integer)) if integer else isinstance(value, (int, float, np.number))
    if isinstance(value, bool) or not ok_type or not math.isfinite(value):
        raise ValueError(f"{name} must be {kind}, got {value!r}")
    if value < low or value > high or (low_open and value == low):
        bracket = "(" if low_open else "["
        raise ValueError(f"{name} must be in {bracket}{low}, {high}], got {value!r}")
    return int(value) if integer else float(value)


def _params(name: str, value: PlantParams | str | dict) -> PlantParams:
    if isinstance(value, PlantParams):
        return value
    if isinstance(value, str):
        if value not in plant.PRESETS:
            raise ValueError(f"{name} must be one of the presets {sorted(plant.PRESETS)} or a PlantParams, got {value!r}")
        return plant.PRESETS[value]
    if isinstance(value, dict):
        return PlantParams.from_dict(value)
    raise ValueError(f"{name} must be a PlantParams, a preset name or a dict, got {type(value).__name__}")


class FreeFloatingArmEnv(gym.Env):
    """A planar free-floating space robot (base + 2-link arm) tracking an end-effector trajectory.

    The base (spacecraft) is unactuated; two DC motors drive the joints. Actions are armature
    voltages. The simulated plant is the *true* one; a controller gets only the *nominal* model,
    ``env.unwrapped.nominal_model`` (kinematic, dynamic and actuator uncertainty, as in the
    paper). Defaults reproduce the paper's Section 5.

    ## Action Space

    ``Box(-1, 1, (2,), float32)``: normalized armature voltages, scaled by ``max_voltage``.
    Out-of-range actions are clipped (``info["action_clipped"]``); NaN or infinite actions
    raise ``ValueError``.

    | Num | Action | Min | Max | Unit |
    |-----|--------|-----|-----|------|
    | 0 | armature voltage of motor 1 / max_voltage | -1 | 1 | - |
    | 1 | armature voltage of motor 2 / max_voltage | -1 | 1 | - |

    ## Observation Space

    A ``Dict`` of ``float64`` boxes with everything the paper's controller measures (Remark 2).
    Sensor keys get Gaussian noise of standard deviation ``obs_noise`` (in their own unit).
    ``ffarm.wrappers.FlatObservation`` gives a flat ``float32`` view for RL.

    | Key | Size | Unit | Meaning |
    |-----|------|------|---------|
    | ee_pos | 2 | m | end-effector position x |
    | ee_vel | 2 | m/s | end-effector velocity dx |
    | target_pos | 2 | m | desired position x_d(t) |
    | target_vel | 2 | m/s | desired velocity |
    | target_acc | 2 | m/s^2 | desired acceleration |
    | base_pose | 3 | m, m, rad | base centre of mass x0, y0 and attitude th0 |
    | base_vel | 3 | m/s, m/s, rad/s | base velocity |
    | joint_pos | 2 | rad | joint angles q |
    | joint_vel | 2 | rad/s | joint rates dq |
    | joint_acc | 2 | rad/s^2 | joint accelerations ddq (under the previous voltage) |
    | torque | 2 | N m | motor torques tau = k_tau i |
    | torque_rate | 2 | N m/s | torque rates (under the previous voltage; 0 at reset) |
    | time | 1 | s | time since reset |

    ## Rewards

    ``reward = -(error_weight * ||x - x_d|| + voltage_weight * ||u / max_voltage||^2)``, per step,
    with ``u`` the applied (clipped) voltage. ``info["reward_tracking"]`` and
    ``info["reward_voltage"]`` hold the two terms.

    ## Starting State

    ``g = initial_config``, by default the paper's ``(0, 0, 0, -2, 2)``, at rest, zero current, unless randomized by
    ``joint_angle_noise`` (uniform, rad) or ``base_spin`` (initial base rate; the base's linear
    velocity is then chosen to keep the total linear momentum zero). ``reset(options={"state":
    s})`` starts from any 12-vector ``s = (g, dg, i)``.

    ## Episode End

    * Truncation: after ``duration`` seconds (30 s = 3000 steps at the default ``dt``).
    * Termination: a non-finite or runaway state (|joint rate| or |base rate| over
      ``max_rate`` rad/s, |current| over ``max_current`` A) or an end-effector farther than
      ``max_tracking_error`` m from the target. ``info["termination_reason"]`` says which;
      the observation returned is always finite.

    ## Info

    ``voltage`` (applied, after clipping, V), ``disturbance`` (V), ``saturated`` (per channel),
    ``action_clipped``, ``tracking_error`` (m), ``momentum`` (linear kg m/s, angular kg m^2/s),
    ``reward_tracking``, ``reward_voltage``, ``time``, ``termination_reason``.

    ## Arguments

    | Argument | Default | Meaning |
    |----------|---------|---------|
    | render_mode | None | "human" or "rgb_array" |
    | true_params | "true" | simulated plant: PlantParams, preset name or dict |
    | nominal_params | "nominal" | model given to controllers: PlantParams, preset name or dict |
    | trajectory | "circle" | "circle", "figure8", "setpoint", a table or a trajectory object |
    | initial_config | (0, 0, 0, -2, 2) | initial g = (x0, y0, th0, q1, q2) (m, m, rad, rad, rad) |
    | disturbance | "none" | "none" or "paper" (Figure 5's voltage disturbance) |
    | param_spread | 0.0 | per-episode randomization of the true parameters, fraction in [0, 0.5] |
    | joint_angle_noise | 0.0 | half width of the uniform initial joint angle offsets (rad) |
    | base_spin | 0.0 | initial base angular rate (rad/s) |
    | obs_noise | 0.0 | standard deviation of the sensor noise (SI units) |
    | dt | 0.01 | control period (s) |
    | substeps | 8 | RK4 steps per control period |
    | max_voltage | 250.0 | voltage of a unit action (V) |
    | duration | 30.0 | episode length before truncation (s) |
    | error_weight | 1.0 | reward weight of the tracking error (1/m) |
    | voltage_weight | 0.01 | reward weight of the squared normalized voltage |
    | max_tracking_error | 3.0 | termination bound on the tracking error (m) |
    | max_rate | 100.0 | termination bound on joint and base rates (rad/s) |
    | max_current | 1000.0 | termination bound on motor currents (A) |
    """

    metadata = {"render_modes": ["human", "rgb_array"], "render_fps": 50}

    def __init__(
        self,
        render_mode: str | None = None,
        true_params: PlantParams | str | dict = "true",
        nominal_params: PlantParams | str | dict = "nominal",
        trajectory: str | dict | Trajectory = "circle",
        initial_config: tuple[float, ...] = PAPER_INITIAL_G,
        disturbance: str = "none",
        param_spread: float = 0.0,
        joint_angle_noise: float = 0.0,
        base_spin: float = 0.0,
        obs_noise: float = 0.0,
        dt: float = 0.01,
        substeps: int = 8,
        max_voltage: float = 250.0,
        duration: float = 30.0,
        error_weight: float = 1.0,
        voltage_weight: float = 0.01,
        max_tracking_error: float = 3.0,
        max_rate: float = 100.0,
        max_current: float = 1000.0,
    ) -> None:
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be None or one of {self.metadata['render_modes']}, got {render_mode!r}")
        if disturbance not in DISTURBANCES:
            raise ValueError(f"disturbance must be one of {sorted(DISTURBANCES)}, got {disturbance!r}")
        self.render_mode = render_mode
        self.true_params = _params("true_params", true_params)
        self.trajectory = make_trajectory(trajectory)
        self.initial_config = np.array(initial_config, dtype=float)
        if self.initial_config.shape != (5,) or not np.all(np.isfinite(self.initial_config)):
            raise ValueError(f"initial_config must be 5 finite numbers (x0, y0, th0, q1, q2), got {initial_config!r}")
        self.disturbance = disturbance
        self.param_spread = _number("param_spread", param_spread, low=0.0, high=0.5)
        self.joint_angle_noise = _number("joint_angle_noise", joint_angle_noise, low=0.0, high=math.pi)
        self.base_spin = _number("base_spin", base_spin, low=-10.0, high=10.0)
        self.obs_noise = _number("obs_noise", obs_noise, low=0.0)
        self.dt = _number("dt", dt, low=0.0, high=1.0, low_open=True)
        self.substeps = _number("substeps", substeps, low=1, high=1000, integer=True)
        self.max_voltage = _number("max_voltage", max_voltage, low=0.0, low_open=True)
        self.duration = _number("duration", duration, low=self.dt)
        self.error_weight = _number("error_weight", error_weight, low=0.0)
        self.voltage_weight = _number("voltage_weight", voltage_weight, low=0.0)
        self.max_tracking_error = _number("max_tracking_error", max_tracking_error, low=0.0, low_open=True)
        self.max_rate = _number("max_rate", max_rate, low=0.0, low_open=True)
        self.max_current = _number("max_current", max_current, low=0.0, low_open=True)
        self.nominal_model = NominalModel(_params("nominal_params", nominal_params), self.dt, self.max_voltage)
        self._disturbance_fn = DISTURBANCES[disturbance]
        self.max_steps = int(round(self.duration / self.dt))

        self.action_space = spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32)
        self.observation_space = spaces.Dict(
            {k: spaces.Box(-np.inf, np.inf, shape=(n,), dtype=np.float64) for k, n in OBSERVATION_KEYS.items()}
        )
        self.plant_params = self.true_params  # this episode's plant (randomized at reset)
        self.state = plant.initial_state(self.initial_config)
        self.steps = 0
        self._last_voltage = np.zeros(2)
        self._trace: list[np.ndarray] = []
        self._renderer = None

    # ------------------------------------------------------------------------------------------
    @property
    def time(self) -> float:
        return self.steps * self.dt

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        options = {} if options is None else dict(options)
        unknown = set(options) - {"state"}
        if unknown:
            raise ValueError(f"reset options take only 'state' (a 12-vector g, dg, i), got {sorted(unknown)}")
        rng = self.np_random
        self.plant_params = self.true_params.perturbed(self.param_spread, rng) if self.param_spread else self.true_params
        if "state" in options:
            state = np.array(options["state"], dtype=float)
            if state.shape != (plant.N_STATE,) or not np.all(np.isfinite(state)):
                raise ValueError(f"options['state'] must be 12 finite numbers (g, dg, i), got {options['state']!r}")
        else:
            g = self.initial_config.copy()
            g[3:5] += rng.uniform(-self.joint_angle_noise, self.joint_angle_noise, size=2)
            dg = np.zeros(5)
            if self.base_spin:
                dg[2] = self.base_spin
                m = plant.mass_matrix(self.plant_params.robot, g)
                dg[0:2] = -np.linalg.solve(m[:2, :2], m[:2, 2:] @ dg[2:])  # zero linear momentum
            state = plant.initial_state(g, dg)
        self.state = state
        self.steps = 0
        self._last_voltage = np.zeros(2)
        self._trace = []
        obs = self._observation()
        info = {"time": 0.0, "tracking_error": float(np.linalg.norm(obs["ee_pos"] - obs["target_pos"])),
                "momentum": plant.momentum(self.plant_params.robot, state[:5], state[5:10])}
        if self.render_mode == "human":
            self.render()
        return obs, info

    def step(self, action):
        action = np.asarray(action, dtype=float)
        if action.shape != (2,):
            raise ValueError(f"action must have shape (2,), got {action.shape}")
        if not np.all(np.isfinite(action)):
            raise ValueError(f"action must be finite, got {action!r}")
        clipped = np.clip(action, -1.0, 1.0)
        voltage = clipped * self.max_voltage
        disturbance = np.zeros(2) if self._disturbance_fn is None else self._disturbance_fn(self.time)
        previous = self.state
        self.state = plant.rk4_step(self.plant_params, previous, voltage + disturbance, self.dt, self.substeps)
        self._last_voltage = voltage + disturbance
        self.steps += 1

        reason = self._termination_reason()
        if reason == "non-finite state":
            self.state = previous  # keep the observation finite; the episode ends here
        obs = self._observation()
        error = float(np.linalg.norm(obs["ee_pos"] - obs["target_pos"]))
        reward_tracking = -self.error_weight * min(error, self.max_tracking_error)
        reward_voltage = -self.voltage_weight * float(clipped @ clipped)
        terminated = reason is not None
        truncated = not terminated and self.steps >= self.max_steps
        info = {
            "time": self.time,
            "voltage": voltage,
            "disturbance": disturbance,
            "saturated": np.abs(action) >= 1.0,
            "action_clipped": bool(np.any(np.abs(action) > 1.0)),
            "tracking_error": error,
            "momentum": plant.momentum(self.plant_params.robot, self.state[:5], self.state[5:10]),
            "reward_tracking": reward_tracking,
            "reward_voltage": reward_voltage,
            "termination_reason": reason,
        }
        if self.render_mode == "human":
            self.render()
        return obs, reward_tracking + reward_voltage, terminated, truncated, info

    # ------------------------------------------------------------------------------------------
    def _termination_reason(self) -> str | None:
        s = self.state
        if not np.all(np.isfinite(s)):
            return "non-finite state"
        if np.any(np.abs(s[7:10]) > self.max_rate) or np.any(np.abs(s[10:12]) > self.max_current):
            return "runaway state"
        x = plant.ee_position(self.plant_params.robot, s[:5])
        if np.linalg.norm(x - self.trajectory(self.time)[0]) > self.max_tracking_error:
            return "tracking error bound"
        return None

    def _observation(self) -> dict[str, np.ndarray]:
        p, s, t = self.plant_params, self.state, self.time
        g, dg, current = s[:5], s[5:10], s[10:12]
        ddg = plant.accelerations(p, g, dg, current)
        target = self.trajectory(t)
        obs = {
            "ee_pos": plant.ee_position(p.robot, g),
            "ee_vel": plant.ee_velocity(p.robot, g, dg),
            "target_pos": target[0],
            "target_vel": target[1],
            "target_acc": target[2],
            "base_pose": g[:3].copy(),
            "base_vel": dg[:3].copy(),
            "joint_pos": g[3:5].copy(),
            "joint_vel": dg[3:5].copy(),
            "joint_acc": ddg[3:5],
            "torque": plant.torque(p.motor, current),
            # Torque rate under the voltage held over the last period, just before the next one (MODEL.md note 3).
            "torque_rate": p.motor.k_tau * plant.current_rate(p.motor, current, dg[3:5], self._last_voltage)
            if self.steps
            else np.zeros(2),
            "time": np.array([t]),
        }
        if self.obs_noise:
            for key in MEASURED_KEYS:
                obs[key] = obs[key] + self.obs_noise * self.np_random.standard_normal(obs[key].shape)
        return obs

    # ------------------------------------------------------------------------------------------
    def render(self):
        if self.render_mode is None:
            gym.logger.warn("render() called without a render_mode; pass render_mode='rgb_array' or 'human' to gym.make.")
            return None
        from ffarm.render import Renderer

        if self._renderer is None:
            self._renderer = Renderer(self.render_mode, self.metadata["render_fps"])
        g = self.state[:5]
        self._trace.append(plant.ee_position(self.plant_params.robot, g))
        return self._renderer.draw(
            base_pose=g[:3],
            base_size=self.plant_params.robot.b0,
            joints=plant.joint_positions(self.plant_params.robot, g),
            trace=self._trace,
            desired=self.trajectory(np.linspace(0.0, self.duration, 400))[0],
            target=self.trajectory(self.time)[0],
        )

    def close(self):
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None
