"""Benchmark: one full controller tick (kinematics, all levels, safety) against the pseudo-code reference.

Inputs are recorded once from a closed-loop push-and-release run (kinematic plant, spring operator),
so the ticks have the realistic mix of active and inactive constraints. Each controller then replays
the same inputs; every tick is timed with ``perf_counter_ns``. Four controllers are measured in the
same run:

* ``tick``: the cotrans core with the default (paper) profile — guard level (joint limits, reach,
  radius) and predictive activation on;
* ``tick_joint_guard_only``: the same with the guard's workspace rows off (joint limits only), so the
  difference is what reach and radius cost;
* ``tick_paper_equiv``: the core with the guard and predictive activation off (the same algorithm as
  the reference; both produce the same command to ~1e-14);
* ``naive``: :class:`controller.reference.PseudoCodeController`, the pseudo-code with ``np.linalg.pinv``.

Prints a table and, with ``--json FILE``, writes ``tick_median_us``, ``tick_p99_us``,
``naive_median_us``, ``speedup`` (naive median / tick median) and the other figures.
"""

from __future__ import annotations

import argparse
import gc
import json
import platform
import sys
import time
from pathlib import Path

import numpy as np

from controller.config import load_config
from controller.core import CooperativeController, TickInputs
from controller.reference import PseudoCodeController
from controller.robot_model import NEUTRAL_POSE
from sim_backend.kinematic import run_push_release


def record_inputs(seconds: float) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """(q, dq, wrench) per tick of a push along +x_tool (first half) and a release (second half)."""
    log = run_push_release(CooperativeController(), np.array(NEUTRAL_POSE), np.array([1.0, 0.0, 0.0]),
                           push_s=seconds / 2, after_s=seconds / 2)
    return list(zip(log["q"], log["dq"], log["force"]))


def time_interleaved(steps: dict, inputs, repeats: int) -> dict[str, np.ndarray]:
    """Per-tick wall time (µs) of each ``step(q, dq, w)``, after one warm-up pass each.

    The controllers take turns pass by pass, so the machine's background noise (2 cores, shared)
    falls on all of them alike and the ratio stays meaningful.
    """
    for step in steps.values():
        for q, dq, w in inputs:
            step(q, dq, w)
    samples: dict[str, list[int]] = {name: [] for name in steps}
    gc_was = gc.isenabled()
    gc.disable()
    try:
        for _ in range(repeats):
            for name, step in steps.items():
                bucket = samples[name]
                for q, dq, w in inputs:
                    t0 = time.perf_counter_ns()
                    step(q, dq, w)
                    bucket.append(time.perf_counter_ns() - t0)
    finally:
        if gc_was:
            gc.enable()
    return {name: np.asarray(v, dtype=float) * 1e-3 for name, v in samples.items()}


def core_step(config):
    ctl = CooperativeController(config)

    def step(q, dq, w):
        ctl.tick(TickInputs(q, dq, w, 0, 0, 0))

    return step


def naive_step(config):
    ctl = PseudoCodeController(config, CooperativeController(config).model)
    return ctl.tick


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=4.0, help="length of the recorded run (s)")
    parser.add_argument("--repeats", type=int, default=20, help="replays of the recording per controller")
    parser.add_argument("--json", help="write the results here")
    args = parser.parse_args(argv)

    inputs = record_inputs(args.seconds)
    default = load_config()
    equiv = load_config(overrides={"guard.enabled": False, "level1.predictive": False})
    joints_only = load_config(overrides={"guard.reach": False, "guard.max_radius_m": 0.0})
    steps = {"tick": core_step(default), "tick_joint_guard_only": core_step(joints_only),
             "tick_paper_equiv": core_step(equiv), "naive": naive_step(equiv)}
    results = {
        name: {"median_us": float(np.median(t)), "p99_us": float(np.percentile(t, 99)), "n": int(t.size)}
        for name, t in time_interleaved(steps, inputs, args.repeats).items()
    }

    summary = {
        "tick_median_us": results["tick"]["median_us"],
        "tick_p99_us": results["tick"]["p99_us"],
        "naive_median_us": results["naive"]["median_us"],
        "speedup": results["naive"]["median_us"] / results["tick"]["median_us"],
        "paper_equiv_median_us": results["tick_paper_equiv"]["median_us"],
        "paper_equiv_speedup": results["naive"]["median_us"] / results["tick_paper_equiv"]["median_us"],
        "workspace_guard_cost_us": results["tick"]["median_us"] - results["tick_joint_guard_only"]["median_us"],
        "details": results,
        "ticks_per_pass": len(inputs),
        "python": sys.version.split()[0],
        "numpy": np.__version__,
        "machine": platform.machine(),
    }
    print(f"{'controller':<18}{'median µs':>12}{'p99 µs':>12}{'ticks':>8}")
    for name, r in results.items():
        print(f"{name:<18}{r['median_us']:>12.1f}{r['p99_us']:>12.1f}{r['n']:>8}")
    print(f"speed-up (naive / tick): {summary['speedup']:.2f}×; paper-equivalent: {summary['paper_equiv_speedup']:.2f}×; "
          f"workspace guard (reach + radius) costs {summary['workspace_guard_cost_us']:.1f} µs a tick")
    if args.json:
        path = Path(args.json)
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(summary, indent=2) + "\n")
        print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
