"""A topic publisher over TCPROS (and UDPROS for subscribers that ask for it).

TCPROS: the subscriber sends its connection header; we check the topic and the md5 (``*`` on
either side matches anything), answer with ours (type, md5sum, message_definition, callerid,
latching, topic) or with a single ``error=`` field, then stream frames. A latched publisher sends
its last message right after the header. A subscriber that stops reading does not block the
others: past ``MAX_BACKLOG_BYTES`` of unsent data its messages are dropped (and counted).

UDPROS: negotiated inside ``requestTopic``; each message goes out as datagrams of at most the
subscriber's ``max_datagram_size``. The host a subscriber advertises is resolved once, while
``requestTopic`` is answered (a name that does not resolve is refused, and the subscriber falls back
to TCPROS): a name given to ``sendto`` would cost a resolver lookup on every send, under the
publisher's lock, on the command path. A send that fails has the name resolved again, off that path
(at most once per :data:`RERESOLVE_INTERVAL_S`).

Publishing is safe from any thread (:meth:`Publisher.publish_bytes`), so that a command can go to
the robot from the thread it arrives on without waking the event loop. The handshake runs on the
event loop through asyncio's streams; after it, a TCPROS link's frames go out through a non-blocking
duplicate of the connection's socket (``os.dup``), under the publisher's lock, because
``StreamWriter.write`` is not thread-safe. What the kernel does not take of a frame waits in the
link's pending buffer: it goes first on the next publish, and the event loop writes it out as the
socket becomes writable (``add_writer``, armed with ``call_soon_threadsafe``), so frames are never
cut or interleaved. Only the event loop closes a link, under the same lock. UDPROS sends are plain
``sendto`` calls on the node's socket (:meth:`NodeEndpoint.send_udp
<drivers.intera_udp.endpoint.NodeEndpoint.send_udp>`) to the resolved address.

A subscriber whose connection cannot be duplicated (``os.dup`` fails: the process is out of file
descriptors) is refused with an ``error=`` header and counted by the node as a bad connection
(:class:`LinkRefused`); the other links go on.
"""

from __future__ import annotations

import asyncio
import base64
import ipaddress
import itertools
import logging
import socket
import threading
import time
import xmlrpc.client
from dataclasses import dataclass, field

from drivers.intera_udp import udpros
from drivers.intera_udp.endpoint import NodeEndpoint
from drivers.intera_udp.errors import RosDecodeError, short_repr
from drivers.intera_udp.ros1_msgs import Message
from drivers.intera_udp.sockets import dup_nonblocking
from drivers.intera_udp.tcpros import decode_header_fields, encode_header, encode_header_fields, frame

log = logging.getLogger(__name__)

MAX_BACKLOG_BYTES = 256 * 1024
"""Unsent bytes of one TCPROS link past which its messages are dropped (and counted), not queued."""
_connection_ids = itertools.count(1)


RESOLVE_TIMEOUT_S = 5.0
"""How long ``requestTopic`` waits for a UDPROS subscriber's host name to resolve before refusing it."""
RERESOLVE_INTERVAL_S = 1.0
"""Least time between two lookups of one link's host name after failed sends."""
DUP_FAILURE_LOG_INTERVAL_S = 10.0
"""Least time between two log lines about links refused for want of a file descriptor."""


class LinkRefused(ConnectionError):
    """A TCPROS subscriber was refused after its header for a want of ours (no file descriptor to
    duplicate its connection with); the node counts it as a bad connection."""


@dataclass
class UdpLink:
    """One UDPROS subscriber after ``requestTopic``: where its datagrams go and how they are cut."""

    caller_id: str
    addr: tuple[str, int]
    """The host and port as the subscriber advertised them."""
    connection_id: int
    max_datagram: int
    target: tuple
    """The resolved socket address every datagram goes to (changed only under the publisher's lock)."""
    loop: asyncio.AbstractEventLoop
    message_id: int = 0
    by_name: bool = False
    """The advertised host is a name (not an address): failed sends have it resolved again."""
    resolving: bool = False
    """A lookup of the name again is under way (set and cleared under the publisher's lock)."""
    resolved_at: float = 0.0
    """When the last lookup of the name started (monotonic s)."""


async def resolve_udp(host: str, port: int, family: int, timeout_s: float = RESOLVE_TIMEOUT_S) -> tuple[tuple, bool]:
    """The socket address of ``host``:``port`` in ``family``, and whether a resolver lookup was made
    (an address literal needs none). OSError if it does not resolve, TimeoutError past ``timeout_s``."""
    try:
        literal = ipaddress.ip_address(host)
    except ValueError:
        literal = None
    if literal is not None:
        if (literal.version == 6) != (family == socket.AF_INET6):
            raise OSError(f"{host} is not an address of the UDP socket's family")
        return (host, port), False
    infos = await asyncio.wait_for(
        asyncio.get_running_loop().getaddrinfo(host, port, family=family, type=socket.SOCK_DGRAM), timeout_s)
    if not infos:
        raise OSError(f"{host!r} resolves to no address")
    return infos[0][4], True


@dataclass(eq=False)
class TcpLink:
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
    """Created by :meth:`RosNode.publisher <drivers.intera_udp.node.RosNode.publisher>`; call :meth:`publish`.

    Args:
        endpoint: the node's name and addresses, and the UDPROS socket its datagrams leave from.
        topic: the topic's name.
        msg_type: the message class it publishes.
        latch: a subscriber that connects later gets the last message first.
    """

    def __init__(self, endpoint: NodeEndpoint, topic: str, msg_type: type[Message], latch: bool) -> None:
        self.endpoint = endpoint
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
        self.udp_lookups = 0
        """Resolver lookups of UDPROS subscribers' host names: one per link, one more after failed sends."""
        self.dup_failures = 0
        """TCPROS subscribers refused because their connection could not be duplicated (no descriptor)."""
        self._dup_logged_at = -DUP_FAILURE_LOG_INTERVAL_S
        self._lookups: set[asyncio.Task] = set()
        """Lookups of UDPROS host names again under way (held: the event loop keeps only weak references)."""
        self._lock = threading.Lock()
        """Held by every send and by every change of the links, from whichever thread."""
        self._tcp: list[TcpLink] = []
        self._udp: list[UdpLink] = []
        self._last: bytes | None = None
        self._connected = asyncio.Event()

    @property
    def subscriber_count(self) -> int:
        return len(self._tcp) + len(self._udp)

    @property
    def udp_links(self) -> tuple[UdpLink, ...]:
        """The UDPROS subscribers' links now (a snapshot, for diagnostics): who, the advertised and the
        resolved address each datagram goes to, the connection id."""
        return tuple(self._udp)

    @property
    def tcp_links(self) -> tuple[TcpLink, ...]:
        """The TCPROS subscribers' links now (a snapshot, for diagnostics): who, the socket, what is
        pending and what was dropped for each."""
        return tuple(self._tcp)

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
            "callerid": self.endpoint.name,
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
        raw = writer.get_extra_info("socket")
        if raw is None:
            raise ConnectionResetError("the subscriber's connection closed during the handshake")
        caller = header.get("callerid", "?")
        try:
            sock = dup_nonblocking(raw)
        except OSError as exc:  # EMFILE/ENFILE: out of file descriptors
            await self._refuse_for_dup(caller, writer, exc, drain_timeout_s)
            raise LinkRefused(f"{caller} on {self.topic}: its connection could not be duplicated ({exc})") from exc
        transport = writer.transport
        try:
            transport.set_write_buffer_limits(high=0)  # drain() returns once the answer is wholly written:
            writer.write(encode_header(self._reply_fields()))  # the frames after it bypass the transport
            await asyncio.wait_for(writer.drain(), drain_timeout_s)
            if transport.get_write_buffer_size():
                raise ConnectionResetError("the subscriber's connection closed during the handshake")
        except BaseException:
            sock.close()
            raise
        link = TcpLink(caller, writer, sock, asyncio.get_running_loop(), peer=str(writer.get_extra_info("peername")))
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

    async def _refuse_for_dup(self, caller: str, writer: asyncio.StreamWriter, exc: OSError, timeout_s: float) -> None:
        """Tell a subscriber we cannot take its link (no descriptor to duplicate its connection with),
        counted, and said in the log (at most every :data:`DUP_FAILURE_LOG_INTERVAL_S`)."""
        self.dup_failures += 1
        now = time.monotonic()
        if now - self._dup_logged_at >= DUP_FAILURE_LOG_INTERVAL_S:
            self._dup_logged_at = now
            log.error("TCPROS %s: refused the link of %s: its connection could not be duplicated (%s); the process "
                      "is out of file descriptors: raise its limit (ulimit -n, LimitNOFILE=) or find what holds them "
                      "(%d refused so far; the other links go on)", self.topic, caller, exc, self.dup_failures)
        writer.write(encode_header({"error": f"publisher {self.endpoint.name} cannot take a link on {self.topic} now: "
                                             f"out of file descriptors ({exc.strerror or exc})"}))
        try:
            await asyncio.wait_for(writer.drain(), timeout_s)
        except (ConnectionError, asyncio.TimeoutError):
            pass

    async def add_udp(self, caller_id: str, proto: list, resolve_timeout_s: float = RESOLVE_TIMEOUT_S) -> list | None:
        """Answer a UDPROS entry of requestTopic: ['UDPROS', header, host, port, max_datagram], or None
        to refuse it (counted in :attr:`refused`): a malformed entry, another topic's header, a node
        not started, or a host that does not resolve within ``resolve_timeout_s``. The host is resolved
        here, once, for every send of the link."""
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
        family = self.endpoint.udp_family
        if family is None:
            self.refused += 1
            log.warning("UDPROS request from %s for %s refused: node %s has no UDP socket (not started)",
                        caller_id, self.topic, self.endpoint.name)
            return None
        try:
            target, looked_up = await resolve_udp(host, port, family, resolve_timeout_s)
        except (OSError, asyncio.TimeoutError) as exc:
            self.refused += 1
            log.warning("UDPROS request from %s for %s refused: its host %s does not resolve (%s); it may fall back "
                        "to TCPROS", caller_id, self.topic, short_repr(host), str(exc) or "timed out")
            return None
        self.udp_lookups += looked_up
        link = UdpLink(caller_id, (host, port), next(_connection_ids), max_datagram, target, asyncio.get_running_loop(),
                        by_name=looked_up, resolved_at=time.monotonic())
        with self._lock:
            self._udp.append(link)
        self._connected.set()
        reply_header = encode_header_fields(
            {"callerid": self.endpoint.name, "md5sum": self.msg_type.MD5, "type": self.msg_type.TYPE,
             "topic": self.topic, "message_definition": self.msg_type.DEFINITION}
        )
        return ["UDPROS", self.endpoint.advertise_host, self.endpoint.udp_port, link.connection_id, link.max_datagram,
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
                if not self.endpoint.send_udp(datagrams, udp.target):
                    self.dropped += 1
                    if udp.by_name:
                        self._resolve_again(udp)
            self.messages_sent += 1

    async def close(self) -> None:
        with self._lock:
            links, self._tcp = self._tcp, []
            self._udp = []
        for task in list(self._lookups):
            task.cancel()
        for link in links:
            self._close_link(link)

    # --- UDPROS: a link's host name resolved again ---------------------------------------------------------

    def _resolve_again(self, udp: UdpLink) -> None:
        """Under the lock, after a failed send: have the event loop look the link's host name up again,
        unless a lookup is under way or the last began under :data:`RERESOLVE_INTERVAL_S` ago. Sends
        go on to the old address meanwhile."""
        now = time.monotonic()
        if udp.resolving or now - udp.resolved_at < RERESOLVE_INTERVAL_S:
            return
        udp.resolving, udp.resolved_at = True, now
        try:
            udp.loop.call_soon_threadsafe(self._start_lookup, udp)
        except RuntimeError:  # the event loop is closed: the node is going
            udp.resolving = False

    def _start_lookup(self, udp: UdpLink) -> None:
        task = udp.loop.create_task(self._reresolve(udp), name=f"udpros{self.topic}:resolve {udp.addr[0]}")
        self._lookups.add(task)
        task.add_done_callback(self._lookups.discard)

    async def _reresolve(self, udp: UdpLink) -> None:
        family = self.endpoint.udp_family
        try:
            if family is None:
                return
            self.udp_lookups += 1
            target, _ = await resolve_udp(udp.addr[0], udp.addr[1], family)
        except (OSError, asyncio.TimeoutError) as exc:
            log.warning("UDPROS %s to %s: sends to %s fail and its host %s no longer resolves (%s)", self.topic,
                        udp.caller_id, udp.target[0], udp.addr[0], str(exc) or "timed out")
            return
        finally:
            with self._lock:
                udp.resolving = False
        with self._lock:
            if target != udp.target:
                log.info("UDPROS %s to %s: %s now resolves to %s (was %s)", self.topic, udp.caller_id, udp.addr[0],
                         target[0], udp.target[0])
            udp.target = target

    # --- TCPROS sending, under self._lock, from any thread ------------------------------------------------

    def _send_tcp(self, link: TcpLink, data: bytes) -> None:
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

    def _flush(self, link: TcpLink) -> None:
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

    def _write_later(self, link: TcpLink) -> None:
        if link.writing:
            return
        link.writing = True
        try:
            link.loop.call_soon_threadsafe(self._arm_writer, link)
        except RuntimeError:  # the event loop is closed: the link goes with it
            self._fail(link, None)

    def _fail(self, link: TcpLink, exc: OSError | None) -> None:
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

    def _arm_writer(self, link: TcpLink) -> None:
        with self._lock:
            if link.sock is None or link.failed or not link.pending:
                link.writing = False
                return
            link.loop.add_writer(link.sock.fileno(), self._on_writable, link)

    def _on_writable(self, link: TcpLink) -> None:
        with self._lock:
            sock = link.sock
            if sock is None:
                return
            if not link.failed:
                self._flush(link)  # arms nothing more: link.writing is still set
            if link.failed or not link.pending:
                link.writing = False
                link.loop.remove_writer(sock.fileno())

    def _close_link(self, link: TcpLink) -> None:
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
