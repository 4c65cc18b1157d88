"""Benchmark: the Intera link over loopback — joint_states at 100, 500 and 800 Hz over UDPROS and
TCPROS (loss, and latency from the robot's stamp to delivery), and JointCommand latency from our
publish to the emulated robot's receipt.

The emulated robot runs as a separate process (``cotrans emulate-robot``); our node runs here.
The latency reference in the same run is a bare asyncio UDP datagram sent and received on loopback
inside this process: the floor under any ROS transport.

The issue's loss figure, ``udpros_800hz_lost``, comes from a longer run of its own (``--long-seconds``,
10 s = 8000 messages): joint_states over UDPROS at 800 Hz, lost = the numbers missing between the
first and the last ``header.seq`` received. Beside it, in the same run and over the same length:
TCPROS at 800 Hz from the same emulated robot (the lossless transport), and a bare UDP stream at
800 Hz from another process, paced like the robot, with datagrams of the same size (the loss of
loopback UDP itself on this machine at this load).

Prints a table; ``--json FILE`` writes the figures.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import socket
import struct
import subprocess
import sys
import time

import numpy as np

from drivers.intera_udp.node import RosNode
from drivers.intera_udp.ros1_msgs import JointState, UInt16
from drivers.intera_udp.sawyer import SawyerLink
from sim_backend.experiments.launch import start_emulated_robot, stop_process

from _output import write_json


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


def seq_loss(seqs: list[int]) -> tuple[int, int]:
    """(expected, lost): the numbers between the first and the last received, and those missing."""
    if not seqs:
        return 0, 0
    expected = seqs[-1] - seqs[0] + 1
    return expected, expected - len(set(seqs))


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
        stats = sub.stats
    expected, lost = seq_loss(seqs)
    return {"rate_hz": rate, "transport": stats.transport, "seconds": seconds, "received": len(seqs),
            "expected": expected, "lost": lost, "measured_rate_hz": len(seqs) / seconds,
            "subscriber_gaps": stats.gaps, "subscriber_out_of_order": stats.out_of_order,
            "bad_frames": stats.bad_frames, "load_avg_1min": os.getloadavg()[0], **percentiles(lat)}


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


LONG_ATTEMPTS = 3
"""An 800 Hz loss run in which the publisher (starved by others' load) kept < 98 % of the rate is
repeated up to this many times: a loss figure at a quarter of the rate is not the 800 Hz figure."""
JOINT_STATE_BYTES = 400
"""About the size of one encoded Sawyer JointState (9 names, 3 × 9 doubles, header)."""


def udp_sender(port: int, rate: int, count: int) -> None:
    """Child process: ``count`` numbered datagrams to 127.0.0.1:port at ``rate``, woken every 2 ms like
    the emulated robot (sending what is due each time)."""
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    pad = bytes(JOINT_STATE_BYTES - 4)
    period, sent = 1.0 / rate, 0
    t0 = time.monotonic()
    while sent < count:
        time.sleep(0.002)
        due = min(count, int((time.monotonic() - t0) / period) + 1)
        while sent < due:
            sent += 1
            sock.sendto(struct.pack(">I", sent) + pad, ("127.0.0.1", port))
    sock.close()


async def udp_stream_floor(rate: int, seconds: float) -> dict:
    """A bare UDP stream at ``rate`` from another process into an asyncio socket: what is lost."""
    loop = asyncio.get_running_loop()
    seqs: list[int] = []

    class Rx(asyncio.DatagramProtocol):
        def datagram_received(self, data, addr):
            seqs.append(struct.unpack_from(">I", data)[0])

    rx, _ = await loop.create_datagram_endpoint(Rx, local_addr=("127.0.0.1", 0))
    port = rx.get_extra_info("sockname")[1]
    count = int(rate * seconds)
    child = await asyncio.create_subprocess_exec(
        sys.executable, __file__, "--udp-sender", str(port), "--rate", str(rate), "--count", str(count))
    await asyncio.wait_for(child.wait(), seconds + 60)
    await asyncio.sleep(0.2)  # the last datagrams
    rx.close()
    expected, lost = seq_loss(seqs)
    return {"rate_hz": rate, "transport": "bare UDP", "seconds": seconds, "sent": count, "received": len(seqs),
            "expected": expected, "lost": lost, "lost_vs_sent": count - len(set(seqs)),
            "load_avg_1min": os.getloadavg()[0]}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=5.0, help="measurement per rate and transport (s)")
    parser.add_argument("--long-seconds", type=float, default=10.0,
                        help="the 800 Hz loss runs (UDPROS, TCPROS, bare UDP) (s)")
    parser.add_argument("--json", help="write the results here")
    parser.add_argument("--udp-sender", type=int, help=argparse.SUPPRESS)
    parser.add_argument("--rate", type=int, default=800, help=argparse.SUPPRESS)
    parser.add_argument("--count", type=int, help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.udp_sender:
        udp_sender(args.udp_sender, args.rate, args.count)
        return 0

    load_start = os.getloadavg()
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
    long_runs, attempts = {}, {}
    for name, udp in (("udpros", True), ("tcpros", False), ("bare_udp", None)):
        tries = []
        for _ in range(LONG_ATTEMPTS):
            if udp is None:
                r = asyncio.run(udp_stream_floor(800, args.long_seconds))
            else:
                proc, uri = start_emulated_robot()
                try:
                    r = asyncio.run(joint_states(uri, 800, udp, args.long_seconds))
                finally:
                    stop_robot(proc)
            r["at_rate"] = r["received"] >= 0.98 * 800 * args.long_seconds
            tries.append(r)
            if r["at_rate"]:
                break
            print(f"  {name} at 800 Hz kept only {r['received'] / args.long_seconds:.0f} Hz "
                  f"(load {r['load_avg_1min']:.2f}): again", flush=True)
        long_runs[name] = next((t for t in tries if t["at_rate"]), tries[-1])
        attempts[name] = tries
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
    print(f"800 Hz for {args.long_seconds:.0f} s:")
    for name, r in long_runs.items():
        print(f"  {name:<9} received {r['received']:>6} of {r['expected']:>6} numbered, lost {r['lost']}"
              f" ({r['received'] / r['seconds']:.1f} Hz, load {r['load_avg_1min']:.2f})"
              + ("" if r["at_rate"] else "  (below the rate: not an 800 Hz figure)"))
    udpros = long_runs["udpros"]
    if udpros["transport"] != "UDPROS":
        print(f"WARNING: the 800 Hz UDPROS run negotiated {udpros['transport']!r}")
    if args.json:
        write_json(args.json, {
            "udpros_800hz_lost": udpros["lost"] if udpros["transport"] == "UDPROS" else None,
            "udpros_800hz_expected": udpros["expected"],
            "udpros_800hz_received": udpros["received"],
            "udpros_800hz_seconds": args.long_seconds,
            "udpros_800hz_measured_rate_hz": udpros["received"] / args.long_seconds,
            "udpros_800hz_at_rate": udpros["at_rate"],
            "references": {
                "udpros_800hz_lost": long_runs["bare_udp"]["lost"],
                "udpros_800hz_lost_is": "a bare UDP stream at 800 Hz from another process, same length, same run",
                "udpros_800hz_lost_tcpros_same_robot": long_runs["tcpros"]["lost"],
            },
            "loss_800hz": long_runs, "loss_800hz_attempts": attempts,
            "reference_udp": floor, "joint_states": rows, "joint_command": cmd,
            "load_avg_start": load_start, "load_avg_end": os.getloadavg(),
        })
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
