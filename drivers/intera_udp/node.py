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
from typing import Any

from drivers.intera_udp.errors import InteraError, RosDecodeError
from drivers.intera_udp.master import MasterClient
from drivers.intera_udp.publisher import Publisher
from drivers.intera_udp.ros1_msgs import Message
from drivers.intera_udp.subscriber import MessageCallback, Subscriber
from drivers.intera_udp.tcpros import MAX_HEADER_BYTES, FrameReader, decode_header_fields, encode_header
from drivers.intera_udp.xmlrpc_http import XmlRpcServer

log = logging.getLogger(__name__)


class RosNode:
    """One ROS 1 node.

    Args:
        name: the node name (caller_id), e.g. ``/cotrans_bridge``.
        master_uri: the master's XML-RPC URI.
        advertise_host: the address peers use to reach this node (XML-RPC, TCPROS, UDPROS).
        bind_host: the address to listen on (default: ``advertise_host``).
    """

    def __init__(self, name: str, master_uri: str, advertise_host: str = "127.0.0.1", bind_host: str | None = None) -> None:
        self.name = name if name.startswith("/") else "/" + name
        self.master_uri = master_uri
        self.advertise_host = advertise_host
        self.bind_host = bind_host or advertise_host
        self.master = MasterClient(master_uri, self.name)
        self.publishers: dict[str, Publisher] = {}
        self.subscribers: dict[str, Subscriber] = {}
        self.bad_connections = 0
        self.shutdown_requested: str | None = None
        self._xmlrpc = XmlRpcServer(self._slave_api(), self.bind_host)
        self._tcp: asyncio.base_events.Server | None = None
        self.tcp_port = 0
        self._udp: asyncio.DatagramTransport | None = None
        self.udp_port = 0

    @property
    def uri(self) -> str:
        """This node's slave API URI, as advertised."""
        return f"http://{self.advertise_host}:{self._xmlrpc.port}/"

    async def start(self) -> None:
        await self._xmlrpc.start()
        self._tcp = await asyncio.start_server(self._accept_tcpros, self.bind_host, 0)
        self.tcp_port = self._tcp.sockets[0].getsockname()[1]
        loop = asyncio.get_running_loop()
        self._udp, _ = await loop.create_datagram_endpoint(asyncio.DatagramProtocol, local_addr=(self.bind_host, 0))
        self.udp_port = self._udp.get_extra_info("sockname")[1]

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
        if self._udp is not None:
            self._udp.close()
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
        pub = Publisher(self, topic, msg_type, latch)
        self.publishers[topic] = pub
        await self.master.register_publisher(topic, msg_type.TYPE, self.uri)
        return pub

    async def subscriber(
        self,
        topic: str,
        msg_type: type[Message] | None,
        callback: MessageCallback,
        prefer_udp: bool = False,
    ) -> Subscriber:
        """Subscribe ``topic``. ``msg_type`` None subscribes with ``md5sum=*`` and decodes whatever
        type the publisher announces (if this module knows it). ``prefer_udp`` asks for UDPROS first
        and falls back to TCPROS when the publisher refuses."""
        if topic in self.subscribers:
            raise InteraError(f"node {self.name} already subscribes {topic}; share that subscription")
        sub = Subscriber(self, topic, msg_type, callback, prefer_udp)
        self.subscribers[topic] = sub
        type_name = msg_type.TYPE if msg_type is not None else "*"
        publishers = await self.master.register_subscriber(topic, type_name, self.uri)
        await sub.update_publishers(publishers)
        return sub

    # --- TCPROS accept (publisher side) -----------------------------------------------------

    async def _accept_tcpros(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        sock = writer.get_extra_info("socket")
        if sock is not None:
            sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        frames = FrameReader(limit=MAX_HEADER_BYTES)
        try:
            header = None
            while header is None:
                chunk = await asyncio.wait_for(reader.read(4096), 5.0)
                if not chunk:
                    raise ConnectionError("closed before sending its header")
                got = frames.feed(chunk)
                if got:
                    header = decode_header_fields(got[0])
            topic = header.get("topic", "")
            pub = self.publishers.get(topic)
            if pub is None:
                writer.write(encode_header({"error": f"node {self.name} does not publish [{topic}]"}))
                await writer.drain()
                writer.close()
                return
            await pub.add_tcp(header, reader, writer)
        except (RosDecodeError, asyncio.TimeoutError, ConnectionError) as exc:
            self.bad_connections += 1
            if self.bad_connections == 1:
                log.warning("TCPROS: dropped a bad incoming connection (%s); further ones are only counted", exc)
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
        sub = self.subscribers.get(topic)
        if sub is not None:
            await sub.update_publishers(publishers)
        return [1, "", 0]

    def _request_topic(self, caller_id: str, topic: str, protocols: list) -> list:
        pub = self.publishers.get(topic)
        if pub is None:
            return [-1, f"Not a publisher of [{topic}]", []]
        for proto in protocols:
            if not proto:
                continue
            if proto[0] == "TCPROS":
                return [1, "", ["TCPROS", self.advertise_host, self.tcp_port]]
            if proto[0] == "UDPROS":
                reply = pub.add_udp(caller_id, proto)
                if reply is not None:
                    return [1, "", reply]
        return [0, "no supported protocol implementations", []]

    def send_udp(self, datagrams: list[bytes], addr: tuple[str, int]) -> None:
        """Send datagrams from the node's UDPROS socket."""
        if self._udp is not None:
            for d in datagrams:
                self._udp.sendto(d, addr)
