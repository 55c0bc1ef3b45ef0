"""The paper's adaptive neural dynamic-surface controller (DSC): control law (4)-(9), adaptation (12)-(13), filter gains (15).

:class:`DSCController`'s options give the conventional DSC (constant filter gains) and the
ablation without neural compensators (Figure 3); its gains default to (30).

Sampling (docs/model.md, "Sampling the controller"): the controller runs at the env's period
``dt = model.dt`` with the voltage held in between. The filters (5), (8) are discretized
exactly for a held input, ``qf+ = qbar + (qf - qbar) e^{-dt/eps}``; the errors ``z2, y2`` (and
``z3, y3``) use the filter state at the sampling instant, and the derivative fed forward is the
filter's slope over the sample, ``(qbar - qf)(1 - e^{-dt/eps})/dt``, which tends to a backward
difference as ``eps -> 0`` (Remark 4's direct pass) instead of blowing up. Two stiff parts of
the adaptation laws (12)-(13) are integrated implicitly: the leakage ``||z||^2`` terms, and
the coupling of network 1's update to its own estimate through ``y2`` (see
:meth:`DSCController._adapt`); without the latter the paper's run diverges near t = 38 s,
once ``eps`` is far below ``dt``.

This module is the readable reference, in numpy (``DSCController(..., backend="numpy")``). By
default the controller runs the same computation compiled (:mod:`ffarm.control.dsc_kernel`),
one call per control period for the whole batch: at one environment ``predict`` takes about
5 us instead of 0.3 ms.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Literal

import numpy as np

from ffarm.checks import dataclass_numbers
from ffarm.control import dsc_kernel
from ffarm.control.linalg import damped_solve, mtv, mv, spd_solve
from ffarm.control.policy import Policy, coordinates
from ffarm.physics.dispatch import kernel_for
from ffarm.physics.nominal import NominalModel

Backend = Literal["numba", "numpy"]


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
        dataclass_numbers(self, positive=[f.name for f in dataclasses.fields(self)])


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
        dataclass_numbers(
            self, positive=("decay", "rbf_width", "singular_threshold", "max_damping"), nonnegative=("eps_floor",)
        )

    def delta(self, t: float | np.ndarray) -> np.ndarray:
        """``delta(t)`` of Lemma 1 / Remark 1 (dimensionless), for ``t`` in s."""
        t = np.asarray(t, dtype=float)
        if self.schedule == "exp":
            return np.exp(-self.decay * t)
        if self.schedule == "power":
            return (1.0 + t) ** (-self.decay)
        return np.ones_like(t)


def rbf(r: np.ndarray, width: float, centers: np.ndarray) -> np.ndarray:
    """Basis ``Theta(r)``: ``phi_j = exp(-||r - c_j 1|| / width^2)`` (Section 5), ``(n, nodes)``.

    ``r`` is ``(n, d)``; centre j is the vector ``centers[j] * (1, ..., 1)``. The paper uses
    the norm, not its square.
    """
    diff = r[:, None, :] - centers[None, :, None]
    return np.exp(-np.sqrt(np.einsum("njd,njd->nj", diff, diff)) / width**2)


class DSCController(Policy):
    """The paper's adaptive neural dynamic-surface controller, (4)-(9) with (12)-(13) and (15).

    Uses only the observation and the nominal model: ``B0, J0, V0`` from
    ``model.generalized`` (the zero-momentum quantities of docs/model.md), and the
    nominal motor constants ``k_tau0, L0, R0, k_e0``.

    ``backend="numba"`` (the default) runs each control period of all environments in one
    compiled call (:mod:`ffarm.control.dsc_kernel`, multithreaded for large batches when that
    is faster); ``backend="numpy"`` runs the readable reference below (:meth:`_voltage`), which
    the compiled one agrees with to round-off.

    Internal signals, per environment, for plots (Figure 7) and diagnostics, refreshed at
    every ``predict``: :attr:`w_norms` ``(n, 3)`` Frobenius norms of ``W_1..W_3``,
    :attr:`eps_hat_norms` ``(n, 3)`` norms of ``eps_hat_1..3``, :attr:`eps` ``(n, 2)`` the
    filter gains ``eps_2, eps_3`` (s) used at the last step, and :attr:`signals` (the errors
    ``z1, z2, z3``, filter errors ``y2, y3``, virtual controls ``qbar, taubar`` and the
    voltage ``u``, V). State arrays, updated in place: ``W`` ``(3, n, 7, 2)``, ``eps_hat``
    ``(3, n, 2)``, the filter states ``qf`` (rad/s) and ``tauf`` (N m), ``(n, 2)`` each.
    """

    observation_keys = dsc_kernel.OBS_KEYS
    NODES = dsc_kernel.NODES  # RBF nodes per network, centres j * (1, ..., 1), j = -3..3 (Section 5)

    def __init__(
        self,
        model: NominalModel,
        n_envs: int = 1,
        gains: DSCGains | None = None,
        options: DSCOptions | None = None,
        backend: Backend = "numba",
    ) -> None:
        self.gains = DSCGains() if gains is None else gains
        self.options = DSCOptions() if options is None else options
        if not isinstance(self.gains, DSCGains):
            raise TypeError(f"gains must be DSCGains, got {type(self.gains).__name__}")
        if not isinstance(self.options, DSCOptions):
            raise TypeError(f"options must be DSCOptions, got {type(self.options).__name__}")
        if backend not in ("numba", "numpy"):
            raise ValueError(f"backend must be 'numba' or 'numpy', got {backend!r}")
        self.backend = backend
        self._centers = np.arange(self.NODES, dtype=float) - (self.NODES - 1) / 2
        super().__init__(model, n_envs)
        k, dt = self.gains, self.dt
        # Per network: learning rates dt/beta, dt/mu and leakage rates dt alpha/beta, dt nu/mu of (12)-(13).
        self._rates = tuple(
            (
                dt / getattr(k, f"beta{i}"),
                dt * getattr(k, f"alpha{i}") / getattr(k, f"beta{i}"),
                dt / getattr(k, f"mu{i}"),
                dt * getattr(k, f"nu{i}") / getattr(k, f"mu{i}"),
            )
            for i in (1, 2, 3)
        )
        self._constants = dsc_kernel.pack(model, self.gains, self.options, self._rates)

    def _allocate(self, n: int) -> None:
        super()._allocate(n)
        # Networks 1..3: weights W_i (7 x 2) and residual estimates eps_hat_i (2), zero at start.
        self.W = np.zeros((3, n, self.NODES, 2))
        self.eps_hat = np.zeros((3, n, 2))
        self.qf = np.zeros((n, 2))  # filter state dq_f of (5) (rad/s)
        self.tauf = np.zeros((n, 2))  # filter state tau_f of (8) (N m)
        self._eps = np.full((n, 2), np.nan)
        self._signals = np.full((n, len(dsc_kernel.SIGNALS), 2), np.nan)
        self._theta = np.zeros((n, 3, self.NODES))  # the bases Theta_i of the last step (compiled backend)
        self._no_start = np.zeros(n, dtype=bool)
        # The serial kernel, or the faster of the two lately (a race, not a threshold: ffarm.physics.dispatch).
        self._kernel = kernel_for(n, dsc_kernel.step_serial, dsc_kernel.step_parallel)

    def _reset_envs(self, mask: np.ndarray) -> None:
        self.W[:, mask] = 0.0
        self.eps_hat[:, mask] = 0.0
        # qf, tauf are set to the first virtual controls in _voltage (initial conditions of (5), (8)).

    def _act(self, rows: np.ndarray, episode_start: np.ndarray | None) -> np.ndarray:
        if self.backend == "numpy":
            return super()._act(rows, episode_start)
        action = np.empty((rows.shape[0], 2), dtype=np.float32)
        bad = self._kernel(
            rows,
            self._no_start if episode_start is None else episode_start,
            self._started,
            self._last_time,
            self._constants,
            self.W,
            self.eps_hat,
            self.qf,
            self.tauf,
            self._eps,
            self._theta,
            self._signals,
            action,
        )
        if bad:
            self.nonfinite_actions += bad
        return action

    @property
    def w_norms(self) -> np.ndarray:
        """``||W_i||_F``, shape ``(n_envs, 3)``."""
        return np.sqrt(np.einsum("inkj,inkj->ni", self.W, self.W))

    @property
    def eps_hat_norms(self) -> np.ndarray:
        """``||eps_hat_i||``, shape ``(n_envs, 3)``."""
        return np.sqrt(np.einsum("inj,inj->ni", self.eps_hat, self.eps_hat))

    @property
    def eps(self) -> np.ndarray:
        """The filter gains ``eps_2, eps_3`` (s) of the last step, ``(n_envs, 2)`` (a copy; NaN before the first)."""
        return self._eps.copy()

    @property
    def signals(self) -> dict[str, np.ndarray]:
        """The last step's ``z1, z2, z3, y2, y3, qbar, taubar`` and ``u`` (V), each ``(n_envs, 2)`` (copies)."""
        return {name: self._signals[:, k].copy() for k, name in enumerate(dsc_kernel.SIGNALS)}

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

    def _adapt(
        self, i: int, theta: np.ndarray | None, sigma: np.ndarray, z: np.ndarray, xi: np.ndarray, coupling: float = 0.0
    ) -> None:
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
        """The numpy reference of one control period (the compiled kernel computes the same)."""
        k, o, m, dt = self.gains, self.options, self.model.motor, self.dt
        x, dx = obs["ee_pos"], obs["ee_vel"]
        xd, dxd = obs["target_pos"], obs["target_vel"]
        q, dq, ddq = obs["joint_pos"], obs["joint_vel"], obs["joint_acc"]
        tau, dtau = obs["torque"], obs["torque_rate"]
        g, dg = coordinates(obs)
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
        s_hat = mv(j0, dq) + xi1 - dxd + k.k1 * z1  # (7)
        theta2, xi2 = self._compensator(1, np.concatenate([q, dq, ddq], axis=-1))
        inner = -k.k2 * z2 - mtv(j0, z1) + k.rho1 * mtv(j0, mv(j0, y2)) - k.rho1 * mtv(j0, s_hat) - xi2 + ddqf
        taubar = v0 + mv(b0, inner)  # (6)
        self.tauf[start] = taubar[start]  # tau_f(0) = taubar(0)  (8)
        dtauf = (taubar - self.tauf) * (a3 / dt)  # slope of tau_f over the sample  (8)
        y3 = self.tauf - taubar

        # Step 3: torque error and the armature voltage.
        z3 = tau - self.tauf
        theta3, xi3 = self._compensator(2, np.concatenate([tau, dtau, dq], axis=-1))
        # (9); B0 symmetric
        u = m.R / m.k_tau * tau + m.k_e * dq + m.L / m.k_tau * (-xi3 - k.k3 * z3 - spd_solve(b0, z2) + dtauf)

        # Adaptation (12)-(13), with the measured sliding variable s = dx - dx_d + k1 z1.
        s = dx - dxd + k.k1 * z1
        self._adapt(0, theta1, z1 + 2.0 * k.rho1 * (s - mv(j0, y2)), z1, xi1, coupling=2.0 * k.rho1)  # (12)
        self._adapt(1, theta2, z2, z2, xi2)  # (13)
        self._adapt(2, theta3, z3, z3, xi3)  # (13)

        # Advance the filters to the next sample (exact for the held inputs qbar, taubar).
        self.qf += a2 * (qbar - self.qf)
        self.tauf += a3 * (taubar - self.tauf)
        self._eps[:] = np.stack([eps2, eps3], axis=-1)
        for j, value in enumerate((z1, z2, z3, y2, y3, qbar, taubar, u)):  # in the order of dsc_kernel.SIGNALS
            self._signals[:, j] = value
        return u
