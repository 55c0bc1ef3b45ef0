"""The analogues of the paper's Figures 3-10, drawn with matplotlib from the runs of
:mod:`ffarm.paper.experiments` and the numbers of :func:`ffarm.paper.report.summarize`.

matplotlib is the ``render`` extra; it is imported only when a figure is drawn (with the
non-interactive Agg backend), so the rest of :mod:`ffarm.paper` works without it.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ffarm.evaluation.metrics import SETTLING_TOLERANCE
from ffarm.files import atomic_write
from ffarm.paper.experiments import K1_VALUES, ExperimentRun, dsc_run


def _save(fig: Any, path: Path) -> None:
    import matplotlib.pyplot as plt

    atomic_write(path, lambda tmp: fig.savefig(tmp, format="png", dpi=120))
    plt.close(fig)


def _tracking_figure(ep: ExperimentRun, title: str, reference: ExperimentRun | None = None):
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


def _fig6(ep: ExperimentRun):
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


def _fig7(ep: ExperimentRun):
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


def _fig8(runs: Sequence[ExperimentRun]):
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(3, 1, figsize=(9, 7.5), sharex=True)
    for i, ep in enumerate(runs):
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


def write_figures(runs: dict[str, ExperimentRun], numbers: dict[str, Any], out: Path, duration: float) -> list[Path]:
    """Render Figures 3-10 into ``out``; returns the paths written."""
    import matplotlib

    matplotlib.use("Agg")
    dsc_short = dsc_run(runs, duration)
    figures = {
        "fig3_no_nn.png": _tracking_figure(runs["no-nn"], "Fig. 3: without neural network compensators"),
        "fig4_dsc.png": _tracking_figure(dsc_short, "Fig. 4: with neural network compensators"),
        "fig5_disturbed.png": _tracking_figure(
            runs["disturbed"], "Fig. 5: with compensators and voltage disturbance", dsc_short
        ),
        "fig6_voltage_torque.png": _fig6(dsc_short),
        "fig7_nn_norms.png": _fig7(dsc_short),
        "fig8_k1.png": _fig8([runs[f"k1={k1:g}"] for k1 in K1_VALUES]),
        "fig9_p_pos.png": _window_figure(
            numbers["fig9_p_pos"], "Fig. 9: position tracking performance $p_{pos}$", r"$\int\|x - x_d\|dt$ (m s)"
        ),
        "fig10_p_velo.png": _window_figure(
            numbers["fig10_p_velo"],
            "Fig. 10: velocity tracking performance $p_{velo}$",
            r"$\int\|\dot x - \dot x_d\|dt$ (m)",
        ),
    }
    for name, fig in figures.items():
        _save(fig, out / name)
    return [out / name for name in figures]


def require_matplotlib() -> None:
    """Raise ``ImportError`` with the install command if matplotlib (the ``render`` extra) is missing."""
    try:
        import matplotlib  # noqa: F401
    except ImportError as err:  # pragma: no cover - depends on the install
        raise ImportError("the paper's figures need matplotlib: pip install 'ffarm[render]'") from err
