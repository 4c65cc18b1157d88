"""Benchmark: how fast the emulator runs — the full stack against the wall clock, and lockstep mode.

Measured in one run:

* ``physics_step``: one :meth:`SawyerWorld.step` (servo, encoders, hand, PyBullet step, sensor) of
  each plant profile (``realistic``, the default, and ``ideal``) against the reference ``bare_step``,
  PyBullet's ``stepSimulation`` alone on the same world, each timed per step (median and p99, µs)
  in interleaved passes; keys ``physics_step_<plant>_…`` and ``bare_step_<plant>_…``;
* ``lockstep_rtf``: simulated seconds per wall second of ``cotrans demo --lockstep`` runs of a
  scenario on each plant (median and worst of the repeats), and the reference ``physics_only_rtf``
  of the same world stepped with no controller, no scenario and no trace;
* ``full_stack_rtf``: the emulator's own real-time factor at the end of a ``cotrans demo`` run
  (emulator, bridge, controller and recorder as processes on this machine), and the longest stall
  of its physics loop.

Prints a table and, with ``--json FILE``, writes the figures.
"""

from __future__ import annotations

import argparse
import json
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import pybullet

from sim_backend.experiments.demo import scenario_config
from sim_backend.experiments.lockstep import run_lockstep
from sim_backend.world.physics import SawyerWorld, WorldConfig, load_plant
from sim_backend.world.scenario import load_scenario

from _output import write_json

PLANTS = ("realistic", "ideal")


def time_steps(passes: int, steps: int, world_config: WorldConfig | None = None) -> dict[str, np.ndarray]:
    world = SawyerWorld(world_config)
    try:
        samples: dict[str, list[int]] = {"physics_step": [], "bare_step": []}
        for _ in range(passes):
            for name in samples:
                step = world.step if name == "physics_step" else (
                    lambda: pybullet.stepSimulation(physicsClientId=world.client))
                bucket = samples[name]
                for _ in range(steps):
                    t0 = time.perf_counter_ns()
                    step()
                    bucket.append(time.perf_counter_ns() - t0)
        return {k: np.asarray(v) * 1e-3 for k, v in samples.items()}
    finally:
        world.close()


def physics_only_rtf(seconds: float, world_config: WorldConfig | None = None) -> float:
    world = SawyerWorld(world_config)
    try:
        n = int(seconds / world.dt)
        t0 = time.perf_counter()
        for _ in range(n):
            world.step()
        return seconds / (time.perf_counter() - t0)
    finally:
        world.close()


def lockstep_rtfs(name: str, repeats: int, world_config: WorldConfig | None = None) -> list[float]:
    sc = load_scenario(name)
    cfg = scenario_config(sc)
    return [run_lockstep(sc, cfg, world_config, max_s=sc.scripted_duration() + 60).real_time_factor
            for _ in range(repeats)]


def full_stack(name: str) -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp)
        proc = subprocess.run([sys.executable, "-m", "cotrans.cli", "demo", "--scenario", name, "--out", str(out),
                               "--json", str(out / "r.json")], capture_output=True, text=True, timeout=600)
        if proc.returncode != 0:
            raise SystemExit(f"the full-stack demo failed:\n{proc.stdout[-2000:]}{proc.stderr[-2000:]}")
        doc = json.loads((out / "r.json").read_text())
    report = doc.get("emulator_report") or {}
    return {"full_stack_rtf": doc["real_time_factor"], "full_stack_max_physics_gap_ms": 1e3 * report.get("max_physics_gap_s", 0.0),
            "full_stack_missed_ticks": doc["missed_ticks"], "full_stack_sim_s": report.get("sim_s")}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="experiment1", help="scenario for the real-time factors (default experiment1)")
    ap.add_argument("--repeats", type=int, default=3, help="lockstep runs (default 3)")
    ap.add_argument("--no-full-stack", action="store_true", help="skip the full-stack run")
    ap.add_argument("--json", help="write the figures here")
    args = ap.parse_args(argv)

    results: dict = {"machine": platform.processor() or platform.machine(), "python": platform.python_version(),
                     "scenario": args.scenario}
    for plant in PLANTS:
        config = load_plant(plant)
        for name, v in time_steps(passes=4, steps=2000, world_config=config).items():
            results[f"{name}_{plant}_median_us"] = float(np.median(v))
            results[f"{name}_{plant}_p99_us"] = float(np.percentile(v, 99))
        results[f"step_overhead_ratio_{plant}"] = (results[f"physics_step_{plant}_median_us"]
                                                   / results[f"bare_step_{plant}_median_us"])
    for plant in PLANTS:
        config = load_plant(plant)
        rtfs = lockstep_rtfs(args.scenario, args.repeats, config)
        results[f"lockstep_rtf_{plant}_median"] = float(np.median(rtfs))
        results[f"lockstep_rtf_{plant}_worst"] = float(min(rtfs))
        results[f"physics_only_rtf_{plant}"] = physics_only_rtf(10.0, config)
    # the default plant's figures under the names earlier runs used (benchmarks/run_all.py reads them)
    for key in ("physics_step", "bare_step"):
        for stat in ("median_us", "p99_us"):
            results[f"{key}_{stat}"] = results[f"{key}_realistic_{stat}"]
    results["step_overhead_ratio"] = results["step_overhead_ratio_realistic"]
    results["lockstep_rtf_median"] = results["lockstep_rtf_realistic_median"]
    results["lockstep_rtf_worst"] = results["lockstep_rtf_realistic_worst"]
    results["physics_only_rtf"] = results["physics_only_rtf_realistic"]
    results["lockstep_vs_physics_only"] = results["lockstep_rtf_median"] / results["physics_only_rtf"]
    if not args.no_full_stack:
        results.update(full_stack(args.scenario))
    width = max(len(k) for k in results)
    for k, v in results.items():
        print(f"{k:<{width}}  {v:.3f}" if isinstance(v, float) else f"{k:<{width}}  {v}")
    if args.json:
        write_json(args.json, results)
    return 0


if __name__ == "__main__":
    sys.exit(main())
