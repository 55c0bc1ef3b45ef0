"""Theorem 1's conditions as a function, for a user tuning the DSC gains.

Theorem 1 guarantees asymptotic tracking if the gains satisfy (14) and the filter gains (15)
satisfy (16), with ``delta(t)`` as in Lemma 1. The conditions involve bounds on the nominal
model, ``||J0|| <= Delta_J0`` and ``||B0^-1|| <= Delta_B0^-1`` (computed here over a joint-space
workspace from the :class:`~ffarm.physics.nominal.NominalModel`), and bounds on the ideal network
weights and residuals, ``||W_i||_F <= Delta_W_i`` and ``||eps_i|| <= Delta_eps_i`` (unknowable
in practice: the user supplies them). :func:`check_theorem1` reports which condition holds,
by how much, and the ``eta_1..eta_6`` of the proof, (21)-(22).

Example::

    from ffarm.control.theory import nominal_bounds, check_theorem1
    report = check_theorem1(DSCGains(), nominal_bounds(env.unwrapped.nominal_model), delta_w=0.3)
    print(report)             # a table of every condition
    report.failures           # the conditions that fail
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from ffarm.control import DSCGains, DSCOptions
from ffarm.physics.nominal import NominalModel


@dataclass(frozen=True)
class NominalBounds:
    """``Delta_J0 = max ||J0||`` (m/rad) and ``Delta_B0^-1 = max ||B0^-1||`` (1/(kg m^2)),
    spectral norms over a rectangle of joint angles (rad), from a grid of ``points x points``.

    Neither norm depends on the base position or attitude (turning the whole free-floating
    system turns ``J0`` and leaves ``B0`` unchanged), so the workspace is in ``(q1, q2)`` only.
    """

    delta_j0: float
    delta_b0_inv: float
    q1_range: tuple[float, float] = (-math.pi, math.pi)
    q2_range: tuple[float, float] = (-math.pi, math.pi)
    points: int = 0

    def __post_init__(self) -> None:
        for name in ("delta_j0", "delta_b0_inv"):
            value = getattr(self, name)
            if (
                isinstance(value, bool)
                or not isinstance(value, (int, float))
                or not (math.isfinite(value) and value >= 0)
            ):
                raise ValueError(f"NominalBounds.{name} must be a non-negative finite number, got {value!r}")


def nominal_bounds(
    model: NominalModel,
    q1_range: tuple[float, float] = (-math.pi, math.pi),
    q2_range: tuple[float, float] = (-math.pi, math.pi),
    points: int = 121,
) -> NominalBounds:
    """Bounds of ``||J0||`` and ``||B0^-1||`` over the joint-angle rectangle, from the nominal model.

    The default workspace is every configuration; pass a smaller rectangle for the joint range
    a task actually visits (the bounds, and so the conditions, get less conservative).
    """
    if not isinstance(model, NominalModel):
        raise TypeError(f"model must be a NominalModel, got {type(model).__name__}")
    if isinstance(points, bool) or not isinstance(points, int) or points < 2:
        raise ValueError(f"points must be an integer >= 2, got {points!r}")
    for name, rng in (("q1_range", q1_range), ("q2_range", q2_range)):
        if len(rng) != 2 or not all(math.isfinite(v) for v in rng) or rng[0] > rng[1]:
            raise ValueError(f"{name} must be (low, high) in rad with low <= high, got {rng!r}")
    q1, q2 = np.meshgrid(np.linspace(*q1_range, points), np.linspace(*q2_range, points), indexing="ij")
    g = np.zeros(q1.shape + (5,))
    g[..., 3], g[..., 4] = q1, q2
    b0, j0, _ = model.generalized(g, np.zeros_like(g))
    delta_j0 = float(np.linalg.svd(j0, compute_uv=False)[..., 0].max())
    delta_b0_inv = float((1.0 / np.linalg.eigvalsh(b0)[..., 0]).max())  # B0 is symmetric positive definite
    low1, high1 = q1_range
    low2, high2 = q2_range
    return NominalBounds(delta_j0, delta_b0_inv, (float(low1), float(high1)), (float(low2), float(high2)), points)


@dataclass(frozen=True)
class Condition:
    """One inequality of Theorem 1: ``lhs`` must exceed (or for (16), not exceed) ``rhs``."""

    name: str
    holds: bool
    lhs: float
    rhs: float
    statement: str

    def __str__(self) -> str:
        return f"[{'ok' if self.holds else 'FAILS'}] {self.name}: {self.statement}"


@dataclass(frozen=True)
class Theorem1Report:
    """Which of Theorem 1's conditions hold, with the constants of its proof.

    ``eta`` is ``(eta_1, ..., eta_6)`` of (21)-(22): ``eta_1..eta_3`` are the margins of (14),
    ``eta_4, eta_5`` those of (16), ``eta_6 = rho1``; ``eta_m`` their minimum (the decay rate of
    (22)). ``delta_integral`` is Lemma 1's ``int_0^inf delta dt`` (s; ``inf`` when ``delta``
    does not decay). ``kappa_p``, ``kappa_d`` are the constants of the L2 bounds (17)-(18),
    meaningful only when every condition holds.
    """

    conditions: tuple[Condition, ...]
    eta: tuple[float, float, float, float, float, float]
    delta_integral: float
    kappa_p: float
    kappa_d: float

    @property
    def eta_m(self) -> float:
        return min(self.eta)

    @property
    def holds(self) -> bool:
        return all(c.holds for c in self.conditions)

    @property
    def failures(self) -> tuple[Condition, ...]:
        return tuple(c for c in self.conditions if not c.holds)

    def l2_bounds(self, v0: float, delta_p2: float, delta_p3: float, delta_j0: float, k1: float) -> tuple[float, float]:
        """Right-hand sides of (17) and (18): bounds on ``||x - x_d||_L2`` (m s^1/2) and
        ``||dx - dx_d||_L2`` given ``V(0)`` and the bounds ``Delta_P2``, ``Delta_P3`` of the proof."""
        if not self.holds:
            raise ValueError(
                "the L2 bounds need every condition of Theorem 1; failing: " + "; ".join(c.name for c in self.failures)
            )
        rho = self.delta_integral
        residual = rho * delta_p2**2 + rho * delta_p3**2
        pos = math.sqrt(self.kappa_p * v0 + residual / 2.0)
        vel = math.sqrt(self.kappa_d * v0 + (4 * delta_j0**2 + 2 * k1**2 + 2) * residual)
        return pos, vel

    def __str__(self) -> str:
        head = "Theorem 1 holds" if self.holds else f"Theorem 1 does NOT hold ({len(self.failures)} condition(s) fail)"
        etas = ", ".join(f"eta_{i + 1} = {e:.4g}" for i, e in enumerate(self.eta))
        return "\n".join([head, *(str(c) for c in self.conditions), etas + f"; eta_m = {self.eta_m:.4g}"])


def _per_network(name: str, value: float | Sequence[float]) -> tuple[float, float, float]:
    values = (value,) * 3 if isinstance(value, (int, float)) else tuple(value)  # a bool: refused below
    if len(values) != 3 or not all(
        isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) and v >= 0 for v in values
    ):
        raise ValueError(f"{name} must be a non-negative number or three of them (networks 1, 2, 3), got {value!r}")
    return tuple(float(v) for v in values)  # type: ignore[return-value]


def _lemma1(options: DSCOptions) -> tuple[bool, float, str]:
    """Whether ``delta(t)`` satisfies Lemma 1 (positive, -> 0, finite integral), its integral (s), a note."""
    if options.schedule == "constant":
        return False, math.inf, "delta(t) = 1 does not decay (conventional DSC: only uniform ultimate boundedness)"
    if options.eps_floor > 0:
        return (
            False,
            math.inf,
            (
                f"eps_floor = {options.eps_floor:g} s stops eps(t) from decaying to zero "
                "(Remark 4's compromise: the filter gains stop shrinking)"
            ),
        )
    if options.schedule == "exp":
        return True, 1.0 / options.decay, f"delta(t) = exp(-{options.decay:g} t), integral {1.0 / options.decay:.4g} s"
    if options.decay > 1.0:
        return (
            True,
            1.0 / (options.decay - 1.0),
            (f"delta(t) = (1 + t)^-{options.decay:g}, integral {1.0 / (options.decay - 1.0):.4g} s"),
        )
    return (
        False,
        math.inf,
        f"delta(t) = (1 + t)^-{options.decay:g} has an infinite integral (Remark 1 needs an exponent > 1)",
    )


def check_theorem1(
    gains: DSCGains,
    bounds: NominalBounds,
    delta_w: float | Sequence[float] = 0.0,
    delta_eps: float | Sequence[float] = 0.0,
    options: DSCOptions | None = None,
) -> Theorem1Report:
    """Check (14), (16) and Lemma 1 for ``gains`` and ``options`` (the filter schedule).

    ``bounds`` gives ``Delta_J0`` and ``Delta_B0^-1`` (see :func:`nominal_bounds`);
    ``delta_w`` and ``delta_eps`` are ``Delta_W_i`` and ``Delta_eps_i``, one number for all
    three networks or one per network. Both filters use the same ``delta(t)``, so
    ``delta_2(0) = delta_3(0) = options.delta(0)``.
    """
    if not isinstance(gains, DSCGains):
        raise TypeError(f"gains must be DSCGains, got {type(gains).__name__}")
    if not isinstance(bounds, NominalBounds):
        raise TypeError(f"bounds must be NominalBounds (see nominal_bounds), got {type(bounds).__name__}")
    options = DSCOptions() if options is None else options
    dw, de = _per_network("delta_w", delta_w), _per_network("delta_eps", delta_eps)
    k = gains
    dj, db = bounds.delta_j0, bounds.delta_b0_inv
    d0 = float(options.delta(0.0))

    need = (  # right-hand sides of (14)
        dj / 2 + k.alpha1 * dw[0] ** 2 / 4 + k.nu1 * de[0] ** 2 / 4,
        db / 2 + k.alpha2 * dw[1] ** 2 / 4 + k.nu2 * de[1] ** 2 / 4,
        k.alpha3 * dw[2] ** 2 / 4 + k.nu3 * de[2] ** 2 / 4,
    )
    eta = (
        k.k1 - need[0],
        k.k2 - need[1],
        k.k3 - need[2],
        1.0 / k.rho2 - d0 / 2 - dj / 2,
        1.0 / k.rho3 - d0 / 2 - db / 2,
        k.rho1,
    )
    lemma_ok, integral, lemma_note = _lemma1(options)
    rho2_max, rho3_max = 2.0 / (d0 + dj), 2.0 / (d0 + db)
    conditions = (
        Condition(
            "(14) k1",
            eta[0] > 0,
            k.k1,
            need[0],
            f"k1 = {k.k1:g} > Delta_J0/2 + alpha1 Delta_W1^2/4 + nu1 Delta_eps1^2/4 = {need[0]:.4g}",
        ),
        Condition(
            "(14) k2",
            eta[1] > 0,
            k.k2,
            need[1],
            f"k2 = {k.k2:g} > Delta_B0^-1/2 + alpha2 Delta_W2^2/4 + nu2 Delta_eps2^2/4 = {need[1]:.4g}",
        ),
        Condition(
            "(14) k3",
            eta[2] > 0,
            k.k3,
            need[2],
            f"k3 = {k.k3:g} > alpha3 Delta_W3^2/4 + nu3 Delta_eps3^2/4 = {need[2]:.4g}",
        ),
        Condition(
            "(16) rho2",
            k.rho2 <= rho2_max,
            k.rho2,
            rho2_max,
            f"rho2 = {k.rho2:g} <= 2 / (delta_2(0) + Delta_J0) = {rho2_max:.4g}",
        ),
        Condition(
            "(16) rho3",
            k.rho3 <= rho3_max,
            k.rho3,
            rho3_max,
            f"rho3 = {k.rho3:g} <= 2 / (delta_3(0) + Delta_B0^-1) = {rho3_max:.4g}",
        ),
        Condition("Lemma 1 delta(t)", lemma_ok, integral, math.inf, lemma_note),
    )
    positive = all(e > 0 for e in eta[:5])
    kappa_p = 1.0 / eta[0] if positive else math.nan
    kappa_d = (4 * k.k1**2 / eta[0] + 4 * dj**2 / eta[1] + 4 * dj**2 / eta[3] + 4 / k.rho1) if positive else math.nan
    return Theorem1Report(conditions, eta, integral, kappa_p, kappa_d)
