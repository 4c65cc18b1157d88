"""Record every cotrans key into MCAP, readable by Foxglove and ``mcap_ros2``.

CDR keys (``application/cdr;<type>``) become channels with a ``ros2msg`` schema (the full message
definition, dependencies included) and ``cdr`` messages; JSON keys become ``json`` channels with a
permissive JSON schema. With a :class:`bridge.live_view.LiveView`, the view's topics (``/tf``,
``/robot_description``, ``/markers``, ``/constraints``) are written beside them with the schemas and
encodings the live Foxglove server uses, so a recording opens like a live session. Log time is the
host's wall clock at receipt. :meth:`Recorder.close` writes the summary and index, so a file closed
on SIGINT or SIGTERM is complete.
"""

from __future__ import annotations

import json
import threading
import time
from pathlib import Path

from typing import TYPE_CHECKING

import zenoh
from mcap.well_known import MessageEncoding, SchemaEncoding
from mcap.writer import Writer

if TYPE_CHECKING:
    from bridge.live_view import LiveView, ViewMessage

_SEP = "\n" + "=" * 80 + "\n"
_HEADER = "MSG: std_msgs/Header\nbuiltin_interfaces/Time stamp\nstring frame_id\n"
_TIME = "MSG: builtin_interfaces/Time\nint32 sec\nuint32 nanosec\n"
ROS2_DEFINITIONS = {
    "geometry_msgs/msg/WrenchStamped": (
        "std_msgs/Header header\ngeometry_msgs/Wrench wrench\n" + _SEP + _HEADER + _SEP + _TIME + _SEP
        + "MSG: geometry_msgs/Wrench\ngeometry_msgs/Vector3 force\ngeometry_msgs/Vector3 torque\n" + _SEP
        + "MSG: geometry_msgs/Vector3\nfloat64 x\nfloat64 y\nfloat64 z\n"
    ),
    "sensor_msgs/msg/JointState": (
        "std_msgs/Header header\nstring[] name\nfloat64[] position\nfloat64[] velocity\nfloat64[] effort\n"
        + _SEP + _HEADER + _SEP + _TIME
    ),
}
"""ros2msg schema texts of the CDR types cotrans puts."""


class Recorder:
    """Subscribe ``key_expr`` on ``session`` and write every sample to ``path`` (and, with ``view``,
    the live view's topics derived from them)."""

    def __init__(self, session: zenoh.Session, key_expr: str, path: Path | str, view: LiveView | None = None) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._file = open(self.path, "wb")
        self._writer = Writer(self._file)
        self._writer.start(profile="ros2", library="cotrans")
        self._lock = threading.Lock()
        self._channels: dict[tuple[str, str], int] = {}
        self._seq: dict[int, int] = {}
        self.messages = 0
        self.skipped = 0
        self.view = view
        self._view_channels: dict[str, int] = {}
        self._closed = False
        self._sub = session.declare_subscriber(key_expr, self._on_sample)

    def _channel(self, key: str, encoding: str) -> int | None:
        ident = (key, encoding)
        if ident in self._channels:
            return self._channels[ident]
        if encoding.startswith("application/cdr;"):
            type_name = encoding.split(";", 1)[1]
            definition = ROS2_DEFINITIONS.get(type_name)
            if definition is None:
                return None
            sid = self._writer.register_schema(type_name, SchemaEncoding.ROS2, definition.encode())
            cid = self._writer.register_channel(key, MessageEncoding.CDR, sid)
        elif encoding.startswith("application/json"):
            schema = {"type": "object", "title": key.rsplit("/", 1)[-1], "additionalProperties": True}
            sid = self._writer.register_schema(key, SchemaEncoding.JSONSchema, json.dumps(schema).encode())
            cid = self._writer.register_channel(key, MessageEncoding.JSON, sid)
        else:
            return None
        self._channels[ident] = cid
        return cid

    def _on_sample(self, sample: zenoh.Sample) -> None:
        t_ns = time.time_ns()
        data = bytes(sample.payload.to_bytes())
        with self._lock:
            if self._closed:
                return
            cid = self._channel(str(sample.key_expr), str(sample.encoding))
            if cid is None:
                self.skipped += 1
                return
            seq = self._seq.get(cid, 0)
            self._seq[cid] = seq + 1
            self._writer.add_message(cid, log_time=t_ns, publish_time=t_ns, sequence=seq, data=data)
            self.messages += 1
            if self.view is not None:
                for m in self.view.on_sample(str(sample.key_expr), data, t_ns):
                    self._write_view(m)

    def _write_view(self, m: ViewMessage) -> None:
        cid = self._view_channels.get(m.topic)
        if cid is None:
            schema = m.schema()
            sid = self._writer.register_schema(schema.name, schema.encoding, schema.data)
            cid = self._view_channels[m.topic] = self._writer.register_channel(m.topic, m.encoding, sid)
        seq = self._seq.get(cid, 0)
        self._seq[cid] = seq + 1
        self._writer.add_message(cid, log_time=m.log_time_ns, publish_time=m.log_time_ns, sequence=seq,
                                 data=m.payload())
        self.messages += 1

    def close(self) -> None:
        """Stop recording and finish the file (summary and index)."""
        self._sub.undeclare()
        with self._lock:
            if self._closed:
                return
            self._closed = True
            self._writer.finish()
            self._file.close()
