"""How the Net F/T client receives: one read loop, and where and when it runs.

:class:`~drivers.ati_netft.client.NetFTClient` owns the socket and what is done with a record (decode,
sequence check, counters, callbacks); it hands the socket to a :class:`Receiver`, which decides on
which thread and how often it is read. Every receiver reads through the same loop,
:meth:`DatagramReader.read_until_empty`: datagrams into one preallocated buffer until the socket is
empty, a 36-byte one (real-time mode, the common case) unpacked in place.

The client's ``receive_thread`` × ``drain_period_s`` pick the receiver:

==================  ================================================  ==============================================
                    ``drain_period_s`` 0: each datagram as it comes   > 0: what has come, once a period
==================  ================================================  ==============================================
thread (default)    :class:`~.receive_thread.ThreadReceiver`:          the same thread, sleeping on the period's grid
                    a blocking ``recv_into`` per datagram
event loop          :class:`EventLoopReceiver`: ``loop.add_reader``    the same, on ``loop.call_at`` along the grid
==================  ================================================  ==============================================

Why not asyncio's datagram transport: it reads with ``recvfrom(256 KiB)``, a fresh 256 KiB allocation
per datagram, which glibc serves with mmap + mremap + munmap and a page fault (3 extra syscalls a
datagram under strace). With a period the records carry the kernel's receive time (SO_TIMESTAMPNS)
rather than the time they were read. What each mode costs at 7 kHz is in docs/performance.md
("Ingest").
"""

from __future__ import annotations

import asyncio
import logging
import socket
import struct
import time
from typing import Any, Callable, Protocol

from drivers.ati_netft import rdt

log = logging.getLogger(__name__)

RECEIVE_BUFFER_BYTES = 4 * 1024 * 1024
"""Socket receive buffer asked for. Each small datagram costs the kernel ~1 KB of buffer, so the
default (~200 KB) holds only ~30 ms of a 7000 Hz stream: one stall of the event loop and records
are dropped. The client reads everything as it comes, so a large buffer adds no latency."""
RECEIVE_CHUNK = 65536
"""The preallocated read buffer: larger than any UDP payload, so no datagram is ever truncated (a bad
one is reported with its real length)."""
MAX_READS_PER_WAKEUP = 64
"""Datagrams read per readiness of the event loop's reader before the loop gets a turn (a backlog must
not starve the loop)."""
MAX_READS_PER_DRAIN = 4096
"""Datagrams read per drain, and per call of the receive thread's loop (at 7 kHz a 5 ms drain finds
35; a backlog must not starve the loop)."""
SO_TIMESTAMPNS = getattr(socket, "SO_TIMESTAMPNS", 35)
"""Linux's receive timestamp option (and its control message type): the kernel stamps each datagram
with CLOCK_REALTIME as it arrives (Python 3.11's socket module does not name it)."""

_TIMESPEC = struct.Struct("@qq")
_ANCILLARY_BYTES = socket.CMSG_SPACE(_TIMESPEC.size)
_RECORD = rdt.RECORD_STRUCT
_SINGLE = rdt.RECORD_SIZE

OnRecords = Callable[[int, Any, int], None]
"""``(t_ns, records, count)``: the decoded records of one datagram that arrived at ``t_ns`` (monotonic ns)."""
OnDatagram = Callable[[memoryview, int], None]
"""``(data, t_ns)``: a datagram of any other length, to be validated."""


def enlarge_receive_buffer(sock: socket.socket | None) -> int:
    """Ask for ``RECEIVE_BUFFER_BYTES`` (forcing past rmem_max when privileged); return what we got."""
    if sock is None:
        return 0
    for option in (getattr(socket, "SO_RCVBUFFORCE", None), socket.SO_RCVBUF):
        if option is None:
            continue
        try:
            sock.setsockopt(socket.SOL_SOCKET, option, RECEIVE_BUFFER_BYTES)
            break
        except OSError:
            continue
    return sock.getsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF)


async def _resolve(host: str, port: int, family: int = 0) -> list[tuple]:
    """getaddrinfo for UDP: at once for an address literal, else in the loop's executor."""
    try:
        return socket.getaddrinfo(host, port, family, socket.SOCK_DGRAM, socket.IPPROTO_UDP, socket.AI_NUMERICHOST)
    except socket.gaierror:
        return await asyncio.get_running_loop().getaddrinfo(
            host, port, family=family, type=socket.SOCK_DGRAM, proto=socket.IPPROTO_UDP)


async def open_socket(host: str, port: int, bind_host: str | None) -> socket.socket:
    """A non-blocking UDP socket connected to (host, port), bound to ``bind_host`` if given."""
    infos = await _resolve(host, port)
    if not infos:
        raise OSError(f"getaddrinfo({host!r}) returned nothing")
    error: OSError | None = None
    for family, kind, proto, _, address in infos:
        sock = socket.socket(family, kind, proto)
        try:
            sock.setblocking(False)
            if bind_host:
                sock.bind((await _resolve(bind_host, 0, family))[0][4])
            sock.connect(address)
            return sock
        except OSError as exc:
            sock.close()
            error = exc
    assert error is not None
    raise error


def next_on_grid(due: float, now: float, period_s: float) -> float:
    """The next drain after one held up past ``due`` (s, any one clock): the missed ones are skipped and
    the grid of ``period_s`` through ``due`` is kept, so drains stay a period apart on average."""
    if due <= now:
        due = now + period_s - (now - due) % period_s
    return due


class DatagramReader:
    """One socket read into one preallocated buffer; every receiver reads through :meth:`read_until_empty`.

    Args:
        sock: the client's connected UDP socket (non-blocking, or blocking with a receive timeout).
        on_records: see :data:`OnRecords`; called for a 36-byte datagram, unpacked in place.
        on_datagram: see :data:`OnDatagram`; called for any other length.
        on_error: a socket error (counted by the client, never raised).
        on_batch: called after a :meth:`drain` that read something, once its records are delivered.
        kernel_stamps: stamp each datagram with the kernel's receive time (SO_TIMESTAMPNS, taken to the
            monotonic clock) instead of the time it was read; where the kernel gives none, the read time.
        name: for the log (the sensor's host).
    """

    def __init__(self, sock: socket.socket, *, on_records: OnRecords, on_datagram: OnDatagram,
                 on_error: Callable[[Exception], None], on_batch: Callable[[], None] | None = None,
                 kernel_stamps: bool = False, name: str = "") -> None:
        self.sock = sock
        self.buffer = bytearray(RECEIVE_CHUNK)
        self._view = memoryview(self.buffer)
        self.on_records, self.on_datagram, self.on_error, self.on_batch = on_records, on_datagram, on_error, on_batch
        self.kernel_stamps = kernel_stamps
        if kernel_stamps:
            try:
                sock.setsockopt(socket.SOL_SOCKET, SO_TIMESTAMPNS, 1)
            except OSError as exc:  # not Linux: samples carry the read time
                log.warning("Net F/T %s: no kernel receive timestamps (%s); arrival times are read times", name, exc)
        self.stopping = False
        """Set by the receiver's stop (any thread): the loop ends after the datagram it is on."""
        self.socket_errors = 0
        """Socket errors met (each also given to ``on_error``), written by the reading thread only."""

    def read_until_empty(self, max_reads: int) -> int:
        """Read datagrams until the socket has none (or, blocking, its receive timeout passes), a socket
        error, :attr:`stopping`, or ``max_reads``; returns how many were read."""
        buf, view, single, unpack = self.buffer, self._view, _SINGLE, _RECORD.unpack_from
        on_records, on_datagram = self.on_records, self.on_datagram
        stamped = self.kernel_stamps
        if stamped:
            recvmsg_into, buffers, unpack_ts = self.sock.recvmsg_into, [buf], _TIMESPEC.unpack_from
            realtime_to_monotonic = time.time_ns() - time.monotonic_ns()
        else:
            recv_into, monotonic_ns = self.sock.recv_into, time.monotonic_ns
        read = 0
        for _ in range(max_reads):
            try:
                if stamped:
                    n, ancillary, _flags, _addr = recvmsg_into(buffers, _ANCILLARY_BYTES)
                else:
                    n = recv_into(buf)
            except (BlockingIOError, InterruptedError, TimeoutError):  # empty, or the blocking receive's timeout
                break
            except OSError as exc:
                if not self.stopping:  # else the socket was shut or closed under us
                    self.socket_errors += 1
                    self.on_error(exc)
                break
            if not stamped:
                t_ns = monotonic_ns()
            elif ancillary and ancillary[0][1] == SO_TIMESTAMPNS:  # the only control message asked for
                sec, nsec = unpack_ts(ancillary[0][2])
                t_ns = sec * 1_000_000_000 + nsec - realtime_to_monotonic
            else:
                t_ns = time.monotonic_ns()
            read += 1
            if n == single:
                on_records(t_ns, (unpack(buf),), 1)
            elif n or not self.stopping:  # 0 bytes once stopping is the shutdown, not a datagram
                on_datagram(view[:n], t_ns)
            if self.stopping:  # a consumer stopped the client, or the receiver is ending
                break
        return read

    def drain(self) -> int:
        """Read what has arrived (at most ``MAX_READS_PER_DRAIN``), then ``on_batch`` if anything came."""
        read = self.read_until_empty(MAX_READS_PER_DRAIN)
        if read and not self.stopping and self.on_batch is not None:
            self.on_batch()
        return read


class Receiver(Protocol):
    """Where and when a :class:`DatagramReader` reads; the client starts it once and stops it once.

    Attributes:
        off_loop: the reader's callbacks run off the event loop (then they reach it with :attr:`call_in_loop`).
        call_in_loop: runs a callback on the event loop, from the thread the callbacks run on.
    """

    off_loop: bool
    call_in_loop: Callable[[Callable[[], object]], object]

    def start(self) -> None:
        """Begin reading (the event loop's thread)."""

    def request_stop(self) -> None:
        """Stop reading, without waiting (any thread; idempotent): no read starts after it returns,
        one under way ends after its datagram."""

    async def stop(self, timeout_s: float) -> bool:
        """:meth:`request_stop`, then wait up to ``timeout_s`` (s) without blocking the loop; True if it ended."""

    def join(self, timeout_s: float) -> bool:
        """Block up to ``timeout_s`` (s) until reading has ended; True if it has."""

    @property
    def running(self) -> bool:
        """Started and not ended."""

    @property
    def thread_ident(self) -> int | None:
        """``threading.get_ident()`` of the thread the callbacks run on, if not the event loop's."""


def call_now(callback: Callable[[], object]) -> None:
    """How a receiver on the event loop "calls on the loop": the reading thread is the loop's."""
    callback()


class EventLoopReceiver:
    """The event loop reads (``receive_thread=False``): at each readiness of the socket, up to
    ``MAX_READS_PER_WAKEUP`` datagrams (``period_s`` 0), or a :meth:`DatagramReader.drain` every
    ``period_s`` on a fixed grid (``loop.call_at``). Nothing but the loop touches the client."""

    off_loop = False
    call_in_loop = staticmethod(call_now)
    thread_ident = None

    def __init__(self, loop: asyncio.AbstractEventLoop, reader: DatagramReader, period_s: float = 0.0) -> None:
        self._loop, self._reader, self._period_s = loop, reader, period_s
        self._handle: asyncio.TimerHandle | None = None
        self._due = 0.0
        self._fd: int | None = None

    def start(self) -> None:
        loop = self._loop
        if self._period_s > 0:
            self._due = loop.time() + self._period_s
            self._handle = loop.call_at(self._due, self._on_timer)
        else:
            self._fd = self._reader.sock.fileno()
            loop.add_reader(self._fd, self._reader.read_until_empty, MAX_READS_PER_WAKEUP)

    def _on_timer(self) -> None:
        reader = self._reader
        if reader.stopping:
            return
        reader.drain()
        if reader.stopping:  # a consumer stopped the client
            return
        loop = self._loop
        self._due = next_on_grid(self._due + self._period_s, loop.time(), self._period_s)
        self._handle = loop.call_at(self._due, self._on_timer)

    def request_stop(self) -> None:
        self._reader.stopping = True
        if self._handle is not None:
            self._handle.cancel()
            self._handle = None
        fd, self._fd = self._fd, None
        if fd is not None and not self._loop.is_closed():
            self._loop.remove_reader(fd)

    async def stop(self, timeout_s: float = 0.0) -> bool:
        self.request_stop()
        return True

    def join(self, timeout_s: float = 0.0) -> bool:
        return not self.running

    @property
    def running(self) -> bool:
        return self._fd is not None or self._handle is not None
