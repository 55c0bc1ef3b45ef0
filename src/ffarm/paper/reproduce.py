"""``ffarm reproduce``: the paper's Section 5 (Figures 3-10) in one command.

Runs the paper's controllers (:mod:`ffarm.control.controllers`) on the paper's scenarios and writes,
into ``--out``, the analogues of Figures 3-10 as PNG files, a Markdown report with the numbers
behind them (``report.md``) and the same numbers as JSON (``results.json``). Every file is
written atomically (a temporary file, then ``os.replace``).

The experiments (all on the Section 5 plant, model, trajectory and start):

* Fig. 3 / 4: ``dsc-no-nn`` / ``dsc``: x-y trajectory and x, y tracking errors without and
  with the neural compensators. The paper's simulation has no voltage limit, so Fig. 3 runs
  with the limit raised (``UNCLIPPED_VOLTAGE``); ``dsc`` never reaches the default 250 V.
* Fig. 5: ``dsc`` with the voltage disturbance ``(1.5 e^{-2t}, 0.3 cos t)`` V.
* Fig. 6 / 7: voltages and torques, norms of ``W_i`` and ``eps_hat_i`` of the ``dsc`` run.
* Fig. 8: ``dsc`` with ``k1 = 0.5, 1, 3`` (``k2 = 3``), voltage limit raised so nothing clips.
* Fig. 9 / 10: ``p_pos`` and ``p_velo`` over successive windows, improved (``dsc``) versus
  conventional (``dsc-conventional``) DSC, over ``--long-duration`` seconds. The same long
  ``dsc`` run checks Remark 4's numerics: ``eps(t)`` falls to ~3e-7 s by 120 s.
"""

from __future__ import annotations

import argparse
import json
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ffarm.files import atomic_write
from ffarm.control.controllers import DSCController, make_baseline
from ffarm.tasks.scenarios import load_scenario

UNCLIPPED_VOLTAGE = 1.0e4  # V: a voltage limit no run reaches ("raise the limit so nothing clips")
SETTLING_TOLERANCE = 0.01  # m: an error "has converged" once it stays below this
K1_VALUES = (0.5, 1.0, 3.0)  # Figure 8 (k2 = 3 throughout)


# ----------------------------------------------------------------------------------------------
# Experiments and episodes


@dataclass(frozen=True)
class Experiment:
    """One closed-loop run: a shipped scenario, a named baseline, overrides and a duration (s)."""

    key: str
    label: str
    scenario: str
    baseline: str
    duration: float
    controller: dict[str, Any] = field(default_factory=dict)
    env: dict[str, Any] = field(default_factory=dict)

    @property
    def steps(self) -> int:
        """Control periods in the run (for the progress bar)."""
        dt = self.env.get("dt", load_scenario(self.scenario).kwargs.get("dt", 0.01))
        return int(round(self.duration / dt))


def paper_experiments(duration: float = 30.0, long_duration: float = 120.0) -> dict[str, Experiment]:
    """The runs behind Figures 3-10, keyed by name; ``long_duration`` (s) for Figures 9-10."""
    if not (duration > 0 and long_duration > 0):
        raise ValueError(f"durations must be positive, got duration={duration!r}, long_duration={long_duration!r}")
    unclipped = {"max_voltage": UNCLIPPED_VOLTAGE}
    exps = [
        Experiment("no-nn", "DSC without neural compensators", "paper", "dsc-no-nn", duration, env=unclipped),
        Experiment("dsc", "improved DSC (with compensators)", "paper", "dsc", long_duration),
        Experiment("disturbed", "improved DSC, voltage disturbance", "paper-disturbed", "dsc", duration),
        Experiment("conventional", "conventional DSC (eps = 0.05 s)", "paper", "dsc-conventional", long_duration),
    ]
    exps += [Experiment(f"k1={k1:g}", f"k1 = {k1:g}, k2 = 3", "paper", "dsc", duration, {"k1": k1}, unclipped)
             for k1 in K1_VALUES]  # fmt: skip
    return {e.key: e for e in exps}


@dataclass
class Episode:
    """The signals of one run. Observation-time arrays have ``N + 1`` rows (``t_0 = 0`` .. ``t_N``),
    per-step arrays ``N`` rows (step k acts over ``[t_k, t_k+1)``).

    ``x, xd, dx, dxd`` (m, m/s), ``torque`` (N m) at observation times; ``voltage`` (V,
    applied, without the disturbance), ``g`` (the measured ``(x0, y0, th0, q1, q2)``, ``(N + 1,
    5)``), ``w_norms``, ``eps_hat_norms`` (``(N, 3)``, after step
    k's update) and ``eps`` (s, ``(N, 2)``) per step; ``nonfinite_actions`` counts actions the
    controller had to replace (expected 0).
    """

    experiment: Experiment
    t: np.ndarray
    g: np.ndarray
    x: np.ndarray
    xd: np.ndarray
    dx: np.ndarray
    dxd: np.ndarray
    torque: np.ndarray
    voltage: np.ndarray
    w_norms: np.ndarray
    eps_hat_norms: np.ndarray
    eps: np.ndarray
    max_voltage: float
    termination_reason: str | None
    nonfinite_actions: int

    @property
    def error(self) -> np.ndarray:
        """``x - x_d`` (m), ``(N + 1, 2)``."""
        return self.x - self.xd

    @property
    def error_norm(self) -> np.ndarray:
        return np.linalg.norm(self.x - self.xd, axis=-1)

    @property
    def velocity_error_norm(self) -> np.ndarray:
        return np.linalg.norm(self.dx - self.dxd, axis=-1)

    @property
    def clipped(self) -> bool:
        """Whether any applied voltage sat at the limit."""
        return bool(np.any(np.abs(self.voltage) >= self.max_voltage * (1.0 - 1e-12)))

    def prefix(self, duration: float) -> Episode:
        """The first ``duration`` seconds of this episode (a run's prefix is the shorter run)."""
        n = int(round(duration / (self.t[1] - self.t[0])))
        if n > len(self.voltage):
            raise ValueError(f"episode lasts {self.t[-1]:g} s, shorter than the requested {duration:g} s")
        return Episode(self.experiment, self.t[: n + 1], self.g[: n + 1], self.x[: n + 1], self.xd[: n + 1], self.dx[: n + 1],
                       self.dxd[: n + 1], self.torque[: n + 1], self.voltage[:n], self.w_norms[:n],
                       self.eps_hat_norms[:n], self.eps[:n], self.max_voltage, self.termination_reason,
                       self.nonfinite_actions)  # fmt: skip


def run_experiment(exp: Experiment, progress: Callable[[int], None] | None = None) -> Episode:
    """Simulate ``exp`` once (deterministic: the scenarios have no noise); ``progress(n)`` after every n steps."""
    env = load_scenario(exp.scenario).make(duration=exp.duration, **exp.env)
    try:
        model = env.unwrapped.nominal_model
        policy = make_baseline(exp.baseline, model, **exp.controller)
        obs, _ = env.reset(seed=0)
        n = int(round(exp.duration / model.dt))
        rows = {key: np.full((n + 1, 2), np.nan) for key in ("x", "xd", "dx", "dxd", "torque")}
        g = np.full((n + 1, 5), np.nan)
        voltage, eps = np.full((n, 2), np.nan), np.full((n, 2), np.nan)
        w_norms, eps_hat_norms = np.full((n, 3), np.nan), np.full((n, 3), np.nan)
        keys = {"x": "ee_pos", "xd": "target_pos", "dx": "ee_vel", "dxd": "target_vel", "torque": "torque"}
        reason, k = None, 0
        for key, obs_key in keys.items():
            rows[key][0] = obs[obs_key]
        g[0, :3], g[0, 3:] = obs["base_pose"], obs["joint_pos"]
        while k < n:
            action, _ = policy.predict(obs)
            obs, _, terminated, truncated, info = env.step(action)
            voltage[k] = info["voltage"]
            if isinstance(policy, DSCController):
                w_norms[k], eps_hat_norms[k], eps[k] = policy.w_norms[0], policy.eps_hat_norms[0], policy.eps[0]
            k += 1
            for key, obs_key in keys.items():
                rows[key][k] = obs[obs_key]
            g[k, :3], g[k, 3:] = obs["base_pose"], obs["joint_pos"]
            if progress is not None and k % 100 == 0:
                progress(100)
            if terminated or truncated:
                reason = info["termination_reason"]
                break
        if progress is not None and k % 100:
            progress(k % 100)
        m = k  # steps actually taken (fewer if the episode terminated)
        return Episode(exp, np.arange(m + 1) * model.dt, g[: m + 1], *(rows[key][: m + 1] for key in keys), voltage[:m],
                       w_norms[:m], eps_hat_norms[:m], eps[:m], model.max_voltage, reason,
                       policy.nonfinite_actions)  # fmt: skip
    finally:
        env.close()


# ----------------------------------------------------------------------------------------------
# Numbers


def integral(t: np.ndarray, values: np.ndarray, t0: float = 0.0, tf: float = math.inf) -> float:
    """Trapezoidal ``int_{t0}^{tf} values dt`` over the samples with ``t0 <= t <= tf``."""
    mask = (t >= t0 - 1e-9) & (t <= tf + 1e-9)
    tt, vv = t[mask], values[mask]
    return float(np.sum(0.5 * (vv[1:] + vv[:-1]) * np.diff(tt))) if len(tt) > 1 else 0.0


def windowed(t: np.ndarray, values: np.ndarray, window: float) -> list[tuple[float, float, float]]:
    """``(t0, tf, int_{t0}^{tf} values dt)`` over successive windows of ``window`` seconds."""
    edges = np.arange(0.0, t[-1] + 1e-9, window)
    return [(float(a), float(a + window), integral(t, values, a, a + window)) for a in edges if a + window <= t[-1] + 1e-9]


def p_pos(ep: Episode, t0: float = 0.0, tf: float = math.inf) -> float:
    """Position performance index ``int ||x - x_d|| dt`` (m s) over ``[t0, tf]`` (Section 5.2)."""
    return integral(ep.t, ep.error_norm, t0, tf)


def p_velo(ep: Episode, t0: float = 0.0, tf: float = math.inf) -> float:
    """Velocity performance index ``int ||dx - dx_d|| dt`` (m) over ``[t0, tf]`` (Section 5.2)."""
    return integral(ep.t, ep.velocity_error_norm, t0, tf)


def settling_time(ep: Episode, tolerance: float = SETTLING_TOLERANCE) -> float | None:
    """First time (s) after which ``||x - x_d||`` stays below ``tolerance`` (m); None if never."""
    above = np.nonzero(ep.error_norm >= tolerance)[0]
    if len(above) == 0:
        return 0.0
    if above[-1] == len(ep.t) - 1:
        return None
    return float(ep.t[above[-1] + 1])


def tracking_summary(ep: Episode, tail: float = 10.0) -> dict[str, Any]:
    """Headline numbers of one run; ``tail`` (s) is the final stretch for the steady-state figures."""
    t_end = float(ep.t[-1])
    tail_mask = ep.t >= t_end - tail - 1e-9
    err = ep.error_norm
    return {
        "duration_s": t_end,
        "termination": ep.termination_reason,
        "final_error_m": float(err[-1]),
        "tail_max_error_m": float(err[tail_mask].max()),
        "tail_rms_error_m": float(np.sqrt(np.mean(err[tail_mask] ** 2))),
        "p_pos_total_ms": p_pos(ep),
        "settling_time_s": settling_time(ep),
        "peak_voltage_V": float(np.abs(ep.voltage).max()),
        "clipped": ep.clipped,
        "peak_torque_Nm": float(np.abs(ep.torque).max()),
        "nonfinite_actions": ep.nonfinite_actions,
    }


def summarize(episodes: dict[str, Episode], duration: float, window: float) -> dict[str, Any]:
    """The numbers of every figure, as a JSON-ready dict."""
    dsc_short = episodes["dsc"].prefix(min(duration, float(episodes["dsc"].t[-1])))
    runs = {key: tracking_summary(ep) for key, ep in episodes.items()}
    runs["dsc@duration"] = tracking_summary(dsc_short)
    disturbed, clean = episodes["disturbed"], dsc_short
    t_cmp = min(float(disturbed.t[-1]), float(clean.t[-1]))
    steady0 = min(10.0, t_cmp / 3)
    improved, conventional = episodes["dsc"], episodes["conventional"]
    long_t = min(float(improved.t[-1]), float(conventional.t[-1]))
    win = lambda ep, fn: windowed(ep.t, fn(ep), window)  # noqa: E731
    tail = dsc_short.t[:-1] >= dsc_short.t[-1] - 10.0 - 1e-9  # steps acting in the last 10 s
    return {
        "duration_s": duration,
        "long_duration_s": long_t,
        "window_s": window,
        "runs": runs,
        "fig6": {
            "peak_voltage_V": np.abs(dsc_short.voltage).max(axis=0).tolist(),
            "peak_torque_Nm": np.abs(dsc_short.torque).max(axis=0).tolist(),
            "tail_peak_voltage_V": np.abs(dsc_short.voltage[tail]).max(axis=0).tolist(),
        },
        "fig7": {
            "final_w_norms": dsc_short.w_norms[-1].tolist(),
            "max_w_norms": np.nanmax(dsc_short.w_norms, axis=0).tolist(),
            "final_eps_hat_norms": dsc_short.eps_hat_norms[-1].tolist(),
            "max_eps_hat_norms": np.nanmax(dsc_short.eps_hat_norms, axis=0).tolist(),
        },
        "disturbance": {
            "steady_from_s": steady0,
            "p_pos_steady_clean_ms": p_pos(clean, steady0, t_cmp),
            "p_pos_steady_disturbed_ms": p_pos(disturbed, steady0, t_cmp),
            "max_error_steady_clean_m": float(clean.error_norm[clean.t >= steady0].max()),
            "max_error_steady_disturbed_m": float(disturbed.error_norm[disturbed.t >= steady0].max()),
            "p_pos_total_clean_ms": p_pos(clean, 0.0, t_cmp),
            "p_pos_total_disturbed_ms": p_pos(disturbed, 0.0, t_cmp),
        },
        "fig8": {
            f"{k1:g}": {
                "settling_time_s": settling_time(episodes[f"k1={k1:g}"]),
                "p_pos_first_5s_ms": p_pos(episodes[f"k1={k1:g}"], 0.0, 5.0),
                "p_pos_total_ms": p_pos(episodes[f"k1={k1:g}"]),
                "error_at_2s_m": float(np.interp(2.0, episodes[f"k1={k1:g}"].t, episodes[f"k1={k1:g}"].error_norm)),
                "peak_voltage_V": float(np.abs(episodes[f"k1={k1:g}"].voltage).max()),
                "clipped": episodes[f"k1={k1:g}"].clipped,
            }
            for k1 in K1_VALUES
        },
        "fig9_p_pos": {"improved": win(improved.prefix(long_t), lambda e: e.error_norm),
                       "conventional": win(conventional.prefix(long_t), lambda e: e.error_norm)},
        "fig10_p_velo": {"improved": win(improved.prefix(long_t), lambda e: e.velocity_error_norm),
                         "conventional": win(conventional.prefix(long_t), lambda e: e.velocity_error_norm)},
        "remark4": {
            "final_eps_s": float(improved.eps[-1, 0]),
            "tail_max_error_m": runs["dsc"]["tail_max_error_m"],
            "peak_voltage_after_transient_V": float(np.abs(improved.voltage[improved.t[:-1] >= 10.0]).max(initial=0.0)),
            "all_finite": bool(np.all(np.isfinite(improved.voltage)) and improved.nonfinite_actions == 0),
        },
    }  # fmt: skip


# ----------------------------------------------------------------------------------------------
# Figures


def _save(fig: Any, path: Path) -> None:
    import matplotlib.pyplot as plt

    atomic_write(path, lambda tmp: fig.savefig(tmp, format="png", dpi=120))
    plt.close(fig)


def _tracking_figure(ep: Episode, title: str, reference: Episode | None = None):
    """(a) the x-y path against the desired circle, (b) the x and y errors (Figures 3-5);
    with a ``reference`` run, (c) both error norms on a log scale (the millimetres that (b) hides)."""
    import matplotlib.pyplot as plt

    panels = 2 if reference is None else 3
    fig, axes = plt.subplots(1, panels, figsize=(5.5 * panels, 4.4))
    ax_xy, ax_e = axes[0], axes[1]
    ax_xy.plot(ep.xd[:, 0], ep.xd[:, 1], "k--", lw=1.2, label="desired $x_d$")
    ax_xy.plot(ep.x[:, 0], ep.x[:, 1], "C0", lw=1.0, label="end-effector $x$")
    ax_xy.plot(*ep.x[0], "C0o", ms=5)
    ax_xy.set(xlabel="x (m)", ylabel="y (m)", title="(a) trajectory in the x-y plane", aspect="equal")
    ax_xy.legend(loc="best", fontsize=8)
    e = ep.error
    ax_e.plot(ep.t, e[:, 0], "C0", lw=1.0, label="$x - x_d$")
    ax_e.plot(ep.t, e[:, 1], "C3", lw=1.0, label="$y - y_d$")
    ax_e.set(xlabel="t (s)", ylabel="error (m)", title="(b) tracking errors")
    ax_e.axhline(0.0, color="0.6", lw=0.6)
    ax_e.legend(loc="best", fontsize=8)
    if reference is not None:
        ax_n = axes[2]
        ax_n.semilogy(reference.t, np.maximum(reference.error_norm, 1e-6), "0.5", lw=0.9, label="no disturbance")
        ax_n.semilogy(ep.t, np.maximum(ep.error_norm, 1e-6), "C0", lw=0.9, label="with disturbance")
        ax_n.set(xlabel="t (s)", ylabel=r"$\|x - x_d\|$ (m)", title="(c) error norms")
        ax_n.legend(loc="best", fontsize=8)
    fig.suptitle(title)
    fig.tight_layout()
    return fig


def _fig6(ep: Episode):
    import matplotlib.pyplot as plt

    fig, (ax_u, ax_tau) = plt.subplots(2, 1, figsize=(9, 5.6), sharex=True)
    for i in range(2):
        ax_u.plot(ep.t[:-1], ep.voltage[:, i], f"C{i}", lw=0.9, label=f"$u_{i + 1}$")
        ax_tau.plot(ep.t, ep.torque[:, i], f"C{i}", lw=0.9, label=rf"$\tau_{i + 1}$")
    ax_u.set(ylabel="armature voltage (V)", title="Fig. 6: actuator input voltage and torque, improved DSC")
    ax_tau.set(xlabel="t (s)", ylabel="torque (N m)")
    for ax in (ax_u, ax_tau):
        ax.legend(loc="upper right", fontsize=8)
    fig.tight_layout()
    return fig


def _fig7(ep: Episode):
    import matplotlib.pyplot as plt

    fig, (ax_w, ax_e) = plt.subplots(2, 1, figsize=(9, 5.6), sharex=True)
    for i in range(3):
        ax_w.plot(ep.t[1:], ep.w_norms[:, i], f"C{i}", lw=0.9, label=rf"$\|\hat W_{i + 1}\|_F$")
        ax_e.plot(ep.t[1:], ep.eps_hat_norms[:, i], f"C{i}", lw=0.9, label=rf"$\|\hat\epsilon_{i + 1}\|$")
    ax_w.set(title=r"Fig. 7: (a) norms of $\hat W_i$, (b) norms of $\hat\epsilon_i$", ylabel="(a)")
    ax_e.set(xlabel="t (s)", ylabel="(b)")
    for ax in (ax_w, ax_e):
        ax.legend(loc="upper right", fontsize=8)
    fig.tight_layout()
    return fig


def _fig8(eps: Sequence[Episode]):
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(3, 1, figsize=(9, 7.5), sharex=True)
    for i, ep in enumerate(eps):
        label = ep.experiment.label
        axes[0].plot(ep.t, ep.error[:, 0], f"C{i}", lw=0.9, label=label)
        axes[1].plot(ep.t, ep.error[:, 1], f"C{i}", lw=0.9, label=label)
        axes[2].semilogy(ep.t, np.maximum(ep.error_norm, 1e-6), f"C{i}", lw=0.9, label=label)
    axes[0].set(ylabel="$x - x_d$ (m)", title="Fig. 8: tracking errors under different controller gains")
    axes[1].set(ylabel="$y - y_d$ (m)")
    axes[2].set(ylabel=r"$\|x - x_d\|$ (m)", xlabel="t (s)")
    axes[2].axhline(SETTLING_TOLERANCE, color="0.6", lw=0.6, ls="--")
    axes[0].legend(loc="upper right", fontsize=8)
    fig.tight_layout()
    return fig


def _window_figure(rows: dict[str, list], title: str, ylabel: str):
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(9, 4.4))
    width = 0.4
    for j, (name, color) in enumerate((("improved", "C0"), ("conventional", "C3"))):
        values = [r[2] for r in rows[name]]
        centers = np.arange(len(values)) + (j - 0.5) * width
        ax.bar(centers, values, width, color=color, label=f"{name} DSC")
    ax.set_yscale("log")
    ax.set_xticks(np.arange(len(rows["improved"])), [f"{a:g}-{b:g}" for a, b, _ in rows["improved"]], fontsize=8)
    ax.set(xlabel="window (s)", ylabel=ylabel, title=title)
    ax.legend(fontsize=8)
    fig.tight_layout()
    return fig


FIGURES = {
    "fig3_no_nn.png": "Fig. 3: x-y trajectory and tracking errors without the neural compensators",
    "fig4_dsc.png": "Fig. 4: with the neural compensators (improved DSC)",
    "fig5_disturbed.png": "Fig. 5: with the compensators and the voltage disturbance (1.5 e^-2t, 0.3 cos t) V",
    "fig6_voltage_torque.png": "Fig. 6: armature voltages and motor torques",
    "fig7_nn_norms.png": "Fig. 7: norms of W_i and eps_hat_i",
    "fig8_k1.png": "Fig. 8: tracking errors for k1 = 0.5, 1, 3 (k2 = 3)",
    "fig9_p_pos.png": "Fig. 9: windowed position index p_pos, improved vs conventional DSC",
    "fig10_p_velo.png": "Fig. 10: windowed velocity index p_velo, improved vs conventional DSC",
}


def write_figures(episodes: dict[str, Episode], numbers: dict[str, Any], out: Path, duration: float) -> list[Path]:
    """Render Figures 3-10 into ``out``; returns the paths written."""
    import matplotlib

    matplotlib.use("Agg")
    dsc_short = episodes["dsc"].prefix(min(duration, float(episodes["dsc"].t[-1])))
    figures = {
        "fig3_no_nn.png": _tracking_figure(episodes["no-nn"], "Fig. 3: without neural network compensators"),
        "fig4_dsc.png": _tracking_figure(dsc_short, "Fig. 4: with neural network compensators"),
        "fig5_disturbed.png": _tracking_figure(episodes["disturbed"], "Fig. 5: with compensators and voltage disturbance",
                                               dsc_short),
        "fig6_voltage_torque.png": _fig6(dsc_short),
        "fig7_nn_norms.png": _fig7(dsc_short),
        "fig8_k1.png": _fig8([episodes[f"k1={k1:g}"] for k1 in K1_VALUES]),
        "fig9_p_pos.png": _window_figure(numbers["fig9_p_pos"], "Fig. 9: position tracking performance $p_{pos}$",
                                         r"$\int\|x - x_d\|dt$ (m s)"),
        "fig10_p_velo.png": _window_figure(numbers["fig10_p_velo"], "Fig. 10: velocity tracking performance $p_{velo}$",
                                           r"$\int\|\dot x - \dot x_d\|dt$ (m)"),
    }  # fmt: skip
    paths = []
    for name, fig in figures.items():
        _save(fig, out / name)
        paths.append(out / name)
    return paths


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
        lines.append(f"| {i + 1} | {_fmt(f7['max_w_norms'][i])} | {_fmt(f7['final_w_norms'][i])} | "
                     f"{_fmt(f7['max_eps_hat_norms'][i])} | {_fmt(f7['final_eps_hat_norms'][i])} |")  # fmt: skip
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
        lines.append(f"| {k1} | {_fmt(r['settling_time_s'])} | {_fmt(r['error_at_2s_m'])} | {_fmt(r['p_pos_first_5s_ms'])} | "
                     f"{_fmt(r['p_pos_total_ms'])} | {_fmt(r['peak_voltage_V'])} | {_fmt(r['clipped'])} |")  # fmt: skip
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
# The command


def reproduce(out: Path, duration: float = 30.0, long_duration: float = 120.0, window: float = 10.0,
              progress: bool = True) -> dict[str, Any]:  # fmt: skip
    """Run every experiment, write the figures, ``report.md`` and ``results.json`` into ``out``."""
    if not window > 0:
        raise ValueError(f"window must be positive, got {window!r}")
    try:
        import matplotlib  # noqa: F401
    except ImportError as err:  # pragma: no cover - depends on the install
        raise SystemExit("ffarm reproduce needs matplotlib: pip install 'ffarm[render]'") from err
    experiments = paper_experiments(duration, long_duration)
    out.mkdir(parents=True, exist_ok=True)
    bar = _progress_bar(sum(e.steps for e in experiments.values()), progress)
    episodes = {}
    try:
        for key, exp in experiments.items():
            bar.set_description(key)
            episodes[key] = run_experiment(exp, bar.update)
    finally:
        bar.close()
    numbers = summarize(episodes, duration, window)
    write_figures(episodes, numbers, out, duration)
    atomic_write(out / "results.json", lambda tmp: tmp.write_text(json.dumps(numbers, indent=2) + "\n"))
    atomic_write(out / "report.md", lambda tmp: tmp.write_text(report_markdown(numbers, experiments)))
    return numbers


class _NoBar:
    def __init__(self, total: int) -> None:
        self.total = total

    def update(self, n: int) -> None:
        pass

    def set_description(self, text: str) -> None:
        pass

    def close(self) -> None:
        pass


def _progress_bar(total: int, enabled: bool) -> Any:
    if not enabled:
        return _NoBar(total)
    try:
        from tqdm import tqdm
    except ImportError:  # tqdm is optional: run silently without it
        return _NoBar(total)
    return tqdm(total=total, unit="step", unit_scale=True, dynamic_ncols=True)


def _positive(text: str) -> float:
    value = float(text)
    if not (math.isfinite(value) and value > 0):
        raise argparse.ArgumentTypeError(f"must be a positive number, got {text!r}")
    return value


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", type=Path, default=Path("results/reproduce"), help="output folder (default: results/reproduce)")
    parser.add_argument("--duration", type=_positive, default=30.0, help="length of the Figure 3-8 runs in s (default: 30)")
    parser.add_argument("--long-duration", type=_positive, default=120.0,
                        help="length of the improved/conventional runs of Figures 9-10 in s (default: 120)")
    parser.add_argument("--window", type=_positive, default=10.0, help="window of the p_pos/p_velo indices in s (default: 10)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")


def run(args: argparse.Namespace) -> int:
    numbers = reproduce(args.out, args.duration, args.long_duration, args.window, progress=not args.no_progress)
    r = numbers["runs"]["dsc@duration"]
    print(f"wrote {len(FIGURES)} figures, report.md and results.json to {args.out}")
    print(f"improved DSC: peak {r['peak_voltage_V']:.1f} V, final error {r['final_error_m']:.2e} m")
    return 0
