"""The environment's configuration: one frozen, validated object built once from its arguments.

:class:`EnvConfig` holds every argument of ``FreeFloatingArm-v0`` but ``render_mode``, checked
and resolved (parameter presets to :class:`~ffarm.physics.plant.PlantParams`, trajectory specs
to trajectory objects). The single environment, the vector environment and the simulation
batch are all built from it (as gymnax passes an ``EnvParams`` to a pure step), so no layer
reads its settings off another's live object. Changing a setting means building a new config
(``dataclasses.replace(config, dt=0.005)``, which validates again).

## Mixtures

``mixture`` makes the configuration a distribution of tasks: a sequence of members, each a
mapping ``{"weight": w, "name": "...", **arguments}`` (``name`` optional: the member's index;
``weight`` positive and finite, the probability of the member is its share of the total). A
member's configuration is the top-level arguments overridden by its own (``config.members[k]``,
an :class:`EnvConfig`; ``config.mixture[k]`` is the :class:`MixtureMember`). Each episode draws
its member (:mod:`ffarm.environments.mixture`). The members must agree on what the agent, the
shells and the metrics take as fixed, :data:`SHARED_KEYS` (the control period, the horizon, the
observation keys, the nominal model, the action scale, the failure bound and the reward weights,
so that returns and scores share one scale): the mixture's own values of these are the members'
common ones. On a mixture, the other top-level fields are only the defaults the members start
from; the episode's values are its member's. Nested mixtures are refused.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, fields
from typing import Any, cast  # cast: a field read after __post_init__ has resolved it

import numpy as np

from ffarm.checks import number
from ffarm.environments.sensors import MAX_DELAY, MAX_RESOLUTION, OBSERVATIONS
from ffarm.physics import plant
from ffarm.physics.nominal import NominalModel
from ffarm.physics.payload import PayloadSpec
from ffarm.physics.plant import Drive, PlantParams
from ffarm.tasks.disturbances import DISTURBANCES
from ffarm.tasks.trajectories import Trajectory, make_trajectory

PAPER_INITIAL_G = (0.0, 0.0, 0.0, -2.0, 2.0)

# Limits of the configuration (docstring of EnvConfig).
MIN_DT = 1e-6  # s: the shortest control period
MAX_STEPS = 1_000_000  # control periods per episode: x_d and d(t) are tabulated per period, 64 bytes each
START_BOUND = 1e6  # |position| (m), |angle| (rad), |base velocity| (m/s) of a start state
MAX_SETTING = 1e6  # the largest voltage, noise, bound or weight (in its unit): observations and rewards stay finite
STATE_NAMES = ("x0", "y0", "th0", "q1", "q2", "dx0", "dy0", "dth0", "dq1", "dq2", "i1", "i2")
_STATE_UNITS = ("m", "m", "rad", "rad", "rad", "m/s", "m/s", "rad/s", "rad/s", "rad/s", "A", "A")
# What every member of a mixture shares (module docstring): fixed for the agent (spaces, time
# step, horizon, action scale, nominal model) and for the metrics and returns (bounds, weights).
SHARED_KEYS = (
    "dt",
    "duration",
    "observation",
    "nominal_params",
    "max_voltage",
    "max_tracking_error",
    "error_weight",
    "voltage_weight",
)


def _params(name: str, value: PlantParams | str | dict) -> PlantParams:
    if isinstance(value, PlantParams):
        return value
    if isinstance(value, str):
        if value not in plant.PRESETS:
            raise ValueError(
                f"{name} must be one of the presets {sorted(plant.PRESETS)} or a PlantParams, got {value!r}"
            )
        return plant.PRESETS[value]
    if isinstance(value, dict):
        return PlantParams.from_dict(value)
    raise ValueError(f"{name} must be a PlantParams, a preset name or a dict, got {type(value).__name__}")


def _argument(default: Any, unit: str, meaning: str) -> Any:
    """A field of :class:`EnvConfig`: an argument of the environment with its ``default``, its ``unit``
    and its one-line ``meaning`` (``field.metadata``)."""
    return field(default=default, metadata={"unit": unit, "meaning": meaning})


@dataclass(frozen=True)
class EnvConfig:
    """Validated settings of one environment configuration: the environment's arguments.

    Each field is one argument of the environment, defined here once: its type, its default and, in
    ``field.metadata``, its ``unit`` (``"-"``: none) and ``meaning`` (the Arguments table of the environment's
    docstring and of ``docs/environment.md`` are made from them: :mod:`ffarm.environments.arguments`).

    Limits: ``dt`` in [:data:`MIN_DT` = 1e-6 s, 1 s]; at most :data:`MAX_STEPS` = 10^6 control
    periods per episode (``duration / dt``; the target and disturbance tables hold 64 bytes a
    period, 64 MB at the limit); the entries of ``initial_config`` within +-:data:`START_BOUND`
    (1e6 m or rad, where the kernels' sine and cosine are accurate to 1-2 ulp); ``max_voltage``,
    ``obs_noise``, the weights and the termination bounds at most :data:`MAX_SETTING` = 1e6 (in
    their units), so that no observation or reward overflows; ``encoder_resolution`` at most
    2^32 counts, ``measurement_delay`` at most 100 periods (:mod:`ffarm.environments.sensors`).
    Start states given to ``reset`` are checked by :meth:`start_state`. ``mixture``: a
    distribution of tasks (the module's Mixtures section).
    """

    true_params: PlantParams | str | dict = _argument("true", "-", "simulated plant: PlantParams, preset name or dict")
    nominal_params: PlantParams | str | dict = _argument(
        "nominal", "-", "model given to controllers: PlantParams, preset name or dict"
    )
    trajectory: str | dict | Trajectory = _argument(
        "circle",
        "m",
        '"circle", "figure8", "setpoint", a table (e.g. "rotating": a path on a turning body) or a trajectory object',
    )
    initial_config: tuple[float, ...] = _argument(
        PAPER_INITIAL_G, "m, m, rad, rad, rad", "initial g = (x0, y0, th0, q1, q2)"
    )
    disturbance: str = _argument("none", "V", '"none" or "paper" (Figure 5\'s voltage disturbance)')
    payload: PayloadSpec | dict | None = _argument(
        None,
        "s, kg, m",
        "a payload grasped mid-episode: a table of capture_time (s), mass (kg), offset (m), radius (m), "
        "each a number or [low, high] drawn per episode",
    )
    param_spread: float = _argument(0.0, "-", "per-episode randomization of the true parameters, fraction in [0, 0.5]")
    joint_angle_noise: float = _argument(0.0, "rad", "half width of the uniform initial joint angle offsets")
    base_spin: float = _argument(0.0, "rad/s", "initial base angular rate")
    obs_noise: float = _argument(0.0, "SI", "standard deviation of the sensor noise (in each sensor's unit)")
    observation: str = _argument(
        "full", "-", 'observed keys: "full" (the Observation Space table) or "positions" (no velocities)'
    )
    encoder_resolution: int = _argument(
        0, "counts/rev", "encoder counts per revolution quantising th0, q1, q2 (0: ideal), at most 2^32"
    )
    measurement_delay: int = _argument(0, "periods", "sensor keys delayed by this many control periods (0 to 100)")
    dt: float = _argument(0.01, "s", "control period, 1e-6 to 1")
    substeps: int = _argument(4, "-", "RK4 steps per control period (end-effector within 1e-6 m of DOP853 over 30 s)")
    max_voltage: float = _argument(250.0, "V", "voltage of a unit action")
    current_limit: float | None = _argument(
        None,
        "A",
        "current limit of the motor drive: the drive lowers the voltage so that abs(i) stays within it and clips it "
        "to max_voltage (None: ideal drive; a maxon RE 30 48 V: 1.74 A at 48 V, ffarm.physics.plant.MAXON_RE30_48V)",
    )
    duration: float = _argument(30.0, "s", "episode length before truncation, at most 10^6 periods")
    error_weight: float = _argument(1.0, "1/m", "reward weight of the tracking error")
    voltage_weight: float = _argument(0.01, "-", "reward weight of the squared normalized voltage")
    max_tracking_error: float = _argument(3.0, "m", "termination bound on the tracking error")
    max_rate: float = _argument(100.0, "rad/s", "termination bound on joint and base rates")
    max_current: float = _argument(1000.0, "A", "termination bound on motor currents")
    mixture: Sequence[Mapping[str, Any] | MixtureMember] | None = _argument(
        None, "-", 'a distribution of tasks: members {"weight": w, "name": ..., **arguments}, one drawn per episode'
    )
    nominal_model: NominalModel = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        def put(name: str, value: Any) -> None:
            object.__setattr__(self, name, value)

        put("true_params", _params("true_params", self.true_params))
        put("nominal_params", _params("nominal_params", self.nominal_params))
        put("trajectory", make_trajectory(self.trajectory))
        g = np.array(self.initial_config, dtype=float) if _is_numeric_sequence(self.initial_config) else None
        if g is None or g.shape != (5,) or not np.all(np.isfinite(g)):
            raise ValueError(
                f"initial_config must be 5 finite numbers (x0, y0, th0, q1, q2), got {self.initial_config!r}"
            )
        for k in range(5):
            _within(f"initial_config[{k}]", k, g[k], START_BOUND, "START_BOUND")
        put("initial_config", tuple(float(v) for v in g))
        if not isinstance(self.disturbance, str) or self.disturbance not in DISTURBANCES:
            raise ValueError(f"disturbance must be one of {sorted(DISTURBANCES)}, got {self.disturbance!r}")
        put("param_spread", number("param_spread", self.param_spread, low=0.0, high=0.5))
        put("joint_angle_noise", number("joint_angle_noise", self.joint_angle_noise, low=0.0, high=math.pi))
        put("base_spin", number("base_spin", self.base_spin, low=-10.0, high=10.0))
        put("obs_noise", number("obs_noise", self.obs_noise, low=0.0, high=MAX_SETTING))
        if not isinstance(self.observation, str) or self.observation not in OBSERVATIONS:
            raise ValueError(f"observation must be one of {sorted(OBSERVATIONS)}, got {self.observation!r}")
        put(
            "encoder_resolution",
            number(
                "encoder_resolution (counts per revolution, 0: ideal)",
                self.encoder_resolution,
                low=0,
                high=MAX_RESOLUTION,
                integer=True,
            ),
        )
        put(
            "measurement_delay",
            number("measurement_delay (control periods)", self.measurement_delay, low=0, high=MAX_DELAY, integer=True),
        )
        put("dt", number("dt", self.dt, low=MIN_DT, high=1.0))
        put("substeps", number("substeps", self.substeps, low=1, high=1000, integer=True))
        put("max_voltage", number("max_voltage", self.max_voltage, low=0.0, high=MAX_SETTING, low_open=True))
        put("duration", number("duration", self.duration, low=self.dt))
        if round(self.duration / self.dt) > MAX_STEPS:
            raise ValueError(
                f"duration must be at most {MAX_STEPS} control periods (duration / dt <= {MAX_STEPS}; "
                f"with dt = {self.dt} s: duration <= {MAX_STEPS * self.dt:g} s), got {self.duration!r}"
            )
        for name in ("error_weight", "voltage_weight"):
            put(name, number(name, getattr(self, name), low=0.0, high=MAX_SETTING))
        for name in ("max_tracking_error", "max_rate", "max_current"):
            put(name, number(name, getattr(self, name), low=0.0, high=MAX_SETTING, low_open=True))
        limit = self.current_limit  # None or inf: no limit (stored as inf, as the kernels read it)
        put(
            "current_limit",
            math.inf
            if limit is None or limit == math.inf
            else number("current_limit (A)", limit, low=0.0, high=MAX_SETTING, low_open=True),
        )
        self._check_payload()
        self._check_mixture()
        put(
            "nominal_model", NominalModel(cast(PlantParams, self.nominal_params), self.dt, self.max_voltage)
        )  # resolved above

    def _check_mixture(self) -> None:
        """``mixture`` as a tuple of :class:`MixtureMember` (or None), each member's configuration
        built from the top-level arguments and its own, agreeing on :data:`SHARED_KEYS`."""
        value = self.mixture
        if value is None:
            return
        allowed = 'a non-empty sequence of members {"weight": w, "name": ..., **environment arguments}'
        if isinstance(value, (str, bytes, Mapping)) or not isinstance(value, Sequence) or not value:
            raise ValueError(f"mixture must be {allowed}, got {value!r}")
        top = {name: getattr(self, name) for name in CONFIG_ARGUMENTS if name != "mixture"}
        members = tuple(MixtureMember.of(k, item, top) for k, item in enumerate(value))
        if not math.isfinite(sum(m.weight for m in members)):  # what the draws divide by
            raise ValueError(
                f"mixture weights must have a finite sum (they are relative: scale them down), got "
                f"{', '.join(repr(m.weight) for m in members)}"
            )
        names = [m.name for m in members]
        for k, member in enumerate(members):
            if names.index(member.name) != k:
                raise ValueError(
                    f"mixture[{k}]: name {member.name!r} is mixture[{names.index(member.name)}]'s too; "
                    "members need distinct names"
                )
            for key in SHARED_KEYS:
                mine, first = getattr(member.config, key), getattr(members[0].config, key)
                if mine != first:
                    raise ValueError(
                        f"mixture[{k}] ({member.name}): {key} = {mine!r} differs from mixture[0]'s {first!r}; "
                        f"the members of a mixture must agree on {', '.join(SHARED_KEYS)}"
                    )
        object.__setattr__(self, "mixture", members)
        for key in SHARED_KEYS:
            object.__setattr__(self, key, getattr(members[0].config, key))

    def _check_payload(self) -> None:
        """``payload`` as a :class:`PayloadSpec` (or None), grasped within the episode, and light
        enough that link 2's centre of mass stays short of the end-effector for every drawn plant."""
        spec = PayloadSpec.of(self.payload)
        object.__setattr__(self, "payload", spec)
        if spec is None:
            return
        if spec.capture_step(self.dt) > self.max_steps:
            raise ValueError(
                f"payload capture_time must be within the episode (at most duration = {self.duration:g} s), "
                f"got {spec.capture_time!r}"
            )
        robot, low = (
            cast(PlantParams, self.true_params).robot,
            (1.0 - self.param_spread) ** 2,
        )  # the smallest m2 b2 a draw can have
        if not spec.largest_moment() < robot.m2 * robot.b2 * low:
            raise ValueError(
                f"payload mass * offset must stay below m2 b2 = {robot.m2 * robot.b2 * low:.4g} kg m "
                f"(with param_spread), got up to {spec.largest_moment():.4g} kg m"
            )

    @property
    def members(self) -> tuple[EnvConfig, ...]:
        """The configurations an episode may run: the mixture's members', or this one alone."""
        return (self,) if self.mixture is None else tuple(cast(MixtureMember, m).config for m in self.mixture)

    @property
    def max_steps(self) -> int:
        """Control periods before truncation, ``round(duration / dt)``."""
        return int(round(self.duration / self.dt))

    def start_state(self, value: Any, name: str = "options['state']") -> np.ndarray:
        """``value`` as a start state ``s = (g, dg, i)``: 12 real numbers within the start bounds.

        Every angle, position and base velocity within +-:data:`START_BOUND` (rad, m, m/s), the
        base and joint rates within ``max_rate`` and the currents within ``max_current``: the
        termination bounds, so that a start is never a runaway already (it may become one in its
        first period) and every observation stays finite. Else ``ValueError`` naming the entry,
        its value and its bound.
        """
        array = np.asarray(value) if _is_numeric_sequence(value) else None
        if array is None or array.shape != (plant.N_STATE,) or not np.all(np.isfinite(array)):
            raise ValueError(f"{name} must be 12 finite real numbers (g, dg, i), got {value!r}")
        state = array.astype(np.float64)
        for k in range(plant.N_STATE):
            bound, what = (
                (self.max_current, "max_current")
                if k >= 10
                else (self.max_rate, "max_rate")
                if k >= 7
                else (START_BOUND, "START_BOUND")
            )
            _within(f"{name}[{k}]", k, state[k], bound, what)
        return state

    @property
    def disturbance_fn(self):
        """``d(t)`` (V) of :attr:`disturbance`, or None for none."""
        return DISTURBANCES[self.disturbance]

    @property
    def observation_keys(self) -> tuple[str, ...]:
        """The keys of the Dict observation (:data:`ffarm.environments.sensors.OBSERVATIONS`)."""
        return OBSERVATIONS[self.observation]

    @property
    def true_kinematics_observed(self) -> bool:
        """Whether the observation holds the true ``x, dx`` now: ``ee_vel`` observed, no noise, no delay.

        When not, the metrics sample the true state instead (:mod:`ffarm.evaluation.rollout`).
        """
        if self.mixture is not None:
            return all(c.true_kinematics_observed for c in self.members)
        return "ee_vel" in self.observation_keys and not (self.obs_noise or self.measurement_delay)

    @property
    def ideal_sensors(self) -> bool:
        """Whether the observation is the kernels' measurement as is (no quantisation, no delay)."""
        return not (self.encoder_resolution or self.measurement_delay)

    @property
    def drive_supply(self) -> float:
        """The supply (V) the motor drive clips to: ``max_voltage`` with a current limit, else inf
        (the ideal drive applies the action's voltage plus the disturbance unchanged)."""
        return self.max_voltage if math.isfinite(cast(float, self.current_limit)) else math.inf

    @property
    def drive(self) -> Drive:
        """The motor drive (:func:`ffarm.physics.plant.drive_voltage`) of :attr:`current_limit` and :attr:`drive_supply`."""
        return Drive(cast(float, self.current_limit), self.drive_supply)

    @property
    def stochastic(self) -> bool:
        """Whether ``reset(seed)`` matters: the configuration draws something at random (a mixture of
        several members draws its member)."""
        if self.mixture is not None:
            return len(self.mixture) > 1 or self.members[0].stochastic
        return bool(
            self.param_spread
            or self.joint_angle_noise
            or self.obs_noise
            or (self.payload and cast(PayloadSpec, self.payload).random)
        )


CONFIG_ARGUMENTS = tuple(f.name for f in fields(EnvConfig) if f.init)  # the environment arguments it holds


@dataclass(frozen=True)
class MixtureMember:
    """One member of a mixture: its ``weight`` (> 0), ``name``, its own ``arguments`` (those it
    sets over the top-level ones; not compared) and the resulting ``config``."""

    weight: float
    name: str
    arguments: Mapping[str, Any] = field(compare=False)
    config: EnvConfig

    @classmethod
    def of(cls, k: int, item: Mapping[str, Any] | MixtureMember, top: Mapping[str, Any]) -> MixtureMember:
        """Member ``k`` of a mixture from its mapping (or an existing member, rebuilt on ``top``:
        ``dataclasses.replace`` of the mixture's configuration reaches its members)."""
        if isinstance(item, MixtureMember):
            item = {"weight": item.weight, "name": item.name, **item.arguments}
        if not isinstance(item, Mapping):
            raise ValueError(f'mixture[{k}] must be a mapping {{"weight": w, **environment arguments}}, got {item!r}')
        arguments = dict(item)
        weight = number(f"mixture[{k}] weight", arguments.pop("weight", None), low=0.0, low_open=True)
        name = arguments.pop("name", str(k))
        if not isinstance(name, str) or not name:
            raise ValueError(f"mixture[{k}] name must be a non-empty string, got {name!r}")
        if "mixture" in arguments:
            raise ValueError(
                f"mixture[{k}] ({name}): a member cannot be a mixture itself (nested mixtures are refused)"
            )
        allowed = set(top) | {"weight", "name"}
        unknown = sorted(set(arguments) - allowed)
        if unknown:
            raise ValueError(f"mixture[{k}] ({name}): unknown keys {unknown}; allowed: {', '.join(sorted(allowed))}")
        try:
            config = EnvConfig(**{**top, **arguments})
        except (TypeError, ValueError) as err:
            raise ValueError(f"mixture[{k}] ({name}): {err}") from None
        return cls(weight, name, arguments, config)


def _is_numeric_sequence(value: Any) -> bool:
    """Whether ``value`` is an array of real numbers (not booleans, complex numbers, strings or objects)."""
    try:
        return np.asarray(value).dtype.kind in "iuf"
    except (TypeError, ValueError):
        return False


def _within(name: str, k: int, value: float, bound: float, what: str) -> None:
    """``ValueError`` naming state entry ``k`` (``name``), ``value`` and the bound ``what = bound`` unless ``|value| <= bound``."""
    if not abs(value) <= bound:
        raise ValueError(
            f"{name} ({STATE_NAMES[k]}, {_STATE_UNITS[k]}) must be within +-{what} = {bound:g}, got {float(value)!r}"
        )


__all__ = [
    "CONFIG_ARGUMENTS",
    "EnvConfig",
    "MAX_SETTING",
    "MAX_STEPS",
    "MIN_DT",
    "MixtureMember",
    "PAPER_INITIAL_G",
    "SHARED_KEYS",
    "START_BOUND",
    "STATE_NAMES",
    "Trajectory",
]
