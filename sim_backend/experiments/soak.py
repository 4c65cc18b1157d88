"""``cotrans soak``: minutes of continuous guided motion on the full stack, with moderate faults on.

The hand grasps the handle and walks it round a square (15 cm a side at 8 cm/s) until the time is up,
then lets go. Every few seconds this process reads, for each process of the stack, its resident
memory, threads and open file descriptors (sockets among them) from ``/proc``, and the controller's
loop timing from its status. The report compares the start of the motion with its end: memory growth
(target < 20 MB), sockets and threads (no growth), and the drift of the loop's jitter and tick time,
with the share of the CPU the host took meanwhile (a virtual machine's steal time).
"""

from __future__ import annotations

import json
import math
import os
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TextIO

import numpy as np

from contract.host import CpuTimes
from controller.config import profile_as_toml
from sim_backend.experiments.demo import INPUT_TIMEOUT_S, last_json, run_facts, scenario_config
from sim_backend.experiments.results import summarize
from sim_backend.experiments.stack import FullStack, StackError, StackOptions
from sim_backend.world.scenario import load_scenario
from sim_backend.world.truth import TraceSample

MODERATE_FAULTS = ("rdt.loss=0.02,joint_states.loss=0.02,joint_command.loss=0.02,"
                   "joint_states.latency_ms=5,joint_states.jitter_ms=1,joint_command.latency_ms=5,joint_command.jitter_ms=1")
"""The soak's default faults: 2 % loss on every link, 5 ± 1 ms on the robot's links."""
MEMORY_GROWTH_TARGET_MB = 20.0
SAMPLE_EVERY_S = 5.0
WARM_UP_S = 15.0
"""Resource samples before this long into the motion are start-up, not growth."""
SIDE_M = 0.15
SPEED_MPS = 0.08


class SoakError(RuntimeError):
    """The soak could not run to its end; the message names the process and shows its output."""


def soak_scenario(seconds: float) -> str:
    """A scenario (TOML text) of squares walked for about ``seconds`` of motion."""
    square_s = 4 * (SIDE_M / SPEED_MPS + SPEED_MPS / 0.3)  # cruise plus ramps, per side
    laps = max(1, math.ceil(seconds / square_s))
    moves = "".join(
        f'\n[[steps]]\naction = "move"\nby_m = [{dx}, {dy}, 0.0]\nspeed_mps = {SPEED_MPS}\nlabel = "lap {lap + 1}"\n'
        for lap in range(laps) for dx, dy in ((SIDE_M, 0.0), (0.0, SIDE_M), (-SIDE_M, 0.0), (0.0, -SIDE_M)))
    return (f'name = "soak"\ndescription = "{laps} squares of {SIDE_M * 100:g} cm walked at {SPEED_MPS} m/s."\n'
            'payload = false\n\n[controller]\n"level3.u_plus" = 0.01\n\n'
            '[[steps]]\naction = "settle"\nseconds = 30.0\n\n[[steps]]\naction = "grasp"\n'
            + moves + '\n[[steps]]\naction = "release"\n\n[[steps]]\naction = "dwell"\nseconds = 2.0\n')


@dataclass(frozen=True)
class ProcessSample:
    """One reading of one process from /proc."""

    t: float
    """Seconds since the motion began."""
    rss_mb: float
    threads: int
    fds: int
    sockets: int


def read_process(pid: int, t: float) -> ProcessSample | None:
    """Resident memory (MB), threads and descriptors of ``pid``; None if it is gone."""
    try:
        status = Path(f"/proc/{pid}/status").read_text()
        fds = os.listdir(f"/proc/{pid}/fd")
    except (FileNotFoundError, ProcessLookupError):
        return None
    fields = dict(line.split(":", 1) for line in status.splitlines() if ":" in line)
    rss_kb = float(fields["VmRSS"].split()[0])
    sockets = 0
    for fd in fds:
        try:
            sockets += os.readlink(f"/proc/{pid}/fd/{fd}").startswith("socket:")
        except OSError:
            pass  # closed between listdir and readlink
    return ProcessSample(t, rss_kb / 1024.0, int(fields["Threads"]), len(fds), sockets)


def run_soak(minutes: float, out: Path, faults: str = MODERATE_FAULTS, stream: TextIO = sys.stdout,
             input_timeout_s: float = INPUT_TIMEOUT_S) -> dict[str, Any]:
    """Run the soak; write ``soak.json`` into ``out`` and return the report."""
    out.mkdir(parents=True, exist_ok=True)
    path = out / "soak.toml"
    path.write_text(soak_scenario(minutes * 60.0))
    scenario = load_scenario(path)
    config = scenario_config(scenario, input_timeout_s)
    profile_path = out / "profile.toml"
    profile_path.write_text("# controller profile of the soak\n" + profile_as_toml(config))
    stack = FullStack(StackOptions(scenario=str(path), profile_path=profile_path, input_timeout_s=input_timeout_s,
                                   faults=faults, hub="router"))
    samples: dict[str, list[ProcessSample]] = {}
    timing: list[tuple[float, dict]] = []
    t_motion: float | None = None
    cpu_at_motion = CpuTimes.now()
    try:
        stack.start()
        say = stream
        print(f"cotrans soak: {minutes:g} min of guided motion on the full stack; faults {faults or 'none'}",
              file=say, flush=True)
        limit = time.monotonic() + scenario.scripted_duration() + 90.0
        next_sample = next_line = 0.0
        while True:
            doc = stack.check(limit)
            if doc is not None and doc.get("done"):
                break
            now = time.monotonic()
            if t_motion is None and doc is not None and doc.get("grasped"):
                t_motion, cpu_at_motion = now, CpuTimes.now()
            if t_motion is not None and now >= next_sample:
                next_sample = now + SAMPLE_EVERY_S
                for name, proc in stack.procs.items():
                    s = read_process(proc.pid, now - t_motion)
                    if s is not None:
                        samples.setdefault(name, []).append(s)
                st = stack.status.last or {}
                if "loop" in st:
                    timing.append((now - t_motion, {"compute_us": st.get("compute_us"), **st["loop"]}))
            if t_motion is not None and now >= next_line:
                next_line = now + 30.0
                print(f"[{now - t_motion:5.0f} s] {doc.get('phase')}  |  "
                      + "  ".join(f"{n} {v[-1].rss_mb:.0f} MB" for n, v in samples.items() if v), file=say, flush=True)
            time.sleep(0.05)
    except StackError as exc:
        raise SoakError(str(exc)) from None
    finally:
        stack.stop()
    report = _report(stack, samples, timing, config, minutes, faults)
    report["host_steal_frac"] = round(CpuTimes.now().steal_since(cpu_at_motion), 4)
    (out / "soak.json").write_text(json.dumps(report, indent=2) + "\n")
    print(format_report(report), file=stream, flush=True)
    return report


def _report(stack: FullStack, samples: dict[str, list[ProcessSample]], timing: list[tuple[float, dict]],
            config: Any, minutes: float, faults: str) -> dict[str, Any]:
    trace = [TraceSample.from_dict(d) for _, d in stack.truth.items]
    summary = summarize(trace, run_facts(stack.truth.items, stack.status.items, stack.health.items, config))
    procs: dict[str, Any] = {}
    for name, ss in samples.items():
        warm = [s for s in ss if s.t >= WARM_UP_S] or ss
        first, last = warm[0], warm[-1]
        procs[name] = {
            "rss_mb": {"start": round(first.rss_mb, 1), "end": round(last.rss_mb, 1),
                       "growth": round(last.rss_mb - first.rss_mb, 1), "max": round(max(s.rss_mb for s in ss), 1)},
            "threads": {"start": first.threads, "end": last.threads, "max": max(s.threads for s in warm)},
            "fds": {"start": first.fds, "end": last.fds, "max": max(s.fds for s in warm)},
            "sockets": {"start": first.sockets, "end": last.sockets, "max": max(s.sockets for s in warm)},
            "samples": len(ss),
        }
    drift = _timing_drift(timing)
    emulator = last_json(stack.outputs.get("emulator", "")) or {}
    growth_ok = all(p["rss_mb"]["growth"] < MEMORY_GROWTH_TARGET_MB for p in procs.values())
    stable = all(p[k]["end"] <= p[k]["start"] for p in procs.values() for k in ("threads", "sockets"))
    return {
        "minutes": minutes, "faults": faults, "motion_s": round(samples and max(s.t for v in samples.values() for s in v) or 0.0, 1),
        "processes": procs, "loop": drift, "memory_ok": growth_ok, "resources_stable": stable,
        "max_dev_deg": summary["max_dev_deg"], "bound_deg": summary["bound_deg"], "range_m": summary["range_m"],
        "safety_stops": summary["safety_stops"], "missed_ticks": summary["missed_ticks"],
        "emulator_links": {k: v["counters"] for k, v in (emulator.get("links") or {}).items()},
        "emulator": {"max_physics_gap_s": emulator.get("max_physics_gap_s"), "real_time_factor": emulator.get("real_time_factor"),
                     "scheduling": emulator.get("scheduling")},
        "controller_scheduling": ((stack.status.last or {}).get("loop") or {}).get("scheduling"),
    }


def _timing_drift(timing: list[tuple[float, dict]]) -> dict[str, Any]:
    """Loop timing in the first and the last minute of the motion (or thirds, for a short soak)."""
    warm = [(t, d) for t, d in timing if t >= WARM_UP_S]
    if len(warm) < 2:
        return {}
    span = warm[-1][0] - warm[0][0]
    window = min(60.0, span / 3.0)
    first = [d for t, d in warm if t <= warm[0][0] + window]
    last = [d for t, d in warm if t >= warm[-1][0] - window]

    def stats(ds: list[dict]) -> dict[str, float | None]:
        jit = [d["jitter_p99_us"] for d in ds if d.get("jitter_p99_us") is not None]
        comp = [d["compute_us"] for d in ds if d.get("compute_us") is not None]
        return {"jitter_p99_us": float(np.median(jit)) if jit else None,
                "tick_us": float(np.median(comp)) if comp else None}

    a, b = warm[0][1], warm[-1][1]
    ticks = b["ticks"] - a["ticks"]
    return {"first": stats(first), "last": stats(last), "window_s": round(window, 1), "ticks": ticks,
            "missed": b["missed"] - a["missed"], "late": b["late"] - a["late"],
            "missed_frac": (b["missed"] - a["missed"]) / max(1, ticks + b["missed"] - a["missed"])}


def format_report(r: dict[str, Any]) -> str:
    lines = [f"soak: {r['motion_s']:.0f} s of motion, faults {r['faults'] or 'none'}",
             f"{'process':<12}{'RSS start → end (MB)':>24}{'growth':>9}{'threads':>10}{'fds':>10}{'sockets':>10}"]
    for name, p in r["processes"].items():
        m = p["rss_mb"]
        lines.append(f"{name:<12}{m['start']:>14.1f} → {m['end']:<7.1f}{m['growth']:>+9.1f}"
                     f"{p['threads']['start']:>5} → {p['threads']['end']:<3}{p['fds']['start']:>5} → {p['fds']['end']:<3}"
                     f"{p['sockets']['start']:>5} → {p['sockets']['end']:<3}")
    lp = r["loop"]
    if lp:
        lines.append(f"loop: jitter p99 {lp['first']['jitter_p99_us']:.0f} → {lp['last']['jitter_p99_us']:.0f} µs, "
                     f"tick {lp['first']['tick_us']:.0f} → {lp['last']['tick_us']:.0f} µs (first vs last {lp['window_s']:.0f} s), "
                     f"missed {lp['missed']} of {lp['ticks']} ticks")
    em = r["emulator"]
    lines.append(f"scheduling: controller {r['controller_scheduling']}; emulator {em['scheduling']}, "
                 f"longest physics stall {1000 * (em['max_physics_gap_s'] or 0):.0f} ms; "
                 f"the host took {100 * r['host_steal_frac']:.1f} % of the CPU")
    lines.append(f"memory growth < {MEMORY_GROWTH_TARGET_MB:.0f} MB: {'yes' if r['memory_ok'] else 'NO'}; "
                 f"threads and sockets not growing: {'yes' if r['resources_stable'] else 'NO'}; "
                 f"safety stops {len(r['safety_stops'])}; max deviation "
                 + ", ".join(f"{k} {v:.2f}°" for k, v in r["max_dev_deg"].items()))
    return "\n".join(lines)
