"""The receive thread of :class:`~drivers.ati_netft.client.NetFTClient` (``receive_thread=True``).

At 7000 datagrams/s one event-loop wake-up per datagram costs more than everything the client does
with the record (benchmarks/ft_ingest.py: a bare ``add_reader`` loop takes 2–4× the CPU of a bare
blocking ``recv`` loop). So in this mode a thread of its own owns the receive: a blocking ``recv_into``
into the client's one preallocated buffer, the arrival stamp from ``time.monotonic_ns()`` right after
it returns, and the client's decode, sequence check, stats and callbacks, all on this thread. Nothing
crosses to the event loop per record; what the loop must learn (the first record after a START, a
finished tare, samples for an ``async for``) crosses by ``loop.call_soon_threadsafe``, and only when
it is wanted.

Stopping: :meth:`ReceiveThread.request_stop` sets a flag and shuts the socket down for reading, which
wakes a blocked ``recv`` at once on Linux; the socket's receive timeout (``RECEIVE_TIMEOUT_S``) bounds
the wait where it does not. With a drain period the thread sleeps on the period's grid instead and a
:class:`threading.Event` wakes it.
"""

from __future__ import annotations

import asyncio
import logging
import socket
import struct
import threading
import time
from collections import deque
from typing import Any, Callable, Generic, TypeVar

from drivers.ati_netft import rdt

log = logging.getLogger(__name__)

RECEIVE_TIMEOUT_S = 0.1
"""The blocking receive gives up after this long and looks at the stop flag (s): the bound on how
long a stop waits where shutting the socket down does not wake the receive."""
JOIN_TIMEOUT_S = 1.0
"""How long ``stop()`` waits for the thread (s) before it closes the socket anyway and says so; the
thread only takes that long when an ``on_sample`` callback blocks (it then ends at its next receive)."""
ERROR_BACKOFF_S = 0.001
"""Pause after a socket error other than the timeout (s), so a persistent one cannot spin a core."""

_RECORD = rdt.RECORD_STRUCT
_SINGLE = rdt.RECORD_SIZE

T = TypeVar("T")


def set_receive_timeout(sock: socket.socket, seconds: float) -> None:
    """Make ``sock`` blocking with a kernel receive timeout (SO_RCVTIMEO): one syscall per ``recv``.

    Python's own ``settimeout`` would ``poll()`` before every ``recv`` (two syscalls a datagram); it is
    the fallback where SO_RCVTIMEO cannot be set.
    """
    sock.setblocking(True)
    sec = int(seconds)
    try:
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVTIMEO, struct.pack("@ll", sec, int((seconds - sec) * 1e6)))
    except (OSError, AttributeError, struct.error):
        sock.settimeout(seconds)


def call_now(callback: Callable[[], object]) -> None:
    """How the event-loop mode "calls on the loop": the receiving thread is the loop's."""
    callback()


def threadsafe_caller(loop: asyncio.AbstractEventLoop) -> Callable[[Callable[[], object]], None]:
    """How the receive thread calls on the loop: ``call_soon_threadsafe``, silent once the loop is
    closed (a client never stopped: nobody is left to tell)."""
    def call(callback: Callable[[], object]) -> None:
        try:
            loop.call_soon_threadsafe(callback)
        except RuntimeError:
            pass
    return call


class ReceiveThread:
    """A daemon thread that reads one socket until :meth:`request_stop`.

    Per datagram (``drain`` None): blocking ``recv_into(buffer)``; a 36-byte datagram (real-time mode)
    is unpacked in place and given to ``on_records(t_ns, records, count)``, any other length to
    ``on_datagram(view, t_ns)``, which validates it. ``on_error(exc)`` gets the socket errors (they are
    counted, never raised). Drained (``drain`` given): ``drain()`` every ``period_s`` on a fixed grid.
    Every callback runs on this thread.
    """

    def __init__(
        self,
        sock: socket.socket,
        buffer: bytearray,
        *,
        on_records: Callable[[int, Any, int], None],
        on_datagram: Callable[[memoryview, int], None],
        on_error: Callable[[Exception], None],
        drain: Callable[[], None] | None = None,
        period_s: float = 0.0,
        name: str = "netft-receive",
    ) -> None:
        self._sock, self._buffer = sock, buffer
        self._on_records, self._on_datagram, self._on_error = on_records, on_datagram, on_error
        self._drain, self._period_s = drain, period_s
        self._stopping = False
        self._wake = threading.Event()
        if drain is None:
            set_receive_timeout(sock, RECEIVE_TIMEOUT_S)
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)

    def start(self) -> None:
        self._thread.start()

    @property
    def ident(self) -> int | None:
        """The thread's ``threading.get_ident()`` once started: the thread every callback runs on."""
        return self._thread.ident

    def is_alive(self) -> bool:
        return self._thread.is_alive()

    def request_stop(self) -> None:
        """Ask the thread to end (from any thread; it does not wait). The socket is shut for reading."""
        self._stopping = True
        self._wake.set()
        try:
            self._sock.shutdown(socket.SHUT_RD)  # wakes a blocked recv (Linux); the timeout bounds it elsewhere
        except OSError:
            pass

    def join(self, timeout_s: float = JOIN_TIMEOUT_S) -> bool:
        """Block until the thread ends or ``timeout_s`` passes; True if it ended."""
        if self._thread.ident is not None:
            self._thread.join(timeout_s)
        return not self._thread.is_alive()

    def _run(self) -> None:
        body = self._receive_each if self._drain is None else self._drain_on_grid
        while not self._stopping:
            try:
                body()
            except Exception as exc:  # a bug below must not end the receive silently: say so, go on
                log.exception("Net F/T receive thread: unexpected error; receiving goes on")
                self._on_error(exc)
                time.sleep(ERROR_BACKOFF_S)

    def _receive_each(self) -> None:
        buf = self._buffer
        view = memoryview(buf)
        recv_into, monotonic_ns, unpack = self._sock.recv_into, time.monotonic_ns, _RECORD.unpack_from
        on_records, on_datagram = self._on_records, self._on_datagram
        while not self._stopping:
            try:
                n = recv_into(buf)
            except (BlockingIOError, InterruptedError, TimeoutError):  # the receive timeout: look at the flag
                continue
            except OSError as exc:
                if self._stopping:  # the socket was closed under us
                    return
                self._on_error(exc)
                time.sleep(ERROR_BACKOFF_S)
                continue
            t_ns = monotonic_ns()
            if n == _SINGLE:  # real-time mode: one record, the common case
                on_records(t_ns, (unpack(buf),), 1)
            elif n or not self._stopping:  # 0 bytes once stopping is the shutdown, not a datagram
                on_datagram(view[:n], t_ns)

    def _drain_on_grid(self) -> None:
        period, wait, drain, monotonic = self._period_s, self._wake.wait, self._drain, time.monotonic
        due = monotonic() + period
        while not self._stopping:
            delay = due - monotonic()
            if delay > 0 and wait(delay):
                return
            drain()
            due += period
            now = monotonic()
            if due <= now:  # held up (a slow callback, the GIL): skip the missed drains, keep the grid
                due = now + period - (now - due) % period


class LoopHandOff(Generic[T]):
    """Items from the receive thread to the event loop, coalesced: :meth:`put` (the thread) queues
    an item and asks the loop for one :meth:`flush` unless one is already asked for, so a burst costs
    one ``call_soon_threadsafe``; the flush (the loop) gives every queued item to ``deliver`` in order.

    At most ``maxlen`` items wait; beyond it the oldest go, counted in :attr:`dropped` (written by the
    thread only).
    """

    def __init__(self, loop: asyncio.AbstractEventLoop, maxlen: int, deliver: Callable[[T], None]) -> None:
        self._loop, self._deliver = loop, deliver
        self._items: deque[T] = deque(maxlen=maxlen)
        self._asked = False
        self.dropped = 0

    def put(self, item: T) -> None:
        """The receive thread."""
        items = self._items
        if len(items) == items.maxlen:
            self.dropped += 1
        items.append(item)
        if not self._asked:
            self._asked = True
            try:
                self._loop.call_soon_threadsafe(self.flush)
            except RuntimeError:  # the loop is closed: nobody is left to iterate
                pass

    def flush(self) -> None:
        """The event loop: deliver what has been queued. The flag drops first, so an item put while
        this runs either is delivered now or asks for the next flush; none is left behind."""
        self._asked = False
        items, deliver = self._items, self._deliver
        for _ in range(len(items)):  # what is there now: a thread still putting cannot keep us here
            deliver(items.popleft())
