"""Benchmark: the whole pipeline over real processes — sensor → controller, controller → robot, and
the controller's tick timing at 50 Hz and 500 Hz.

Processes: ``cotrans emulate-ft`` (1000 Hz), ``cotrans emulate-robot``, ``cotrans daemon``, and
``cotrans controller`` at Tₛ = 20 ms, then again at 2 ms. This process listens on Zenoh:

* sensor → controller: RDT datagram arrival at the bridge (the wrench's attachment, monotonic ns)
  to delivery of ``…/ft/wrench`` in another process (this one, like the controller);
* controller → robot: the controller's put (the command's attachment) to the moment the bridge has
  written the JointCommand to the robot's socket, reported by the bridge in ``…/bridge/health``;
* tick timing: the controller's own jitter p99 and late/missed counts from ``…/controller/status``.

The reference in the same run is a bare Zenoh put → delivery between this process and a second one
(the floor under every hop). ``--json FILE`` writes the figures under the keys the issue names.
"""

from __future__ import annotations

import argparse
import json
import struct
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np

from bridge.zenoh_io import Keys, ZenohConfig, open_session
from sim_backend.launch import cli_process as spawn
from sim_backend.launch import free_port, start_emulated_ft, start_emulated_robot, stop_process


def run_cell(ts: float, seconds: float) -> dict:
    ft, rdt_port, http_port = start_emulated_ft("--http-port", "0", "--rate", "1000")
    robot, master = start_emulated_robot()
    procs = [ft, robot]
    try:
        zport = free_port()
        endpoint = f"tcp/127.0.0.1:{zport}"
        procs.append(spawn("daemon", "--set", "sensor.host=127.0.0.1", "--set", f"sensor.rdt_port={rdt_port}",
                           "--set", f"sensor.http_port={http_port}", "--set", f"robot.master_uri={master}",
                           "--set", "robot.advertise_host=127.0.0.1", "--set", f'zenoh.listen=["{endpoint}"]'))
        procs.append(spawn("controller", "--set", f'zenoh.connect=["{endpoint}"]', "--set", f"ts_s={ts}"))
        keys = Keys()
        s2c: list[int] = []
        health: list[dict] = []
        status: list[dict] = []
        lock = threading.Lock()

        def on_wrench(sample) -> None:
            now = time.monotonic_ns()
            att = sample.attachment
            if att is not None:
                with lock:
                    s2c.append(now - struct.unpack("<q", bytes(att.to_bytes()))[0])

        session = open_session(ZenohConfig(listen=(), connect=(endpoint,)))
        subs = [session.declare_subscriber(keys.wrench, on_wrench),
                session.declare_subscriber(keys.health, lambda s: health.append(json.loads(s.payload.to_string()))),
                session.declare_subscriber(keys.controller_status, lambda s: status.append(json.loads(s.payload.to_string())))]
        deadline = time.monotonic() + 60
        while not (status and status[-1].get("phase") == "engaged"):
            if time.monotonic() > deadline:
                raise RuntimeError("the controller did not engage")
            time.sleep(0.05)
        with lock:
            s2c.clear()
        ticks0 = status[-1]["loop"]["ticks"]
        missed0 = status[-1]["loop"]["missed"]
        time.sleep(seconds)
        last = status[-1]["loop"]
        lat = health[-1]["commands"]["latency_us"] or {}
        for s in subs:
            s.undeclare()
        session.close()
        with lock:
            a = np.asarray(s2c, dtype=float) * 1e-3
        ticks = last["ticks"] - ticks0
        missed = last["missed"] - missed0
        return {"s2c_p50_us": float(np.percentile(a, 50)), "s2c_p99_us": float(np.percentile(a, 99)),
                "c2r_p50_us": lat.get("p50"), "c2r_p99_us": lat.get("p99"), "jitter_p99_us": last.get("jitter_p99_us"),
                "missed_frac": missed / max(1, ticks + missed), "ticks": ticks, "late": last["late"]}
    finally:
        for p in reversed(procs):
            stop_process(p)


def zenoh_floor(n: int = 2000) -> dict:
    port = free_port()
    a = open_session(ZenohConfig(listen=(f"tcp/127.0.0.1:{port}",)))
    child = subprocess.Popen([sys.executable, "-c", (
        "import sys,time,struct; from bridge.zenoh_io import *; "
        f"s=open_session(ZenohConfig(listen=(), connect=('tcp/127.0.0.1:{port}',))); p=s.declare_publisher('bench/floor'); "
        "time.sleep(1.0)\n"
        f"for i in range({n}):\n p.put(b'x', attachment=struct.pack('<q', time.monotonic_ns())); time.sleep(0.001)\n"
        "time.sleep(0.5); s.close()")])
    lat: list[int] = []
    sub = a.declare_subscriber("bench/floor", lambda s: lat.append(time.monotonic_ns() - struct.unpack("<q", bytes(s.attachment.to_bytes()))[0]))
    child.wait(timeout=60)
    sub.undeclare()
    a.close()
    arr = np.asarray(lat, dtype=float) * 1e-3
    return {"p50_us": float(np.percentile(arr, 50)), "p99_us": float(np.percentile(arr, 99)), "n": int(arr.size)}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=60.0, help="measurement per tick rate (s)")
    parser.add_argument("--json", help="write the results here")
    args = parser.parse_args(argv)
    floor = zenoh_floor()
    r50 = run_cell(0.02, args.seconds)
    r500 = run_cell(0.002, args.seconds)
    out = {
        "sensor_to_controller_p50_us": r50["s2c_p50_us"], "sensor_to_controller_p99_us": r50["s2c_p99_us"],
        "controller_to_robot_p50_us": r50["c2r_p50_us"], "controller_to_robot_p99_us": r50["c2r_p99_us"],
        "tick_jitter_p99_us_50hz": r50["jitter_p99_us"], "tick_jitter_p99_us_500hz": r500["jitter_p99_us"],
        "missed_ticks_frac_50hz": r50["missed_frac"], "missed_ticks_frac_500hz": r500["missed_frac"],
        "reference_zenoh_put_to_delivery_us": floor, "runs": {"50hz": r50, "500hz": r500},
    }
    print(f"reference: bare Zenoh put → delivery across processes p50 {floor['p50_us']:.0f} µs, p99 {floor['p99_us']:.0f} µs")
    print(f"sensor → controller  p50 {r50['s2c_p50_us']:.0f} µs  p99 {r50['s2c_p99_us']:.0f} µs")
    print(f"controller → robot   p50 {r50['c2r_p50_us']:.0f} µs  p99 {r50['c2r_p99_us']:.0f} µs")
    print(f"tick jitter p99      50 Hz {r50['jitter_p99_us']:.0f} µs ({r50['ticks']} ticks, missed {r50['missed_frac']:.4f}); "
          f"500 Hz {r500['jitter_p99_us']:.0f} µs ({r500['ticks']} ticks, missed {r500['missed_frac']:.4f})")
    if args.json:
        path = Path(args.json)
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(out, indent=2) + "\n")
        print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
