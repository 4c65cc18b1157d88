"""Sequence tracking shared by the RDT client and the ROS subscriber."""

from __future__ import annotations

from hypothesis import given, settings
from hypothesis import strategies as st

from drivers.sequence import SequenceTracker, delta


def feed(track: SequenceTracker, seqs: list[int]) -> list[int]:
    return [s for s in seqs if track.accept(s)]


def test_the_wrap_from_2_32_minus_1_to_0_is_the_next_number() -> None:
    assert delta(0, 0xFFFF_FFFF) == 1 and delta(0xFFFF_FFFF, 0) == -1
    t = SequenceTracker()
    assert feed(t, [0xFFFF_FFFE, 0xFFFF_FFFF, 0, 1]) == [0xFFFF_FFFE, 0xFFFF_FFFF, 0, 1] and t.lost == 0


def test_gaps_repeats_and_late_numbers_are_counted_and_only_fresh_ones_delivered() -> None:
    t = SequenceTracker()
    assert feed(t, [1, 2, 2, 5, 4, 6]) == [1, 2, 5, 6]
    assert (t.lost, t.duplicates, t.late, t.resyncs) == (2, 1, 1, 0)


def test_far_jumps_either_way_and_the_stream_start_are_followed_as_resyncs() -> None:
    t = SequenceTracker(restart_at=1)
    assert feed(t, [500, 501, 1, 2, 2_000_000, 2_000_001, 10]) == [500, 501, 1, 2, 2_000_000, 2_000_001, 10]
    assert (t.lost, t.late, t.resyncs) == (0, 0, 3)


def test_a_corrupted_number_ahead_is_taken_back_and_a_real_burst_is_not() -> None:
    t = SequenceTracker()
    assert feed(t, [7, 8, 8 + 4096, 9, 10]) == [7, 8, 8 + 4096, 9, 10]
    assert (t.lost, t.late, t.resyncs) == (0, 0, 1)
    assert feed(t, [40, 41, 42]) == [40, 41, 42] and t.lost == 29  # 11…39: a real burst stays lost


@settings(max_examples=300, deadline=None)
@given(st.integers(0, 2**32 - 1), st.lists(st.booleans(), min_size=1, max_size=300))
def test_independent_loss_is_counted_exactly(start: int, kept: list[bool]) -> None:
    seqs = [(start + i) & 0xFFFF_FFFF for i in range(len(kept) + 1)]
    sent = [seqs[0], *[s for s, k in zip(seqs[1:-1], kept[:-1]) if k], seqs[-1]]  # first and last arrive
    t = SequenceTracker()
    assert feed(t, sent) == sent
    assert t.lost == len(seqs) - len(sent) and t.late == t.duplicates == 0
