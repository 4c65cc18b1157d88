"""Asyncio RDT client for the ATI Net F/T and Ethernet Axia.

Usage::

    cal = await asyncio.to_thread(fetch_calibration, "192.168.1.1")
    async with NetFTClient("192.168.1.1", calibration=cal) as ft:
        async for sample in ft.samples():
            print(sample.wrench)          # N and N·m, tool order Fx Fy Fz Tx Ty Tz

The client's settings are two frozen records: :class:`StreamSettings`, how it runs RDT with the box
(``NetFTClient(host, stream=StreamSettings(buffered=True))``), and :class:`ReceiveSettings`, how it
reads the socket and hands the samples on (``reception=ReceiveSettings(drain_period_s=0.001)``).

What it does about the ways RDT goes wrong:

* START travels over lossy UDP: it is retried (``start_retries`` × ``start_timeout_s``) until the
  first record arrives, else :class:`NetFTTimeout`.
* Every record's rdt_sequence is checked with a wrap-safe signed 32-bit difference: gaps count as
  lost, a repeat as duplicate, an older one as out of order (both dropped); the tracking restarts on
  every START, when the box's sequence restarts at 1, and on a jump too far to be loss or lateness
  (one corrupted sequence number must not make every later record look old).
* A datagram of the wrong length or with garbage is counted (``bad_datagrams``) and skipped; the
  client never stops on a packet. A non-zero status word is counted (``error_status``) and kept.
* No record for ``stale_timeout_s``: the link is stale; with ``auto_restart`` START is sent again.
  If the box answers at once, it was alive and streaming to someone else — RDT serves one client and
  the newest START wins — so the client says so (``takeovers``, a warning) and takes the stream back.
* STOP is sent on :meth:`stop`, also when the task running the client is cancelled, and when
  :meth:`start` is cancelled or gives up after its START went out.

Receiving is :mod:`.receive`'s: the client hands its socket to a receiver, which reads it on a
thread of the client's own (``reception.receive_thread``, the default, :mod:`.receive_thread`: the event
loop does not wake per datagram) or on the event loop (``loop.add_reader``), each datagram as it comes
or, with ``drain_period_s``, what has come once a period, stamped with the kernel's receive time. Every
receiver reads through one loop into one preallocated buffer and decodes in place. The event loop keeps
everything asyncio-bound: START and its retries, the stale watchdog and its restarts, bias and tare,
``samples()``, STOP. What crosses from the thread to the loop does so by ``call_soon_threadsafe`` and
only when it is awaited: the first record after a START, a finished tare, and, coalesced, the samples
for an ``async for`` (nothing when no one iterates). What each mode costs at 7 kHz is in
docs/performance.md ("Ingest").

Threads, in short: with ``reception.receive_thread`` (True) ``on_sample`` and ``on_batch`` run on the
receive thread (:attr:`NetFTClient.receive_thread_ident`), not on the event loop, so what they touch must
be safe to touch from there; with it False they run on the event loop. ``samples()``
yields on the event loop in both modes. The counters (:attr:`NetFTClient.stats`, ``latest``,
``stale``) are written by the thread that receives and may be read from any: each is a whole value
(plain Python objects under the GIL), but two of them read together may be a datagram apart (``good``
already counting a record whose gap ``lost`` does not count yet).
"""

from __future__ import annotations

import asyncio
import logging
import math
import socket
import time
from collections import deque
from dataclasses import asdict, dataclass
from typing import AsyncIterator, Callable, NamedTuple

from contract.settings import section, validate_settings
from drivers.ati_netft import rdt
from drivers.ati_netft.calibration import Calibration
from drivers.ati_netft.errors import NetFTConfigError, NetFTError, NetFTTimeout, RDTDecodeError
from drivers.ati_netft.receive import (DatagramReader, EventLoopReceiver, Receiver, call_now, enlarge_receive_buffer,
                                       open_socket)
from drivers.ati_netft.receive_thread import JOIN_TIMEOUT_S, LoopHandOff, ThreadReceiver
from drivers.sequence import SequenceTracker

log = logging.getLogger(__name__)

STREAM_FIRST_SEQUENCE = 1
"""Every stream starts at rdt_sequence 1: a backward jump to it is the box restarting, not reordering."""


class Sample(NamedTuple):
    """One record, converted.

    Attributes:
        t_ns: host arrival time, ``time.monotonic_ns()``.
        rdt_sequence: the record's position in the stream (restarts at 1 on every START).
        ft_sequence: the box's internal sample counter (7000 Hz on the Net F/T).
        status: the status word (0 = healthy).
        wrench: Fx, Fy, Fz (N), Tx, Ty, Tz (N·m), in the sensor frame, tare removed.
    """

    t_ns: int
    rdt_sequence: int
    ft_sequence: int
    status: int
    wrench: tuple[float, float, float, float, float, float]


@dataclass
class LinkStats:
    """Counters of one client (they are never reset, except the rate window). Written by the thread
    that receives, plus the event loop for its own (``starts``, ``restarts``, ``takeovers``,
    ``queue_overflow``, ``rate_hz``); read them from anywhere (see the module docstring)."""

    good: int = 0
    lost: int = 0
    out_of_order: int = 0
    duplicate: int = 0
    bad_datagrams: int = 0
    error_status: int = 0
    starts: int = 0
    restarts: int = 0
    takeovers: int = 0
    sequence_restarts: int = 0
    """Sequence jumps too far either way to be loss or lateness (the box restarted, or a corrupted
    sequence number): tracking resynchronises on the new value, nothing is dropped."""
    outages: int = 0
    """Times the stream went stale and came back (the box renumbers a restarted stream)."""
    outage_s: float = 0.0
    """Total time between the last record before each outage and the first one after it (s):
    what was lost inside an outage is known by its duration, not by sequence."""
    queue_overflow: int = 0
    callback_errors: int = 0
    last_status: int = 0
    last_error: str = ""
    rate_hz: float = 0.0

    def as_dict(self) -> dict:
        return asdict(self)


@dataclass(frozen=True)
class StreamSettings:
    """How the client runs RDT with one box: where from, which stream, and what it does when the
    stream does not come or stops."""

    bind_host: str | None = None
    """The local address to send from and receive on — on a real cell this machine's address on the
    sensor's network. None: the kernel's choice for reaching the host; the socket is connected to the
    sensor either way, so it is bound to one address (never every interface) and the kernel passes it
    datagrams from the sensor only."""
    buffered: bool = False
    """Buffered streaming (RDT 0x0003, several records per datagram) instead of real-time (0x0002)."""
    start_retries: int = 10
    """START attempts before :class:`NetFTTimeout` (≥ 1): START travels over lossy UDP."""
    start_timeout_s: float = 0.1
    """Wait for the first record after each START (s, > 0)."""
    stale_timeout_s: float = 0.25
    """No record for this long marks the link stale (s, > 0); the watchdog looks every half of it."""
    auto_restart: bool = True
    """Send START again while the link is stale (and take the stream back from another client)."""

    def validate(self) -> None:
        """Refuse a count or a time that cannot run (each error names its field)."""
        if self.start_retries < 1:
            raise NetFTConfigError("start_retries", f"must be at least 1 START attempt, got {self.start_retries}")
        for name in ("start_timeout_s", "stale_timeout_s"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise NetFTConfigError(name, f"must be a positive number of seconds, got {value!r}")


@dataclass(frozen=True)
class ReceiveSettings:
    """How the client reads its socket and hands the samples on (:mod:`.receive`)."""

    receive_thread: bool = True
    """True (the bridge's way): a thread of the client's own receives
    (:class:`~.receive_thread.ThreadReceiver`: blocking ``recv_into``, one per datagram, or the drain
    with ``drain_period_s``) and runs the callbacks; the event loop does not wake per datagram (about
    half the CPU of the event loop's reader at 7 kHz, docs/performance.md). False: the event loop
    receives (:class:`~.receive.EventLoopReceiver`: ``loop.add_reader``, or its timer with
    ``drain_period_s``) and runs the callbacks; nothing but the loop touches the client."""
    drain_period_s: float = 0.0
    """0 reads each datagram as it arrives: one wake-up per datagram (of the receive thread, or of the
    event loop), the least latency. > 0 (up to 0.1 s) reads whatever has arrived every this many seconds
    instead: one wake-up per period whatever the rate (at 7 kHz, 1 ms reads 7 records a wake-up), for up
    to a period of latency. Each sample's ``t_ns`` is then the kernel's receive time (SO_TIMESTAMPNS,
    taken to the monotonic clock), so arrival times stay true; where the kernel gives none, the read time."""
    queue_size: int = 20_000
    """Samples each ``samples()`` iterator buffers (≥ 1); when a consumer falls behind the oldest go
    (counted in ``queue_overflow``)."""

    def validate(self) -> None:
        """Refuse a drain period out of range or an empty queue (each error names its field)."""
        if not 0.0 <= self.drain_period_s <= 0.1:
            raise NetFTConfigError("drain_period_s", f"must be 0 (read each datagram) or up to 0.1 s, "
                                                     f"got {self.drain_period_s}")
        if self.queue_size < 1:
            raise NetFTConfigError("queue_size", f"must hold at least 1 sample, got {self.queue_size}")


_new_tuple = tuple.__new__


class NetFTClient:
    """RDT client; see the module docstring.

    Args:
        host: the sensor's address.
        port: its RDT port (49152).
        calibration: counts per unit and units; required (see :mod:`.calibration`).
        stream: how to run RDT with the box (:class:`StreamSettings`).
        reception: how to read the socket and hand the samples on (:class:`ReceiveSettings`).
        on_sample: called with every good :class:`Sample`, in order: on the receive thread with
            ``reception.receive_thread`` (so off the event loop: what it touches must be thread-safe, and
            it must not call into asyncio but through ``loop.call_soon_threadsafe``), else on the event
            loop. Its time is the receive path's: a slow callback delays the records after it.
        on_batch: called after each drain (only with ``reception.drain_period_s`` > 0) once its samples
            have been delivered, on the same thread as ``on_sample``: a consumer that publishes per batch
            does it here.

    Raises:
        NetFTError: no calibration; :class:`~.errors.NetFTConfigError` a setting out of range, named
            by its dotted field (``reception.drain_period_s``).
    """

    def __init__(
        self,
        host: str,
        port: int = rdt.RDT_PORT,
        *,
        calibration: Calibration,
        stream: StreamSettings = StreamSettings(),
        reception: ReceiveSettings = ReceiveSettings(),
        on_sample: Callable[[Sample], None] | None = None,
        on_batch: Callable[[], None] | None = None,
    ) -> None:
        if calibration is None:
            raise NetFTError("a calibration is required: read it with fetch_calibration() or configure it")
        with section("stream"):
            validate_settings(stream)
        with section("reception"):
            validate_settings(reception)
        self.host, self.port = host, port
        self.calibration = calibration
        self.stream = stream
        self.reception = reception
        self.on_sample = on_sample
        self.on_batch = on_batch
        self._receiver: Receiver | None = None
        self._hand_off: LoopHandOff[Sample] | None = None
        self._handoff_dropped_seen = 0
        self._call_in_loop: Callable[[Callable[[], object]], object] = call_now
        """Runs a callback on the event loop from the receiving thread (the receiver's ``call_in_loop``)."""
        self.stats = LinkStats()
        self.latest: Sample | None = None
        self.stale = True
        self._scales = calibration.scales()
        self._tare = (0.0,) * 6
        self._sequence = SequenceTracker(restart_at=STREAM_FIRST_SEQUENCE)
        self._reset_sequence = False
        """Set by a START (the event loop), acted on before the next record by the receiving thread,
        which alone touches the tracker."""
        self._first = asyncio.Event()
        self._queues: list[deque[Sample]] = []
        self._wakeups: list[asyncio.Event] = []
        self._taps: tuple[Callable[[Sample], None], ...] = ()
        """Replaced, never mutated: the receive thread may be iterating the old one."""
        self._sock: socket.socket | None = None
        self._awaiting_first = False
        self._watchdog: asyncio.Task | None = None
        self._last_rx_ns = 0
        self._rate_count = 0
        """Records received, ever: written by the receiving thread only (the watchdog keeps its own mark)."""
        self._rate_mark = 0
        self._rate_t0 = time.monotonic_ns()
        self._closing = False
        self.receive_buffer_bytes = 0

    # --- life cycle -------------------------------------------------------------------------

    async def start(self) -> None:
        """Open the socket, start the receiver (the thread, or the loop's reader or timer), start
        streaming (with retries) and the stale watchdog. The event loop's; call it once."""
        loop = asyncio.get_running_loop()
        sock = self._sock = await open_socket(self.host, self.port, self.stream.bind_host)
        self.receive_buffer_bytes = enlarge_receive_buffer(sock)
        reader = DatagramReader(sock, on_records=self._on_records, on_datagram=self._on_datagram,
                                on_error=self._socket_error, on_batch=self._on_batch if self.on_batch else None,
                                kernel_stamps=self.reception.drain_period_s > 0, name=self.host)
        period = self.reception.drain_period_s
        receiver: Receiver = (ThreadReceiver(loop, reader, period, name=f"netft-receive-{self.host}")
                              if self.reception.receive_thread else EventLoopReceiver(loop, reader, period))
        if receiver.off_loop:  # the samples for an ``async for`` cross to the loop in bursts
            self._hand_off = LoopHandOff(loop, self.reception.queue_size, self._enqueue)
        self._receiver, self._call_in_loop = receiver, receiver.call_in_loop
        receiver.start()
        try:
            await self._start_stream()
        except BaseException:  # cancelled or refused while waiting for the first record
            self._send_stop()  # a START may have reached the box, which would stream on to nobody
            self._close_socket()
            raise
        self._watchdog = asyncio.create_task(self._watch(), name=f"netft-watchdog-{self.host}")

    @property
    def receiver(self) -> Receiver | None:
        """What reads the socket (:mod:`.receive`), None before :meth:`start`."""
        return self._receiver

    @property
    def receive_thread_ident(self) -> int | None:
        """``threading.get_ident()`` of the thread that runs ``on_sample`` and ``on_batch`` with
        ``reception.receive_thread`` (None before :meth:`start`, and in event-loop mode: the loop's thread)."""
        return None if self._receiver is None else self._receiver.thread_ident

    async def stop(self) -> None:
        """Send STOP (twice: UDP), end the receive thread (waiting for it without blocking the loop,
        up to ``JOIN_TIMEOUT_S``) and close. Safe to call more than once, and when cancelled."""
        self._closing = True
        try:
            if self._watchdog is not None:
                self._watchdog.cancel()
                try:
                    await self._watchdog
                except asyncio.CancelledError:
                    pass
                self._watchdog = None
            self._send_stop()
            receiver = self._receiver
            if receiver is not None and not await receiver.stop(JOIN_TIMEOUT_S):
                log.warning("Net F/T %s: the receive thread did not end in %.1f s (a blocking on_sample?)",
                            self.host, JOIN_TIMEOUT_S)
        finally:
            self._close_socket()
            if self._hand_off is not None:
                self._hand_off.flush()  # what the thread received before it ended reaches the iterators
            for event in self._wakeups:
                event.set()

    def _close_socket(self) -> None:
        """Stop the receiver and close the socket; a receive thread still running ends at its next
        receive (a recv on the closed socket fails and it finds the stop flag)."""
        sock, self._sock = self._sock, None
        if sock is None:
            return
        if self._receiver is not None:
            self._receiver.request_stop()
        sock.close()

    async def __aenter__(self) -> NetFTClient:
        await self.start()
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.stop()

    # --- commands -----------------------------------------------------------------------------

    def _send(self, command: rdt.Command, count: int = 0) -> None:
        if self._sock is None:
            raise NetFTError("the client is not started (or already stopped)")
        self._sendto(rdt.encode_request(command, count))

    def _send_stop(self) -> None:
        """STOP, twice (UDP may lose one), while the socket is open."""
        if self._sock is not None:
            stop = rdt.encode_request(rdt.Command.STOP)
            self._sendto(stop)
            self._sendto(stop)

    def _sendto(self, data: bytes) -> None:
        try:
            self._sock.send(data)  # 8 bytes on a UDP socket: it never blocks
        except OSError as exc:  # e.g. a pending ICMP port unreachable; keep going, say so
            self._socket_error(exc)

    def _socket_error(self, exc: Exception) -> None:
        """Counted, never raised (any thread). An OSError is typically ICMP port unreachable on the
        connected socket: RDT disabled, wrong host; keep going, say so."""
        self.stats.last_error = f"socket error: {exc}" if isinstance(exc, OSError) else f"receive error: {exc!r}"

    async def _start_stream(self) -> int:
        """START until the first record arrives; returns the number of attempts it took."""
        settings = self.stream
        command = rdt.Command.START_BUFFERED if settings.buffered else rdt.Command.START_REALTIME
        self._reset_sequence = True  # the box restarts rdt_sequence at 1
        for attempt in range(1, settings.start_retries + 1):
            self._first.clear()
            self._awaiting_first = True
            self._send(command)
            self.stats.starts += 1
            try:
                # Not wait_for: on Python 3.11 it returns instead of raising when the first record comes
                # in the same turn as a cancellation, and the cancelled task would stream on.
                async with asyncio.timeout(settings.start_timeout_s):
                    await self._first.wait()
                return attempt
            except TimeoutError:
                continue
        raise NetFTTimeout(
            f"no RDT data from {self.host}:{self.port} after {settings.start_retries} START requests "
            f"({settings.start_timeout_s * 1e3:.0f} ms each); check the address, that RDT is enabled, and the firewall"
        )

    async def bias(self) -> None:
        """Hardware bias: the box zeroes its current reading (RDT 0x0042). A software tare would
        then subtract the load twice, so it is cleared."""
        self._send(rdt.Command.SET_SOFTWARE_BIAS)
        self.clear_tare()

    def clear_tare(self) -> None:
        """Forget the software tare."""
        self._tare = (0.0,) * 6

    async def reset_latch(self) -> None:
        """Clear a latched monitor condition (RDT 0x0041)."""
        self._send(rdt.Command.RESET_THRESHOLD_LATCH)

    @property
    def tares_collecting(self) -> int:
        """Tares collecting samples now (:meth:`tare`): each one is a tap on the receive path until it
        has its samples or times out."""
        return len(self._taps)

    async def tare(self, samples: int = 100, timeout_s: float = 2.0) -> tuple[float, ...]:
        """Software tare: the mean of the next ``samples`` readings is subtracted from now on.

        Its tap runs where the samples are delivered (the receive thread, or the loop), collects
        exactly ``samples`` and completes a future on the event loop."""
        collected: list[tuple[float, ...]] = []
        done = asyncio.get_running_loop().create_future()
        old = self._tare

        def finish() -> None:  # the event loop
            if not done.done():  # a timeout has cancelled it
                done.set_result(None)

        def tap(s: Sample) -> None:  # the receiving thread
            if len(collected) < samples:
                collected.append(tuple(w + o for w, o in zip(s.wrench, old)))  # undo the old tare
                if len(collected) == samples:
                    self._call_in_loop(finish)

        self._taps = (*self._taps, tap)
        try:
            await asyncio.wait_for(done, timeout_s)
        except asyncio.TimeoutError:
            raise NetFTTimeout(f"tare needed {samples} samples but got {len(collected)} in {timeout_s} s") from None
        finally:
            self._taps = tuple(t for t in self._taps if t is not tap)
        n = len(collected)
        self._tare = tuple(sum(c[i] for c in collected) / n for i in range(6))
        return self._tare

    # --- receive ------------------------------------------------------------------------------

    def _on_batch(self) -> None:
        """After a drain that read something (``reception.drain_period_s``), on the receiving thread."""
        try:
            self.on_batch()
        except Exception as exc:  # as for on_sample: a consumer's bug must not stop the stream
            self.stats.callback_errors += 1
            self.stats.last_error = f"on_batch raised {exc!r}"

    def _on_datagram(self, data: bytes | memoryview, t_ns: int | None = None) -> None:
        """One datagram (any length: validated here)."""
        if t_ns is None:
            t_ns = time.monotonic_ns()
        try:
            records = rdt.iter_datagram(data)
        except RDTDecodeError as exc:
            self.stats.bad_datagrams += 1
            self.stats.last_error = str(exc)
            return
        self._on_records(t_ns, records, len(records))

    def _on_records(self, t_ns: int, records, count: int) -> None:
        """The decoded records of one datagram that arrived at ``t_ns`` (the receiving thread)."""
        stats = self.stats
        sx, sy, sz, tx, ty, tz = self._scales
        o0, o1, o2, o3, o4, o5 = self._tare
        track = self._sequence
        if self._reset_sequence:
            self._reset_sequence = False
            track.reset()
        accept = track.accept
        for seq, ft_seq, status, fx, fy, fz, mx, my, mz in records:
            if not accept(seq):
                continue
            if status:
                stats.error_status += 1
                stats.last_status = status
            stats.good += 1
            # tuple.__new__ straight away: Sample(...) would go through the NamedTuple's Python __new__
            self._deliver(_new_tuple(Sample, (
                t_ns, seq, ft_seq, status,
                (fx * sx - o0, fy * sy - o1, fz * sz - o2, mx * tx - o3, my * ty - o4, mz * tz - o5),
            )))
        stats.lost, stats.duplicate = track.lost, track.duplicates
        stats.out_of_order, stats.sequence_restarts = track.late, track.resyncs
        if self.stale:
            if self._last_rx_ns:
                stats.outages += 1
                stats.outage_s += (t_ns - self._last_rx_ns) * 1e-9
            self.stale = False
        self._last_rx_ns = t_ns
        self._rate_count += count
        if self._awaiting_first:
            self._awaiting_first = False
            self._call_in_loop(self._first.set)

    def _deliver(self, sample: Sample) -> None:
        """One good sample (the receiving thread): ``latest``, ``on_sample``, the taps, and the
        iterators, if any (with the receive thread through the loop hand-off: nothing when none)."""
        self.latest = sample
        if self.on_sample is not None:
            try:
                self.on_sample(sample)
            except Exception as exc:  # a consumer's bug must not cost the other records or consumers
                self.stats.callback_errors += 1
                if self.stats.callback_errors == 1:
                    log.exception("Net F/T %s: on_sample raised; further errors are only counted", self.host)
                self.stats.last_error = f"on_sample raised {exc!r}"
        if self._taps:
            for tap in self._taps:
                tap(sample)
        if self._queues:
            if self._hand_off is None:
                self._enqueue(sample)
            else:
                self._hand_off.put(sample)

    def _enqueue(self, sample: Sample) -> None:
        """Give one sample to every iterator (the event loop)."""
        hand_off = self._hand_off
        if hand_off is not None and hand_off.dropped != self._handoff_dropped_seen:  # the thread's count
            self.stats.queue_overflow += hand_off.dropped - self._handoff_dropped_seen
            self._handoff_dropped_seen = hand_off.dropped
        for q, wake in zip(self._queues, self._wakeups):
            if len(q) == q.maxlen:
                self.stats.queue_overflow += 1
            q.append(sample)
            wake.set()

    async def samples(self) -> AsyncIterator[Sample]:
        """Every good sample from now on, in order, until the client stops; yielded on the event loop
        in both modes (with the receive thread, handed over in bursts: one loop wake-up per burst)."""
        q: deque[Sample] = deque(maxlen=self.reception.queue_size)
        wake = asyncio.Event()
        self._queues.append(q)
        self._wakeups.append(wake)
        try:
            while True:
                while q:
                    yield q.popleft()
                if self._closing:
                    return
                wake.clear()
                await wake.wait()
        finally:
            i = self._queues.index(q)
            del self._queues[i], self._wakeups[i]

    # --- watchdog -----------------------------------------------------------------------------

    async def _watch(self) -> None:
        stale_timeout_s, auto_restart = self.stream.stale_timeout_s, self.stream.auto_restart
        period = stale_timeout_s / 2
        while True:
            await asyncio.sleep(period)
            now = time.monotonic_ns()
            elapsed = (now - self._rate_t0) * 1e-9
            if elapsed >= 1.0:
                count = self._rate_count
                self.stats.rate_hz = (count - self._rate_mark) / elapsed
                self._rate_mark, self._rate_t0 = count, now
            if (now - self._last_rx_ns) * 1e-9 <= stale_timeout_s:
                continue
            if not self.stale:
                self.stale = True
                log.warning("Net F/T %s: no data for %.0f ms, link stale", self.host, stale_timeout_s * 1e3)
            if not auto_restart:
                continue
            try:
                attempts = await self._start_stream()
            except NetFTTimeout as exc:
                self.stats.last_error = str(exc)
                continue
            self.stats.restarts += 1
            if attempts == 1:
                self.stats.takeovers += 1
                log.warning(
                    "Net F/T %s stopped streaming to us but answered a restart at once: another client "
                    "probably took the stream (RDT serves one client; the newest START wins). "
                    "We took it back; stop the other client.",
                    self.host,
                )
