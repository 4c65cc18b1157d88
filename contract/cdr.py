"""CDR (little-endian, XCDR1) codecs for the ROS 2 types cotrans puts on Zenoh — pure.

Payloads carry the 4-byte encapsulation header ``00 01 00 00`` (CDR_LE), as rmw_zenoh, MCAP's
``ros2msg`` profile and Foxglove expect. Alignment is relative to the byte after that header:
each primitive on a multiple of its size; a string is uint32 length (terminating NUL included),
the bytes and the NUL; a sequence is uint32 count then its elements.

Types: ``geometry_msgs/msg/WrenchStamped`` and ``sensor_msgs/msg/JointState`` (ROS 2: the header
stamp is builtin_interfaces/Time, int32 sec + uint32 nanosec). Decoders raise :class:`CdrError`
(a ``ValueError``) naming what was wrong.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass, field

ENCAPSULATION_LE = b"\x00\x01\x00\x00"


class CdrError(ValueError):
    """Bytes that are not the expected CDR payload."""


class _Writer:
    def __init__(self) -> None:
        self.buf = bytearray(ENCAPSULATION_LE)

    def _align(self, n: int) -> None:
        pad = (-(len(self.buf) - 4)) % n
        self.buf += b"\x00" * pad

    def i32(self, v: int) -> None:
        self._align(4)
        self.buf += struct.pack("<i", v)

    def u32(self, v: int) -> None:
        self._align(4)
        self.buf += struct.pack("<I", v)

    def f64s_fixed(self, values: tuple[float, ...]) -> None:
        self._align(8)
        self.buf += struct.pack(f"<{len(values)}d", *values)

    def string(self, s: str) -> None:
        raw = s.encode("utf-8") + b"\x00"
        self.u32(len(raw))
        self.buf += raw

    def strings(self, items: list[str]) -> None:
        self.u32(len(items))
        for s in items:
            self.string(s)

    def f64_seq(self, values: list[float]) -> None:
        self.u32(len(values))
        if values:
            self.f64s_fixed(tuple(values))


class _Reader:
    def __init__(self, data: bytes | memoryview, type_name: str) -> None:
        if len(data) < 4 or bytes(data[:4]) != ENCAPSULATION_LE:
            raise CdrError(f"{type_name}: expected the CDR_LE encapsulation header 00 01 00 00")
        self.data = memoryview(data)
        self.pos = 4
        self.type_name = type_name

    def _align(self, n: int) -> None:
        self.pos += (-(self.pos - 4)) % n

    def _need(self, n: int, what: str) -> None:
        if self.pos + n > len(self.data):
            raise CdrError(f"{self.type_name}: truncated reading {what} at byte {self.pos}")

    def i32(self, what: str) -> int:
        self._align(4)
        self._need(4, what)
        (v,) = struct.unpack_from("<i", self.data, self.pos)
        self.pos += 4
        return v

    def u32(self, what: str) -> int:
        self._align(4)
        self._need(4, what)
        (v,) = struct.unpack_from("<I", self.data, self.pos)
        self.pos += 4
        return v

    def f64s_fixed(self, n: int, what: str) -> tuple[float, ...]:
        self._align(8)
        self._need(8 * n, what)
        v = struct.unpack_from(f"<{n}d", self.data, self.pos)
        self.pos += 8 * n
        return v

    def string(self, what: str) -> str:
        n = self.u32(f"{what} length")
        if n == 0:
            raise CdrError(f"{self.type_name}: {what} has length 0 (a CDR string includes its NUL)")
        self._need(n, what)
        raw = bytes(self.data[self.pos : self.pos + n])
        self.pos += n
        if raw[-1] != 0:
            raise CdrError(f"{self.type_name}: {what} is not NUL-terminated")
        try:
            return raw[:-1].decode("utf-8")
        except UnicodeDecodeError:
            raise CdrError(f"{self.type_name}: {what} is not valid UTF-8") from None

    def strings(self, what: str) -> list[str]:
        n = self.u32(f"{what} count")
        self._need(5 * n, what)  # each needs a length and at least its NUL
        return [self.string(f"{what}[{i}]") for i in range(n)]

    def f64_seq(self, what: str) -> list[float]:
        n = self.u32(f"{what} count")
        if n == 0:
            return []
        self._align(8)
        self._need(8 * n, what)
        return list(self.f64s_fixed(n, what))

    def done(self) -> None:
        # Trailing padding up to 4 bytes is allowed (CDR payloads may be padded to a word).
        if len(self.data) - self.pos > 3:
            raise CdrError(f"{self.type_name}: {len(self.data) - self.pos} bytes left over")


@dataclass
class Stamp:
    """builtin_interfaces/Time: wall-clock seconds and nanoseconds."""

    sec: int = 0
    nanosec: int = 0

    @classmethod
    def from_ns(cls, t_ns: int) -> Stamp:
        return cls(t_ns // 1_000_000_000, t_ns % 1_000_000_000)


@dataclass
class WrenchStamped:
    """geometry_msgs/msg/WrenchStamped: force (N) and torque (N·m) in ``frame_id``."""

    stamp: Stamp = field(default_factory=Stamp)
    frame_id: str = ""
    force: tuple[float, float, float] = (0.0, 0.0, 0.0)
    torque: tuple[float, float, float] = (0.0, 0.0, 0.0)

    TYPE = "geometry_msgs/msg/WrenchStamped"

    def encode(self) -> bytes:
        w = _Writer()
        w.i32(self.stamp.sec)
        w.u32(self.stamp.nanosec)
        w.string(self.frame_id)
        w.f64s_fixed(tuple(self.force) + tuple(self.torque))
        return bytes(w.buf)

    @classmethod
    def decode(cls, data: bytes | memoryview) -> WrenchStamped:
        r = _Reader(data, cls.TYPE)
        stamp = Stamp(r.i32("stamp.sec"), r.u32("stamp.nanosec"))
        frame = r.string("frame_id")
        v = r.f64s_fixed(6, "wrench")
        r.done()
        return cls(stamp, frame, v[:3], v[3:])  # type: ignore[arg-type]


@dataclass
class JointStateCdr:
    """sensor_msgs/msg/JointState (ROS 2): positions (rad), velocities (rad/s), efforts (N·m)."""

    stamp: Stamp = field(default_factory=Stamp)
    frame_id: str = ""
    name: list[str] = field(default_factory=list)
    position: list[float] = field(default_factory=list)
    velocity: list[float] = field(default_factory=list)
    effort: list[float] = field(default_factory=list)

    TYPE = "sensor_msgs/msg/JointState"

    def encode(self) -> bytes:
        w = _Writer()
        w.i32(self.stamp.sec)
        w.u32(self.stamp.nanosec)
        w.string(self.frame_id)
        w.strings(self.name)
        w.f64_seq(self.position)
        w.f64_seq(self.velocity)
        w.f64_seq(self.effort)
        return bytes(w.buf)

    @classmethod
    def decode(cls, data: bytes | memoryview) -> JointStateCdr:
        r = _Reader(data, cls.TYPE)
        msg = cls(Stamp(r.i32("stamp.sec"), r.u32("stamp.nanosec")), r.string("frame_id"), r.strings("name"),
                  r.f64_seq("position"), r.f64_seq("velocity"), r.f64_seq("effort"))
        r.done()
        return msg


class WrenchReader:
    """Force (N) and torque (N·m) from WrenchStamped payloads, fast when the layout repeats.

    A publisher sends the same frame_id every time, so the six doubles sit at the same offset. The
    first payload (and any whose length or bytes before the doubles differ) is decoded in full by
    :meth:`WrenchStamped.decode`, with all its checks (a :class:`CdrError` for bytes that are not a
    WrenchStamped); later ones are read at the remembered offset.
    """

    def __init__(self) -> None:
        self._length = -1
        self._layout = b""
        """The encapsulation header, then frame_id's length, bytes and padding: what must repeat."""
        self._offset = 0

    def read(self, data: bytes) -> tuple[float, float, float, float, float, float]:
        """(Fx, Fy, Fz, Tx, Ty, Tz)."""
        off = self._offset
        if len(data) == self._length and data[:4] + data[12:off] == self._layout:
            return struct.unpack_from("<6d", data, off)
        msg = WrenchStamped.decode(data)
        off = len(data) - 48  # the doubles end the message
        self._length, self._offset, self._layout = len(data), off, bytes(data[:4]) + bytes(data[12:off])
        return (*msg.force, *msg.torque)  # type: ignore[return-value]


class JointStateEncoder:
    """JointState payloads of a fixed layout from a template built once: the names, the frame_id and
    which of position, velocity and effort carry one value per name (the others empty) never change,
    so an encode patches the stamp and the doubles in with ``struct.pack_into`` instead of walking a
    CDR writer (a hot path: the bridge's joint states at 100 Hz, the controller's command)."""

    ARRAYS = ("position", "velocity", "effort")

    def __init__(self, names: list[str] | tuple[str, ...], frame_id: str = "",
                 arrays: tuple[str, ...] = ARRAYS) -> None:
        unknown = set(arrays) - set(self.ARRAYS)
        if unknown:
            raise ValueError(f"JointState has no array {sorted(unknown)[0]!r}; it has {', '.join(self.ARRAYS)}")
        self.n = len(names)
        w = _Writer()
        w.i32(0)
        w.u32(0)
        w.string(frame_id)
        w.strings(list(names))
        self._offsets: list[int] = []
        """Byte offset of the first double of each array in ``arrays``, in the order of :data:`ARRAYS`."""
        for what in self.ARRAYS:
            if what in arrays:
                w.u32(self.n)
                w._align(8)
                self._offsets.append(len(w.buf))
                w.f64s_fixed((0.0,) * self.n)
            else:
                w.f64_seq([])
        self._template = bytes(w.buf)
        self._format = f"<{self.n}d"

    def encode_arrays(self, stamp_ns: int, *arrays: list[float] | tuple[float, ...]) -> bytes:
        """The payload stamped ``stamp_ns`` (ns) with the given arrays, one per array of the layout in
        the order position, velocity, effort, each in the names' order."""
        buf = bytearray(self._template)
        struct.pack_into("<iI", buf, 4, stamp_ns // 1_000_000_000, stamp_ns % 1_000_000_000)
        for offset, values in zip(self._offsets, arrays, strict=True):
            struct.pack_into(self._format, buf, offset, *values)
        return bytes(buf)


class JointVelocityEncoder(JointStateEncoder):
    """The command's JointState: names and velocity only, frame_id empty (the controller's hot path)."""

    def __init__(self, names: list[str] | tuple[str, ...]) -> None:
        super().__init__(names, "", ("velocity",))

    def encode(self, stamp_ns: int, velocity: list[float] | tuple[float, ...]) -> bytes:
        """The payload for ``velocity`` (rad/s, in the names' order), stamped ``stamp_ns`` (wall clock, ns)."""
        return self.encode_arrays(stamp_ns, velocity)


class JointStateReader:
    """Position and velocity of ``names`` from JointState payloads, fast when the layout repeats.

    A publisher sends the same frame_id, names and sequence lengths in every message, so the doubles
    sit at the same offsets each time. The first payload (and any whose layout differs) is decoded in
    full, with every check of :meth:`JointStateCdr.decode`; later ones whose length and layout bytes
    (frame_id, names, counts) equal it are read at the remembered offsets.

    Raises (from :meth:`read`): CdrError for bytes that are not a JointState, KeyError naming a joint
    the message lacks, ValueError when it has no position (unless ``with_position`` is False: a
    velocity command has none, and its position is then read as ``()``) or velocity for every name.
    """

    def __init__(self, names: list[str] | tuple[str, ...], with_position: bool = True) -> None:
        self.names = tuple(names)
        self.with_position = with_position
        self._length = -1
        self._layout = b""
        self._layout_end = 0
        self._counts: list[tuple[int, int]] = []
        self._pos_offset = self._vel_offset = 0
        self._index: list[int] = []
        """Where each of ``names`` sits in the message's arrays."""
        self._format = ""

    def read(self, data: bytes) -> tuple[tuple[float, ...], tuple[float, ...]]:
        """(position rad, velocity rad/s), each in ``names`` order."""
        return self.read_stamped(data)[1:]

    def read_stamped(self, data: bytes) -> tuple[int, tuple[float, ...], tuple[float, ...]]:
        """(header stamp ns, position rad, velocity rad/s), the arrays in ``names`` order."""
        if len(data) == self._length and data[12:self._layout_end] == self._layout and all(
                struct.unpack_from("<I", data, off)[0] == n for off, n in self._counts):
            sec, nanosec = struct.unpack_from("<iI", data, 4)
            stamp_ns = sec * 1_000_000_000 + nanosec
            vel = struct.unpack_from(self._format, data, self._vel_offset)
            if not self.with_position:
                return stamp_ns, (), tuple(vel[i] for i in self._index)
            pos = struct.unpack_from(self._format, data, self._pos_offset)
            return stamp_ns, tuple(pos[i] for i in self._index), tuple(vel[i] for i in self._index)
        return self._learn(data)

    def _learn(self, data: bytes) -> tuple[int, tuple[float, ...], tuple[float, ...]]:
        msg = JointStateCdr.decode(data)
        index = {n: i for i, n in enumerate(msg.name)}
        missing = [n for n in self.names if n not in index]
        if missing:
            raise KeyError(f"JointState has no joint {missing[0]!r} (has {msg.name})")
        if (self.with_position and len(msg.position) != len(msg.name)) or len(msg.velocity) != len(msg.name):
            raise ValueError(f"JointState has {len(msg.name)} names but {len(msg.position)} positions and "
                             f"{len(msg.velocity)} velocities")
        r = _Reader(data, JointStateCdr.TYPE)  # walk it once more for the offsets
        r.i32("")
        r.u32("")
        r.string("")
        r.strings("")
        layout_end = r.pos
        counts = []
        offsets = []
        for what in ("position", "velocity", "effort"):
            r._align(4)
            counts.append((r.pos, struct.unpack_from("<I", data, r.pos)[0]))
            offsets.append(r.pos + 4 + (-(r.pos + 4 - 4)) % 8)
            r.f64_seq(what)
        self._length, self._layout, self._layout_end = len(data), bytes(data[12:layout_end]), layout_end
        self._counts = counts
        self._pos_offset, self._vel_offset = offsets[0], offsets[1]
        self._index = [index[n] for n in self.names]
        self._format = f"<{len(msg.name)}d"
        position = tuple(msg.position[i] for i in self._index) if self.with_position else ()
        return msg.stamp.sec * 1_000_000_000 + msg.stamp.nanosec, position, tuple(msg.velocity[i] for i in self._index)
