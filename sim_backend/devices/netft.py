"""An emulated ATI Net F/T: RDT over UDP and ``/netftapi2.xml`` over HTTP, speaking the box's bytes.

Like the box it streams to one client at a time (the newest START wins), in real-time mode (one
record per datagram) or buffered mode (``records_per_datagram`` records per datagram), at up to
7000 Hz; it honours STOP, sample counts, software bias (0x0042) and the threshold-latch reset
(0x0041); its status word can be set, and the monitor-condition latch tripped, from a test. Its
wrench comes from a pluggable source (:func:`constant`, :func:`scripted`, or the PyBullet sensor
of :mod:`sim_backend.devices.emulator`), given in N and N·m and sent in counts of the configured units;
an optional status source ORs the transducer's own bits (saturation) into the status word.
Both directions can pass through a :class:`~sim_backend.devices.faults.FaultyLink`.

Timing: in real-time mode the box sends one record every 1/``comrdtrate`` s, evenly spaced, so
(:attr:`NetFTEmulatorConfig.paced`) a sender thread sleeps to each record's due time and spins the last
:attr:`NetFTEmulatorConfig.spin_s` with the GIL released; through a fault link a record is handed to the
event loop at its due time (the link's timers live there). Buffered mode sends a datagram of
``comrdtbsiz`` records whenever that many are due, checked every millisecond by the event loop.

HTTP: ``GET /netftapi2.xml`` (cfgcpf, cfgcpt, scfgfu, scfgtu, comrdtrate, comrdtbsiz, runstat …)
and the setters ``GET /comm.cgi?comrdtrate=N`` and ``?comrdtbsiz=K``, answered ``302 Found``.
"""

from __future__ import annotations

import asyncio
import os
import socket
import threading
import time
import urllib.parse
from dataclasses import dataclass
from typing import Callable, Sequence

from drivers.ati_netft import rdt
from drivers.ati_netft.calibration import FORCE_UNITS_N, TORQUE_UNITS_NM
from drivers.ati_netft.errors import RDTDecodeError
from drivers.ati_netft.status import NetFTStatus
from sim_backend.devices.faults import FaultyLink

WrenchSource = Callable[[float], Sequence[float]]
"""t (s since the emulator started) → [Fx Fy Fz Tx Ty Tz] in N and N·m."""
StatusSource = Callable[[], int]
"""→ status bits the transducer sets now (e.g. saturation), ORed into the box's status word."""

INTERNAL_RATE_HZ = 7000
"""The box's internal sample rate: ft_sequence counts at this rate from power-up."""


def constant(wrench: Sequence[float]) -> WrenchSource:
    """A wrench that never changes."""
    value = tuple(float(x) for x in wrench)
    return lambda t: value


def scripted(points: Sequence[tuple[float, Sequence[float]]]) -> WrenchSource:
    """Piecewise-linear in time through (t, wrench) points; held before the first and after the last."""
    pts = sorted((float(t), tuple(float(x) for x in w)) for t, w in points)
    if not pts:
        raise ValueError("a scripted wrench needs at least one (t, wrench) point")

    def source(t: float) -> tuple[float, ...]:
        if t <= pts[0][0]:
            return pts[0][1]
        for (t0, w0), (t1, w1) in zip(pts, pts[1:]):
            if t <= t1:
                a = (t - t0) / (t1 - t0) if t1 > t0 else 1.0
                return tuple(x0 + a * (x1 - x0) for x0, x1 in zip(w0, w1))
        return pts[-1][1]

    return source


@dataclass
class NetFTEmulatorConfig:
    """Settings of the emulated Net F/T box (the web page's values)."""

    host: str = "127.0.0.1"
    """Address to bind (loopback by default)."""
    port: int = rdt.RDT_PORT
    """UDP port of RDT; 0 picks a free one."""
    http_port: int | None = 8080
    """TCP port of the web server; 0 picks a free one; None runs without HTTP, like a box with it off."""
    rate_hz: int = 1000
    """RDT output rate (``comrdtrate``), 1–7000 Hz."""
    records_per_datagram: int = 1
    """RDT buffer size (``comrdtbsiz``), 1–40, used in buffered mode."""
    counts_per_force: float = 1_000_000.0
    """``cfgcpf``: counts per one force unit."""
    counts_per_torque: float = 1_000_000.0
    """``cfgcpt``: counts per one torque unit."""
    force_unit: str = "N"
    """``scfgfu``."""
    torque_unit: str = "Nm"
    """``scfgtu``."""
    paced: bool = True
    """Real-time mode sends each record at its own due time from a sender thread, evenly spaced as
    the box does; False sends what is due each millisecond from the event loop (back to back above
    1 kHz, as this emulator did before)."""
    spin_s: float = 0.0002
    """The sender thread wakes this long before a record is due and spins to it (s): a sleeper
    wakes tens to hundreds of µs late here. 0 sleeps to the due time."""


class _RDTProtocol(asyncio.DatagramProtocol):
    def __init__(self, box: EmulatedNetFT) -> None:
        self.box = box

    def datagram_received(self, data: bytes, addr: tuple) -> None:
        box = self.box
        if box.request_link is None:
            box._on_request(data, addr)
        else:
            box.request_link.send(data, lambda d: box._on_request(d, addr))


class EmulatedNetFT:
    """The emulated box; ``await start()``, then point a client at ``(host, port)``.

    Attributes (counters, for tests): ``requests``, ``bad_requests``, ``datagrams_sent``,
    ``records_sent``, ``takeovers`` (a START from a new client while streaming to another).
    """

    def __init__(self, config: NetFTEmulatorConfig | None = None, source: WrenchSource | None = None,
                 status_source: StatusSource | None = None) -> None:
        self.config = config or NetFTEmulatorConfig()
        c = self.config
        if not 1 <= c.rate_hz <= 7000:
            raise ValueError(f"rate_hz must be 1–7000, got {c.rate_hz}")
        if not 1 <= c.records_per_datagram <= rdt.MAX_RECORDS_PER_DATAGRAM:
            raise ValueError(f"records_per_datagram must be 1–40, got {c.records_per_datagram}")
        self.source = source or constant((0.0,) * 6)
        self.status_source = status_source
        self.status = 0
        self.bias_counts = [0] * 6
        self.requests = self.bad_requests = self.datagrams_sent = self.records_sent = self.takeovers = 0
        self._client: tuple | None = None
        self._mode = rdt.Command.STOP
        self._remaining = 0  # records left in a finite request; 0 = until STOP
        self._seq = 0
        self._due_from = 0.0
        self._emitted = 0
        self._paused_until = 0.0
        self._t0 = time.monotonic()
        self._transport: asyncio.DatagramTransport | None = None
        self._http: asyncio.base_events.Server | None = None
        self._task: asyncio.Task | None = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._lock = threading.Lock()
        """Guards the stream's state (mode, sequence, counters) between the event loop and the pacer."""
        self._pacer: threading.Thread | None = None
        self._closing = threading.Event()
        self._wake = threading.Event()
        self.late_records = 0
        """Real-time records the pacer sent more than one period after their due time."""
        self.request_link: FaultyLink | None = None
        """Fault injection on the requests from the client (None: a perfect link)."""
        self.record_link: FaultyLink | None = None
        """Fault injection on the RDT datagrams to the client (None: a perfect link)."""

    # --- life cycle -------------------------------------------------------------------------

    async def start(self) -> None:
        loop = self._loop = asyncio.get_running_loop()
        family = socket.AF_INET6 if ":" in self.config.host else socket.AF_INET
        self._sock = socket.socket(family, socket.SOCK_DGRAM)
        self._sock.bind((self.config.host, self.config.port))
        self._sock.setblocking(False)
        self._transport, _ = await loop.create_datagram_endpoint(lambda: _RDTProtocol(self), sock=self._sock)
        if self.config.http_port is not None:
            self._http = await asyncio.start_server(self._serve_http, self.config.host, self.config.http_port)
        self._task = asyncio.create_task(self._stream(), name="netft-emulator")
        if self.config.paced:
            self._pacer = threading.Thread(target=self._pace, name="netft-pacer", daemon=True)
            self._pacer.start()

    async def close(self) -> None:
        self._closing.set()
        self._wake.set()
        if self._pacer is not None:
            await asyncio.to_thread(self._pacer.join, 2.0)
        if self._task is not None:
            self._task.cancel()
            try:
                await self._task
            except asyncio.CancelledError:
                pass
        if self._transport is not None:
            self._transport.close()
        if self._http is not None:
            self._http.close()
            await self._http.wait_closed()

    async def __aenter__(self) -> EmulatedNetFT:
        await self.start()
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.close()

    @property
    def port(self) -> int:
        assert self._transport is not None, "start() first"
        return self._transport.get_extra_info("sockname")[1]

    @property
    def http_port(self) -> int | None:
        if self._http is None:
            return None
        return self._http.sockets[0].getsockname()[1]

    @property
    def streaming(self) -> bool:
        return self._mode in rdt.STREAMING_COMMANDS

    # --- test hooks ---------------------------------------------------------------------------

    def set_status(self, word: int) -> None:
        """Status word sent in every record from now on."""
        self.status = word & 0xFFFFFFFF

    def trip_monitor_condition(self) -> None:
        """Latch the monitor condition, as a tripped threshold does (cleared by RDT 0x0041)."""
        self.status |= NetFTStatus.MONITOR_CONDITION_LATCHED | NetFTStatus.ERROR_SUMMARY

    def pause(self, seconds: float) -> None:
        """Go silent for ``seconds`` without telling the client (a cable pulled and put back)."""
        self._paused_until = time.monotonic() + seconds

    # --- RDT ----------------------------------------------------------------------------------

    def _on_request(self, data: bytes, addr: tuple) -> None:
        self.requests += 1
        try:
            req = rdt.decode_request(data)
        except RDTDecodeError:
            self.bad_requests += 1
            return
        cmd = req.command
        if cmd in rdt.STREAMING_COMMANDS:
            with self._lock:
                if self.streaming and self._client is not None and addr != self._client:
                    self.takeovers += 1
                self._client = addr
                self._mode = cmd
                self._remaining = req.sample_count
                self._seq = 0
                self._emitted = 0
                self._due_from = time.monotonic()
            self._wake.set()
        elif cmd is rdt.Command.STOP:
            with self._lock:
                self._mode = rdt.Command.STOP
        elif cmd is rdt.Command.SET_SOFTWARE_BIAS:
            self.bias_counts = self._raw_counts(time.monotonic())
        elif cmd is rdt.Command.RESET_THRESHOLD_LATCH:
            self.status &= ~int(NetFTStatus.MONITOR_CONDITION_LATCHED)
            if self.status == int(NetFTStatus.ERROR_SUMMARY):
                self.status = 0

    def _raw_counts(self, now: float) -> list[int]:
        c = self.config
        f_scale = c.counts_per_force / FORCE_UNITS_N[c.force_unit]
        t_scale = c.counts_per_torque / TORQUE_UNITS_NM[c.torque_unit]
        w = self.source(now - self._t0)
        return [int(round(w[i] * (f_scale if i < 3 else t_scale))) for i in range(6)]

    def _paced_mode(self) -> bool:
        return self.config.paced and self._mode is rdt.Command.START_REALTIME

    def _pace(self) -> None:
        """The sender thread: each real-time record at ``_due_from + n / rate``, evenly spaced."""
        spin = self.config.spin_s
        while not self._closing.is_set():
            with self._lock:
                active = self._paced_mode() and self._client is not None and self._transport is not None
                due = self._due_from + (self._emitted + 1) / self.config.rate_hz if active else 0.0
            if not active:
                self._wake.wait(0.01)
                self._wake.clear()
                continue
            now = time.monotonic()
            if due - now > spin:
                self._wake.wait(min(due - now - spin, 0.05))  # a START or a close wakes it early
                self._wake.clear()
                continue  # recompute: the stream may have restarted meanwhile
            while now < due:
                os.sched_yield()  # releases the GIL: the physics keeps running meanwhile
                now = time.monotonic()
            with self._lock:
                if not self._paced_mode() or self._client is None:
                    continue
                if now < self._paused_until:
                    self._due_from, self._emitted = now, 0
                    continue
                rate = self.config.rate_hz
                behind = int((now - self._due_from) * rate) - self._emitted
                if behind > rate // 10 + 1:  # stalled far behind: skip, as the box would not queue
                    self._emitted += behind - 1
                elif now - due > 1.0 / rate:
                    self.late_records += 1
                self._send(1, now)

    async def _stream(self) -> None:
        """Send what is due every millisecond: exact rate on average, whatever the loop's jitter
        (buffered mode, and real-time mode when not paced)."""
        while True:
            await asyncio.sleep(0.001)
            if not self.streaming or self._client is None or self._transport is None or self._paced_mode():
                continue
            now = time.monotonic()
            if now < self._paused_until:
                self._due_from = now
                self._emitted = 0
                continue
            rate = self.config.rate_hz
            due = int((now - self._due_from) * rate) - self._emitted
            if due > rate // 10 + 1:  # fell far behind (loop stalled): skip, as the box would not queue
                self._emitted += due - 1
                due = 1
            per = self.config.records_per_datagram if self._mode is rdt.Command.START_BUFFERED else 1
            with self._lock:
                while due >= per:
                    self._send(per, now)
                    due -= per
                    if not self.streaming:
                        break

    def _send(self, count: int, now: float) -> None:
        """Send ``count`` records in one datagram (with the lock held; from the loop or the pacer)."""
        ft_seq = int((now - self._t0) * INTERNAL_RATE_HZ)
        raw = self._raw_counts(now)
        counts = [r - b for r, b in zip(raw, self.bias_counts)]
        status = self.status | (self.status_source() & 0xFFFFFFFF if self.status_source is not None else 0)
        parts = []
        for _ in range(count):
            self._seq = (self._seq + 1) & 0xFFFFFFFF
            parts.append(rdt.encode_record(self._seq, ft_seq, status, counts))
        data, client, transport = b"".join(parts), self._client, self._transport
        in_loop = threading.current_thread() is not self._pacer
        if self.record_link is None:
            if in_loop:
                transport.sendto(data, client)
            else:  # the transport is the loop's; its socket is safe to send on from here
                try:
                    self._sock.sendto(data, client)
                except OSError:  # a full buffer or a vanished client: the box drops it too
                    pass
        elif in_loop:
            self.record_link.send(data, lambda d: transport.sendto(d, client))
        else:
            link = self.record_link
            self._loop.call_soon_threadsafe(link.send, data, lambda d: transport.sendto(d, client))
        self.datagrams_sent += 1
        self.records_sent += count
        self._emitted += count
        if self._remaining:
            self._remaining -= count
            if self._remaining <= 0:
                self._mode = rdt.Command.STOP

    # --- HTTP ---------------------------------------------------------------------------------

    def netftapi2_xml(self) -> str:
        c = self.config
        fields = {
            "runstat": f"0x{self.status:08X}",
            "runrate": str(INTERNAL_RATE_HZ),
            "setcfgsel": "1",
            "cfgnam": "cotrans emulator",
            "cfgcpf": f"{c.counts_per_force:g}",
            "cfgcpt": f"{c.counts_per_torque:g}",
            "scfgfu": c.force_unit,
            "scfgtu": c.torque_unit,
            "comrdte": "Enabled",
            "comrdtrate": str(c.rate_hz),
            "comrdtbsiz": str(c.records_per_datagram),
        }
        body = "".join(f"<{k}>{v}</{k}>" for k, v in fields.items())
        return f'<?xml version="1.0" encoding="utf-8"?>\n<netft>{body}</netft>\n'

    async def _serve_http(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        try:
            request = await asyncio.wait_for(reader.readline(), 2.0)
            while (await asyncio.wait_for(reader.readline(), 2.0)) not in (b"\r\n", b"\n", b""):
                pass
            parts = request.decode("latin-1").split()
            status, body, extra = "404 Not Found", "not found\n", ""
            if len(parts) >= 2 and parts[0] == "GET":
                url = urllib.parse.urlsplit(parts[1])
                if url.path == "/netftapi2.xml":
                    status, body = "200 OK", self.netftapi2_xml()
                    extra = "Content-Type: text/xml\r\n"
                elif url.path == "/comm.cgi":
                    ok = self._set_comm(urllib.parse.parse_qs(url.query))
                    status, body = ("302 Found", "") if ok else ("400 Bad Request", "bad setting\n")
                    extra = "Location: /comm.htm\r\n" if ok else ""
            data = body.encode()
            writer.write(
                f"HTTP/1.0 {status}\r\n{extra}Content-Length: {len(data)}\r\nConnection: close\r\n\r\n".encode() + data
            )
            await writer.drain()
        except (asyncio.TimeoutError, ConnectionError, UnicodeDecodeError):
            pass
        finally:
            writer.close()

    def _set_comm(self, query: dict[str, list[str]]) -> bool:
        try:
            if "comrdtrate" in query:
                rate = int(query["comrdtrate"][0])
                if not 1 <= rate <= 7000:
                    return False
                with self._lock:
                    self.config.rate_hz = rate
                    self._due_from, self._emitted = time.monotonic(), 0
                self._wake.set()
            if "comrdtbsiz" in query:
                size = int(query["comrdtbsiz"][0])
                if not 1 <= size <= rdt.MAX_RECORDS_PER_DATAGRAM:
                    return False
                self.config.records_per_datagram = size
        except ValueError:
            return False
        return True
