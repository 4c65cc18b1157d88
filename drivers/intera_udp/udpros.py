"""UDPROS datagrams — pure: the 8-byte header, splitting a message into datagrams and reassembly.

Header (roscpp ``TransportUDPHeader``, little-endian on every platform that matters):
``uint32 connection_id, uint8 op, uint8 message_id, uint16 block``. ``op`` is DATA0 for the first
datagram of a message (``block`` = number of datagrams) and DATAN for the rest (``block`` = index
1, 2, …). The payload stream is the TCPROS one: uint32 length + body, cut into pieces of at most
``max_datagram_size − 8`` bytes. ``message_id`` counts messages modulo 256, skipping 0.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass
from enum import IntEnum

from drivers.intera_udp.errors import RosDecodeError

HEADER = struct.Struct("<IBBH")
_U32 = struct.Struct("<I")
HEADER_SIZE = HEADER.size
DEFAULT_MAX_DATAGRAM = 1500
"""roscpp substitutes 1500 when a peer asks for 0."""
MAX_BLOCKS = 1024
"""A message announced as more datagrams than this is refused (1.5 MB at 1500 bytes each)."""


class Op(IntEnum):
    DATA0 = 0
    DATAN = 1
    PING = 2
    ERR = 3


@dataclass(frozen=True)
class DatagramHeader:
    connection_id: int
    op: Op
    message_id: int
    block: int


def decode_datagram(data: bytes) -> tuple[DatagramHeader, bytes]:
    """Split a datagram into its header and payload."""
    if len(data) < HEADER_SIZE:
        raise RosDecodeError(f"a UDPROS datagram has an {HEADER_SIZE}-byte header, got {len(data)} bytes")
    conn, op, msg_id, block = HEADER.unpack_from(data)
    try:
        op_ = Op(op)
    except ValueError:
        raise RosDecodeError(f"unknown UDPROS op {op}") from None
    return DatagramHeader(conn, op_, msg_id, block), data[HEADER_SIZE:]


def split_message(body: bytes, connection_id: int, message_id: int, max_datagram: int = DEFAULT_MAX_DATAGRAM) -> list[bytes]:
    """The datagrams that carry one message (its TCPROS length prefix included)."""
    payload_max = max_datagram - HEADER_SIZE
    if payload_max <= 0:
        raise RosDecodeError(f"max_datagram_size {max_datagram} leaves no room for a payload")
    stream = struct.pack("<I", len(body)) + body
    pieces = [stream[i : i + payload_max] for i in range(0, len(stream), payload_max)]
    if len(pieces) > MAX_BLOCKS:
        raise RosDecodeError(f"a {len(body)}-byte message needs {len(pieces)} datagrams, more than {MAX_BLOCKS}")
    out = [HEADER.pack(connection_id, Op.DATA0, message_id, len(pieces)) + pieces[0]]
    out += [HEADER.pack(connection_id, Op.DATAN, message_id, i) + p for i, p in enumerate(pieces[1:], start=1)]
    return out


def next_message_id(message_id: int) -> int:
    """The id after ``message_id`` (1…255, skipping 0)."""
    return message_id % 255 + 1


class Reassembler:
    """Rebuild messages from the datagrams of one connection, as roscpp does: DATAN blocks must come
    in order and carry the current message_id; a new DATA0 drops a message in progress.

    Attributes: ``messages``, ``dropped`` (incomplete or out-of-order messages abandoned),
    ``bad`` (datagrams that were not UDPROS or not for this connection).

    :meth:`feed` copies what it keeps, so a datagram may be a view of a receive buffer that the next
    read overwrites.
    """

    def __init__(self, connection_id: int) -> None:
        self.connection_id = connection_id
        self.messages = self.dropped = self.bad = 0
        self._parts: list[bytes] = []
        self._expect = 0
        self._msg_id = -1

    def feed(self, data: bytes | memoryview) -> bytes | None:
        """A complete message body, or None."""
        if len(data) >= HEADER_SIZE + 4:  # the steady case first: a whole message in one DATA0
            conn, op, msg_id, block = HEADER.unpack_from(data)
            if op == Op.DATA0 and block == 1 and conn == self.connection_id:
                if self._parts:
                    self.dropped += 1
                    self._parts = []
                self._expect, self._msg_id = 1, msg_id
                (n,) = _U32.unpack_from(data, HEADER_SIZE)
                if n != len(data) - HEADER_SIZE - 4:
                    self.bad += 1
                    return None
                self.messages += 1
                return bytes(data[HEADER_SIZE + 4 :])
        try:
            head, payload = decode_datagram(data)
        except RosDecodeError:
            self.bad += 1
            return None
        if head.connection_id != self.connection_id:
            self.bad += 1
            return None
        if head.op is Op.DATA0:
            if self._parts:
                self.dropped += 1
            if not 1 <= head.block <= MAX_BLOCKS:
                self.bad += 1
                self._parts = []
                return None
            self._parts, self._expect, self._msg_id = [bytes(payload)], head.block, head.message_id
        elif head.op is Op.DATAN:
            if not self._parts or head.message_id != self._msg_id or head.block != len(self._parts):
                if self._parts:
                    self.dropped += 1
                self._parts = []
                return None
            self._parts.append(bytes(payload))
        else:
            return None  # PING / ERR carry no message
        if len(self._parts) < self._expect:
            return None
        stream = b"".join(self._parts)
        self._parts = []
        if len(stream) < 4:
            self.bad += 1
            return None
        (n,) = _U32.unpack_from(stream)
        if n != len(stream) - 4:
            self.bad += 1
            return None
        self.messages += 1
        return stream[4:]
