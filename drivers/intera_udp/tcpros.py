"""TCPROS connection headers and message framing — pure.

A connection header is ``uint32 total length`` + fields, each ``uint32 length`` + ``key=value``
(little-endian). After the handshake every message is ``uint32 length`` + body. :class:`FrameReader`
reassembles frames from arbitrary TCP chunks and refuses absurd lengths before buffering them.
"""

from __future__ import annotations

import struct

from drivers.intera_udp.errors import RosDecodeError

_U32 = struct.Struct("<I")

MAX_HEADER_BYTES = 64 * 1024
"""A connection header larger than this is refused (real ones are a few hundred bytes, plus the
message definition)."""
MAX_MESSAGE_BYTES = 16 * 1024 * 1024
"""A frame larger than this is refused (roscpp allows 1e9; a Sawyer message is < 1 kB)."""


def encode_header_fields(fields: dict[str, str]) -> bytes:
    """The fields without the outer length (the form UDPROS carries in XML-RPC)."""
    out = []
    for key, value in fields.items():
        if "=" in key:
            raise RosDecodeError(f"a connection header key may not contain '=': {key!r}")
        item = f"{key}={value}".encode("utf-8")
        out.append(_U32.pack(len(item)) + item)
    return b"".join(out)


def encode_header(fields: dict[str, str]) -> bytes:
    """A complete connection header: uint32 total length, then the fields."""
    body = encode_header_fields(fields)
    return _U32.pack(len(body)) + body


def decode_header_fields(data: bytes | memoryview) -> dict[str, str]:
    """Parse header fields (without the outer length)."""
    if len(data) > MAX_HEADER_BYTES:
        raise RosDecodeError(f"connection header of {len(data)} bytes exceeds {MAX_HEADER_BYTES}")
    fields: dict[str, str] = {}
    pos = 0
    while pos < len(data):
        if pos + 4 > len(data):
            raise RosDecodeError(f"connection header truncated in a field length at byte {pos}")
        (n,) = _U32.unpack_from(data, pos)
        pos += 4
        if pos + n > len(data):
            raise RosDecodeError(f"connection header field of {n} bytes runs past the end ({len(data) - pos} left)")
        raw = bytes(data[pos : pos + n])
        pos += n
        try:
            item = raw.decode("utf-8")
        except UnicodeDecodeError:
            raise RosDecodeError("connection header field is not valid UTF-8") from None
        key, sep, value = item.partition("=")
        if not sep or not key:
            raise RosDecodeError(f"connection header field without 'key=': {item[:40]!r}")
        fields[key] = value
    return fields


def decode_header(data: bytes | memoryview) -> dict[str, str]:
    """Parse a complete header (outer length included); the length must match exactly."""
    if len(data) < 4:
        raise RosDecodeError(f"a connection header starts with a 4-byte length, got {len(data)} bytes")
    (n,) = _U32.unpack_from(data, 0)
    if n != len(data) - 4:
        raise RosDecodeError(f"connection header says {n} bytes but {len(data) - 4} follow")
    return decode_header_fields(memoryview(data)[4:])


def header_length(prefix: bytes | memoryview, limit: int = MAX_HEADER_BYTES) -> int:
    """The length a connection header announces in its 4-byte ``prefix``, checked against ``limit``
    (bytes) before anything is read for it."""
    if len(prefix) != 4:
        raise RosDecodeError(f"a connection header starts with a 4-byte length, got {len(prefix)} bytes")
    (n,) = _U32.unpack_from(prefix, 0)
    if n > limit:
        raise RosDecodeError(f"connection header of {n} bytes exceeds the limit of {limit}")
    return n


def frame(body: bytes) -> bytes:
    """One TCPROS frame: uint32 length + body."""
    return _U32.pack(len(body)) + body


class FrameReader:
    """Incremental reassembly of length-prefixed frames (connection header, then messages).

    Feed it TCP chunks with :meth:`feed`; it returns the complete frames. A length above ``limit``
    raises RosDecodeError at once, before anything is buffered for it.
    """

    def __init__(self, limit: int = MAX_MESSAGE_BYTES) -> None:
        self.limit = limit
        self._buf = bytearray()

    def feed(self, chunk: bytes) -> list[bytes]:
        self._buf += chunk
        frames = []
        while len(self._buf) >= 4:
            (n,) = _U32.unpack_from(self._buf, 0)
            if n > self.limit:
                raise RosDecodeError(f"frame of {n} bytes exceeds the limit of {self.limit}")
            if len(self._buf) < 4 + n:
                break
            frames.append(bytes(self._buf[4 : 4 + n]))
            del self._buf[: 4 + n]
        return frames

    @property
    def pending(self) -> int:
        """Bytes buffered for an incomplete frame."""
        return len(self._buf)
