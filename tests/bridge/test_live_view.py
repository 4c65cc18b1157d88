"""The live view in Foxglove (bridge/live_view.py): `cotrans monitor --foxglove` as a process, fed by a
real Zenoh session with the cell's keys; a WebSocket client speaking Foxglove's protocol subscribes
and decodes the arm's transforms, the force arrow, the allowed cone, the constraints and the stop
state; and a recording carries the same topics with the same schemas and encodings."""

from __future__ import annotations

import asyncio
import base64
import json
import re
import struct
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import websockets
from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

from bridge.live_view import ARROW_M_PER_N, LiveView
from contract.cdr import JointStateCdr, Stamp, WrenchStamped
from contract.robot import ARM_JOINTS
from contract.zenoh_io import CDR, JSON, Keys, ZenohConfig, open_session
from controller.robot_model import SawyerModel
from sim_backend.experiments.launch import cli_process, free_port, stop_process

KEYS = Keys()
Q = np.radians([10.0, -50.0, 5.0, 110.0, -5.0, 35.0, 20.0])
FORCE = [3.0, 0.0, 4.0]
TOPICS = {"/tf", "/markers", "/constraints", "/robot_description"}


def _publish(session, stop: threading.Event) -> None:
    """The cell's keys at their encodings: joint states and wrench at 50 Hz, status and health at 10 Hz."""
    joints = session.declare_publisher(KEYS.joint_states, encoding=CDR.with_schema(JointStateCdr.TYPE))
    wrench = session.declare_publisher(KEYS.wrench, encoding=CDR.with_schema(WrenchStamped.TYPE))
    status = session.declare_publisher(KEYS.controller_status, encoding=JSON)
    health = session.declare_publisher(KEYS.health, encoding=JSON)
    latch = {"state": "stopped", "stop": {"code": "stale_wrench", "detail": "no wrench for 300 ms", "source": "bridge",
                                          "t": 1.0, "clears": "the wrench arrives again", "next_step": "reset"},
             "stops": 1, "resets": 0, "refused": 0}
    n = 0
    while not stop.is_set():
        now = time.time_ns()
        joints.put(JointStateCdr(Stamp.from_ns(now), "base", list(ARM_JOINTS), list(Q), [0.0] * 7, [0.0] * 7).encode())
        wrench.put(WrenchStamped(Stamp.from_ns(now), "tool", FORCE, [0.0, 0.0, 0.0]).encode())
        if n % 5 == 0:
            status.put(json.dumps({"phase": "engaged", "phi": {"level1": {"roll": -0.004, "pitch": -0.002},
                                                               "level2": {"force": 0.3}},
                                   "active": ["level2.force"], "latch": {**latch, "state": "engaged", "stop": None}}))
            health.put(json.dumps({"state": "stopped", "latch": latch, "waiting": None}))
        n += 1
        stop.wait(0.02)


@pytest.fixture
def cell_keys():
    """A Zenoh peer listening on a free loopback port and putting the cell's keys; yields the endpoint."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    session = open_session(ZenohConfig(listen=(endpoint,)))
    stop = threading.Event()
    thread = threading.Thread(target=_publish, args=(session, stop), daemon=True)
    thread.start()
    try:
        yield endpoint
    finally:
        stop.set()
        thread.join(timeout=5)
        session.close()


def _decoder(schema_name: str, b64: str):
    pool = descriptor_pool.DescriptorPool()
    for f in descriptor_pb2.FileDescriptorSet.FromString(base64.b64decode(b64)).file:
        pool.Add(f)
    return message_factory.GetMessageClass(pool.FindMessageTypeByName(schema_name))


async def _client(port: int, want: int) -> tuple[dict[str, dict], dict[str, list]]:
    """Foxglove's WebSocket protocol: read the advertisements, subscribe to every view topic, decode
    ``want`` messages of each."""
    async with websockets.connect(f"ws://127.0.0.1:{port}", subprotocols=["foxglove.sdk.v1"]) as ws:
        channels: dict[int, dict] = {}
        decoders: dict[int, object] = {}
        got: dict[str, list] = {}
        subscribed = False
        while not subscribed or any(len(got.get(t, [])) < want for t in TOPICS):
            frame = await asyncio.wait_for(ws.recv(), 10)
            if isinstance(frame, str):
                doc = json.loads(frame)
                if doc["op"] == "advertise":
                    for c in doc["channels"]:
                        channels[c["id"]] = c
                        if c["encoding"] == "protobuf":
                            decoders[c["id"]] = _decoder(c["schemaName"], c["schema"])
                    if not subscribed and TOPICS <= {c["topic"] for c in channels.values()}:
                        await ws.send(json.dumps({"op": "subscribe", "subscriptions": [
                            {"id": cid, "channelId": cid} for cid, c in channels.items() if c["topic"] in TOPICS]}))
                        subscribed = True
            elif frame[0] == 1:  # messageData: opcode, subscription id (u32), log time (u64), payload
                sub, _ = struct.unpack_from("<IQ", frame, 1)
                c = channels[sub]
                payload = frame[13:]
                value = json.loads(payload) if c["encoding"] == "json" else decoders[sub].FromString(payload)
                got.setdefault(c["topic"], []).append(value)
        return {c["topic"]: c for c in channels.values()}, got


def test_foxglove_clients_see_the_arm_the_force_the_cone_and_the_stop_state_live(cell_keys) -> None:
    proc = cli_process("monitor", "--foxglove", "--port", "0", "--connect", cell_keys, "--duration", "60", drain=True)
    try:
        deadline = time.monotonic() + 30
        port = None
        while port is None and time.monotonic() < deadline:
            m = next((re.search(r"ws://127\.0\.0\.1:(\d+)", x) for x in proc.output_lines if "ws://" in x), None)
            port = int(m.group(1)) if m else None
            if port is None:
                assert proc.poll() is None, "".join(proc.output_lines)
                time.sleep(0.1)
        assert port, "the monitor did not say where it serves"
        assert "app.foxglove.dev" in "".join(proc.output_lines)
        channels, got = asyncio.run(_client(port, want=3))
    finally:
        stop_process(proc)

    assert channels["/tf"]["schemaName"] == "foxglove.FrameTransforms"
    assert channels["/markers"]["schemaName"] == "foxglove.SceneUpdate"
    model = SawyerModel()
    p, _ = model.tool_pose(Q)
    tool = next(t for t in got["/tf"][-1].transforms if t.child_frame_id == "tool")
    assert tool.parent_frame_id == "base"
    assert np.allclose([tool.translation.x, tool.translation.y, tool.translation.z], p, atol=1e-9)
    links = {t.child_frame_id for t in got["/tf"][-1].transforms}
    assert {"right_l0", "right_l6", "right_hand", "tool", "tool_reference"} <= links
    entities = {e.id: e for u in got["/markers"] for e in u.entities}
    arrow = entities["operator_force"].arrows[0]
    assert entities["operator_force"].frame_id == "tool"
    assert arrow.shaft_length == pytest.approx(5.0 * ARROW_M_PER_N)  # |F| = 5 N
    cone = entities["allowed_cone"].cylinders[0]
    assert entities["allowed_cone"].frame_id == "tool_reference" and cone.top_scale == 1.0 and cone.bottom_scale == 0.0
    constraints = got["/constraints"][-1]
    assert constraints["phi"]["level1"] == {"roll": -0.004, "pitch": -0.002} and constraints["phi"]["level2"]["force"] == 0.3
    assert constraints["stop"]["bridge"]["stop"]["code"] == "stale_wrench"
    assert constraints["cell"].startswith("cell: STOPPED — bridge latched stale_wrench")
    assert "<robot" in got["/robot_description"][-1]["data"]


def test_a_recording_carries_the_live_views_topics_with_the_same_schemas(cell_keys, tmp_path: Path) -> None:
    from mcap.reader import make_reader

    from bridge.record import Recorder

    path = tmp_path / "run.mcap"
    session = open_session(ZenohConfig(listen=(), connect=(cell_keys,)))
    try:
        rec = Recorder(session, KEYS.all, path, view=LiveView())
        time.sleep(3.0)
        rec.close()
    finally:
        session.close()
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    by_topic = {c.topic: (c.message_encoding, summary.schemas[c.schema_id].name) for c in summary.channels.values()}
    assert by_topic["/tf"] == ("protobuf", "foxglove.FrameTransforms")
    assert by_topic["/markers"] == ("protobuf", "foxglove.SceneUpdate")
    assert by_topic["/constraints"] == ("json", "cotrans.Constraints")
    assert by_topic["/robot_description"] == ("json", "std_msgs/msg/String")
    assert by_topic[KEYS.wrench][0] == "cdr"  # the raw keys are still there
    counts = summary.statistics.channel_message_counts
    tf_id = next(c.id for c in summary.channels.values() if c.topic == "/tf")
    assert 30 <= counts[tf_id] <= 3.5 * 31  # thinned to 30 Hz from 50 Hz joint states


def test_samples_that_do_not_decode_are_counted_not_raised() -> None:
    view = LiveView()
    assert view.on_sample(KEYS.joint_states, b"\x00\x01", 10**9) == [] and view.undecodable == 1
    assert view.on_sample(KEYS.controller_status, b"[1, 2]", 2 * 10**9) == [] and view.undecodable == 2
    topics = [m.topic for m in view.on_sample(KEYS.wrench, b"not cdr", 3 * 10**9)]
    assert topics == [] and view.undecodable == 3
    assert [m.topic for m in view.on_sample(KEYS.controller_status, b"{}", 4 * 10**9)] == \
        ["/robot_description", "/constraints"]  # a good sample afterwards: the view goes on


def test_the_live_view_draws_the_controllers_tool_frame_without_importing_the_compiled_law() -> None:
    code = ("import sys; from bridge.live_view import LiveView; LiveView(); "
            "print(sorted(m for m in sys.modules if m.split('.')[0] == 'numba' or m.startswith('controller.law')))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, timeout=60)
    assert out.stdout.strip() == "[]"
