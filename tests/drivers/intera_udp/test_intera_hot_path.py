"""The Intera driver's hot paths give what the plain paths give, and publishing is safe from a thread.

* :class:`JointStateLayout` reads exactly what :meth:`JointState.decode` reads, on steady streams,
  changed layouts and garbage, and raises only what it raises.
* :class:`JointCommandEncoder` writes, byte for byte, what ``JointCommand(...).encode()`` writes.
* ``SawyerLink.on_joint_states`` maps the arm as the joint-by-joint mapping does.
* The subscriber's UDPROS receiver reads bursts in bounded batches from one reused buffer.
* A TCPROS link fed from a thread and the event loop at once gets every frame whole and in order;
  one that stops reading loses whole messages, counted, without blocking the thread; UDPROS and the
  Sawyer's commands work from threads too.
"""

from __future__ import annotations

import asyncio
import ipaddress
import math
import os
import socket
import struct
import threading
import time

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from contract.robot import ARM_JOINTS
from drivers.intera_udp import udpros
from drivers.intera_udp.errors import RosDecodeError
from drivers.intera_udp.node import RosNode
from drivers.intera_udp.publisher import MAX_BACKLOG_BYTES
from drivers.intera_udp.ros1_msgs import (Header, JointCommand, JointCommandEncoder, JointState, JointStateLayout,
                                          String)
from drivers.intera_udp.sawyer import SawyerLink
from drivers.intera_udp.sockets import bind_udp
from drivers.intera_udp.subscriber import MAX_READS_PER_WAKEUP, UdpReceiver
from drivers.intera_udp.tcpros import MAX_HEADER_BYTES, FrameReader, encode_header
from sim_backend.devices.intera_robot import EmulatedSawyer, sawyer_parameters
from sim_backend.devices.ros_master import EmulatedRosMaster
from tests.support.waiting import until

FUZZ = settings.get_profile(os.environ.get("HYPOTHESIS_PROFILE", "ci"))
ARM = list(ARM_JOINTS)
ROBOT = ["head_pan", *ARM, "torso_t0"]
"""The names a Sawyer sends, in its order."""


def same(a: JointState, b: JointState) -> bool:
    """Field for field, floats bit for bit (NaN included), and plain lists and ints."""
    return (type(a) is type(b) is JointState and a.header == b.header and a.name == b.name
            and all(type(x) is list for m in (a, b) for x in (m.name, m.position, m.velocity, m.effort))
            and a.encode() == b.encode())


def outcome(decode, data: bytes | memoryview) -> JointState | str:
    """What ``decode`` gives, or the name of the package error it raised (anything else fails)."""
    try:
        return decode(data)
    except RosDecodeError:
        return "RosDecodeError"


def same_outcome(a: JointState | str, b: JointState | str) -> bool:
    return a == b if isinstance(a, str) or isinstance(b, str) else same(a, b)


# --- JointStateLayout ------------------------------------------------------------------------------------

floats = st.floats(allow_nan=True, allow_infinity=True, width=64)
RENAMED = ["head_pan", *ARM[:6], "right_jX", "torso_t0"]
name_sets = st.one_of(st.just(ROBOT), st.just(ARM), st.just([]), st.just(RENAMED),
                      st.lists(st.text(max_size=12), max_size=10))
frame_ids = st.sampled_from(["", "base", "tool", "wörld", "a" * 40])


@st.composite
def joint_states(draw: st.DrawFn, names: list[str] | None = None, lengths: tuple[int, int, int] | None = None,
                 frame_len_of: str | None = None) -> JointState:
    names = draw(name_sets) if names is None else names
    n = len(names)
    lengths = lengths or tuple(draw(st.sampled_from([n, n, n, 0, max(0, n - 1), n + 1])) for _ in range(3))
    frame = draw(frame_ids) if frame_len_of is None else frame_len_of
    header = Header(draw(st.integers(0, 2**32 - 1)), draw(st.integers(0, 2**32 - 1)), draw(st.integers(0, 10**9 - 1)),
                    frame)
    p, v, e = (draw(st.lists(floats, min_size=k, max_size=k)) for k in lengths)
    return JointState(header, list(names), p, v, e)


@st.composite
def streams(draw: st.DrawFn) -> list[bytes]:
    """Runs of one layout (new seq, stamps and values each time), now and then another layout."""
    out: list[bytes] = []
    for _ in range(draw(st.integers(1, 4))):
        first = draw(joint_states())
        lengths = (len(first.position), len(first.velocity), len(first.effort))
        out.append(first.encode())
        for _ in range(draw(st.integers(0, 6))):
            out.append(draw(joint_states(first.name, lengths, first.header.frame_id)).encode())
    return out


@FUZZ
@given(streams(), st.booleans())
def test_layout_reader_gives_what_the_full_decode_gives_on_any_stream(bodies: list[bytes], as_view: bool) -> None:
    reader = JointStateLayout()
    for body in bodies:
        data = memoryview(body) if as_view else body
        assert same(reader.decode(data), JointState.decode(body))
    assert reader.fast_reads + reader.full_reads == len(bodies)


@st.composite
def damaged(draw: st.DrawFn) -> tuple[bytes, bytes]:
    """(a valid body, the same with bytes flipped, overwritten, cut or added)."""
    body = draw(joint_states(names=ROBOT, lengths=(9, 9, 9))).encode() if draw(st.booleans()) else \
        draw(joint_states()).encode()
    data = bytearray(body)
    for _ in range(draw(st.integers(1, 3))):
        op = draw(st.sampled_from(["flip", "flip", "u32", "truncate", "append", "garbage"]))
        if op == "flip" and data:
            bit = draw(st.integers(0, 8 * len(data) - 1))
            data[bit >> 3] ^= 1 << (bit & 7)
        elif op == "u32" and len(data) >= 4:
            at = draw(st.integers(0, len(data) - 4))
            data[at:at + 4] = draw(st.sampled_from([0, 1, 8, 9, 10, 2**31, 2**32 - 1])).to_bytes(4, "little")
        elif op == "truncate":
            data = data[:draw(st.integers(0, len(data)))]
        elif op == "append":
            data += draw(st.binary(min_size=1, max_size=9))
        elif op == "garbage":
            data = bytearray(draw(st.binary(min_size=len(body), max_size=len(body))))
    return body, bytes(data)


@FUZZ
@given(damaged(), st.booleans())
def test_a_damaged_body_reads_as_the_full_decode_reads_it_or_raises_the_same_error(case: tuple[bytes, bytes],
                                                                                  as_view: bool) -> None:
    body, data = case
    reader = JointStateLayout()
    reader.decode(body)  # the layout is learnt from the good one
    view = memoryview(data) if as_view else data
    assert same_outcome(outcome(reader.decode, view), outcome(JointState.decode, data))
    assert same(reader.decode(body), JointState.decode(body))  # and it still reads the stream after


def _robot_state(seq: int, frame: str = "", names: list[str] | None = None, n: int = 9) -> bytes:
    values = [0.1 * seq + k for k in range(n)]
    header = Header(seq, 1_700_000_000 + seq, 1000 * seq, frame)
    return JointState(header, names or ROBOT, values, values, values).encode()


def test_a_steady_stream_is_read_at_its_remembered_offsets_after_one_full_decode() -> None:
    reader = JointStateLayout()
    for seq in range(1, 101):
        body = _robot_state(seq, "base")
        assert same(reader.decode(body), JointState.decode(body))
    assert (reader.full_reads, reader.fast_reads) == (1, 99)


@pytest.mark.parametrize(("changed", "fast"), [
    (_robot_state(7, "base", names=[*ROBOT[:3], "right_jX", *ROBOT[4:]]), False),  # a name, same length
    (_robot_state(7, "tool"), True),  # another frame_id of the same length: read in place
    (_robot_state(7, "world"), False),  # a frame_id of another length
    (_robot_state(7, "base", n=8), False),  # shorter arrays
    (JointState(Header(7, 1, 2, "base"), ROBOT, [], [], []).encode(), False),  # empty arrays
])
def test_any_change_of_the_layout_falls_back_to_the_full_decode_and_is_learnt(changed: bytes, fast: bool) -> None:
    reader = JointStateLayout()
    reader.decode(_robot_state(1, "base"))
    reads = reader.fast_reads
    assert same(reader.decode(changed), JointState.decode(changed))
    assert (reader.fast_reads - reads == 1) is fast
    reads = reader.fast_reads
    assert same(reader.decode(changed), JointState.decode(changed))
    assert reader.fast_reads == reads + 1  # the new layout is the remembered one now


def test_a_frame_id_that_is_not_utf8_raises_as_the_full_decode_does_and_the_stream_goes_on() -> None:
    reader = JointStateLayout()
    good = _robot_state(1, "ab")
    reader.decode(good)
    bad = bytearray(good)
    bad[16:18] = b"\xff\xfe"
    with pytest.raises(RosDecodeError, match="frame_id is not valid UTF-8"):
        reader.decode(bytes(bad))
    with pytest.raises(RosDecodeError):
        JointState.decode(bytes(bad))
    assert same(reader.decode(_robot_state(2, "ab")), JointState.decode(_robot_state(2, "ab")))


def test_the_lists_a_fast_read_returns_are_its_own() -> None:
    reader = JointStateLayout()
    reader.decode(_robot_state(1))
    msg = reader.decode(_robot_state(2))
    msg.name[0] = "changed"
    msg.position.clear()
    assert same(reader.decode(_robot_state(3)), JointState.decode(_robot_state(3)))


# --- JointCommandEncoder ----------------------------------------------------------------------------------


@FUZZ
@given(st.sampled_from([JointCommand.VELOCITY_MODE, JointCommand.POSITION_MODE]),
       st.one_of(st.just(ARM), st.lists(st.text(max_size=10), max_size=8)), st.data(),
       st.integers(0, 2**40), st.floats(0, 2**32 - 2, allow_nan=False))
def test_the_command_template_writes_what_the_message_encodes(mode: int, names: list[str], data: st.DataObject,
                                                             seq: int, t: float) -> None:
    values = data.draw(st.lists(floats, min_size=len(names), max_size=len(names)))
    cmd = JointCommand(Header.at(t, seq), mode, list(names))
    if mode == JointCommand.VELOCITY_MODE:
        cmd.velocity = list(values)
    else:
        cmd.position = list(values)
    assert JointCommandEncoder(mode, names).encode(seq, t, values) == cmd.encode()


def test_the_command_template_refuses_other_modes_and_other_value_counts() -> None:
    with pytest.raises(ValueError, match="only POSITION_MODE and VELOCITY_MODE"):
        JointCommandEncoder(JointCommand.TORQUE_MODE, ARM)
    with pytest.raises(struct.error):
        JointCommandEncoder(JointCommand.VELOCITY_MODE, ARM).encode(1, 1.0, [0.0] * 6)


class _Recorder:
    """A stand-in for the command publisher: records each body, in the order it was published."""

    def __init__(self, subscribers: int = 1) -> None:
        self.subscriber_count = subscribers
        self.bodies: list[bytes] = []

    def publish_bytes(self, body: bytes) -> None:
        self.bodies.append(body)


def _expected_command(body: bytes, mode: int, values: list[float]) -> bytes:
    """The dataclass encoding of the command ``body`` should be, taking its seq and stamp from it."""
    h = JointCommand.decode(body).header
    cmd = JointCommand(Header(h.seq, h.stamp_sec, h.stamp_nsec), mode, ARM)
    if mode == JointCommand.VELOCITY_MODE:
        cmd.velocity = values
    else:
        cmd.position = values
    return cmd.encode()


def test_link_commands_are_the_bytes_of_the_message_numbered_by_the_commands_sent() -> None:
    link = SawyerLink("http://127.0.0.1:1/")  # never started: nothing is sent
    link.command_pub = pub = _Recorder()
    dq = np.array([0.1, -0.2, 0.0, np.nan, np.inf, -0.0, 5e-324])
    t0 = time.time()
    assert link.send_velocity(dq) and link.send_position(dq[:3].tolist() + [0.0] * 4)
    assert link.send_velocity(np.arange(6, dtype=np.float32))  # not 7: sent as given
    assert pub.bodies[0] == _expected_command(pub.bodies[0], JointCommand.VELOCITY_MODE, dq.tolist())
    assert pub.bodies[1] == _expected_command(pub.bodies[1], JointCommand.POSITION_MODE, dq[:3].tolist() + [0.0] * 4)
    assert pub.bodies[2] == _expected_command(pub.bodies[2], JointCommand.VELOCITY_MODE, [0.0, 1, 2, 3, 4, 5])
    headers = [JointCommand.decode(b).header for b in pub.bodies]
    assert [h.seq for h in headers] == [0, 1, 2] and all(abs(h.stamp - t0) < 5 for h in headers)
    assert (link.commands_sent, link.commands_unsent) == (3, 0)


def test_commands_sent_from_many_threads_are_numbered_in_the_order_they_are_published() -> None:
    link = SawyerLink("http://127.0.0.1:1/")
    link.command_pub = pub = _Recorder()
    threads = [threading.Thread(target=lambda: [link.send_velocity(np.zeros(7)) for _ in range(500)]) for _ in range(4)]
    for th in threads:
        th.start()
    for th in threads:
        th.join(30)
    assert not any(th.is_alive() for th in threads)
    assert [JointCommand.decode(b).header.seq for b in pub.bodies] == list(range(2000))
    assert link.commands_sent == 2000
    pub.subscriber_count = 0
    threads = [threading.Thread(target=lambda: [link.send_velocity(np.zeros(7)) for _ in range(100)]) for _ in range(3)]
    for th in threads:
        th.start()
    for th in threads:
        th.join(30)
    assert (link.commands_sent, link.commands_unsent, len(pub.bodies)) == (2000, 300, 2000)


# --- SawyerLink.on_joint_states ----------------------------------------------------------------------------


def _arm_joint_by_joint(msg: JointState) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    """The mapping as it was written first: joint by joint, NaN where a value is missing."""
    index = {n: i for i, n in enumerate(ARM)}
    pos, vel, eff = np.full(7, np.nan), np.full(7, np.nan), np.zeros(7)
    seen = 0
    for k, name in enumerate(msg.name):
        i = index.get(name)
        if i is None:
            continue
        seen += 1
        if k < len(msg.position):
            pos[i] = msg.position[k]
        if k < len(msg.velocity):
            vel[i] = msg.velocity[k]
        if k < len(msg.effort):
            eff[i] = msg.effort[k]
    if seen < 7 or not np.isfinite(pos).all():
        return None
    return pos, np.where(np.isfinite(vel), vel, 0.0), eff


arm_floats = st.one_of(st.floats(-4, 4), st.sampled_from([math.nan, math.inf, -math.inf, -0.0]))


@st.composite
def robot_joint_states(draw: st.DrawFn) -> JointState:
    names = draw(st.one_of(st.just(ROBOT), st.just(ROBOT), st.permutations(ROBOT),
                           st.lists(st.sampled_from([*ROBOT, "other"]), max_size=11)))
    n = len(names)
    arrays = [draw(st.lists(arm_floats, min_size=k, max_size=k))
              for k in (draw(st.sampled_from([n, n, n, max(0, n - 1), n + 1, 0])) for _ in range(3))]
    return JointState(Header(1, 2, 3), names, *arrays)


@FUZZ
@given(st.lists(robot_joint_states(), min_size=1, max_size=8))
def test_the_arm_is_mapped_by_name_as_joint_by_joint_would_map_it(msgs: list[JointState]) -> None:
    got: list = []
    link = SawyerLink("http://127.0.0.1:1/", on_arm=got.append)
    incomplete = 0
    for msg in msgs:
        want = _arm_joint_by_joint(msg)
        before = len(got)
        link.on_joint_states(msg, 123)
        if want is None:
            incomplete += 1
            assert len(got) == before
            continue
        arm = got[-1]
        assert (arm.t_ns, arm.stamp) == (123, msg.header.stamp)
        for have, expect in zip((arm.position, arm.velocity, arm.effort), want):
            assert have.shape == (7,) and have.dtype == np.float64
            assert np.array_equal(have, expect, equal_nan=True)
    assert link.incomplete_joint_states == incomplete


# --- the UDPROS receiver -----------------------------------------------------------------------------------


@FUZZ
@given(st.lists(st.binary(max_size=300), min_size=1, max_size=5), st.integers(udpros.HEADER_SIZE + 4, 120),
       st.randoms(use_true_random=False))
def test_reassembly_from_a_reused_buffer_gives_what_it_gives_from_bytes(bodies: list[bytes], size: int, rnd) -> None:
    datagrams = [d for i, b in enumerate(bodies, 1) for d in udpros.split_message(b, 5, i, size)]
    datagrams += [rnd.choice(datagrams) for _ in range(len(datagrams) // 2)]
    rnd.shuffle(datagrams)
    plain, viewed = udpros.Reassembler(5), udpros.Reassembler(5)
    buffer = bytearray(2048)
    for d in datagrams:
        buffer[:len(d)] = d
        assert plain.feed(d) == viewed.feed(memoryview(buffer)[:len(d)])
        buffer[:] = bytes(len(buffer))  # the next read overwrites it
    assert (plain.messages, plain.dropped, plain.bad) == (viewed.messages, viewed.dropped, viewed.bad)


def test_the_udpros_receiver_reads_a_burst_in_bounded_batches_and_rebuilds_every_message() -> None:
    async def run() -> None:
        bodies_got: list[bytes] = []
        errors: list[str] = []
        rx = await UdpReceiver.open(bodies_got.append, errors.append, "127.0.0.1")
        rx.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)  # room for the whole burst
        rx.reassembler = udpros.Reassembler(3)
        # distinct bytes everywhere, so that a piece overwritten in the buffer shows; every tenth: 3 datagrams
        bodies = [bytes((i + k) % 251 for k in range(50 if i % 10 else 1000)) for i in range(80)]
        datagrams = [d for i, body in enumerate(bodies) for d in udpros.split_message(body, 3, i % 255 + 1, 400)]
        assert len(datagrams) > MAX_READS_PER_WAKEUP
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as tx:
            for d in datagrams:
                tx.sendto(d, ("127.0.0.1", rx.port))
        time.sleep(0.05)  # the event loop is held: the burst waits in the socket
        rx.on_readable()  # one wake-up reads at most the cap
        complete = udpros.Reassembler(3)
        assert len(bodies_got) == sum(complete.feed(d) is not None for d in datagrams[:MAX_READS_PER_WAKEUP])
        await until(lambda: len(bodies_got) == len(bodies), 5.0, "every message")
        assert bodies_got == bodies and rx.reassembler.bad == rx.reassembler.dropped == 0 and errors == []
        rx.close()

    asyncio.run(run())


def test_closing_the_udpros_receiver_unregisters_and_frees_its_port() -> None:
    async def run() -> None:
        rx = await UdpReceiver.open(lambda body: None, lambda text: None, "127.0.0.1")
        fd = rx.sock.fileno()
        rx.close()
        rx.close()
        assert rx.closed and not asyncio.get_running_loop().remove_reader(fd)
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as again:
            again.bind(("127.0.0.1", rx.port))

    asyncio.run(run())


def test_a_udp_socket_binds_a_name_as_well_as_an_address() -> None:
    async def run() -> None:
        for host in ("127.0.0.1", "localhost"):
            sock = await bind_udp(host)
            assert ipaddress.ip_address(sock.getsockname()[0]).is_loopback and not sock.getblocking()
            sock.close()

    asyncio.run(run())


def test_udpros_subscription_advertises_its_host_and_port_and_binds_the_bind_host() -> None:
    async def run() -> None:
        async with EmulatedRosMaster(port=0) as master, RosNode("/pub", master.uri) as node:
            pub = await node.publisher("/js", JointState)
            got: list[int] = []
            async with RosNode("/sub", master.uri, advertise_host="localhost", bind_host="127.0.0.1") as other:
                sub = await other.subscriber("/js", JointState, lambda m, t: got.append(m.header.seq), prefer_udp=True)
                await until(lambda: sub.stats.transport == "UDPROS" and pub.subscriber_count == 1)
                host, port = pub.udp_links[0].addr
                assert host == "localhost"
                with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as taken, pytest.raises(OSError):
                    taken.bind(("127.0.0.1", port))  # the subscriber's socket holds it
                for seq in range(1, 21):
                    pub.publish(JointState(Header(seq), ROBOT, [0.0] * 9))
                await until(lambda: len(got) == 20)
                assert got == list(range(1, 21))
            with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as free:
                free.bind(("127.0.0.1", port))  # closed with the subscription

    asyncio.run(run())


# --- publishing from threads ---------------------------------------------------------------------------------


def _handshake(port: int, topic: str, rcvbuf: int | None = None) -> tuple[socket.socket, FrameReader, list[bytes]]:
    """A raw TCPROS subscriber (blocking, 5 s timeouts): connected, header sent, the answer read."""
    s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    if rcvbuf is not None:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, rcvbuf)
    s.settimeout(5.0)
    s.connect(("127.0.0.1", port))
    s.sendall(encode_header({"callerid": "/raw", "topic": topic, "md5sum": "*", "type": "*"}))
    reader, frames = FrameReader(limit=MAX_HEADER_BYTES), []
    while not frames:
        chunk = s.recv(65536)
        assert chunk, "the publisher closed during the handshake"
        frames = reader.feed(chunk)
    reader.limit = 1 << 20
    return s, reader, frames[1:]


def _small_send_buffer(pub) -> None:
    """Loopback TCP grows a send buffer to megabytes: pin the publisher's link to a few kB, so that
    what the kernel holds is less than the backlog and the publisher's own buffering is what is tested."""
    for link in pub.tcp_links:
        link.sock.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, 4096)


def _read_frames(s: socket.socket, reader: FrameReader, count: int, timeout_s: float) -> list[bytes]:
    """Exactly ``count`` more frames (fewer if ``timeout_s`` passes first)."""
    out: list[bytes] = []
    deadline = time.monotonic() + timeout_s
    while len(out) < count and time.monotonic() < deadline:
        try:
            chunk = s.recv(1 << 16)
        except socket.timeout:
            continue
        if not chunk:
            break
        out += reader.feed(chunk)
    return out


def _texts(frames: list[bytes]) -> list[str]:
    return [String.decode(f).data for f in frames]


def _publish_thread(pub, texts: list[str], errors: list[BaseException], pause_every: int = 0) -> threading.Thread:
    def run() -> None:
        try:
            for i, text in enumerate(texts):
                pub.publish(String(text))
                if pause_every and i % pause_every == 0:
                    time.sleep(0.0005)
        except BaseException as exc:  # noqa: BLE001 - the test asserts there is none
            errors.append(exc)

    th = threading.Thread(target=run, name="publisher-thread")
    th.start()
    return th


def test_frames_from_a_thread_and_the_event_loop_reach_a_subscriber_whole_and_in_order() -> None:
    n, pad = 2500, "x" * 32  # 2 × 2500 frames of 46 bytes: less than the backlog, so none may drop
    mine, theirs = [f"l{i:05d}{pad}" for i in range(n)], [f"t{i:05d}{pad}" for i in range(n)]

    async def run() -> None:
        async with EmulatedRosMaster(port=0) as master, RosNode("/pub", master.uri) as node:
            pub = await node.publisher("/t", String)
            got: list[str] = []
            async with RosNode("/sub", master.uri) as other:
                sub = await other.subscriber("/t", String, lambda m, t: got.append(m.data))
                await until(lambda: pub.subscriber_count == 1 and sub.stats.transport == "TCPROS")
                errors: list[BaseException] = []
                th = _publish_thread(pub, theirs, errors)
                for i, text in enumerate(mine):
                    pub.publish(String(text))
                    if i % 25 == 0:
                        await asyncio.sleep(0)
                await asyncio.to_thread(th.join, 30)
                assert not th.is_alive() and errors == []
                await until(lambda: len(got) == 2 * n, 20.0, "every message")
                assert [t for t in got if t[0] == "l"] == mine and [t for t in got if t[0] == "t"] == theirs
                assert sub.stats.bad_frames == 0 and pub.dropped == 0 and pub.messages_sent == 2 * n

    asyncio.run(run())


def test_frames_the_kernel_did_not_take_wait_whole_and_in_order_until_the_reader_reads_again() -> None:
    n, pad = 400, "x" * 240  # 800 frames, 203 kB: over what the kernel holds for a small window, under the backlog
    mine, theirs = [f"l{i:05d}{pad}" for i in range(n)], [f"t{i:05d}{pad}" for i in range(n)]

    async def run() -> None:
        async with EmulatedRosMaster(port=0) as master, RosNode("/pub", master.uri) as node:
            pub = await node.publisher("/t", String)
            s, reader, _ = await asyncio.to_thread(_handshake, node.tcp_port, "/t", 4096)
            try:
                await until(lambda: pub.subscriber_count == 1)
                _small_send_buffer(pub)
                errors: list[BaseException] = []
                th = _publish_thread(pub, theirs, errors)
                for i, text in enumerate(mine):
                    pub.publish(String(text))
                    if i % 20 == 0:
                        await asyncio.sleep(0)
                await asyncio.to_thread(th.join, 30)
                assert not th.is_alive() and errors == []
                assert pub.deferred_frames > 0 and pub.dropped == 0
                got = _texts(await asyncio.to_thread(_read_frames, s, reader, 2 * n, 20.0))
                assert [t for t in got if t[0] == "l"] == mine and [t for t in got if t[0] == "t"] == theirs
                assert reader.pending == 0
            finally:
                s.close()

    asyncio.run(run())


def test_a_subscriber_that_stops_reading_loses_whole_messages_counted_and_never_blocks_the_thread() -> None:
    n = 2000
    texts = [f"{i:06d}" + "y" * 1000 for i in range(n)]  # 2 MB, far past the backlog

    async def run() -> None:
        async with EmulatedRosMaster(port=0) as master, RosNode("/pub", master.uri) as node:
            pub = await node.publisher("/t", String)
            s, reader, _ = await asyncio.to_thread(_handshake, node.tcp_port, "/t", 4096)
            try:
                await until(lambda: pub.subscriber_count == 1)
                _small_send_buffer(pub)
                errors: list[BaseException] = []
                t0 = time.monotonic()
                th = _publish_thread(pub, texts, errors)
                await asyncio.to_thread(th.join, 30)
                assert not th.is_alive() and errors == [] and time.monotonic() - t0 < 10.0
                link = pub.tcp_links[0]
                assert pub.dropped == link.dropped > 0
                assert len(link.pending) <= MAX_BACKLOG_BYTES + 4 + len(texts[0]) + 4
                got = _texts(await asyncio.to_thread(_read_frames, s, reader, n - pub.dropped, 20.0))
                assert len(got) == n - pub.dropped and reader.pending == 0  # every frame whole
                numbers = [int(t[:6]) for t in got]
                assert numbers == sorted(set(numbers)) and numbers[0] == 0  # in order, none twice
                assert all(texts[k] == t for k, t in zip(numbers, got))
            finally:
                s.close()

    asyncio.run(run())


def test_links_closing_while_a_thread_publishes_never_raise_into_it() -> None:
    async def run() -> None:
        async with EmulatedRosMaster(port=0) as master, RosNode("/pub", master.uri) as node:
            pub = await node.publisher("/t", String, latch=True)
            stop, errors, sent = threading.Event(), [], [0]

            def publish() -> None:
                try:
                    while not stop.is_set():
                        pub.publish(String("z" * 2000))
                        sent[0] += 1
                except BaseException as exc:  # noqa: BLE001 - the test asserts there is none
                    errors.append(exc)

            th = threading.Thread(target=publish)
            th.start()
            try:
                for k in range(12):
                    s, _, _ = await asyncio.to_thread(_handshake, node.tcp_port, "/t", 4096)
                    await until(lambda: pub.subscriber_count == 1)
                    _small_send_buffer(pub)
                    if k % 2:  # a reset, not a close: the next send fails
                        s.setsockopt(socket.SOL_SOCKET, socket.SO_LINGER, struct.pack("ii", 1, 0))
                    s.close()
                    await until(lambda: pub.subscriber_count == 0, 5.0, "the link to go")
                s, _, _ = await asyncio.to_thread(_handshake, node.tcp_port, "/t", 4096)
                await until(lambda: pub.subscriber_count == 1)
                await pub.close()  # while the thread publishes
                s.close()
                await asyncio.sleep(0.05)
            finally:
                stop.set()
                await asyncio.to_thread(th.join, 10)
            assert not th.is_alive() and errors == [] and sent[0] > 0

    asyncio.run(run())


def test_udpros_messages_published_from_a_thread_arrive_in_order() -> None:
    async def run() -> None:
        async with EmulatedRosMaster(port=0) as master, RosNode("/pub", master.uri) as node:
            pub = await node.publisher("/js", JointState)
            got: list[int] = []
            async with RosNode("/sub", master.uri) as other:
                sub = await other.subscriber("/js", JointState, lambda m, t: got.append(m.header.seq), prefer_udp=True)
                await until(lambda: sub.stats.transport == "UDPROS" and pub.subscriber_count == 1)

                def publish() -> None:
                    for seq in range(1, 301):
                        pub.publish(JointState(Header(seq), ROBOT, [0.1] * 9, [0.0] * 9, [0.0] * 9))
                        time.sleep(0.0005)

                th = threading.Thread(target=publish)
                th.start()
                await asyncio.to_thread(th.join, 30)
                await until(lambda: len(got) == 300, 10.0, "every datagram")
                assert got == list(range(1, 301)) and pub.dropped == 0
                assert sub.stats.gaps == sub.stats.bad_frames == 0

    asyncio.run(run())


def test_sawyer_commands_from_threads_and_the_loop_reach_the_robot_in_sequence() -> None:
    async def run() -> None:
        async with EmulatedRosMaster(port=0, params=sawyer_parameters()) as master:
            async with EmulatedSawyer(master.uri) as robot, SawyerLink(master.uri) as link:
                await until(lambda: link.arm is not None)
                assert await link.command_ready(5.0)
                threads = [threading.Thread(target=lambda: [(link.send_velocity(np.zeros(7)), time.sleep(0.0002))
                                                            for _ in range(300)]) for _ in range(3)]
                for th in threads:
                    th.start()
                for _ in range(300):
                    link.send_velocity(np.zeros(7))
                    await asyncio.sleep(0)
                for th in threads:
                    await asyncio.to_thread(th.join, 30)
                stats = robot.command_sub.stats
                await until(lambda: stats.received == 1200, 10.0, "every command")
                assert link.commands_sent == 1200 and link.commands_unsent == 0
                assert (stats.gaps, stats.duplicates, stats.out_of_order, stats.bad_frames) == (0, 0, 0, 0)
                reader = link.joint_sub.joint_state_layout  # the layout reader of the joint-state stream
                assert isinstance(reader, JointStateLayout) and reader.full_reads == 1 and reader.fast_reads > 0

    asyncio.run(run())
