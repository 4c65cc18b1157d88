"""The receive thread of :class:`~drivers.ati_netft.client.NetFTClient` (``receive_thread=True``, the default).

At 7000 datagrams/s one event-loop wake-up per datagram costs more than everything the client does
with the record (docs/performance.md, "Ingest"). So in this mode a thread of its own reads the socket
(:class:`~drivers.ati_netft.receive.DatagramReader`: a blocking ``recv_into`` into the one preallocated
buffer, the arrival stamp from ``time.monotonic_ns()`` right after it returns) and runs the client's
decode, sequence check, stats and callbacks, all on this thread. Nothing crosses to the event loop per
record; what the loop must learn (the first record after a START, a finished tare, samples for an
``async for``) crosses by ``loop.call_soon_threadsafe`` (:func:`threadsafe_caller`, :class:`LoopHandOff`),
and only when it is wanted.

Stopping: :meth:`ThreadReceiver.request_stop` sets the reader's flag and shuts the socket down for
reading, which wakes a blocked ``recv`` at once on Linux; the socket's receive timeout
(``RECEIVE_TIMEOUT_S``) bounds the wait where it does not. With a drain period the thread sleeps on the
period's grid instead and a :class:`threading.Event` wakes it.
"""

from __future__ import annotations

import asyncio
import logging
import socket
import struct
import threading
import time
from collections import deque
from typing import Callable, Generic, TypeVar

from drivers.ati_netft.receive import MAX_READS_PER_DRAIN, DatagramReader, next_on_grid

log = logging.getLogger(__name__)

RECEIVE_TIMEOUT_S = 0.1
"""The blocking receive gives up after this long and looks at the stop flag (s): the bound on how
long a stop waits where shutting the socket down does not wake the receive."""
JOIN_TIMEOUT_S = 1.0
"""How long ``stop()`` waits for the thread (s) before it closes the socket anyway and says so; the
thread only takes that long when an ``on_sample`` callback blocks (it then ends at its next receive)."""
ERROR_BACKOFF_S = 0.001
"""Pause after a socket error other than the timeout (s), so a persistent one cannot spin a core."""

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


def threadsafe_caller(loop: asyncio.AbstractEventLoop) -> Callable[[Callable[[], object]], None]:
    """How the receive thread calls on the loop: ``call_soon_threadsafe``, silent once the loop is
    closed (a client never stopped: nobody is left to tell)."""
    def call(callback: Callable[[], object]) -> None:
        try:
            loop.call_soon_threadsafe(callback)
        except RuntimeError:
            pass
    return call


class ThreadReceiver:
    """A daemon thread that reads through ``reader`` until :meth:`request_stop` (a
    :class:`~drivers.ati_netft.receive.Receiver`).

    ``period_s`` 0: the socket is made blocking (with ``RECEIVE_TIMEOUT_S``) and each datagram is read
    as it comes. > 0: the socket stays non-blocking and the thread drains it every ``period_s`` on a
    fixed grid. Every callback of the reader runs on this thread; an unexpected error in one is logged,
    given to the reader's ``on_error``, and the reading goes on.
    """

    off_loop = True

    def __init__(self, loop: asyncio.AbstractEventLoop, reader: DatagramReader, period_s: float = 0.0,
                 name: str = "netft-receive") -> None:
        self._reader, self._period_s = reader, period_s
        self.call_in_loop = threadsafe_caller(loop)
        self._wake = threading.Event()
        if not period_s:
            set_receive_timeout(reader.sock, RECEIVE_TIMEOUT_S)
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)

    def start(self) -> None:
        self._thread.start()

    @property
    def thread_ident(self) -> int | None:
        """The thread's ``threading.get_ident()`` once started: the thread every callback runs on."""
        return self._thread.ident

    @property
    def running(self) -> bool:
        return self._thread.is_alive()

    def request_stop(self) -> None:
        """Ask the thread to end (from any thread; it does not wait). The socket is shut for reading."""
        self._reader.stopping = True
        self._wake.set()
        try:
            self._reader.sock.shutdown(socket.SHUT_RD)  # wakes a blocked recv (Linux); the timeout bounds it elsewhere
        except OSError:
            pass

    async def stop(self, timeout_s: float = JOIN_TIMEOUT_S) -> bool:
        """:meth:`request_stop`, then poll for the thread's end every millisecond (the loop goes on)."""
        self.request_stop()
        deadline = time.monotonic() + timeout_s
        while self._thread.is_alive() and time.monotonic() < deadline:
            await asyncio.sleep(0.001)
        return not self._thread.is_alive()

    def join(self, timeout_s: float = JOIN_TIMEOUT_S) -> bool:
        """Block until the thread ends or ``timeout_s`` passes; True if it ended."""
        if self._thread.ident is not None:
            self._thread.join(timeout_s)
        return not self._thread.is_alive()

    def _run(self) -> None:
        body = self._each if not self._period_s else self._on_grid
        reader = self._reader
        while not reader.stopping:
            try:
                body()
            except Exception as exc:  # a bug below must not end the receive silently: say so, go on
                log.exception("Net F/T receive thread: unexpected error; receiving goes on")
                reader.on_error(exc)
                time.sleep(ERROR_BACKOFF_S)

    def _each(self) -> None:
        reader = self._reader
        read = reader.read_until_empty
        while not reader.stopping:
            errors = reader.socket_errors
            read(MAX_READS_PER_DRAIN)  # returns at the receive timeout, an error, the stop or the cap
            if reader.socket_errors != errors:
                time.sleep(ERROR_BACKOFF_S)

    def _on_grid(self) -> None:
        reader, period, wait, monotonic = self._reader, self._period_s, self._wake.wait, time.monotonic
        due = monotonic() + period
        while not reader.stopping:
            delay = due - monotonic()
            if delay > 0 and wait(delay):
                return
            reader.drain()
            due = next_on_grid(due + period, monotonic(), period)  # held up (a slow callback, the GIL): skip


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
