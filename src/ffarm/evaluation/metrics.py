"""Episode metrics and their aggregates: pure functions of sampled signals, no simulation.

## Sampling and integration

An episode of ``N`` control periods of length ``dt`` gives ``N + 1`` samples of the state, at
``t_k = k dt`` for ``k = 0 .. N`` (``k = 0`` is the reset, ``k = N`` the last step), and ``N``
voltages: ``u_k`` is held over ``[t_k, t_{k+1})``. Every integral of a sampled signal (the
errors) is the *trapezoid rule* of :func:`integral` over the samples in its window,

    int_0^T f dt  ~=  dt * (f(t_0) / 2 + f(t_1) + ... + f(t_{N-1}) + f(t_N) / 2),

exact for piecewise linear signals, with an error of ``T dt^2 max|f''| / 12`` otherwise. The
applied voltage is not a sample of a continuous signal but piecewise constant (zero-order
hold), so its integral ``energy`` is exact: ``dt * sum_k ||u_k||^2``. A window ``[t0, tf]``
(:func:`window`) takes the samples with ``t0 <= t_k <= tf``; the "last 5 s" window is
``[max(0, T - 5), T]`` (the whole episode if it is shorter).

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
| max_voltage | V | largest ``|u|`` over the motors and the horizon |
| energy | V^2 s | ``int ||u||^2 dt`` (every motor: 2 planar, n spatial) |
| saturation_fraction | - | fraction of control periods in which at least one motor is at its voltage limit |
| failed | - | the episode terminated early (diverged, ran away, lost the target, non-finite action) |
| failure_time | s | ``t_N`` of a failed episode; ``None`` for a survivor |
| return | - | undiscounted sum of the environment's rewards |

## Failed episodes: the worst score a survivor could have

A failed (terminated) episode is scored as if it had spent the scenario's whole horizon
``T = H dt`` at the *bounds* of :class:`EpisodeSignals`: the position error at the termination
bound ``error_bound`` (the environment's ``max_tracking_error``, 3 m by default) and both
motors at ``voltage_bound`` (full voltage, saturated). Every sample of a survivor's error is
at most ``error_bound`` (a larger one ends the episode), so these are the worst values a
survivor can reach: ``p_pos = error_bound T``, ``rms_error = final_error = error_bound``,
``energy = m voltage_bound^2 T`` (``m`` motors), ``max_voltage = voltage_bound``, ``saturation_fraction = 1``,
``settling_time = None``, and **a failure never scores better than a survivor**, whenever it
fails. The velocity error has no bound; a failure's velocity metrics take the largest
velocity error the episode reached, over the whole horizon. When it failed is kept as
``failure_time`` (later is better; the ranking breaks ties with it) and ``return`` is the sum
of the rewards actually paid (the environment's own termination charge grades failures by
time, for learning). Without known bounds or horizon (``None``) the metrics cover the part
that was run.

## Aggregates

:func:`aggregate` gives, per metric, the mean, the half width of its 95% confidence interval
(Student's t with ``n - 1`` degrees of freedom; ``None`` for a single value) and, for the error
metrics (:data:`ERROR_METRICS`), the CVaR of the worst 10%: the mean of the ``ceil(0.1 n)``
largest values. Missing values (``settling_time`` of an episode that never settled) are left
out; ``n`` counts the values used.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

METRIC_KEYS = (
    "rms_error",
    "l2_error",
    "l2_velocity_error",
    "p_pos",
    "p_velo",
    "p_pos_last5",
    "p_velo_last5",
    "final_error",
    "settling_time",
    "max_voltage",
    "energy",
    "saturation_fraction",
    "failed",
    "failure_time",
    "return",
)
# Metrics where larger is worse and the worst 10% (CVaR) is reported.
ERROR_METRICS = (
    "rms_error",
    "l2_error",
    "l2_velocity_error",
    "p_pos",
    "p_velo",
    "p_pos_last5",
    "p_velo_last5",
    "final_error",
)
SETTLING_TOLERANCE = 0.01  # m
LAST_WINDOW = 5.0  # s
CVAR_FRACTION = 0.1
CONFIDENCE = 0.95
TIME_TOLERANCE = 1e-9  # s: a sample at t_k = k dt is inside a window edge up to rounding


@dataclass(frozen=True)
class EpisodeSignals:
    """The sampled signals of one episode (see the module docstring for the sampling).

    ``position_error`` and ``velocity_error``: ``||x - x_d||`` (m) and ``||dx - dx_d||`` (m/s)
    of the true state at ``t_k = k dt``, ``k = 0 .. N``, shape ``(N + 1,)``. ``voltage``:
    applied voltages (V), ``u_k`` held over ``[t_k, t_{k+1})``, shape ``(N, m)`` for ``m`` motors (2 on
    the planar robot, ``n`` joints on the spatial one). ``saturated``:
    per motor, whether ``u_k`` is at its limit, ``(N, m)``. ``rewards``: ``(N,)``. ``dt``:
    control period (s). ``failed``: the episode terminated early; ``termination_reason``: why
    (``None`` when it was not terminated). ``horizon_steps``: the configured episode length in
    control periods (``duration / dt``; at least ``N``), ``None`` if unknown. ``error_bound``
    (m, the environment's ``max_tracking_error``) and ``voltage_bound`` (V, its
    ``max_voltage``): the values a failed episode is scored at (module docstring).
    """

    dt: float
    position_error: np.ndarray
    velocity_error: np.ndarray
    voltage: np.ndarray
    saturated: np.ndarray
    rewards: np.ndarray
    failed: bool = False
    termination_reason: str | None = None
    horizon_steps: int | None = None
    error_bound: float | None = None
    voltage_bound: float | None = None

    def __post_init__(self) -> None:
        n = len(self.voltage)
        if not (self.dt > 0 and math.isfinite(self.dt)):
            raise ValueError(f"dt must be a positive number, got {self.dt!r}")
        expected = {
            "position_error": (n + 1,),
            "velocity_error": (n + 1,),
            "voltage": (n, self.motors),
            "saturated": (n, self.motors),
            "rewards": (n,),
        }
        for name, shape in expected.items():
            got = np.shape(getattr(self, name))
            if got != shape:
                raise ValueError(f"{name} must have shape {shape} for {n} control periods, got {got}")
        if self.horizon_steps is not None and not (
            isinstance(self.horizon_steps, (int, np.integer)) and self.horizon_steps >= n
        ):
            raise ValueError(
                f"horizon_steps must be None or an integer of at least the {n} periods run, got {self.horizon_steps!r}"
            )
        for name in ("error_bound", "voltage_bound"):
            value = getattr(self, name)
            if value is not None and not (value > 0 and math.isfinite(value)):
                raise ValueError(f"{name} must be None or a positive number, got {value!r}")

    @property
    def steps(self) -> int:
        return len(self.voltage)

    @property
    def motors(self) -> int:
        """The number of motors ``m``: the columns of ``voltage`` (2 if it has none: its shape check then fails)."""
        return int(np.shape(self.voltage)[1]) if np.ndim(self.voltage) == 2 else 2

    @property
    def duration(self) -> float:
        """The horizon actually run, ``T = N dt`` (s)."""
        return self.steps * self.dt

    @property
    def penalized(self) -> bool:
        """Whether this episode is scored at the bounds: it failed, and its horizon and bounds are known."""
        return (
            self.failed
            and self.horizon_steps is not None
            and self.error_bound is not None
            and self.voltage_bound is not None
        )

    def scored(self) -> EpisodeSignals:
        """The signals the metrics are computed from: these, or for a failed episode the whole
        horizon at the bounds (module docstring)."""
        if not self.penalized:
            return self
        h = self.horizon_steps
        assert h is not None  # penalized
        return dataclasses.replace(
            self,
            position_error=np.full(h + 1, self.error_bound),
            velocity_error=np.full(h + 1, float(np.max(self.velocity_error))),
            voltage=np.full((h, self.motors), self.voltage_bound),
            saturated=np.ones((h, self.motors), dtype=bool),
            rewards=np.zeros(h),
        )


def integral(samples: np.ndarray, dt: float) -> float:
    """The trapezoid rule over samples equally spaced by ``dt`` (s), ``t_0 .. t_N``; 0.0 for fewer than 2 samples."""
    samples = np.asarray(samples, dtype=float)
    return float(np.trapezoid(samples, dx=dt)) if samples.size >= 2 else 0.0  # scipy's trapezoid, the same sums


def window(samples: np.ndarray, dt: float, t0: float, tf: float) -> np.ndarray:
    """The samples at ``t_k = k dt`` with ``t0 <= t_k <= tf`` (up to :data:`TIME_TOLERANCE`)."""
    samples = np.asarray(samples)
    t = np.arange(len(samples)) * dt
    return samples[(t >= t0 - TIME_TOLERANCE) & (t <= tf + TIME_TOLERANCE)]


def p_pos(signals: EpisodeSignals, t0: float = 0.0, tf: float = math.inf) -> float:
    """Position index ``int_{t0}^{tf} ||x - x_d|| dt`` (m s), Figure 9."""
    return integral(window(signals.position_error, signals.dt, t0, tf), signals.dt)


def p_velo(signals: EpisodeSignals, t0: float = 0.0, tf: float = math.inf) -> float:
    """Velocity index ``int_{t0}^{tf} ||dx - dx_d|| dt`` (m), Figure 10."""
    return integral(window(signals.velocity_error, signals.dt, t0, tf), signals.dt)


def settling_time(error: np.ndarray, dt: float, tolerance: float = SETTLING_TOLERANCE) -> float | None:
    """First ``t_k = k dt`` from which ``error`` stays below ``tolerance`` to the last sample; ``None`` if it never does."""
    below = np.asarray(error) < tolerance
    if below.size == 0 or not below[-1]:
        return None
    outside = np.flatnonzero(~below)
    return float((outside[-1] + 1 if outside.size else 0) * dt)


def episode_metrics(signals: EpisodeSignals, last_window: float = LAST_WINDOW) -> dict[str, Any]:
    """The metrics of :data:`METRIC_KEYS` for one episode (floats, ``None`` or bool); a failed
    episode is scored at the bounds (:meth:`EpisodeSignals.scored`)."""
    run, signals = signals, signals.scored()
    dt, n, T = signals.dt, signals.steps, signals.duration
    e = np.asarray(signals.position_error, dtype=float)
    de = np.asarray(signals.velocity_error, dtype=float)
    u = np.asarray(signals.voltage, dtype=float)
    last = max(0.0, T - last_window)
    square_error = integral(e**2, dt)
    return {
        "rms_error": math.sqrt(square_error / T) if n else float(e[0]),
        "l2_error": math.sqrt(square_error),
        "l2_velocity_error": math.sqrt(integral(de**2, dt)),
        "p_pos": p_pos(signals),
        "p_velo": p_velo(signals),
        "p_pos_last5": p_pos(signals, last, T),
        "p_velo_last5": p_velo(signals, last, T),
        "final_error": float(e[-1]),
        "settling_time": None if signals.failed else settling_time(e, dt),
        "max_voltage": float(np.max(np.abs(u))) if n else 0.0,
        "energy": float(dt * np.sum(np.sum(u**2, axis=1))),  # exact for the held voltage (module docstring)
        "saturation_fraction": float(np.mean(np.any(signals.saturated, axis=1))) if n else 0.0,
        "failed": bool(signals.failed),
        "failure_time": run.duration if run.failed else None,
        "return": float(np.sum(run.rewards)),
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
    from scipy import stats  # here, not at the top: the workers that run episodes never need it (60 MB each)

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
