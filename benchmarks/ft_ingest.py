"""Benchmark: RDT decoding throughput, and the client's CPU share while it ingests a 7000 Hz stream.

Decoding, each beside a reference measured in the same run (a plain ``struct.unpack`` of every
36-byte slice, the way most Python RDT clients do it):

* ``single``: one record per datagram through ``rdt.iter_datagram`` (real-time mode);
* ``buffered``: 40-record datagrams through ``rdt.iter_datagram``;
* ``batch``: a large capture through the vectorised ``rdt.decode_batch``.

Ingest: ``cotrans emulate-ft --rate 7000`` runs as one separate process for the whole measurement.
Each receiver runs in a fresh process of its own (this script with ``--child``), STARTs the stream,
settles for 0.5 s and then, for ``--seconds``, divides its process CPU time by the wall time (the
share of one core; the emulator's CPU is not in it). Receivers, in rotating order, ``--rounds`` times:

* ``client``: :class:`~drivers.ati_netft.client.NetFTClient` with an ``on_sample`` callback, as the
  bridge runs it (its defaults: the receive thread) — every record decoded, sequence-checked, scaled
  and delivered;
* ``client_event_loop`` (reference): the same client reading on the event loop instead
  (``receive_thread=False``: ``loop.add_reader``, one loop wake-up per datagram);
* ``asyncio_protocol`` (reference): a bare ``asyncio.DatagramProtocol`` that only counts datagrams —
  what any client built on ``create_datagram_endpoint`` pays before doing anything;
* ``add_reader`` (reference): a bare ``loop.add_reader`` callback that reads into a buffer and counts —
  the floor of any asyncio receiver (one event-loop wake-up per datagram);
* ``blocking_recv`` (reference): a blocking ``recv`` loop that counts — the floor of Python itself.

Then, ``--paced-rounds`` times each in rotating order (once by default; each receiver's figures are
those of its median run), ``client``, ``client_event_loop``, ``client_drain`` (the client in its
default mode reading every 1 ms, ``drain_period_s``), ``add_reader`` and ``blocking_recv`` against a
paced sender (this script with ``--paced-sender``) that spaces the records evenly, one every 1/7000 s,
as the real box does in real-time mode. The emulator sends what is due every millisecond, 7 records
back to back, so a receiver wakes about once per 7 records; evenly spaced, it wakes for nearly every
one, and that is what the CPU share mostly costs (the sender busy-waits: it takes one core while it runs).

The figures are the medians over the rounds (a run in which the emulator, starved by others' load,
fell below 98 % of the rate is repeated; the medians use the runs at rate); ``lost`` (records missing
from the sequence) is summed over every client run. ``load_avg`` is noted with each round: others' load moves these figures.

Prints a table; ``--json FILE`` writes the figures (``rdt_decode_records_per_s``,
``ingest_7khz_cpu_frac``, ``ingest_7khz_lost``, ``ingest_7khz_even_cpu_frac`` — the client as the
bridge runs it against the evenly spacing sender — and their ``references``, among them the
event-loop client's ``ingest_7khz_cpu_frac_client_event_loop`` and
``ingest_7khz_even_cpu_frac_client_event_loop``, with the detail).
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import resource
import socket
import statistics
import struct
import subprocess
import sys
import time

import numpy as np

from drivers.ati_netft import rdt
from drivers.ati_netft.calibration import Calibration
from drivers.ati_netft.client import NetFTClient, ReceiveSettings
from sim_backend.experiments.launch import start_emulated_ft, stop_process

from _output import write_json

REFERENCE = struct.Struct(">IIIiiiiii")
RECEIVERS = ("client", "client_event_loop", "asyncio_protocol", "add_reader", "blocking_recv")
PACED_RECEIVERS = ("client", "client_event_loop", "client_drain", "add_reader", "blocking_recv")
SETTLE_S = 0.5
RECEIVE_BUFFER = 4 * 1024 * 1024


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


# --- receivers (each in a child process) --------------------------------------------------------


def _socket(port: int, blocking: bool) -> socket.socket:
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, RECEIVE_BUFFER)  # as the client asks
    sock.connect(("127.0.0.1", port))
    sock.setblocking(blocking)
    return sock


def _window(count, t0: float, c0: float, n0: int, r0: resource.struct_rusage) -> dict:
    cpu, wall = time.process_time() - c0, time.monotonic() - t0
    r = resource.getrusage(resource.RUSAGE_SELF)
    n = count() - n0
    return {"datagrams": n, "rate_hz": n / wall, "cpu_frac": cpu / wall,
            "us_per_datagram": cpu / n * 1e6 if n else None, "wall_s": wall,
            "user_frac": (r.ru_utime - r0.ru_utime) / wall, "sys_frac": (r.ru_stime - r0.ru_stime) / wall,
            # each voluntary switch is one sleep: wake-ups per datagram (1: every datagram woke us)
            "wakeups_per_datagram": (r.ru_nvcsw - r0.ru_nvcsw) / n if n else None}


def _start_window(count) -> tuple[int, float, float, resource.struct_rusage]:
    return count(), time.process_time(), time.monotonic(), resource.getrusage(resource.RUSAGE_SELF)


async def _measure(count, seconds: float) -> dict:
    await asyncio.sleep(SETTLE_S)
    n0, c0, t0, r0 = _start_window(count)
    await asyncio.sleep(seconds)
    return _window(count, t0, c0, n0, r0)


DRAIN_PERIOD_S = 0.001
"""The ``client_drain`` receiver's ``drain_period_s``: one read per millisecond, as a box bursting 7
records a millisecond would be read."""


async def receive_client(port: int, seconds: float, drain_period_s: float = 0.0,
                         receive_thread: bool | None = None) -> dict:
    """The client, with its defaults unless told (``receive_thread`` None: the default mode)."""
    delivered = [0]

    def on_sample(_sample) -> None:  # on the receive thread in thread mode
        delivered[0] += 1

    mode = {} if receive_thread is None else {"receive_thread": receive_thread}
    async with NetFTClient("127.0.0.1", port, calibration=Calibration(1e6, 1e6), on_sample=on_sample,
                           reception=ReceiveSettings(drain_period_s=drain_period_s, **mode)) as ft:
        lost0 = ft.stats.lost
        out = await _measure(lambda: ft.stats.good, seconds)
    stats = ft.stats  # read once stopped: the receive thread may be between a count and its callback
    out.update(lost=stats.lost - lost0, out_of_order=stats.out_of_order, duplicate=stats.duplicate,
               bad_datagrams=stats.bad_datagrams, delivered_all=delivered[0] == stats.good,
               receive_buffer_bytes=ft.receive_buffer_bytes, receive_thread=ft.reception.receive_thread)
    return out


async def receive_asyncio_protocol(port: int, seconds: float) -> dict:
    n = [0]

    class Count(asyncio.DatagramProtocol):
        def datagram_received(self, data: bytes, addr: tuple) -> None:
            n[0] += 1

    transport, _ = await asyncio.get_running_loop().create_datagram_endpoint(Count, sock=_socket(port, False))
    transport.sendto(rdt.encode_request(rdt.Command.START_REALTIME))
    try:
        return await _measure(lambda: n[0], seconds)
    finally:
        transport.sendto(rdt.encode_request(rdt.Command.STOP))
        transport.close()


async def receive_add_reader(port: int, seconds: float) -> dict:
    loop = asyncio.get_running_loop()
    sock, buf, n = _socket(port, False), bytearray(65536), [0]

    def readable() -> None:
        try:
            while True:
                sock.recv_into(buf)
                n[0] += 1
        except BlockingIOError:
            pass

    loop.add_reader(sock.fileno(), readable)
    sock.send(rdt.encode_request(rdt.Command.START_REALTIME))
    try:
        return await _measure(lambda: n[0], seconds)
    finally:
        sock.send(rdt.encode_request(rdt.Command.STOP))
        loop.remove_reader(sock.fileno())
        sock.close()


def receive_blocking(port: int, seconds: float) -> dict:
    sock, buf = _socket(port, True), bytearray(65536)
    sock.settimeout(1.0)
    sock.send(rdt.encode_request(rdt.Command.START_REALTIME))
    try:
        end = time.monotonic() + SETTLE_S
        while time.monotonic() < end:
            sock.recv_into(buf)
        n = 0
        _, c0, t0, r0 = _start_window(lambda: 0)
        end = t0 + seconds
        while time.monotonic() < end:
            sock.recv_into(buf)
            n += 1
        return _window(lambda: n, t0, c0, 0, r0)
    finally:
        sock.send(rdt.encode_request(rdt.Command.STOP))
        sock.close()


def paced_sender(rate: int, seconds: float) -> None:
    """Child process: an RDT stand-in that answers START with records evenly spaced at ``rate``
    (busy-waiting between them), until STOP or ``seconds``; prints its port first."""
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    print(sock.getsockname()[1], flush=True)
    sock.settimeout(30.0)
    while True:
        data, client = sock.recvfrom(64)
        if rdt.decode_request(data).command in rdt.STREAMING_COMMANDS:
            break
    sock.setblocking(False)
    period, seq, t0 = 1.0 / rate, 0, time.perf_counter()
    end = t0 + seconds
    while (now := time.perf_counter()) < end:
        due = int((now - t0) / period) + 1
        while seq < due:
            seq += 1
            sock.sendto(REFERENCE.pack(seq, seq, 0, 1, 2, 3, 4, 5, 6), client)
        try:
            if rdt.decode_request(sock.recv(64)).command == rdt.Command.STOP:
                break
        except BlockingIOError:
            pass
    sock.close()


def run_paced(rate: int, seconds: float, receivers: tuple[str, ...] = PACED_RECEIVERS, rounds: int = 1) -> dict:
    """Each receiver ``rounds`` times (rotating order) against a fresh evenly spacing sender; per
    receiver, its median run (by CPU share) with every run's share in ``cpu_frac_runs``."""
    runs: dict[str, list[dict]] = {r: [] for r in receivers}
    for i in range(rounds):
        for receiver in receivers[i % len(receivers):] + receivers[: i % len(receivers)]:
            sender = subprocess.Popen([sys.executable, __file__, "--paced-sender", str(rate), "--seconds", str(seconds + 5)],
                                      stdout=subprocess.PIPE, text=True)
            try:
                port = int(sender.stdout.readline())
                load = os.getloadavg()[0]
                r = run_child(receiver, port, seconds)
                sender.wait(timeout=seconds + 30)
            finally:
                if sender.poll() is None:
                    sender.kill()
                    sender.wait()
            r.update(round=i + 1, load_avg_1min=load, sender_kept_rate=r["rate_hz"] >= 0.98 * rate)
            runs[receiver].append(r)
            print(f"  evenly spaced {receiver:<17} {r['rate_hz']:>7.0f} Hz  {r['cpu_frac'] * 100:5.1f}% of a core  "
                  f"{r['us_per_datagram']:6.2f} µs/datagram  {r['wakeups_per_datagram']:4.2f} wake-ups/datagram  load {load:.2f}"
                  + (f"  lost {r['lost']}" if "lost" in r else ""), flush=True)
    out = {}
    for receiver, rs in runs.items():
        median = sorted(rs, key=lambda r: r["cpu_frac"])[(len(rs) - 1) // 2]
        out[receiver] = {**median, "cpu_frac_runs": [r["cpu_frac"] for r in rs], "rounds": len(rs)}
    return out


def child(receiver: str, port: int, seconds: float) -> dict:
    if receiver == "blocking_recv":
        return receive_blocking(port, seconds)
    if receiver == "client_drain":
        return asyncio.run(receive_client(port, seconds, DRAIN_PERIOD_S))
    if receiver == "client_event_loop":
        return asyncio.run(receive_client(port, seconds, receive_thread=False))
    return asyncio.run({"client": receive_client, "asyncio_protocol": receive_asyncio_protocol,
                        "add_reader": receive_add_reader}[receiver](port, seconds))


def run_child(receiver: str, port: int, seconds: float) -> dict:
    cmd = [sys.executable, __file__, "--child", receiver, "--port", str(port), "--seconds", str(seconds)]
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=seconds + 60)
    if done.returncode != 0:
        raise RuntimeError(f"{receiver} receiver failed ({done.returncode}): {done.stderr.strip()[-2000:]}")
    return json.loads(done.stdout.strip().splitlines()[-1])


def run_ingest(rate: int, seconds: float, rounds: int, attempts: int = 3) -> dict:
    """Every receiver ``rounds`` times in rotating order against one emulator process.

    A run in which the emulator did not keep 98 % of ``rate`` (others' load starves it, and a CPU
    share at half the rate means nothing) is repeated, up to ``attempts`` times; the figures use the
    runs that kept the rate, or all of them, flagged, if none did.
    """
    proc, port, _ = start_emulated_ft("--http-port", "-1", "--rate", str(rate))
    runs: dict[str, list[dict]] = {r: [] for r in RECEIVERS}
    try:
        for i in range(rounds):
            order = RECEIVERS[i % len(RECEIVERS):] + RECEIVERS[: i % len(RECEIVERS)]
            for receiver in order:
                for attempt in range(1, attempts + 1):
                    load = os.getloadavg()[0]
                    r = run_child(receiver, port, seconds)
                    r.update(round=i + 1, attempt=attempt, load_avg_1min=load,
                             emulator_kept_rate=r["rate_hz"] >= 0.98 * rate)
                    runs[receiver].append(r)
                    print(f"  round {i + 1} {receiver:<17} {r['rate_hz']:>7.0f} Hz  {r['cpu_frac'] * 100:5.1f}% of a core  "
                          f"(sys {r['sys_frac'] * 100:4.1f}%)  {r['us_per_datagram']:6.2f} µs/datagram  "
                          f"{r['wakeups_per_datagram']:4.2f} wake-ups/datagram  load {load:.2f}"
                          + (f"  lost {r['lost']}" if "lost" in r else "")
                          + ("" if r["emulator_kept_rate"] else "  (emulator fell short of the rate: again)"), flush=True)
                    time.sleep(0.2)  # the STOP lands before the next START
                    if r["emulator_kept_rate"]:
                        break
    finally:
        stop_process(proc)

    def summary(rs: list[dict]) -> dict:
        kept = [r for r in rs if r["emulator_kept_rate"]]
        use = kept or rs
        return {"cpu_frac_median": statistics.median(r["cpu_frac"] for r in use),
                "us_per_datagram_median": statistics.median(r["us_per_datagram"] for r in use),
                "sys_frac_median": statistics.median(r["sys_frac"] for r in use),
                "wakeups_per_datagram_median": statistics.median(r["wakeups_per_datagram"] for r in use),
                "rate_hz_median": statistics.median(r["rate_hz"] for r in use),
                "runs_at_rate": len(kept), "runs": len(rs),
                "cpu_frac_runs": [r["cpu_frac"] for r in use]}

    client = runs["client"]
    out = {
        "rate_hz_target": rate, "seconds_per_run": seconds, "rounds": rounds,
        "client": {**summary(client), "lost": sum(r["lost"] for r in client),
                   "out_of_order": sum(r["out_of_order"] for r in client),
                   "duplicate": sum(r["duplicate"] for r in client),
                   "good": sum(r["datagrams"] for r in client),
                   "delivered_all": all(r["delivered_all"] for r in client)},
        "references": {name: summary(runs[name]) for name in RECEIVERS[1:]},
        "runs": runs,
    }
    c = out["client"]["cpu_frac_median"]
    out["ratio_to_reference"] = {name: c / ref["cpu_frac_median"] for name, ref in out["references"].items()}
    # the names of the first version of this benchmark
    out.update(rate_hz=out["client"]["rate_hz_median"], cpu_share_of_one_core=c, lost=out["client"]["lost"],
               out_of_order=out["client"]["out_of_order"], good=out["client"]["good"])
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=5.0, help="ingest measurement per receiver and round (s)")
    parser.add_argument("--rounds", type=int, default=3, help="rounds of every receiver (medians are reported)")
    parser.add_argument("--rate", type=int, default=7000, help="emulated RDT rate (Hz)")
    parser.add_argument("--repeats", type=int, default=15, help="runs per decode figure")
    parser.add_argument("--json", help="write the results here")
    parser.add_argument("--no-paced", action="store_true", help="skip the evenly spaced runs")
    parser.add_argument("--paced-rounds", type=int, default=1,
                        help="rounds of every receiver against the evenly spacing sender (the median run is reported)")
    parser.add_argument("--child", choices=(*RECEIVERS, "client_drain"), help=argparse.SUPPRESS)
    parser.add_argument("--paced-sender", type=int, metavar="RATE", help=argparse.SUPPRESS)
    parser.add_argument("--port", type=int, help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.child:
        print(json.dumps(child(args.child, args.port, args.seconds)))
        return 0
    if args.paced_sender:
        paced_sender(args.paced_sender, args.seconds)
        return 0

    load_start = os.getloadavg()
    decode = decode_figures(args.repeats)
    print(f"{'decode':<10}{'records/s':>14}{'p1 records/s':>15}{'p99 µs/call':>13}{'reference':>14}{'ratio':>8}")
    for name, d in decode.items():
        print(f"{name:<10}{d['records_per_s_median']:>14,.0f}{d['records_per_s_p1']:>15,.0f}"
              f"{d['call_us_p99']:>13.2f}{d['reference_records_per_s_median']:>14,.0f}{d['ratio']:>8.2f}")
    print(f"ingest at {args.rate} Hz, {args.rounds} rounds of {args.seconds:.0f} s per receiver:")
    ing = run_ingest(args.rate, args.seconds, args.rounds)
    c, refs = ing["client"], ing["references"]
    print(f"{'receiver':<18}{'% of a core':>12}{'of it sys':>10}{'µs/datagram':>13}{'wake-ups/dg':>12}{'rate Hz':>9}")
    for name, s in (("client", c), *refs.items()):
        print(f"{name:<18}{s['cpu_frac_median'] * 100:>12.1f}{s['sys_frac_median'] * 100:>10.1f}"
              f"{s['us_per_datagram_median']:>13.2f}{s['wakeups_per_datagram_median']:>12.2f}{s['rate_hz_median']:>9.0f}")
    paced = {} if args.no_paced else run_paced(args.rate, args.seconds, rounds=args.paced_rounds)
    ing["evenly_spaced"] = paced
    if not c["runs_at_rate"]:
        print(f"WARNING: the emulator never kept {args.rate} Hz in a client run (load): the CPU share is at a lower rate")
    print(f"client: lost {c['lost']}, out of order {c['out_of_order']} of {c['good']} records; "
          f"{ing['ratio_to_reference']['asyncio_protocol']:.2f}× the bare asyncio protocol, "
          f"{ing['ratio_to_reference']['add_reader']:.2f}× the bare add_reader floor")
    result = {
        "rdt_decode_records_per_s": decode["batch"]["records_per_s_median"],
        "ingest_7khz_cpu_frac": c["cpu_frac_median"],
        "ingest_7khz_lost": c["lost"],
        "ingest_7khz_at_rate": bool(c["runs_at_rate"]),
        "ingest_7khz_even_cpu_frac": paced["client"]["cpu_frac"] if "client" in paced else None,
        "references": {
            "ingest_7khz_even_cpu_frac": paced["blocking_recv"]["cpu_frac"] if "blocking_recv" in paced else None,
            "ingest_7khz_even_cpu_frac_is": "a bare blocking recv loop that only counts, evenly spaced, same run",
            "ingest_7khz_even_cpu_frac_add_reader": paced["add_reader"]["cpu_frac"] if "add_reader" in paced else None,
            "ingest_7khz_even_cpu_frac_client_drained_every_1ms":
                paced["client_drain"]["cpu_frac"] if "client_drain" in paced else None,
            "ingest_7khz_even_cpu_frac_client_event_loop":
                paced["client_event_loop"]["cpu_frac"] if "client_event_loop" in paced else None,
            "rdt_decode_records_per_s": decode["batch"]["reference_records_per_s_median"],
            "rdt_decode_records_per_s_is": "struct.unpack of every 36-byte slice, same capture, same run",
            "ingest_7khz_cpu_frac": refs["asyncio_protocol"]["cpu_frac_median"],
            "ingest_7khz_cpu_frac_is": "a bare asyncio DatagramProtocol that only counts, same emulator, same run",
            "ingest_7khz_cpu_frac_asyncio_floor_add_reader": refs["add_reader"]["cpu_frac_median"],
            "ingest_7khz_cpu_frac_python_floor_blocking_recv": refs["blocking_recv"]["cpu_frac_median"],
            "ingest_7khz_cpu_frac_client_event_loop": refs["client_event_loop"]["cpu_frac_median"],
            **{f"ingest_7khz_cpu_frac_evenly_spaced_{name}": r["cpu_frac"] for name, r in paced.items()},
        },
        "decode": decode,
        "ingest": ing,
        "load_avg_start": load_start,
        "load_avg_end": os.getloadavg(),
        "python": sys.version.split()[0],
    }
    if args.json:
        write_json(args.json, result)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
