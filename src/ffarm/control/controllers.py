"""The paper's controllers as policy-like baselines for ``FreeFloatingArm-v0``.

* :class:`DSCController` -- the adaptive neural dynamic-surface controller of the paper: control
  law (4)-(9), adaptation laws (12)-(13), filter gains (15). Its options give the conventional
  DSC (constant filter gains) and the ablation without neural compensators (Figure 3).
* :class:`ComputedTorqueController` -- a nominal-model computed-torque / Jacobian-inverse
  controller without adaptation, the textbook reference.
* :class:`ZeroPolicy` -- no voltage at all.

Every policy acts like a Stable-Baselines3 model: ``predict(observation, state=None,
episode_start=None, deterministic=True) -> (action, None)`` takes the environment's ``Dict``
observation, unbatched (each value of shape ``(k,)``, action ``(2,)``) or batched (each value
``(n_envs, k)``, action ``(n_envs, 2)``), and returns the *normalized* action ``u /
max_voltage`` as ``float32``, not clipped (the environment clips). One object serves
``n_envs`` environments, vectorized with numpy. A controller uses only the observation and the
:class:`~ffarm.physics.nominal.NominalModel` (``env.unwrapped.nominal_model``), never the true plant.

The named configurations of :data:`BASELINE_NAMES` live in the repository's ``baselines/``
folder (one TOML file each); :func:`make_baseline` builds one.

Sampling (``shared/MODEL.md``, sampled-data notes): the controller runs at the env's period
``dt = model.dt`` with the voltage held in between. The filters (5), (8) are discretized
exactly for a held input, ``qf+ = qbar + (qf - qbar) e^{-dt/eps}``; the errors ``z2, y2`` (and
``z3, y3``) use the filter state at the sampling instant, and the derivative fed forward is the
filter's slope over the sample, ``(qbar - qf)(1 - e^{-dt/eps})/dt``, which tends to a backward
difference as ``eps -> 0`` (Remark 4's direct pass) instead of blowing up. Two stiff parts of
the adaptation laws (12)-(13) are integrated implicitly: the leakage ``||z||^2`` terms, and
the coupling of network 1's update to its own estimate through ``y2`` (see
:meth:`DSCController._adapt`); without the latter the paper's run diverges near t = 38 s,
once ``eps`` is far below ``dt``.
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np

from ffarm.physics.nominal import NominalModel
from ffarm.tasks.scenarios import data_dir

BASELINE_NAMES: tuple[str, ...] = ("dsc", "dsc-conventional", "dsc-no-nn", "computed-torque", "zero")
CONTROLLER_KINDS = ("dsc", "computed-torque", "zero")

# Observation keys each controller reads (a subset of ffarm.environments.arm.OBSERVATION_KEYS).
_DSC_KEYS = ("ee_pos", "ee_vel", "target_pos", "target_vel", "base_pose", "base_vel",
             "joint_pos", "joint_vel", "joint_acc", "torque", "torque_rate", "time")  # fmt: skip
_CT_KEYS = ("ee_pos", "ee_vel", "target_pos", "target_vel", "target_acc", "base_pose", "base_vel",
            "joint_pos", "joint_vel", "torque", "time")  # fmt: skip


# ----------------------------------------------------------------------------------------------
# Parameters


def _validate_numbers(obj: object, *, positive: tuple[str, ...] = (), nonnegative: tuple[str, ...] = ()) -> None:
    """Coerce numeric fields to float; raise ``ValueError`` naming the first bad field."""
    name = type(obj).__name__
    for field in positive + nonnegative:
        value = getattr(obj, field)
        if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
            raise ValueError(f"{name}.{field} must be a number, got {value!r}")
        value = float(value)
        if not math.isfinite(value) or (value <= 0.0 if field in positive else value < 0.0):
            kind = "positive" if field in positive else "non-negative"
            raise ValueError(f"{name}.{field} must be a {kind} finite number, got {value!r}")
        object.__setattr__(obj, field, value)


@dataclass(frozen=True)
class DSCGains:
    """The gains of Theorem 1, defaults (30).

    ``k1`` (1/s) task-space error gain of (4); ``k2`` (1/s) joint-rate error gain of (6);
    ``k3`` (1/s) torque error gain of (9). ``alpha_i, beta_i, nu_i, mu_i`` (i = 1, 2, 3) are
    the leakage and learning-rate constants of the adaptation laws (12)-(13) of network i;
    ``rho1`` (the paper's varrho_1) weights the sliding variable in (6) and (12); ``rho2``,
    ``rho3`` (s) scale the filter gains ``eps_i(t) = rho_i delta(t)`` of (15).
    """

    k1: float = 1.0
    k2: float = 3.0
    k3: float = 2.0
    alpha1: float = 3.0
    alpha2: float = 3.0
    alpha3: float = 3.0
    beta1: float = 1.0
    beta2: float = 1.0
    beta3: float = 1.0
    nu1: float = 3.0
    nu2: float = 3.0
    nu3: float = 3.0
    mu1: float = 1.0
    mu2: float = 1.0
    mu3: float = 1.0
    rho1: float = 10.0
    rho2: float = 0.05
    rho3: float = 0.05

    def __post_init__(self) -> None:
        # Theorem 1 asks all of them to be positive.
        _validate_numbers(self, positive=tuple(f.name for f in dataclasses.fields(self)))


ScheduleKind = Literal["exp", "power", "constant"]


@dataclass(frozen=True)
class DSCOptions:
    """Structural options of :class:`DSCController`.

    ``schedule`` picks ``delta(t)`` of the filter gains ``eps_i(t) = rho_i delta(t)`` (15):
    ``"exp"`` is ``e^{-decay t}`` (the paper, ``decay = 0.1`` 1/s), ``"power"`` is ``(1 +
    t)^{-decay}`` (Remark 1; Lemma 1 needs ``decay > 1``), ``"constant"`` is ``delta = 1``
    (conventional DSC, ``eps_i = rho_i``). ``eps_floor`` (s) bounds ``eps_i`` from below, the
    compromise of Remark 4 (0: no floor). ``neural`` switches the three RBF compensators on or
    off (Figure 3's ablation). ``rbf_width`` is the paper's varpi. ``singular_threshold``
    (m/rad) and ``max_damping`` (m/rad) set the damped inverse of ``J0`` (see
    :func:`damped_solve`); on the paper's trajectory ``J0`` stays far from singular, so the
    inverse there is exact.
    """

    schedule: ScheduleKind = "exp"
    decay: float = 0.1
    eps_floor: float = 0.0
    neural: bool = True
    rbf_width: float = 4.0
    singular_threshold: float = 0.05
    max_damping: float = 0.05

    def __post_init__(self) -> None:
        if self.schedule not in ("exp", "power", "constant"):
            raise ValueError(f"DSCOptions.schedule must be 'exp', 'power' or 'constant', got {self.schedule!r}")
        if not isinstance(self.neural, (bool, np.bool_)):
            raise ValueError(f"DSCOptions.neural must be true or false, got {self.neural!r}")
        object.__setattr__(self, "neural", bool(self.neural))
        _validate_numbers(self, positive=("decay", "rbf_width", "singular_threshold", "max_damping"),
                          nonnegative=("eps_floor",))

    def delta(self, t: np.ndarray) -> np.ndarray:
        """``delta(t)`` of Lemma 1 / Remark 1 (dimensionless), for ``t`` in s."""
        t = np.asarray(t, dtype=float)
        if self.schedule == "exp":
            return np.exp(-self.decay * t)
        if self.schedule == "power":
            return (1.0 + t) ** (-self.decay)
        return np.ones_like(t)


@dataclass(frozen=True)
class ComputedTorqueGains:
    """Gains of :class:`ComputedTorqueController`.

    ``kp`` (1/s^2) and ``kd`` (1/s): task-space PD on the end-effector error; ``k_torque``
    (1/s): proportional torque loop closed through the motor's inductance.
    ``singular_threshold`` and ``max_damping`` (m/rad): the damped inverse of ``J0``.
    """

    kp: float = 16.0
    kd: float = 8.0
    k_torque: float = 20.0
    singular_threshold: float = 0.05
    max_damping: float = 0.05

    def __post_init__(self) -> None:
        _validate_numbers(self, positive=tuple(f.name for f in dataclasses.fields(self)))


# ----------------------------------------------------------------------------------------------
# Batched 2x2 algebra (closed forms: cheaper than np.linalg on tiny matrices)


def _mv(a: np.ndarray, v: np.ndarray) -> np.ndarray:
    """``a @ v`` for ``a`` ``(n, 2, 2)`` and ``v`` ``(n, 2)``."""
    return np.einsum("nij,nj->ni", a, v)


def _mtv(a: np.ndarray, v: np.ndarray) -> np.ndarray:
    """``a^T @ v``."""
    return np.einsum("nji,nj->ni", a, v)


def _spd_solve(b: np.ndarray, v: np.ndarray) -> np.ndarray:
    """``b^-1 v`` for symmetric positive-definite 2x2 ``b`` (the inertia ``B0``, never singular)."""
    det = b[:, 0, 0] * b[:, 1, 1] - b[:, 0, 1] * b[:, 1, 0]
    out = np.empty_like(v)
    out[:, 0] = (b[:, 1, 1] * v[:, 0] - b[:, 0, 1] * v[:, 1]) / det
    out[:, 1] = (b[:, 0, 0] * v[:, 1] - b[:, 1, 0] * v[:, 0]) / det
    return out


def smallest_singular_value(a: np.ndarray) -> np.ndarray:
    """``sigma_min`` of each 2x2 matrix in ``a`` ``(..., 2, 2)``, as ``|det| / sigma_max``."""
    a00, a01, a10, a11 = a[..., 0, 0], a[..., 0, 1], a[..., 1, 0], a[..., 1, 1]
    fro2 = a00 * a00 + a01 * a01 + a10 * a10 + a11 * a11
    det = a00 * a11 - a01 * a10
    sigma_max2 = 0.5 * (fro2 + np.sqrt(np.maximum(fro2 * fro2 - 4.0 * det * det, 0.0)))
    return np.abs(det) / np.sqrt(np.maximum(sigma_max2, 1e-300))


def damped_solve(j: np.ndarray, v: np.ndarray, threshold: float, max_damping: float) -> np.ndarray:
    """``J^-1 v``, damped near singularities: ``J^T (J J^T + lambda^2 I)^-1 v``, for ``j`` ``(n, 2, 2)``.

    The paper assumes ``J0`` never singular; on other scenarios it can be. The damping is zero
    while ``sigma_min(J) >= threshold`` -- the exact inverse, the paper's controller -- and
    grows smoothly to ``max_damping`` at a singularity, ``lambda^2 = max_damping^2 (1 -
    (sigma_min / threshold)^2)`` (Nakamura and Hanafusa's damped least squares with
    Chiaverini's schedule). The result stays finite and bounded by ``|v| / (2 lambda)``.
    Closed form for 2x2 (numpy's batched solvers cost more than the arithmetic on tiny matrices).
    """
    a, b, c, d = j[:, 0, 0], j[:, 0, 1], j[:, 1, 0], j[:, 1, 1]
    fro2 = a * a + b * b + c * c + d * d
    det = a * d - b * c
    sigma_max2 = 0.5 * (fro2 + np.sqrt(np.maximum(fro2 * fro2 - 4.0 * det * det, 0.0)))
    sigma_min2 = det * det / np.maximum(sigma_max2, 1e-300)
    lam2 = max_damping**2 * np.clip(1.0 - sigma_min2 / threshold**2, 0.0, 1.0)
    v0, v1 = v[:, 0], v[:, 1]
    # w = (J J^T + lambda^2 I)^-1 v, with det(J J^T + lambda^2 I) = det^2 + lambda^2 |J|_F^2 + lambda^4 > 0.
    p, r, q = a * a + b * b + lam2, a * c + b * d, c * c + d * d + lam2
    det_m = det * det + lam2 * (fro2 + lam2)
    w0, w1 = (q * v0 - r * v1) / det_m, (p * v1 - r * v0) / det_m
    out = np.empty_like(v)
    out[:, 0] = a * w0 + c * w1
    out[:, 1] = b * w0 + d * w1
    return out


def rbf(r: np.ndarray, width: float, centers: np.ndarray) -> np.ndarray:
    """Basis ``Theta(r)``: ``phi_j = exp(-||r - c_j 1|| / width^2)`` (Section 5), ``(n, nodes)``.

    ``r`` is ``(n, d)``; centre j is the vector ``centers[j] * (1, ..., 1)``. The paper uses
    the norm, not its square.
    """
    diff = r[:, None, :] - centers[None, :, None]
    return np.exp(-np.sqrt(np.einsum("njd,njd->nj", diff, diff)) / width**2)


# ----------------------------------------------------------------------------------------------
# Policies


class Policy:
    """Base class: SB3-style ``predict`` over a batch of ``n_envs`` environments.

    Subclasses implement ``_voltage(obs, start) -> volts (n, 2)`` on batched float64 arrays,
    where ``start`` marks the environments whose episode begins at this observation (their
    internal state must be re-initialized), and ``_reset_envs(mask)``.

    An environment's episode is taken to (re)start when ``episode_start`` is true for it, at
    the first call after :meth:`reset` or construction, or when its observed ``time`` is
    smaller than at the previous call (a new episode that nobody announced).
    """

    observation_keys: tuple[str, ...] = ("time",)

    def __init__(self, model: NominalModel, n_envs: int = 1) -> None:
        if not isinstance(model, NominalModel):
            raise TypeError(f"model must be a NominalModel (env.unwrapped.nominal_model), got {type(model).__name__}")
        if isinstance(n_envs, bool) or not isinstance(n_envs, (int, np.integer)) or n_envs < 1:
            raise ValueError(f"n_envs must be a positive integer, got {n_envs!r}")
        self.model = model
        self.dt = float(model.dt)
        self.n_envs = int(n_envs)
        # Count of actions replaced because they came out non-finite (never expected; see predict).
        self.nonfinite_actions = 0
        self._allocate(self.n_envs)

    # -- state management --------------------------------------------------------------------
    def _allocate(self, n: int) -> None:
        self.n_envs = n
        self._started = np.zeros(n, dtype=bool)
        self._last_time = np.full(n, -np.inf)

    def _reset_envs(self, mask: np.ndarray) -> None:
        """Re-initialize the internal state of the environments in ``mask`` (subclasses extend)."""

    def reset(self) -> None:
        """Forget every environment's episode (call before a new episode in a plain loop)."""
        self._started[:] = False
        self._last_time[:] = -np.inf

    # -- the SB3 interface -------------------------------------------------------------------
    def predict(
        self,
        observation: dict[str, np.ndarray],
        state: Any = None,
        episode_start: np.ndarray | None = None,
        deterministic: bool = True,
    ) -> tuple[np.ndarray, None]:
        """The normalized action for ``observation`` (see the module docstring); ``state`` is unused."""
        obs, batched = self._batch(observation)
        n = obs["time"].shape[0]
        if n != self.n_envs:
            # A batch of another size is only acceptable when every environment starts afresh.
            fresh = not self._started.any() or (episode_start is not None and np.all(episode_start))
            if not fresh:
                raise ValueError(
                    f"observation holds {n} environments but this policy tracks {self.n_envs} "
                    "mid-episode; build it with n_envs={n} or reset() it first"
                )
            self._allocate(n)
        t = obs["time"][:, 0]
        start = ~self._started | (t < self._last_time)
        if episode_start is not None:
            episode_start = np.asarray(episode_start, dtype=bool).reshape(-1)
            if episode_start.shape != (n,):
                raise ValueError(f"episode_start must have {n} entries, got shape {episode_start.shape}")
            start |= episode_start
        if start.any():
            self._reset_envs(start)
        volts = self._voltage(obs, start)
        self._started[:] = True
        self._last_time[:] = t
        action = volts / self.model.max_voltage
        if not np.all(np.isfinite(action)):
            # Defensive only: the damped inverse and the implicit updates keep every signal
            # finite on the shipped scenarios (tests check this counter stays 0). An env
            # rejects non-finite actions, so fall back to zero volts rather than crash a sweep.
            bad = ~np.isfinite(action)
            self.nonfinite_actions += int(bad.any(axis=-1).sum())
            action = np.where(bad, 0.0, action)
        action = action.astype(np.float32)
        return (action if batched else action[0]), None

    def _batch(self, observation: dict[str, np.ndarray]) -> tuple[dict[str, np.ndarray], bool]:
        if not isinstance(observation, dict):
            raise TypeError(
                f"observation must be the env's Dict observation, got {type(observation).__name__}; "
                "a FlatObservation-wrapped env cannot drive this controller"
            )
        missing = [k for k in self.observation_keys if k not in observation]
        if missing:
            raise KeyError(f"observation lacks the key(s) {missing}")
        batched = np.ndim(observation["time"]) == 2
        obs = {}
        for key in self.observation_keys:
            value = np.asarray(observation[key], dtype=float)
            obs[key] = value if batched else value[None]
        return obs, batched

    def _voltage(self, obs: dict[str, np.ndarray], start: np.ndarray) -> np.ndarray:
        raise NotImplementedError


class ZeroPolicy(Policy):
    """No voltage: the arm coasts (a floor every controller should beat)."""

    def _voltage(self, obs: dict[str, np.ndarray], start: np.ndarray) -> np.ndarray:
        return np.zeros((obs["time"].shape[0], 2))


def _coordinates(obs: dict[str, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """Measured ``g = (base pose, q)`` and ``dg`` from the observation."""
    g = np.concatenate([obs["base_pose"], obs["joint_pos"]], axis=-1)
    dg = np.concatenate([obs["base_vel"], obs["joint_vel"]], axis=-1)
    return g, dg


class ComputedTorqueController(Policy):
    """Nominal-model computed torque with a Jacobian inverse, no adaptation (a reference).

    ``ddq_d = J0^-1 (ddx_d - kd (dx - dx_d) - kp (x - x_d) - dJ0 dq)``, ``tau_d = B0 ddq_d +
    V0``, and a torque loop through the nominal motor,
    ``u = R0/k_tau0 tau_d + k_e0 dq + L0/k_tau0 k_torque (tau_d - tau)`` (V). ``dJ0 dq`` is a
    directional finite difference of the nominal ``J0`` along the measured velocity.
    Everything nominal is wrong on the true plant, so it tracks with a residual error.
    """

    observation_keys = _CT_KEYS

    def __init__(self, model: NominalModel, n_envs: int = 1, gains: ComputedTorqueGains | None = None) -> None:
        self.gains = ComputedTorqueGains() if gains is None else gains
        if not isinstance(self.gains, ComputedTorqueGains):
            raise TypeError(f"gains must be ComputedTorqueGains, got {type(self.gains).__name__}")
        super().__init__(model, n_envs)

    def _voltage(self, obs: dict[str, np.ndarray], start: np.ndarray) -> np.ndarray:
        k, m = self.gains, self.model.motor
        g, dg = _coordinates(obs)
        b0, j0, v0 = self.model.generalized(g, dg)
        h = 1e-6  # s: step of the directional derivative dJ0/dt = (J0(g + h dg) - J0(g)) / h
        _, j0_ahead, _ = self.model.generalized(g + h * dg, dg)
        dq = obs["joint_vel"]
        dj0_dq = _mv((j0_ahead - j0) / h, dq)
        e, de = obs["ee_pos"] - obs["target_pos"], obs["ee_vel"] - obs["target_vel"]
        ddq_d = damped_solve(j0, obs["target_acc"] - k.kd * de - k.kp * e - dj0_dq, k.singular_threshold, k.max_damping)
        tau_d = _mv(b0, ddq_d) + v0
        return m.R / m.k_tau * tau_d + m.k_e * dq + m.L / m.k_tau * k.k_torque * (tau_d - obs["torque"])


class DSCController(Policy):
    """The paper's adaptive neural dynamic-surface controller, (4)-(9) with (12)-(13) and (15).

    Uses only the observation and the nominal model: ``B0, J0, V0`` from
    ``model.generalized`` (the zero-momentum quantities of ``shared/MODEL.md``), and the
    nominal motor constants ``k_tau0, L0, R0, k_e0``.

    Internal signals, per environment, for plots (Figure 7) and diagnostics, refreshed at
    every ``predict``: :attr:`w_norms` ``(n, 3)`` Frobenius norms of ``W_1..W_3``,
    :attr:`eps_hat_norms` ``(n, 3)`` norms of ``eps_hat_1..3``, :attr:`eps` ``(n, 2)`` the
    filter gains ``eps_2, eps_3`` (s) used at the last step, and :attr:`signals` (the errors
    ``z1, z2, z3``, filter errors ``y2, y3`` and virtual controls ``qbar, taubar``).
    """

    observation_keys = _DSC_KEYS
    NODES = 7  # RBF nodes per network, centres j * (1, ..., 1), j = -3..3 (Section 5)

    def __init__(
        self,
        model: NominalModel,
        n_envs: int = 1,
        gains: DSCGains | None = None,
        options: DSCOptions | None = None,
    ) -> None:
        self.gains = DSCGains() if gains is None else gains
        self.options = DSCOptions() if options is None else options
        if not isinstance(self.gains, DSCGains):
            raise TypeError(f"gains must be DSCGains, got {type(self.gains).__name__}")
        if not isinstance(self.options, DSCOptions):
            raise TypeError(f"options must be DSCOptions, got {type(self.options).__name__}")
        self._centers = np.arange(self.NODES, dtype=float) - (self.NODES - 1) / 2
        self.signals: dict[str, np.ndarray] = {}
        super().__init__(model, n_envs)
        k, dt = self.gains, self.dt
        # Per network: learning rates dt/beta, dt/mu and leakage rates dt alpha/beta, dt nu/mu of (12)-(13).
        self._rates = tuple(
            (dt / getattr(k, f"beta{i}"), dt * getattr(k, f"alpha{i}") / getattr(k, f"beta{i}"),
             dt / getattr(k, f"mu{i}"), dt * getattr(k, f"nu{i}") / getattr(k, f"mu{i}"))
            for i in (1, 2, 3)
        )  # fmt: skip

    def _allocate(self, n: int) -> None:
        super()._allocate(n)
        # Networks 1..3: weights W_i (7 x 2) and residual estimates eps_hat_i (2), zero at start.
        self.W = np.zeros((3, n, self.NODES, 2))
        self.eps_hat = np.zeros((3, n, 2))
        self.qf = np.zeros((n, 2))  # filter state dq_f of (5) (rad/s)
        self.tauf = np.zeros((n, 2))  # filter state tau_f of (8) (N m)
        self.eps = np.full((n, 2), np.nan)

    def _reset_envs(self, mask: np.ndarray) -> None:
        self.W[:, mask] = 0.0
        self.eps_hat[:, mask] = 0.0
        # qf, tauf are set to the first virtual controls in _voltage (initial conditions of (5), (8)).

    @property
    def w_norms(self) -> np.ndarray:
        """``||W_i||_F``, shape ``(n_envs, 3)``."""
        return np.sqrt(np.einsum("inkj,inkj->ni", self.W, self.W))

    @property
    def eps_hat_norms(self) -> np.ndarray:
        """``||eps_hat_i||``, shape ``(n_envs, 3)``."""
        return np.sqrt(np.einsum("inj,inj->ni", self.eps_hat, self.eps_hat))

    def filter_gains(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``eps_2(t), eps_3(t)`` (s) of (15), floored by ``eps_floor`` (Remark 4)."""
        k, o = self.gains, self.options
        delta = o.delta(t)
        return np.maximum(k.rho2 * delta, o.eps_floor), np.maximum(k.rho3 * delta, o.eps_floor)

    def _compensator(self, i: int, r: np.ndarray) -> tuple[np.ndarray | None, np.ndarray]:
        """Network i's basis ``Theta_i(r)`` and estimate ``Xi_hat_i = W_i^T Theta_i + eps_hat_i``."""
        if not self.options.neural:
            return None, np.zeros((r.shape[0], 2))
        theta = rbf(r, self.options.rbf_width, self._centers)
        return theta, np.einsum("nkj,nk->nj", self.W[i], theta) + self.eps_hat[i]

    def _adapt(self, i: int, theta: np.ndarray | None, sigma: np.ndarray, z: np.ndarray,
               xi: np.ndarray, coupling: float = 0.0) -> None:
        """One sample of (12)/(13) for network i: driving signal ``sigma``, leakage ``||z||^2``.

        Two stiff parts are integrated implicitly (backward Euler), the rest explicitly:

        * the leakage ``alpha ||z||^2 W`` is stiff while ``||z||`` is large (sampled-data note 1):
          ``W+ = (W + dt/beta Theta sigma^T) / (1 + dt alpha ||z||^2 / beta)``, same for eps_hat;
        * ``coupling`` ``c`` declares that ``sigma`` falls by ``c`` per unit rise of the network's own
          estimate ``Xi_hat`` (``xi``, at the current weights). In (12), ``sigma_1`` contains
          ``-2 rho1 J0 y2`` and ``y2 = q_f - qbar`` contains ``+J0^-1 Xi_hat_1`` through (4), so
          ``c = 2 rho1``. Taken explicitly this loop has the per-sample multiplier ``1 - a - dt G``
          (``a = 1 - e^{-dt/eps}``, ``G = c (1/mu + ||Theta||^2/beta)``, about 100/s with (30)),
          which leaves the unit circle once ``eps << dt`` and ``||Theta_1||^2 > 4`` -- on the paper's
          run near t = 38 s. Evaluating ``sigma`` at the updated estimate (a scalar division per
          environment) makes it ``1/(1 + dt G) - a``, inside the unit circle for every eps and dt.
        """
        if theta is None:
            return
        rate_w, leak_rate_w, rate_e, leak_rate_e = self._rates[i]
        w, e = self.W[i], self.eps_hat[i]
        zz = (z * z).sum(axis=-1)
        leak_w = (1.0 + leak_rate_w * zz)[:, None]  # implicit leakage divisors
        leak_e = (1.0 + leak_rate_e * zz)[:, None]
        if coupling:
            # Xi_hat+ = leak_only + gain sigma+, and sigma+ = sigma - c (Xi_hat+ - xi): solve for sigma+.
            leak_only = np.einsum("nkj,nk->nj", w, theta) / leak_w + e / leak_e
            gain = rate_w * (theta * theta).sum(axis=-1, keepdims=True) / leak_w + rate_e / leak_e
            sigma = (sigma - coupling * (leak_only - xi)) / (1.0 + coupling * gain)
        w += rate_w * theta[:, :, None] * sigma[:, None, :]
        w /= leak_w[:, :, None]
        e += rate_e * sigma
        e /= leak_e

    def _voltage(self, obs: dict[str, np.ndarray], start: np.ndarray) -> np.ndarray:
        k, o, m, dt = self.gains, self.options, self.model.motor, self.dt
        x, dx = obs["ee_pos"], obs["ee_vel"]
        xd, dxd = obs["target_pos"], obs["target_vel"]
        q, dq, ddq = obs["joint_pos"], obs["joint_vel"], obs["joint_acc"]
        tau, dtau = obs["torque"], obs["torque_rate"]
        g, dg = _coordinates(obs)
        b0, j0, v0 = self.model.generalized(g, dg)
        eps2, eps3 = self.filter_gains(obs["time"][:, 0])
        # Filters (5), (8) under a held input: state moves by a fraction (1 - e^{-dt/eps}) of
        # its distance to the input over one sample. e^{-dt/eps} underflows to 0 harmlessly as
        # eps -> 0 (the direct-pass limit of Remark 4), so no overflow however small eps gets.
        a2 = -np.expm1(-dt / eps2)[:, None]
        a3 = -np.expm1(-dt / eps3)[:, None]

        # Step 1: task-space error and the virtual control for dq.
        z1 = x - xd
        theta1, xi1 = self._compensator(0, np.concatenate([q, dq], axis=-1))
        qbar = damped_solve(j0, -k.k1 * z1 + dxd - xi1, o.singular_threshold, o.max_damping)  # (4)
        self.qf[start] = qbar[start]  # dq_f(0) = qbar(0)  (5)
        ddqf = (qbar - self.qf) * (a2 / dt)  # slope of dq_f over the sample  (5)
        y2 = self.qf - qbar

        # Step 2: joint-rate error and the virtual control for tau.
        z2 = dq - self.qf
        s_hat = _mv(j0, dq) + xi1 - dxd + k.k1 * z1  # (7)
        theta2, xi2 = self._compensator(1, np.concatenate([q, dq, ddq], axis=-1))
        inner = (-k.k2 * z2 - _mtv(j0, z1) + k.rho1 * _mtv(j0, _mv(j0, y2)) - k.rho1 * _mtv(j0, s_hat)
                 - xi2 + ddqf)  # fmt: skip
        taubar = v0 + _mv(b0, inner)  # (6)
        self.tauf[start] = taubar[start]  # tau_f(0) = taubar(0)  (8)
        dtauf = (taubar - self.tauf) * (a3 / dt)  # slope of tau_f over the sample  (8)
        y3 = self.tauf - taubar

        # Step 3: torque error and the armature voltage.
        z3 = tau - self.tauf
        theta3, xi3 = self._compensator(2, np.concatenate([tau, dtau, dq], axis=-1))
        u = (m.R / m.k_tau * tau + m.k_e * dq
             + m.L / m.k_tau * (-xi3 - k.k3 * z3 - _spd_solve(b0, z2) + dtauf))  # (9); B0 symmetric  # fmt: skip

        # Adaptation (12)-(13), with the measured sliding variable s = dx - dx_d + k1 z1.
        s = dx - dxd + k.k1 * z1
        self._adapt(0, theta1, z1 + 2.0 * k.rho1 * (s - _mv(j0, y2)), z1, xi1, coupling=2.0 * k.rho1)  # (12)
        self._adapt(1, theta2, z2, z2, xi2)  # (13)
        self._adapt(2, theta3, z3, z3, xi3)  # (13)

        # Advance the filters to the next sample (exact for the held inputs qbar, taubar).
        self.qf += a2 * (qbar - self.qf)
        self.tauf += a3 * (taubar - self.tauf)
        self.eps = np.stack([eps2, eps3], axis=-1)
        self.signals = {"z1": z1, "z2": z2, "z3": z3, "y2": y2, "y3": y3, "qbar": qbar, "taubar": taubar}
        return u


# ----------------------------------------------------------------------------------------------
# Named baselines


@dataclass(frozen=True)
class BaselineConfig:
    """A parsed ``baselines/<name>.toml``: which controller, its gains and options."""

    name: str
    controller: str
    description: str
    gains: dict[str, Any]
    options: dict[str, Any]
    path: Path | None = None


def load_baseline_config(name_or_path: str | Path) -> BaselineConfig:
    """Read a shipped baseline by name (``"dsc"``) or a user's config file by ``.toml`` path."""
    path = Path(name_or_path)
    if path.suffix != ".toml":
        if name_or_path not in BASELINE_NAMES:
            raise ValueError(f"unknown baseline {name_or_path!r}; available: {', '.join(BASELINE_NAMES)}")
        path = data_dir("baselines") / f"{name_or_path}.toml"
    if not path.is_file():
        raise FileNotFoundError(f"baseline config {path} does not exist")
    try:
        data = tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as err:
        raise ValueError(f"baseline config {path} is not valid TOML: {err}") from err
    unknown = set(data) - {"controller", "description", "gains", "options"}
    if unknown:
        raise ValueError(
            f"baseline config {path}: unknown keys {sorted(unknown)}; allowed: controller, description, gains, options"
        )
    controller = data.get("controller")
    if controller not in CONTROLLER_KINDS:
        raise ValueError(f"baseline config {path}: controller must be one of {CONTROLLER_KINDS}, got {controller!r}")
    return BaselineConfig(path.stem, controller, data.get("description", ""), dict(data.get("gains", {})),
                          dict(data.get("options", {})), path)  # fmt: skip


def _field_names(cls: type) -> set[str]:
    return {f.name for f in dataclasses.fields(cls)}


def build_policy(config: BaselineConfig, model: NominalModel, n_envs: int = 1, **overrides: Any) -> Policy:
    """The policy a :class:`BaselineConfig` describes; ``overrides`` replace gains or options by name."""
    if config.controller == "zero":
        allowed: set[str] = set()
    elif config.controller == "dsc":
        allowed = _field_names(DSCGains) | _field_names(DSCOptions)
    else:
        allowed = _field_names(ComputedTorqueGains)
    unknown = (set(overrides) | set(config.gains) | set(config.options)) - allowed
    if unknown:
        raise ValueError(
            f"baseline {config.name!r} ({config.controller}) has no parameter(s) {sorted(unknown)}; "
            f"allowed: {', '.join(sorted(allowed)) or 'none'}"
        )
    merged = {**config.gains, **config.options, **overrides}
    if config.controller == "zero":
        return ZeroPolicy(model, n_envs)
    if config.controller == "dsc":
        gains = DSCGains(**{k: v for k, v in merged.items() if k in _field_names(DSCGains)})
        options = DSCOptions(**{k: v for k, v in merged.items() if k in _field_names(DSCOptions)})
        return DSCController(model, n_envs, gains, options)
    return ComputedTorqueController(model, n_envs, ComputedTorqueGains(**merged))


def make_baseline(name: str, model: NominalModel, n_envs: int = 1, **overrides: Any) -> Policy:
    """A named baseline of :data:`BASELINE_NAMES` for ``n_envs`` environments.

    ``model`` is ``env.unwrapped.nominal_model``; ``overrides`` replace the config's gains or
    options, e.g. ``make_baseline("dsc", model, k1=3.0)``. An unknown name or parameter
    raises ``ValueError`` listing what is available.
    """
    if name not in BASELINE_NAMES:
        raise ValueError(f"unknown baseline {name!r}; available: {', '.join(BASELINE_NAMES)}")
    return build_policy(load_baseline_config(name), model, n_envs, **overrides)
