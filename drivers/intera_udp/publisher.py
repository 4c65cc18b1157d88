"""A topic publisher over TCPROS (and UDPROS for subscribers that ask for it).

TCPROS: the subscriber sends its connection header; we check the topic and the md5 (``*`` on
either side matches anything), answer with ours (type, md5sum, message_definition, callerid,
latching, topic) or with a single ``error=`` field, then stream frames. A latched publisher sends
its last message right after the header. A subscriber that stops reading does not block the
others: past ``MAX_BACKLOG_BYTES`` of unsent data its messages are dropped (and counted).

UDPROS: negotiated inside ``requestTopic``; each message goes out as datagrams of at most the
subscriber's ``max_datagram_size``.
"""

from __future__ import annotations

import asyncio
import base64
import itertools
import logging
import xmlrpc.client
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

from drivers.intera_udp import udpros
from drivers.intera_udp.errors import RosDecodeError, short_repr
from drivers.intera_udp.ros1_msgs import Message
from drivers.intera_udp.tcpros import decode_header_fields, encode_header, encode_header_fields, frame

if TYPE_CHECKING:
    from drivers.intera_udp.node import RosNode

log = logging.getLogger(__name__)

MAX_BACKLOG_BYTES = 256 * 1024
_connection_ids = itertools.count(1)


@dataclass
class _UdpLink:
    caller_id: str
    addr: tuple[str, int]
    connection_id: int
    max_datagram: int
    message_id: int = 0


@dataclass
class _TcpLink:
    caller_id: str
    writer: asyncio.StreamWriter
    dropped: int = 0
    peer: str = field(default="")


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
        self.refused = 0
        self.ignored_bytes = 0
        """Bytes TCPROS subscribers sent after their connection header (read and dropped)."""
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

        Our answer (and a latched message) must be taken by the peer within ``drain_timeout_s``
        seconds, else :class:`asyncio.TimeoutError` is raised. Whatever the subscriber sends after
        its header is read and thrown away (counted in :attr:`ignored_bytes`), never kept.
        """
        error = self._check(header)
        if error is not None:
            self.refused += 1
            writer.write(encode_header({"error": error}))
            await asyncio.wait_for(writer.drain(), drain_timeout_s)
            writer.close()
            return
        writer.write(encode_header(self._reply_fields()))
        if self.latch and self._last is not None:
            writer.write(self._last)
        await asyncio.wait_for(writer.drain(), drain_timeout_s)
        link = _TcpLink(header.get("callerid", "?"), writer, peer=str(writer.get_extra_info("peername")))
        self._tcp.append(link)
        self._connected.set()
        try:  # a subscriber sends nothing after its header; EOF means it left
            while chunk := await reader.read(65536):
                self.ignored_bytes += len(chunk)
        except ConnectionError:
            pass
        finally:
            if link in self._tcp:
                self._tcp.remove(link)
            writer.close()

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
        self._udp.append(link)
        self._connected.set()
        reply_header = encode_header_fields(
            {"callerid": self.node.name, "md5sum": self.msg_type.MD5, "type": self.msg_type.TYPE,
             "topic": self.topic, "message_definition": self.msg_type.DEFINITION}
        )
        return ["UDPROS", self.node.advertise_host, self.node.udp_port, link.connection_id, link.max_datagram,
                xmlrpc.client.Binary(reply_header)]

    def publish(self, msg: Message) -> None:
        """Send ``msg`` to every subscriber now (never blocks; a stuck TCP peer loses messages)."""
        self.publish_bytes(msg.encode())

    def publish_bytes(self, body: bytes) -> None:
        """Send an already serialized message body (what :meth:`publish` sends after encoding)."""
        data = frame(body)
        if self.latch:
            self._last = data
        for link in list(self._tcp):
            transport = link.writer.transport
            if transport.is_closing():
                continue
            if transport.get_write_buffer_size() > MAX_BACKLOG_BYTES:
                link.dropped += 1
                self.dropped += 1
                continue
            link.writer.write(data)
        for link in self._udp:
            link.message_id = udpros.next_message_id(link.message_id)
            try:
                datagrams = udpros.split_message(body, link.connection_id, link.message_id, link.max_datagram)
            except RosDecodeError:  # too many datagrams at this subscriber's size: its loss alone
                self.dropped += 1
                continue
            self.node.send_udp(datagrams, link.addr)
        self.messages_sent += 1

    async def close(self) -> None:
        for link in self._tcp:
            link.writer.close()
        self._tcp.clear()
        self._udp.clear()
