"""Benchmark: one full controller tick (kinematics, all levels, safety) against the pseudo-code reference.

Inputs are recorded once from a closed-loop push-and-release run (kinematic plant, spring operator),
so the ticks have the realistic mix of active and inactive constraints. Each controller then replays
the same inputs; every tick of ``CooperativeController.tick`` is timed whole (inputs in, command and
status out) with ``perf_counter_ns``. Measured in the same run, taking turns pass by pass:

* ``tick``: the cotrans controller as it runs (its law compiled, :mod:`controller.law`), with
  the default (paper) profile — guard level (joint limits, reach, radius) and predictive activation on;
* ``tick_numpy``: the numpy oracle of the same law (``tests/support/oracle/numpy_controller.py``), the
  readable statement of the math the law is tested against;
* ``tick_joint_guard_only`` / ``tick_numpy_joint_guard_only``: both with the guard's workspace rows
  off (joint limits only), so the difference is what reach and radius cost;
* ``tick_paper_equiv``: compiled, with the guard and predictive activation off (the reference's algorithm);
* ``naive``: the paper's pseudo-code with ``np.linalg.pinv`` (``tests/support/oracle/reference.py``).

``tick_p99_us`` comes from a second run of ``tick`` alone (no other controller between its passes);
the interleaved p99 is reported beside it as ``tick_p99_interleaved_us``.

Allocation in steady state: Numba's runtime counts its allocations (``NUMBA_NRT_STATS``, set below
before Numba loads); the law's per-tick count beyond the wrapping of its array arguments is
reported, and ``tracemalloc`` gives the Python objects a tick leaves (the command and the status).

Prints a table and, with ``--json FILE``, writes ``tick_median_us``, ``tick_p99_us``,
``naive_median_us``, ``speedup`` (naive median / tick median) and the other figures.
"""

from __future__ import annotations

import os

os.environ.setdefault("NUMBA_NRT_STATS", "1")  # before Numba is imported

import argparse
import gc
import platform
import sys
import time
from pathlib import Path

import numpy as np

from contract.robot import NEUTRAL_POSE
from controller.config import load_config
from controller.core import CooperativeController, TickInputs
from sim_backend.world.kinematic import run_push_release

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # the repository's root, for the test oracles
from tests.support.oracle.numpy_controller import NumpyController  # noqa: E402
from tests.support.oracle.reference import PseudoCodeController  # noqa: E402

from _output import write_json  # noqa: E402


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


def core_step(config, oracle: bool = False):
    ctl = NumpyController(config) if oracle else CooperativeController(config)

    def step(q, dq, w):
        ctl.tick(TickInputs(q, dq, w, 0, 0, 0))

    return step


def allocations(config, inputs) -> dict[str, float]:
    """Per tick: Numba runtime allocations beyond argument wrapping, and the Python memory
    (bytes) a tick allocates and still holds after its command and status are dropped."""
    import tracemalloc

    import numba
    from numba.core.runtime import rtsys

    from controller.law.tick import tick as law_tick

    @numba.njit
    def nothing(model, state, work, status, q, dq, w, a, b, n, difference):
        return 0

    ctl = CooperativeController(config)
    ticks = [TickInputs(q, dq, w, 0, 0, 0) for q, dq, w in inputs]
    for x in ticks[:5]:
        ctl.tick(x)
    records = ctl._model, ctl._state, ctl._work, ctl._status
    nothing(*records, ticks[0].q, ticks[0].dq, ticks[0].wrench, 0.0, 0.0, 0, True)
    a0 = rtsys.get_allocation_stats().alloc
    for x in ticks[5:]:
        law_tick(*records, x.q, x.dq, x.wrench, 0.0, 0.0, 0, True)
    a1 = rtsys.get_allocation_stats().alloc
    for x in ticks[5:]:
        nothing(*records, x.q, x.dq, x.wrench, 0.0, 0.0, 0, True)
    a2 = rtsys.get_allocation_stats().alloc
    n = len(ticks) - 5
    tracemalloc.start()
    for x in ticks[5:]:
        ctl.tick(x)
    held0, _ = tracemalloc.get_traced_memory()
    for x in ticks[5:]:
        ctl.tick(x)
    held1, _ = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    return {"kernel_allocations_per_tick": ((a1 - a0) - (a2 - a1)) / n,
            "argument_wrappers_per_call": (a2 - a1) / n, "python_bytes_held_growth_per_tick": (held1 - held0) / n}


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
    steps = {"tick": core_step(default), "tick_numpy": core_step(default, oracle=True),
             "tick_joint_guard_only": core_step(joints_only),
             "tick_numpy_joint_guard_only": core_step(joints_only, oracle=True),
             "tick_paper_equiv": core_step(equiv), "naive": naive_step(equiv)}
    results = {
        name: {"median_us": float(np.median(t)), "p99_us": float(np.percentile(t, 99)), "n": int(t.size)}
        for name, t in time_interleaved(steps, inputs, args.repeats).items()
    }
    # The tick's own spread: the compiled controller alone, as a control loop runs it. Interleaved,
    # each pass starts on caches the numpy and naive controllers have just filled, and those first
    # ticks set the interleaved p99.
    alone = time_interleaved({"tick": core_step(default)}, inputs, args.repeats * 3)["tick"]
    steady = {"median_us": float(np.median(alone)), "p99_us": float(np.percentile(alone, 99)),
              "p999_us": float(np.percentile(alone, 99.9)), "n": int(alone.size)}

    summary = {
        "tick_median_us": results["tick"]["median_us"],
        "tick_p99_us": steady["p99_us"],
        "tick_p99_interleaved_us": results["tick"]["p99_us"],
        "tick_alone": steady,
        "references": {  # for benchmarks/run_all.py: each figure's reference, and further ones beside it
            "tick_median_us": results["naive"]["median_us"],
            "tick_median_us_is": "naive pseudo-code controller, median, same inputs",
            "tick_median_us_numpy_core": results["tick_numpy"]["median_us"],
            "tick_p99_us": results["naive"]["p99_us"],
            "tick_p99_us_is": "naive pseudo-code controller, p99, same inputs (interleaved run)",
            "tick_p99_us_tick_interleaved": results["tick"]["p99_us"],
            "tick_p99_us_numpy_core": results["tick_numpy"]["p99_us"],
        },
        "naive_median_us": results["naive"]["median_us"],
        "speedup": results["naive"]["median_us"] / results["tick"]["median_us"],
        "numpy_median_us": results["tick_numpy"]["median_us"],
        "compiled_over_numpy": results["tick_numpy"]["median_us"] / results["tick"]["median_us"],
        "paper_equiv_median_us": results["tick_paper_equiv"]["median_us"],
        "paper_equiv_speedup": results["naive"]["median_us"] / results["tick_paper_equiv"]["median_us"],
        "workspace_guard_cost_us": results["tick"]["median_us"] - results["tick_joint_guard_only"]["median_us"],
        "workspace_guard_cost_numpy_us": (results["tick_numpy"]["median_us"]
                                          - results["tick_numpy_joint_guard_only"]["median_us"]),
        **allocations(default, inputs),
        "details": results,
        "ticks_per_pass": len(inputs),
        "python": sys.version.split()[0],
        "numpy": np.__version__,
        "machine": platform.machine(),
    }
    print(f"{'controller':<30}{'median µs':>12}{'p99 µs':>12}{'ticks':>8}")
    for name, r in results.items():
        print(f"{name:<30}{r['median_us']:>12.1f}{r['p99_us']:>12.1f}{r['n']:>8}")
    print(f"{'tick, alone':<30}{steady['median_us']:>12.1f}{steady['p99_us']:>12.1f}{steady['n']:>8}"
          f"   (p99.9 {steady['p999_us']:.1f} µs)")
    print(f"speed-up (naive / tick): {summary['speedup']:.1f}×; compiled over numpy: {summary['compiled_over_numpy']:.1f}×; "
          f"paper-equivalent: {summary['paper_equiv_speedup']:.1f}×; workspace guard (reach + radius) costs "
          f"{summary['workspace_guard_cost_us']:.1f} µs a tick compiled, {summary['workspace_guard_cost_numpy_us']:.1f} in numpy")
    print(f"allocations per tick: {summary['kernel_allocations_per_tick']:g} inside the law "
          f"({summary['argument_wrappers_per_call']:g} argument wrappers per call); Python memory held grows "
          f"{summary['python_bytes_held_growth_per_tick']:.1f} B a tick")
    if args.json:
        write_json(args.json, summary)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
