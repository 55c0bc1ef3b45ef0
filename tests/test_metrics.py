"""Metrics on synthetic signals with known integrals, and their aggregates."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import stats

from ffarm.evaluation import metrics
from ffarm.evaluation.metrics import EpisodeSignals, episode_metrics

DT = 0.01


def signals(position_error, velocity_error=None, voltage=None, saturated=None, rewards=None, failed=False, dt=DT):
    """Signals of ``len(position_error) - 1`` periods; unspecified ones are zero."""
    e = np.asarray(position_error, dtype=float)
    n = len(e) - 1
    return EpisodeSignals(
        dt=dt,
        position_error=e,
        velocity_error=np.zeros(n + 1) if velocity_error is None else np.asarray(velocity_error, dtype=float),
        voltage=np.zeros((n, 2)) if voltage is None else np.asarray(voltage, dtype=float),
        saturated=np.zeros((n, 2), dtype=bool) if saturated is None else np.asarray(saturated),
        rewards=np.zeros(n) if rewards is None else np.asarray(rewards, dtype=float),
        failed=failed,
    )


def test_keys_are_the_documented_ones():
    m = episode_metrics(signals(np.ones(11)))
    assert tuple(m) == metrics.METRIC_KEYS
    assert set(metrics.ERROR_METRICS) <= set(metrics.METRIC_KEYS)


def test_constant_error_integrates_exactly():
    e, de, T = 0.2, 0.05, 10.0
    n = int(round(T / DT))
    m = episode_metrics(signals(np.full(n + 1, e), np.full(n + 1, de)))
    assert m["p_pos"] == pytest.approx(e * T, rel=1e-12)
    assert m["p_velo"] == pytest.approx(de * T, rel=1e-12)
    assert m["l2_error"] == pytest.approx(e * math.sqrt(T), rel=1e-12)  # (int e^2 dt)^(1/2)
    assert m["l2_velocity_error"] == pytest.approx(de * math.sqrt(T), rel=1e-12)
    assert m["rms_error"] == pytest.approx(e, rel=1e-12)
    assert m["p_pos_last5"] == pytest.approx(e * 5.0, rel=1e-12)
    assert m["p_velo_last5"] == pytest.approx(de * 5.0, rel=1e-12)
    assert m["final_error"] == e
    assert m["settling_time"] is None  # 0.2 m never under 1 cm
    assert m["failed"] is False


def test_trapezoid_rule_is_exact_on_a_ramp_and_has_the_known_error_on_a_parabola():
    n = 1000
    t = np.arange(n + 1) * DT
    T = n * DT
    m = episode_metrics(signals(t))  # e(t) = t: piecewise linear, integrated exactly
    assert m["p_pos"] == pytest.approx(T**2 / 2, rel=1e-12)
    assert m["p_pos_last5"] == pytest.approx((T**2 - (T - 5.0) ** 2) / 2, rel=1e-12)  # samples 5.00 .. 10.00
    assert m["final_error"] == pytest.approx(T)
    # e(t) = t^2: the trapezoid rule overestimates int_0^T t^2 dt = T^3 / 3 by exactly T dt^2 / 6.
    assert metrics.integral(t**2, DT) == pytest.approx(T**3 / 3 + T * DT**2 / 6, rel=1e-12)
    assert m["l2_error"] == pytest.approx(math.sqrt(T**3 / 3 + T * DT**2 / 6), rel=1e-12)


def test_integral_and_window_edges():
    assert metrics.integral(np.array([3.0]), DT) == 0.0 and metrics.integral(np.array([]), DT) == 0.0
    assert metrics.integral(np.array([1.0, 3.0]), 0.5) == 1.0
    t = np.arange(1001) * DT
    s = signals(t, velocity_error=2 * t)
    # Edges on samples (up to rounding: 0.29 / 0.01 is not an integer in floating point) are included.
    assert len(metrics.window(t, DT, 0.29, 0.31)) == 3
    assert metrics.p_pos(s, 2.0, 4.0) == pytest.approx((16.0 - 4.0) / 2, rel=1e-12)
    assert metrics.p_velo(s, 2.0, 4.0) == pytest.approx(16.0 - 4.0, rel=1e-12)
    assert metrics.p_pos(s) == episode_metrics(s)["p_pos"]
    assert metrics.p_pos(s, 20.0, 30.0) == 0.0  # no sample in the window


def test_last_window_of_a_short_episode_is_the_whole_episode():
    m = episode_metrics(signals(np.full(201, 0.3)))  # 2 s
    assert m["p_pos_last5"] == pytest.approx(m["p_pos"]) == pytest.approx(0.6)


def test_settling_time():
    e = np.full(1001, 0.5)
    e[200:] = 0.001  # under 1 cm from t = 2 s on
    assert episode_metrics(signals(e))["settling_time"] == pytest.approx(2.0)
    e[500] = 0.02  # a later excursion restarts the clock
    assert episode_metrics(signals(e))["settling_time"] == pytest.approx(5.01)
    e[-1] = 0.011  # not settled at the end
    assert episode_metrics(signals(e))["settling_time"] is None
    assert episode_metrics(signals(np.full(11, 0.001)))["settling_time"] == 0.0
    assert episode_metrics(signals(np.full(11, 0.001), failed=True))["settling_time"] is None
    assert metrics.settling_time(np.array([0.5, 0.009999, 0.01]), DT) is None  # "under" is strict


def test_voltage_metrics():
    n = 400
    voltage = np.tile([3.0, -4.0], (n, 1))
    voltage[10] = [-7.5, 0.0]
    saturated = np.zeros((n, 2), dtype=bool)
    saturated[:100, 0] = True
    saturated[50:200, 1] = True  # overlaps: periods 0..199 have a saturated motor
    m = episode_metrics(signals(np.ones(n + 1), voltage=voltage, saturated=saturated))
    assert m["max_voltage"] == 7.5
    assert m["energy"] == pytest.approx(DT * (25.0 * (n - 1) + 56.25))  # int ||u||^2 dt, both motors
    assert m["saturation_fraction"] == pytest.approx(0.5)


def test_return_and_failed():
    m = episode_metrics(signals(np.ones(4), rewards=[-1.0, -0.5, -0.25], failed=True))
    assert m["return"] == pytest.approx(-1.75)
    assert m["failed"] is True


def test_shapes_are_checked():
    with pytest.raises(ValueError, match="velocity_error"):
        EpisodeSignals(DT, np.ones(11), np.ones(10), np.zeros((10, 2)), np.zeros((10, 2)), np.zeros(10))
    with pytest.raises(ValueError, match=r"voltage must have shape \(10, 2\)"):
        EpisodeSignals(DT, np.ones(11), np.ones(11), np.zeros(10), np.zeros((10, 2)), np.zeros(10))
    with pytest.raises(ValueError, match=r"saturated must have shape \(10, 3\)"):  # m motors: voltage's columns
        EpisodeSignals(DT, np.ones(11), np.ones(11), np.zeros((10, 3)), np.zeros((10, 2)), np.zeros(10))
    with pytest.raises(ValueError, match="dt"):
        EpisodeSignals(0.0, np.ones(11), np.ones(11), np.zeros((10, 2)), np.zeros((10, 2)), np.zeros(10))
    with pytest.raises(ValueError, match="horizon_steps"):  # an episode cannot run longer than its horizon
        EpisodeSignals(
            DT, np.ones(11), np.ones(11), np.zeros((10, 2)), np.zeros((10, 2)), np.zeros(10), horizon_steps=9
        )


# ----------------------------------------------------------------------------------------------
def test_confidence_interval():
    assert metrics.confidence_half_width([2.5] * 7) == 0.0  # identical values: zero width
    assert metrics.confidence_half_width([2.5]) is None  # one value: undefined
    assert metrics.confidence_half_width([1.0, 2.0, 3.0]) == pytest.approx(stats.t.ppf(0.975, 2) / math.sqrt(3))
    x = np.random.default_rng(0).normal(size=50)
    low, high = stats.t.interval(0.95, 49, loc=x.mean(), scale=stats.sem(x))
    assert metrics.confidence_half_width(x) == pytest.approx((high - low) / 2)


def test_cvar_is_the_mean_of_the_worst_tenth():
    assert metrics.cvar(np.arange(1.0, 11.0)) == 10.0
    assert metrics.cvar(np.arange(1.0, 21.0)) == 19.5
    assert metrics.cvar(np.arange(1.0, 31.0)) == 29.0  # 3 worst, not 4 (0.1 * 30 in floating point)
    assert metrics.cvar([4.0, 1.0, 3.0]) == 4.0  # at least one value
    assert metrics.cvar([]) is None


def test_aggregate():
    episodes = [
        {"p_pos": 1.0, "settling_time": None, "failed": True},
        {"p_pos": 3.0, "settling_time": 2.0, "failed": False},
    ]
    agg = metrics.aggregate(episodes)
    assert set(agg) == set(metrics.METRIC_KEYS)
    assert agg["p_pos"]["mean"] == 2.0 and agg["p_pos"]["n"] == 2 and agg["p_pos"]["cvar10"] == 3.0
    assert agg["settling_time"] == {"mean": 2.0, "ci95": None, "n": 1}  # never-settled episodes left out
    assert agg["failed"]["mean"] == 0.5  # the failure rate
    assert "cvar10" not in agg["failed"]
    assert agg["energy"] == {"mean": None, "ci95": None, "n": 0}
