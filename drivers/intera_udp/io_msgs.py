"""Intera's IO device messages, for the wrist cuff — pure: bytes in, dataclasses out, and back.

Sawyer's cuff is the IO device ``robot/cuff``: its state on ``/io/robot/cuff/state``
(``intera_core_msgs/IODeviceStatus``), its configuration on ``/io/robot/cuff/config``
(``intera_core_msgs/IODeviceConfiguration``, which ``intera_interface.Cuff`` waits for before it reads
the state). A signal's value is a JSON string, an array of one (``"[0]"``, ``"[1]"``), its
``format`` a JSON object with ``type`` and ``role`` (``{"role":"input","type":"int"}``); that is how
``intera_io.IODeviceInterface.load_state`` reads them, and how Rethink's recording of a robot's IO
(sawyer_simulator ``sawyer_gazebo/share/bags/robot_io.bag``) carries them. The definitions are
intera_common's ``intera_core_msgs/msg/IO*.msg``; the md5 sums are derived from them
(:func:`drivers.intera_udp.ros1_msgs.md5_of_definition`) and match that recording's
(IODeviceStatus ``0d0c97a2…``, IODeviceConfiguration ``6757fad6…``).
"""

from __future__ import annotations

import json
import struct
from dataclasses import dataclass, field
from typing import ClassVar

from drivers.intera_udp.errors import RosDecodeError
from drivers.intera_udp.ros1_msgs import _SEPARATOR, Message, Reader, _string, md5_of_definition, stamp_of

_TIME = struct.Struct("<II")
_U32 = struct.Struct("<I")

CUFF_SIGNALS: tuple[str, ...] = ("right_button_lower", "right_button_upper", "right_cuff")
"""The cuff's signals, as ``intera_interface.Cuff`` names them (``right_cuff``: the squeeze)."""
CUFF_STATE_TOPIC = "/io/robot/cuff/state"
CUFF_CONFIG_TOPIC = "/io/robot/cuff/config"

_IOSTATUS = ("string tag\nstring DOWN = down\nstring READY = ready\nstring BUSY = busy\nstring UNREADY = unready\n"
             "string ERROR = error\nstring id\nstring detail\n")
_IOCOMPONENT_STATUS = "string name\nIOStatus status\n"
_IODATA_STATUS = "string name\nstring format\nstring data\nIOStatus status\n"
_IOCOMPONENT_CONFIG = "string name\nstring config\n"


@dataclass
class IOStatus:
    """intera_core_msgs/IOStatus: ``tag`` is down, ready, busy, unready or error."""

    tag: str = "ready"
    id: str = ""
    detail: str = "{}"

    def encode(self) -> bytes:
        return _string(self.tag) + _string(self.id) + _string(self.detail)

    @classmethod
    def read(cls, r: Reader, what: str) -> IOStatus:
        return cls(r.string(f"{what}.tag"), r.string(f"{what}.id"), r.string(f"{what}.detail"))


@dataclass
class IODataStatus:
    """intera_core_msgs/IODataStatus: a port's or signal's name, format (JSON), value (JSON array) and status."""

    name: str = ""
    format: str = ""
    data: str = "[]"
    status: IOStatus = field(default_factory=IOStatus)

    def encode(self) -> bytes:
        return _string(self.name) + _string(self.format) + _string(self.data) + self.status.encode()

    @classmethod
    def read(cls, r: Reader, what: str) -> IODataStatus:
        return cls(r.string(f"{what}.name"), r.string(f"{what}.format"), r.string(f"{what}.data"),
                   IOStatus.read(r, f"{what}.status"))

    def value(self) -> object:
        """The value, as intera_io reads it: the JSON array's first element, or None if it is empty.

        Raises:
            RosDecodeError: ``data`` is not a JSON array.
        """
        try:
            parsed = json.loads(self.data)
        except json.JSONDecodeError:
            raise RosDecodeError(f"IODataStatus {self.name!r}: data {self.data!r} is not JSON") from None
        if not isinstance(parsed, list):
            raise RosDecodeError(f"IODataStatus {self.name!r}: data {self.data!r} is not a JSON array")
        return parsed[0] if parsed else None


Stamp = tuple[int, int]
"""A ROS ``time``: (sec, nsec), wall clock."""


def _time(t: Stamp) -> bytes:
    return _TIME.pack(*t)


def _read_time(r: Reader, what: str) -> Stamp:
    return r.u32(f"{what}.sec"), r.u32(f"{what}.nsec")


def _array(items: list[IODataStatus]) -> bytes:
    return _U32.pack(len(items)) + b"".join(x.encode() for x in items)


@dataclass
class IODeviceStatus(Message):
    """intera_core_msgs/IODeviceStatus: a device's state, its ports' and signals' values; times as (sec, nsec)."""

    time: Stamp = (0, 0)
    device_name: str = ""
    device_status: IOStatus = field(default_factory=IOStatus)
    ports: list[IODataStatus] = field(default_factory=list)
    signals: list[IODataStatus] = field(default_factory=list)
    commands: list[Stamp] = field(default_factory=list)
    responses: list[str] = field(default_factory=list)

    TYPE = "intera_core_msgs/IODeviceStatus"
    DEFINITION = (
        "time time\nIOComponentStatus device\nIODataStatus[] ports\nIODataStatus[] signals\ntime[] commands\n"
        "string[] responses\n"
        + _SEPARATOR + "MSG: intera_core_msgs/IOComponentStatus\n" + _IOCOMPONENT_STATUS
        + _SEPARATOR + "MSG: intera_core_msgs/IOStatus\n" + _IOSTATUS
        + _SEPARATOR + "MSG: intera_core_msgs/IODataStatus\n" + _IODATA_STATUS
    )
    MD5 = md5_of_definition(DEFINITION)

    def encode(self) -> bytes:
        return b"".join((
            _time(self.time), _string(self.device_name), self.device_status.encode(), _array(self.ports),
            _array(self.signals), _U32.pack(len(self.commands)), b"".join(_time(t) for t in self.commands),
            _U32.pack(len(self.responses)), b"".join(_string(s) for s in self.responses)))

    @classmethod
    def decode(cls, data: bytes | memoryview) -> IODeviceStatus:
        r = Reader(data, cls.TYPE)
        t = _read_time(r, "time")
        name, status = r.string("device.name"), IOStatus.read(r, "device.status")
        lists = []
        for what in ("ports", "signals"):
            n = r.u32(f"{what} count")
            r._need(4 * 6 * n, what)  # each entry is at least six string lengths
            lists.append([IODataStatus.read(r, f"{what}[{i}]") for i in range(n)])
        n = r.u32("commands count")
        r._need(8 * n, "commands")
        commands = [_read_time(r, f"commands[{i}]") for i in range(n)]
        responses = r.strings("responses")
        r.done()
        return cls(t, name, status, lists[0], lists[1], commands, responses)

    def signal(self, name: str) -> IODataStatus | None:
        """The signal called ``name``, or None."""
        return next((s for s in self.signals if s.name == name), None)


@dataclass
class IODeviceConfiguration(Message):
    """intera_core_msgs/IODeviceConfiguration: the device's, its ports' and signals' configuration (JSON)."""

    time: Stamp = (0, 0)
    commanded: str = ""
    upgraded: str = ""
    device: tuple[str, str] = ("", "")
    """(name, config JSON)."""
    ports: list[tuple[str, str]] = field(default_factory=list)
    signals: list[tuple[str, str]] = field(default_factory=list)

    TYPE = "intera_core_msgs/IODeviceConfiguration"
    DEFINITION = (
        "time time\nstring commanded\nstring upgraded\nIOComponentConfiguration device\n"
        "IOComponentConfiguration[] ports\nIOComponentConfiguration[] signals\n"
        + _SEPARATOR + "MSG: intera_core_msgs/IOComponentConfiguration\n" + _IOCOMPONENT_CONFIG
    )
    MD5 = md5_of_definition(DEFINITION)

    def encode(self) -> bytes:
        def pairs(items: list[tuple[str, str]]) -> bytes:
            return _U32.pack(len(items)) + b"".join(_string(a) + _string(b) for a, b in items)

        return b"".join((_time(self.time), _string(self.commanded), _string(self.upgraded),
                         _string(self.device[0]) + _string(self.device[1]), pairs(self.ports), pairs(self.signals)))

    @classmethod
    def decode(cls, data: bytes | memoryview) -> IODeviceConfiguration:
        r = Reader(data, cls.TYPE)
        t = _read_time(r, "time")
        commanded, upgraded = r.string("commanded"), r.string("upgraded")
        device = (r.string("device.name"), r.string("device.config"))
        lists = []
        for what in ("ports", "signals"):
            n = r.u32(f"{what} count")
            r._need(8 * n, what)
            lists.append([(r.string(f"{what}[{i}].name"), r.string(f"{what}[{i}].config")) for i in range(n)])
        r.done()
        return cls(t, commanded, upgraded, device, lists[0], lists[1])


_SIGNAL_FORMAT = json.dumps({"role": "input", "type": "int"}, separators=(",", ":"))


def cuff_state(t: float, values: dict[str, bool]) -> IODeviceStatus:
    """The cuff's state at wall time ``t`` (s) with these signal values (the others 0), as the robot
    words it: ``int`` inputs, ``"[0]"`` or ``"[1]"``, every status ``ready``."""
    return IODeviceStatus(stamp_of(t), "cuff", IOStatus(), [], [
        IODataStatus(name, _SIGNAL_FORMAT, f"[{int(bool(values.get(name, False)))}]") for name in CUFF_SIGNALS])


def cuff_config(t: float) -> IODeviceConfiguration:
    """The cuff's configuration at wall time ``t`` (s): the device ``cuff`` and its three input signals."""
    return IODeviceConfiguration(stamp_of(t), "", "", ("cuff", "{}"), [],
                                 [(name, _SIGNAL_FORMAT) for name in CUFF_SIGNALS])


def cuff_signal(msg: IODeviceStatus, name: str) -> bool | None:
    """Whether the cuff's signal ``name`` is on (a value ≠ 0), or None if the state lacks it or does
    not call it ``ready``.

    Raises:
        RosDecodeError: the signal's data is not a JSON array.
    """
    s = msg.signal(name)
    if s is None or s.status.tag != "ready":
        return None
    return bool(s.value())
