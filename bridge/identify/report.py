"""What ``cotrans identify`` writes: the JSON of every figure with how and when it was measured, and
a controller-profile fragment (the ``[tool]`` load, with the other figures as comments), each value
with its provenance (measured when, how, ± what). ``cotrans tune`` reads the JSON."""

from __future__ import annotations

import datetime as _dt
import json
import math
from typing import Any

FORMAT = "cotrans-identify/1"
"""The JSON's ``format``: what ``cotrans tune`` expects."""


def document(results: dict, robot: str, source: str, options: dict[str, Any]) -> dict:
    """The JSON document: the results of :func:`bridge.identify.procedure.run_identify` with when, where
    (``source``: how the cell was reached) and with which options."""
    return {"format": FORMAT, "measured_at": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
            "robot": robot, "source": source, "options": options, **results}


def dumps(doc: dict) -> str:
    def clean(x: Any) -> Any:
        if isinstance(x, float) and not math.isfinite(x):
            return None
        if isinstance(x, dict):
            return {k: clean(v) for k, v in x.items()}
        if isinstance(x, (list, tuple)):
            return [clean(v) for v in x]
        return x

    return json.dumps(clean(doc), indent=1)


def _vec(v: Any, fmt: str = "{:.4g}") -> str:
    return "[" + ", ".join(fmt.format(x) for x in v) + "]"


def profile_fragment(doc: dict) -> str:
    """A TOML fragment for a controller profile: ``[tool]``'s measured load; the loop and sensor
    figures as comments (they are not profile fields: ``cotrans tune`` turns them into some)."""
    when = doc.get("measured_at", "?")
    lines = [f"# Measured by cotrans identify on {doc.get('robot', '?')} ({doc.get('source', '?')}) at {when}."]
    loop = doc.get("velocity_loop")
    if loop:
        lines.append(f"# Robot velocity loop: f_RC = {loop['f_rc_hz']:.1f} Hz (median over the joints; {loop['method']}).")
        for name, j in loop["joints"].items():
            bound = "≥ " if j["above_sweep"] else ""
            lines.append(f"#   {name}: {bound}{j['bandwidth_hz']:.1f} ± {j['bandwidth_sd_hz']:.1f} Hz, "
                         f"delay {1e3 * j['delay_s']:.1f} ms, peak gain {j['peak_gain']:.2f}")
        for name, why in loop.get("not_measured", {}).items():
            lines.append(f"#   {name}: not measured, {why}")
    sensor = doc.get("sensor")
    if sensor:
        lines.append(f"# Sensor, still for {sensor['duration_s']:.0f} s ({sensor['samples']} wrenches): noise (sd) "
                     f"{_vec(sensor['noise'])}, white part {_vec(sensor['white_noise'])} N/N·m; drift "
                     f"{_vec(sensor['drift_per_10min'])} ± {_vec(sensor['drift_sd_per_10min'])} per 10 min.")
    load = doc.get("load")
    if load:
        lines += [
            "",
            "[tool]",
            f"# mass: {load['mass_kg']:.4f} ± {load['mass_sd_kg']:.4f} kg, from {load['postures']} still postures "
            f"({load['method']}); residual {load['residual_rms'][0]:.3f} N, {load['residual_rms'][1]:.4f} N·m",
            f"load_mass_kg = {load['mass_kg']:.4f}",
            f"# centre of mass (tool frame): ± {_vec(load['com_sd_m'], '{:.4f}')} m; sensor bias at the first posture "
            f"{_vec(load['bias'])} N/N·m",
            f"load_com_m = {_vec(load['com_m'], '{:.4f}')}",
        ]
    return "\n".join(lines) + "\n"
