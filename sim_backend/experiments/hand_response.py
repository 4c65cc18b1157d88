"""The hands' net damping Re Z(f), 0–15 Hz, for each named hand: ``docs/figures/hand_impedance.png``.

``python -m sim_backend.experiments.hand_response --out docs/figures/hand_impedance.png`` draws Re Z(f) of each
profile of :data:`sim_backend.world.hand.HAND_PROFILES` along a base axis from the analytical model
(:func:`sim_backend.world.hand_impedance.impedance`), with the Hand driven at the 1 kHz step at a few
frequencies as dots (:func:`~sim_backend.world.hand_impedance.measured_impedance`), and prints a table of
Re Z at key frequencies (N·s/m). Below zero the hand supplies energy at that frequency.
"""

from __future__ import annotations

import argparse
from dataclasses import replace
from pathlib import Path

import numpy as np

from sim_backend.world.hand import HAND_PROFILES, OperatorConfig
from sim_backend.world.hand_impedance import impedance, measured_impedance, passive_below

KEY_FREQUENCIES_HZ = (0.5, 1.0, 1.9, 3.0, 5.0, 8.0, 12.0)
"""Where the table gives Re Z (Hz)."""
CHECK_FREQUENCIES_HZ = (0.5, 1.9, 3.0, 5.0, 8.0, 12.0)
"""Where the figure shows the simulated hand (Hz)."""


def _linear(op: OperatorConfig) -> OperatorConfig:
    return replace(op, tremor_force_n=0.0, tremor_force_fraction=0.0, stiffness_variation=0.0)


def table() -> str:
    """Markdown: Re Z (N·s/m) of each hand at :data:`KEY_FREQUENCIES_HZ`, and its least value over 0–15 Hz."""
    head = "| hand | " + " | ".join(f"{f:g} Hz" for f in KEY_FREQUENCIES_HZ) + " | min over 0–15 Hz |"
    rows = [head, "|" + "---|" * (len(KEY_FREQUENCIES_HZ) + 2)]
    for name in HAND_PROFILES:
        op = OperatorConfig.profile(name)
        re = impedance(op, KEY_FREQUENCIES_HZ).real
        rows.append(f"| `{name}` | " + " | ".join(f"{x:.1f}" for x in re) + f" | {passive_below(op):.1f} |")
    return "\n".join(rows)


def figure(out: Path) -> None:
    """Draw the figure into ``out`` (PNG)."""
    from bridge.figure_file import save_figure  # first: it picks matplotlib's Agg backend

    import matplotlib.pyplot as plt

    f = np.linspace(0.02, 15.0, 750)
    fig, ax = plt.subplots(figsize=(8.0, 4.6))
    for (name, colour) in zip(HAND_PROFILES, ("tab:green", "tab:red", "tab:blue", "tab:orange")):
        op = OperatorConfig.profile(name)
        ax.plot(f, impedance(op, f).real, color=colour, label=name)
        sim = measured_impedance(_linear(op), list(CHECK_FREQUENCIES_HZ), settle_s=2.0)
        ax.plot(CHECK_FREQUENCIES_HZ, sim.real, "o", color=colour, markersize=4)
    ax.axhline(0.0, color="k", linewidth=0.8)
    ax.axhspan(-60.0, 0.0, color="0.92", zorder=0)
    ax.text(14.8, -3.0, "Re Z < 0: the hand supplies energy", ha="right", va="top", fontsize=8)
    ax.set_xlim(0.0, 15.0)
    ax.set_ylim(-50.0, 130.0)
    ax.set_xlabel("frequency (Hz)")
    ax.set_ylabel("Re Z, net damping (N·s/m)")
    ax.set_title("The hand's driving-point net damping along a base axis (lines: model; dots: Hand at 1 kHz)",
                 fontsize=9)
    ax.legend(loc="upper left", fontsize=8)
    ax.grid(alpha=0.3)
    out.parent.mkdir(parents=True, exist_ok=True)
    save_figure(fig, out, None, dpi=110)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--out", type=Path, default=Path("docs/figures/hand_impedance.png"))
    args = parser.parse_args(argv)
    figure(args.out)
    print(table())
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
