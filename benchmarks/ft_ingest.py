"""Benchmark: RDT decoding throughput, and the client's CPU share while it ingests a 7000 Hz stream.

Decoding, each beside a reference measured in the same run (a plain ``struct.unpack`` of every
36-byte slice, the way most Python RDT clients do it):

* ``single``: one record per datagram through ``rdt.iter_datagram`` (real-time mode);
* ``buffered``: 40-record datagrams through ``rdt.iter_datagram``;
* ``batch``: a large capture through the vectorised ``rdt.decode_batch``.

Ingest: ``cotrans emulate-ft --rate 7000`` runs as a separate process; the client runs here for
``--seconds`` and the process CPU time it used is divided by the wall time (share of one core).

Prints a table; ``--json FILE`` writes the figures.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import struct
import sys
import time
from pathlib import Path

import numpy as np

from drivers.ati_netft import rdt
from drivers.ati_netft.calibration import Calibration
from drivers.ati_netft.client import NetFTClient
from sim_backend.launch import start_emulated_ft, stop_process

REFERENCE = struct.Struct(">IIIiiiiii")


def reference_decode(data: bytes) -> list[tuple]:
    return [REFERENCE.unpack(data[i : i + 36]) for i in range(0, len(data), 36)]


def throughput(fn, data: bytes, records: int, repeats: int, number: int) -> tuple[float, float, float]:
    """(median, p1 — the slow tail — records/s, p99 µs per call) over ``repeats`` runs of ``number`` calls."""
    rates, per_call = [], []
    for _ in range(repeats):
        t0 = time.perf_counter_ns()
        for _ in range(number):
            fn(data)
        dt = (time.perf_counter_ns() - t0) * 1e-9
        rates.append(records * number / dt)
        per_call.append(dt / number * 1e6)
    return float(np.median(rates)), float(np.percentile(rates, 1)), float(np.percentile(per_call, 99))


def decode_figures(repeats: int) -> dict:
    rng = np.random.default_rng(1)
    def capture(n: int) -> bytes:
        return rdt.encode_batch(np.arange(1, n + 1), np.arange(n), np.zeros(n, np.int64),
                                rng.integers(-10**6, 10**6, (n, 6)))
    one, forty, big = capture(1), capture(40), capture(100_000)
    out = {}
    for name, data, n, number, fn in (
        ("single", one, 1, 20_000, rdt.iter_datagram),
        ("buffered", forty, 40, 2_000, rdt.iter_datagram),
        ("batch", big, 100_000, 3, rdt.decode_batch),
    ):
        med, slow, p99 = throughput(fn, data, n, repeats, number)
        ref_med, _, _ = throughput(reference_decode, data, n, repeats, max(1, number // 4))
        out[name] = {"records_per_s_median": med, "records_per_s_p1": slow, "call_us_p99": p99,
                     "reference_records_per_s_median": ref_med, "ratio": med / ref_med}
    return out


async def ingest(port: int, seconds: float) -> dict:
    cal = Calibration(1e6, 1e6)
    async with NetFTClient("127.0.0.1", port, calibration=cal) as ft:
        await asyncio.sleep(0.5)  # settle
        good0, cpu0, wall0 = ft.stats.good, time.process_time(), time.monotonic()
        await asyncio.sleep(seconds)
        cpu, wall = time.process_time() - cpu0, time.monotonic() - wall0
        stats = ft.stats.as_dict()
    return {"rate_hz": (stats["good"] - good0) / wall, "cpu_share_of_one_core": cpu / wall,
            "lost": stats["lost"], "out_of_order": stats["out_of_order"], "good": stats["good"]}


def run_ingest(rate: int, seconds: float) -> dict:
    proc, port, _ = start_emulated_ft("--http-port", "-1", "--rate", str(rate))
    try:
        return asyncio.run(ingest(port, seconds))
    finally:
        stop_process(proc)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=10.0, help="ingest duration (s)")
    parser.add_argument("--rate", type=int, default=7000, help="emulated RDT rate (Hz)")
    parser.add_argument("--repeats", type=int, default=15, help="runs per decode figure")
    parser.add_argument("--json", help="write the results here")
    args = parser.parse_args(argv)

    decode = decode_figures(args.repeats)
    print(f"{'decode':<10}{'records/s':>14}{'p1 records/s':>15}{'p99 µs/call':>13}{'reference':>14}{'ratio':>8}")
    for name, d in decode.items():
        print(f"{name:<10}{d['records_per_s_median']:>14,.0f}{d['records_per_s_p1']:>15,.0f}"
              f"{d['call_us_p99']:>13.2f}{d['reference_records_per_s_median']:>14,.0f}{d['ratio']:>8.2f}")
    result = {"decode": decode, "ingest": run_ingest(args.rate, args.seconds), "python": sys.version.split()[0]}
    ing = result["ingest"]
    print(f"ingest {ing['rate_hz']:.0f} Hz for {args.seconds:.0f} s: {ing['cpu_share_of_one_core'] * 100:.1f}% of one core, "
          f"lost {ing['lost']}, out of order {ing['out_of_order']}")
    if args.json:
        path = Path(args.json)
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(result, indent=2) + "\n")
        print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
