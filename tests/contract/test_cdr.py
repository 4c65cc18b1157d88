"""CDR payloads for Zenoh: round trips, byte-for-byte agreement with rosbags, refusals, fuzzing."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from contract.cdr import (CdrError, JointStateCdr, JointStateEncoder, JointStateReader, JointVelocityEncoder, Stamp,
                          WrenchReader, WrenchStamped)

rosbags = pytest.importorskip("rosbags.typesys", reason="rosbags is the reference CDR implementation (test extra)")
TS = rosbags.get_typestore(rosbags.Stores.ROS2_JAZZY)


def _ref_wrench(m: WrenchStamped) -> bytes:
    t = TS.types
    msg = t["geometry_msgs/msg/WrenchStamped"](
        t["std_msgs/msg/Header"](t["builtin_interfaces/msg/Time"](m.stamp.sec, m.stamp.nanosec), m.frame_id),
        t["geometry_msgs/msg/Wrench"](t["geometry_msgs/msg/Vector3"](*m.force), t["geometry_msgs/msg/Vector3"](*m.torque)),
    )
    return bytes(TS.serialize_cdr(msg, m.TYPE))


def _ref_joint_state(m: JointStateCdr) -> bytes:
    import numpy as np

    t = TS.types
    msg = t["sensor_msgs/msg/JointState"](
        t["std_msgs/msg/Header"](t["builtin_interfaces/msg/Time"](m.stamp.sec, m.stamp.nanosec), m.frame_id),
        list(m.name), np.array(m.position, dtype=float), np.array(m.velocity, dtype=float), np.array(m.effort, dtype=float),
    )
    return bytes(TS.serialize_cdr(msg, m.TYPE))


floats = st.floats(allow_nan=False, allow_infinity=False, width=64)
names = st.lists(st.text(max_size=12), max_size=9)


@settings(max_examples=200, deadline=None)
@given(st.integers(0, 2**31 - 1), st.integers(0, 999_999_999), st.text(max_size=20), st.tuples(floats, floats, floats),
       st.tuples(floats, floats, floats))
def test_wrench_stamped_matches_rosbags_and_round_trips(sec, ns, frame, force, torque) -> None:
    m = WrenchStamped(Stamp(sec, ns), frame, force, torque)
    data = m.encode()
    assert data == _ref_wrench(m)
    assert WrenchStamped.decode(data) == m


@settings(max_examples=200, deadline=None)
@given(names, st.data())
def test_joint_state_matches_rosbags_and_round_trips(name, data) -> None:
    n = len(name)
    vals = [data.draw(st.lists(floats, min_size=k, max_size=k)) for k in (n, n, 0)]
    m = JointStateCdr(Stamp(5, 6), "base", name, *vals)
    raw = m.encode()
    assert raw == _ref_joint_state(m)
    assert JointStateCdr.decode(raw) == m


def test_known_wrench_bytes_with_the_encapsulation_header_and_padding() -> None:
    data = WrenchStamped(Stamp(1, 2), "tool", (1.0, 2.0, 3.0), (4.0, 5.0, 6.0)).encode()
    assert data[:4].hex() == "00010000"
    assert data[4:24].hex() == "01000000" "02000000" "05000000" "746f6f6c00" "000000"
    assert len(data) == 4 + 24 + 48  # 5 bytes of string, then padding to 8 before the doubles


@pytest.mark.parametrize(
    ("data", "message"),
    [
        (b"\x00\x00\x00\x00" + b"\x00" * 60, "encapsulation"),
        (WrenchStamped().encode()[:-8], "truncated"),
        (b"\x00\x01\x00\x00" + b"\x00" * 8 + b"\x00\x00\x00\x00", "length 0"),
        (b"\x00\x01\x00\x00" + b"\x00" * 8 + b"\x02\x00\x00\x00ab", "NUL"),
    ],
)
def test_bad_payloads_are_refused_saying_what(data, message) -> None:
    with pytest.raises(CdrError, match=message):
        WrenchStamped.decode(data)


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=300))
def test_fuzzed_bytes_decode_or_raise_only_cdr_error(data: bytes) -> None:
    for cls in (WrenchStamped, JointStateCdr):
        try:
            cls.decode(b"\x00\x01\x00\x00" + data)
        except CdrError:
            pass


NAMES = [f"right_j{i}" for i in range(7)]


def test_the_command_template_encodes_the_same_bytes_as_the_cdr_writer() -> None:
    velocity = [0.1 * i - 0.3 for i in range(7)]
    for stamp_ns in (0, 1_765_000_000_123_456_789):
        expected = JointStateCdr(Stamp.from_ns(stamp_ns), "", NAMES, [], velocity, []).encode()
        assert JointVelocityEncoder(NAMES).encode(stamp_ns, velocity) == expected


def test_the_joint_state_template_encodes_the_same_bytes_as_the_cdr_writer_for_any_layout() -> None:
    rng = np.random.default_rng(3)
    for frame_id in ("", "base", "a frame of odd length"):
        for arrays in (("position", "velocity", "effort"), ("position", "effort"), ("velocity",), ()):
            enc = JointStateEncoder(NAMES, frame_id, arrays)
            for stamp_ns in (0, 1_765_000_000_123_456_789, int(rng.integers(0, 2**40)) * 1000 + 7):
                values = {k: rng.normal(size=7).tolist() for k in arrays}
                expected = JointStateCdr(Stamp.from_ns(stamp_ns), frame_id, NAMES, values.get("position", []),
                                         values.get("velocity", []), values.get("effort", [])).encode()
                assert enc.encode_arrays(stamp_ns, *values.values()) == expected
                assert JointStateCdr.decode(expected).name == NAMES


def test_a_joint_state_template_refuses_an_array_the_message_does_not_have_and_a_missing_one() -> None:
    with pytest.raises(ValueError, match="no array 'accel'"):
        JointStateEncoder(NAMES, "", ("position", "accel"))
    with pytest.raises(ValueError):  # two arrays in the layout, one given
        JointStateEncoder(NAMES, "", ("position", "velocity")).encode_arrays(0, [0.0] * 7)


def test_the_joint_state_reader_orders_by_name_and_reads_a_repeated_layout_at_its_offsets() -> None:
    reader = JointStateReader(NAMES)
    names = NAMES[::-1] + ["head_pan"]

    def message(stamp: int, k: float, effort: bool = True) -> bytes:
        return JointStateCdr(Stamp.from_ns(stamp), "base", names, [k + i for i in range(8)],
                             [-k - i for i in range(8)], [0.5] * 8 if effort else []).encode()

    stamps = (1, 1_765_000_000_123_456_789, 3, 1_765_000_000_133_456_789)
    for k, data in enumerate((message(stamps[0], 0.0), message(stamps[1], 1.0), message(stamps[2], 2.0, effort=False),
                              message(stamps[3], 3.0))):
        stamp_ns, position, velocity = reader.read_stamped(data)
        assert stamp_ns == stamps[k]  # learned (0, 2) and at the remembered offsets (1, 3) alike
        assert position == tuple(k + 6.0 - i for i in range(7))
        assert velocity == tuple(-(k + 6.0 - i) for i in range(7))
        assert reader.read(data) == (position, velocity)


def test_the_joint_state_reader_names_what_a_message_lacks() -> None:
    reader = JointStateReader(NAMES)
    with pytest.raises(KeyError, match="right_j6"):
        reader.read(JointStateCdr(Stamp(), "", NAMES[:6], [0.0] * 6, [0.0] * 6, []).encode())
    with pytest.raises(ValueError, match="7 names but 0 positions"):
        reader.read(JointStateCdr(Stamp(), "", NAMES, [], [0.0] * 7, []).encode())
    good = JointStateCdr(Stamp(), "", NAMES, [0.0] * 7, [0.0] * 7, []).encode()
    reader.read(good)
    with pytest.raises(CdrError, match="truncated"):  # a layout it knows, cut short, is decoded in full
        reader.read(good[:-8])


def test_a_velocity_only_reader_takes_commands_in_any_name_order_and_refuses_a_short_one() -> None:
    reader = JointStateReader(NAMES, with_position=False)
    encode = JointVelocityEncoder(NAMES[::-1]).encode
    for k in range(4):  # learned on the first, at the remembered offsets after
        velocity = [0.01 * k + 0.1 * i for i in range(7)]
        stamp_ns, position, got = reader.read_stamped(encode(1_765_000_000_000_000_000 + k, velocity))
        assert stamp_ns == 1_765_000_000_000_000_000 + k and position == ()
        assert got == tuple(velocity[::-1])
    with pytest.raises(ValueError, match="7 names but 0 positions and 6 velocities"):
        reader.read(JointStateCdr(Stamp(), "", NAMES, [], [0.0] * 6, []).encode())
    with_positions = JointStateCdr(Stamp(), "", NAMES, [1.0] * 7, [2.0] * 7, []).encode()
    assert reader.read(with_positions) == ((), (2.0,) * 7)


def test_the_wrench_reader_reads_what_the_full_decode_reads_and_relearns_a_changed_frame() -> None:
    rng = np.random.default_rng(5)
    reader = WrenchReader()
    for frame in ("tool", "tool", "a longer frame name", "", "tool"):
        for _ in range(5):  # learned on the first of each run, at the remembered offset after
            force, torque = rng.normal(size=3).tolist(), rng.normal(size=3).tolist()
            data = WrenchStamped(Stamp.from_ns(int(rng.integers(0, 2**60))), frame, force, torque).encode()
            assert reader.read(data) == (*force, *torque)


def test_the_wrench_reader_refuses_what_the_full_decode_refuses() -> None:
    reader = WrenchReader()
    good = WrenchStamped(Stamp.from_ns(5), "tool", [1.0, 2.0, 3.0], [4.0, 5.0, 6.0]).encode()
    reader.read(good)
    for bad in (good[:-8], good + b"\x00" * 8, b"\x00\x00\x00\x00" + good[4:], b"garbage"):
        with pytest.raises(CdrError):
            reader.read(bad)
    assert reader.read(good) == (1.0, 2.0, 3.0, 4.0, 5.0, 6.0)
