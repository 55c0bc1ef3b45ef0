"""Section 5's claims, each a test, and ``ffarm reproduce`` itself.

The runs are those of ``ffarm reproduce`` (:func:`ffarm.paper.experiments.paper_experiments`), shared
by a module fixture: the improved DSC for 120 s (its first 30 s serve Figures 4-8, all of it
Remark 4), the conventional DSC for 60 s, and 30 s runs without compensators, with the
disturbance and with k1 = 0.5 and 3.

The paper prints its results only as figures, so few of its numbers can be checked. Each bound
below is marked with where it comes from:

* ``[paper]``: a number fixed by the paper's data (its initial state and trajectory give the
  first error; (15) and Section 5 give the filter gains of both DSCs) or one of its statements
  as a comparison between runs (converges / does not, "the greater k1, the faster", the
  improved DSC's indices keep falling while the conventional one's fluctuate, "bounded").
  These fail for a wrong controller whatever our own numbers are.
* ``[docs]``: the expected voltages of docs/model.md (sampled-data note 4), found on an
  implementation independent of this one.
* ``[measured]``: a regression guard on this code's own output, with a margin of at least ~20 %
  on the value quoted beside it (the steady-state millimetres, the settling times, the ratios).
  They say "no worse than today", not "as in the paper".

The control law itself is checked term by term against a transcription of the paper in
``tests/test_control_law.py``; these runs check what the paper claims the law achieves.
"""

from __future__ import annotations

import dataclasses
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from ffarm import cli
from ffarm.control import DSCOptions
from ffarm.control.linalg import smallest_singular_value
from ffarm.environments.registration import load_scenario
from ffarm.evaluation.metrics import p_pos, p_velo, settling_time
from ffarm.paper.experiments import ExperimentRun, paper_experiments, run_experiment
from ffarm.paper.figures import FIGURES
from ffarm.paper.report import windowed

# One worker simulates the shared runs once when pytest-xdist runs with --dist loadgroup.
pytestmark = pytest.mark.xdist_group("paper_claims")

ROOT = Path(__file__).resolve().parents[1]
WINDOW = 10.0  # s, the windows of Figures 9-10
# [paper] |x(0) - x_d(0)|: x(0) = (0.90930, 1.08385) m at g = (0, 0, 0, -2, 2) (docs/model.md), x_d(0) = (0, 1.9) m.
INITIAL_ERROR = float(np.hypot(0.90930 - 0.0, 1.08385 - 1.9))


@pytest.fixture(scope="module")
def runs() -> dict[str, ExperimentRun]:
    exps = paper_experiments(duration=30.0, long_duration=120.0)
    exps["conventional"] = dataclasses.replace(exps["conventional"], duration=60.0)
    return {key: run_experiment(exp) for key, exp in exps.items() if key != "k1=1"}


@pytest.fixture(scope="module")
def dsc30(runs) -> ExperimentRun:
    return runs["dsc"].prefix(30.0)


def tail(ep: ExperimentRun, t0: float) -> np.ndarray:
    return ep.error_norm[ep.t >= t0 - 1e-9]


def settle(ep: ExperimentRun) -> float | None:
    return settling_time(ep.error_norm, ep.signals.dt)


def windows(ep: ExperimentRun, which: str, t0: float, tf: float) -> np.ndarray:
    signal = ep.error_norm if which == "pos" else ep.velocity_error_norm
    return np.array([v for a, b, v in windowed(signal, ep.signals.dt, WINDOW) if a >= t0 - 1e-9 and b <= tf + 1e-9])


def test_the_runs_use_the_papers_data(runs, dsc30):
    """[paper] Section 5's data, not our output: the first error is |x(0) - x_d(0)| of its initial
    state (x(0) from docs/model.md's check values) and trajectory; the filter gains are
    eps_i(t) = 0.05 e^{-0.1 t} (15) for the improved DSC and constant 0.05 for the conventional one
    ("the same as the initial values of the time-varying filter gains")."""
    assert pytest.approx(1.2219, abs=1e-4) == INITIAL_ERROR
    for ep in runs.values():
        assert ep.error_norm[0] == pytest.approx(INITIAL_ERROR, abs=1e-4)
    dsc, conventional = runs["dsc"], runs["conventional"]
    sample_times = dsc.t[: len(dsc.eps)]
    np.testing.assert_allclose(dsc.eps, 0.05 * np.exp(-0.1 * sample_times)[:, None] * np.ones(2), rtol=1e-12)
    np.testing.assert_array_equal(conventional.eps, 0.05)


def test_every_run_completes_with_finite_actions(runs):
    for key, ep in runs.items():
        assert ep.termination_reason is None, key
        assert ep.nonfinite_actions == 0 and np.all(np.isfinite(ep.voltage)), key


def test_the_damped_inverse_is_exact_on_the_paper_run(runs):
    """The paper assumes J0 never singular: along its run sigma_min(J0) stays above the damping
    threshold, so (4) uses the exact inverse and nothing of the safeguard shows in the figures."""
    ep = runs["dsc"]
    model = load_scenario("paper").make().unwrapped.nominal_model
    j0 = model.generalized(ep.g, np.zeros_like(ep.g))[1]
    assert smallest_singular_value(j0).min() > 2 * DSCOptions().singular_threshold  # [measured] 0.19 m/rad (t = 5.7 s)


def test_paper_dsc_stays_far_inside_the_default_voltage_limit(dsc30):
    peak = np.abs(dsc30.voltage).max()
    assert 90.0 < peak < 200.0  # [docs] about 100-150 V with gains (30); measured 119.8 V (joint 1, first second)
    assert not dsc30.clipped  # [docs] the default 250 V limit is never reached


def test_with_the_compensators_the_error_converges(dsc30):
    """Fig. 4: from 1.2 m at the start to millimetres."""
    assert dsc30.error_norm[0] == pytest.approx(INITIAL_ERROR, abs=1e-4)  # [paper]
    assert settle(dsc30) is not None  # [paper] it converges (below 1 cm for good)
    # [paper] the kinematic error is "compensated"; reading that as under 1 % of the first error is ours
    assert tail(dsc30, 20.0).max() < 0.01 * dsc30.error_norm[0]
    assert settle(dsc30) < 7.0  # [measured] below 1 cm for good from 4.6 s
    assert tail(dsc30, 20.0).max() < 0.008  # [measured] 5.1 mm
    assert np.sqrt(np.mean(tail(dsc30, 20.0) ** 2)) < 0.004  # [measured] 2.3 mm


def test_without_the_compensators_the_error_does_not_converge(runs, dsc30):
    """Fig. 3: the nominal model alone leaves errors of tenths of a metre, even with unlimited voltage."""
    no_nn = runs["no-nn"]
    assert not no_nn.clipped and no_nn.experiment.env["max_voltage"] > 250.0
    assert settle(no_nn) is None  # [paper] "does not converge to the desired one"
    assert p_pos(no_nn.signals, 10.0, 30.0) > p_pos(dsc30.signals, 10.0, 30.0)  # [paper] Fig. 3 against Fig. 4
    assert tail(no_nn, 20.0).max() > 0.3  # [measured] 0.89 m
    assert tail(no_nn, 20.0).mean() > 0.1  # [measured] 0.38 m
    assert p_pos(no_nn.signals, 10.0, 30.0) > 20 * p_pos(dsc30.signals, 10.0, 30.0)  # [measured] ~150x
    assert np.abs(no_nn.voltage).max() > 5 * np.abs(dsc30.voltage).max()  # [docs] "far more"; 1985 V


def test_the_voltage_disturbance_does_not_degrade_tracking_significantly(runs, dsc30):
    """Fig. 5: d(t) = (1.5 e^-2t, 0.3 cos t) V changes the run's p_pos by 2 % and keeps the
    steady error within the same millimetres."""
    disturbed = runs["disturbed"]
    assert np.any(disturbed.t > 0)
    assert settle(disturbed) is not None  # [paper] still converges: no "significant degradation"
    assert abs(p_pos(disturbed.signals) / p_pos(dsc30.signals) - 1.0) < 0.05  # [measured] +2.0 %
    assert settle(disturbed) < 9.0  # [measured] 6.3 s (4.6 s undisturbed)
    assert tail(disturbed, 10.0).max() < 1.5 * tail(dsc30, 10.0).max()  # [measured] 8.2 vs 6.3 mm
    assert tail(disturbed, 10.0).max() < 0.012  # [measured]
    assert p_pos(disturbed.signals, 10.0, 30.0) < 2.0 * p_pos(dsc30.signals, 10.0, 30.0)  # [measured] 1.44x


def test_signals_stay_bounded(runs):
    """Figs. 6-7 and Theorem 1 (ii): voltages, torques and estimates stay bounded over 120 s."""
    ep = runs["dsc"]
    after = ep.t[:-1] >= 10.0
    assert np.abs(ep.voltage[after]).max() < 15.0  # [measured] 5.2 V after the transient
    assert np.abs(ep.torque).max() < 60.0  # [measured] 38 N m
    assert np.all(ep.w_norms < 3.0) and np.all(ep.eps_hat_norms < 1.5)  # [measured] max 1.2, 0.6
    early, late = ep.w_norms[ep.t[1:] <= 60.0].max(axis=0), ep.w_norms[ep.t[1:] > 60.0].max(axis=0)
    assert np.all(late < 1.5 * early + 0.05)  # [paper] bounded: no drift in the weights


def test_larger_k1_converges_faster(runs, dsc30):
    """Fig. 8: k1 = 0.5, 1, 3 (k2 = 3)."""
    eps = [runs["k1=0.5"], dsc30, runs["k1=3"]]
    settled = [settle(ep) for ep in eps]
    assert settled[0] > settled[1] > settled[2]  # [paper] "the greater k1, the faster the convergence"
    assert settled[0] > 1.4 * settled[1] and settled[1] > 1.4 * settled[2]  # [measured] 9.0, 4.6, 1.9 s
    at_2s = [float(np.interp(2.0, ep.t, ep.error_norm)) for ep in eps]
    assert at_2s[0] > 2 * at_2s[1] and at_2s[1] > 5 * at_2s[2]  # [measured] 0.40, 0.15, 0.007 m
    early = [p_pos(ep.signals, 0.0, 5.0) for ep in eps]
    assert early[0] > early[1] > early[2]  # [paper] Theorem 2's L2 bound (17) falls as k1 grows
    assert early[0] > 1.3 * early[1] and early[1] > 1.3 * early[2]  # [measured] 2.06, 1.14, 0.45 m s
    # The price: voltage. Nothing clips.
    assert 200.0 < np.abs(runs["k1=3"].voltage).max() < 600.0  # [docs] a few hundred volts; measured 365 V
    assert not any(ep.clipped for ep in eps)


@pytest.mark.parametrize("which", ["pos", "velo"])
def test_improved_dsc_keeps_improving_while_conventional_levels_off(runs, which):
    """Figs. 9-10: over successive 10 s windows after the transient (10-60 s), the improved DSC's
    index falls window after window; the conventional one's stays level, and ends far higher."""
    improved = windows(runs["dsc"], which, 10.0, 60.0)
    conventional = windows(runs["conventional"], which, 10.0, 60.0)
    assert len(improved) == len(conventional) == 5
    # p_pos: 0.0288, 0.0200, 0.0188, 0.0171, 0.0134; p_velo: 0.0370, 0.0282, 0.0280, 0.0271, 0.0221
    # [paper] asymptotic: the improved DSC's index "keeps decreasing"; bounded only: the
    # conventional one's "fluctuates around certain values"; and the improved's errors are smaller.
    assert improved[-1] < improved[0] and np.all(improved < conventional)
    assert np.all(improved[1:] < 1.05 * improved[:-1])  # [measured] each window within 5 % of the one before, or lower
    assert improved[-1] < 0.7 * improved[0]  # [measured] 0.47 (pos), 0.60 (velo)
    # conventional p_pos: 0.0651, 0.0683, 0.0618, 0.0690, 0.0603: within +-10 % of its mean
    assert conventional.max() < 1.25 * conventional.min()  # [measured]
    assert conventional[-1] > 0.8 * conventional[0]  # [measured]
    assert improved[-1] < 0.45 * conventional[-1]  # [measured] 0.22 (pos), 0.29 (velo)


def test_eps_far_below_the_control_period_stays_sound(runs):
    """Remark 4 / sampled-data note 2: by 120 s eps is 3e-7 s, 30000 times below dt; the loop
    neither overflows nor loses tracking (the windows after 60 s stay at the 50-60 s level)."""
    ep = runs["dsc"]
    assert ep.t[-1] == pytest.approx(120.0)
    assert ep.eps[-1, 0] < 1e-6 and ep.eps[-1, 0] == ep.eps[-1, 1]  # [paper] (15); test_the_runs_use_the_papers_data
    assert tail(ep, 110.0).max() < 0.008  # [measured] 3.8 mm
    late = windows(ep, "pos", 60.0, 120.0)
    reference = windows(ep, "pos", 50.0, 60.0)[0]
    assert late.max() < 1.5 * reference  # [measured] 1.2x: the plateau of the improved DSC
    assert late.max() < 0.45 * windows(runs["conventional"], "pos", 10.0, 60.0).mean()  # [measured]
    assert p_velo(ep.signals, 60.0, 120.0) < 0.2  # [measured] 0.135 m


# ----------------------------------------------------------------------------------------------
# The command


def test_reproduce_writes_figures_report_and_numbers(tmp_path):
    out = tmp_path / "out"
    argv = [
        "reproduce",
        "--out",
        str(out),
        "--duration",
        "1.5",
        "--long-duration",
        "2",
        "--window",
        "0.5",
        "--no-progress",
    ]
    assert cli.main(argv) == 0
    # the folder's own
    written = sorted(p.name for p in out.iterdir() if p.name not in (".ffarm-out.json", ".ffarm.lock"))
    assert written == sorted([*FIGURES, "report.md", "results.json"])  # and no temporary files left
    for name in FIGURES:
        assert (out / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n", name
    numbers = json.loads((out / "results.json").read_text())
    assert len(numbers["fig9_p_pos"]["improved"]) == 4
    report = (out / "report.md").read_text()
    for name in FIGURES:
        assert f"]({name})" in report
    peak = numbers["runs"]["dsc@duration"]["peak_voltage_V"]
    assert f"{peak:.4g}" in report


def test_reproduce_rejects_bad_arguments(tmp_path):
    with pytest.raises(SystemExit):
        cli.main(["reproduce", "--out", str(tmp_path), "--duration", "-1"])


def test_scripts_entry_point():
    result = subprocess.run(
        [sys.executable, str(ROOT / "scripts" / "reproduce.py"), "--help"], capture_output=True, text=True, timeout=120
    )
    assert result.returncode == 0, result.stderr
    assert "--out" in result.stdout and "--long-duration" in result.stdout
