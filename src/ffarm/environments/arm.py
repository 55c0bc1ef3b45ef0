"""``FreeFloatingArm-v0``: the Gymnasium environment.

A thin shell around :class:`ffarm.environments.batch.ArmBatch` with one row: the simulation itself
(compiled kernels of :mod:`ffarm.physics.kernels`, which agree with :mod:`ffarm.physics.plant`) is shared with
the vector environment of :mod:`ffarm.environments.vector`.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any, cast

import gymnasium as gym
import numpy as np

from ffarm.environments.batch import actions_array
from ffarm.environments.config import CONFIG_ARGUMENTS, PAPER_INITIAL_G, EnvConfig, MixtureMember
from ffarm.environments.mixture import MixtureBatch, make_batch
from ffarm.environments.outputs import (
    action_space,
    check_observation_format,
    make_observation,
    observation_space,
    step_info,
)
from ffarm.environments.render import HUMAN_NEEDS, Renderer, pygame_installed
from ffarm.physics import plant
from ffarm.physics.layout import NOT_DONE, REASONS
from ffarm.physics.nominal import NominalModel
from ffarm.physics.payload import Payload, PayloadSpec
from ffarm.physics.plant import PlantParams
from ffarm.tasks.trajectories import Trajectory


def check_reset_options(options: dict | None, config: EnvConfig, name: str = "options['state']") -> np.ndarray | None:
    """The validated start state of ``reset(options=...)`` (:meth:`EnvConfig.start_state`), or None for the configured start."""
    options = {} if options is None else options
    if not isinstance(options, dict):
        raise TypeError(f"reset options must be a dict (or None), got {type(options).__name__}")
    unknown = set(options) - {"state"}
    if unknown:
        raise ValueError(f"reset options take only 'state' (a 12-vector g, dg, i), got {sorted(unknown)}")
    if "state" not in options:
        return None
    return config.start_state(options["state"], name)


class FreeFloatingArmEnv(gym.Env):
    """A planar free-floating space robot (base + 2-link arm) tracking an end-effector trajectory.

    The base (spacecraft) is unactuated; two DC motors drive the joints. Actions are armature
    voltages. The simulated plant is the *true* one; a controller gets only the *nominal* model,
    ``env.unwrapped.nominal_model`` (kinematic, dynamic and actuator uncertainty, as in the
    paper). Defaults reproduce the paper's Section 5.

    Each control period integrates (1) and (3) with ``substeps`` RK4 steps under the held
    voltage, then projects the state onto the conserved momentum and centre-of-mass motion
    (:func:`ffarm.physics.plant.step`), in compiled kernels (:mod:`ffarm.physics.kernels`). ``gym.make_vec(id,
    num_envs=N)`` gives the native vector environment (:mod:`ffarm.environments.vector`), which
    reproduces N of these seeded alike.

    Two arguments change the true plant without telling the nominal model: ``payload`` makes
    the end-effector grasp a payload at rest at ``capture_time`` (the last link becomes link 2
    plus payload, momentum is conserved and the velocities jump: :mod:`ffarm.physics.payload`;
    ``env.unwrapped.payload`` is the episode's), and ``current_limit`` puts a current-limiting
    drive between the action's voltage and the armature (:func:`ffarm.physics.plant.drive_voltage`;
    ``info["voltage"]`` stays the commanded voltage).

    ``mixture`` makes the environment a distribution of tasks: each reset draws a member
    (weighted; its arguments over the others) and runs its episode
    (:mod:`ffarm.environments.config`, :mod:`ffarm.environments.mixture`); ``info["member"]``
    is its index in ``config.mixture`` (``scenario`` its name), and ``trajectory``,
    ``true_params``, ``plant_params``, ``payload`` and ``episode_config`` are the current member's.

    ## Action Space

    ``Box(-1, 1, (2,), float32)``: normalized armature voltages, scaled by ``max_voltage``.
    Any array of two real numbers is accepted (float or integer dtype, a list, a tensor);
    out-of-range actions are clipped (``info["action_clipped"]``). Anything else is refused
    before the step, changing nothing: NaN or infinite numbers or the wrong shape raise
    ``ValueError``, booleans, complex numbers (whose imaginary part would be dropped), strings,
    dicts or None ``TypeError``.

    | Num | Action | Min | Max | Unit |
    |-----|--------|-----|-----|------|
    | 0 | armature voltage of motor 1 / max_voltage | -1 | 1 | - |
    | 1 | armature voltage of motor 2 / max_voltage | -1 | 1 | - |

    ## Observation Space

    A ``Dict`` of ``float64`` boxes with everything the paper's controller measures (Remark 2).
    Sensor keys get Gaussian noise of standard deviation ``obs_noise`` (in their own unit).
    ``ffarm.environments.wrappers.FlatObservation`` gives a flat ``float32`` view for RL;
    ``observation_format="flat"`` makes the environment (single or vector) return that view
    itself, a ``Box`` of 25 ``float32`` numbers (14 with ``observation="positions"``), equal
    to ``FlatObservation``'s.
    ``observation="positions"`` keeps only ``ee_pos, target_pos, target_vel, target_acc,
    base_pose, joint_pos, torque, time`` (no velocity, acceleration or torque rate: output
    feedback); ``encoder_resolution`` quantises ``th0`` and ``q`` to ``2 pi / counts``;
    ``measurement_delay`` makes the sensor keys those of ``d`` periods earlier (the target and
    time stay current). Details: :mod:`ffarm.environments.sensors`.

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

    Per step, ``reward = -(error_weight * min(||x - x_d||, max_tracking_error) + voltage_weight *
    ||u / max_voltage||^2)``, with ``u`` the applied (clipped) voltage, plus on termination a
    charge for the rest of the horizon: ``-(error_weight * max_tracking_error + 2 voltage_weight)
    * (max_steps - k)`` at step ``k``, the worst reward a step can pay for every step not run. So
    failing never raises the return: every continuation of an episode earns at least as much as
    terminating at that step (on the paper's scenario, full voltage in opposite directions crashes
    at 0.45 s and earns -8,996; the zero policy earns -3,167 and the paper's DSC -121 over 30 s).
    ``info["reward_tracking"]``, ``info["reward_voltage"]`` and ``info["reward_termination"]``
    hold the three terms.

    ## Starting State

    ``g = initial_config``, by default the paper's ``(0, 0, 0, -2, 2)``, at rest, zero current, unless randomized by
    ``joint_angle_noise`` (uniform, rad) or ``base_spin`` (initial base rate; the base's linear
    velocity is then chosen to keep the total linear momentum zero). ``reset(options={"state":
    s})`` starts from a 12-vector ``s = (g, dg, i)`` of real numbers within these bounds (else
    ``ValueError`` naming the entry, its value and its bound), so that the observations of any
    start are finite:

    | Entries | Bound |
    |---------|-------|
    | x0, y0 (m); th0, q1, q2 (rad); dx0, dy0 (m/s) | 1e6 (``START_BOUND``; the kernels' sine is accurate to 1-2 ulp below 1e6 rad) |
    | dth0, dq1, dq2 (rad/s) | ``max_rate`` |
    | i1, i2 (A) | ``max_current`` |

    A start at the rate or current bounds may run away in its first period: it then ends as
    ``"runaway state"``.

    ## Episode End

    * Truncation: after ``duration`` seconds (30 s = 3000 steps at the default ``dt``).
      Every id is registered with ``max_episode_steps = round(duration / dt)`` of its spec
      (3000 for the shipped ones), so ``gym.make`` adds Gymnasium's ``TimeLimit``, which
      truncates at the same step. Giving ``gym.make`` another ``duration`` or ``dt`` does not
      change that wrapper: a shorter episode ends first (the env truncates), but a longer one
      is cut at the registered step unless ``gym.make`` also gets ``max_episode_steps=round(duration
      / dt)`` (as ``ffarm.environments.registration.Scenario.make`` passes), which also gives
      ``TimeAwareObservation`` and sb3-contrib's ``TimeFeatureWrapper`` the right horizon.
    * Termination: a runaway state (|joint rate| or |base rate| over ``max_rate`` rad/s,
      |current| over ``max_current`` A), a non-finite state (the integration diverged within a
      period: the state is kept from before it) or an end-effector farther than
      ``max_tracking_error`` m from the target. ``info["termination_code"]`` says which
      (the table below); the observation returned is always finite.

    ## Info

    ``voltage`` (applied, after clipping, V; what a current-limiting drive receives),
    ``disturbance`` (V), ``saturated`` (per channel), ``action_clipped``, ``tracking_error`` (m),
    ``momentum`` (linear kg m/s, angular kg m^2/s; of robot + payload once grasped),
    ``reward_tracking``, ``reward_voltage``, ``reward_termination``, ``time``, ``termination_code``;
    on a mixture, ``member`` (the index of the episode's member in ``config.mixture``; its name
    is ``env.unwrapped.scenario``) at reset and at every step.
    Every key is in the info of every ``reset`` and ``step``, always with the same type and
    shape, and numbers only (the quantities a reset has not measured are zero there), so that
    libraries storing infos in arrays (tianshou's buffers, torchrl's specs) take them as they
    are. The returned arrays are the caller's: no later ``step`` or ``reset`` writes into them.

    The reason of a termination is ``ffarm.TERMINATION_REASONS[info["termination_code"]]``
    (``env.unwrapped.termination_reason`` for the last step), a string kept out of ``info``
    because it would be the one key that is not a number:

    | Code | Reason |
    |------|--------|
    | 0 | None (not terminated: running or truncated) |
    | 1 | non-finite state |
    | 2 | runaway state |
    | 3 | tracking error bound |

    ## Arguments

    | Argument | Type | Default | Unit | Meaning |
    |----------|------|---------|------|---------|
    | render_mode | str or None | None | - | "rgb_array" (numpy frames) or "human" (a window; needs the render extra) |
    | true_params | PlantParams or str or dict | "true" | - | simulated plant: PlantParams, preset name or dict |
    | nominal_params | PlantParams or str or dict | "nominal" | - | model given to controllers: PlantParams, preset name or dict |
    | trajectory | str or dict or Trajectory | "circle" | m | "circle", "figure8", "setpoint", a table (e.g. "rotating": a path on a turning body) or a trajectory object |
    | initial_config | tuple[float, ...] | (0.0, 0.0, 0.0, -2.0, 2.0) | m, m, rad, rad, rad | initial g = (x0, y0, th0, q1, q2) |
    | disturbance | str | "none" | V | "none" or "paper" (Figure 5's voltage disturbance) |
    | payload | PayloadSpec or dict or None | None | s, kg, m | a payload grasped mid-episode: a table of capture_time (s), mass (kg), offset (m), radius (m), each a number or [low, high] drawn per episode |
    | param_spread | float | 0.0 | - | per-episode randomization of the true parameters, fraction in [0, 0.5] |
    | joint_angle_noise | float | 0.0 | rad | half width of the uniform initial joint angle offsets |
    | base_spin | float | 0.0 | rad/s | initial base angular rate |
    | obs_noise | float | 0.0 | SI | standard deviation of the sensor noise (in each sensor's unit) |
    | observation | str | "full" | - | observed keys: "full" (the Observation Space table) or "positions" (no velocities) |
    | observation_format | str | "dict" | - | "dict" (the Observation Space's Dict) or "flat" (FlatObservation's float32 Box of 25 numbers, 14 with positions) |
    | encoder_resolution | int | 0 | counts/rev | encoder counts per revolution quantising th0, q1, q2 (0: ideal), at most 2^32 |
    | measurement_delay | int | 0 | periods | sensor keys delayed by this many control periods (0 to 100) |
    | dt | float | 0.01 | s | control period, 1e-6 to 1 |
    | substeps | int | 4 | - | RK4 steps per control period (end-effector within 1e-6 m of DOP853 over 30 s) |
    | max_voltage | float | 250.0 | V | voltage of a unit action |
    | current_limit | float or None | None | A | current limit of the motor drive: the drive lowers the voltage so that abs(i) stays within it and clips it to max_voltage (None: ideal drive; a maxon RE 30 48 V: 1.74 A at 48 V, ffarm.physics.plant.MAXON_RE30_48V) |
    | duration | float | 30.0 | s | episode length before truncation, at most 10^6 periods |
    | error_weight | float | 1.0 | 1/m | reward weight of the tracking error |
    | voltage_weight | float | 0.01 | - | reward weight of the squared normalized voltage |
    | max_tracking_error | float | 3.0 | m | termination bound on the tracking error |
    | max_rate | float | 100.0 | rad/s | termination bound on joint and base rates |
    | max_current | float | 1000.0 | A | termination bound on motor currents |
    | mixture | Sequence[Mapping[str, Any] or MixtureMember] or None | None | - | a distribution of tasks: members {"weight": w, "name": ..., **arguments}, one drawn per episode |

    ## Version History

    * ffarm 0.12: ``FreeFloatingArmTrainMixHard-v0`` (``envs/train-mix-hard.toml``), a training
      distribution: ``train-mix`` with ``tumbling`` and ``figure8`` weighted up. No id changed.
    * ffarm 0.8: ``FreeFloatingArmTrainHardware-v0`` (``envs/train-hardware.toml``), a training
      distribution: ``train-mix``'s tasks on ``realistic``'s drive and sensors. No id changed.
    * ffarm 0.5: ``FreeFloatingArmDisturbed-v1``, ``FreeFloatingArmTumbling-v1`` and
      ``FreeFloatingArmFigure8-v1`` replace their ``-v0``: every episode draws every true
      parameter x U(0.95, 1.05) and the initial joint angles +- 0.1 rad (``param_spread = 0.05``,
      ``joint_angle_noise = 0.1``), so that the leaderboard ranks them on 50 test seeds, not one
      episode; ``gym.make`` of a ``-v0`` among them says to use ``-v1``. The new
      ``FreeFloatingArmSpread-v0`` (scenario ``paper-spread``) is the paper's task with that
      spread. ``FreeFloatingArm-v0`` (``paper``) is unchanged: the paper's exact case, scored
      once, outside the ranking. Scores of earlier releases on the changed ids are not
      comparable; the environment's dynamics, reward and arguments did not change.
    * v0, ffarm 0.5: ``info["termination_code"]`` (an integer, ``ffarm.TERMINATION_REASONS``)
      replaces the string ``info["termination_reason"]``; a reset's info has every key of a
      step's; on a mixture ``info["member"]`` (an integer) replaces ``info["scenario"]`` (a
      string); ``observation_format``. Episodes are unchanged.
    * v0, ffarm 0.3: ``FreeFloatingArmUncertain-v0``, ``FreeFloatingArmNoVelocity-v0`` and
      ``FreeFloatingArmRealistic-v0`` track a smaller, nearer circle (centre (0, 1.35) m, radius
      0.25 m): with the paper's, a +-20% shorter arm could not reach the target on some seeds.
      Their episodes changed (scores of earlier releases on them are not comparable); the
      other ids' did not.
    * v0, ffarm 0.3: ``mixture`` (a distribution of tasks, ``FreeFloatingArmTrainMix-v0``);
      without it every episode is unchanged.
    * v0, ffarm 0.3: the sensor arguments ``observation``, ``encoder_resolution`` and
      ``measurement_delay``, the drive's ``current_limit`` and the ``payload`` grasp, with the
      ids ``FreeFloatingArmPayload-v0``,
      ``FreeFloatingArmNoVelocity-v0`` and ``FreeFloatingArmRealistic-v0``; their
      defaults leave every episode unchanged.
    * v0, ffarm 0.3: ids registered with ``max_episode_steps``; ``reset`` start states
      checked against the start bounds; actions other than real numbers refused. Episodes of
      valid inputs are unchanged.
    * v0, ffarm 0.2: the reward charges the rest of the horizon on termination
      (``reward_termination``), so that failing early never pays; 4 RK4 substeps by default
      instead of 8 (end-effector 2e-7 m from a DOP853 run after 30 s, against 7e-8). Not a new
      version: no ffarm release had the old reward (see the README).
    * v0, ffarm 0.1: initial version.
    """

    # "human" needs pygame-ce (the render extra), so it is listed only where pygame is installed:
    # Gymnasium's check_env renders every listed mode; "rgb_array" is numpy's (ffarm.environments.render).
    metadata = {"render_modes": ["human", "rgb_array"] if pygame_installed() else ["rgb_array"], "render_fps": 50}

    def __init__(
        self,
        render_mode: str | None = None,
        true_params: PlantParams | str | dict = "true",
        nominal_params: PlantParams | str | dict = "nominal",
        trajectory: str | dict | Trajectory = "circle",
        initial_config: tuple[float, ...] = PAPER_INITIAL_G,
        disturbance: str = "none",
        payload: PayloadSpec | dict | None = None,
        param_spread: float = 0.0,
        joint_angle_noise: float = 0.0,
        base_spin: float = 0.0,
        obs_noise: float = 0.0,
        observation: str = "full",
        observation_format: str = "dict",
        encoder_resolution: int = 0,
        measurement_delay: int = 0,
        dt: float = 0.01,
        substeps: int = 4,
        max_voltage: float = 250.0,
        current_limit: float | None = None,
        duration: float = 30.0,
        error_weight: float = 1.0,
        voltage_weight: float = 0.01,
        max_tracking_error: float = 3.0,
        max_rate: float = 100.0,
        max_current: float = 1000.0,
        mixture: Sequence[Mapping[str, Any] | MixtureMember] | None = None,
    ) -> None:
        # The arguments are EnvConfig's fields (their one definition; ffarm.environments.arguments
        # checks this signature against them) and the shell's render_mode and observation_format.
        arguments = locals()
        if render_mode == "human" and not pygame_installed():
            raise ImportError(HUMAN_NEEDS)
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be None or one of {self.metadata['render_modes']}, got {render_mode!r}")
        self.render_mode = render_mode
        self.config = EnvConfig(**{name: arguments[name] for name in CONFIG_ARGUMENTS})
        self.observation_format = check_observation_format(observation_format)
        self.action_space = action_space()
        self.observation_space = observation_space(self.config.observation_keys, self.observation_format)
        self._sim = make_batch(self.config, 1)  # this episode's member and plant (drawn at reset), state, clock
        self._code = NOT_DONE  # the last step's termination code
        self._trace: list[np.ndarray] = []
        self._renderer = None

    @classmethod
    def from_config(cls, config: EnvConfig, render_mode: str | None = None) -> FreeFloatingArmEnv:
        """The environment of an existing configuration (e.g. a vector environment's ``config``)."""
        return cls(render_mode, **{name: getattr(config, name) for name in CONFIG_ARGUMENTS})

    # ------------------------------------------------------------------------------------------
    # The settings users read most, from the config (all of them: ``env.unwrapped.config``).
    @property
    def nominal_model(self) -> NominalModel:
        """All a controller may know: the nominal parameters, ``dt`` and ``max_voltage``."""
        return self.config.nominal_model

    @property
    def dt(self) -> float:
        """Control period (s)."""
        return self.config.dt

    @property
    def duration(self) -> float:
        """Episode length before truncation (s)."""
        return self.config.duration

    @property
    def max_steps(self) -> int:
        """Control periods before truncation."""
        return self.config.max_steps

    @property
    def max_voltage(self) -> float:
        """Voltage of a unit action (V)."""
        return self.config.max_voltage

    @property
    def episode_config(self) -> EnvConfig:
        """The configuration of this episode: ``config``, or on a mixture the member drawn at reset."""
        return self._sim.config_of(0)

    @property
    def scenario(self) -> str | None:
        """The name of this episode's member on a mixture (``config.mixture[info["member"]].name``), else None."""
        if self.config.mixture is None:
            return None
        assert isinstance(self._sim, MixtureBatch)
        return self._sim.names[self._sim.member[0]]

    @property
    def trajectory(self) -> Trajectory:
        """The desired end-effector trajectory ``x_d(t)`` (of this episode's member on a mixture)."""
        return cast(Trajectory, self.episode_config.trajectory)  # a Trajectory once EnvConfig has resolved its spec

    @property
    def true_params(self) -> PlantParams:
        """The configured true plant (before any per-episode randomization; of this episode's member on a mixture)."""
        return cast(PlantParams, self.episode_config.true_params)  # resolved by EnvConfig

    @property
    def payload(self) -> Payload | None:
        """This episode's payload (drawn at reset, grasped at ``config.payload.capture_time``), or None."""
        return self._sim.payloads[0]

    @property
    def plant_params(self) -> PlantParams:
        """The true parameters of this episode (randomized at reset if ``param_spread``)."""
        return self._sim.params[0]

    @property
    def state(self) -> np.ndarray:
        """A copy of the full state ``s = (g, dg, i)`` (12)."""
        return self._sim.S[0].copy()

    @property
    def steps(self) -> int:
        """Control periods since reset."""
        return int(self._sim.steps[0])

    @property
    def time(self) -> float:
        return self.steps * self.dt

    @property
    def termination_reason(self) -> str | None:
        """Why the last step terminated (``ffarm.TERMINATION_REASONS`` of its ``info["termination_code"]``), else None."""
        return REASONS[self._code]

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        state = check_reset_options(options, self.config)  # before seeding: a refused reset changes nothing
        super().reset(seed=seed)
        obs, aux = self._sim.reset_rows(np.zeros(1, dtype=np.int64), [self.np_random], [state])
        self._trace = []
        self._code = NOT_DONE
        if self.render_mode == "human":
            self.render()
        info = step_info(aux[0], NOT_DONE)
        if self.config.mixture is not None:
            assert isinstance(self._sim, MixtureBatch)
            info["member"] = int(self._sim.member[0])
        return self._observation(obs[0]), info

    def step(self, action):
        action = actions_array(action, (2,), "action")
        obs, aux, codes = self._sim.step(action.reshape(1, 2), (self.np_random,))
        obs, aux = obs[0], aux[0]
        self._code = int(codes[0])
        terminated = self._code != NOT_DONE
        truncated = not terminated and self.steps >= self.max_steps
        info = step_info(aux, self._code)
        if self.config.mixture is not None:
            assert isinstance(self._sim, MixtureBatch)
            info["member"] = int(self._sim.member[0])
        if self.render_mode == "human":
            self.render()
        reward = info["reward_tracking"] + info["reward_voltage"] + info["reward_termination"]
        return self._observation(obs), reward, terminated, truncated, info

    def _observation(self, row: np.ndarray) -> dict[str, np.ndarray] | np.ndarray:
        return make_observation(row, self.config.observation_keys, self.observation_format)

    # ------------------------------------------------------------------------------------------
    def render(self):
        if self.render_mode is None:
            gym.logger.warn(
                "render() called without a render_mode; pass render_mode='rgb_array' or 'human' to gym.make."
            )
            return None
        if self._renderer is None:
            self._renderer = Renderer(self.render_mode, self.metadata["render_fps"])
        g = self._sim.S[0, :5]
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
