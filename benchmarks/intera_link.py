"""Benchmark: the Intera link over loopback — joint_states at 100, 500 and 800 Hz over UDPROS and
TCPROS (loss, and latency from the robot's stamp to delivery), and JointCommand latency from our
publish to the emulated robot's receipt.

The emulated robot runs as a separate process (``cotrans emulate-robot``); our node runs here.
The reference in the same run is a bare asyncio UDP datagram sent and received on loopback inside
this process: the floor under any ROS transport.

Prints a table; ``--json FILE`` writes the figures.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import subprocess
import time
from pathlib import Path

import numpy as np

from drivers.intera_udp.node import RosNode
from drivers.intera_udp.ros1_msgs import JointState, UInt16
from drivers.intera_udp.sawyer import SawyerLink
from sim_backend.launch import start_emulated_robot, stop_process


def stop_robot(proc: subprocess.Popen) -> dict:
    """End the emulated robot and read the JSON summary it prints on exit."""
    out = stop_process(proc, timeout_s=15)[1]
    lines = [ln for ln in out.splitlines() if ln.startswith("{")]
    return json.loads(lines[-1]) if lines else {}


def percentiles(values: list[float]) -> dict:
    if not values:
        return {"p50_ms": None, "p99_ms": None}
    a = np.asarray(values) * 1e3
    return {"p50_ms": float(np.percentile(a, 50)), "p99_ms": float(np.percentile(a, 99))}


async def joint_states(uri: str, rate: int, udp: bool, seconds: float) -> dict:
    lat: list[float] = []
    seqs: list[int] = []

    def on(msg, t_ns) -> None:
        lat.append(time.time() - msg.header.stamp)
        seqs.append(msg.header.seq)

    async with RosNode(f"/bench_{rate}_{int(udp)}", uri) as node:
        rate_pub = await node.publisher("/robot/joint_state_publish_rate", UInt16, latch=True)
        rate_pub.publish(UInt16(rate))
        sub = await node.subscriber("/robot/joint_states", JointState, on, prefer_udp=udp)
        await asyncio.sleep(1.0)  # connect and settle at the new rate
        lat.clear()
        seqs.clear()
        await asyncio.sleep(seconds)
        transport = sub.stats.transport
    expected = seqs[-1] - seqs[0] + 1 if seqs else 0
    return {"rate_hz": rate, "transport": transport, "received": len(seqs), "expected": expected,
            "lost": expected - len(set(seqs)), "measured_rate_hz": len(seqs) / seconds, **percentiles(lat)}


async def commands(uri: str, seconds: float) -> int:
    async with SawyerLink(uri, node_name="/bench_cmd") as link:
        await link.enable()
        await link.set_command_timeout(0.5)
        await link.command_ready(3.0)
        n = 0
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            link.send_velocity(np.zeros(7))
            n += 1
            await asyncio.sleep(0.01)
        return n


async def udp_floor(count: int = 2000) -> dict:
    loop = asyncio.get_running_loop()
    lat: list[float] = []
    got = asyncio.Event()

    class Rx(asyncio.DatagramProtocol):
        def datagram_received(self, data, addr):
            lat.append(time.time() - float(data.decode()))
            got.set()

    rx, _ = await loop.create_datagram_endpoint(Rx, local_addr=("127.0.0.1", 0))
    tx, _ = await loop.create_datagram_endpoint(asyncio.DatagramProtocol, remote_addr=rx.get_extra_info("sockname"))
    for _ in range(count):
        got.clear()
        tx.sendto(repr(time.time()).encode())
        await asyncio.wait_for(got.wait(), 1.0)
        await asyncio.sleep(0.0005)
    tx.close()
    rx.close()
    return percentiles(lat)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=5.0, help="measurement per rate and transport (s)")
    parser.add_argument("--json", help="write the results here")
    args = parser.parse_args(argv)

    floor = asyncio.run(udp_floor())
    rows = []
    for udp in (True, False):
        for rate in (100, 500, 800):
            proc, uri = start_emulated_robot()
            try:
                rows.append(asyncio.run(joint_states(uri, rate, udp, args.seconds)))
            finally:
                stop_robot(proc)
    proc, uri = start_emulated_robot()
    try:
        sent = asyncio.run(commands(uri, args.seconds))
    finally:
        robot = stop_robot(proc)
    latency = robot.get("command_latency_s", {})
    cmd = {"sent": sent, "received": robot.get("commands_received"),
           **{f"{k}_ms": latency[k] * 1e3 for k in ("p50", "p99") if latency.get(k) is not None}}
    print(f"reference: bare loopback UDP, p50 {floor['p50_ms']:.3f} ms, p99 {floor['p99_ms']:.3f} ms")
    print(f"{'transport':<10}{'rate':>6}{'measured':>10}{'lost':>6}{'p50 ms':>9}{'p99 ms':>9}{'p50/ref':>9}")
    for r in rows:
        ratio = r["p50_ms"] / floor["p50_ms"] if r["p50_ms"] else float("nan")
        print(f"{r['transport']:<10}{r['rate_hz']:>6}{r['measured_rate_hz']:>10.1f}{r['lost']:>6}"
              f"{r['p50_ms']:>9.3f}{r['p99_ms']:>9.3f}{ratio:>9.1f}")
    print(f"JointCommand: sent {cmd['sent']}, received {cmd['received']}, p50 {cmd.get('p50_ms', float('nan')):.3f} ms, "
          f"p99 {cmd.get('p99_ms', float('nan')):.3f} ms")
    if args.json:
        path = Path(args.json)
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps({"reference_udp": floor, "joint_states": rows, "joint_command": cmd}, indent=2) + "\n")
        print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
