"""The ROS 1 subscriber orders what it delivers by header.seq: gaps counted, repeats and late
messages dropped and counted, a publisher that starts over taken as such."""

from __future__ import annotations

from drivers.intera_udp.endpoint import NodeEndpoint
from drivers.intera_udp.ros1_msgs import Header, JointCommand
from drivers.intera_udp.subscriber import Subscriber


def _subscriber(seen: list[int]) -> Subscriber:
    return Subscriber(NodeEndpoint("/seq_test"), "/cmd", JointCommand, lambda msg, t_ns: seen.append(msg.header.seq), False)


def _body(seq: int) -> bytes:
    return JointCommand(Header.at(1.0, seq), JointCommand.VELOCITY_MODE, ["right_j0"], velocity=[0.1]).encode()


def test_repeats_and_late_messages_are_dropped_and_counted_and_gaps_are_counted_once() -> None:
    seen: list[int] = []
    sub = _subscriber(seen)
    for seq in (1, 2, 2, 5, 4, 6, 6, 7):
        sub.deliver(_body(seq))
    assert seen == [1, 2, 5, 6, 7]
    s = sub.stats
    assert (s.gaps, s.duplicates, s.out_of_order, s.seq_restarts) == (2, 2, 1, 0)
    assert s.received == 8  # every message arrived; five were delivered


def test_unsequenced_messages_are_always_delivered() -> None:
    seen: list[int] = []
    sub = _subscriber(seen)
    for seq in (0, 0, 0, 3, 0, 4):
        sub.deliver(_body(seq))
    assert seen == [0, 0, 0, 3, 0, 4]
    assert (sub.stats.duplicates, sub.stats.out_of_order, sub.stats.gaps) == (0, 0, 0)


def test_a_publisher_that_starts_over_is_followed_not_dropped() -> None:
    seen: list[int] = []
    sub = _subscriber(seen)
    for seq in (5000, 5001, 1, 2, 500_000, 500_001):
        sub.deliver(_body(seq))
    assert seen == [5000, 5001, 1, 2, 500_000, 500_001]
    assert sub.stats.seq_restarts == 2 and sub.stats.gaps == 0


def test_a_corrupted_jump_ahead_is_taken_back_when_the_stream_goes_on_behind_it() -> None:
    seen: list[int] = []
    sub = _subscriber(seen)
    for seq in (10, 11, 11 + 512, 12, 13, 14):  # bit 9 flipped in the third message's seq
        sub.deliver(_body(seq))
    assert seen == [10, 11, 523, 12, 13, 14]  # nothing good dropped as "late"
    assert (sub.stats.gaps, sub.stats.out_of_order, sub.stats.seq_restarts) == (0, 0, 1)
    for seq in (15, 40, 41):  # a real loss of 24 is still a loss
        sub.deliver(_body(seq))
    assert sub.stats.gaps == 24 and seen[-2:] == [40, 41]
