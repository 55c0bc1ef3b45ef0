"""The numbers and the report of the paper reproduction, and :func:`reproduce`, which writes both.

:func:`summarize` turns the runs of :mod:`ffarm.paper.experiments` into the numbers behind
every figure (JSON-ready; every index is :mod:`ffarm.evaluation.metrics`'s), and
:func:`report_markdown` into ``report.md``. :func:`reproduce` runs every experiment and writes
the figures, ``report.md`` and ``results.json`` into one folder, each file atomically.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np
from tqdm.auto import tqdm

from ffarm.evaluation import metrics
from ffarm.evaluation.metrics import SETTLING_TOLERANCE
from ffarm.files import atomic_write, json_bytes
from ffarm.paper.experiments import K1_VALUES, Experiment, ExperimentRun, dsc_run, paper_experiments, run_experiment
from ffarm.paper.figures import require_matplotlib, write_figures

TAIL = 10.0  # s: the final stretch over which the steady-state errors and voltages are taken


def windowed(samples: np.ndarray, dt: float, width: float) -> list[tuple[float, float, float]]:
    """``(t0, tf, int_{t0}^{tf} samples dt)`` over successive windows of ``width`` seconds from
    ``t = 0``, for samples at ``t_k = k dt``; the last window ends at or before the last sample."""
    end = (len(samples) - 1) * dt
    return [
        (float(a), float(a + width), metrics.integral(metrics.window(samples, dt, a, a + width), dt))
        for a in np.arange(0.0, end + 1e-9, width)
        if a + width <= end + 1e-9
    ]


def tracking_summary(run: ExperimentRun, tail: float = TAIL) -> dict[str, Any]:
    """Headline numbers of one run; ``tail`` (s) is the final stretch for the steady-state figures."""
    s = run.signals
    last = metrics.window(s.position_error, s.dt, s.duration - tail, math.inf)
    return {
        "duration_s": s.duration,
        "termination": s.termination_reason,
        "final_error_m": float(s.position_error[-1]),
        "tail_max_error_m": float(last.max()),
        "tail_rms_error_m": float(np.sqrt(np.mean(last**2))),
        "p_pos_total_ms": metrics.p_pos(s),
        "settling_time_s": metrics.settling_time(s.position_error, s.dt),
        "peak_voltage_V": float(np.abs(run.voltage).max()),
        "clipped": run.clipped,
        "peak_torque_Nm": float(np.abs(run.torque).max()),
        "nonfinite_actions": run.nonfinite_actions,
    }


def summarize(runs: dict[str, ExperimentRun], duration: float, width: float) -> dict[str, Any]:
    """The numbers of every figure, as a JSON-ready dict; ``width`` (s) is that of the windows of Figures 9-10."""
    dsc_short = dsc_run(runs, duration)
    after = lambda run, samples, t0: metrics.window(samples, run.signals.dt, t0, math.inf)  # noqa: E731
    numbers = {key: tracking_summary(run) for key, run in runs.items()}
    numbers["dsc@duration"] = tracking_summary(dsc_short)
    disturbed, clean = runs["disturbed"], dsc_short
    t_cmp = min(disturbed.signals.duration, clean.signals.duration)
    steady0 = min(10.0, t_cmp / 3)
    improved = runs["dsc"]
    long_t = min(improved.signals.duration, runs["conventional"].signals.duration)
    compared = {"improved": improved.prefix(long_t), "conventional": runs["conventional"].prefix(long_t)}
    return {
        "duration_s": duration,
        "long_duration_s": long_t,
        "window_s": width,
        "runs": numbers,
        "fig6": {
            "peak_voltage_V": np.abs(dsc_short.voltage).max(axis=0).tolist(),
            "peak_torque_Nm": np.abs(dsc_short.torque).max(axis=0).tolist(),
            "tail_peak_voltage_V": np.abs(after(dsc_short, dsc_short.voltage, dsc_short.signals.duration - TAIL))
            .max(axis=0)
            .tolist(),
        },
        "fig7": {
            "final_w_norms": dsc_short.w_norms[-1].tolist(),
            "max_w_norms": np.nanmax(dsc_short.w_norms, axis=0).tolist(),
            "final_eps_hat_norms": dsc_short.eps_hat_norms[-1].tolist(),
            "max_eps_hat_norms": np.nanmax(dsc_short.eps_hat_norms, axis=0).tolist(),
        },
        "disturbance": {
            "steady_from_s": steady0,
            "p_pos_steady_clean_ms": metrics.p_pos(clean.signals, steady0, t_cmp),
            "p_pos_steady_disturbed_ms": metrics.p_pos(disturbed.signals, steady0, t_cmp),
            "max_error_steady_clean_m": float(after(clean, clean.error_norm, steady0).max()),
            "max_error_steady_disturbed_m": float(after(disturbed, disturbed.error_norm, steady0).max()),
            "p_pos_total_clean_ms": metrics.p_pos(clean.signals, 0.0, t_cmp),
            "p_pos_total_disturbed_ms": metrics.p_pos(disturbed.signals, 0.0, t_cmp),
        },
        "fig8": {f"{k1:g}": _gain_summary(runs[f"k1={k1:g}"]) for k1 in K1_VALUES},
        "fig9_p_pos": {name: windowed(run.error_norm, run.signals.dt, width) for name, run in compared.items()},
        "fig10_p_velo": {
            name: windowed(run.velocity_error_norm, run.signals.dt, width) for name, run in compared.items()
        },
        "remark4": {
            "final_eps_s": float(improved.eps[-1, 0]),
            "tail_max_error_m": numbers["dsc"]["tail_max_error_m"],
            "peak_voltage_after_transient_V": float(np.abs(after(improved, improved.voltage, 10.0)).max(initial=0.0)),
            "all_finite": bool(np.all(np.isfinite(improved.voltage)) and improved.nonfinite_actions == 0),
        },
    }


def _gain_summary(run: ExperimentRun) -> dict[str, Any]:
    """Figure 8's numbers of one k1 run."""
    s = run.signals
    return {
        "settling_time_s": metrics.settling_time(s.position_error, s.dt),
        "p_pos_first_5s_ms": metrics.p_pos(s, 0.0, 5.0),
        "p_pos_total_ms": metrics.p_pos(s),
        "error_at_2s_m": float(np.interp(2.0, run.t, run.error_norm)),
        "peak_voltage_V": float(np.abs(run.voltage).max()),
        "clipped": run.clipped,
    }


# ----------------------------------------------------------------------------------------------
# Report


def _fmt(value: Any, digits: int = 4) -> str:
    if value is None:
        return "never"
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, float):
        return f"{value:.{digits}g}"
    return str(value)


def _window_summary(rows: dict[str, list], transient: float = 10.0) -> str:
    """One sentence on the windows after the transient: where each controller's index goes."""
    imp = [(a, v) for a, _, v in rows["improved"] if a >= transient]
    con = [v for a, _, v in rows["conventional"] if a >= transient]
    if len(imp) < 2 or not con:
        return f"(Too few windows after t = {transient:g} s to compare trends.)"
    best = min(range(len(imp)), key=lambda i: imp[i][1])
    return (
        f"After t = {transient:g} s the improved DSC's index goes from {_fmt(imp[0][1])} to {_fmt(imp[-1][1])} "
        f"(lowest {_fmt(imp[best][1])}, window from {imp[best][0]:g} s); the conventional DSC's stays between "
        f"{_fmt(min(con))} and {_fmt(max(con))}. Last window: improved / conventional = {_fmt(imp[-1][1] / con[-1], 3)}."
    )


def report_markdown(numbers: dict[str, Any], experiments: dict[str, Experiment]) -> str:
    """The Markdown report: every figure with the numbers behind it."""
    runs = numbers["runs"]
    dur, window = numbers["duration_s"], numbers["window_s"]
    lines = [
        "# ffarm reproduce: the paper's Section 5",
        "",
        "Plant of Table I, nominal model of Section 5, circle x_d = (0.3 sin t, 1.6 + 0.3 cos t) m, start "
        "g = (0, 0, 0, -2, 2), control period 10 ms, gains (30), filter gains eps_i(t) = 0.05 e^{-0.1 t} s "
        "(conventional DSC: 0.05 s). Errors are ||x - x_d|| in m; p_pos in m s, p_velo in m.",
        "",
        "## Runs",
        "",
        "| run | scenario | voltage limit (V) | duration (s) | peak \\|u\\| (V) | clipped | final error | "
        f"max error, last 10 s | settles below {SETTLING_TOLERANCE:g} m at (s) | p_pos total |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for key, exp in experiments.items():
        r = runs[key]
        limit = exp.env.get("max_voltage", 250.0)
        extra = "".join(f", {k}={v:g}" for k, v in exp.controller.items())
        lines.append(
            f"| {exp.label} (`{exp.baseline}`{extra}) "
            f"| {exp.scenario} | {limit:g} | {r['duration_s']:g} | {_fmt(r['peak_voltage_V'])} | {_fmt(r['clipped'])} "
            f"| {_fmt(r['final_error_m'])} | {_fmt(r['tail_max_error_m'])} | {_fmt(r['settling_time_s'])} "
            f"| {_fmt(r['p_pos_total_ms'])} |"
        )
    r30 = runs["dsc@duration"]
    terminations = ", ".join(f"{k}: {v['termination'] or 'none'}" for k, v in runs.items() if k != "dsc@duration")
    d, f6, f7 = numbers["disturbance"], numbers["fig6"], numbers["fig7"]
    lines += [
        "",
        f"Terminations: {terminations}. Non-finite actions replaced: {sum(v['nonfinite_actions'] for v in runs.values())}.",
        "",
        "## Fig. 3: without the neural compensators",
        "",
        "![Fig. 3](fig3_no_nn.png)",
        "",
        f"The error does not converge: final {_fmt(runs['no-nn']['final_error_m'])} m, up to "
        f"{_fmt(runs['no-nn']['tail_max_error_m'])} m over the last 10 s, peak voltage {_fmt(runs['no-nn']['peak_voltage_V'])} V "
        "(no voltage limit, as in the paper).",
        "",
        "## Fig. 4: with the neural compensators",
        "",
        "![Fig. 4](fig4_dsc.png)",
        "",
        f"Over {dur:g} s: final error {_fmt(r30['final_error_m'])} m, max {_fmt(r30['tail_max_error_m'])} m and RMS "
        f"{_fmt(r30['tail_rms_error_m'])} m over the last 10 s; below {SETTLING_TOLERANCE:g} m for good from "
        f"t = {_fmt(r30['settling_time_s'])} s.",
        "",
        "## Fig. 5: with the voltage disturbance",
        "",
        "![Fig. 5](fig5_disturbed.png)",
        "",
        f"From t = {d['steady_from_s']:g} s on, p_pos is {_fmt(d['p_pos_steady_disturbed_ms'])} with the disturbance "
        f"against {_fmt(d['p_pos_steady_clean_ms'])} without "
        f"(ratio {_fmt(d['p_pos_steady_disturbed_ms'] / d['p_pos_steady_clean_ms'], 3)}); "
        f"max error {_fmt(d['max_error_steady_disturbed_m'])} m against {_fmt(d['max_error_steady_clean_m'])} m. "
        "Over the whole run "
        f"p_pos is {_fmt(d['p_pos_total_disturbed_ms'])} against {_fmt(d['p_pos_total_clean_ms'])}.",
        "",
        "## Fig. 6: voltages and torques",
        "",
        "![Fig. 6](fig6_voltage_torque.png)",
        "",
        f"Peak |u| = ({', '.join(_fmt(v) for v in f6['peak_voltage_V'])}) V (during the first transient; "
        f"({', '.join(_fmt(v) for v in f6['tail_peak_voltage_V'])}) V over the last 10 s), "
        f"peak |tau| = ({', '.join(_fmt(v) for v in f6['peak_torque_Nm'])}) N m.",
        "",
        "## Fig. 7: neural network estimates",
        "",
        "![Fig. 7](fig7_nn_norms.png)",
        "",
        "| network | max \\|\\|W_i\\|\\|_F | final \\|\\|W_i\\|\\|_F | max \\|\\|eps_hat_i\\|\\| | final \\|\\|eps_hat_i\\|\\| |",
        "|---|---|---|---|---|",
    ]
    for i in range(3):
        lines.append(
            f"| {i + 1} | {_fmt(f7['max_w_norms'][i])} | {_fmt(f7['final_w_norms'][i])} | "
            f"{_fmt(f7['max_eps_hat_norms'][i])} | {_fmt(f7['final_eps_hat_norms'][i])} |"
        )
    lines += [
        "",
        "## Fig. 8: larger k1 converges faster",
        "",
        "![Fig. 8](fig8_k1.png)",
        "",
        f"| k1 | settles below {SETTLING_TOLERANCE:g} m at (s) | error at t = 2 s (m) | p_pos over 0-5 s | p_pos total "
        "| peak \\|u\\| (V) | clipped |",
        "|---|---|---|---|---|---|---|",
    ]
    for k1, r in numbers["fig8"].items():
        lines.append(
            f"| {k1} | {_fmt(r['settling_time_s'])} | {_fmt(r['error_at_2s_m'])} | {_fmt(r['p_pos_first_5s_ms'])} | "
            f"{_fmt(r['p_pos_total_ms'])} | {_fmt(r['peak_voltage_V'])} | {_fmt(r['clipped'])} |"
        )
    for fig, key, name in ((9, "fig9_p_pos", "p_pos"), (10, "fig10_p_velo", "p_velo")):
        rows = numbers[key]
        lines += [
            "",
            f"## Fig. {fig}: windowed {name}, improved vs conventional DSC",
            "",
            f"![Fig. {fig}](fig{fig}_{name}.png)",
            "",
            "| window (s) | improved | conventional | improved / conventional |",
            "|---|---|---|---|",
        ]
        for (a, b, vi), (_, _, vc) in zip(rows["improved"], rows["conventional"]):
            lines.append(f"| {a:g}-{b:g} | {_fmt(vi)} | {_fmt(vc)} | {_fmt(vi / vc if vc else float('nan'), 3)} |")
        lines += ["", _window_summary(rows)]
    rm = numbers["remark4"]
    lines += [
        "",
        f"## Remark 4: eps(t) far below the control period ({numbers['long_duration_s']:g} s run)",
        "",
        f"eps_2 = eps_3 = {_fmt(rm['final_eps_s'], 3)} s at the end (the control period is 0.01 s); every action finite: "
        f"{_fmt(rm['all_finite'])}; max error over the last 10 s {_fmt(rm['tail_max_error_m'])} m; peak |u| after "
        f"t = 10 s {_fmt(rm['peak_voltage_after_transient_V'])} V.",
        "",
        f"Windows are {window:g} s long.",
        "",
    ]
    return "\n".join(lines)


# ----------------------------------------------------------------------------------------------
# The whole reproduction


def reproduce(
    out: Path, duration: float = 30.0, long_duration: float = 120.0, window: float = 10.0, progress: bool = True
) -> dict[str, Any]:
    """Run every experiment, write the figures, ``report.md`` and ``results.json`` into ``out``;
    returns the numbers. ``window`` (s) is the width of the windows of Figures 9-10."""
    if not window > 0:
        raise ValueError(f"window must be positive, got {window!r}")
    require_matplotlib()  # before the simulation, not after it
    experiments = paper_experiments(duration, long_duration)
    runs = {}
    # A tick per run, weighted by its length: runs take seconds each, the bar moves between them.
    with tqdm(
        total=sum(e.steps for e in experiments.values()),
        unit="step",
        unit_scale=True,
        dynamic_ncols=True,
        desc="ffarm reproduce",
        disable=not progress,
    ) as bar:
        for key, exp in experiments.items():
            bar.set_postfix_str(key)
            runs[key] = run_experiment(exp)
            bar.update(exp.steps)
    numbers = summarize(runs, duration, window)
    write_figures(runs, numbers, out, duration)
    atomic_write(out / "results.json", json_bytes(numbers))
    atomic_write(out / "report.md", report_markdown(numbers, experiments))
    return numbers
