"""The cuff's IO messages (drivers/intera_udp/io_msgs.py): the layout and md5 by the published
definitions, a hand-built message, and the bytes of a robot's own cuff state."""

from __future__ import annotations

import pytest

from drivers.intera_udp.errors import RosDecodeError
from drivers.intera_udp.io_msgs import (CUFF_SIGNALS, IODataStatus, IODeviceConfiguration, IODeviceStatus, IOStatus,
                                        cuff_config, cuff_signal, cuff_state)

# /io/robot/cuff/state as Rethink recorded it from a robot (sawyer_simulator, sawyer_gazebo/share/bags/
# robot_io.bag, which its Gazebo world replays as the robot's IO): every signal 0, all "ready".
RECORDED_STATE = bytes.fromhex(
    "2a0b595a9abe0221040000006375666605000000726561647900000000020000007b7d00000000030000001200000072"
    "696768745f627574746f6e5f6c6f7765721d0000007b22726f6c65223a22696e707574222c2274797065223a22696e74"
    "227d030000005b305d05000000726561647900000000020000007b7d1200000072696768745f627574746f6e5f757070"
    "65721d0000007b22726f6c65223a22696e707574222c2274797065223a22696e74227d030000005b305d050000007265"
    "61647900000000020000007b7d0a00000072696768745f637566661d0000007b22726f6c65223a22696e707574222c22"
    "74797065223a22696e74227d030000005b305d05000000726561647900000000020000007b7d0000000000000000"
)


def test_the_md5_sums_are_those_the_robot_s_own_recording_carries() -> None:
    assert IODeviceStatus.MD5 == "0d0c97a2d700848e7ad46e09a77cf896"
    assert IODeviceConfiguration.MD5 == "6757fad6217033498191470cb08f1674"


def test_a_robot_s_recorded_cuff_state_decodes_and_encodes_back_to_the_same_bytes() -> None:
    msg = IODeviceStatus.decode(RECORDED_STATE)
    assert msg.device_name == "cuff" and msg.device_status.tag == "ready" and msg.ports == []
    assert [s.name for s in msg.signals] == list(CUFF_SIGNALS)
    assert all(s.format == '{"role":"input","type":"int"}' and s.data == "[0]" for s in msg.signals)
    assert msg.encode() == RECORDED_STATE
    assert cuff_signal(msg, "right_cuff") is False


def test_a_hand_built_squeeze_reads_back_as_on_field_by_field() -> None:
    msg = IODeviceStatus((1_700_000_000, 250_000_000), "cuff", IOStatus(), [], [
        IODataStatus("right_cuff", '{"role":"input","type":"int"}', "[1]", IOStatus()),
        IODataStatus("right_button_lower", '{"role":"input","type":"int"}', "[0]", IOStatus("busy", "", "{}"))],
        [(5, 6)], ["ok"])
    raw = msg.encode()
    # time, then "cuff", its status, no ports, two signals, one command time, one response
    assert raw[:8] == (1_700_000_000).to_bytes(4, "little") + (250_000_000).to_bytes(4, "little")
    assert raw[8:16] == b"\x04\x00\x00\x00cuff"
    back = IODeviceStatus.decode(raw)
    assert back == msg
    assert cuff_signal(back, "right_cuff") is True
    assert cuff_signal(back, "right_button_lower") is None  # not ready: no value to trust
    assert cuff_signal(back, "right_button_upper") is None  # not in the message


def test_the_emulated_cuff_speaks_as_the_robot_does() -> None:
    off = cuff_state(1515785002.553828, {})
    assert [(s.name, s.format, s.data) for s in off.signals] == [
        (s.name, s.format, s.data) for s in IODeviceStatus.decode(RECORDED_STATE).signals]
    on = IODeviceStatus.decode(cuff_state(3.0, {"right_cuff": True}).encode())
    assert cuff_signal(on, "right_cuff") is True and cuff_signal(on, "right_button_upper") is False
    config = IODeviceConfiguration.decode(cuff_config(3.0).encode())
    assert config.device[0] == "cuff" and [n for n, _ in config.signals] == list(CUFF_SIGNALS)


def test_a_truncated_state_or_a_value_that_is_not_a_json_array_is_refused_by_name() -> None:
    with pytest.raises(RosDecodeError, match="IODeviceStatus: truncated"):
        IODeviceStatus.decode(RECORDED_STATE[:-9])
    with pytest.raises(RosDecodeError, match="left over"):
        IODeviceStatus.decode(RECORDED_STATE + b"\x00")
    bad = IODeviceStatus((0, 0), "cuff", IOStatus(), [], [IODataStatus("right_cuff", "{}", "1", IOStatus())])
    with pytest.raises(RosDecodeError, match="right_cuff.*not a JSON array"):
        cuff_signal(bad, "right_cuff")
    huge = RECORDED_STATE[:35] + (10**9).to_bytes(4, "little")  # an absurd ports count, bounded before any allocation
    with pytest.raises(RosDecodeError, match="truncated"):
        IODeviceStatus.decode(huge)
