"""Controllers of the spatial free-floating arm (``FreeFloatingArm3D-v0``), on the nominal model only.

Each sees the observation and ``env.unwrapped.nominal_plant`` (the nominal model), from which
:func:`ffarm.physics.spatial.generalized.generalized_rows` gives the generalized Jacobian ``J*``
(3 x n), inertia ``H*``, bias ``c*`` and drift ``a0`` at the measured base pose, joint angles and
velocities: one compiled call for every row of a batched observation (``engine="kernel"``, the
default), or, with ``engine="mujoco"``, the reference
:func:`~ffarm.physics.spatial.generalized.generalized` from MuJoCo row by row (the same numbers to
rounding, ``a0`` to its finite difference's error: tests/test_spatial_generalized.py). The laws are
compiled loops over the rows (:mod:`ffarm.control.spatial_laws`). With ``e = x - x_d`` the
end-effector error (measured ``x``, ``dx``):

* :class:`SpatialComputedTorque` (``computed-torque``): ``ddq_d = J#(ddx_d - kd de - kp e - a0)``,
  ``tau_d = H* ddq_d + c* - d_null N dq``;
* :class:`SpatialTransposeJacobian` (``transpose-jacobian``): ``tau_d = -J*^T (kp e + kd de) -
  d_null N dq``;
* :class:`SpatialDSC` (``dsc``): the paper's dynamic-surface law (4)-(9) with the filter gains (15),
  generalised to n joints and a 3-D task (its neural compensators (12)-(13) are not carried over:
  this is the paper's Figure 3 ablation, ``neural=False``).

**Redundancy** (n = 7 joints for a 3-D task; n = 6 as well): ``J# = J*^T (J* J*^T + lambda^2
I)^-1`` is the damped pseudo-inverse (Nakamura and Hanafusa's damped least squares; ``lambda^2 =
max_damping^2 (1 - (sigma_min / singular_threshold)^2)`` when the smallest singular value is
below the threshold, else 0: the exact Moore-Penrose inverse) and ``N = I - J# J*`` its null-space
projector. The task fixes only ``J* dq``; the self-motion ``N dq`` is damped by the null-space
joint damping torque ``-d_null N dq`` (N m) that every law adds to its desired torque; in the
DSC the virtual rate ``qbar = J# (...)`` has no null-space part either, so its joint-rate loop
(6) also drives ``N dq`` to zero at the rate ``k2``. The damping is a torque, not scaled by
``H*``: the nominal motor's back-EMF constant is 1.5 times the true one, so the voltage law's
``Ke0 dq`` feeds back a little negative damping that a torque of ``d_null dq`` outweighs, and
``d_null = 0.6`` N m s/rad keeps the light wrist's ``H d / dt`` sampled loop stable (damping
time ``H / d_null`` about 10 ms, the control period, on joint 7).

**Motors.** Each torque-level law reaches the voltages through the nominal geared motor (3),
``u = R0/K0 tau_d + Ke0 dq + L0/K0 k_torque (tau_d - tau)`` with ``K0 = N k_tau0`` and
``Ke0 = N k_e0``: :func:`ffarm.control.motor.torque_voltage` of the planar laws, given the
joint-side motor (``policy.motor``); the DSC's last step (9) is its own voltage law.
Equations: docs/model.md, section 9.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any, ClassVar, Generic, Literal, TypeVar

import numpy as np

from ffarm.checks import dataclass_numbers
from ffarm.control import spatial_laws as laws
from ffarm.control.motor import torque_voltage
from ffarm.physics.plant import MotorParams
from ffarm.physics.spatial.generalized import Generalized, generalized, generalized_rows
from ffarm.physics.spatial.plant import SpatialPlant

SPATIAL_KEYS = (
    "ee_pos",
    "ee_vel",
    "target_pos",
    "target_vel",
    "target_acc",
    "base_pos",
    "base_quat",
    "base_vel",
    "base_ang_vel",
    "joint_pos",
    "joint_vel",
    "torque",
    "time",
)
_JOINTS = ("joint_pos", "joint_vel", "torque")  # n entries each; "time" 1, "base_quat" 4, the others 3


def damped_pinv(j: np.ndarray, threshold: float, max_damping: float) -> np.ndarray:
    """``J# = J^T (J J^T + lambda^2 I)^-1`` of a 3 x n ``j`` (or a stack of them, ``(rows, 3, n)``),
    damped near singularities (module docstring).

    Compiled (:func:`ffarm.control.spatial_laws.pinv`), through the smaller Gram matrix, not an SVD: ``G = J J^T``
    (3 x 3) when ``n >= 3``, ``J# = J^T (G + lambda^2 I)^-1``, else ``G = J^T J``, ``J# = (G + lambda^2 I)^-1 J^T``
    (the same matrix); ``sigma_min^2`` is ``G``'s smallest eigenvalue, so ``lambda = 0`` gives the Moore-Penrose
    inverse of a full-rank ``J`` either way, and ``G + lambda^2 I`` is invertible whenever ``J`` has full rank
    or ``lambda > 0``, which the rule gives when ``sigma_min = 0``. Whether ``sigma_min >= singular_threshold``
    (``lambda = 0``) a Cholesky attempt on ``G - threshold^2 I`` decides; below it, ``sigma_min`` from ``G``'s
    eigenvalue is resolved to about 1e-8 ``sigma_max``."""
    j = np.ascontiguousarray(j, dtype=np.float64)
    return laws.pinv(j, threshold, max_damping) if j.ndim == 2 else laws.pinv_rows(j, threshold, max_damping)


@dataclass(frozen=True)
class NullSpaceGains:
    """What every spatial law shares: ``d_null`` (N m s/rad, >= 0) the null-space joint damping,
    ``singular_threshold`` and ``max_damping`` (m/rad) the damped pseudo-inverse ``J#``."""

    d_null: float = 0.6
    singular_threshold: float = 0.05
    max_damping: float = 0.05
    nonnegative: ClassVar[tuple[str, ...]] = ("d_null",)  # the fields that may be 0; the others must be > 0

    def __post_init__(self) -> None:
        names = [f.name for f in dataclasses.fields(self)]
        dataclass_numbers(self, positive=[n for n in names if n not in self.nonnegative], nonnegative=self.nonnegative)


G = TypeVar("G", bound=NullSpaceGains)  # the gains dataclass of a controller


class SpatialPolicy(Generic[G]):
    """SB3-style ``predict`` over ``n_envs`` spatial environments, on the nominal ``plant`` only.

    ``predict(observation, state=None, episode_start=None, deterministic=True) -> (action, None)``
    takes the environment's Dict observation, unbatched (each value ``(k,)``) or batched
    (``(n_envs, k)``), and returns the normalized voltages ``u / max_voltage`` (``float32``, not
    clipped). An episode (re)starts at the first call, where ``episode_start`` says so, or when
    the observed time goes back. Subclasses implement ``_voltage(obs, start) -> volts (rows, n)``
    for the batched observation (each value ``(rows, k)``) and which rows start an episode.
    ``engine``: ``"kernel"`` (compiled) or ``"mujoco"`` (the reference) computes the model (module docstring).
    """

    gains_class: type[G]
    observation_keys = SPATIAL_KEYS

    def __init__(
        self,
        plant: SpatialPlant,
        max_voltage: float,
        dt: float,
        n_envs: int = 1,
        gains: G | None = None,
        engine: Literal["kernel", "mujoco"] = "kernel",
    ) -> None:
        if engine not in ("kernel", "mujoco"):
            raise ValueError(f"engine must be 'kernel' or 'mujoco', got {engine!r}")
        self.engine = engine
        if not isinstance(plant, SpatialPlant):
            raise TypeError(f"plant must be a SpatialPlant (env.unwrapped.nominal_plant), got {type(plant).__name__}")
        for name, value in (("max_voltage", max_voltage), ("dt", dt)):
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not (np.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be a positive finite number, got {value!r}")
        if isinstance(n_envs, bool) or not isinstance(n_envs, (int, np.integer)) or n_envs < 1:
            raise ValueError(f"n_envs must be a positive integer, got {n_envs!r}")
        self.gains: G = self.gains_class() if gains is None else gains
        if not isinstance(self.gains, self.gains_class):
            raise TypeError(f"gains must be {self.gains_class.__name__}, got {type(self.gains).__name__}")
        geared = plant.params.motor
        # The joint-side motor: torque constant N k_tau0 and back-EMF constant N k_e0 (3).
        self.motor = MotorParams(geared.gear * geared.k_tau, geared.L, geared.R, geared.gear * geared.k_e)
        self.plant = plant
        self.n, self.max_voltage, self.dt = plant.n, float(max_voltage), float(dt)
        self._allocate(int(n_envs))

    def _allocate(self, n_envs: int) -> None:
        self.n_envs = n_envs
        self._last_time = np.full(n_envs, np.nan)  # NaN: no call yet

    def reset(self) -> None:
        """Forget every environment's episode."""
        self._last_time[:] = np.nan

    def predict(
        self,
        observation: dict[str, np.ndarray],
        state: Any = None,
        episode_start: np.ndarray | None = None,
        deterministic: bool = True,
    ) -> tuple[np.ndarray, None]:
        if not isinstance(observation, dict):
            raise TypeError(f"observation must be the env's Dict observation, got {type(observation).__name__}")
        missing = [k for k in self.observation_keys if k not in observation]
        if missing:
            raise KeyError(
                f"{type(self).__name__} reads the observation key(s) {missing}, absent from this observation"
            )
        batched = np.ndim(observation["time"]) == 2
        obs = {k: np.ascontiguousarray(observation[k], dtype=np.float64) for k in self.observation_keys}
        if not batched:
            obs = {k: v[None] for k, v in obs.items()}
        rows = obs["time"].shape[0]
        if rows != self.n_envs:
            self._allocate(rows)
        starts = np.zeros(rows, dtype=bool) if episode_start is None else np.asarray(episode_start, bool).reshape(-1)
        if starts.shape != (rows,):
            raise ValueError(f"episode_start must have {rows} entries, got shape {starts.shape}")
        for k, v in obs.items():  # the compiled laws read what they are given: check first
            size = self.n if k in _JOINTS else {"time": 1, "base_quat": 4}.get(k, 3)
            if v.shape != (rows, size):
                raise ValueError(f"observation's {k} must have {size} entries (per row), got shape {v.shape}")
        t = obs["time"][:, 0]
        starts = starts | ~(t >= self._last_time)
        volts = self._voltage(obs, starts)
        self._last_time[:] = t
        action = (volts / self.max_voltage).astype(np.float32)
        return (action if batched else action[0]), None

    def _generalized(self, obs: dict[str, np.ndarray], drift: bool = False) -> Generalized:
        """``J*, H*, c*`` (and ``a0``; the kernel computes it always) of the nominal model at every row's measured
        state, stacked (:func:`~ffarm.physics.spatial.generalized.generalized_rows`)."""
        qpos = np.concatenate((obs["base_pos"], obs["base_quat"], obs["joint_pos"]), axis=1)
        qvel = np.concatenate((obs["base_vel"], obs["base_ang_vel"], obs["joint_vel"]), axis=1)
        if self.engine == "kernel":
            return generalized_rows(self.plant.P, qpos, qvel)
        each = [generalized(self.plant, a, b, drift) for a, b in zip(qpos, qvel, strict=True)]
        return Generalized(*(np.stack([getattr(g, f.name) for g in each]) for f in dataclasses.fields(Generalized)))

    def _voltage(self, obs: dict[str, np.ndarray], start: np.ndarray) -> np.ndarray:
        raise NotImplementedError


# ----------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class SpatialComputedTorqueGains(NullSpaceGains):
    """``kp`` (1/s^2), ``kd`` (1/s): task-space PD; ``d_null`` (N m s/rad): null-space joint damping;
    ``k_torque`` (1/s): torque loop; ``singular_threshold``, ``max_damping`` (m/rad): ``J#``."""

    kp: float = 16.0
    kd: float = 8.0
    k_torque: float = 20.0


class SpatialComputedTorque(SpatialPolicy[SpatialComputedTorqueGains]):
    """Computed torque through ``J*`` with task-space PD, no adaptation (the nominal reference).

    ``ddq_d = J# (ddx_d - kd (dx - dx_d) - kp (x - x_d) - a0)``, ``tau_d = H* ddq_d + c* - d_null N dq``,
    then the motor torque loop; ``a0`` is the end-effector acceleration at ``ddq = 0``
    (:mod:`ffarm.physics.spatial.generalized`).
    """

    gains_class = SpatialComputedTorqueGains

    def _voltage(self, obs: dict[str, np.ndarray], start: np.ndarray) -> np.ndarray:
        k = self.gains
        g = self._generalized(obs, drift=True)
        e, de = obs["ee_pos"] - obs["target_pos"], obs["ee_vel"] - obs["target_vel"]
        dq = obs["joint_vel"]
        tau_d = laws.computed_torque(
            g.jacobian,
            g.inertia,
            g.bias,
            g.drift,
            e,
            de,
            obs["target_acc"],
            dq,
            k.kp,
            k.kd,
            k.d_null,
            k.singular_threshold,
            k.max_damping,
        )
        return torque_voltage(self.motor, tau_d, obs["torque"], dq, k.k_torque)


# ----------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class SpatialTransposeJacobianGains(NullSpaceGains):
    """``kp`` (N/m), ``kd`` (N s/m): task-space PD force; ``d_null`` (N m s/rad): null-space joint
    damping; ``k_torque`` (1/s): torque loop; ``singular_threshold``, ``max_damping``: ``J#`` of ``N``."""

    kp: float = 400.0
    kd: float = 120.0
    k_torque: float = 20.0


class SpatialTransposeJacobian(SpatialPolicy[SpatialTransposeJacobianGains]):
    """Task-space PD through the transpose of ``J*``: ``tau_d = -J*^T (kp e + kd de) - d_null N dq``.

    No feedforward and no inverse of ``J*`` in the task law (``J#`` only builds the null-space
    projector); it lags the moving target by about ``|F| / kp``, ``F`` the force the circle needs.
    """

    gains_class = SpatialTransposeJacobianGains

    def _voltage(self, obs: dict[str, np.ndarray], start: np.ndarray) -> np.ndarray:
        k = self.gains
        j = self._generalized(obs).jacobian
        e, de = obs["ee_pos"] - obs["target_pos"], obs["ee_vel"] - obs["target_vel"]
        dq = obs["joint_vel"]
        tau_d = laws.transpose_jacobian(j, e, de, dq, k.kp, k.kd, k.d_null, k.singular_threshold, k.max_damping)
        return torque_voltage(self.motor, tau_d, obs["torque"], dq, k.k_torque)


# ----------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class SpatialDSCGains(NullSpaceGains):
    """The DSC's gains, names as :class:`ffarm.control.dsc.DSCGains`: ``k1`` (1/s) task error (4),
    ``k2`` (1/s) joint-rate error (6), ``k3`` (1/s) torque error (9), ``rho1`` the sliding
    variable's weight in (6), ``rho2``, ``rho3`` (s) the filter gains ``eps_i = rho_i e^{-decay t}``
    (15), floored at ``eps_floor`` (s, Remark 4); ``gamma3`` the weight of ``|z3|^2 / 2`` in the
    Lyapunov function (the planar proof's is 1), which divides (9)'s coupling term ``H^-1 z2``;
    ``d_null`` (N m s/rad) null-space damping; ``singular_threshold``, ``max_damping``: ``J#``.

    Defaults: (30)'s ``k1``, ``rho1..3`` and schedule; ``k2 = 10``, ``k3 = 50`` and ``gamma3 = 100``
    instead of (30)'s 3, 2 and 1, because the iiwa's wrist is light (link 7 with its rotor about
    6.4e-3 kg m^2): with (30)'s values the torque loop is too slow for the nominal motor's back-EMF
    error (``k_e0 - k_e = 1`` V s/rad, an undamping) and ``H^-1 z2`` makes joint 7 chatter at the
    100 Hz sampling (tests/test_spatial_control.py runs the circle with these defaults)."""

    k1: float = 1.0
    k2: float = 10.0
    k3: float = 50.0
    gamma3: float = 100.0
    rho1: float = 10.0
    rho2: float = 0.05
    rho3: float = 0.05
    decay: float = 0.1
    eps_floor: float = 0.0
    nonnegative: ClassVar[tuple[str, ...]] = ("d_null", "eps_floor")


class SpatialDSC(SpatialPolicy[SpatialDSCGains]):
    """The paper's dynamic-surface control (4)-(9), (15) for n joints and a 3-D task, without the neural terms.

    With ``J = J*``, ``H = H*``, ``c = c*`` (nominal) and the filters sampled as the planar DSC's
    (exact for a held input: ``f+ = f + a (input - f)``, ``a = 1 - e^{-dt/eps}``):

    * (4) ``z1 = x - x_d``, ``qbar = J# (dx_d - k1 z1)``; (5) ``dq_f`` filters ``qbar`` (gain ``eps2``);
    * (6) ``z2 = dq - dq_f``, ``y2 = dq_f - qbar``, ``s_hat = J dq - dx_d + k1 z1`` (7),
      ``taubar = c + H (-k2 z2 - J^T z1 + rho1 J^T J y2 - rho1 J^T s_hat + ddq_f) - d_null N dq``;
    * (8) ``tau_f`` filters ``taubar`` (gain ``eps3``); (9) ``z3 = tau - tau_f``,
      ``u = R0/K0 tau + Ke0 dq + L0/K0 (-k3 z3 - H^-1 z2 / gamma3 + dtau_f)``.
    """

    gains_class = SpatialDSCGains

    def _allocate(self, n_envs: int) -> None:
        super()._allocate(n_envs)
        self.qf = np.zeros((n_envs, self.n))  # filter state dq_f of (5) (rad/s)
        self.tauf = np.zeros((n_envs, self.n))  # filter state tau_f of (8) (N m)

    def filter_gains(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``eps_2(t), eps_3(t)`` (s) of (15) with ``delta = e^{-decay t}``, floored by ``eps_floor``, at each time ``t``."""
        k, delta = self.gains, np.exp(-self.gains.decay * np.asarray(t, dtype=np.float64))
        return np.maximum(k.rho2 * delta, k.eps_floor), np.maximum(k.rho3 * delta, k.eps_floor)

    def _voltage(self, obs: dict[str, np.ndarray], start: np.ndarray) -> np.ndarray:
        k, m, dt = self.gains, self.motor, self.dt
        g = self._generalized(obs)
        eps2, eps3 = self.filter_gains(obs["time"][:, 0])
        a2, a3 = -np.expm1(-dt / eps2), -np.expm1(-dt / eps3)
        gains = (k.k1, k.k2, k.k3, k.gamma3, k.rho1, k.d_null, k.singular_threshold, k.max_damping)
        z1 = obs["ee_pos"] - obs["target_pos"]
        return laws.dsc(
            g.jacobian,
            g.inertia,
            g.bias,
            z1,
            obs["target_vel"],
            obs["joint_vel"],
            obs["torque"],
            a2,
            a3,
            start,
            self.qf,
            self.tauf,
            gains,
            (m.R / m.k_tau, m.k_e, m.L / m.k_tau),
            dt,
        )


SPATIAL_CONTROLLERS: dict[str, type[SpatialPolicy[Any]]] = {
    "computed-torque": SpatialComputedTorque,
    "transpose-jacobian": SpatialTransposeJacobian,
    "dsc": SpatialDSC,
}


def make_spatial_baseline(
    name: str, env: Any, n_envs: int = 1, engine: Literal["kernel", "mujoco"] = "kernel", **gains: float
) -> SpatialPolicy[Any]:
    """The spatial controller ``name`` (one of :data:`SPATIAL_CONTROLLERS`) for ``env`` (a
    ``FreeFloatingArm3D-v0``, wrapped or not, or its vector env), built on its nominal plant only; ``gains``
    override the defaults of the controller's gains dataclass; ``engine`` computes the model (module docstring)."""
    if name not in SPATIAL_CONTROLLERS:
        raise ValueError(f"spatial controller must be one of {sorted(SPATIAL_CONTROLLERS)}, got {name!r}")
    base = getattr(env, "unwrapped", env)
    plant = getattr(base, "nominal_plant", None)
    if not isinstance(plant, SpatialPlant):
        raise TypeError(
            f"env must be a FreeFloatingArm3D-v0 environment (with nominal_plant), got {type(env).__name__}"
        )
    cls = SPATIAL_CONTROLLERS[name]
    fields = {f.name for f in dataclasses.fields(cls.gains_class)}
    unknown = sorted(set(gains) - fields)
    if unknown:
        raise ValueError(f"unknown gain(s) {unknown} for {name!r}; allowed: {sorted(fields)}")
    return cls(plant, base.max_voltage, base.dt, n_envs, cls.gains_class(**gains), engine)
