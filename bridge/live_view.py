"""The cell as Foxglove shows it, derived from the cell's Zenoh keys.

:class:`LiveView` turns the samples of ``…/robot/joint_states``, ``…/ft/wrench``,
``…/controller/status`` and ``…/bridge/health`` into Foxglove messages on these topics:

* ``/tf`` (``foxglove.FrameTransforms``): every link of the URDF and the tool frame (``tool``) in the
  ``base`` frame, by forward kinematics of the joint states; with ``/robot_description`` (the URDF
  as ``std_msgs/msg/String`` JSON, repeated every 2 s: a WebSocket client that joins later gets it
  too) the 3D panel draws the arm;
* ``/markers`` (``foxglove.SceneUpdate``): the operator's force as an arrow at the tool frame
  (2 cm per N), and the tool's reference frame (``tool_reference``: the level-1 reference roll and
  pitch at the tool's position and present yaw) with its allowed cone, half-angle the largest
  level-1 deviation;
* ``/constraints`` (JSON): level-1 and level-2 φ, the rows in force, the phase, and the stop state
  of the bridge and of the controller (:mod:`contract.stops`) with the cell's line from
  :func:`bridge.monitor.cell_state`.

:class:`FoxgloveServer` serves them live over Foxglove's WebSocket protocol (``cotrans monitor
--foxglove``); :class:`bridge.record.Recorder` writes the same topics, schemas and encodings into
its MCAP files, so a recording and a live session look alike. Each derived topic is thinned to
``rate_hz``; a sample that does not decode is counted, never raised.
"""

from __future__ import annotations

import json
import math
import threading
import time
from dataclasses import dataclass
from typing import Any

import foxglove
import numpy as np
import pinocchio as pin
from foxglove import messages as fm

from bridge.monitor import cell_state
from contract.cdr import JointStateCdr, WrenchStamped
from contract.robot import ARM_JOINTS, SAWYER_URDF
from contract.zenoh_io import Keys
from controller.config import AXES, ControllerConfig, load_config
from controller.orientation import matrix_from_rpy, rpy_from_matrix
from controller.robot_model import build_model

ARROW_M_PER_N = 0.02
"""Length of the force arrow per newton (m/N)."""
CONE_LENGTH_M = 0.3
"""Height of the drawn allowed cone (m)."""
DESCRIPTION_EVERY_S = 2.0
"""How often ``/robot_description`` is repeated (s): Foxglove's WebSocket does not latch."""
CONSTRAINTS_SCHEMA = {"type": "object", "title": "cotrans.Constraints", "additionalProperties": True}
DESCRIPTION_SCHEMA = {"type": "object", "title": "std_msgs/msg/String",
                      "properties": {"data": {"type": "string"}}}


@dataclass(frozen=True)
class ViewMessage:
    """One derived message: a Foxglove message type (protobuf on the wire) or a JSON document."""

    topic: str
    log_time_ns: int
    message: Any
    """A ``foxglove.messages`` object, or a dict for the JSON topics."""
    json_schema: dict | None = None
    """For a JSON document: its schema (the channel's)."""

    def schema(self) -> foxglove.Schema:
        """The channel's schema: the message type's own, or the JSON schema."""
        if self.json_schema is None:
            return self.message.get_schema()
        return foxglove.Schema(name=self.json_schema["title"], encoding="jsonschema",
                               data=json.dumps(self.json_schema).encode())

    @property
    def encoding(self) -> str:
        return "json" if self.json_schema is not None else "protobuf"

    def payload(self) -> bytes:
        return json.dumps(self.message).encode() if self.json_schema is not None else self.message.encode()


def _quaternion(R: np.ndarray) -> fm.Quaternion:
    q = pin.Quaternion(R)
    return fm.Quaternion(x=float(q.x), y=float(q.y), z=float(q.z), w=float(q.w))


def _vector(v: np.ndarray) -> fm.Vector3:
    return fm.Vector3(x=float(v[0]), y=float(v[1]), z=float(v[2]))


def _stamp(t_ns: int) -> fm.Timestamp:
    return fm.Timestamp(sec=t_ns // 1_000_000_000, nsec=t_ns % 1_000_000_000)


class LiveView:
    """Derives the view's messages from the cell's samples; feed it with :meth:`on_sample`.

    Args:
        robot: the <robot> of the key space.
        profile: the controller's profile (tool offsets, level-1 reference and bounds); the paper's by default.
        rate_hz: the most each derived topic is sent per second.
    """

    def __init__(self, robot: str = "sawyer", profile: ControllerConfig | None = None, rate_hz: float = 30.0) -> None:
        self.keys = Keys(robot)
        self.config = profile or load_config()
        self.model = build_model(self.config)  # the controller's own model, without the control law (Numba)
        self.period_ns = int(1e9 / rate_hz)
        self.undecodable = 0
        """Samples that did not decode (counted, skipped)."""
        self._lock = threading.Lock()
        self._last: dict[str, int] = {}
        self._links = [(f.name, i) for i, f in enumerate(self.model.model.frames)
                       if f.type == pin.FrameType.BODY and f.name != "base"]
        self._urdf = SAWYER_URDF.read_text(encoding="utf-8")
        l1 = self.config.level1
        self._ref = tuple(math.radians(x) for x in l1.ref_deg)
        self._cone_deg = max((l1.max_dev_deg[AXES.index(a)] for a in l1.axes if a != "yaw"), default=0.0)
        self._states: dict[str, dict] = {}

    def _due(self, topic: str, t_ns: int, period_ns: int | None = None) -> bool:
        last = self._last.get(topic)
        if last is not None and t_ns - last < (self.period_ns if period_ns is None else period_ns):
            return False
        self._last[topic] = t_ns
        return True

    def on_sample(self, key: str, payload: bytes, t_ns: int | None = None) -> list[ViewMessage]:
        """The messages this sample of ``key`` gives now (none if its topics are not due)."""
        t_ns = time.time_ns() if t_ns is None else t_ns
        k = self.keys
        try:
            with self._lock:
                out: list[ViewMessage] = []
                if key == k.joint_states:
                    out = self._joints(payload, t_ns)
                elif key == k.wrench:
                    out = self._wrench(payload, t_ns)
                elif key in (k.controller_status, k.health):
                    out = self._status(key, payload, t_ns)
                return self._description(t_ns) + out
        except (ValueError, KeyError, IndexError, TypeError):
            self.undecodable += 1
            return []

    def _description(self, t_ns: int) -> list[ViewMessage]:
        if not self._due("/robot_description", t_ns, int(DESCRIPTION_EVERY_S * 1e9)):
            return []
        return [ViewMessage("/robot_description", t_ns, {"data": self._urdf}, DESCRIPTION_SCHEMA)]

    def _joints(self, payload: bytes, t_ns: int) -> list[ViewMessage]:
        if not self._due("/tf", t_ns):
            return []
        msg = JointStateCdr.decode(payload)
        index = {n: i for i, n in enumerate(msg.name)}
        q = np.array([msg.position[index[n]] for n in ARM_JOINTS])
        if not np.isfinite(q).all():
            raise ValueError("non-finite joint positions")
        model, data = self.model.model, self.model.data
        pin.framesForwardKinematics(model, data, q)
        stamp = _stamp(t_ns)
        transforms = [fm.FrameTransform(timestamp=stamp, parent_frame_id="base", child_frame_id=name,
                                        translation=_vector(data.oMf[i].translation),
                                        rotation=_quaternion(data.oMf[i].rotation)) for name, i in self._links]
        tool = data.oMf[self.model.tool_frame_id]
        p, R = tool.translation.copy(), tool.rotation.copy()
        _, _, yaw = rpy_from_matrix(R)
        R_ref = matrix_from_rpy(self._ref[0], self._ref[1], yaw)
        transforms += [
            fm.FrameTransform(timestamp=stamp, parent_frame_id="base", child_frame_id="tool",
                              translation=_vector(p), rotation=_quaternion(R)),
            fm.FrameTransform(timestamp=stamp, parent_frame_id="base", child_frame_id="tool_reference",
                              translation=_vector(p), rotation=_quaternion(R_ref)),
        ]
        out = [ViewMessage("/tf", t_ns, fm.FrameTransforms(transforms=transforms))]
        if self._cone_deg > 0 and self._due("/markers:cone", t_ns, int(DESCRIPTION_EVERY_S * 1e9) // 4):
            radius = CONE_LENGTH_M * math.tan(math.radians(self._cone_deg))
            cone = fm.CylinderPrimitive(  # apex at the tool origin, opening along the reference z axis
                pose=fm.Pose(position=fm.Vector3(x=0, y=0, z=CONE_LENGTH_M / 2), orientation=fm.Quaternion(w=1)),
                size=fm.Vector3(x=2 * radius, y=2 * radius, z=CONE_LENGTH_M), bottom_scale=0.0, top_scale=1.0,
                color=fm.Color(r=0.2, g=0.8, b=0.2, a=0.35))
            entity = fm.SceneEntity(timestamp=stamp, frame_id="tool_reference", id="allowed_cone", frame_locked=True,
                                    cylinders=[cone])
            out.append(ViewMessage("/markers", t_ns, fm.SceneUpdate(entities=[entity])))
        return out

    def _wrench(self, payload: bytes, t_ns: int) -> list[ViewMessage]:
        if not self._due("/markers:wrench", t_ns):
            return []
        w = WrenchStamped.decode(payload)
        f = np.array(w.force, dtype=float)
        norm = float(np.linalg.norm(f))
        if not math.isfinite(norm):
            raise ValueError("non-finite force")
        # The arrow points along +x of its pose: turn x onto the force (tool frame).
        x = np.array([1.0, 0.0, 0.0])
        q = pin.Quaternion.FromTwoVectors(x, f / norm if norm > 1e-9 else x)
        rotation = fm.Quaternion(x=float(q.x), y=float(q.y), z=float(q.z), w=float(q.w))
        length = min(norm * ARROW_M_PER_N, 0.6)
        arrow = fm.ArrowPrimitive(pose=fm.Pose(position=fm.Vector3(x=0, y=0, z=0), orientation=rotation),
                                  shaft_length=length, shaft_diameter=0.008, head_length=0.03, head_diameter=0.02,
                                  color=fm.Color(r=1.0, g=0.3, b=0.1, a=1.0))
        entity = fm.SceneEntity(timestamp=_stamp(t_ns), frame_id="tool", id="operator_force", frame_locked=True,
                                arrows=[arrow] if norm > 1e-9 else [],
                                metadata=[fm.KeyValuePair(key="force_n", value=f"{norm:.2f}")])
        return [ViewMessage("/markers", t_ns, fm.SceneUpdate(entities=[entity]))]

    def _status(self, key: str, payload: bytes, t_ns: int) -> list[ViewMessage]:
        doc = json.loads(payload)
        if not isinstance(doc, dict):
            raise ValueError("not a JSON object")
        role = "controller" if key == self.keys.controller_status else "bridge"
        self._states[role] = doc
        if not self._due("/constraints", t_ns):
            return []
        status = self._states.get("controller", {})
        snapshot = {k: {"latest": self._states[r]} for r, k in (("controller", self.keys.controller_status),
                                                                  ("bridge", self.keys.health)) if r in self._states}
        out = {
            "phase": status.get("phase"),
            "phi": {lv: status.get("phi", {}).get(lv, {}) for lv in ("guard", "level1", "level2")},
            "active": status.get("active", []),
            "rpy_deg": status.get("rpy_deg"),
            "stop": {r: (self._states[r].get("latch") or {}) for r in ("bridge", "controller") if r in self._states},
            "cell": cell_state(snapshot),
        }
        return [ViewMessage("/constraints", t_ns, out, CONSTRAINTS_SCHEMA)]


class FoxgloveServer:
    """Serve a :class:`LiveView` of the samples given to :meth:`on_sample` over Foxglove's WebSocket
    protocol on ``host:port`` (0 = a free port; :attr:`port` has it)."""

    def __init__(self, view: LiveView, host: str = "127.0.0.1", port: int = 8765) -> None:
        self.view = view
        self.context = foxglove.Context()
        self._channels: dict[str, foxglove.Channel] = {}
        self._lock = threading.Lock()
        self.server = foxglove.start_server(name="cotrans", host=host, port=port, context=self.context)
        self.port = self.server.port

    def on_sample(self, key: str, payload: bytes) -> None:
        for m in self.view.on_sample(key, payload):
            with self._lock:
                channel = self._channels.get(m.topic)
                if channel is None:
                    channel = self._channels[m.topic] = foxglove.Channel(
                        m.topic, schema=m.schema(), message_encoding=m.encoding, context=self.context)
            channel.log(m.payload(), log_time=m.log_time_ns)

    def app_url(self) -> str | None:
        """The link that opens this server in the Foxglove app."""
        return self.server.app_url()

    def close(self) -> None:
        self.server.stop()
