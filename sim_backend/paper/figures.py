"""Figures like the paper's Figs. 4, 5 and 6 from the DC-motor traces (PNG, via matplotlib's Agg)."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402  (the backend must be chosen first)

from bridge.figure_file import save_figure  # noqa: E402
from sim_backend.paper.dc_motor import Trace  # noqa: E402

E_MAX = 2.0
COLORS = {"fsg_high": "tab:red", "fsg_low": "tab:orange", "asg": "tab:blue", "conventional": "tab:purple", "one_side": "tab:green"}


DPI = 110
"""The figures' resolution (dots per inch)."""


def _band(ax) -> None:
    for y in (E_MAX, -E_MAX):
        ax.axhline(y, color="k", lw=0.8, ls="--")


def figure4(traces: dict[str, Trace], path: Path) -> Path:
    """Error and switching gain of FSG high, FSG low and ASG (paper Fig. 4)."""
    fig, (ax_e, ax_g, ax_r) = plt.subplots(3, 1, figsize=(9, 8), sharex=True)
    for name in ("fsg_high", "fsg_low", "asg"):
        tr = traces[name]
        ax_e.plot(tr.t, tr.error, color=COLORS[name], lw=0.9, label=tr.case.label)
        ax_g.plot(tr.t, tr.gain, color=COLORS[name], lw=1.2, label=tr.case.label)
    _band(ax_e)
    ax_e.set_ylabel("error e (deg/s)")
    ax_e.set_ylim(-8, 8)
    ax_e.legend(loc="upper right", fontsize=8)
    ax_g.set_ylabel("switching gain u⁺ (V)")
    tr = traces["asg"]
    ax_r.plot(tr.t, tr.omega_ref, "k--", lw=1, label="ω_ref")
    ax_r.plot(tr.t, tr.omega, color=COLORS["asg"], lw=0.9, label="ω (ASG)")
    ax_r.set_ylabel("speed (deg/s)")
    ax_r.set_xlabel("time (s)")
    ax_r.legend(loc="upper right", fontsize=8)
    return save_figure(fig, path, "One-side SMC of a DC motor: FSG vs ASG (cf. paper Fig. 4)", DPI)


def figure5(traces: dict[str, Trace], path: Path) -> Path:
    """σ and φ, pos(φ) and u for each switching-gain method (paper Fig. 5 a–c), and a φ detail (d)."""
    names = ("fsg_high", "fsg_low", "asg")
    fig, axes = plt.subplots(3, 4, figsize=(15, 8), sharex="col")
    for col, name in enumerate(names):
        tr = traces[name]
        ax = axes[0, col]
        ax.plot(tr.t, tr.phi, color="navy", lw=0.6, label="φ")
        ax.plot(tr.t, tr.sigma, color="c", lw=1.0, label="σ")
        ax.axhline(0, color="k", lw=0.6)
        ax.set_ylim(-6, 4)
        ax.set_title(tr.case.label, fontsize=9)
        ax.legend(loc="lower right", fontsize=7)
        axes[1, col].plot(tr.t, tr.active, color="k", lw=0.5)
        axes[1, col].set_ylim(-0.1, 1.1)
        axes[2, col].plot(tr.t, tr.u, color=COLORS[name], lw=0.5)
        axes[2, col].set_xlabel("time (s)")
    axes[0, 0].set_ylabel("σ, φ (deg/s)")
    axes[1, 0].set_ylabel("pos(φ)")
    axes[2, 0].set_ylabel("u (V)")
    # (d): a zoom on φ around a sliding phase, all three methods.
    t0, t1 = 0.40, 0.46
    ax = axes[0, 3]
    for name in names:
        tr = traces[name]
        sel = (tr.t >= t0) & (tr.t <= t1)
        ax.plot(tr.t[sel], tr.phi[sel], color=COLORS[name], lw=0.8, label=name)
    ax.axhline(0, color="k", lw=0.6)
    ax.set_ylim(-0.6, 0.6)
    ax.set_title("φ detail", fontsize=9)
    ax.legend(fontsize=7)
    for r in (1, 2):
        axes[r, 3].axis("off")
    return save_figure(fig, path, "Constraint functions, commutation and control (cf. paper Fig. 5)", DPI)


def figure6(traces: dict[str, Trace], path: Path) -> Path:
    """Conventional vs one-side SMC (paper Fig. 6)."""
    conv, one = traces["conventional"], traces["one_side"]
    fig, axes = plt.subplots(5, 1, figsize=(9, 11), sharex=True)
    axes[0].plot(conv.t, conv.error, color=COLORS["conventional"], lw=0.8, label="conventional")
    axes[0].plot(one.t, one.error, color=COLORS["one_side"], lw=0.8, label="one-side")
    _band(axes[0])
    axes[0].set_ylim(-6, 6)
    axes[0].set_ylabel("error (deg/s)")
    axes[0].legend(fontsize=8, loc="upper right")
    axes[1].plot(conv.t, conv.u, color=COLORS["conventional"], lw=0.3)
    axes[1].set_ylabel("u conventional (V)")
    axes[2].plot(one.t, one.u, color=COLORS["one_side"], lw=0.5)
    axes[2].set_ylabel("u one-side (V)")
    axes[3].plot(one.t, one.phi, color="navy", lw=1.6, label="φ")
    axes[3].plot(one.t, one.sigma, color="c", lw=0.8, label="σ")
    axes[3].axhline(0, color="k", lw=0.6)
    axes[3].set_ylim(-6, 2)
    axes[3].set_ylabel("one-side σ, φ (deg/s)")
    axes[3].legend(fontsize=8, loc="lower right")
    axes[4].plot(one.t, one.omega_ref, "k", lw=1)
    axes[4].set_ylabel("ω_ref (deg/s)")
    axes[4].set_xlabel("time (s)")
    return save_figure(fig, path, "Conventional vs one-side SMC (cf. paper Fig. 6)", DPI)


def write_figures(traces: dict[str, Trace], out_dir: Path) -> list[Path]:
    """Write fig4.png, fig5.png and fig6.png into ``out_dir`` (created if needed)."""
    out_dir.mkdir(parents=True, exist_ok=True)
    return [
        figure4(traces, out_dir / "fig4.png"),
        figure5(traces, out_dir / "fig5.png"),
        figure6(traces, out_dir / "fig6.png"),
    ]
