"""RDT (Raw Data Transfer) codec for the ATI Net F/T and Ethernet Axia — pure: bytes in, values out.

Wire format (big-endian, ATI Net F/T manual §10, Axia manual §12):

* request, host → sensor, 8 bytes: ``>HHI`` = (0x1234, command, sample_count); sample_count 0
  streams until STOP, N > 0 sends exactly N records;
* record, sensor → host, 36 bytes: ``>IIIiiiiii`` = (rdt_sequence, ft_sequence, status,
  Fx, Fy, Fz, Tx, Ty, Tz) with forces and torques in counts;
* datagram: 1 record in real-time mode, 1–40 records back to back in buffered mode.

Every decoder raises :class:`~drivers.ati_netft.errors.RDTDecodeError` (a ``ValueError``) with a
message naming what was wrong; nothing here touches a socket or a clock.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass
from enum import IntEnum

import numpy as np

from drivers.ati_netft.errors import RDTDecodeError

RDT_PORT = 49152
"""UDP port of RDT on the Net F/T (configurable on the Axia)."""
REQUEST_HEADER = 0x1234
REQUEST_SIZE = 8
RECORD_SIZE = 36
MAX_RECORDS_PER_DATAGRAM = 40
"""The box's RDT buffer size range is 1–40 (40 × 36 = 1440 bytes fits one Ethernet frame)."""

_REQUEST = struct.Struct(">HHI")
RECORD_STRUCT = struct.Struct(">IIIiiiiii")
"""The record layout as a :class:`struct.Struct` (for decoding in place with ``unpack_from``)."""
RECORD_DTYPE = np.dtype(
    [
        ("rdt_sequence", ">u4"),
        ("ft_sequence", ">u4"),
        ("status", ">u4"),
        ("counts", ">i4", (6,)),
    ]
)
"""Numpy layout of one record, for vectorised batch decoding."""


class Command(IntEnum):
    """RDT commands (Net F/T manual Table 10.1)."""

    STOP = 0x0000
    START_REALTIME = 0x0002
    START_BUFFERED = 0x0003
    START_MULTI_UNIT = 0x0004
    RESET_THRESHOLD_LATCH = 0x0041
    SET_SOFTWARE_BIAS = 0x0042


STREAMING_COMMANDS = frozenset({Command.START_REALTIME, Command.START_BUFFERED, Command.START_MULTI_UNIT})


@dataclass(frozen=True)
class Request:
    """A decoded RDT request."""

    command: Command
    sample_count: int


@dataclass(frozen=True)
class Record:
    """One RDT record; ``counts`` are Fx, Fy, Fz, Tx, Ty, Tz in the box's counts."""

    rdt_sequence: int
    ft_sequence: int
    status: int
    counts: tuple[int, int, int, int, int, int]


def encode_request(command: Command | int, sample_count: int = 0) -> bytes:
    """The 8-byte request for ``command``; ``sample_count`` 0 streams until STOP."""
    if not 0 <= sample_count <= 0xFFFFFFFF:
        raise RDTDecodeError(f"sample_count must fit in 32 bits, got {sample_count}")
    return _REQUEST.pack(REQUEST_HEADER, int(Command(command)), sample_count)


def decode_request(data: bytes) -> Request:
    """Parse a request (what the emulated sensor receives)."""
    if len(data) != REQUEST_SIZE:
        raise RDTDecodeError(f"an RDT request is {REQUEST_SIZE} bytes, got {len(data)}")
    header, command, count = _REQUEST.unpack(data)
    if header != REQUEST_HEADER:
        raise RDTDecodeError(f"RDT request header must be 0x{REQUEST_HEADER:04x}, got 0x{header:04x}")
    try:
        cmd = Command(command)
    except ValueError:
        raise RDTDecodeError(f"unknown RDT command 0x{command:04x}") from None
    return Request(cmd, count)


def encode_record(rdt_sequence: int, ft_sequence: int, status: int, counts: tuple[int, ...] | list[int]) -> bytes:
    """36 bytes of one record (what the emulated sensor sends)."""
    if len(counts) != 6:
        raise RDTDecodeError(f"a record carries 6 force/torque values, got {len(counts)}")
    try:
        return RECORD_STRUCT.pack(rdt_sequence & 0xFFFFFFFF, ft_sequence & 0xFFFFFFFF, status & 0xFFFFFFFF, *counts)
    except struct.error as exc:
        raise RDTDecodeError(f"record field out of range: {exc}") from None


def _check_datagram(data: bytes) -> int:
    n = len(data)
    if n == 0 or n % RECORD_SIZE:
        raise RDTDecodeError(
            f"an RDT datagram is a multiple of {RECORD_SIZE} bytes (1–{MAX_RECORDS_PER_DATAGRAM} records), got {n} bytes"
        )
    count = n // RECORD_SIZE
    if count > MAX_RECORDS_PER_DATAGRAM:
        raise RDTDecodeError(f"an RDT datagram holds at most {MAX_RECORDS_PER_DATAGRAM} records, got {count}")
    return count


def decode_record(data: bytes, offset: int = 0) -> Record:
    """One record at ``offset``."""
    if len(data) - offset < RECORD_SIZE:
        raise RDTDecodeError(f"an RDT record is {RECORD_SIZE} bytes, only {len(data) - offset} left at offset {offset}")
    seq, ft, status, *counts = RECORD_STRUCT.unpack_from(data, offset)
    return Record(seq, ft, status, tuple(counts))  # type: ignore[arg-type]


def decode_datagram(data: bytes) -> list[Record]:
    """All records of a datagram, in order."""
    count = _check_datagram(data)
    return [decode_record(data, i * RECORD_SIZE) for i in range(count)]


def iter_datagram(data: bytes) -> list[tuple[int, ...]]:
    """The records of a datagram as plain 9-tuples (rdt_seq, ft_seq, status, Fx … Tz): the fast path."""
    count = _check_datagram(data)
    if count == 1:
        return [RECORD_STRUCT.unpack(data)]
    return list(RECORD_STRUCT.iter_unpack(data))


def decode_batch(data: bytes | bytearray | memoryview) -> np.ndarray:
    """Vectorised decode of many back-to-back records (any multiple of 36 bytes, e.g. a capture).

    Returns a structured array with fields ``rdt_sequence``, ``ft_sequence``, ``status`` and
    ``counts`` (shape (n, 6)), in native byte order.
    """
    n = len(data)
    if n == 0 or n % RECORD_SIZE:
        raise RDTDecodeError(f"a record batch is a non-empty multiple of {RECORD_SIZE} bytes, got {n}")
    raw = np.frombuffer(data, dtype=RECORD_DTYPE)
    return raw.astype(RECORD_DTYPE.newbyteorder("="))


def encode_batch(rdt_sequence: np.ndarray, ft_sequence: np.ndarray, status: np.ndarray, counts: np.ndarray) -> bytes:
    """Vectorised encode of n records (arrays of shape (n,), (n,), (n,), (n, 6))."""
    out = np.empty(len(rdt_sequence), dtype=RECORD_DTYPE)
    out["rdt_sequence"] = np.asarray(rdt_sequence) & 0xFFFFFFFF
    out["ft_sequence"] = np.asarray(ft_sequence) & 0xFFFFFFFF
    out["status"] = np.asarray(status) & 0xFFFFFFFF
    out["counts"] = counts
    return out.tobytes()

