"""ROS 1 message codecs for the Sawyer's topics — pure: bytes in, dataclasses out, and back.

ROS 1 serialization (little-endian): integers and floats as is, ``bool`` as uint8, ``time`` as
(uint32 sec, uint32 nsec), ``string`` as uint32 length + bytes, variable arrays as uint32 count +
elements. Each type carries its ROS name, its full definition as a TCPROS connection header wants
it, and its md5, derived from that definition as genmsg derives it (:func:`md5_of_definition`;
the tests check the sums against those the robot uses).

Decoders check every length against the bytes left, so a truncated frame or an absurd count raises
:class:`~drivers.intera_udp.errors.RosDecodeError` instead of allocating gigabytes.
"""

from __future__ import annotations

import hashlib
import struct
from abc import ABC, abstractmethod
from dataclasses import astuple, dataclass, field
from typing import ClassVar, Sequence

from drivers.intera_udp.errors import RosDecodeError

_U32 = struct.Struct("<I")
_I32 = struct.Struct("<i")
_HEADER_FIXED = struct.Struct("<III")
_F64 = struct.Struct("<d")


PRIMITIVE_TYPES = frozenset({"bool", "byte", "char", "int8", "uint8", "int16", "uint16", "int32", "uint32", "int64",
                             "uint64", "float32", "float64", "string", "time", "duration"})
"""The ROS 1 built-in field types (an array of one is built in too)."""
_SEPARATOR = "\n" + "=" * 80 + "\n"
"""What separates a full definition's own text from each embedded type's (``MSG: pkg/Type``)."""


def md5_of(md5_text: str) -> str:
    """The ROS 1 md5 sum of a genmsg md5 text (constants, then fields; subtypes by their md5)."""
    return hashlib.md5(md5_text.encode()).hexdigest()


def md5_of_definition(definition: str) -> str:
    """The md5 sum of a message from its full definition, as genmsg computes it.

    The definition is the message's text, then each type it embeds after a line of 80 ``=`` and a
    ``MSG: pkg/Type`` line (what a TCPROS header's ``message_definition`` carries). Comments, blank
    lines and spacing do not count; the md5 text lists the constants (``type NAME=value``) before
    the fields (``type name``), and a field of an embedded type names that type's md5 instead (its
    array brackets dropped). ``Header`` is ``std_msgs/Header``; a type named without its package is
    of the package of the type that names it.

    Raises:
        RosDecodeError: a line is neither a field nor a constant, or a field's type is neither
            built in nor embedded in the definition.
    """
    own, *embedded = definition.split(_SEPARATOR)
    texts: dict[str, str] = {}
    for section in embedded:
        first, _, text = section.partition("\n")
        texts[first.removeprefix("MSG:").strip()] = text

    def resolve(base: str, of: str) -> str | None:
        """The embedded type a field's ``base`` type names, inside type ``of`` ("" for the message)."""
        if base == "Header":
            return "std_msgs/Header"
        if "/" in base:
            return base if base in texts else None
        if of:  # a type of the same package
            full = f"{of.split('/')[0]}/{base}"
            return full if full in texts else None
        named = [t for t in texts if t.endswith("/" + base)]  # the message's own package is not written
        return named[0] if len(named) == 1 else None

    def md5_text(text: str, of: str) -> str:
        constants: list[str] = []
        fields: list[str] = []
        for line in text.splitlines():
            clean = line.split("#", 1)[0]
            words = clean.split()
            if not words:
                continue
            ros_type = words[0]
            if "=" in clean:  # a constant: type NAME=value
                if ros_type == "string":  # its value is the rest of the line, a '#' in it included
                    name, value = line.split(maxsplit=1)[1].split("=", 1)
                else:
                    name, value = " ".join(words[1:]).split("=", 1)
                constants.append(f"{ros_type} {name.strip()}={value.strip()}")
                continue
            if len(words) != 2:
                raise RosDecodeError(f"{of or 'the message'}: {line.strip()!r} is neither a field (type name) nor a constant")
            field_name, base = words[1], ros_type.split("[", 1)[0]
            if base in PRIMITIVE_TYPES:
                fields.append(f"{ros_type} {field_name}")
                continue
            embedded_type = resolve(base, of)
            if embedded_type is None:
                raise RosDecodeError(f"{of or 'the message'}: field {field_name} is of type {base}, which the "
                                     "definition does not embed")
            fields.append(f"{md5_of(md5_text(texts[embedded_type], embedded_type))} {field_name}")
        return "\n".join(constants + fields).strip()

    return md5_of(md5_text(own, ""))


class Reader:
    """Bounds-checked little-endian reader over one message body."""

    __slots__ = ("data", "pos", "type_name")

    def __init__(self, data: bytes | memoryview, type_name: str) -> None:
        self.data = data
        self.pos = 0
        self.type_name = type_name

    def _need(self, n: int, what: str) -> None:
        if self.pos + n > len(self.data):
            raise RosDecodeError(
                f"{self.type_name}: truncated at byte {self.pos} reading {what} ({n} bytes needed, "
                f"{len(self.data) - self.pos} left)"
            )

    def u8(self, what: str) -> int:
        self._need(1, what)
        v = self.data[self.pos]
        self.pos += 1
        return v

    def u16(self, what: str) -> int:
        self._need(2, what)
        v = int.from_bytes(self.data[self.pos : self.pos + 2], "little")
        self.pos += 2
        return v

    def u32(self, what: str) -> int:
        self._need(4, what)
        (v,) = _U32.unpack_from(self.data, self.pos)
        self.pos += 4
        return v

    def i32(self, what: str) -> int:
        self._need(4, what)
        (v,) = _I32.unpack_from(self.data, self.pos)
        self.pos += 4
        return v

    def f64(self, what: str) -> float:
        self._need(8, what)
        (v,) = _F64.unpack_from(self.data, self.pos)
        self.pos += 8
        return v

    def string(self, what: str) -> str:
        n = self.u32(f"{what} length")
        self._need(n, what)
        raw = bytes(self.data[self.pos : self.pos + n])
        self.pos += n
        try:
            return raw.decode("utf-8")
        except UnicodeDecodeError:
            raise RosDecodeError(f"{self.type_name}: {what} is not valid UTF-8") from None

    def strings(self, what: str) -> list[str]:
        n = self.u32(f"{what} count")
        self._need(4 * n, what)  # each string needs at least its length
        return [self.string(f"{what}[{i}]") for i in range(n)]

    def f64s(self, what: str) -> list[float]:
        n = self.u32(f"{what} count")
        self._need(8 * n, what)
        values = list(struct.unpack_from(f"<{n}d", self.data, self.pos))
        self.pos += 8 * n
        return values

    def done(self) -> None:
        if self.pos != len(self.data):
            raise RosDecodeError(f"{self.type_name}: {len(self.data) - self.pos} bytes left over after the message")


def _string(s: str) -> bytes:
    raw = s.encode("utf-8")
    return _U32.pack(len(raw)) + raw


def _strings(items: list[str]) -> bytes:
    return _U32.pack(len(items)) + b"".join(_string(s) for s in items)


def _f64s(values: list[float]) -> bytes:
    return _U32.pack(len(values)) + struct.pack(f"<{len(values)}d", *values)


HEADER_DEFINITION = "uint32 seq\ntime stamp\nstring frame_id\n"
"""std_msgs/Header's definition, as the types that embed it carry it."""


@dataclass
class Header:
    """std_msgs/Header: a sequence number, a stamp (sec, nsec; wall clock) and a frame."""

    seq: int = 0
    stamp_sec: int = 0
    stamp_nsec: int = 0
    frame_id: str = ""

    def encode(self) -> bytes:
        return _HEADER_FIXED.pack(self.seq & 0xFFFFFFFF, self.stamp_sec, self.stamp_nsec) + _string(self.frame_id)

    @classmethod
    def read(cls, r: Reader) -> Header:
        return cls(r.u32("header.seq"), r.u32("header.stamp.sec"), r.u32("header.stamp.nsec"), r.string("header.frame_id"))

    @property
    def stamp(self) -> float:
        """The stamp in seconds."""
        return self.stamp_sec + 1e-9 * self.stamp_nsec

    @classmethod
    def at(cls, t: float, seq: int = 0, frame_id: str = "") -> Header:
        """A header stamped ``t`` seconds (wall clock)."""
        return cls(seq, *stamp_of(t), frame_id)


def stamp_of(t: float) -> tuple[int, int]:
    """A ROS ``time`` (sec, nsec) from ``t`` seconds, as :meth:`Header.at` stamps it."""
    sec = int(t)
    nsec = int(round((t - sec) * 1e9))
    if nsec >= 1_000_000_000:  # the fraction rounded up to a whole second: carry it
        return sec + 1, nsec - 1_000_000_000
    return sec, nsec


class Message(ABC):
    """Base of the message types: ROS name, md5, definition, encode and decode."""

    TYPE: ClassVar[str]
    MD5: ClassVar[str]
    DEFINITION: ClassVar[str]

    @abstractmethod
    def encode(self) -> bytes:
        """The serialized body (without the 4-byte TCPROS length)."""

    @classmethod
    @abstractmethod
    def decode(cls, data: bytes | memoryview) -> Message:
        """Parse a body; raises RosDecodeError on anything malformed."""


@dataclass
class JointState(Message):
    """sensor_msgs/JointState; positions in rad, velocities in rad/s, efforts in N·m."""

    header: Header = field(default_factory=Header)
    name: list[str] = field(default_factory=list)
    position: list[float] = field(default_factory=list)
    velocity: list[float] = field(default_factory=list)
    effort: list[float] = field(default_factory=list)

    TYPE = "sensor_msgs/JointState"
    DEFINITION = (
        "Header header\n\nstring[] name\nfloat64[] position\nfloat64[] velocity\nfloat64[] effort\n"
        + _SEPARATOR + "MSG: std_msgs/Header\n" + HEADER_DEFINITION
    )
    MD5 = md5_of_definition(DEFINITION)

    def encode(self) -> bytes:
        return b"".join(
            (self.header.encode(), _strings(self.name), _f64s(self.position), _f64s(self.velocity), _f64s(self.effort))
        )

    @classmethod
    def decode(cls, data: bytes | memoryview) -> JointState:
        r = Reader(data, cls.TYPE)
        msg = cls(Header.read(r), r.strings("name"), r.f64s("position"), r.f64s("velocity"), r.f64s("effort"))
        r.done()
        return msg


@dataclass
class JointCommand(Message):
    """intera_core_msgs/JointCommand: ``mode`` selects which arrays the robot reads."""

    header: Header = field(default_factory=Header)
    mode: int = 2
    names: list[str] = field(default_factory=list)
    position: list[float] = field(default_factory=list)
    velocity: list[float] = field(default_factory=list)
    acceleration: list[float] = field(default_factory=list)
    effort: list[float] = field(default_factory=list)

    POSITION_MODE: ClassVar[int] = 1
    VELOCITY_MODE: ClassVar[int] = 2
    TORQUE_MODE: ClassVar[int] = 3
    TRAJECTORY_MODE: ClassVar[int] = 4
    TYPE = "intera_core_msgs/JointCommand"
    DEFINITION = (
        "Header header\n\nint32 mode\n\nstring[]  names\n\nfloat64[] position\nfloat64[] velocity\n"
        "float64[] acceleration\nfloat64[] effort\n\nint32 POSITION_MODE=1\nint32 VELOCITY_MODE=2\n"
        "int32 TORQUE_MODE=3\nint32 TRAJECTORY_MODE=4\n" + _SEPARATOR + "MSG: std_msgs/Header\n" + HEADER_DEFINITION
    )
    MD5 = md5_of_definition(DEFINITION)

    def encode(self) -> bytes:
        return b"".join(
            (
                self.header.encode(),
                _I32.pack(self.mode),
                _strings(self.names),
                _f64s(self.position),
                _f64s(self.velocity),
                _f64s(self.acceleration),
                _f64s(self.effort),
            )
        )

    @classmethod
    def decode(cls, data: bytes | memoryview) -> JointCommand:
        r = Reader(data, cls.TYPE)
        msg = cls(
            Header.read(r), r.i32("mode"), r.strings("names"), r.f64s("position"), r.f64s("velocity"),
            r.f64s("acceleration"), r.f64s("effort"),
        )
        r.done()
        return msg


class JointStateLayout:
    """A sensor_msgs/JointState reader for a steady stream, which sends the same names (and the same
    frame_id length and array lengths) in every message.

    The first message, and any that differs, is read by :meth:`JointState.decode`, and its layout is
    remembered. A body of the remembered length whose frame_id length, array counts and names block
    (one bytes comparison) match is then read with one ``struct.unpack_from`` at the known offsets:
    about a fifth of the full decode for a Sawyer's 9 joints. Whatever it returns is what
    :meth:`JointState.decode` returns for the same bytes, and it raises what that raises (a
    :class:`RosDecodeError`). Not thread-safe: one reader per stream.

    Attributes: ``fast_reads`` and ``full_reads``, how many bodies each way read.
    """

    __slots__ = ("fast_reads", "full_reads", "_struct", "_size", "_frame_len", "_frame_raw", "_frame",
                 "_names_at", "_names_end", "_names_raw", "_names", "_counts", "_p", "_v", "_e")

    def __init__(self) -> None:
        self.fast_reads = self.full_reads = 0
        self._struct: struct.Struct | None = None
        self._size = -1

    def decode(self, data: bytes | memoryview) -> JointState:
        """The message in ``data`` (a body without its TCPROS length); RosDecodeError if malformed."""
        st = self._struct
        if st is not None and len(data) == self._size:
            v = st.unpack_from(data)
            p, vv, e = self._p, self._v, self._e
            if (v[3] == self._frame_len and (v[p - 1], v[vv - 1], v[e - 1]) == self._counts
                    and data[self._names_at:self._names_end] == self._names_raw):
                raw = v[4]
                frame = self._frame if raw == self._frame_raw else _utf8_or_none(raw)
                if frame is not None:
                    self.fast_reads += 1
                    n_p, n_v, n_e = self._counts
                    return JointState(Header(v[0], v[1], v[2], frame), list(self._names), list(v[p:p + n_p]),
                                      list(v[vv:vv + n_v]), list(v[e:e + n_e]))
        msg = JointState.decode(data)
        self.full_reads += 1
        self._learn(msg)
        return msg

    def _learn(self, msg: JointState) -> None:
        """Remember the layout of ``msg``, a message that decoded."""
        frame_raw = msg.header.frame_id.encode("utf-8")
        names_raw = _strings(msg.name)
        counts = (len(msg.position), len(msg.velocity), len(msg.effort))
        n_f, n_n = len(frame_raw), len(names_raw)
        self._struct = struct.Struct(f"<IIII{n_f}s{n_n}xI{counts[0]}dI{counts[1]}dI{counts[2]}d")
        self._size = self._struct.size
        self._frame_len, self._frame_raw, self._frame = n_f, frame_raw, msg.header.frame_id
        self._names_at = 16 + n_f
        self._names_end = self._names_at + n_n
        self._names_raw, self._names = names_raw, tuple(msg.name)
        self._counts = counts
        # Indices in the unpacked tuple of the first value of each array (its count sits just before).
        self._p = 6
        self._v = self._p + counts[0] + 1
        self._e = self._v + counts[1] + 1


def _utf8_or_none(raw: bytes) -> str | None:
    try:
        return raw.decode("utf-8")
    except UnicodeDecodeError:
        return None


class JointCommandEncoder:
    """intera_core_msgs/JointCommand from a template, for one mode and one list of joint names: the
    header's seq and stamp and the values are packed into the constant rest with one
    ``struct.pack``, about a tenth of building and encoding a :class:`JointCommand`.

    The values go in ``velocity`` in VELOCITY_MODE and in ``position`` in POSITION_MODE, the other
    arrays empty, frame_id empty; the bytes are those of
    ``JointCommand(Header.at(t, seq), mode, names, …).encode()``. Stateless after construction, so
    safe to share between threads.
    """

    __slots__ = ("mode", "names", "length", "_struct", "_middle", "_tail")

    def __init__(self, mode: int, names: Sequence[str]) -> None:
        if mode not in (JointCommand.POSITION_MODE, JointCommand.VELOCITY_MODE):
            raise ValueError(f"a template for JointCommand mode {mode}: only POSITION_MODE and VELOCITY_MODE have one")
        self.mode = mode
        self.names = tuple(names)
        self.length = n = len(self.names)
        """How many values :meth:`encode` takes (one per name)."""
        head = _U32.pack(0) + _I32.pack(mode) + _strings(list(self.names))  # frame_id "", mode, names
        if mode == JointCommand.VELOCITY_MODE:
            self._middle, self._tail = head + _U32.pack(0) + _U32.pack(n), _U32.pack(0) * 2
        else:
            self._middle, self._tail = head + _U32.pack(n), _U32.pack(0) * 3
        self._struct = struct.Struct(f"<III{len(self._middle)}s{n}d{len(self._tail)}s")

    def encode(self, seq: int, t: float, values: Sequence[float]) -> bytes:
        """The body of the command numbered ``seq``, stamped ``t`` seconds (wall clock), carrying
        ``values`` (rad/s or rad, as many as names; struct.error otherwise)."""
        sec, nsec = stamp_of(t)
        return self._struct.pack(seq & 0xFFFFFFFF, sec, nsec, self._middle, *values, self._tail)


def _scalar(type_name: str, ros_type: str, fmt: str, py: type, doc: str) -> type:
    st = struct.Struct("<" + fmt)
    definition = f"{ros_type} data\n"
    md5 = md5_of_definition(definition)

    @dataclass
    class Scalar(Message):
        data: py = py()  # type: ignore[valid-type]

        TYPE = type_name
        MD5 = md5
        DEFINITION = definition

        def encode(self) -> bytes:
            return st.pack(self.data)

        @classmethod
        def decode(cls, raw: bytes | memoryview):  # type: ignore[override]
            if len(raw) != st.size:
                raise RosDecodeError(f"{type_name} is {st.size} bytes, got {len(raw)}")
            (value,) = st.unpack(raw)
            return cls(py(value))

    Scalar.__name__ = Scalar.__qualname__ = type_name.split("/")[1]
    Scalar.__doc__ = doc
    return Scalar


Float64 = _scalar("std_msgs/Float64", "float64", "d", float, "std_msgs/Float64.")
Bool = _scalar("std_msgs/Bool", "bool", "?", bool, "std_msgs/Bool (one byte).")
UInt16 = _scalar("std_msgs/UInt16", "uint16", "H", int, "std_msgs/UInt16.")


@dataclass
class Empty(Message):
    """std_msgs/Empty: no bytes."""

    TYPE = "std_msgs/Empty"
    DEFINITION = ""
    MD5 = md5_of_definition(DEFINITION)

    def encode(self) -> bytes:
        return b""

    @classmethod
    def decode(cls, data: bytes | memoryview) -> Empty:
        if len(data):
            raise RosDecodeError(f"std_msgs/Empty carries no bytes, got {len(data)}")
        return cls()


@dataclass
class String(Message):
    """std_msgs/String (used by the wiki's TCPROS example)."""

    data: str = ""

    TYPE = "std_msgs/String"
    DEFINITION = "string data\n"
    MD5 = md5_of_definition(DEFINITION)

    def encode(self) -> bytes:
        return _string(self.data)

    @classmethod
    def decode(cls, data: bytes | memoryview) -> String:
        r = Reader(data, cls.TYPE)
        msg = cls(r.string("data"))
        r.done()
        return msg


_ESTOP_BUTTON = (
    "uint8 ESTOP_BUTTON_UNPRESSED=0\nuint8 ESTOP_BUTTON_PRESSED=1\nuint8 ESTOP_BUTTON_UNKNOWN=2\n"
    "uint8 ESTOP_BUTTON_RELEASED=3\n"
)
_ESTOP_SOURCE = "uint8 ESTOP_SOURCE_NONE=0\nuint8 ESTOP_SOURCE_USER=1\nuint8 ESTOP_SOURCE_UNKNOWN=2\nuint8 ESTOP_SOURCE_FAULT=3\n"
_STATE_FIELDS = "bool ready\nbool enabled\nbool stopped\nbool error\nbool lowVoltage\nuint8 estop_button\nuint8 estop_source"


class _PackedState(Message):
    """A message of booleans then uint8 fields, one byte each (the robot state types)."""

    _FMT: ClassVar[struct.Struct]
    _BOOLS: ClassVar[int]

    def encode(self) -> bytes:
        return self._FMT.pack(*astuple(self))

    @classmethod
    def decode(cls, data: bytes | memoryview):  # type: ignore[override]
        if len(data) != cls._FMT.size:
            raise RosDecodeError(f"{cls.TYPE} is {cls._FMT.size} bytes, got {len(data)}")
        v = cls._FMT.unpack(data)
        return cls(*(bool(x) for x in v[: cls._BOOLS]), *v[cls._BOOLS :])


@dataclass
class RobotAssemblyState(_PackedState):
    """intera_core_msgs/RobotAssemblyState (Intera ≥ 5.3): 6 bools and 2 uint8, 8 bytes."""

    homed: bool = False
    ready: bool = False
    enabled: bool = False
    stopped: bool = False
    error: bool = False
    low_voltage: bool = False
    estop_button: int = 0
    estop_source: int = 0

    TYPE = "intera_core_msgs/RobotAssemblyState"
    DEFINITION = _ESTOP_BUTTON + _ESTOP_SOURCE + "uint8 ESTOP_SOURCE_ENGINE=4\nbool homed\n" + _STATE_FIELDS + "\n"
    MD5 = md5_of_definition(DEFINITION)
    _FMT: ClassVar[struct.Struct] = struct.Struct("<8B")
    _BOOLS: ClassVar[int] = 6


@dataclass
class AssemblyState(_PackedState):
    """intera_core_msgs/AssemblyState (Intera ≤ 5.2): RobotAssemblyState without ``homed``, 7 bytes."""

    ready: bool = False
    enabled: bool = False
    stopped: bool = False
    error: bool = False
    low_voltage: bool = False
    estop_button: int = 0
    estop_source: int = 0

    TYPE = "intera_core_msgs/AssemblyState"
    DEFINITION = _ESTOP_BUTTON + _ESTOP_SOURCE + "uint8 ESTOP_SOURCE_BRAIN=4\n" + _STATE_FIELDS + "\n"
    MD5 = md5_of_definition(DEFINITION)
    _FMT: ClassVar[struct.Struct] = struct.Struct("<7B")
    _BOOLS: ClassVar[int] = 5


MESSAGE_TYPES: dict[str, type[Message]] = {
    t.TYPE: t
    for t in (JointState, JointCommand, Float64, Bool, UInt16, Empty, String, RobotAssemblyState, AssemblyState)
}
"""Every type this module speaks, by ROS name."""

BY_MD5: dict[str, type[Message]] = {t.MD5: t for t in MESSAGE_TYPES.values()}
"""The same, by md5 (how a ``md5sum=*`` subscription learns what ``/robot/state`` really is)."""
