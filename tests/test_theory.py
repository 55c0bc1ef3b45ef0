"""Theorem 1's conditions (14), (16), Lemma 1 and the eta's of its proof (:mod:`ffarm.control.theory`)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from ffarm.control import DSCGains, DSCOptions
from ffarm.control.theory import NominalBounds, check_theorem1, nominal_bounds
from ffarm.environments.arm import FreeFloatingArmEnv


@pytest.fixture(scope="module")
def model():
    return FreeFloatingArmEnv().nominal_model


@pytest.fixture(scope="module")
def bounds(model) -> NominalBounds:
    return nominal_bounds(model)


def norms(model, g: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    b0, j0, _ = model.generalized(g, np.zeros_like(g))
    return np.linalg.norm(j0, ord=2, axis=(-2, -1)), np.linalg.norm(np.linalg.inv(b0), ord=2, axis=(-2, -1))


def test_bounds_cover_random_configurations_and_are_tight(model, bounds):
    rng = np.random.default_rng(0)
    g = np.zeros((4000, 5))
    g[:, :2] = rng.normal(size=(4000, 2))  # base position and attitude do not matter...
    g[:, 2] = rng.uniform(-np.pi, np.pi, 4000)
    g[:, 3:] = rng.uniform(-np.pi, np.pi, (4000, 2))
    j_norm, b_inv_norm = norms(model, g)
    assert j_norm.max() <= bounds.delta_j0 * (1 + 1e-3)
    assert b_inv_norm.max() <= bounds.delta_b0_inv * (1 + 1e-3)
    assert j_norm.max() > 0.99 * bounds.delta_j0 and b_inv_norm.max() > 0.99 * bounds.delta_b0_inv
    # ...which is why the workspace is (q1, q2) alone.
    g2 = g.copy()
    g2[:, :3] = 0.0
    np.testing.assert_allclose(norms(model, g2)[0], j_norm, rtol=1e-9)
    np.testing.assert_allclose(norms(model, g2)[1], b_inv_norm, rtol=1e-9)
    # The nominal model's values (all configurations): 1.338 m/rad and 3.569 1/(kg m^2).
    assert bounds.delta_j0 == pytest.approx(1.338, abs=2e-3)
    assert bounds.delta_b0_inv == pytest.approx(3.569, abs=5e-3)


def test_a_smaller_workspace_gives_smaller_bounds(model, bounds):
    near = nominal_bounds(model, q1_range=(-1.5, 1.0), q2_range=(1.0, 2.3), points=41)  # the paper's run
    assert near.delta_j0 < bounds.delta_j0 and near.delta_b0_inv < bounds.delta_b0_inv
    with pytest.raises(ValueError, match="q1_range"):
        nominal_bounds(model, q1_range=(1.0, -1.0))
    with pytest.raises(ValueError, match="points"):
        nominal_bounds(model, points=1)


def test_paper_gains_with_exact_networks(bounds):
    """Gains (30), Delta_W = Delta_eps = 0: every condition holds, eta's from the formulas."""
    report = check_theorem1(DSCGains(), bounds)
    assert report.holds and report.failures == ()
    dj, db = bounds.delta_j0, bounds.delta_b0_inv
    expected = (1 - dj / 2, 3 - db / 2, 2.0, 1 / 0.05 - 0.5 - dj / 2, 1 / 0.05 - 0.5 - db / 2, 10.0)
    np.testing.assert_allclose(report.eta, expected)
    assert report.eta_m == pytest.approx(1 - dj / 2)  # ~0.33: k1 is the tightest condition
    assert report.delta_integral == pytest.approx(10.0)  # int exp(-0.1 t) dt
    assert report.kappa_p == pytest.approx(1 / (1 - dj / 2))
    kappa_d = 4 / expected[0] + 4 * dj**2 / expected[1] + 4 * dj**2 / expected[3] + 4 / 10
    assert report.kappa_d == pytest.approx(kappa_d)
    assert "Theorem 1 holds" in str(report)


def test_the_failing_condition_is_named(bounds):
    low_k1 = check_theorem1(DSCGains(k1=0.5), bounds)  # 0.5 < Delta_J0 / 2 = 0.669
    assert not low_k1.holds
    assert [c.name for c in low_k1.failures] == ["(14) k1"]
    assert low_k1.eta[0] < 0 and math.isnan(low_k1.kappa_p)
    assert "FAILS] (14) k1: k1 = 0.5 >" in str(low_k1)

    # Network bounds enter (14): alpha1 Delta_W1^2 / 4 = 0.75 alone exceeds k1 - Delta_J0 / 2.
    big_w = check_theorem1(DSCGains(), bounds, delta_w=(1.0, 0.0, 0.0))
    assert [c.name for c in big_w.failures] == ["(14) k1"]
    assert big_w.conditions[0].rhs == pytest.approx(bounds.delta_j0 / 2 + 0.75)
    per_net = check_theorem1(DSCGains(), bounds, delta_w=0.5, delta_eps=(0.0, 0.0, 1.7))
    # k1: 0.669 + 0.19 < 1 holds; k3: 3 (0.25 + 2.89) / 4 = 2.36 > 2 fails.
    assert [c.name for c in per_net.failures] == ["(14) k3"]

    wide_filter = check_theorem1(DSCGains(rho2=1.0, rho3=1.0), bounds)  # (16): rho3 <= 2 / (1 + 3.57)
    assert [c.name for c in wide_filter.failures] == ["(16) rho2", "(16) rho3"]
    assert wide_filter.eta[3] < 0 and wide_filter.eta[4] < 0


def test_lemma1_schedule(bounds):
    conventional = check_theorem1(DSCGains(), bounds, options=DSCOptions(schedule="constant"))
    assert [c.name for c in conventional.failures] == ["Lemma 1 delta(t)"]
    assert "conventional DSC" in conventional.failures[0].statement and math.isinf(conventional.delta_integral)
    floored = check_theorem1(DSCGains(), bounds, options=DSCOptions(eps_floor=1e-3))
    assert [c.name for c in floored.failures] == ["Lemma 1 delta(t)"]
    slow_power = check_theorem1(DSCGains(), bounds, options=DSCOptions(schedule="power", decay=1.0))
    assert [c.name for c in slow_power.failures] == ["Lemma 1 delta(t)"]
    power = check_theorem1(DSCGains(), bounds, options=DSCOptions(schedule="power", decay=3.0))
    assert power.holds and power.delta_integral == pytest.approx(0.5)


def test_l2_bounds_17_18(bounds):
    report = check_theorem1(DSCGains(), bounds)
    pos, vel = report.l2_bounds(v0=2.0, delta_p2=1.0, delta_p3=0.0, delta_j0=bounds.delta_j0, k1=1.0)
    assert pos == pytest.approx(math.sqrt(report.kappa_p * 2.0 + 10.0 / 2))
    assert vel == pytest.approx(math.sqrt(report.kappa_d * 2.0 + (4 * bounds.delta_j0**2 + 4) * 10.0))
    with pytest.raises(ValueError, match=r"\(14\) k1"):
        check_theorem1(DSCGains(k1=0.1), bounds).l2_bounds(1.0, 1.0, 1.0, bounds.delta_j0, 0.1)


def test_inputs_are_validated(bounds):
    with pytest.raises(ValueError, match="delta_w"):
        check_theorem1(DSCGains(), bounds, delta_w=-1.0)
    with pytest.raises(ValueError, match="delta_eps"):
        check_theorem1(DSCGains(), bounds, delta_eps=(1.0, 2.0))
    with pytest.raises(ValueError, match="delta_w must be a non-negative number"):  # a bool is not a bound
        check_theorem1(DSCGains(), bounds, delta_w=True)
    with pytest.raises(TypeError, match="NominalBounds"):
        check_theorem1(DSCGains(), (1.3, 3.6))
    with pytest.raises(ValueError, match="NominalBounds.delta_j0"):
        NominalBounds(-1.0, 1.0)
