"""The XML-RPC and TCPROS servers bound what a slow, oversized or flooding peer can cost: a deadline
per request and per handshake, a cap on connections, refusal of oversized heads, bodies and headers
before they are buffered, and counters for all of it. Real sockets on 127.0.0.1, small deadlines.

Plus regression tests for peer input that used to break a node (found while fuzzing the wire)."""

from __future__ import annotations

import asyncio
import random
import socket
import struct
import tracemalloc
import xmlrpc.client
from contextlib import asynccontextmanager, suppress
from typing import AsyncIterator

import pytest

from drivers.intera_udp import udpros
from drivers.intera_udp.master import MasterError
from drivers.intera_udp.node import RosNode, ServerLimits
from drivers.intera_udp.ros1_msgs import Float64, JointState
from drivers.intera_udp.tcpros import FrameReader, encode_header, encode_header_fields
from drivers.intera_udp.xmlrpc_http import XmlRpcServer, call
from sim_backend.devices.ros_master import EmulatedRosMaster
from tests.support.waiting import until

HOST = "127.0.0.1"
SHORT = 0.5
"""The deadlines the tests set, seconds."""
MiB = 1 << 20


def ping_body() -> bytes:
    return xmlrpc.client.dumps(("x",), "echo").encode()


def post(body: bytes, *, version: str = "1.1", connection: str | None = None) -> bytes:
    conn = f"Connection: {connection}\r\n" if connection else ""
    return f"POST / HTTP/{version}\r\nContent-Type: text/xml\r\n{conn}Content-Length: {len(body)}\r\n\r\n".encode() + body


@asynccontextmanager
async def echo_server(**kw) -> AsyncIterator[XmlRpcServer]:
    server = XmlRpcServer({"echo": lambda x: x}, HOST, **kw)
    await server.start()
    try:
        yield server
    finally:
        await server.close()


async def read_to_eof(reader: asyncio.StreamReader, timeout_s: float = 5.0) -> bytes:
    """Everything the server sends until it closes; b'' if it reset the connection instead."""
    try:
        return await asyncio.wait_for(reader.read(), timeout_s)
    except ConnectionError:
        return b""


async def drip(writer: asyncio.StreamWriter, closed: asyncio.Task, data: bytes, every_s: float) -> int:
    """Send ``data`` one byte every ``every_s`` seconds until the server closes (``closed`` done) or
    ``data`` runs out; returns how many bytes went out."""
    sent = 0
    for i in range(len(data)):
        if closed.done():
            break
        try:
            writer.write(data[i : i + 1])
            await writer.drain()
        except ConnectionError:
            break
        sent += 1
        await asyncio.sleep(every_s)
    return sent


def close_all(writers: list[asyncio.StreamWriter]) -> None:
    for w in writers:
        w.close()


# --- XML-RPC: time -----------------------------------------------------------------------------------


@pytest.mark.parametrize("part", ["head", "body"])
def test_slowloris_is_cut_off_at_the_request_deadline_while_a_normal_caller_is_served(part: str) -> None:
    async def run() -> None:
        async with echo_server(timeout_s=SHORT, idle_timeout_s=30.0) as server:
            reader, writer = await asyncio.open_connection(HOST, server.port)
            body = b"<methodCall>" + b" " * 400 + b"</methodCall>"
            if part == "head":  # 500 header bytes at 20 ms each would take 10 s, 20 deadlines
                first, slow = b"POST / HTTP/1.1\r\n", b"X-Slow: " + b"a" * 500 + b"\r\n"
            else:
                first, slow = f"POST / HTTP/1.1\r\nContent-Length: {len(body)}\r\n\r\n".encode(), body
            writer.write(first)
            closed = asyncio.create_task(read_to_eof(reader, 30.0))
            dripping = asyncio.create_task(drip(writer, closed, slow, 0.02))
            assert await call(server.uri, "echo", "meanwhile") == "meanwhile"
            sent = await dripping
            reply = await closed
            assert sent < len(slow), "the server let the drip run to its end"
            assert reply == b"" or reply.startswith(b"HTTP/1.1 408 ")
            assert server.timed_out == 1 and server.calls == 1
            writer.close()

    asyncio.run(run())


def test_connection_that_sends_nothing_is_closed_after_the_idle_timeout() -> None:
    async def run() -> None:
        async with echo_server(timeout_s=30.0, idle_timeout_s=SHORT) as server:
            reader, writer = await asyncio.open_connection(HOST, server.port)
            assert await read_to_eof(reader) == b""  # closed by the server, nothing said
            assert server.idle_closed == 1 and server.timed_out == 0 and server.active_connections == 0
            writer.close()

    asyncio.run(run())


def test_keep_alive_connection_serves_pipelined_requests_then_closes_when_idle() -> None:
    async def run() -> None:
        async with echo_server(timeout_s=30.0, idle_timeout_s=SHORT) as server:
            reader, writer = await asyncio.open_connection(HOST, server.port)
            writer.write(post(ping_body()) + post(ping_body()))  # two requests in one write
            await writer.drain()
            replies = await read_to_eof(reader)
            assert replies.count(b"HTTP/1.1 200 OK") == 2 and replies.count(b"<string>x</string>") == 2
            assert server.calls == 2 and server.idle_closed == 1
            writer.close()

    asyncio.run(run())


# --- XML-RPC: connections ------------------------------------------------------------------------------


def test_two_hundred_idle_connections_do_not_stop_a_legitimate_call() -> None:
    async def run() -> None:
        async with echo_server(timeout_s=30.0, idle_timeout_s=30.0) as server:  # default cap: 64
            idle = [await asyncio.open_connection(HOST, server.port) for _ in range(200)]
            await until(lambda: server.evicted_idle + server.active_connections == 200, what="all 200 accepted")
            assert server.active_connections == server.max_connections == 64
            assert server.evicted_idle == 200 - 64 and server.refused_connections == 0
            assert await call(server.uri, "echo", "through") == "through"
            assert server.evicted_idle == 200 - 64 + 1  # the caller took the longest-waiting slot
            close_all([w for _, w in idle])

    asyncio.run(run())


def test_connections_in_the_middle_of_requests_are_not_evicted_and_newcomers_are_refused() -> None:
    async def run() -> None:
        async with echo_server(timeout_s=SHORT, idle_timeout_s=30.0, max_connections=8) as server:
            busy = []
            for k in range(1, 9):
                r, w = await asyncio.open_connection(HOST, server.port)
                w.write(b"POST / HTTP/1.1\r\n")  # a head begun, never finished
                busy.append((r, w))
                await until(lambda: server.active_connections == k and server.idle_connections == 0, what=f"{k} busy")
            extra = [await asyncio.open_connection(HOST, server.port) for _ in range(12)]
            await until(lambda: server.refused_connections == 12, what="12 refusals")
            assert b"503" in await read_to_eof(extra[0][0])
            assert server.evicted_idle == 0
            for attempt in range(200):  # the slots come free at the request deadline
                try:
                    assert await call(server.uri, "echo", "later") == "later"
                    break
                except (xmlrpc.client.ProtocolError, ConnectionError):
                    await asyncio.sleep(0.05)
            else:
                raise AssertionError("no slot came free after the request deadline")
            await until(lambda: server.timed_out == 8, what="all eight begun heads to time out")
            close_all([w for _, w in busy + extra])

    asyncio.run(run())


def test_closing_the_server_closes_its_open_connections() -> None:
    async def run() -> None:
        server = XmlRpcServer({}, HOST, idle_timeout_s=30.0)
        await server.start()
        reader, writer = await asyncio.open_connection(HOST, server.port)
        await until(lambda: server.active_connections == 1)
        await server.close()
        assert await read_to_eof(reader) == b""
        await until(lambda: server.active_connections == 0)
        writer.close()

    asyncio.run(run())


# --- XML-RPC: size ---------------------------------------------------------------------------------------


def _send_then_read(port: int, data: bytes | memoryview) -> bytes:
    """A blocking client (run in a thread): send ``data`` (the server may stop taking it), then read
    whatever answer arrives before the server closes."""
    with socket.create_connection((HOST, port), timeout=5) as s:
        with suppress(OSError):
            s.sendall(data)
        out = b""
        with suppress(OSError):
            while chunk := s.recv(65536):
                out += chunk
        return out


async def _peak_while(coro) -> tuple[object, int]:
    """The result of ``coro`` and the peak of memory allocated meanwhile (bytes)."""
    tracemalloc.start()
    try:
        tracemalloc.reset_peak()
        base = tracemalloc.get_traced_memory()[0]
        result = await coro
        peak = tracemalloc.get_traced_memory()[1] - base
    finally:
        tracemalloc.stop()
    return result, peak


def test_oversized_content_length_is_answered_before_any_body_is_read() -> None:
    async def run() -> None:
        async with echo_server() as server:
            reader, writer = await asyncio.open_connection(HOST, server.port)
            writer.write(b"POST / HTTP/1.1\r\nContent-Length: 1000000000000\r\n\r\n")  # 1 TB announced, none sent
            reply = await read_to_eof(reader)
            assert reply.startswith(b"HTTP/1.1 400 ") and b"exceeds the limit of 1048576 bytes" in reply
            assert server.too_large == 1 and server.bad_requests == 1
            writer.close()
            body = bytes(4 * MiB)  # and a peer that sends its huge body anyway costs no memory
            reply, peak = await _peak_while(asyncio.to_thread(
                _send_then_read, server.port, b"POST / HTTP/1.1\r\nContent-Length: 4194304\r\n\r\n" + body))
            assert server.too_large == 2
            assert peak < MiB, f"{peak} bytes allocated while a refused 4 MiB body arrived"

    asyncio.run(run())


@pytest.mark.parametrize(
    "head",
    [
        b"POST / HTTP/1.1\r\nX-Huge: " + b"a" * (8 * MiB),  # one header line that never ends
        b"POST / HTTP/1.1\r\n" + b"X-Many: 1\r\n" * 200 + b"\r\n",  # too many header lines
        b"\r\n" * (4 * MiB),  # blank lines forever
    ],
    ids=["huge_line", "many_lines", "blank_lines"],
)
def test_oversized_request_head_is_refused_431_without_buffering_it(head: bytes) -> None:
    async def run() -> None:
        async with echo_server() as server:
            reply, peak = await _peak_while(asyncio.to_thread(_send_then_read, server.port, memoryview(head)))
            assert reply == b"" or reply.startswith(b"HTTP/1.1 431 ")
            assert server.too_large == 1 and server.bad_requests == 1
            assert peak < MiB, f"{peak} bytes allocated for a refused head"
            assert await call(server.uri, "echo", 1) == 1

    asyncio.run(run())


@pytest.mark.parametrize(
    ("request_bytes", "status"),
    [
        (b"GET / HTTP/1.1\r\n\r\n", b"405"),
        (b"POST / HTTP/1.1\r\n\r\n", b"411"),
        (b"POST / HTTP/1.1\r\nTransfer-Encoding: chunked\r\n\r\n5\r\nhello\r\n0\r\n\r\n", b"501"),
        (b"POST / HTTP/2.0\r\nContent-Length: 0\r\n\r\n", b"505"),
        (b"POST / HTTP/1.1\r\nContent-Length: 1_0\r\n\r\n", b"400"),
        (b"POST / HTTP/1.1\r\nContent-Length: 3\r\nContent-Length: 4\r\n\r\nabcd", b"400"),
    ],
    ids=["get", "no_length", "chunked", "http2", "underscore_length", "two_lengths"],
)
def test_requests_an_xmlrpc_server_cannot_serve_are_answered_with_their_status(request_bytes: bytes, status: bytes) -> None:
    async def run() -> None:
        async with echo_server() as server:
            reply = await asyncio.to_thread(_send_then_read, server.port, request_bytes)
            assert reply.startswith(b"HTTP/1.1 " + status + b" "), reply[:80]
            assert server.bad_requests == 1 and server.calls == 0

    asyncio.run(run())


def test_xmlrpc_with_a_dtd_is_refused_before_any_entity_is_expanded() -> None:
    # 1.3 kB that expat would expand to 1 MB (below its own amplification guard, which starts at 8 MiB)
    bomb = (b'<?xml version="1.0"?><!DOCTYPE m [<!ENTITY a "' + b"x" * 1000 + b'">'
            + b"".join(b'<!ENTITY %c "%s">' % (98 + i, b"&%c;" % (97 + i) * 10) for i in range(3))
            + b"]><methodCall><methodName>echo</methodName><params><param><value>&d;</value></param></params></methodCall>")
    async def run() -> None:
        async with echo_server() as server:
            reply = await asyncio.to_thread(_send_then_read, server.port, post(bomb, version="1.0"))
            assert b"200 OK" in reply and b"document type declaration is refused" in reply
            assert b"xxxxxxxxxx" not in reply
            assert server.bad_requests == 1 and server.calls == 0

    asyncio.run(run())


# --- TCPROS accept -------------------------------------------------------------------------------------------


LIMITS = ServerLimits(tcpros_handshake_timeout_s=SHORT, xmlrpc_request_timeout_s=SHORT, xmlrpc_idle_timeout_s=SHORT)


def sub_header(topic: str, md5: str = "*") -> bytes:
    return encode_header({"callerid": "/raw", "topic": topic, "md5sum": md5, "type": "*"})


async def expect_message(node_uri_master: str, topic: str, pub, value: float) -> None:
    """A real subscriber node gets ``value`` published on ``topic``."""
    got: list[float] = []
    async with RosNode("/witness", node_uri_master) as other:
        await other.subscriber(topic, Float64, lambda m, t: got.append(m.data))
        await until(lambda: pub.subscriber_count >= 1, what="the witness to connect")
        await until(lambda: (pub.publish(Float64(value)), value in got)[1], what=f"{value} to arrive")


def test_tcpros_handshake_dripped_a_byte_at_a_time_is_cut_off_at_the_deadline() -> None:
    async def run() -> None:
        async with EmulatedRosMaster(port=0) as master, RosNode("/pub", master.uri, limits=LIMITS) as node:
            pub = await node.publisher("/t", Float64)
            reader, writer = await asyncio.open_connection(HOST, node.tcp_port)
            header = sub_header("/t")
            closed = asyncio.create_task(read_to_eof(reader, 30.0))
            dripping = asyncio.create_task(drip(writer, closed, header, 0.02))  # ~100 bytes: 2 s at 20 ms
            await expect_message(master.uri, "/t", pub, 2.5)  # served meanwhile
            sent = await dripping
            await closed
            assert sent < len(header), "the handshake drip ran to its end"
            assert node.handshake_timeouts == 1 and node.bad_connections == 1
            writer.close()

    asyncio.run(run())


def test_tcpros_connections_over_the_cap_are_refused_and_counted_and_subscribers_get_through_later() -> None:
    limits = ServerLimits(tcpros_max_connections=4, tcpros_handshake_timeout_s=SHORT)
    async def run() -> None:
        async with EmulatedRosMaster(port=0) as master, RosNode("/pub", master.uri, limits=limits) as node:
            pub = await node.publisher("/t", Float64)
            silent = [await asyncio.open_connection(HOST, node.tcp_port) for _ in range(10)]
            await until(lambda: node.refused_connections == 6, what="6 refusals")
            assert node.stats()["tcpros"]["active_connections"] == 4
            await expect_message(master.uri, "/t", pub, 3.5)  # once the silent four time out
            assert node.handshake_timeouts == 4
            close_all([w for _, w in silent])

    asyncio.run(run())


def test_huge_tcpros_header_length_is_refused_before_anything_is_buffered() -> None:
    async def run() -> None:
        async with EmulatedRosMaster(port=0) as master, RosNode("/pub", master.uri, limits=LIMITS) as node:
            pub = await node.publisher("/t", Float64)
            claim = struct.pack("<I", 2**31) + bytes(4 * MiB)  # 2 GiB announced, 4 MiB sent
            _, peak = await _peak_while(asyncio.to_thread(_send_then_read, node.tcp_port, memoryview(claim)))
            assert node.bad_connections == 1 and node.handshake_timeouts == 0
            assert peak < MiB, f"{peak} bytes allocated for a refused header"
            await expect_message(master.uri, "/t", pub, 4.5)

    asyncio.run(run())


def _recv_frame(s: socket.socket, frames: FrameReader, got: list[bytes]) -> bytes:
    while not got:
        chunk = s.recv(65536)
        assert chunk, "the publisher closed the link"
        got += frames.feed(chunk)
    return got.pop(0)


def _flood_after_handshake(port: int, topic: str, junk: memoryview) -> bytes:
    """A raw subscriber: handshake, then send ``junk``, then read one message frame."""
    with socket.create_connection((HOST, port), timeout=10) as s:
        s.sendall(sub_header(topic))
        frames, got = FrameReader(limit=1 << 16), []
        assert "error" not in _recv_frame(s, frames, got).decode("latin-1")  # the publisher's header
        s.sendall(junk)
        return _recv_frame(s, frames, got)


def test_bytes_a_subscriber_sends_after_its_handshake_are_dropped_not_accumulated() -> None:
    async def run() -> None:
        async with EmulatedRosMaster(port=0) as master, RosNode("/pub", master.uri, limits=LIMITS) as node:
            pub = await node.publisher("/t", Float64)
            junk = memoryview(bytes(16 * MiB))
            flooding = asyncio.to_thread(_flood_after_handshake, node.tcp_port, "/t", junk)
            async def publish_after_the_flood() -> bytes:
                task = asyncio.ensure_future(flooding)
                await until(lambda: pub.ignored_bytes == len(junk), what="the flood to be read")
                pub.publish(Float64(7.0))
                return await task
            body, peak = await _peak_while(publish_after_the_flood())
            assert Float64.decode(body).data == 7.0
            assert peak < 2 * MiB, f"{peak} bytes allocated while a subscriber sent 16 MiB"

    asyncio.run(run())


def test_flood_of_garbage_connections_leaves_the_node_serving() -> None:
    async def run() -> None:
        async with EmulatedRosMaster(port=0) as master, RosNode("/pub", master.uri, limits=LIMITS) as node:
            pub = await node.publisher("/t", Float64)
            rng = random.Random(7)
            for i in range(300):
                port = node.tcp_port if i % 2 else node.xmlrpc.port
                _, w = await asyncio.open_connection(HOST, port)
                w.write(rng.randbytes(rng.randrange(0, 3000)))
                with suppress(ConnectionError):
                    await w.drain()
                w.close()
            await until(lambda: node.stats()["tcpros"]["active_connections"] == 0 and node.xmlrpc.active_connections == 0,
                        what="the garbage connections to be closed")
            assert node.bad_connections > 0 and node.xmlrpc.bad_requests > 0
            assert node.xmlrpc.internal_errors == 0 and node.xmlrpc.handler_errors == 0
            code, _, pid = await call(node.uri, "getPid", "/probe")
            assert code == 1 and pid > 0
            await expect_message(master.uri, "/t", pub, 5.5)

    asyncio.run(run())


# --- peer input that used to break a node (regressions) -------------------------------------------------


@pytest.mark.parametrize(
    ("port", "max_datagram"),
    [(70000, 1500), (-1, 1500), ("http", 1500), (40000, 5), (40000, -3), (40000, 10**9), (40000, "1500")],
)
def test_udpros_request_with_an_impossible_port_or_datagram_size_is_refused_and_others_keep_receiving(port, max_datagram) -> None:
    # A port of 70000 once got a UDPROS link; the first publish then raised OverflowError inside
    # sendto, which closed the node's UDP socket for every subscriber. A max_datagram_size of 5 made
    # every publish raise RosDecodeError.
    async def run() -> None:
        async with EmulatedRosMaster(port=0) as master, RosNode("/pub", master.uri) as node:
            pub = await node.publisher("/js", JointState)
            header = xmlrpc.client.Binary(encode_header_fields({"callerid": "/evil", "topic": "/js", "md5sum": "*", "type": "*"}))
            code, status, _ = await call(node.uri, "requestTopic", "/evil", "/js",
                                         [["UDPROS", header, HOST, port, max_datagram]])
            assert code == 0 and pub.refused == 1 and pub.subscriber_count == 0
            got = []
            async with RosNode("/sub", master.uri) as other:
                sub = await other.subscriber("/js", JointState, lambda m, t: got.append(m), prefer_udp=True)
                await until(lambda: sub.stats.transport == "UDPROS")
                await until(lambda: (pub.publish(JointState(name=["a"], position=[1.0])), got)[1], what="a joint state")

    asyncio.run(run())


def test_udpros_subscriber_whose_datagram_size_cannot_carry_a_message_loses_it_alone() -> None:
    async def run() -> None:
        async with EmulatedRosMaster(port=0) as master, RosNode("/pub", master.uri) as node:
            pub = await node.publisher("/js", JointState)
            header = xmlrpc.client.Binary(encode_header_fields({"callerid": "/small", "topic": "/js", "md5sum": "*", "type": "*"}))
            code, _, _ = await call(node.uri, "requestTopic", "/small", "/js", [["UDPROS", header, HOST, 9, 64]])
            assert code == 1
            big = JointState(name=["j"] * 20000, position=[0.0] * 20000)  # > 1024 datagrams of 56 bytes
            assert len(udpros.split_message(big.encode(), 1, 1, 1500)) <= udpros.MAX_BLOCKS
            pub.publish(big)  # used to raise RosDecodeError out of publish()
            assert pub.dropped == 1 and pub.messages_sent == 1

    asyncio.run(run())


def test_slave_api_calls_with_wrong_argument_types_are_answered_as_errors() -> None:
    async def run() -> None:
        async with EmulatedRosMaster(port=0) as master, RosNode("/n", master.uri) as node:
            sub = await node.subscriber("/x", Float64, lambda m, t: None)
            # a string where the list of URIs belongs once became one link attempt per character
            code, status, _ = await call(node.uri, "publisherUpdate", "/m", "/x", "http://a:1/")
            assert code == -1 and "list of publisher URIs" in status and sub.connected_publishers() == []
            assert sub.followed_publishers == []
            code, _, _ = await call(node.uri, "requestTopic", "/m", "/x", "TCPROS")
            assert code == -1
            code, _, _ = await call(node.uri, "requestTopic", "/m", 5, [["TCPROS"]])
            assert code == -1
            assert node.xmlrpc.handler_errors == 0

    asyncio.run(run())


def test_master_answering_registersubscriber_with_no_uri_list_raises_master_error() -> None:
    async def run() -> None:
        fake = XmlRpcServer({"registerSubscriber": lambda *a: [1, "", "http://not-a-list:1/"]}, HOST)
        await fake.start()
        try:
            node = RosNode("/n", fake.uri)
            await node.start()
            try:
                with pytest.raises(MasterError, match="list of publisher URIs"):
                    await node.subscriber("/x", Float64, lambda m, t: None)
            finally:
                node.subscribers.clear()  # nothing to unregister at a fake master
                await node.close()
        finally:
            await fake.close()

    asyncio.run(run())


def test_deeply_nested_xmlrpc_value_is_refused_and_the_server_keeps_serving() -> None:
    # 5000 nested arrays decoded fine, but echoing them back (xmlrpc.client.dumps recurses) raised
    # RecursionError out of the dispatcher: no answer, an internal error, a traceback per request.
    depth = 5000
    value = b"<value><array><data>" * depth + b"<value><int>1</int></value>" + b"</data></array></value>" * depth
    body = b"<methodCall><methodName>echo</methodName><params><param>" + value + b"</param></params></methodCall>"
    async def run() -> None:
        async with echo_server() as server:
            reply = await asyncio.to_thread(_send_then_read, server.port, post(body, version="1.0"))
            assert b"200 OK" in reply and b"nested deeper than 100" in reply
            assert server.internal_errors == 0 and server.bad_requests == 1
            assert await call(server.uri, "echo", [[[1]]]) == [[[1]]]

    asyncio.run(run())
