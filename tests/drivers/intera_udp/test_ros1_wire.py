"""ROS 1 wire formats for the Sawyer: message codecs and md5 sums, TCPROS headers and frames, UDPROS
datagrams — byte-exact against the reference vectors, and fuzzed."""

from __future__ import annotations

import struct

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from drivers.intera_udp import tcpros, udpros
from drivers.intera_udp.errors import RosDecodeError
from drivers.intera_udp.ros1_msgs import (
    BY_MD5,
    HEADER_DEFINITION,
    MESSAGE_TYPES,
    AssemblyState,
    Bool,
    Empty,
    Float64,
    Header,
    JointCommand,
    JointState,
    RobotAssemblyState,
    String,
    UInt16,
    md5_of_definition,
)

ARM = [f"right_j{i}" for i in range(7)]


def le32(n: int) -> str:
    return struct.pack("<I", n).hex()


@pytest.mark.parametrize(
    ("cls", "md5"),
    [
        (JointState, "3066dcd76a6cfaef579bd0f34173e9fd"),
        (JointCommand, "c8c85922d297da6209a089a906207e5d"),
        (Float64, "fdb28210bfa9d7c91146260178d9a584"),
        (Bool, "8b94c1b53db61fb6aed406028ad6332a"),
        (UInt16, "1df79edf208b629fe6b81923a544552d"),
        (Empty, "d41d8cd98f00b204e9800998ecf8427e"),
        (String, "992ce8a1687cec8c8bd883ec73ca41d1"),
        (RobotAssemblyState, "df79ce5f75a6b23626e9fcdf1cc4d298"),
        (AssemblyState, "1dd1da5d897074cd1eece6cc0449a2eb"),
    ],
)
def test_md5_sums_computed_from_the_definitions_match_the_robots(cls, md5) -> None:
    assert cls.MD5 == md5 and BY_MD5[md5] is cls and MESSAGE_TYPES[cls.TYPE] is cls


def _full_definition(text: str, embedded: dict[str, str]) -> str:
    return text + "".join("\n" + "=" * 80 + f"\nMSG: {name}\n{body}" for name, body in embedded.items())


POINT, QUATERNION = "float64 x\nfloat64 y\nfloat64 z\n", "float64 x\nfloat64 y\nfloat64 z\nfloat64 w\n"


@pytest.mark.parametrize(("definition", "md5"), [
    (HEADER_DEFINITION, "2176decaecbce78abc3b96ef049fabed"),  # std_msgs/Header
    (_full_definition("Header header\ngeometry_msgs/Pose[] poses\n", {  # geometry_msgs/PoseArray
        "std_msgs/Header": HEADER_DEFINITION, "geometry_msgs/Pose": "Point position\nQuaternion orientation\n",
        "geometry_msgs/Point": POINT, "geometry_msgs/Quaternion": QUATERNION}), "916c28c5764443f268b296bb671b9d97"),
    # Comments, spacing, constants after fields, a string constant with a '#', a fixed array and types named
    # with and without their package; the sum is genmsg 0.6's (gentools.compute_md5) for the same text.
    (_full_definition("# a comment\nHeader  header   # the header\n\nint32 mode\nstring[]  names\nint32 X = 3 # three\n"
                      "string S=a # b\nfloat64[3] fixed\ntest_msgs/B[] bs\nB one\n",
                      {"std_msgs/Header": HEADER_DEFINITION, "test_msgs/B": "float64 x\nC c\n",
                       "test_msgs/C": "uint8 K=1\nuint8 k\n"}), "86e183ecd47367562c49ffb6f2afbbe6"),
])
def test_an_md5_is_derived_from_a_full_definition_as_genmsg_derives_it(definition: str, md5: str) -> None:
    assert md5_of_definition(definition) == md5


def test_a_definition_that_names_a_type_it_does_not_embed_has_no_md5() -> None:
    with pytest.raises(RosDecodeError, match="geometry_msgs/Pose, which the definition does not embed"):
        md5_of_definition("float64 x\ngeometry_msgs/Pose pose\n")


def test_joint_command_velocity_vector_is_byte_exact() -> None:
    names = "".join(le32(8) + f"right_j{i}".encode().hex() for i in range(7))
    doubles = struct.pack("<7d", 0.1, -0.2, 0, 0, 0, 0, 0.05).hex()
    expected = (
        "07000000" "00f15365" "15cd5b07" "00000000" "02000000" "07000000" + names
        + "00000000" + "07000000" + doubles + "00000000" "00000000"
    )
    assert doubles.startswith("9a9999999999b93f9a9999999999c9bf")
    msg = JointCommand(Header(7, 1700000000, 123456789), JointCommand.VELOCITY_MODE, ARM, [], [0.1, -0.2, 0, 0, 0, 0, 0.05])
    data = msg.encode()
    assert len(data) == 180 and data.hex() == expected
    assert JointCommand.decode(data) == msg


def test_position_mode_command_at_neutral_is_also_180_bytes() -> None:
    msg = JointCommand(Header(), JointCommand.POSITION_MODE, ARM, [0.0, -1.18, 0.0, 2.18, 0.0, 0.57, 3.3161])
    assert len(msg.encode()) == 180


def test_float64_0_2_and_the_small_std_msgs() -> None:
    assert Float64(0.2).encode().hex() == "9a9999999999c93f"
    assert Bool(True).encode() == b"\x01" and Bool.decode(b"\x00") == Bool(False)
    assert UInt16(500).encode() == b"\xf4\x01" and UInt16.decode(b"\xf4\x01").data == 500
    assert Empty().encode() == b"" and Empty.decode(b"") == Empty()


def test_nine_joint_state_from_a_real_robot_is_356_bytes_and_round_trips() -> None:
    names = ["head_pan", *ARM, "torso_t0"]
    msg = JointState(Header(1, 2, 3), names, [0.1] * 9, [-0.001] * 9, [0.2] * 9)
    data = msg.encode()
    assert len(data) == 356
    assert JointState.decode(data) == msg


def test_robot_state_is_eight_bytes_and_the_old_assembly_state_seven() -> None:
    s = RobotAssemblyState(homed=True, ready=True, enabled=True, estop_source=4)
    assert s.encode() == bytes([1, 1, 1, 0, 0, 0, 0, 4]) and RobotAssemblyState.decode(s.encode()) == s
    old = AssemblyState(enabled=True, stopped=True, estop_button=1)
    assert old.encode() == bytes([0, 1, 1, 0, 0, 1, 0]) and AssemblyState.decode(old.encode()) == old


@pytest.mark.parametrize(
    ("cls", "data", "message"),
    [
        (JointState, JointState(name=ARM).encode()[:-3], "truncated"),
        (JointState, Header().encode() + b"\xff\xff\xff\xff", "name"),
        (JointState, JointState().encode() + b"\x00", "left over"),
        (JointCommand, Header().encode(), "mode"),
        (String, b"\x02\x00\x00\x00\xff\xfe", "UTF-8"),
        (Float64, b"\x00" * 7, "8 bytes"),
        (RobotAssemblyState, b"\x00" * 7, "8 bytes"),
        (Empty, b"\x00", "no bytes"),
    ],
)
def test_malformed_bodies_are_refused_saying_what(cls, data, message) -> None:
    with pytest.raises(RosDecodeError, match=message):
        cls.decode(data)


def test_wiki_tcpros_publisher_header_and_message_are_byte_exact() -> None:
    fields = {
        "message_definition": "string data\n\n",
        "callerid": "/rostopic_4767_1316912741557",
        "latching": "1",
        "md5sum": "992ce8a1687cec8c8bd883ec73ca41d1",
        "topic": "/chatter",
        "type": "std_msgs/String",
    }
    header = tcpros.encode_header(fields)
    expected = "b0000000" + "".join(le32(len(f"{k}={v}")) + f"{k}={v}".encode().hex() for k, v in fields.items())
    assert header.hex() == expected
    assert header[:12].hex() == "b000000020000000" + b"mess".hex()
    assert tcpros.decode_header(header) == fields
    assert tcpros.frame(String("hello").encode()).hex() == "09000000" "05000000" "68656c6c6f"


def test_subscriber_header_for_joint_states_is_151_bytes() -> None:
    header = tcpros.encode_header(
        {"callerid": "/sawyer_daemon", "topic": "/robot/joint_states", "md5sum": JointState.MD5,
         "type": JointState.TYPE, "tcp_nodelay": "1"}
    )
    assert len(header) == 151 and header[:8].hex() == "9300000017000000"


@pytest.mark.parametrize(
    ("data", "message"),
    [
        (b"\x05\x00\x00", "4-byte length"),
        (b"\x08\x00\x00\x00\x03\x00\x00\x00a=b", "says 8"),
        (b"\x04\x00\x00\x00\x09\x00\x00\x00", "runs past"),
        (b"\x07\x00\x00\x00\x03\x00\x00\x00abc", "key="),
    ],
)
def test_bad_connection_headers_are_refused_saying_why(data, message) -> None:
    with pytest.raises(RosDecodeError, match=message):
        tcpros.decode_header(data)


def test_frame_reader_reassembles_across_chunks_and_refuses_absurd_lengths() -> None:
    stream = b"".join(tcpros.frame(bytes([i]) * i) for i in range(1, 6))
    reader = tcpros.FrameReader()
    got = []
    for i in range(0, len(stream), 3):
        got += reader.feed(stream[i : i + 3])
    assert got == [bytes([i]) * i for i in range(1, 6)] and reader.pending == 0
    with pytest.raises(RosDecodeError, match="exceeds"):
        tcpros.FrameReader(limit=1000).feed(struct.pack("<I", 10**9))


def test_udpros_header_layout_and_a_message_over_three_datagrams() -> None:
    body = bytes(range(256)) * 12  # 3072 bytes + 4 of length → 3 datagrams of ≤ 1492 payload
    grams = udpros.split_message(body, connection_id=0x01020304, message_id=7)
    assert len(grams) == 3 and grams[0][:8].hex() == "04030201" "00" "07" "0300"
    assert grams[2][:8].hex() == "04030201" "01" "07" "0200"
    r = udpros.Reassembler(0x01020304)
    assert [r.feed(g) for g in grams][-1] == body and r.messages == 1


def test_udpros_reassembly_drops_out_of_order_blocks_and_restarts_on_a_new_data0() -> None:
    body = b"x" * 4000
    a = udpros.split_message(body, 9, 1)
    b = udpros.split_message(b"y" * 10, 9, 2)
    r = udpros.Reassembler(9)
    assert r.feed(a[0]) is None and r.feed(a[2]) is None  # block 2 before block 1: dropped
    assert r.feed(a[1]) is None and r.dropped == 1
    assert r.feed(a[0]) is None and r.feed(b[0]) == b"y" * 10  # a new DATA0 abandons the old message
    assert r.dropped == 2 and r.feed(b"\x09\x00\x00\x00\x07\x00\x00\x00") is None and r.bad == 1
    assert r.feed(udpros.split_message(b"z", 10, 3)[0]) is None and r.bad == 2  # other connection


def test_message_id_counts_modulo_256_and_skips_zero() -> None:
    assert udpros.next_message_id(1) == 2 and udpros.next_message_id(255) == 1


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=600))
def test_fuzzed_bytes_decode_or_raise_only_the_codec_error(data: bytes) -> None:
    for cls in MESSAGE_TYPES.values():
        try:
            cls.decode(data)
        except RosDecodeError:
            pass
    for decode in (tcpros.decode_header, tcpros.decode_header_fields, udpros.decode_datagram):
        try:
            decode(data)
        except RosDecodeError:
            pass
    try:
        tcpros.FrameReader(limit=4096).feed(data)
    except RosDecodeError:
        pass
    udpros.Reassembler(0).feed(data)


def test_a_stamp_whose_fraction_rounds_to_a_whole_second_carries_it() -> None:
    h = Header.at(1_765_000_000.9999999999)
    assert (h.stamp_sec, h.stamp_nsec) == (1_765_000_001, 0)
    h = Header.at(12.25)
    assert (h.stamp_sec, h.stamp_nsec) == (12, 250_000_000)
