"""Episode metrics and their aggregates: pure functions of sampled signals, no simulation.

## Sampling and integration

An episode of ``N`` control periods of length ``dt`` gives ``N + 1`` samples of the state, at
``t_k = k dt`` for ``k = 0 .. N`` (``k = 0`` is the reset, ``k = N`` the last step), and ``N``
voltages: ``u_k`` is held over ``[t_k, t_{k+1})``. Every integral over the horizon
``[0, T]``, ``T = N dt``, is the *left rectangle rule*: the value at the start of each control
period times ``dt``,

    int_0^T f dt  ~=  dt * sum_{k=0}^{N-1} f(t_k),

so a constant error ``e`` gives ``p_pos = e T`` exactly, and the voltage integral is exact for
the held (zero-order-hold) voltage. The last sample, ``t_N = T``, enters only ``final_error``
and ``settling_time``. The "last 5 s" window is the last ``round(5 / dt)`` periods (the whole
episode if it is shorter).

## Per-episode metrics (:data:`METRIC_KEYS`)

| Key | Unit | Definition |
|-----|------|------------|
| rms_error | m | ``sqrt(1/T int ||x - x_d||^2 dt)`` |
| l2_error | m s^0.5 | ``||x - x_d||_L2 = sqrt(int ||x - x_d||^2 dt)``, the left side of (17) |
| l2_velocity_error | m s^-0.5 | ``||dx - dx_d||_L2``, the left side of (18) |
| p_pos | m s | ``int_0^T ||x - x_d|| dt`` (Figure 9's index over the whole horizon) |
| p_velo | m | ``int_0^T ||dx - dx_d|| dt`` (Figure 10's index) |
| p_pos_last5 | m s | ``p_pos`` over the last 5 s |
| p_velo_last5 | m | ``p_velo`` over the last 5 s |
| final_error | m | ``||x - x_d||`` at ``t = T`` |
| settling_time | s | first ``t_k`` from which the error stays below 1 cm up to ``T``; ``None`` if the error is not below 1 cm at ``T`` or the episode failed |
| max_voltage | V | largest ``|u|`` over both motors and the horizon |
| energy | V^2 s | ``int ||u||^2 dt`` (both motors) |
| saturation_fraction | - | fraction of control periods in which at least one motor is at its voltage limit |
| failed | - | the episode terminated early (diverged, ran away or lost the target) |
| return | - | undiscounted sum of the environment's rewards |

A failed episode keeps the metrics of the part that was run (``T`` is then the time of
termination, shorter than the scenario's horizon) and is flagged ``failed``; rankings put
failures first (see :func:`ffarm.evaluation.scoring.rank`), so a shorter horizon never pays.

## Aggregates

:func:`aggregate` gives, per metric, the mean, the half width of its 95% confidence interval
(Student's t with ``n - 1`` degrees of freedom; ``None`` for a single value) and, for the error
metrics (:data:`ERROR_METRICS`), the CVaR of the worst 10%: the mean of the ``ceil(0.1 n)``
largest values. Missing values (``settling_time`` of an episode that never settled) are left
out; ``n`` counts the values used.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy import stats

METRIC_KEYS = (
    "rms_error", "l2_error", "l2_velocity_error", "p_pos", "p_velo", "p_pos_last5", "p_velo_last5",
    "final_error", "settling_time", "max_voltage", "energy", "saturation_fraction", "failed", "return",
)  # fmt: skip
# Metrics where larger is worse and the worst 10% (CVaR) is reported.
ERROR_METRICS = ("rms_error", "l2_error", "l2_velocity_error", "p_pos", "p_velo", "p_pos_last5", "p_velo_last5", "final_error")
SETTLING_TOLERANCE = 0.01  # m
LAST_WINDOW = 5.0  # s
CVAR_FRACTION = 0.1
CONFIDENCE = 0.95


@dataclass(frozen=True)
class EpisodeSignals:
    """The sampled signals of one episode (see the module docstring for the sampling).

    ``position_error`` and ``velocity_error``: ``||x - x_d||`` (m) and ``||dx - dx_d||`` (m/s)
    at ``t_k = k dt``, ``k = 0 .. N``, shape ``(N + 1,)``. ``voltage``: applied voltages (V),
    ``u_k`` held over ``[t_k, t_{k+1})``, shape ``(N, 2)``. ``saturated``: per motor, whether
    ``u_k`` is at its limit, ``(N, 2)``. ``rewards``: ``(N,)``. ``dt``: control period (s).
    ``failed``: the episode terminated early.
    """

    dt: float
    position_error: np.ndarray
    velocity_error: np.ndarray
    voltage: np.ndarray
    saturated: np.ndarray
    rewards: np.ndarray
    failed: bool = False

    def __post_init__(self) -> None:
        n = len(self.voltage)
        if not (self.dt > 0 and math.isfinite(self.dt)):
            raise ValueError(f"dt must be a positive number, got {self.dt!r}")
        expected = {"position_error": (n + 1,), "velocity_error": (n + 1,), "voltage": (n, 2),
                    "saturated": (n, 2), "rewards": (n,)}  # fmt: skip
        for name, shape in expected.items():
            got = np.shape(getattr(self, name))
            if got != shape:
                raise ValueError(f"{name} must have shape {shape} for {n} control periods, got {got}")

    @property
    def steps(self) -> int:
        return len(self.voltage)

    @property
    def duration(self) -> float:
        """The horizon actually run, ``T = N dt`` (s)."""
        return self.steps * self.dt


def integral(samples: np.ndarray, dt: float) -> float:
    """Left rectangle rule: ``dt * sum(samples)``, each sample standing for one period."""
    return float(dt * np.sum(samples))


def settling_time(error: np.ndarray, dt: float, tolerance: float = SETTLING_TOLERANCE) -> float | None:
    """First ``t_k = k dt`` from which ``error`` stays below ``tolerance`` to the last sample; ``None`` if it never does."""
    below = np.asarray(error) < tolerance
    if below.size == 0 or not below[-1]:
        return None
    outside = np.flatnonzero(~below)
    return float((outside[-1] + 1 if outside.size else 0) * dt)


def episode_metrics(signals: EpisodeSignals, last_window: float = LAST_WINDOW) -> dict[str, Any]:
    """The metrics of :data:`METRIC_KEYS` for one episode (floats, ``None`` or bool)."""
    dt, n = signals.dt, signals.steps
    e = np.asarray(signals.position_error, dtype=float)
    de = np.asarray(signals.velocity_error, dtype=float)
    u = np.asarray(signals.voltage, dtype=float)
    held_e, held_de = e[:n], de[:n]  # the value at the start of each period
    last = slice(max(0, n - int(round(last_window / dt))), n)
    l2 = math.sqrt(integral(held_e**2, dt))
    return {
        "rms_error": float(math.sqrt(np.mean(held_e**2))) if n else float(e[0]),
        "l2_error": l2,
        "l2_velocity_error": math.sqrt(integral(held_de**2, dt)),
        "p_pos": integral(held_e, dt),
        "p_velo": integral(held_de, dt),
        "p_pos_last5": integral(held_e[last], dt),
        "p_velo_last5": integral(held_de[last], dt),
        "final_error": float(e[-1]),
        "settling_time": None if signals.failed else settling_time(e, dt),
        "max_voltage": float(np.max(np.abs(u))) if n else 0.0,
        "energy": integral(np.sum(u**2, axis=1), dt),
        "saturation_fraction": float(np.mean(np.any(signals.saturated, axis=1))) if n else 0.0,
        "failed": bool(signals.failed),
        "return": float(np.sum(signals.rewards)),
    }


# ----------------------------------------------------------------------------------------------
def confidence_half_width(values: Sequence[float], confidence: float = CONFIDENCE) -> float | None:
    """Half width of the Student-t confidence interval of the mean; ``None`` for fewer than 2 values."""
    x = np.asarray(values, dtype=float)
    if x.size < 2:
        return None
    spread = float(np.std(x, ddof=1))
    if spread == 0.0:
        return 0.0
    return float(stats.t.ppf(0.5 + confidence / 2, x.size - 1) * spread / math.sqrt(x.size))


def cvar(values: Sequence[float], fraction: float = CVAR_FRACTION) -> float | None:
    """Mean of the worst (largest) ``ceil(fraction n)`` values; ``None`` for no values."""
    x = np.sort(np.asarray(values, dtype=float))
    if x.size == 0:
        return None
    k = max(1, math.ceil(fraction * x.size - 1e-9))
    return float(np.mean(x[-k:]))


def summarize(values: Iterable[float | bool | None], with_cvar: bool = False) -> dict[str, Any]:
    """``{"mean", "ci95", "n"}`` (plus ``"cvar10"``) of the values that are not ``None`` or NaN."""
    x = [float(v) for v in values if v is not None and not (isinstance(v, float) and math.isnan(v))]
    out: dict[str, Any] = {"mean": float(np.mean(x)) if x else None, "ci95": confidence_half_width(x), "n": len(x)}
    if with_cvar:
        out["cvar10"] = cvar(x)
    return out


def aggregate(episodes: Sequence[Mapping[str, Any]]) -> dict[str, dict[str, Any]]:
    """Per metric of :data:`METRIC_KEYS`, :func:`summarize` over episodes' metric dicts."""
    return {key: summarize((ep.get(key) for ep in episodes), with_cvar=key in ERROR_METRICS) for key in METRIC_KEYS}
