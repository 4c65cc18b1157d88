"""Hypothesis fuzzing of the ROS 1 wire as peers can shape it: HTTP request heads and the request
stream, XML-RPC requests and responses, the slave API behind them, the master client's reading of a
``[code, statusMessage, value]`` answer, and TCPROS connection headers and frames.

The property everywhere: no crash, no hang, nothing but the package's own errors
(:class:`RosDecodeError` and its :class:`HttpRequestError`, :class:`MasterError`; a fault answer is
:class:`xmlrpc.client.Fault`, as from the stdlib). Random bytes, and mutations of valid encodings.
Example counts come from the Hypothesis profile (tests/conftest.py; HYPOTHESIS_PROFILE=fuzz for a
long run); only the deadline and two health checks about slow or large inputs are set here.
"""

from __future__ import annotations

import asyncio
import logging
import os
import struct
import xmlrpc.client
from contextlib import contextmanager
from typing import Any, Iterator
from unittest import mock

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis.errors import InvalidArgument
from hypothesis import strategies as st

from drivers.intera_udp import master as master_module
from drivers.intera_udp.errors import HttpRequestError, InteraError, RosDecodeError
from drivers.intera_udp.http_request import (
    MAX_NESTING,
    RequestHead,
    RequestReader,
    decode_xmlrpc_request,
    decode_xmlrpc_response,
    parse_request_head,
)
from drivers.intera_udp.master import MasterClient, MasterError
from drivers.intera_udp.node import RosNode, read_connection_header
from drivers.intera_udp.publisher import Publisher
from drivers.intera_udp.ros1_msgs import Float64
from drivers.intera_udp.subscriber import Subscriber
from drivers.intera_udp.tcpros import (
    MAX_HEADER_BYTES,
    FrameReader,
    decode_header,
    decode_header_fields,
    encode_header,
    frame,
    header_length,
)

# A few hundred examples per target: most of a minute on two cores, so not in `make test-fast`.
pytestmark = pytest.mark.slow

try:
    PROFILE = settings.get_profile(os.environ.get("HYPOTHESIS_PROFILE", "ci"))
except InvalidArgument:  # run without tests/conftest.py: Hypothesis' defaults
    PROFILE = settings()
fuzz = settings(PROFILE, deadline=None, suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
"""Every test here: the example count of the profile named by HYPOTHESIS_PROFILE (tests/conftest.py
registers ``ci``, the default, and ``fuzz``), applied here rather than session-wide."""


@contextmanager
def quiet_driver_logs() -> Iterator[None]:
    """The driver warns about each bad peer; thousands of examples need not be logged."""
    logger = logging.getLogger("drivers.intera_udp")
    old = logger.level
    logger.setLevel(logging.CRITICAL)
    try:
        yield
    finally:
        logger.setLevel(old)


# --- mutation of valid encodings -------------------------------------------------------------------------

INTERESTING = [
    b"\x00", b"\r", b"\n", b"\r\n", b"\r\n\r\n", b" ", b"\t", b":", b",", b"=", b"<", b">", b"&", b"\xff", b"\x80",
    b"9" * 25, b"-1", b"+1", b"1_0", b"0x10", b"\xff\xff\xff\xff", b"\x00\x00\x00\x00", b"\x00\x00\x01\x00",
    b"Content-Length: ", b"Content-Length: 99999999999\r\n", b"Transfer-Encoding: chunked\r\n", b"Connection: close\r\n",
    b"</value>", b"<value>", b"<array><data>", b"</data></array>", b"<struct><member><name>k</name>", b"</member></struct>",
    b"<int>", b"</int>", b"<i4>x</i4>", b"<double>1e999</double>", b"<boolean>2</boolean>", b"<base64>!!</base64>",
    b"<dateTime.iso8601>2024</dateTime.iso8601>", b"<bigdecimal>x</bigdecimal>", b"<nil/>", b"<fault>", b"<!DOCTYPE x>",
    b'<!ENTITY e "x">', b"&e;", b"&#0;", b"&#x1;", b"<![CDATA[x]]>", b"<!-- c -->", b"<?pi x?>",
    b"<methodName>", b"</methodName>", b"<params>", b"</params>", b"<param>", b"</param>",
]


@st.composite
def mutated(draw: st.DrawFn, valid: bytes) -> bytes:
    """``valid`` with up to eight edits: bytes flipped, inserted (often an interesting token), deleted,
    duplicated, or the whole cut short."""
    data = bytearray(valid)
    for _ in range(draw(st.integers(1, 8))):
        pos = draw(st.integers(0, len(data)))
        kind = draw(st.sampled_from(["flip", "token", "bytes", "delete", "duplicate", "truncate"]))
        if kind == "flip" and pos < len(data):
            data[pos] ^= 1 << draw(st.integers(0, 7))
        elif kind == "token":
            data[pos:pos] = draw(st.sampled_from(INTERESTING))
        elif kind == "bytes":
            data[pos:pos] = draw(st.binary(min_size=1, max_size=8))
        elif kind == "delete":
            del data[pos : pos + draw(st.integers(1, 16))]
        elif kind == "duplicate":
            n = draw(st.integers(1, 64))
            data[pos:pos] = data[pos : pos + n]
        elif kind == "truncate":
            del data[pos:]
    return bytes(data)


def chunked(data: bytes, cuts: list[int]) -> list[bytes]:
    """``data`` cut at the (sorted, clipped) offsets ``cuts``."""
    points = sorted({min(c, len(data)) for c in cuts} | {0, len(data)})
    return [data[a:b] for a, b in zip(points, points[1:])]


# --- HTTP request heads ---------------------------------------------------------------------------------

TOKEN_CHARS = "!#$%&'*+.^_`|~-0123456789abcdefghijklmnopqrstuvwxyzABCDEFGHIJKLMNOPQRSTUVWXYZ"
tokens = st.text(TOKEN_CHARS, min_size=1, max_size=12)
header_values = st.text(st.characters(min_codepoint=0x21, max_codepoint=0x7E) | st.just(" "), max_size=30).map(str.strip)


@st.composite
def request_heads(draw: st.DrawFn) -> tuple[bytes, dict[str, Any]]:
    """A valid XML-RPC request head and what it must parse as."""
    minor = draw(st.sampled_from([0, 1]))
    target = draw(st.sampled_from(["/", "/RPC2", "/a/b?c=d"]))
    length = draw(st.integers(0, 1 << 20))
    headers = [("Content-Length", str(length))]
    headers += draw(st.lists(st.tuples(tokens.filter(lambda t: t.lower() not in
                                                       ("content-length", "transfer-encoding", "connection")),
                                       header_values), max_size=6))
    connection = draw(st.sampled_from([None, "close", "keep-alive", "Keep-Alive, Upgrade"]))
    if connection is not None:
        headers.append(("Connection", connection))
    headers = draw(st.permutations(headers))
    eol = draw(st.sampled_from(["\r\n", "\n"]))
    space = draw(st.sampled_from(["", " ", "  ", "\t"]))
    head = f"POST {target} HTTP/1.{minor}{eol}" + "".join(f"{k}:{space}{v}{eol}" for k, v in headers) + eol
    keep_alive = minor == 1 if connection is None else connection.lower().startswith("keep-alive")
    return head.encode("latin-1"), {"target": target, "version": (1, minor), "length": length, "keep_alive": keep_alive}


@fuzz
@given(st.binary(max_size=3000))
def test_request_head_parser_on_any_bytes_raises_only_http_request_error(data: bytes) -> None:
    try:
        head = parse_request_head(data)
    except HttpRequestError as exc:
        assert 400 <= exc.status < 600 and str(exc)
        return
    assert isinstance(head, RequestHead) and head.version[0] == 1


@fuzz
@given(request_heads())
def test_valid_request_heads_parse_to_what_was_sent(case: tuple[bytes, dict[str, Any]]) -> None:
    data, want = case
    head = parse_request_head(data)
    assert head.method == "POST" and head.target == want["target"] and head.version == want["version"]
    assert head.content_length == want["length"] and head.keep_alive == want["keep_alive"]


@fuzz
@given(request_heads().flatmap(lambda case: mutated(case[0])))
def test_mutated_request_heads_parse_or_raise_http_request_error(data: bytes) -> None:
    try:
        head = parse_request_head(data, max_body_bytes=1 << 20)
    except HttpRequestError:
        return
    if head.content_length is not None:
        assert 0 <= head.content_length <= 1 << 20
    for name, value in head.headers:
        assert name == name.lower() and "\n" not in value and "\r" not in value and "\x00" not in value


length_texts = st.one_of(
    st.integers(0, 10**20).map(str),
    st.sampled_from(["+5", "-1", "-0", " 5", "5 ", "1_0", "0x10", "\xb2", "\xb9", "5,5", "5 5", "", "0" * 30, "1e3", "５"]),
    st.text(st.sampled_from("0123456789+-_ ,.xe\t\xb2"), max_size=8),
)


@fuzz
@given(length_texts)
def test_content_length_is_taken_only_as_plain_decimal_digits_within_the_body_limit(value: str) -> None:
    head = f"POST / HTTP/1.1\r\nContent-Length: {value}\r\n\r\n".encode("latin-1", "replace")
    plain = value.strip(" \t")
    try:
        got = parse_request_head(head, max_body_bytes=1 << 20).content_length
    except HttpRequestError as exc:
        assert exc.status == 400
        assert not (plain.isascii() and plain.isdigit() and len(plain) <= 18 and int(plain) <= 1 << 20)
        return
    assert plain.isascii() and plain.isdigit() and got == int(plain) <= 1 << 20


@st.composite
def request_streams(draw: st.DrawFn) -> tuple[bytes, list[bytes]]:
    """Several pipelined XML-RPC requests as one byte stream, and their bodies."""
    bodies = draw(st.lists(st.binary(max_size=300), min_size=1, max_size=5))
    stream = b""
    for body in bodies:
        eol = draw(st.sampled_from([b"\r\n", b"\n"]))
        stream += draw(st.sampled_from([b"", b"\r\n"]))  # a stray blank line between requests is skipped
        stream += b"POST / HTTP/1.1" + eol + b"Content-Length: %d" % len(body) + eol + eol + body
    return stream, bodies


@fuzz
@given(request_streams(), st.lists(st.integers(0, 2000), max_size=40))
def test_request_reader_gives_the_same_requests_however_the_stream_is_cut(case, cuts: list[int]) -> None:
    stream, bodies = case
    reader, got = RequestReader(), []
    for piece in chunked(stream, cuts):
        reader.feed(piece)
        while (request := reader.next_request()) is not None:
            got.append(request[1])
    assert got == bodies and reader.idle


@fuzz
@given(st.one_of(st.binary(max_size=4000), request_streams().flatmap(lambda case: mutated(case[0]))),
       st.lists(st.integers(0, 4000), max_size=40))
def test_request_reader_on_garbage_raises_only_http_request_error_and_stays_bounded(data: bytes, cuts: list[int]) -> None:
    reader = RequestReader(max_head_bytes=512, max_body_bytes=1024)
    try:
        for piece in chunked(data, cuts):
            reader.feed(piece)
            while reader.next_request() is not None:
                pass
            assert reader.buffered <= 512 + 1024 + len(piece)
    except HttpRequestError as exc:
        assert exc.status in (400, 405, 411, 431, 501, 505)


# --- XML-RPC bodies --------------------------------------------------------------------------------------

xml_chars = st.characters(min_codepoint=0x20, max_codepoint=0xD7FF) | st.sampled_from("\t\n") | st.characters(
    min_codepoint=0xE000, max_codepoint=0xFFFD)
xml_text = st.text(xml_chars, max_size=20)
xmlrpc_scalars = (st.none() | st.booleans() | st.integers(-(2**31), 2**31 - 1)
                  | st.floats(allow_nan=False, allow_infinity=False) | xml_text | st.binary(max_size=24))
xmlrpc_values = st.recursive(
    xmlrpc_scalars, lambda kids: st.lists(kids, max_size=4) | st.dictionaries(xml_text, kids, max_size=4), max_leaves=16)
"""What XML-RPC can carry and our decoder gives back alike (lists, not tuples; bytes for base64)."""
method_names = st.text("abcdefghijklmnopqrstuvwxyzABCDEFGHIJKLMNOPQRSTUVWXYZ0123456789_.", min_size=1, max_size=20)


def call_bytes(method: str, params: tuple) -> bytes:
    return xmlrpc.client.dumps(params, method, allow_none=True).encode("utf-8")


def nested(depth: int, tag: bytes = b"array") -> bytes:
    opening, closing = (b"<array><data>", b"</data></array>") if tag == b"array" else (
        b"<struct><member><name>k</name>", b"</member></struct>")
    return (b"<methodCall><methodName>m</methodName><params><param>" + (b"<value>" + opening) * depth
            + b"<value><int>1</int></value>" + (closing + b"</value>") * depth + b"</param></params></methodCall>")


@fuzz
@given(method_names, st.lists(xmlrpc_values, max_size=4))
def test_xmlrpc_requests_decode_to_what_was_encoded(method: str, params: list) -> None:
    assert decode_xmlrpc_request(call_bytes(method, tuple(params))) == (method, tuple(params))


@fuzz
@given(method_names, st.lists(xmlrpc_values, max_size=3), st.lists(st.integers(0, 10**6), max_size=5))
def test_nul_bytes_anywhere_in_a_request_are_dropped(method: str, params: list, where: list[int]) -> None:
    data = bytearray(call_bytes(method, tuple(params)))
    for pos in sorted(where, reverse=True):
        data[min(pos, len(data)) : min(pos, len(data))] = b"\x00"
    assert decode_xmlrpc_request(bytes(data)) == (method, tuple(params))


VALUE_TAGS = sorted(xmlrpc.client.Unmarshaller.dispatch) + ["ex:nil", "x:int", "bogus"]
odd_texts = st.sampled_from(["", " ", "0", "1", "-1", "+1", "2", "1e999", "-1e999", "nan", "inf", "-0", "0x1", "1_0", "١",
                             "9" * 5000, "20240101T00:00:00", "2024-13-45T99:99:99", "AAAA", "====", "A", "true", "x"])


@st.composite
def typed_values(draw: st.DrawFn) -> bytes:
    """``<value><T>text</T></value>`` for every tag the stdlib unmarshaller knows (and a few it does
    not), with text that often does not parse as T."""
    tag = draw(st.sampled_from(VALUE_TAGS))
    text = draw(odd_texts | xml_text).replace("&", "&amp;").replace("<", "&lt;")
    inner = f"<{tag}/>" if draw(st.booleans()) and not text else f"<{tag}>{text}</{tag}>"
    return f"<value>{inner}</value>".encode("utf-8")


def in_call(values: list[bytes]) -> bytes:
    params = b"".join(b"<param>" + v + b"</param>" for v in values)
    return b"<methodCall><methodName>m</methodName><params>" + params + b"</params></methodCall>"


def in_response(value: bytes) -> bytes:
    return b"<methodResponse><params><param>" + value + b"</param></params></methodResponse>"


xmlrpc_garbage = st.one_of(
    st.lists(typed_values(), min_size=1, max_size=3).map(in_call),
    st.binary(max_size=2000),
    st.text(st.sampled_from("<>/ =\"'&;!?[]-abcdefghijklmnopqrstuvwxyz0123456789\x00\n")).map(str.encode),
    st.tuples(method_names, st.lists(xmlrpc_values, max_size=3)).flatmap(lambda mp: mutated(call_bytes(mp[0], tuple(mp[1])))),
    st.tuples(st.integers(0, 3 * MAX_NESTING), st.sampled_from([b"array", b"struct"])).flatmap(
        lambda dt: mutated(nested(*dt))),
)


@fuzz
@given(xmlrpc_garbage)
def test_xmlrpc_request_decoder_raises_only_ros_decode_error(data: bytes) -> None:
    try:
        method, params = decode_xmlrpc_request(data)
    except RosDecodeError as exc:
        assert str(exc)
        return
    assert isinstance(method, str) and method and isinstance(params, tuple)


@fuzz
@given(st.integers(0, 20 * MAX_NESTING), st.sampled_from([b"array", b"struct"]))
def test_nesting_is_accepted_up_to_its_limit_and_refused_beyond(depth: int, tag: bytes) -> None:
    try:
        _, (value,) = decode_xmlrpc_request(nested(depth, tag))
    except RosDecodeError as exc:
        assert depth > MAX_NESTING and "nested deeper" in str(exc)
        return
    assert depth <= MAX_NESTING
    repr(value), xmlrpc.client.dumps((value,), methodresponse=True)  # a decoded value can be shown and sent on


def response_bytes(value: Any) -> bytes:
    return xmlrpc.client.dumps((value,), methodresponse=True, allow_none=True).encode("utf-8")


def fault_bytes(code: int, message: str) -> bytes:
    return xmlrpc.client.dumps(xmlrpc.client.Fault(code, message), methodresponse=True).encode("utf-8")


@fuzz
@given(xmlrpc_values)
def test_xmlrpc_responses_decode_to_what_was_encoded(value: Any) -> None:
    assert decode_xmlrpc_response(response_bytes(value)) == (value,)


@fuzz
@given(st.integers(-(2**31), 2**31 - 1), xml_text)
def test_fault_responses_raise_the_fault_sent(code: int, message: str) -> None:
    try:
        decode_xmlrpc_response(fault_bytes(code, message))
    except xmlrpc.client.Fault as fault:
        assert (fault.faultCode, fault.faultString) == (code, message)
    else:
        raise AssertionError("a fault decoded as a value")


@fuzz
@given(st.one_of(
    st.binary(max_size=2000),
    xmlrpc_values.flatmap(lambda v: mutated(response_bytes(v))),
    st.tuples(st.integers(-5, 5), xml_text).flatmap(lambda cm: mutated(fault_bytes(*cm))),
    typed_values().map(in_response),
    xmlrpc_garbage,
))
def test_xmlrpc_response_decoder_raises_only_ros_decode_error_or_a_fault(data: bytes) -> None:
    try:
        params = decode_xmlrpc_response(data)
    except xmlrpc.client.Fault as fault:
        assert isinstance(fault.faultCode, int) and isinstance(fault.faultString, str)
        return
    except RosDecodeError:
        return
    assert isinstance(params, tuple)


# --- the slave API behind the XML-RPC server ----------------------------------------------------------------

SLAVE_API = ["getBusStats", "getBusInfo", "getMasterUri", "shutdown", "getPid", "getSubscriptions", "getPublications",
             "paramUpdate", "publisherUpdate", "requestTopic"]
protocol_entries = st.lists(st.one_of(
    xmlrpc_values,
    st.lists(xmlrpc_values, max_size=6).map(lambda rest: ["UDPROS", *rest]),
    st.tuples(st.sampled_from(["TCPROS", "UDPROS", "XYZ"]), xmlrpc_values, xmlrpc_values, xmlrpc_values, xmlrpc_values).map(list),
    st.tuples(st.just("UDPROS"), st.binary(max_size=64) | xml_text, st.sampled_from(["127.0.0.1", "", "h"]) | xmlrpc_values,
              st.integers(-5, 70000) | xmlrpc_values, st.integers(-5, 70000) | xmlrpc_values).map(list),
), max_size=3)
known_topics = st.sampled_from(["/pub", "/sub"])
topics = st.one_of(known_topics, known_topics, xml_text, xmlrpc_values)  # half of them topics the node has
uri_lists = st.lists(st.sampled_from(["http://127.0.0.1:9/", "", "x"]) | xmlrpc_values, max_size=3) | xmlrpc_values
callers = xml_text | xmlrpc_values
SLAVE_PARAMS = {
    "publisherUpdate": st.tuples(callers, st.one_of(st.just("/sub"), st.just("/sub"), topics), uri_lists),
    "requestTopic": st.tuples(callers, st.one_of(st.just("/pub"), st.just("/pub"), topics),
                              st.one_of(protocol_entries, protocol_entries, xmlrpc_values)),
    "paramUpdate": st.tuples(callers, xml_text | xmlrpc_values, xmlrpc_values),
    "shutdown": st.tuples(callers, xml_text | xmlrpc_values),
}


def slave_params(method: str) -> st.SearchStrategy[tuple]:
    """Arguments for ``method``: its own arity with well- and ill-typed values, or any list at all."""
    own = SLAVE_PARAMS.get(method, st.tuples(callers))
    return st.one_of(own, own, own, st.lists(xmlrpc_values, max_size=4).map(tuple))


slave_methods = st.sampled_from(["publisherUpdate", "requestTopic"] * 4 + SLAVE_API + ["getParam", "system.multicall"])
slave_calls = slave_methods.flatmap(lambda m: slave_params(m).map(lambda p: call_bytes(m, p)))


def slave_api_node() -> tuple[RosNode, list]:
    """A node that publishes /pub and subscribes /sub, never started: its slave API without sockets.
    The subscription records publisherUpdate instead of dialling the URIs it is given."""
    node = RosNode("/fuzzed", "http://127.0.0.1:9/")
    node.publishers["/pub"] = Publisher(node.endpoint, "/pub", Float64, False)
    updates: list = []
    sub = Subscriber(node.endpoint, "/sub", Float64, lambda m, t: None, False)

    async def record(uris: list[str]) -> None:
        assert isinstance(uris, list) and all(isinstance(u, str) for u in uris)
        updates.append(uris)

    sub.update_publishers = record  # type: ignore[method-assign]
    node.subscribers["/sub"] = sub
    return node, updates


def answer_slave_api(body: bytes) -> None:
    """Dispatch ``body`` on a fresh node's slave API: the answer must be a valid XML-RPC response (a
    fault, or a [code, message, value] triple) and no handler may have failed."""
    async def run() -> None:
        node, _ = slave_api_node()
        answer = await node.xmlrpc.dispatch(body)
        try:
            (reply,) = decode_xmlrpc_response(answer.encode("utf-8"))
        except xmlrpc.client.Fault:
            pass
        else:
            assert isinstance(reply, list) and len(reply) == 3 and reply[0] in (-1, 0, 1)
        assert node.xmlrpc.handler_errors == 0 and node.xmlrpc.internal_errors == 0

    with quiet_driver_logs():
        asyncio.run(run())


@fuzz
@given(slave_calls)
def test_slave_api_answers_calls_with_ill_typed_arguments_without_a_handler_error(body: bytes) -> None:
    answer_slave_api(body)


@fuzz
@given(slave_calls.flatmap(mutated))
def test_slave_api_answers_mutated_requests_without_a_handler_error(body: bytes) -> None:
    answer_slave_api(body)


# --- the client side: reading [code, statusMessage, value] --------------------------------------------------

call_outcomes = st.one_of(
    xmlrpc_values,
    st.tuples(xmlrpc_values, xmlrpc_values, xmlrpc_values).map(list),
    st.tuples(st.sampled_from([1, 0, -1, True, 1.0, "1"]), xmlrpc_values, xmlrpc_values).map(list),
    st.lists(xmlrpc_values, max_size=5).map(tuple),
    st.sampled_from([
        xmlrpc.client.Fault(1, "no"), xmlrpc.client.ProtocolError("h/", 503, "Service Unavailable", {}),
        RosDecodeError("malformed XML-RPC response"), ConnectionRefusedError(111, "refused"), TimeoutError(),
        asyncio.TimeoutError(), OSError("unreachable"),
    ]),
)


def fake_call(outcome: Any):
    async def call(uri: str, method: str, *params: Any, timeout_s: float = 5.0) -> Any:
        if isinstance(outcome, BaseException):
            raise outcome
        return outcome

    return call


@fuzz
@given(call_outcomes)
def test_master_client_returns_the_value_of_a_success_or_raises_master_error(outcome: Any) -> None:
    async def run() -> None:
        client = MasterClient("http://127.0.0.1:9", "/fuzz")
        with mock.patch.object(master_module, "call", fake_call(outcome)):
            try:
                value = await client.lookup_node("/x")
            except MasterError as exc:
                assert str(exc)
                return
        assert isinstance(outcome, (list, tuple)) and len(outcome) == 3 and outcome[0] == 1 and value is outcome[2]

    asyncio.run(run())


@fuzz
@given(call_outcomes)
def test_node_subscribing_takes_only_a_list_of_uris_from_the_master(outcome: Any) -> None:
    async def run() -> None:
        node = RosNode("/fuzz", "http://127.0.0.1:9/")
        dialled: list = []

        async def record(self, uris):
            dialled.append(uris)

        with mock.patch.object(master_module, "call", fake_call(outcome)), mock.patch.object(
                Subscriber, "update_publishers", record):
            try:
                await node.subscriber("/x", Float64, lambda m, t: None)
            except InteraError as exc:
                assert isinstance(exc, MasterError) and str(exc)
                return
        assert dialled == [list(outcome[2])] and all(isinstance(u, str) for u in dialled[0])

    with quiet_driver_logs():
        asyncio.run(run())


# --- TCPROS connection headers and frames ------------------------------------------------------------------

field_keys = st.text(st.characters(codec="utf-8", exclude_characters="=", exclude_categories=("Cs",)), min_size=1, max_size=16)
field_values = st.text(st.characters(codec="utf-8", exclude_categories=("Cs",)), max_size=40)
header_fields = st.dictionaries(field_keys, field_values, max_size=8)


@fuzz
@given(header_fields)
def test_connection_headers_decode_to_what_was_encoded(fields: dict[str, str]) -> None:
    assert decode_header(encode_header(fields)) == fields


@fuzz
@given(st.one_of(st.binary(max_size=600), header_fields.flatmap(lambda f: mutated(encode_header(f)))))
def test_connection_header_decoders_raise_only_ros_decode_error(data: bytes) -> None:
    for decode in (decode_header, decode_header_fields):
        try:
            fields = decode(data)
        except RosDecodeError as exc:
            assert str(exc)
            continue
        assert all(isinstance(k, str) and k and isinstance(v, str) for k, v in fields.items())


@fuzz
@given(st.binary(max_size=8), st.integers(0, 2**32) | st.integers(-2, 2))
def test_header_length_refuses_short_prefixes_and_lengths_over_the_limit(prefix: bytes, limit: int) -> None:
    if -2 <= limit <= 2 and len(prefix) == 4:  # right at the limit, on either side
        limit = max(0, struct.unpack("<I", prefix)[0] + limit)
    try:
        n = header_length(prefix, limit)
    except RosDecodeError:
        assert len(prefix) != 4 or struct.unpack("<I", prefix)[0] > limit
        return
    assert len(prefix) == 4 and n == struct.unpack("<I", prefix)[0] <= limit


@fuzz
@given(st.lists(st.binary(max_size=300), max_size=8), st.lists(st.integers(0, 3000), max_size=40))
def test_frame_reader_gives_the_same_frames_however_the_stream_is_cut(bodies: list[bytes], cuts: list[int]) -> None:
    stream = b"".join(frame(b) for b in bodies)
    reader, got = FrameReader(limit=300), []
    for piece in chunked(stream, cuts):
        got += reader.feed(piece)
    assert got == bodies and reader.pending == 0


@fuzz
@given(st.one_of(st.binary(max_size=3000),
                 st.lists(st.binary(max_size=200), max_size=6).flatmap(lambda bs: mutated(b"".join(frame(b) for b in bs)))),
       st.lists(st.integers(0, 3000), max_size=40))
def test_frame_reader_on_garbage_raises_only_ros_decode_error_and_never_buffers_past_a_frame(data: bytes, cuts: list[int]) -> None:
    reader = FrameReader(limit=256)
    try:
        for piece in chunked(data, cuts):
            for body in reader.feed(piece):
                assert len(body) <= 256
            assert reader.pending < 4 + 256
    except RosDecodeError as exc:
        assert "exceeds the limit" in str(exc)


@fuzz
@given(st.one_of(st.binary(max_size=600), header_fields.flatmap(lambda f: mutated(encode_header(f))),
                 header_fields.map(encode_header)),
       st.lists(st.integers(0, 600), max_size=10))
def test_tcpros_accept_reads_a_header_or_refuses_it_with_a_package_error(data: bytes, cuts: list[int]) -> None:
    """The node's own handshake reader over a stream fed in random chunks, then closed."""
    async def run() -> None:
        reader = asyncio.StreamReader()
        for piece in chunked(data, cuts):
            reader.feed_data(piece)
        reader.feed_eof()
        try:
            fields = await read_connection_header(reader)
        except (RosDecodeError, asyncio.IncompleteReadError):
            return
        (n,) = struct.unpack_from("<I", data)
        assert n <= MAX_HEADER_BYTES and fields == decode_header(data[: 4 + n])

    asyncio.run(run())
