"""RDT codec: byte-exact requests and records, buffered datagrams, batch decoding, status words, fuzzing."""

from __future__ import annotations

import struct

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from drivers.ati_netft import rdt
from drivers.ati_netft.errors import RDTDecodeError
from drivers.ati_netft.status import Severity, severity, status_flags
from drivers.sequence import delta

RECORD_HEX = "00000001" "00000002" "80010000" "00000001" "fffffffe" "00000003" "fffffffc" "00000005" "fffffffa"


@pytest.mark.parametrize(
    ("command", "count", "hex_"),
    [
        (rdt.Command.STOP, 0, "1234000000000000"),
        (rdt.Command.START_REALTIME, 0, "1234000200000000"),
        (rdt.Command.START_BUFFERED, 1000, "12340003000003e8"),
        (rdt.Command.START_MULTI_UNIT, 0, "1234000400000000"),
        (rdt.Command.RESET_THRESHOLD_LATCH, 0, "1234004100000000"),
        (rdt.Command.SET_SOFTWARE_BIAS, 0, "1234004200000000"),
        (rdt.Command.START_REALTIME, 0x12345678, "1234000212345678"),  # all 32 bits, not the low 16 twice
    ],
)
def test_requests_are_byte_exact(command, count, hex_) -> None:
    assert rdt.encode_request(command, count).hex() == hex_
    assert rdt.decode_request(bytes.fromhex(hex_)) == rdt.Request(command, count)


def test_record_is_36_big_endian_bytes_with_signed_counts() -> None:
    data = rdt.encode_record(1, 2, 0x80010000, (1, -2, 3, -4, 5, -6))
    assert data.hex() == RECORD_HEX
    rec = rdt.decode_record(data)
    assert (rec.rdt_sequence, rec.ft_sequence, rec.status, rec.counts) == (1, 2, 0x80010000, (1, -2, 3, -4, 5, -6))


def test_buffered_datagram_carries_records_back_to_back() -> None:
    data = b"".join(rdt.encode_record(i, 10 * i, 0, (i, -i, 0, 0, 0, i)) for i in range(1, 41))
    records = rdt.decode_datagram(data)
    assert [r.rdt_sequence for r in records] == list(range(1, 41))
    assert rdt.iter_datagram(data)[39] == (40, 400, 0, 40, -40, 0, 0, 0, 40)


def test_batch_decode_matches_record_decode_and_round_trips() -> None:
    rng = np.random.default_rng(0)
    n = 1000
    seq = rng.integers(0, 2**32, n, dtype=np.uint64)
    ft = rng.integers(0, 2**32, n, dtype=np.uint64)
    status = rng.integers(0, 2**32, n, dtype=np.uint64)
    counts = rng.integers(-(2**31), 2**31, (n, 6), dtype=np.int64)
    data = rdt.encode_batch(seq, ft, status, counts)
    batch = rdt.decode_batch(data)
    assert (batch["rdt_sequence"] == seq).all() and (batch["counts"] == counts).all()
    rec = rdt.decode_record(data, 36 * 17)
    assert rec.counts == tuple(int(x) for x in counts[17]) and rec.status == int(status[17])


@pytest.mark.parametrize(
    ("data", "message"),
    [
        (b"", "multiple of 36"),
        (b"\x00" * 35, "multiple of 36"),
        (b"\x00" * 37, "multiple of 36"),
        (b"\x00" * 36 * 41, "at most 40"),
    ],
)
def test_wrong_length_datagrams_are_refused_saying_why(data, message) -> None:
    with pytest.raises(RDTDecodeError, match=message):
        rdt.iter_datagram(data)


@pytest.mark.parametrize(
    ("data", "message"),
    [
        (b"\x12\x34\x00\x02", "8 bytes"),
        (struct.pack(">HHI", 0x4321, 2, 0), "header"),
        (struct.pack(">HHI", 0x1234, 7, 0), "unknown RDT command"),
    ],
)
def test_bad_requests_are_refused_saying_why(data, message) -> None:
    with pytest.raises(RDTDecodeError, match=message):
        rdt.decode_request(data)


def test_the_difference_of_two_rdt_sequence_numbers_is_wrap_safe_and_signed() -> None:
    assert delta(2, 0xFFFFFFFE) == 4
    assert delta(0xFFFFFFFE, 2) == -4
    assert delta(5, 5) == 0


def test_status_words_decode_into_named_flags_for_both_products() -> None:
    assert status_flags(0) == []
    assert status_flags(0x80010000) == ["MONITOR_CONDITION_LATCHED", "ERROR_SUMMARY"]
    assert status_flags(0x00020000) == ["SATURATION_OR_AD_ERROR"]
    assert status_flags(0x80000005, "axia") == ["TEMPERATURE_OUT_OF_RANGE", "BROKEN_GAGE", "ANY_ERROR"]
    assert status_flags(1 << 15) == ["bit15"]
    assert severity(0) is Severity.OK and severity(0x80010000) is Severity.WARNING
    assert severity(0x80020000) is Severity.ERROR
    with pytest.raises(ValueError, match="product"):
        status_flags(1, "mini45")


@settings(max_examples=500, deadline=None)
@given(st.binary(max_size=1600))
def test_fuzzed_bytes_decode_or_raise_only_the_codec_error(data: bytes) -> None:
    for decode in (rdt.iter_datagram, rdt.decode_datagram, rdt.decode_request, rdt.decode_batch):
        try:
            decode(data)
        except RDTDecodeError:
            pass
