"""A topic publisher over TCPROS (and UDPROS for subscribers that ask for it).

TCPROS: the subscriber sends its connection header; we check the topic and the md5 (``*`` on
either side matches anything), answer with ours (type, md5sum, message_definition, callerid,
latching, topic) or with a single ``error=`` field, then stream frames. A latched publisher sends
its last message right after the header. A subscriber that stops reading does not block the
others: past ``MAX_BACKLOG_BYTES`` of unsent data its messages are dropped (and counted).

UDPROS: negotiated inside ``requestTopic``; each message goes out as datagrams of at most the
subscriber's ``max_datagram_size``.

Publishing is safe from any thread (:meth:`Publisher.publish_bytes`), so that a command can go to
the robot from the thread it arrives on without waking the event loop. The handshake runs on the
event loop through asyncio's streams; after it, a TCPROS link's frames go out through a non-blocking
duplicate of the connection's socket (``os.dup``), under the publisher's lock, because
``StreamWriter.write`` is not thread-safe. What the kernel does not take of a frame waits in the
link's pending buffer: it goes first on the next publish, and the event loop writes it out as the
socket becomes writable (``add_writer``, armed with ``call_soon_threadsafe``), so frames are never
cut or interleaved. Only the event loop closes a link, under the same lock. UDPROS sends are plain
``sendto`` calls on the node's socket (:meth:`RosNode.send_udp`).
"""

from __future__ import annotations

import asyncio
import base64
import itertools
import logging
import socket
import threading
import xmlrpc.client
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

from drivers.intera_udp import udpros
from drivers.intera_udp.errors import RosDecodeError, short_repr
from drivers.intera_udp.ros1_msgs import Message
from drivers.intera_udp.sockets import dup_nonblocking
from drivers.intera_udp.tcpros import decode_header_fields, encode_header, encode_header_fields, frame

if TYPE_CHECKING:
    from drivers.intera_udp.node import RosNode

log = logging.getLogger(__name__)

MAX_BACKLOG_BYTES = 256 * 1024
"""Unsent bytes of one TCPROS link past which its messages are dropped (and counted), not queued."""
_connection_ids = itertools.count(1)


@dataclass
class _UdpLink:
    caller_id: str
    addr: tuple[str, int]
    connection_id: int
    max_datagram: int
    message_id: int = 0


@dataclass(eq=False)
class _TcpLink:
    """One TCPROS subscriber after its handshake. ``sock`` (None once closed), ``pending``,
    ``writing`` and ``failed`` change only under the publisher's lock."""

    caller_id: str
    writer: asyncio.StreamWriter
    """The stream the handshake ran on; it still reads (and drops) what the subscriber sends."""
    sock: socket.socket | None
    """A non-blocking duplicate of the connection's socket, which every frame is written to."""
    loop: asyncio.AbstractEventLoop
    pending: bytearray = field(default_factory=bytearray)
    """The unsent rest of the frames the kernel did not take whole, oldest first."""
    writing: bool = False
    """The event loop writes ``pending`` out (its writer is armed, or about to be)."""
    failed: bool = False
    """A send failed (the peer is gone); nothing more is sent, the event loop closes the link."""
    dropped: int = 0
    peer: str = ""


MAX_UDP_PAYLOAD = 65507
"""The largest UDP payload over IPv4, bytes."""
MIN_DATAGRAM = 64
"""The smallest max_datagram_size accepted, bytes (smaller would cut a message into hundreds of
datagrams)."""


def _udp_port(value: object) -> int:
    """A UDP port 1…65535 from a requestTopic entry (an int, or its decimal string)."""
    if isinstance(value, bool) or not isinstance(value, (int, str)):
        raise RosDecodeError(f"UDPROS port {short_repr(value)} is not a number")
    if isinstance(value, str):
        port = int(value) if value.isascii() and value.isdigit() and len(value) <= 5 else -1
    else:
        port = value
    if not 1 <= port <= 65535:
        raise RosDecodeError(f"UDPROS port {short_repr(value)} is not in 1…65535")
    return port


def _max_datagram(value: object) -> int:
    """A subscriber's max_datagram_size, bytes: 0 means the default (as in roscpp); else it must lie in
    :data:`MIN_DATAGRAM` … :data:`MAX_UDP_PAYLOAD`."""
    if isinstance(value, bool) or not isinstance(value, int):
        raise RosDecodeError(f"UDPROS max_datagram_size {short_repr(value)} is not an integer")
    if value == 0:
        return udpros.DEFAULT_MAX_DATAGRAM
    if not MIN_DATAGRAM <= value <= MAX_UDP_PAYLOAD:
        raise RosDecodeError(f"UDPROS max_datagram_size {value} is not in {MIN_DATAGRAM}…{MAX_UDP_PAYLOAD}")
    return value


def md5_matches(ours: str, theirs: str) -> bool:
    return ours == theirs or "*" in (ours, theirs)


class Publisher:
    """Created by :meth:`RosNode.publisher`; call :meth:`publish`."""

    def __init__(self, node: RosNode, topic: str, msg_type: type[Message], latch: bool) -> None:
        self.node = node
        self.topic = topic
        self.msg_type = msg_type
        self.latch = latch
        self.messages_sent = 0
        self.dropped = 0
        """Messages not sent to a subscriber: past its backlog, too many datagrams at its size, or a
        UDP send the kernel refused (one count per subscriber and message)."""
        self.refused = 0
        self.ignored_bytes = 0
        """Bytes TCPROS subscribers sent after their connection header (read and dropped)."""
        self.deferred_frames = 0
        """Frames the kernel did not take whole at once, or that queued behind such a one: they (or
        their rest) waited in the link's pending buffer and went out later, in order."""
        self._lock = threading.Lock()
        """Held by every send and by every change of the links, from whichever thread."""
        self._tcp: list[_TcpLink] = []
        self._udp: list[_UdpLink] = []
        self._last: bytes | None = None
        self._connected = asyncio.Event()

    @property
    def subscriber_count(self) -> int:
        return len(self._tcp) + len(self._udp)

    def links(self) -> list[str]:
        return [link.caller_id for link in self._tcp] + [link.caller_id for link in self._udp]

    def transport_of(self, caller_id: str) -> str:
        return "UDPROS" if any(link.caller_id == caller_id for link in self._udp) else "TCPROS"

    async def wait_for_subscriber(self, timeout_s: float) -> bool:
        """True once at least one subscriber is connected (commands sent before are lost)."""
        try:
            await asyncio.wait_for(self._connected.wait(), timeout_s)
            return True
        except asyncio.TimeoutError:
            return False

    def _reply_fields(self) -> dict[str, str]:
        return {
            "callerid": self.node.name,
            "md5sum": self.msg_type.MD5,
            "type": self.msg_type.TYPE,
            "message_definition": self.msg_type.DEFINITION,
            "latching": "1" if self.latch else "0",
            "topic": self.topic,
        }

    def _check(self, header: dict[str, str]) -> str | None:
        """An error text if the subscriber's header does not match this topic, else None."""
        md5 = header.get("md5sum", "")
        if not md5_matches(self.msg_type.MD5, md5):
            return (
                f"Client [{header.get('callerid', '?')}] wants topic [{self.topic}] to have datatype/md5sum "
                f"[{header.get('type', '?')}/{md5}], but our version has [{self.msg_type.TYPE}/{self.msg_type.MD5}]. "
                "Dropping connection."
            )
        return None

    async def add_tcp(self, header: dict[str, str], reader: asyncio.StreamReader, writer: asyncio.StreamWriter,
                      drain_timeout_s: float = 5.0) -> None:
        """Serve one TCPROS subscriber whose connection ``header`` has been read, until it leaves.

        Our answer must be taken by the peer within ``drain_timeout_s`` seconds, else
        :class:`asyncio.TimeoutError` is raised; a latched message follows it as the stream's first
        frame. Whatever the subscriber sends after its header is read and thrown away (counted in
        :attr:`ignored_bytes`), never kept.
        """
        error = self._check(header)
        if error is not None:
            self.refused += 1
            writer.write(encode_header({"error": error}))
            await asyncio.wait_for(writer.drain(), drain_timeout_s)
            writer.close()
            return
        transport = writer.transport
        transport.set_write_buffer_limits(high=0)  # drain() returns once the answer is wholly written:
        writer.write(encode_header(self._reply_fields()))  # the frames after it bypass the transport
        await asyncio.wait_for(writer.drain(), drain_timeout_s)
        raw = writer.get_extra_info("socket")
        if raw is None or transport.get_write_buffer_size():
            raise ConnectionResetError("the subscriber's connection closed during the handshake")
        link = _TcpLink(header.get("callerid", "?"), writer, dup_nonblocking(raw), asyncio.get_running_loop(),
                        peer=str(writer.get_extra_info("peername")))
        with self._lock:  # under the lock: no publish can slip between the latched message and the list
            if self.latch and self._last is not None:
                self._send_tcp(link, self._last)
            self._tcp.append(link)
        self._connected.set()
        try:  # a subscriber sends nothing after its header; EOF means it left
            while chunk := await reader.read(65536):
                self.ignored_bytes += len(chunk)
        except ConnectionError:
            pass
        finally:
            self._close_link(link)

    def add_udp(self, caller_id: str, proto: list) -> list | None:
        """Answer a UDPROS entry of requestTopic: ['UDPROS', header, host, port, max_datagram]."""
        try:
            _, raw_header, host, port, max_datagram = proto
            raw = raw_header if isinstance(raw_header, (bytes, bytearray)) else base64.b64decode(raw_header)
            header = decode_header_fields(raw)
            port, max_datagram = _udp_port(port), _max_datagram(max_datagram)
            if not isinstance(host, str) or not host:
                raise RosDecodeError(f"UDPROS host {short_repr(host)} is not a host name or address")
        except (ValueError, TypeError, RosDecodeError) as exc:
            self.refused += 1
            log.warning("UDPROS request from %s for %s refused: %s", caller_id, self.topic, exc)
            return None
        if self._check(header) is not None:
            self.refused += 1
            return None
        link = _UdpLink(caller_id, (host, port), next(_connection_ids), max_datagram)
        with self._lock:
            self._udp.append(link)
        self._connected.set()
        reply_header = encode_header_fields(
            {"callerid": self.node.name, "md5sum": self.msg_type.MD5, "type": self.msg_type.TYPE,
             "topic": self.topic, "message_definition": self.msg_type.DEFINITION}
        )
        return ["UDPROS", self.node.advertise_host, self.node.udp_port, link.connection_id, link.max_datagram,
                xmlrpc.client.Binary(reply_header)]

    def publish(self, msg: Message) -> None:
        """Send ``msg`` to every subscriber now (never blocks; a stuck TCP peer loses messages).
        Safe from any thread, as :meth:`publish_bytes`."""
        self.publish_bytes(msg.encode())

    def publish_bytes(self, body: bytes) -> None:
        """Send an already serialized message body (what :meth:`publish` sends after encoding).

        Safe from any thread, the event loop's or another, and never blocks for the network: each
        TCPROS subscriber gets the whole frame or, past :data:`MAX_BACKLOG_BYTES` unsent, nothing
        (counted in :attr:`dropped`); a subscriber whose link has closed is skipped. Messages
        published from one thread reach every subscriber in the order they were published.
        """
        data = frame(body)
        with self._lock:
            if self.latch:
                self._last = data
            for link in self._tcp:
                self._send_tcp(link, data)
            for udp in self._udp:
                udp.message_id = udpros.next_message_id(udp.message_id)
                try:
                    datagrams = udpros.split_message(body, udp.connection_id, udp.message_id, udp.max_datagram)
                except RosDecodeError:  # too many datagrams at this subscriber's size: its loss alone
                    self.dropped += 1
                    continue
                if not self.node.send_udp(datagrams, udp.addr):
                    self.dropped += 1
            self.messages_sent += 1

    async def close(self) -> None:
        with self._lock:
            links, self._tcp = self._tcp, []
            self._udp = []
        for link in links:
            self._close_link(link)

    # --- TCPROS sending, under self._lock, from any thread ------------------------------------------------

    def _send_tcp(self, link: _TcpLink, data: bytes) -> None:
        """Send one frame to one link, or keep its unsent rest pending, or drop it past the backlog."""
        sock = link.sock
        if sock is None or link.failed:
            return
        if link.pending:  # what waits goes first
            if len(link.pending) > MAX_BACKLOG_BYTES:
                link.dropped += 1
                self.dropped += 1
                return
            link.pending += data
            self.deferred_frames += 1
            self._flush(link)
            return
        try:
            n = sock.send(data)
        except (BlockingIOError, InterruptedError):
            n = 0
        except OSError as exc:
            self._fail(link, exc)
            return
        if n < len(data):
            self.deferred_frames += 1
            link.pending += memoryview(data)[n:]
            self._write_later(link)

    def _flush(self, link: _TcpLink) -> None:
        """Send as much of ``link.pending`` as the kernel takes; the event loop sends the rest once
        the socket is writable."""
        try:
            n = link.sock.send(link.pending)  # type: ignore[union-attr]
        except (BlockingIOError, InterruptedError):
            n = 0
        except OSError as exc:
            self._fail(link, exc)
            return
        del link.pending[:n]
        if link.pending:
            self._write_later(link)

    def _write_later(self, link: _TcpLink) -> None:
        if link.writing:
            return
        link.writing = True
        try:
            link.loop.call_soon_threadsafe(self._arm_writer, link)
        except RuntimeError:  # the event loop is closed: the link goes with it
            self._fail(link, None)

    def _fail(self, link: _TcpLink, exc: OSError | None) -> None:
        """A send failed: stop sending to ``link`` and let the event loop close it."""
        link.failed = True
        link.pending.clear()
        if exc is not None:
            log.info("TCPROS %s to %s failed (%s); closing the link", self.topic, link.caller_id, exc)
            try:
                link.loop.call_soon_threadsafe(link.writer.close)
            except RuntimeError:
                pass

    # --- on the event loop, each taking self._lock -------------------------------------------------------

    def _arm_writer(self, link: _TcpLink) -> None:
        with self._lock:
            if link.sock is None or link.failed or not link.pending:
                link.writing = False
                return
            link.loop.add_writer(link.sock.fileno(), self._on_writable, link)

    def _on_writable(self, link: _TcpLink) -> None:
        with self._lock:
            sock = link.sock
            if sock is None:
                return
            if not link.failed:
                self._flush(link)  # arms nothing more: link.writing is still set
            if link.failed or not link.pending:
                link.writing = False
                link.loop.remove_writer(sock.fileno())

    def _close_link(self, link: _TcpLink) -> None:
        """Take ``link`` out and close it (its socket copy, then its stream); safe more than once."""
        with self._lock:
            if link in self._tcp:
                self._tcp.remove(link)
            sock, link.sock = link.sock, None
            link.pending.clear()
            if sock is not None:
                if not link.loop.is_closed():
                    link.loop.remove_writer(sock.fileno())
                sock.close()
        link.writer.close()
