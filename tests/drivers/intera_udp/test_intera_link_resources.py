"""What a ROS link costs the node on the command path, and what it does when the process runs short
(drivers/intera_udp/publisher.py, node.py), on loopback with real nodes and sockets:

* a UDPROS subscriber that advertises a host name is looked up once, when its requestTopic is answered,
  and every datagram goes to the resolved address: no resolver on the send path (under the publisher's
  lock, where a slow resolver would stall each command); a failed send has the name looked up again,
  once, and the link recovers; a host the node's socket cannot reach is refused, and the subscriber
  falls back to TCPROS;
* a TCPROS subscriber that arrives when the process is out of file descriptors (``os.dup`` fails) is
  refused with an error header, counted as a bad connection and said in the log, and the node goes on
  serving its other links and takes new ones once descriptors are free;
* the node's own UDP socket only sends: no reader on the event loop, a minimal receive buffer, closed
  with the node.
"""

from __future__ import annotations

import asyncio
import ipaddress
import logging
import os
import resource
import socket
import subprocess
import sys
from pathlib import Path

import pytest

from drivers.intera_udp.node import RosNode
from drivers.intera_udp.ros1_msgs import Header, JointState, String
from drivers.intera_udp.tcpros import FrameReader, decode_header_fields, encode_header
from sim_backend.devices.ros_master import EmulatedRosMaster
from tests.support.waiting import until

ROOT = Path(__file__).resolve().parents[3]
"""The checkout, where the case's module is imported from."""

NAME = "localhost"
"""A host name that resolves without the network (/etc/hosts)."""


@pytest.fixture
def lookups(monkeypatch) -> list[str]:
    """Every resolver lookup of :data:`NAME` made in this process (socket.getaddrinfo, which asyncio's
    loop.getaddrinfo calls too), counted around the real resolver."""
    seen: list[str] = []
    real = socket.getaddrinfo

    def counting(host, *args, **kwargs):
        if host == NAME:
            seen.append(host)
        return real(host, *args, **kwargs)

    monkeypatch.setattr(socket, "getaddrinfo", counting)
    return seen


def _record_sends(node: RosNode) -> list[tuple]:
    """The addresses the node's UDPROS sends go to, recorded around the real send."""
    sent: list[tuple] = []
    real = node.endpoint.send_udp

    def recording(datagrams, addr):
        sent.append(addr)
        return real(datagrams, addr)

    node.endpoint.send_udp = recording  # type: ignore[method-assign]
    return sent


def _numeric(addr: tuple) -> bool:
    try:
        ipaddress.ip_address(addr[0])
        return True
    except ValueError:
        return False


def test_a_udpros_subscriber_that_advertises_a_name_is_looked_up_once_and_sent_to_at_its_address(lookups) -> None:
    async def run() -> None:
        async with EmulatedRosMaster(port=0) as master, RosNode("/pub", master.uri) as node:
            pub = await node.publisher("/js", JointState)
            sent = _record_sends(node)
            got: list[int] = []
            async with RosNode("/sub", master.uri, advertise_host=NAME, bind_host="127.0.0.1") as other:
                sub = await other.subscriber("/js", JointState, lambda m, t: got.append(m.header.seq), prefer_udp=True)
                await until(lambda: sub.stats.transport == "UDPROS" and pub.subscriber_count == 1)
                assert len(lookups) == 1 and pub.udp_lookups == 1  # when requestTopic was answered
                link = pub.udp_links[0]
                assert link.addr[0] == NAME and ipaddress.ip_address(link.target[0]).is_loopback
                for seq in range(1, 201):
                    pub.publish(JointState(Header(seq), ["a"], [0.0]))
                    await asyncio.sleep(0)
                await until(lambda: len(got) == 200, 5, "every message")
                assert got == list(range(1, 201))
                assert len(lookups) == 1 and pub.udp_lookups == 1, "a send looked the name up"
                assert len(sent) == 200 and all(_numeric(a) for a in sent), "a send was given a name to resolve"

    asyncio.run(run())


def test_a_failed_udpros_send_has_the_name_looked_up_again_once_and_the_link_recovers(monkeypatch) -> None:
    lookups: list[str] = []
    real = socket.getaddrinfo

    def stale_first(host, port, *args, **kwargs):
        """A stale first answer: the name used to point elsewhere. The node's socket is bound to
        loopback, so a send there fails at once (EINVAL) and nothing leaves the host."""
        if host != NAME:
            return real(host, port, *args, **kwargs)
        lookups.append(host)
        answer = real(host, port, *args, **kwargs)
        if len(lookups) == 1:
            answer = [(*info[:4], ("10.255.255.1", info[4][1])) for info in answer]
        return answer

    monkeypatch.setattr(socket, "getaddrinfo", stale_first)

    async def run() -> None:
        async with EmulatedRosMaster(port=0) as master, RosNode("/pub", master.uri) as node:
            pub = await node.publisher("/js", JointState)
            got: list[int] = []
            async with RosNode("/sub", master.uri, advertise_host=NAME, bind_host="127.0.0.1") as other:
                sub = await other.subscriber("/js", JointState, lambda m, t: got.append(m.header.seq), prefer_udp=True)
                await until(lambda: sub.stats.transport == "UDPROS" and pub.subscriber_count == 1)
                link = pub.udp_links[0]
                assert link.target[0] == "10.255.255.1"  # what the stale answer said
                good = real(NAME, link.addr[1], socket.AF_INET, socket.SOCK_DGRAM)[0][4]
                seq = 0
                while not got and seq < 1000:
                    seq += 1
                    pub.publish(JointState(Header(seq), ["a"], [0.0]))
                    await asyncio.sleep(0.005)
                assert got, "the link did not recover"
                assert link.target == good and pub.dropped >= 1
                assert len(lookups) == 2 and pub.udp_lookups == 2, "one lookup for all the failed sends"

    asyncio.run(run())


def test_a_udpros_host_the_nodes_socket_cannot_reach_is_refused_and_the_subscriber_falls_back_to_tcpros() -> None:
    async def run() -> None:
        async with EmulatedRosMaster(port=0) as master, RosNode("/pub", master.uri) as node:
            pub = await node.publisher("/js", JointState)
            got: list[int] = []
            # An IPv6 address for an IPv4 socket: no lookup, no send possible, so no UDPROS link.
            async with RosNode("/sub", master.uri, advertise_host="::1", bind_host="127.0.0.1") as other:
                sub = await other.subscriber("/js", JointState, lambda m, t: got.append(m.header.seq), prefer_udp=True)
                await until(lambda: sub.stats.transport == "TCPROS" and pub.subscriber_count == 1)
                assert pub.refused == 1 and pub.udp_links == ()
                await until(lambda: (pub.publish(JointState(Header(1), ["a"], [0.0])), got)[1], 5, "a message over TCPROS")

    asyncio.run(run())


# --- out of file descriptors -----------------------------------------------------------------------------


def _open_fds() -> set[int]:
    """This process's open descriptors (not the one the listing itself used)."""
    fds = set()
    for name in os.listdir("/proc/self/fd"):
        try:
            os.fstat(int(name))
            fds.add(int(name))
        except OSError:
            pass
    return fds


def _limit_leaving_one_free() -> int:
    """An RLIMIT_NOFILE soft limit under which exactly one descriptor can still be opened: just above
    the lowest free one (descriptors are handed out lowest first)."""
    used = _open_fds()
    lowest_free = min(set(range(max(used) + 2)) - used)
    return lowest_free + 1


async def _raw_subscribe(sock: socket.socket, port: int, topic: str) -> list[bytes]:
    """A TCPROS subscriber on an already made socket (connecting needs no new descriptor): its header
    sent, what comes back until the publisher closes (frames, the header first)."""
    loop = asyncio.get_running_loop()
    await loop.sock_connect(sock, ("127.0.0.1", port))
    await loop.sock_sendall(sock, encode_header({"callerid": "/late", "topic": topic, "md5sum": "*", "type": "*"}))
    reader, frames = FrameReader(), []
    while chunk := await asyncio.wait_for(loop.sock_recv(sock, 65536), 5.0):
        frames += reader.feed(chunk)
    return frames


def refused_for_want_of_a_descriptor() -> None:
    """The case of the test below, asserted here, in a process of its own: a TCPROS subscriber that
    arrives when one descriptor is left (the accept takes it, the publisher's ``os.dup`` finds none)."""
    logged: list[str] = []
    handler = logging.Handler(logging.ERROR)
    handler.emit = lambda record: logged.append(record.getMessage())  # type: ignore[method-assign]
    logging.getLogger("drivers.intera_udp.publisher").addHandler(handler)

    async def run() -> None:
        async with EmulatedRosMaster(port=0) as master, RosNode("/pub", master.uri) as node:
            pub = await node.publisher("/chatter", String)
            got: list[str] = []
            async with RosNode("/sub", master.uri) as other:
                sub = await other.subscriber("/chatter", String, lambda m, t: got.append(m.data))
                await until(lambda: sub.stats.transport == "TCPROS" and pub.subscriber_count == 1)
                late = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
                late.setblocking(False)
                soft, hard = resource.getrlimit(resource.RLIMIT_NOFILE)
                try:
                    resource.setrlimit(resource.RLIMIT_NOFILE, (_limit_leaving_one_free(), hard))
                    frames = await _raw_subscribe(late, node.tcp_port, "/chatter")
                finally:
                    resource.setrlimit(resource.RLIMIT_NOFILE, (soft, hard))
                    late.close()
                answer = decode_header_fields(frames[0])
                assert "out of file descriptors" in answer["error"] and len(frames) == 1
                assert node.bad_connections == 1 and pub.dup_failures == 1 and pub.subscriber_count == 1
                assert any("could not be duplicated" in m and "ulimit -n" in m for m in logged), logged
                # The first link was served throughout, and a new one is taken once descriptors are free.
                pub.publish(String("after"))
                await until(lambda: "after" in got, 5, "the other link's message")
                async with RosNode("/sub2", master.uri) as third:
                    more: list[str] = []
                    sub2 = await third.subscriber("/chatter", String, lambda m, t: more.append(m.data))
                    await until(lambda: sub2.stats.transport == "TCPROS" and pub.subscriber_count == 2)
                    pub.publish(String("both"))
                    await until(lambda: "both" in more and "both" in got, 5, "both links' messages")

    asyncio.run(run())


def test_a_subscriber_refused_for_want_of_a_file_descriptor_is_counted_and_the_other_links_go_on() -> None:
    # The descriptor limit is the whole process's. In a test worker, threads left by earlier tests (a
    # Zenoh session's runtime, say) can open a descriptor between the count and the accept; the accept
    # then fails instead of the dup, asyncio pauses the listener, and the subscriber hears nothing (a
    # CI run saw that). A fresh interpreter has only this test's event loop.
    code = f"import {__name__} as case; case.refused_for_want_of_a_descriptor()"
    done = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert done.returncode == 0, done.stderr[-4000:]


# --- the node's own UDP socket ---------------------------------------------------------------------------


def test_the_nodes_udp_socket_only_sends_has_no_reader_and_closes_with_the_node() -> None:
    async def run() -> None:
        async with EmulatedRosMaster(port=0) as master:
            node = RosNode("/pub", master.uri)
            await node.start()
            sock = node.endpoint.udp_socket
            assert sock is not None and not hasattr(node, "_udp")
            assert not asyncio.get_running_loop().remove_reader(sock.fileno()), "something reads the node's UDP socket"
            assert sock.getsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF) <= 8192  # the kernel's minimum, doubled
            with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as stray:  # nobody should send here; harmless
                for _ in range(100):
                    stray.sendto(b"x" * 1000, ("127.0.0.1", node.udp_port))
            pub = await node.publisher("/js", JointState)
            got: list[int] = []
            async with RosNode("/sub", master.uri) as other:
                sub = await other.subscriber("/js", JointState, lambda m, t: got.append(m.header.seq), prefer_udp=True)
                await until(lambda: sub.stats.transport == "UDPROS" and pub.subscriber_count == 1)
                await until(lambda: (pub.publish(JointState(Header(1), ["a"], [0.0])), got)[1], 5, "a UDPROS message")
            port = node.udp_port
            await node.close()
            assert node.udp_family is None and sock.fileno() == -1
            with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as again:
                again.bind(("127.0.0.1", port))

    asyncio.run(run())
