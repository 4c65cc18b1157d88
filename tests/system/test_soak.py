"""The soak on the full stack, a minute long: no memory growth, no socket or thread growth, the loop
keeps its timing, and guided motion goes on under moderate faults."""

from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path

import pytest

from contract.host import HOST_STEAL_LIMIT, CpuTimes
from contract.realtime import realtime_permitted
from sim_backend.experiments.soak import MEMORY_GROWTH_TARGET_MB, read_process, soak_scenario
from sim_backend.experiments.stack import RT_PRIORITIES
from sim_backend.world.scenario import load_scenario


def test_the_soak_scenario_walks_squares_for_the_asked_time(tmp_path: Path) -> None:
    path = tmp_path / "soak.toml"
    path.write_text(soak_scenario(120.0))
    s = load_scenario(path)
    moves = [st for st in s.steps if st.action == "move"]
    assert len(moves) % 4 == 0 and sum(st.duration() for st in moves) >= 120.0
    assert abs(sum(st.by_m[0] for st in moves)) < 1e-9 and abs(sum(st.by_m[1] for st in moves)) < 1e-9  # closed laps


def test_process_readings_come_from_proc_and_a_gone_process_reads_none() -> None:
    import os

    me = read_process(os.getpid(), 0.0)
    assert me is not None and me.rss_mb > 10 and me.threads >= 1 and me.fds >= 3
    p = subprocess.Popen([sys.executable, "-c", "pass"])
    p.wait()
    assert read_process(p.pid, 0.0) is None


@pytest.mark.stack
@pytest.mark.slow
def test_a_one_minute_soak_holds_memory_sockets_threads_and_timing(tmp_path: Path) -> None:
    out = tmp_path / "soak"
    proc = subprocess.run([sys.executable, "-m", "cotrans.cli", "soak", "--minutes", "1", "--out", str(out),
                           "--json", str(out / "r.json")], capture_output=True, text=True, timeout=240)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    r = json.loads((out / "r.json").read_text())
    assert set(r["processes"]) == {"router", "emulator", "daemon", "controller"}
    for name, p in r["processes"].items():
        assert p["rss_mb"]["growth"] < MEMORY_GROWTH_TARGET_MB, (name, p)
        assert p["sockets"]["end"] <= p["sockets"]["start"] and p["threads"]["end"] <= p["threads"]["start"], (name, p)
        assert p["samples"] >= 8
    assert r["motion_s"] >= 55
    assert r["loop"]["missed_frac"] < 0.01
    if realtime_permitted(max(RT_PRIORITIES.values())):  # as a cell PC runs it; else the normal scheduler
        assert r["controller_scheduling"].startswith(f"SCHED_FIFO {RT_PRIORITIES['controller']}"), r["controller_scheduling"]
        assert r["emulator"]["scheduling"].startswith(f"SCHED_FIFO {RT_PRIORITIES['emulator']}"), r["emulator"]
    # This VM sometimes pauses every process at once past the 200 ms input timeouts; a stale-input stop is
    # then the right answer (and is reported). Any other reason would be a finding, unless the host took
    # the CPU: then even SCHED_FIFO ticks run late, and the loop's delay is the host's (docs/robustness.md).
    others = [stop for stop in r["safety_stops"] if "stale" not in stop]
    if others and r["host_steal_frac"] > HOST_STEAL_LIMIT:
        pytest.xfail(f"the host took {r['host_steal_frac']:.0%} of this machine's CPU during the soak "
                     f"(tick {r['loop']['last']['tick_us']:.0f} µs); stops {others}")
    assert not others, (others, f"host steal {r['host_steal_frac']:.1%}")
    assert r["range_m"]["x"] > 0.1 and r["range_m"]["y"] > 0.1
    links = r["emulator_links"]
    assert links["rdt"]["lost"] > 0 and links["joint_command"]["delayed"] > 0  # the faults were on


def test_the_hosts_share_of_the_cpu_is_read_from_proc_stat_and_a_busy_interval_reads_under_one() -> None:
    before = CpuTimes.now()
    t = time.monotonic()
    while time.monotonic() - t < 0.3:  # some CPU time of our own, so the interval is not empty
        pass
    after = CpuTimes.now()
    assert after.total > before.total and after.steal >= before.steal
    assert 0.0 <= after.steal_since(before) < 1.0
    assert before.steal_since(before) == 0.0
