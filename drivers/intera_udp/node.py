"""A ROS 1 node in pure Python (asyncio): slave API, TCPROS and UDPROS publishers and subscribers.

::

    node = RosNode("/cotrans_bridge", "http://robot:11311", advertise_host="192.168.1.10")
    await node.start()
    pub = await node.publisher("/robot/limb/right/joint_command", JointCommand)
    sub = await node.subscriber("/robot/joint_states", JointState, on_message, prefer_udp=True)
    ...
    await node.close()          # unregisters everything

``advertise_host`` is the address the robot must use to reach us (the classic ROS_IP failure:
advertise something the robot can route to). The node serves the slave API (requestTopic,
publisherUpdate, getBusInfo, getBusStats, getPid, getMasterUri, shutdown, getPublications,
getSubscriptions, paramUpdate) on an XML-RPC server of its own.
"""

from __future__ import annotations

import asyncio
import logging
import os
import socket
from dataclasses import dataclass
from typing import Any

from drivers.intera_udp.endpoint import NodeEndpoint
from drivers.intera_udp.errors import InteraError, RosDecodeError, short_repr
from drivers.intera_udp.master import MasterClient, MasterError
from drivers.intera_udp.publisher import Publisher
from drivers.intera_udp.ros1_msgs import Message
from drivers.intera_udp.sockets import bind_udp
from drivers.intera_udp.subscriber import MessageCallback, Subscriber, Tap
from drivers.intera_udp.tcpros import MAX_HEADER_BYTES, decode_header_fields, encode_header, header_length
from drivers.intera_udp.xmlrpc_http import XmlRpcServer

log = logging.getLogger(__name__)


async def read_connection_header(reader: asyncio.StreamReader) -> dict[str, str]:
    """A TCPROS subscriber's connection header from ``reader``: its length is checked against
    :data:`~drivers.intera_udp.tcpros.MAX_HEADER_BYTES` before its bytes are read, and nothing after
    the header is read. Raises RosDecodeError (too long, malformed) or asyncio.IncompleteReadError."""
    n = header_length(await reader.readexactly(4), MAX_HEADER_BYTES)
    return decode_header_fields(await reader.readexactly(n))


@dataclass(frozen=True)
class ServerLimits:
    """What a peer may cost this node's two servers, the slave API (XML-RPC) and TCPROS accept.

    Attributes:
        xmlrpc_max_connections: slave API connections at once; more are refused at once.
        xmlrpc_request_timeout_s: deadline from a request's first byte to its last body byte, seconds.
        xmlrpc_idle_timeout_s: how long a slave API connection may wait for a request, seconds.
        tcpros_max_connections: incoming TCPROS connections at once (handshaking or subscribed);
            more are closed at once.
        tcpros_handshake_timeout_s: deadline for a subscriber's whole connection header and for
            writing our answer (and a latched message) to it, seconds.
    """

    xmlrpc_max_connections: int = 64
    xmlrpc_request_timeout_s: float = 10.0
    xmlrpc_idle_timeout_s: float = 10.0
    tcpros_max_connections: int = 128
    tcpros_handshake_timeout_s: float = 5.0


def _uri_list(value: object) -> list[str] | None:
    """``value`` if it is a list of strings (publisher URIs), else None."""
    if isinstance(value, (list, tuple)) and all(isinstance(v, str) for v in value):
        return list(value)
    return None


class RosNode:
    """One ROS 1 node.

    Args:
        name: the node name (caller_id), e.g. ``/cotrans_bridge``.
        master_uri: the master's XML-RPC URI.
        advertise_host: the address peers use to reach this node (XML-RPC, TCPROS, UDPROS).
        bind_host: the address to listen on (default: ``advertise_host``).
        limits: bounds on connections and timeouts of the node's servers (:class:`ServerLimits`).

    Counters of incoming TCPROS connections: ``bad_connections`` (handshakes that failed: garbage,
    an absurd length, the peer left, the deadline passed, or a link the publisher could not take for
    want of a file descriptor, :class:`~drivers.intera_udp.publisher.LinkRefused`), ``handshake_timeouts`` (of those, the
    deadline), ``refused_connections`` (over the cap). The slave API server counts its own; see
    :meth:`stats`.
    """

    def __init__(self, name: str, master_uri: str, advertise_host: str = "127.0.0.1", bind_host: str | None = None,
                 limits: ServerLimits | None = None) -> None:
        self.endpoint = NodeEndpoint(name, advertise_host, bind_host)
        """Its name, its addresses and its UDPROS send socket: all its publishers and subscribers get of it."""
        self.master_uri = master_uri
        self.master = MasterClient(master_uri, self.name)
        self.publishers: dict[str, Publisher] = {}
        self.subscribers: dict[str, Subscriber] = {}
        self.limits = limits or ServerLimits()
        self.bad_connections = 0
        self.handshake_timeouts = 0
        self.refused_connections = 0
        self.shutdown_requested: str | None = None
        self._xmlrpc = XmlRpcServer(
            self._slave_api(), self.bind_host, timeout_s=self.limits.xmlrpc_request_timeout_s,
            idle_timeout_s=self.limits.xmlrpc_idle_timeout_s, max_connections=self.limits.xmlrpc_max_connections,
        )
        self._tcp_open: set[asyncio.StreamWriter] = set()
        self._tcp: asyncio.base_events.Server | None = None
        self.tcp_port = 0

    @property
    def name(self) -> str:
        """The node's name (caller_id), with its leading slash."""
        return self.endpoint.name

    @property
    def advertise_host(self) -> str:
        """The address peers reach this node at (ROS_IP)."""
        return self.endpoint.advertise_host

    @property
    def bind_host(self) -> str:
        """The address the node's sockets listen on."""
        return self.endpoint.bind_host

    @property
    def udp_port(self) -> int:
        """The UDPROS publishers' send socket's port (0 before :meth:`start`)."""
        return self.endpoint.udp_port

    @property
    def udp_family(self) -> int | None:
        """The address family of the node's UDPROS socket, or None before :meth:`start` and after
        :meth:`close` (:attr:`NodeEndpoint.udp_family`)."""
        return self.endpoint.udp_family

    @property
    def uri(self) -> str:
        """This node's slave API URI, as advertised."""
        return f"http://{self.advertise_host}:{self._xmlrpc.port}/"

    @property
    def xmlrpc(self) -> XmlRpcServer:
        """The slave API server (its counters: :meth:`XmlRpcServer.stats`)."""
        return self._xmlrpc

    def stats(self) -> dict[str, Any]:
        """The node's server counters: TCPROS accept and the slave API."""
        return {
            "tcpros": {
                "bad_connections": self.bad_connections,
                "handshake_timeouts": self.handshake_timeouts,
                "refused_connections": self.refused_connections,
                "active_connections": len(self._tcp_open),
            },
            "xmlrpc": self._xmlrpc.stats(),
        }

    async def start(self) -> None:
        await self._xmlrpc.start()
        self._tcp = await asyncio.start_server(self._accept_tcpros, self.bind_host, 0)
        self.tcp_port = self._tcp.sockets[0].getsockname()[1]
        # The UDPROS publishers' socket only sends (send_udp, safe from any thread): no UDPROS peer
        # sends to a publisher, so nothing reads it, and its receive buffer is kept at the kernel's
        # minimum (a stray datagram waits there until the buffer is full, then the kernel drops).
        sock = await bind_udp(self.bind_host)
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1)
        self.endpoint.use_udp(sock)

    async def close(self) -> None:
        """Unregister every topic at the master (a crashed node stays registered otherwise), then stop."""
        for topic, sub in list(self.subscribers.items()):
            await sub.close()
            try:
                await self.master.unregister_subscriber(topic, self.uri)
            except Exception as exc:  # the master may be gone already; closing must finish
                log.warning("unregisterSubscriber %s failed: %s", topic, exc)
        for topic, pub in list(self.publishers.items()):
            await pub.close()
            try:
                await self.master.unregister_publisher(topic, self.uri)
            except Exception as exc:
                log.warning("unregisterPublisher %s failed: %s", topic, exc)
        self.subscribers.clear()
        self.publishers.clear()
        if self._tcp is not None:
            self._tcp.close()
            for writer in list(self._tcp_open):
                writer.close()
        self.endpoint.close_udp()  # the publishers are closed: no thread sends on it any more
        await self._xmlrpc.close()

    async def __aenter__(self) -> RosNode:
        await self.start()
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.close()

    # --- topics -------------------------------------------------------------------------------

    async def publisher(self, topic: str, msg_type: type[Message], latch: bool = False) -> Publisher:
        """Advertise ``topic`` and return its publisher (register at the master)."""
        if topic in self.publishers:
            return self.publishers[topic]
        pub = Publisher(self.endpoint, topic, msg_type, latch)
        self.publishers[topic] = pub
        await self.master.register_publisher(topic, msg_type.TYPE, self.uri)
        return pub

    async def subscriber(
        self,
        topic: str,
        msg_type: type[Message] | None,
        callback: MessageCallback,
        prefer_udp: bool = False,
        tap: Tap | None = None,
    ) -> Subscriber:
        """Subscribe ``topic``. ``msg_type`` None subscribes with ``md5sum=*`` and decodes whatever
        type the publisher announces (if this module knows it). ``prefer_udp`` asks for UDPROS first
        and falls back to TCPROS when the publisher refuses. ``tap``: see :class:`Subscriber`."""
        if topic in self.subscribers:
            raise InteraError(f"node {self.name} already subscribes {topic}; share that subscription")
        sub = Subscriber(self.endpoint, topic, msg_type, callback, prefer_udp, tap)
        self.subscribers[topic] = sub
        type_name = msg_type.TYPE if msg_type is not None else "*"
        reply = await self.master.register_subscriber(topic, type_name, self.uri)
        publishers = _uri_list(reply)
        if publishers is None:
            raise MasterError(f"master {self.master.uri} registerSubscriber {topic}: answered {short_repr(reply)} "
                              "where a list of publisher URIs belongs")
        await sub.update_publishers(publishers)
        return sub

    # --- TCPROS accept (publisher side) -----------------------------------------------------

    async def _accept_tcpros(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        if len(self._tcp_open) >= self.limits.tcpros_max_connections:
            self.refused_connections += 1
            if self.refused_connections == 1:
                log.warning("TCPROS: more than %d incoming connections, refusing (further ones are only counted)",
                            self.limits.tcpros_max_connections)
            writer.close()
            return
        self._tcp_open.add(writer)
        sock = writer.get_extra_info("socket")
        if sock is not None:
            sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        deadline_s = self.limits.tcpros_handshake_timeout_s
        try:
            header = await asyncio.wait_for(read_connection_header(reader), deadline_s)
            topic = header.get("topic", "")
            pub = self.publishers.get(topic)
            if pub is None:
                writer.write(encode_header({"error": f"node {self.name} does not publish [{topic[:200]}]"}))
                await asyncio.wait_for(writer.drain(), deadline_s)
                return
            await pub.add_tcp(header, reader, writer, drain_timeout_s=deadline_s)
        except (RosDecodeError, asyncio.TimeoutError, asyncio.IncompleteReadError, ConnectionError) as exc:
            self.bad_connections += 1
            why = str(exc)
            if isinstance(exc, asyncio.TimeoutError):
                self.handshake_timeouts += 1
                why = f"no complete handshake within {deadline_s:g} s"
            elif isinstance(exc, asyncio.IncompleteReadError):
                why = f"closed after {len(exc.partial)} of {exc.expected} bytes of its header"
            if self.bad_connections == 1:
                log.warning("TCPROS: dropped a bad incoming connection (%s); further ones are only counted", why)
        finally:
            self._tcp_open.discard(writer)
            writer.close()

    # --- slave API ------------------------------------------------------------------------------

    def _slave_api(self) -> dict[str, Any]:
        return {
            "getBusStats": self._get_bus_stats,
            "getBusInfo": self._get_bus_info,
            "getMasterUri": lambda caller_id: [1, "", self.master_uri],
            "shutdown": self._shutdown,
            "getPid": lambda caller_id: [1, "", os.getpid()],
            "getSubscriptions": lambda caller_id: [1, "", [[t, s.type_name] for t, s in self.subscribers.items()]],
            "getPublications": lambda caller_id: [1, "", [[t, p.msg_type.TYPE] for t, p in self.publishers.items()]],
            "paramUpdate": lambda caller_id, key, value: [1, "", 0],
            "publisherUpdate": self._publisher_update,
            "requestTopic": self._request_topic,
        }

    def _get_bus_stats(self, caller_id: str) -> list:
        pubs = [[t, p.messages_sent, []] for t, p in self.publishers.items()]
        subs = [[t, [[i, s.stats.bytes_received, s.stats.received, True]]] for i, (t, s) in enumerate(self.subscribers.items())]
        return [1, "", [pubs, subs, []]]

    def _get_bus_info(self, caller_id: str) -> list:
        info = []
        for t, p in self.publishers.items():
            for i, link in enumerate(p.links()):
                info.append([i, link, "o", p.transport_of(link), t, True])
        for t, s in self.subscribers.items():
            for i, uri in enumerate(s.connected_publishers()):
                info.append([i, uri, "i", s.stats.transport, t, True])
        return [1, "", info]

    def _shutdown(self, caller_id: str, msg: str = "") -> list:
        # The master sends this when another node registers our name. Record it; the owner decides.
        self.shutdown_requested = msg or f"shutdown requested by {caller_id}"
        log.warning("node %s: %s", self.name, self.shutdown_requested)
        return [1, "", 0]

    async def _publisher_update(self, caller_id: str, topic: str, publishers: list[str]) -> list:
        uris = _uri_list(publishers)
        if not isinstance(topic, str) or uris is None:
            return [-1, "publisherUpdate wants a topic name and a list of publisher URIs", 0]
        sub = self.subscribers.get(topic)
        if sub is not None:
            await sub.update_publishers(uris)
        return [1, "", 0]

    async def _request_topic(self, caller_id: str, topic: str, protocols: list) -> list:
        if not isinstance(topic, str) or not isinstance(protocols, (list, tuple)):
            return [-1, "requestTopic wants a topic name and a list of protocols", []]
        pub = self.publishers.get(topic)
        if pub is None:
            return [-1, f"Not a publisher of [{topic[:200]}]", []]
        for proto in protocols:
            if not isinstance(proto, (list, tuple)) or not proto:
                continue
            if proto[0] == "TCPROS":
                return [1, "", ["TCPROS", self.advertise_host, self.tcp_port]]
            if proto[0] == "UDPROS":
                reply = await pub.add_udp(caller_id, proto)
                if reply is not None:
                    return [1, "", reply]
        return [0, "no supported protocol implementations", []]
