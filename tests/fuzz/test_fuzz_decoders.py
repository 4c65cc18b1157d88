"""Fuzzing the pure decoders and the config loaders with Hypothesis.

One property for every target: whatever the bytes or text, the call returns a value or raises the
target's own error type. Any other exception (IndexError, struct.error, UnicodeDecodeError,
OverflowError, KeyError, TypeError …) and any call that runs for seconds is a bug. Strategies are
structure-aware where it pays: they start from valid encodings and documents and mutate them (truncate,
flip bits, overwrite a 4-byte field with a huge or off-by-a-few length, splice bytes; for TOML, change
one field to a value of the wrong type or out of range), so the fuzzer gets past the first length
check and into each loader's validation. Where an encoder exists, decode(encode(x)) == x.

How many examples each test runs comes from the Hypothesis profile in tests/conftest.py: ``ci`` by
default, ``HYPOTHESIS_PROFILE=fuzz`` for the long run. No test here sets max_examples itself.
XML-RPC and TCPROS headers and frames are fuzzed elsewhere.
"""

from __future__ import annotations

import copy
import dataclasses
import functools
import math
import os
import signal
import tomllib
import typing
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from datetime import date, time
from pathlib import Path
from typing import Any, TypeVar
from xml.sax.saxutils import escape

import numpy as np
import pytest
from hypothesis import event, given, settings
from hypothesis import strategies as st

from bridge.site_config import SiteConfig
from contract.cdr import ENCAPSULATION_LE, CdrError, JointStateCdr, Stamp, WrenchStamped
from contract.errors import ConfigError
from contract.settings import load_toml, parse_override
from controller.config import AXES, PROFILES_DIR, ControllerConfig, load_config
from controller.loop import LoopConfig
from drivers.ati_netft import rdt
from drivers.ati_netft.calibration import FORCE_UNITS_N, TORQUE_UNITS_NM, Calibration, parse_netftapi2
from drivers.ati_netft.errors import CalibrationError, RDTDecodeError
from drivers.ati_netft.status import Severity, severity, status_flags
from drivers.intera_udp import ros1_msgs, udpros
from drivers.intera_udp.errors import RosDecodeError
from sim_backend.devices.faults import FIELDS, LINKS, FaultSpecError, LinkFaults, describe, parse_spec
from sim_backend.world.scenario import (ACTIONS, SCENARIO_DIR, Scenario, ScenarioError, Step, load_scenario,
                                        parse_scenario)

# A few hundred examples per target: most of a minute on two cores, so not in `make test-fast`.
pytestmark = pytest.mark.slow

FUZZ = settings.get_profile(os.environ.get("HYPOTHESIS_PROFILE", "ci"))
"""The profile every test here runs under (registered in tests/conftest.py)."""

T = TypeVar("T")

# --- the property ---------------------------------------------------------------------------------

HANG_S = 5.0
"""A single decode or load taking this long is a hang (they take micro- to milliseconds)."""


class DecoderHang(Exception):
    """Raised into a call that ran longer than HANG_S."""


@contextmanager
def _no_hang(seconds: float = HANG_S) -> Iterator[None]:
    def on_alarm(signum: int, frame: object) -> None:
        raise DecoderHang(f"still running after {seconds} s")

    previous = signal.signal(signal.SIGALRM, on_alarm)
    signal.setitimer(signal.ITIMER_REAL, seconds)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, previous)


def _only(error: type[Exception], call: Callable[..., T], *args: Any, label: str = "") -> T | None:
    """``call(*args)``'s result, or None when it raised ``error``; anything else propagates and fails.
    How often each call accepts is counted for --hypothesis-show-statistics."""
    label = label or getattr(call, "__qualname__", "call")
    with _no_hang():
        try:
            result = call(*args)
        except error:
            event(f"{label}: {error.__name__}")
            return None
    event(f"{label}: accepted")
    return result


# --- byte strategies --------------------------------------------------------------------------------

u8 = st.integers(0, 0xFF)
u16 = st.integers(0, 0xFFFF)
u32 = st.integers(0, 0xFFFF_FFFF)
i32 = st.integers(-(2**31), 2**31 - 1)

INTERESTING_U32 = (0, 1, 2, 3, 4, 5, 7, 8, 9, 35, 36, 37, 0x7F, 0x80, 0xFF, 0x100, 0x7FFF, 0x8000, 0xFFFF,
                   0x1_0000, 0x7FFF_FFFF, 0x8000_0000, 0xFFFF_FFFE, 0xFFFF_FFFF)
"""Values for a 4-byte field: boundaries of each width and sizes near one RDT record."""

_MUTATIONS = ("truncate", "flip", "byte", "field", "insert", "delete", "append", "repeat")


@st.composite
def mutations_of(draw: st.DrawFn, valid: st.SearchStrategy[bytes], byteorder: typing.Literal["little", "big"] = "little") -> bytes:
    """A valid encoding with one to four mutations; "field" overwrites 4 bytes anywhere with a
    boundary value, a random one, or the bytes actually left after it give or take a few, which is
    what a length or count field is compared with."""
    data = bytearray(draw(valid))
    for _ in range(draw(st.integers(1, 4))):
        op, n = draw(st.sampled_from(_MUTATIONS)), len(data)
        if op == "truncate":
            data = data[: draw(st.integers(0, n))]
        elif op == "flip" and n:
            bit = draw(st.integers(0, 8 * n - 1))
            data[bit >> 3] ^= 1 << (bit & 7)
        elif op == "byte" and n:
            data[draw(st.integers(0, n - 1))] = draw(u8)
        elif op == "field" and n >= 4:
            pos = draw(st.integers(0, n - 4))
            left = n - pos - 4
            value = draw(st.one_of(st.sampled_from(INTERESTING_U32), u32,
                                   st.integers(-8, 8).map(lambda d: (left + d) % 2**32)))
            data[pos : pos + 4] = value.to_bytes(4, byteorder)
        elif op == "insert":
            pos = draw(st.integers(0, n))
            data[pos:pos] = draw(st.binary(min_size=1, max_size=16))
        elif op == "delete" and n:
            start = draw(st.integers(0, n - 1))
            del data[start : draw(st.integers(start + 1, min(n, start + 16)))]
        elif op == "append":
            data += draw(st.binary(min_size=1, max_size=16))
        elif op == "repeat" and 0 < n <= 2000:
            data *= draw(st.integers(2, 3))
    return bytes(data)


any_text = st.text(alphabet=st.one_of(st.characters(), st.characters(categories=["Cs"])), max_size=400)
"""Text including lone surrogates (which no UTF-8 file holds, but a str argument can)."""

# --- RDT (drivers/ati_netft/rdt.py) --------------------------------------------------------------------------

rdt_records = st.tuples(u32, u32, u32, st.tuples(*[i32] * 6))
rdt_datagrams = st.lists(rdt_records, min_size=1, max_size=rdt.MAX_RECORDS_PER_DATAGRAM + 5).map(
    lambda rs: b"".join(rdt.encode_record(*r) for r in rs)
)
rdt_requests = st.tuples(st.sampled_from(rdt.Command), u32).map(lambda t: rdt.encode_request(*t))


def _check_rdt_consistency(data: bytes, offset: int) -> None:
    """Every RDT decoder on ``data``; the record decoders must agree with each other where they succeed."""
    request = _only(RDTDecodeError, rdt.decode_request, data)
    if request is not None:
        assert rdt.encode_request(request.command, request.sample_count) == data
    record = _only(RDTDecodeError, rdt.decode_record, data, offset)
    if record is not None:
        assert rdt.encode_record(record.rdt_sequence, record.ft_sequence, record.status, record.counts) == \
            data[offset : offset + rdt.RECORD_SIZE]
    records = _only(RDTDecodeError, rdt.decode_datagram, data)
    tuples = _only(RDTDecodeError, rdt.iter_datagram, data)
    assert (records is None) == (tuples is None)
    if records is not None:
        assert 1 <= len(records) <= rdt.MAX_RECORDS_PER_DATAGRAM
        assert [(r.rdt_sequence, r.ft_sequence, r.status, *r.counts) for r in records] == tuples
    batch = _only(RDTDecodeError, rdt.decode_batch, data)
    if batch is not None:
        assert len(batch) * rdt.RECORD_SIZE == len(data)
        if records is not None:
            assert batch["counts"].tolist() == [list(r.counts) for r in records]


@FUZZ
@given(st.binary(max_size=1600), st.integers(0, 1700))
def test_rdt_decoders_raise_only_rdt_decode_error_on_any_bytes(data: bytes, offset: int) -> None:
    _check_rdt_consistency(data, offset)


@FUZZ
@given(st.one_of(mutations_of(rdt_datagrams, "big"), mutations_of(rdt_requests, "big")),
       st.sampled_from([0, 1, 35, 36, 72]))
def test_rdt_decoders_raise_only_rdt_decode_error_on_mutated_datagrams_and_requests(data: bytes, offset: int) -> None:
    _check_rdt_consistency(data, offset)


@FUZZ
@given(st.sampled_from(rdt.Command), u32, st.lists(rdt_records, min_size=1, max_size=rdt.MAX_RECORDS_PER_DATAGRAM))
def test_rdt_requests_records_and_batches_round_trip(command: rdt.Command, count: int, records: list) -> None:
    assert rdt.decode_request(rdt.encode_request(command, count)) == rdt.Request(command, count)
    data = b"".join(rdt.encode_record(*r) for r in records)
    assert rdt.decode_datagram(data) == [rdt.Record(*r) for r in records]
    assert rdt.iter_datagram(data) == [(a, b, c, *counts) for a, b, c, counts in records]
    seq, ft, status, counts = (np.array(x) for x in zip(*records))
    batch = rdt.decode_batch(rdt.encode_batch(seq, ft, status, counts))
    assert batch["rdt_sequence"].tolist() == seq.tolist() and batch["ft_sequence"].tolist() == ft.tolist()
    assert batch["status"].tolist() == status.tolist() and batch["counts"].tolist() == counts.tolist()


@FUZZ
@given(u32, st.sampled_from(["netft", "axia"]))
def test_status_word_decodes_every_32_bit_value_into_one_name_per_set_bit(word: int, product: str) -> None:
    names = status_flags(word, product)
    assert len(names) == len(set(names)) == bin(word).count("1")
    assert severity(word) is (Severity.OK if word == 0 else
                              Severity.WARNING if word == 0x8001_0000 else Severity.ERROR)


# --- netftapi2.xml (drivers/ati_netft/calibration.py) ----------------------------------------------

_plausible_number = st.one_of(st.floats(1e-3, 1e9).map(repr), st.integers(1, 10**7).map(str))
_hostile_number = st.one_of(
    st.floats().map(repr),
    st.integers(-(10**6), 10**12).map(str),
    st.sampled_from(["0", "-1", "1e400", "-1e400", "1e-400", "inf", "-inf", "nan", "1_000", "0x10", " 42 ",
                     "\u0663", "9" * 5000, ""]),
    st.text(max_size=8),
)
_extreme_number = st.sampled_from(["1e-320", "5e-324", "2.2250738585072014e-308", "1e308", "1.7976931348623157e308"])
"""Finite and positive, at the ends of the float range: one unit over the small ones overflows."""
_number_text = st.one_of(_plausible_number, _plausible_number, _plausible_number, _extreme_number, _hostile_number)
_integer_text = st.one_of(st.integers(1, 7000).map(str), st.integers(1, 7000).map(str), _hostile_number)
_printable = st.text(st.characters(min_codepoint=0x20, max_codepoint=0x7E), max_size=8)
_hostile_unit = st.one_of(st.sampled_from(sorted(FORCE_UNITS_N) + sorted(TORQUE_UNITS_NM)), st.text(max_size=6))
_force_unit = st.one_of(st.sampled_from(sorted(FORCE_UNITS_N)), st.sampled_from(sorted(FORCE_UNITS_N)), _hostile_unit)
_torque_unit = st.one_of(st.sampled_from(sorted(TORQUE_UNITS_NM)), st.sampled_from(sorted(TORQUE_UNITS_NM)), _hostile_unit)
_XML_DECLARATIONS = ("", "", "", '<?xml version="1.0"?>', '<?xml version="1.0" encoding="UTF-8"?>',
                     '<?xml version="1.0" encoding="ISO-8859-1"?>', '<?xml version="1.0" encoding="utf-16"?>',
                     '<?xml version="1.0" encoding="no-such-codec"?>')


@st.composite
def netftapi2_documents(draw: st.DrawFn) -> bytes:
    """A /netftapi2.xml page: the calibration tags (each usually there) with plausible or hostile text."""
    tags = {"cfgcpf": _number_text, "cfgcpt": _number_text, "scfgfu": _force_unit, "scfgtu": _torque_unit,
            "comrdtrate": _integer_text, "comrdtbsiz": _integer_text,
            draw(st.from_regex(r"[a-z]{1,8}", fullmatch=True)): st.one_of(_printable, _printable, st.text(max_size=8))}
    parts = [f"<{tag}>{escape(draw(text))}</{tag}>" for tag, text in tags.items() if draw(st.integers(0, 15))]
    body = "".join(draw(st.permutations(parts)))
    return f"{draw(st.sampled_from(_XML_DECLARATIONS))}<netftapi2>{body}</netftapi2>".encode()


def _check_calibration(xml: bytes | str) -> None:
    cal = _only(CalibrationError, parse_netftapi2, xml)
    if cal is not None:  # usable numbers only: a zero or infinite scale would silently read 0 N or ∞ N
        assert all(math.isfinite(s) and s > 0 for s in cal.scales())
        assert cal.force_unit in FORCE_UNITS_N and cal.torque_unit in TORQUE_UNITS_NM


@FUZZ
@given(st.one_of(st.binary(max_size=600), any_text))
def test_netftapi2_parser_raises_only_calibration_error_on_any_input(xml: bytes | str) -> None:
    _check_calibration(xml)


@FUZZ
@given(st.one_of(netftapi2_documents(), netftapi2_documents(), mutations_of(netftapi2_documents())))
def test_netftapi2_parser_raises_only_calibration_error_on_hostile_documents_and_yields_usable_scales(xml: bytes) -> None:
    _check_calibration(xml)


def test_netftapi2_with_an_unknown_encoding_declaration_is_a_calibration_error() -> None:
    with pytest.raises(CalibrationError, match="unknown encoding"):
        parse_netftapi2(b'<?xml version="1.0" encoding="no-such-codec"?><netftapi2/>')


def test_netftapi2_text_with_a_lone_surrogate_is_a_calibration_error() -> None:
    with pytest.raises(CalibrationError, match="not encodable"):
        parse_netftapi2("<netftapi2>\ud800</netftapi2>")


def test_infinite_counts_per_unit_are_refused() -> None:
    page = "<netftapi2><cfgcpf>1e400</cfgcpf><cfgcpt>1000</cfgcpt><scfgfu>N</scfgfu><scfgtu>Nm</scfgtu></netftapi2>"
    with pytest.raises(CalibrationError, match="finite"):
        parse_netftapi2(page)
    with pytest.raises(CalibrationError, match="finite"):
        Calibration(1e6, math.inf)


def test_subnormal_counts_per_unit_that_overflow_the_scale_are_refused() -> None:
    page = "<netftapi2><cfgcpf>1e-320</cfgcpf><cfgcpt>1000</cfgcpt><scfgfu>N</scfgfu><scfgtu>Nm</scfgtu></netftapi2>"
    with pytest.raises(CalibrationError, match="per count"):
        parse_netftapi2(page)


# --- UDPROS (drivers/intera_udp/udpros.py) -----------------------------------------------------------------


@FUZZ
@given(st.one_of(st.binary(max_size=64), mutations_of(st.binary(max_size=64).map(
    lambda p: udpros.HEADER.pack(7, udpros.Op.DATA0, 1, 1) + p))))
def test_udpros_datagram_decoder_raises_only_ros_decode_error_on_any_bytes(data: bytes) -> None:
    decoded = _only(RosDecodeError, udpros.decode_datagram, data)
    if decoded is not None:
        head, payload = decoded
        assert udpros.HEADER.pack(head.connection_id, head.op, head.message_id, head.block) + payload == data


@st.composite
def datagram_sequences(draw: st.DrawFn) -> tuple[int, list[bytes], list[bytes], bool]:
    """(connection id, message bodies, datagrams to feed, whether they are all genuine)."""
    conn = draw(u32)
    max_datagram = draw(st.integers(udpros.HEADER_SIZE + 4, 200))  # small: messages span several datagrams
    ids = draw(st.lists(st.integers(0, 255), min_size=1, max_size=4, unique=True))
    bodies = [draw(st.binary(max_size=600)) for _ in ids]
    genuine = [d for body, i in zip(bodies, ids) for d in udpros.split_message(body, conn, i, max_datagram)]
    only_genuine = draw(st.booleans())
    if only_genuine:  # lost, duplicated and reordered, but never altered
        pool = st.sampled_from(genuine)
    else:
        pool = st.one_of(st.sampled_from(genuine), mutations_of(st.sampled_from(genuine)), st.binary(max_size=40))
    sent = draw(st.lists(pool, max_size=60))
    if draw(st.booleans()):
        sent = genuine + sent
    return conn, bodies, sent, only_genuine


@FUZZ
@given(datagram_sequences())
def test_reassembler_never_raises_and_rebuilds_only_messages_that_were_sent(
    case: tuple[int, list[bytes], list[bytes], bool],
) -> None:
    conn, bodies, sent, only_genuine = case
    r = udpros.Reassembler(conn)
    out = []
    with _no_hang():
        for datagram in sent:
            body = r.feed(datagram)
            assert body is None or isinstance(body, bytes)
            if body is not None:
                out.append(body)
    assert r.messages == len(out) and r.dropped >= 0 and r.bad >= 0
    if only_genuine:
        assert all(body in bodies for body in out)


@FUZZ
@given(st.binary(max_size=3000), u32, u8, st.integers(udpros.HEADER_SIZE + 4, 1500))
def test_udpros_split_then_reassemble_round_trips(body: bytes, conn: int, message_id: int, max_datagram: int) -> None:
    datagrams = udpros.split_message(body, conn, message_id, max_datagram)
    r = udpros.Reassembler(conn)
    results = [r.feed(d) for d in datagrams]
    assert results == [None] * (len(datagrams) - 1) + [body]
    assert (r.messages, r.dropped, r.bad) == (1, 0, 0)


# --- ROS 1 messages (drivers/intera_udp/ros1_msgs.py) --------------------------------------------------------


def ros1_messages(allow_nan: bool) -> dict[type, st.SearchStrategy[ros1_msgs.Message]]:
    f64 = st.floats(allow_nan=allow_nan)
    f64s = st.lists(f64, max_size=8)
    names = st.lists(st.text(max_size=12), max_size=8)
    header = st.builds(ros1_msgs.Header, u32, u32, u32, st.text(max_size=12))
    return {
        ros1_msgs.JointState: st.builds(ros1_msgs.JointState, header, names, f64s, f64s, f64s),
        ros1_msgs.JointCommand: st.builds(ros1_msgs.JointCommand, header, i32, names, f64s, f64s, f64s, f64s),
        ros1_msgs.Float64: st.builds(ros1_msgs.Float64, f64),
        ros1_msgs.Bool: st.builds(ros1_msgs.Bool, st.booleans()),
        ros1_msgs.UInt16: st.builds(ros1_msgs.UInt16, u16),
        ros1_msgs.Empty: st.just(ros1_msgs.Empty()),
        ros1_msgs.String: st.builds(ros1_msgs.String, st.text(max_size=40)),
        ros1_msgs.RobotAssemblyState: st.builds(ros1_msgs.RobotAssemblyState, *[st.booleans()] * 6, u8, u8),
        ros1_msgs.AssemblyState: st.builds(ros1_msgs.AssemblyState, *[st.booleans()] * 5, u8, u8),
    }


ROS1_ANY = ros1_messages(allow_nan=True)
ROS1_EXACT = ros1_messages(allow_nan=False)
ROS1_TYPES = sorted(ROS1_ANY, key=lambda t: t.TYPE)
ros1_encodings = st.sampled_from(ROS1_TYPES).flatmap(lambda t: ROS1_ANY[t]).map(lambda m: m.encode())


def test_every_ros1_message_type_has_a_fuzz_strategy() -> None:
    assert set(ROS1_ANY) == set(ros1_msgs.MESSAGE_TYPES.values())


def _decode_as_every_ros1_type(data: bytes, as_view: bool) -> None:
    # Every type, not only the one encoded: a md5sum=* subscription decodes whatever arrives.
    buf: bytes | memoryview = memoryview(data) if as_view else data
    for t in ROS1_TYPES:
        msg = _only(RosDecodeError, t.decode, buf, label=t.TYPE)
        if msg is not None:
            assert isinstance(msg, t)


@FUZZ
@given(st.binary(max_size=400), st.booleans())
def test_ros1_decoders_raise_only_ros_decode_error_on_any_bytes(data: bytes, as_view: bool) -> None:
    _decode_as_every_ros1_type(data, as_view)


@FUZZ
@given(mutations_of(ros1_encodings), st.booleans())
def test_ros1_decoders_raise_only_ros_decode_error_on_mutated_encodings(data: bytes, as_view: bool) -> None:
    _decode_as_every_ros1_type(data, as_view)


@FUZZ
@given(st.sampled_from(ROS1_TYPES).flatmap(lambda t: ROS1_EXACT[t]))
def test_ros1_messages_round_trip(msg: ros1_msgs.Message) -> None:
    assert type(msg).decode(msg.encode()) == msg


# --- CDR (contract/cdr.py) ------------------------------------------------------------------------------

CDR_TYPES = (WrenchStamped, JointStateCdr)


def cdr_messages(allow_nan: bool) -> st.SearchStrategy[WrenchStamped | JointStateCdr]:
    f64 = st.floats(allow_nan=allow_nan)
    f64s = st.lists(f64, max_size=8)
    stamp = st.builds(Stamp, i32, u32)
    frame = st.text(max_size=12)
    return st.one_of(
        st.builds(WrenchStamped, stamp, frame, st.tuples(f64, f64, f64), st.tuples(f64, f64, f64)),
        st.builds(JointStateCdr, stamp, frame, st.lists(st.text(max_size=12), max_size=8), f64s, f64s, f64s),
    )


def _decode_as_every_cdr_type(data: bytes) -> None:
    for t in CDR_TYPES:
        msg = _only(CdrError, t.decode, data, label=t.TYPE)
        if msg is not None:
            assert isinstance(msg, t)


@FUZZ
@given(st.one_of(st.binary(max_size=300), st.binary(max_size=300).map(lambda b: ENCAPSULATION_LE + b)))
def test_cdr_decoders_raise_only_cdr_error_on_any_bytes(data: bytes) -> None:
    _decode_as_every_cdr_type(data)


@FUZZ
@given(mutations_of(cdr_messages(allow_nan=True).map(lambda m: m.encode())))
def test_cdr_decoders_raise_only_cdr_error_on_mutated_encodings(data: bytes) -> None:
    _decode_as_every_cdr_type(data)


@FUZZ
@given(cdr_messages(allow_nan=False))
def test_cdr_messages_round_trip(msg: WrenchStamped | JointStateCdr) -> None:
    assert type(msg).decode(msg.encode()) == msg


# --- TOML documents ------------------------------------------------------------------------------------


class RawToml(str):
    """Text written into a TOML document as is (a value no Python object renders, e.g. 4400 digits)."""

    def __repr__(self) -> str:  # keeps Hypothesis's reports readable
        return f"RawToml({len(self)} chars starting {str(self[:8])!r})"


HUGE_INTEGER = RawToml("9" * 4400)
"""Over the 4300 digits int() converts: tomllib raises a plain ValueError, not TOMLDecodeError."""


def _toml_string(s: str) -> str:
    out = []
    for ch in s:
        if ch in '"\\':
            out.append("\\" + ch)
        elif ord(ch) < 0x20 or ord(ch) == 0x7F:
            out.append(f"\\u{ord(ch):04x}")
        else:
            out.append(ch)
    return '"' + "".join(out) + '"'


def toml_value(v: Any) -> str:
    if isinstance(v, RawToml):
        return str(v)
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, float)):
        return repr(v)  # repr gives inf, -inf and nan as TOML spells them
    if isinstance(v, str):
        return _toml_string(v)
    if isinstance(v, (date, time)):  # a datetime is a date too
        return v.isoformat()
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{_toml_string(k)} = {toml_value(x)}" for k, x in v.items()) + "}"
    raise TypeError(f"no TOML for {v!r}")


def toml_document(doc: dict[str, Any]) -> str:
    """``doc`` as TOML: one key per line, tables inline (tomllib reads them exactly like [sections])."""
    text = "".join(f"{_toml_string(k)} = {toml_value(v)}\n" for k, v in doc.items())
    assert _has_nan_or_raw(doc) or tomllib.loads(text) == doc  # the writer itself is not what is tested
    return text


def _has_nan_or_raw(v: Any) -> bool:
    if isinstance(v, RawToml) or (isinstance(v, float) and math.isnan(v)):
        return True
    if isinstance(v, dict):
        return any(_has_nan_or_raw(x) for x in v.values())
    if isinstance(v, (list, tuple)):
        return any(_has_nan_or_raw(x) for x in v)
    return False


edge_numbers = st.one_of(
    st.floats(),
    st.integers(-(10**6), 10**6),
    st.sampled_from([0, -1, 1, 2**31, 2**63 - 1, -(2**63), 2**64, 10**20, 10**309, -(10**309), 0.0, -0.0,
                     5e-324, 1e308, -1e308, math.inf, -math.inf, math.nan, HUGE_INTEGER]),
)
"""Numbers a loader must range-check: signs, zero, subnormals, inf, nan, integers no float holds."""
toml_scalars = st.one_of(st.booleans(), edge_numbers, st.text(max_size=12), st.dates(), st.times(), st.datetimes())
toml_values = st.recursive(
    toml_scalars,
    lambda inner: st.one_of(st.lists(inner, max_size=4), st.dictionaries(st.text(max_size=8), inner, max_size=4)),
    max_leaves=16,
)


def _field_names(*classes: type) -> list[str]:
    names: set[str] = set()
    for cls in classes:
        for f in dataclasses.fields(cls):
            names.add(f.name)
            hint = typing.get_type_hints(cls)[f.name]
            if dataclasses.is_dataclass(hint):
                names.update(_field_names(hint))
    return sorted(names)


KNOWN_KEYS = sorted({*_field_names(SiteConfig, ControllerConfig, LoopConfig, Step, Scenario), "steps", "action"})
"""Field names of every config: an "unknown field" test is sharper with a name that is real elsewhere."""
WORDS = sorted({*ACTIONS, *AXES, "peer", "client", "router", "N", "Nm", "lbf", "tool", "", "all", *FIELDS, *LINKS})


def _shape(v: Any) -> tuple:
    """What kind of value ``v`` is, as a hashable key (so each kind's strategy is built once)."""
    if isinstance(v, bool):
        return ("bool",)
    if isinstance(v, (int, float)):
        return ("number",)
    if isinstance(v, str):
        return ("str",)
    if isinstance(v, list):
        return ("list", len(v), _shape(v[0]) if v else None)
    if isinstance(v, dict):
        return ("table",)
    return ("other",)


@functools.lru_cache(maxsize=None)
def _like_shape(shape: tuple) -> st.SearchStrategy[Any]:
    kind = shape[0]
    if kind == "bool":
        same: st.SearchStrategy[Any] = st.booleans()
    elif kind == "number":
        same = edge_numbers
    elif kind == "str":
        same = st.one_of(st.sampled_from(WORDS), st.text(max_size=12))
    elif kind == "list":
        n, item_shape = shape[1], shape[2]
        item = _like_shape(item_shape) if item_shape else st.one_of(edge_numbers, st.lists(edge_numbers, min_size=4, max_size=4))
        same = st.lists(item, min_size=max(0, n - 1), max_size=n + 1)
    elif kind == "table":
        same = st.dictionaries(st.one_of(st.sampled_from(KNOWN_KEYS), st.text(max_size=8)), toml_values, max_size=4)
    else:
        same = toml_values
    return st.one_of(same, same, same, toml_values)


def like(old: Any) -> st.SearchStrategy[Any]:
    """Values for a field that now holds ``old``: mostly the same kind, out of range or off in length,
    sometimes anything at all."""
    return _like_shape(_shape(old))


@st.composite
def perturbed(draw: st.DrawFn, base: dict[str, Any]) -> dict[str, Any]:
    """``base`` with one to three changes somewhere in its tree: a value replaced, a key removed, or an
    unknown (or misplaced) key added."""
    doc = copy.deepcopy(base)
    for _ in range(draw(st.integers(1, 3))):
        node: dict | list = doc
        while True:  # walk down to a random container and a key in it
            keys = list(node) if isinstance(node, dict) else list(range(len(node)))
            key = draw(st.sampled_from(keys)) if keys else None
            child = node[key] if key is not None else None
            if isinstance(child, (dict, list)) and child and draw(st.booleans()):
                node = child
                continue
            break
        action = draw(st.sampled_from(["set", "set", "set", "delete", "add"]))
        if action == "set" and key is not None:
            node[key] = draw(like(node[key]))
        elif action == "delete" and key is not None:
            del node[key]
        elif isinstance(node, dict):
            node[draw(st.one_of(st.sampled_from(KNOWN_KEYS), st.text(max_size=8)))] = draw(toml_values)
        else:
            node.append(draw(like(node[0]) if node else toml_values))
    return doc


def _plain(obj: Any) -> Any:
    """A config dataclass as the TOML table that gives it (tuples as arrays)."""
    if dataclasses.is_dataclass(obj):
        return {f.name: _plain(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
    if isinstance(obj, (tuple, list)):
        return [_plain(x) for x in obj]
    return obj


def _floats_in(obj: Any) -> Iterator[float]:
    if dataclasses.is_dataclass(obj):
        for f in dataclasses.fields(obj):
            yield from _floats_in(getattr(obj, f.name))
    elif isinstance(obj, (tuple, list)):
        for x in obj:
            yield from _floats_in(x)
    elif isinstance(obj, dict):
        for x in obj.values():
            yield from _floats_in(x)
    elif isinstance(obj, float):
        yield obj


def _accepted_config(cfg: Any) -> None:
    assert all(math.isfinite(x) for x in _floats_in(cfg)), cfg
    if isinstance(cfg, SiteConfig):
        assert 1 <= cfg.sensor.rdt_port <= 65535 and 1 <= cfg.sensor.http_port <= 65535


def _accepted_scenario(sc: Scenario) -> None:
    assert sc.steps and isinstance(sc.payload, bool)
    assert all(math.isfinite(x) for x in _floats_in([sc.steps, sc.start_q or (), sc.operator_stiffness_n_m or 0.0,
                                                      sc.operator_damping_n_s_m or 0.0, sc.disturbances]))
    for step in sc.steps:
        assert step.action in ACTIONS and isinstance(step.label, str) and len(step.by_m) == 3
        assert step.speed_mps > 0 and step.accel_mps2 > 0 and step.seconds >= 0 and step.still_s >= 0
        assert all(isinstance(x, float) for x in (*step.by_m, step.speed_mps, step.accel_mps2, step.turn_deg))
    assert sc.start_q is None or (len(sc.start_q) == 7 and all(isinstance(x, float) for x in sc.start_q))
    for k, v in sc.disturbances.overrides().items():
        assert (len(v) == 7) if k == "bias_rad_s" else (isinstance(v, float) and v >= 0)


@dataclass(frozen=True)
class Loader:
    """One config loader under test: how to load a file, its error type and valid documents to start from."""

    name: str
    load: Callable[[Path], Any]
    error: type[Exception]
    files: tuple[Path, ...]
    defaults: tuple[dict[str, Any], ...]
    accepted: Callable[[Any], None]

    def documents(self) -> list[dict[str, Any]]:
        return [tomllib.loads(p.read_text(encoding="utf-8")) for p in self.files] + list(self.defaults)

    def texts(self) -> list[bytes]:
        return [p.read_bytes() for p in self.files] + [toml_document(d).encode() for d in self.defaults]


LOADERS = (
    Loader("site_config", lambda p: load_toml(SiteConfig, p), ConfigError, (), (_plain(SiteConfig()),), _accepted_config),
    Loader("controller_profile", load_config, ConfigError, tuple(sorted(PROFILES_DIR.glob("*.toml"))),
           (_plain(ControllerConfig()),), _accepted_config),
    Loader("loop_config", lambda p: load_toml(LoopConfig, p), ConfigError, (), (_plain(LoopConfig()),), _accepted_config),
    Loader("scenario", load_scenario, ScenarioError, tuple(sorted(SCENARIO_DIR.glob("*.toml"))), (), _accepted_scenario),
)
LOADER_BY_NAME = {loader.name: loader for loader in LOADERS}
# Built once: strategies made inside a test body are rebuilt and re-validated for every example.
FILE_CONTENTS = {
    loader.name: st.one_of(
        st.binary(max_size=400),
        any_text.map(lambda s: s.encode("utf-8", "surrogatepass")),
        mutations_of(st.sampled_from(loader.texts())),
        st.dictionaries(st.text(max_size=8), toml_values, max_size=6).map(lambda d: toml_document(d).encode()),
    )
    for loader in LOADERS
}
PERTURBED_DOCUMENTS = {loader.name: st.sampled_from(loader.documents()).flatmap(perturbed) for loader in LOADERS}


@pytest.fixture(scope="module")
def toml_file(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """One scratch file, rewritten by every example (the loaders read paths)."""
    return tmp_path_factory.mktemp("fuzz") / "doc.toml"


def _check_loader(name: str, path: Path, content: bytes) -> None:
    loader = LOADER_BY_NAME[name]
    path.write_bytes(content)
    result = _only(loader.error, loader.load, path, label=name)
    if result is not None:
        loader.accepted(result)


@FUZZ
@pytest.mark.parametrize("loader", list(LOADER_BY_NAME))
@given(data=st.data())
def test_config_loaders_raise_only_their_error_on_any_file_contents(loader: str, toml_file: Path, data: st.DataObject) -> None:
    content = data.draw(FILE_CONTENTS[loader], label="file")
    _check_loader(loader, toml_file, content)


@FUZZ
@pytest.mark.parametrize("loader", list(LOADER_BY_NAME))
@given(data=st.data())
def test_config_loaders_raise_only_their_error_on_perturbed_documents_and_accept_only_sane_values(
    loader: str, toml_file: Path, data: st.DataObject,
) -> None:
    doc = data.draw(PERTURBED_DOCUMENTS[loader], label="document")
    _check_loader(loader, toml_file, toml_document(doc).encode())


def _leaf_paths(cls: type, prefix: str = "") -> list[str]:
    out = []
    for f in dataclasses.fields(cls):
        hint = typing.get_type_hints(cls)[f.name]
        out += _leaf_paths(hint, f"{prefix}{f.name}.") if dataclasses.is_dataclass(hint) else [prefix + f.name]
    return out


_CONFIG_CLASSES = (SiteConfig, ControllerConfig, LoopConfig)
_dotted = st.one_of(st.sampled_from(sorted({p for c in _CONFIG_CLASSES for p in _leaf_paths(c)})),
                    st.sampled_from(["", ".", "level1.", ".ts_s", "level1..k", "sensor", "guard.fence_planes.x"]),
                    st.text(max_size=12))
override_texts = st.one_of(
    any_text,
    st.tuples(_dotted, st.one_of(toml_values.map(toml_value), st.just(str(HUGE_INTEGER)), st.text(max_size=12))).map(
        lambda t: f"{t[0]}={t[1]}"),
)


@FUZZ
@given(st.sampled_from(_CONFIG_CLASSES), st.lists(override_texts, min_size=1, max_size=3))
def test_override_strings_raise_only_config_error(cls: type, texts: list[str]) -> None:
    def load() -> Any:
        return load_toml(cls, None, dict(parse_override(t) for t in texts))

    result = _only(ConfigError, load, label=f"{cls.__name__} overrides")
    if result is not None:
        _accepted_config(result)


def test_a_config_file_that_is_not_utf8_is_a_config_error(tmp_path: Path) -> None:
    (tmp_path / "site.toml").write_bytes(b'robot_name = "caf\xe9"\n')
    with pytest.raises(ConfigError, match="not UTF-8"):
        load_toml(SiteConfig, tmp_path / "site.toml")


def test_an_integer_over_tomllibs_digit_limit_is_a_config_error_in_a_file_and_an_override(tmp_path: Path) -> None:
    (tmp_path / "profile.toml").write_text(f"ts_s = {HUGE_INTEGER}\n")
    with pytest.raises(ConfigError, match="not valid TOML"):
        load_config(tmp_path / "profile.toml")
    with pytest.raises(ConfigError) as info:
        load_config(overrides=dict([parse_override(f"ts_s={HUGE_INTEGER}")]))
    assert info.value.field == "ts_s"


def test_a_number_too_large_for_a_float_is_a_config_error_naming_the_field(tmp_path: Path) -> None:
    (tmp_path / "profile.toml").write_text(f"[level3]\nk_v = {10**400}\n")
    with pytest.raises(ConfigError, match="too large for a float") as info:
        load_config(tmp_path / "profile.toml")
    assert info.value.field == "level3.k_v"


@pytest.mark.parametrize(("cls", "overrides", "field"), [
    (ControllerConfig, {"level1.ref_deg": [math.nan, 0.0, 0.0]}, "level1.ref_deg[0]"),
    (ControllerConfig, {"level4.q0_deg": [0.0] * 6 + [math.inf]}, "level4.q0_deg[6]"),
    (ControllerConfig, {"tool.tool_xyz_m": [0.0, -math.inf, 0.0]}, "tool.tool_xyz_m[1]"),
    (SiteConfig, {"sensor.publish_rate_hz": math.nan}, "sensor.publish_rate_hz"),
])
def test_non_finite_config_numbers_are_refused_naming_the_field(cls: type, overrides: dict, field: str) -> None:
    with pytest.raises(ConfigError, match="finite") as info:
        load_toml(cls, None, overrides)
    assert info.value.field == field


@pytest.mark.parametrize(("name", "port"), [("rdt_port", -5), ("http_port", 0), ("rdt_port", 65536)])
def test_site_config_ports_outside_1_to_65535_are_refused(name: str, port: int) -> None:
    with pytest.raises(ConfigError, match="port") as info:
        load_toml(SiteConfig, None, {f"sensor.{name}": port})
    assert info.value.field == f"sensor.{name}"


def test_a_scenario_file_that_is_not_utf8_or_has_a_huge_integer_is_a_scenario_error(tmp_path: Path) -> None:
    path = tmp_path / "bad.toml"
    path.write_bytes(b'name = "caf\xe9"\n')
    with pytest.raises(ScenarioError, match="not UTF-8"):
        load_scenario(path)
    path.write_text(f"[[steps]]\naction = \"dwell\"\nseconds = {HUGE_INTEGER}\n")
    with pytest.raises(ScenarioError, match="not valid TOML"):
        load_scenario(path)


@pytest.mark.parametrize(("doc", "words"), [
    ({"steps": [1]}, r"steps\[0\] must be a table"),
    ({"steps": [""]}, r"steps\[0\] must be a table"),
    ({"steps": [{"action": "dwell", "seconds": 10**400}]}, "too large for a float"),
    ({"steps": [{"action": "move", "by_m": [10**400, 0, 0]}]}, r"by_m\[0\] must be a finite number"),
    ({"steps": [{"action": "move", "by_m": [math.nan, 0, 0]}]}, r"by_m\[0\] must be a finite number"),
    ({"steps": [{"action": "move", "by_m": [0, "1", 0]}]}, r"by_m\[1\] must be a number"),
    ({"steps": [{"action": "dwell", "seconds": True}]}, "seconds must be a number"),
    ({"steps": [{"action": "dwell", "label": 3}]}, "label must be a string"),
    ({"steps": [{"action": "dwell"}], "payload": "no"}, "payload must be true or false"),
    ({"steps": [{"action": "dwell"}], "start_q": ["a"] * 7}, r"start_q\[0\] must be a number"),
    ({"steps": [{"action": "dwell"}], "operator_stiffness_n_m": 10**400}, "operator_stiffness_n_m must be a finite"),
    ({"steps": [{"action": "dwell"}], "disturbances": {"noise_rad_s": "x"}}, "noise_rad_s must be a number"),
    ({"steps": [{"action": "dwell"}], "disturbances": {"noise_rad_s": {}}}, "noise_rad_s must be a number"),
    ({"steps": [{"action": "dwell"}], "disturbances": {"stiction_rad_s": [0.1] * 7}}, "stiction_rad_s must be a number"),
    ({"steps": [{"action": "dwell"}], "disturbances": {"noise_rad_s": -0.1}}, "noise_rad_s must be ≥ 0"),
    ({"steps": [{"action": "dwell"}], "disturbances": {"bandwidth_hz": 0}}, "bandwidth_hz must be positive"),
    ({"steps": [{"action": "dwell"}], "disturbances": {"bias_rad_s": [0.0] * 6 + [None]}}, r"bias_rad_s\[6\] must be a number"),
])
def test_scenario_values_of_the_wrong_type_or_out_of_range_are_scenario_errors(doc: dict, words: str) -> None:
    with pytest.raises(ScenarioError, match=words):
        parse_scenario(doc, "bad.toml")


# --- fault specs (sim_backend/devices/faults.py) ----------------------------------------------------------


def _check_fault_spec(spec: str) -> None:
    faults = _only(FaultSpecError, parse_spec, spec)
    if faults is None:
        return
    assert set(faults) == set(LINKS)
    for link, f in faults.items():
        f.validate(link)
        assert all(math.isfinite(getattr(f, name)) for name in FIELDS)
    if any(f.active for f in faults.values()):
        assert parse_spec(describe(faults)) == faults
    else:
        assert describe(faults) == "none"  # for display; parse_spec does not take it back


_fault_value_text = st.one_of(
    st.floats(0, 1).map(repr), st.floats().map(repr), st.integers(-5, 10**6).map(str),
    st.sampled_from(["nan", "inf", "-inf", "1e999", "-0", "1_0", "0x10", "", " ", "1e-320", "5e-324"]),
    st.text(max_size=6),
)
fault_specs = st.tuples(
    st.lists(st.tuples(st.one_of(st.sampled_from([*LINKS, "all"]), st.text(max_size=6)),
                       st.one_of(st.sampled_from(FIELDS), st.text(max_size=6)),
                       _fault_value_text).map(lambda t: f"{t[0]}.{t[1]}={t[2]}"), max_size=6),
    st.sampled_from([",", ";", " ", ", ", ";;", "\t"]),
).map(lambda t: t[1].join(t[0]))


@FUZZ
@given(any_text)
def test_fault_spec_parser_raises_only_fault_spec_error_on_any_text(spec: str) -> None:
    _check_fault_spec(spec)


@FUZZ
@given(fault_specs)
def test_fault_specs_that_parse_are_valid_and_round_trip_through_describe(spec: str) -> None:
    _check_fault_spec(spec)


def test_a_nan_or_infinite_burst_length_is_a_fault_spec_error() -> None:
    for value in ("nan", "inf"):
        with pytest.raises(FaultSpecError, match="burst_len"):
            parse_spec(f"rdt.burst_len={value}")


def test_describe_keeps_every_digit_a_value_needs_to_parse_back() -> None:
    faults = parse_spec("rdt.loss=0.1234567,joint_states.latency_ms=5,rdt.blackout_s=1e-300")
    assert describe(faults) == "rdt.loss=0.1234567,rdt.blackout_s=1e-300,joint_states.latency_ms=5"
    assert parse_spec(describe(faults)) == faults
    assert LinkFaults().active is False
