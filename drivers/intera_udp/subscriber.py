"""A topic subscriber over TCPROS or UDPROS, following the publishers the master announces.

For each publisher URI the subscriber asks ``requestTopic`` with its protocols in order of
preference (UDPROS first when ``prefer_udp``), falling back to TCPROS when the publisher refuses
UDP. Over TCPROS it sends its connection header and reads the publisher's (an ``error=`` reply is
counted as refused); over UDPROS the headers travel inside the XML-RPC negotiation and datagrams are
reassembled per connection. A dropped TCP link is retried with a backoff while the publisher is
still listed (``reconnects``). With ``msg_type=None`` it subscribes with ``md5sum=*`` and decodes the
type the publisher announces.

UDPROS is read without asyncio's datagram transport, which reads with ``recvfrom(256 KiB)``: a fresh
256 KiB allocation per datagram, which glibc serves with mmap + mremap + munmap and a page fault (as
measured for the Net F/T client, :mod:`drivers.ati_netft.client`). The subscriber owns a
non-blocking socket on ``loop.add_reader`` and reads each readiness into one preallocated buffer
until the socket is empty (at most :data:`MAX_READS_PER_WAKEUP`). JointState subscriptions read
their steady stream with :class:`~drivers.intera_udp.ros1_msgs.JointStateLayout`.

That loop (:meth:`UdpReceiver.on_readable`) is not the Net F/T's
(:meth:`drivers.ati_netft.receive.DatagramReader.read_until_empty`), though both read until the socket
would block: the sensor's reads blocking sockets too (a receive thread, where a timeout means empty),
takes the kernel's receive stamps through ``recvmsg_into``, ends on a stop flag set from another
thread, and unpacks its one record size in place; this one reads a non-blocking socket on the event
loop only and ends when a message's consumer closed the socket. What they share is the three lines
of ``recv_into`` until ``BlockingIOError``; a helper over both would take each difference as a parameter.
"""

from __future__ import annotations

import asyncio
import logging
import socket
import time
import xmlrpc.client
from dataclasses import asdict, dataclass
from typing import Callable

from drivers.intera_udp import udpros
from drivers.intera_udp.endpoint import NodeEndpoint
from drivers.intera_udp.errors import InteraError, RosDecodeError
from drivers.intera_udp.ros1_msgs import BY_MD5, MESSAGE_TYPES, JointState, JointStateLayout, Message
from drivers.intera_udp.sockets import bind_udp
from drivers.intera_udp.tcpros import MAX_HEADER_BYTES, FrameReader, decode_header_fields, encode_header, encode_header_fields
from drivers.intera_udp.xmlrpc_http import call
from drivers.sequence import SequenceTracker

log = logging.getLogger(__name__)

MessageCallback = Callable[[Message, int], None]
"""Called with (message, arrival time in monotonic ns)."""
Tap = Callable[[bytes, Callable[[bytes], None]], None]
"""Sees each message body before it is decoded, and calls the function it is given with what should
be delivered instead (none, the body, a changed one, later): the emulator's fault injection."""

MAX_READS_PER_WAKEUP = 64
"""Datagrams read per readiness of the UDPROS socket at most, so that a flood cannot hold the event
loop (the rest are read on the next wake-up)."""
RECEIVE_BUFFER_BYTES = 65536
"""The UDPROS receive buffer: larger than any UDP payload (65 507 bytes over IPv4, 65 527 over IPv6)."""


@dataclass
class SubscriptionStats:
    """Link statistics of one subscription."""

    received: int = 0
    bytes_received: int = 0
    bad_frames: int = 0
    gaps: int = 0
    """Messages missing by header.seq (a later one arrived first)."""
    duplicates: int = 0
    """Messages whose header.seq repeats the last one: dropped."""
    out_of_order: int = 0
    """Messages older than the last one by header.seq: dropped (a stale state or command)."""
    seq_restarts: int = 0
    """seq jumps too far to be loss or lateness (the publisher started over, or a corrupted number)."""
    reconnects: int = 0
    refused: int = 0
    transport: str = ""
    resolved_type: str = ""
    last_latency_s: float = 0.0
    max_latency_s: float = 0.0
    last_error: str = ""

    def as_dict(self) -> dict:
        return asdict(self)


class UdpReceiver:
    """The UDPROS socket of one connection attempt: bound, registered with ``loop.add_reader``,
    feeding the connection's reassembler (None until ``requestTopic`` names the connection: what
    arrives before is read and dropped) and ``on_message`` with each complete message body.

    Args:
        on_message: called with each reassembled message body (the subscriber's receive path).
        on_error: called with the text of a socket error (counted by the subscriber, never raised).
        sock: the bound, non-blocking UDP socket; the receiver closes it.
        loop: the event loop whose reader reads it.
    """

    def __init__(self, on_message: Callable[[bytes], None], on_error: Callable[[str], None], sock: socket.socket,
                 loop: asyncio.AbstractEventLoop) -> None:
        self.on_message = on_message
        self.on_error = on_error
        self.reassembler: udpros.Reassembler | None = None
        self._sock: socket.socket | None = sock
        self._loop = loop
        self._buffer = bytearray(RECEIVE_BUFFER_BYTES)
        self._view = memoryview(self._buffer)
        self.port: int = sock.getsockname()[1]
        """The bound UDP port, which ``requestTopic`` advertises."""
        loop.add_reader(sock.fileno(), self.on_readable)

    @classmethod
    async def open(cls, on_message: Callable[[bytes], None], on_error: Callable[[str], None],
                   host: str) -> UdpReceiver:
        """A receiver on a fresh socket bound to ``host`` (the node's bind host), port chosen by the kernel."""
        return cls(on_message, on_error, await bind_udp(host), asyncio.get_running_loop())

    @property
    def closed(self) -> bool:
        return self._sock is None

    @property
    def sock(self) -> socket.socket | None:
        """The bound UDP socket (None once closed), e.g. to size its receive buffer."""
        return self._sock

    def on_readable(self) -> None:
        """The loop's reader: read datagrams into the buffer until the socket is empty or
        :data:`MAX_READS_PER_WAKEUP` are read (the rest wait for the next wake-up), each fed whole."""
        sock, buf, view = self._sock, self._buffer, self._view
        if sock is None:
            return
        recv_into = sock.recv_into
        for _ in range(MAX_READS_PER_WAKEUP):
            try:
                n = recv_into(buf)
            except (BlockingIOError, InterruptedError):
                return
            except OSError as exc:  # nothing a UDP socket should raise here; keep reading next time
                self.on_error(f"UDPROS receive: {exc}")
                return
            reassembler = self.reassembler
            if reassembler is not None:
                body = reassembler.feed(view[:n])  # copies what it keeps: the buffer is reused
                if body is not None:
                    self.on_message(body)
            if self._sock is None:  # the callback closed it
                return

    def close(self) -> None:
        """Unregister and close the socket; safe to call more than once."""
        sock, self._sock = self._sock, None
        if sock is None:
            return
        if not self._loop.is_closed():
            self._loop.remove_reader(sock.fileno())
        sock.close()


class Subscriber:
    """Created by :meth:`RosNode.subscriber <drivers.intera_udp.node.RosNode.subscriber>`.

    Args:
        endpoint: the node's name and addresses (its UDPROS sockets bind ``endpoint.bind_host``).
        topic: the topic's name.
        msg_type: the message class; None subscribes with ``md5sum=*`` and decodes what the publisher announces.
        callback: called with each message in sequence and its arrival time.
        prefer_udp: ask for UDPROS first, TCPROS when the publisher refuses.
        tap: a :data:`Tap` between the link and the decoder; None delivers each body directly.
    """

    def __init__(self, endpoint: NodeEndpoint, topic: str, msg_type: type[Message] | None, callback: MessageCallback,
                 prefer_udp: bool, tap: Tap | None = None) -> None:
        self.endpoint = endpoint
        self.topic = topic
        self.msg_type = msg_type
        self.callback = callback
        self.prefer_udp = prefer_udp
        self.stats = SubscriptionStats()
        self._decode_as = msg_type
        self._decode = _decoder(msg_type)
        self._tasks: dict[str, asyncio.Task] = {}
        self._connected: set[str] = set()
        self._sequence = SequenceTracker()
        self._closed = False
        self._tap = tap

    @property
    def type_name(self) -> str:
        return self.msg_type.TYPE if self.msg_type is not None else "*"

    @property
    def md5(self) -> str:
        return self.msg_type.MD5 if self.msg_type is not None else "*"

    def connected_publishers(self) -> list[str]:
        return sorted(self._connected)

    @property
    def joint_state_layout(self) -> JointStateLayout | None:
        """The layout reader of a JointState stream (its ``full_reads`` and ``fast_reads`` say how often
        the names had to be read again), None for any other type."""
        reader = getattr(self._decode, "__self__", None)
        return reader if isinstance(reader, JointStateLayout) else None

    @property
    def followed_publishers(self) -> list[str]:
        """The publishers' URIs this subscription follows now, connected or retrying (a task each):
        those of the master's last announcement, none once closed."""
        return sorted(self._tasks)

    async def update_publishers(self, uris: list[str]) -> None:
        for uri in uris:
            if uri not in self._tasks and not self._closed:
                self._tasks[uri] = asyncio.create_task(self._follow(uri), name=f"sub{self.topic}<-{uri}")
        for uri in list(self._tasks):
            if uri not in uris:
                self._tasks.pop(uri).cancel()
                self._connected.discard(uri)

    async def close(self) -> None:
        self._closed = True
        for task in self._tasks.values():
            task.cancel()
        for task in self._tasks.values():
            try:
                await task
            except (asyncio.CancelledError, Exception):
                pass
        self._tasks.clear()

    # --- per publisher --------------------------------------------------------------------------

    async def _follow(self, uri: str) -> None:
        backoff = 0.2
        first = True
        while not self._closed:
            try:
                await self._connect_once(uri)
                backoff = 0.2
            except asyncio.CancelledError:
                raise
            except (OSError, TimeoutError, asyncio.TimeoutError, InteraError, RosDecodeError, xmlrpc.client.Error) as exc:
                self.stats.last_error = f"{uri}: {exc}"
                if first:
                    log.warning("subscriber %s: link to %s failed: %s", self.topic, uri, exc)
            finally:
                self._connected.discard(uri)
            first = False
            if self._closed:
                return
            self.stats.reconnects += 1
            await asyncio.sleep(backoff)
            backoff = min(2.0, backoff * 2)

    def _subscriber_fields(self) -> dict[str, str]:
        return {"callerid": self.endpoint.name, "topic": self.topic, "md5sum": self.md5, "type": self.type_name,
                "tcp_nodelay": "1"}

    async def _connect_once(self, uri: str) -> None:
        protocols: list = [["TCPROS"]]
        udp: UdpReceiver | None = None
        if self.prefer_udp:
            udp = await UdpReceiver.open(self._receive, self._link_error, self.endpoint.bind_host)
            header = encode_header_fields({k: v for k, v in self._subscriber_fields().items() if k != "tcp_nodelay"})
            protocols = [["UDPROS", xmlrpc.client.Binary(header), self.endpoint.advertise_host, udp.port,
                          udpros.DEFAULT_MAX_DATAGRAM], ["TCPROS"]]
        try:
            code, status, params = await call(uri, "requestTopic", self.endpoint.name, self.topic, protocols)
            if code != 1 or not params:
                raise InteraError(f"publisher {uri} refused {self.topic}: {status}")
            if params[0] == "UDPROS" and udp is not None:
                await self._run_udp(uri, udp, params)
            elif params[0] == "TCPROS":
                if udp is not None:
                    udp.close()
                    udp = None
                await self._run_tcp(uri, str(params[1]), int(params[2]))
            else:
                raise InteraError(f"publisher {uri} answered an unknown protocol {params[0]!r}")
        finally:
            if udp is not None:
                udp.close()

    def _adopt(self, header: dict[str, str]) -> None:
        if "error" in header:
            self.stats.refused += 1
            raise InteraError(f"publisher refused {self.topic}: {header['error']}")
        if self.msg_type is None:
            cls = MESSAGE_TYPES.get(header.get("type", "")) or BY_MD5.get(header.get("md5sum", ""))
            if cls is None:
                raise InteraError(
                    f"{self.topic} carries {header.get('type')} ({header.get('md5sum')}), a type this driver cannot decode"
                )
            self._decode_as = cls
            self._decode = _decoder(cls)
        self.stats.resolved_type = header.get("type", self.type_name)

    async def _run_udp(self, uri: str, udp: UdpReceiver, params: list) -> None:
        _, host, port, connection_id, max_datagram, raw_header = params
        raw = raw_header.data if isinstance(raw_header, xmlrpc.client.Binary) else raw_header
        self._adopt(decode_header_fields(raw))
        udp.reassembler = udpros.Reassembler(int(connection_id))
        self.stats.transport = "UDPROS"
        self._connected.add(uri)
        await asyncio.Event().wait()  # UDP has no end-of-stream: run until cancelled or the publisher leaves

    async def _run_tcp(self, uri: str, host: str, port: int) -> None:
        reader, writer = await asyncio.wait_for(asyncio.open_connection(host, port), 5.0)
        try:
            sock = writer.get_extra_info("socket")
            if sock is not None:
                sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            writer.write(encode_header(self._subscriber_fields()))
            await writer.drain()
            frames = FrameReader(limit=MAX_HEADER_BYTES)
            header = None
            while header is None:
                chunk = await asyncio.wait_for(reader.read(65536), 5.0)
                if not chunk:
                    raise InteraError(f"publisher {uri} closed before its header")
                got = frames.feed(chunk)
                if got:
                    header = decode_header_fields(got[0])
                    self._adopt(header)
                    rest = got[1:]
            self.stats.transport = "TCPROS"
            self._connected.add(uri)
            frames.limit = 16 * 1024 * 1024
            for body in rest:
                self._receive(body)
            for body in frames.feed(b""):
                self._receive(body)
            while True:
                chunk = await reader.read(65536)
                if not chunk:
                    return
                for body in frames.feed(chunk):
                    self._receive(body)
        finally:
            writer.close()

    def _link_error(self, text: str) -> None:
        self.stats.last_error = text

    def _receive(self, body: bytes) -> None:
        if self._tap is None:
            self.deliver(body)
        else:
            self._tap(body, self.deliver)

    def _in_sequence(self, seq: int) -> bool:
        """Count gaps; drop (and count) repeats and late messages (:mod:`drivers.sequence`). seq 0 is
        unsequenced: always taken (roscpp leaves it 0; rospy and a Sawyer count up)."""
        if seq == 0:
            return True
        track, stats = self._sequence, self.stats
        ok = track.accept(seq)
        stats.gaps, stats.duplicates, stats.out_of_order, stats.seq_restarts = \
            track.lost, track.duplicates, track.late, track.resyncs
        return ok

    def deliver(self, body: bytes) -> None:
        """Take one message body as it came off the wire (a TCPROS frame's, or a whole UDPROS
        message's), after the emulator's tap if any: counted, decoded, checked against the sequence
        (:meth:`_in_sequence`) and handed to the callback with its arrival (monotonic ns). A body
        that does not decode is counted in ``stats.bad_frames``, never raised."""
        t_ns = time.monotonic_ns()
        stats = self.stats
        stats.received += 1
        stats.bytes_received += len(body)
        decode = self._decode
        if decode is None:
            return
        try:
            msg = decode(body)
        except RosDecodeError as exc:
            stats.bad_frames += 1
            if stats.bad_frames == 1:
                log.warning("subscriber %s: bad message (%s); further ones are only counted", self.topic, exc)
            stats.last_error = str(exc)
            return
        header = getattr(msg, "header", None)
        if header is not None:
            if not self._in_sequence(header.seq):
                return
            if header.stamp_sec:
                latency = time.time() - header.stamp
                stats.last_latency_s = latency
                stats.max_latency_s = max(stats.max_latency_s, latency)
        try:
            self.callback(msg, t_ns)
        except Exception:  # the consumer's bug must not kill the link
            log.exception("subscriber %s: callback raised", self.topic)


def _decoder(cls: type[Message] | None) -> Callable[[bytes], Message] | None:
    """How a subscription decodes a body of type ``cls``: a JointState stream through a layout reader
    of its own (the names repeat in every message), any other type by its full decode."""
    if cls is None:
        return None
    if cls is JointState:
        return JointStateLayout().decode
    return cls.decode
