"""The joint servo's step and frequency response, measured on the PyBullet plant.

Each measurement builds a :class:`~sim_backend.world.physics.SawyerWorld` at Sawyer's neutral pose with
nobody on the handle, commands a velocity on one joint (the others held at zero) and records the
joint's true velocity (rad/s). The frequency response comes from sine sweeps: at each frequency the
response over whole periods, after the transient, is fitted with a sine of the command's frequency
(least squares), giving gain and phase; the −3 dB bandwidth is where the gain crosses 1/√2
(interpolated in log frequency).

``python -m sim_backend.experiments.plant_response --out docs/figures/plant_response.png [--json FILE]
[--plant realistic|ideal|FILE]`` measures every joint and draws the step responses and the Bode
magnitude and phase.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from sim_backend.world.physics import SawyerWorld, WorldConfig, load_plant

DEFAULT_FREQUENCIES_HZ: tuple[float, ...] = (1.0, 2.0, 4.0, 7.0, 10.0, 14.0, 18.0, 22.0, 26.0, 30.0, 35.0, 40.0,
                                             50.0, 65.0, 80.0)
"""Sweep frequencies (Hz)."""


def _quiet(config: WorldConfig) -> WorldConfig:
    """The plant without the velocity-reference disturbances (they are not the servo's response)."""
    return replace(config, velocity_loop=replace(config.velocity_loop, noise_rad_s=0.0, stiction_rad_s=0.0,
                                                 bias_rad_s=(0.0,) * 7))


def step_response(config: WorldConfig, joint: int, amplitude_rad_s: float = 0.1,
                  duration_s: float = 0.15) -> tuple[np.ndarray, np.ndarray]:
    """(t in s, true joint velocity in rad/s) after a velocity step of ``amplitude_rad_s`` on ``joint`` at t = 0."""
    w = SawyerWorld(_quiet(config))
    try:
        cmd = np.zeros(7)
        cmd[joint] = amplitude_rad_s
        w.set_command(cmd)
        n = int(round(duration_s / w.dt))
        t, v = np.empty(n + 1), np.empty(n + 1)
        t[0], v[0] = 0.0, w.dq_true[joint]
        for k in range(1, n + 1):
            w.step()
            t[k], v[k] = w.time_s, w.dq_true[joint]
        return t, v
    finally:
        w.close()


@dataclass(frozen=True)
class FrequencyResponse:
    """Gain (1) and phase (deg) of a joint's velocity over its command at each frequency (Hz)."""

    joint: int
    frequencies_hz: np.ndarray
    gain: np.ndarray
    phase_deg: np.ndarray

    @property
    def bandwidth_hz(self) -> float:
        """The −3 dB frequency (Hz), interpolated in log frequency; NaN if the gain never falls that low."""
        return crossing_hz(self.frequencies_hz, self.gain, 1.0 / math.sqrt(2.0))

    @property
    def peak_gain(self) -> float:
        """Largest gain over the sweep (resonance or overshoot shows as > 1)."""
        return float(np.max(self.gain))


def crossing_hz(freqs: np.ndarray, gain: np.ndarray, level: float) -> float:
    """The first frequency where ``gain`` falls below ``level``, log-interpolated between the sweep's points."""
    for i in range(1, len(freqs)):
        if gain[i] < level <= gain[i - 1]:
            a = (gain[i - 1] - level) / (gain[i - 1] - gain[i])
            return float(math.exp(math.log(freqs[i - 1]) + a * (math.log(freqs[i]) - math.log(freqs[i - 1]))))
    return math.nan


def frequency_response(config: WorldConfig, joint: int, frequencies_hz: tuple[float, ...] = DEFAULT_FREQUENCIES_HZ,
                       amplitude_rad_s: float = 0.1, periods: int = 4, min_fit_s: float = 0.2,
                       settle_s: float = 0.1) -> FrequencyResponse:
    """Sine sweep of ``joint``'s velocity command, one frequency after the other on one world: each
    runs ``settle_s`` (at least one period) for the transient, then is fitted over whole periods
    lasting at least ``min_fit_s`` (and ``periods``)."""
    w = SawyerWorld(_quiet(config))
    gains, phases = [], []
    try:
        for f in frequencies_hz:
            period = 1.0 / f
            n_settle = int(round(max(settle_s, period) / w.dt))
            n_periods = max(periods, math.ceil(min_fit_s / period))
            n_fit = int(round(n_periods * period / w.dt))
            t0 = w.time_s
            cmd = np.zeros(7)
            ts, vs = np.empty(n_fit), np.empty(n_fit)
            for k in range(n_settle + n_fit):
                # the command the loop acts on during the next step: the sine at this step's start
                cmd[joint] = amplitude_rad_s * math.sin(2.0 * math.pi * f * (w.time_s - t0))
                w.set_command(cmd)
                w.step()
                if k >= n_settle:
                    ts[k - n_settle], vs[k - n_settle] = w.time_s - t0, w.dq_true[joint]
            # the command fitted against is the held one: a zero-order hold, i.e. half a step late
            arg = 2.0 * math.pi * f * (ts - w.dt)
            basis = np.column_stack([np.sin(arg), np.cos(arg), np.ones_like(ts)])
            (a, b, _), *_ = np.linalg.lstsq(basis, vs, rcond=None)
            gains.append(math.hypot(a, b) / amplitude_rad_s)
            phases.append(math.degrees(math.atan2(b, a)))
            cmd[:] = 0.0
            w.set_command(cmd)
            for _ in range(int(round(0.05 / w.dt))):
                w.step()
    finally:
        w.close()
    return FrequencyResponse(joint, np.asarray(frequencies_hz, float), np.asarray(gains),
                             np.unwrap(np.radians(phases)) * 180.0 / math.pi)


def measure(config: WorldConfig, joints: tuple[int, ...] = tuple(range(7))) -> dict:
    """Step responses and sweeps of ``joints``; a JSON-ready summary with the raw curves."""
    out: dict = {"joints": {}}
    for j in joints:
        t, v = step_response(config, j)
        fr = frequency_response(config, j)
        amp = 0.1
        rise = _first_time(t, v, 0.9 * amp)
        out["joints"][f"right_j{j}"] = {
            "bandwidth_hz": fr.bandwidth_hz, "peak_gain": fr.peak_gain,
            "step_overshoot": float(np.max(v) / amp - 1.0), "step_rise_90_ms": 1e3 * rise,
            "frequencies_hz": fr.frequencies_hz.tolist(), "gain": fr.gain.tolist(), "phase_deg": fr.phase_deg.tolist(),
            "step_t_s": t.tolist(), "step_v_rad_s": v.tolist(),
        }
    return out


def _first_time(t: np.ndarray, v: np.ndarray, level: float) -> float:
    above = np.nonzero(v >= level)[0]
    return float(t[above[0]]) if len(above) else math.nan


def plot(results: dict[str, dict], path: Path, target_hz: float) -> None:
    """Step responses and Bode plots of each plant's joints into one PNG."""
    from bridge.figure_file import save_figure  # first: it picks matplotlib's Agg backend

    import matplotlib.pyplot as plt

    fig, (ax_s, ax_m, ax_p) = plt.subplots(3, 1, figsize=(9, 11))
    styles = {"realistic": "-", "ideal": ":"}
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for plant, doc in results.items():
        for i, (name, r) in enumerate(doc["joints"].items()):
            ls, c = styles.get(plant, "--"), colours[i % len(colours)]
            label = f"{name} ({plant}, {r['bandwidth_hz']:.1f} Hz)"
            ax_s.plot(np.asarray(r["step_t_s"]) * 1e3, np.asarray(r["step_v_rad_s"]) / 0.1, ls, color=c,
                      label=label if plant == "realistic" or len(results) == 1 else None)
            ax_m.semilogx(r["frequencies_hz"], 20 * np.log10(r["gain"]), ls + "o", color=c, ms=3, label=label)
            ax_p.semilogx(r["frequencies_hz"], r["phase_deg"], ls + "o", color=c, ms=3)
    ax_s.set(xlabel="time (ms)", ylabel="joint velocity / step", title="Velocity step response (0.1 rad/s)")
    ax_s.axhline(1.0, color="grey", lw=0.5)
    ax_m.axhline(-3.0, color="grey", lw=0.5)
    ax_m.axvline(target_hz, color="grey", lw=0.5, ls="--")
    ax_m.set(ylabel="gain (dB)", title=f"Frequency response (sine sweeps, 0.1 rad/s; target {target_hz:g} Hz)")
    ax_p.set(xlabel="frequency (Hz)", ylabel="phase (deg)")
    ax_s.legend(fontsize=7, ncol=2)
    ax_m.legend(fontsize=6, ncol=2)
    for ax in (ax_s, ax_m, ax_p):
        ax.grid(True, which="both", lw=0.3)
    path.parent.mkdir(parents=True, exist_ok=True)
    save_figure(fig, path, None, dpi=110)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--plant", action="append", help="plant profile name or TOML file (repeatable; default "
                                                     "realistic and ideal)")
    ap.add_argument("--out", help="write the figure here (PNG)")
    ap.add_argument("--json", help="write the measured figures here")
    args = ap.parse_args(argv)
    plants = args.plant or ["realistic", "ideal"]
    results = {}
    for name in plants:
        config = load_plant(name)
        results[Path(name).stem] = doc = measure(config)
        for joint, r in doc["joints"].items():
            print(f"{Path(name).stem:<10} {joint}: −3 dB {r['bandwidth_hz']:5.1f} Hz, peak gain {r['peak_gain']:.2f}, "
                  f"step overshoot {100 * r['step_overshoot']:4.0f} %, 90 % rise {r['step_rise_90_ms']:.1f} ms")
    if args.out:
        plot(results, Path(args.out), load_plant(plants[0]).velocity_loop.bandwidth_hz)
        print(f"wrote {args.out}")
    if args.json:
        summary = {p: {j: {k: v for k, v in r.items() if not isinstance(v, list)} for j, r in d["joints"].items()}
                   for p, d in results.items()}
        Path(args.json).write_text(json.dumps(summary, indent=2) + "\n")
        print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
