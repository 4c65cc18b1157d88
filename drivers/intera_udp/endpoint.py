"""What a node hands its publications and subscriptions: who it is, and how a UDPROS datagram leaves.

A :class:`~drivers.intera_udp.publisher.Publisher` answers subscribers in the node's name and sends
UDPROS datagrams from the node's socket; a :class:`~drivers.intera_udp.subscriber.Subscriber` asks
publishers in that name and binds its UDPROS sockets to the node's bind host. Neither needs the node
itself (its servers, its master client, its other topics): :class:`NodeEndpoint` is all they get, as
roscpp's TopicManager hands Publication and Subscription only what they need. The node
(:class:`~drivers.intera_udp.node.RosNode`) owns the endpoint and gives it its UDP socket once bound.
"""

from __future__ import annotations

import socket


class NodeEndpoint:
    """A node's identity and its UDPROS send socket.

    Args:
        name: the node's name, the ``callerid`` of every header it sends (e.g. ``/cotrans_bridge``).
        advertise_host: the address peers reach the node at (ROS_IP).
        bind_host: the address its sockets listen on (default: ``advertise_host``).
    """

    def __init__(self, name: str, advertise_host: str = "127.0.0.1", bind_host: str | None = None) -> None:
        self.name = name if name.startswith("/") else "/" + name
        self.advertise_host = advertise_host
        self.bind_host = bind_host or advertise_host
        self._udp_sock: socket.socket | None = None
        self.udp_port = 0
        """The UDPROS send socket's port (0 while it has none), which ``requestTopic`` answers name."""

    def use_udp(self, sock: socket.socket) -> None:
        """Send UDPROS from ``sock`` (bound, non-blocking); the endpoint closes it in :meth:`close_udp`."""
        self._udp_sock = sock
        self.udp_port = sock.getsockname()[1]

    def close_udp(self) -> None:
        """Close the UDPROS socket (once no publication sends on it any more); safe more than once."""
        sock, self._udp_sock = self._udp_sock, None
        if sock is not None:
            sock.close()

    @property
    def udp_socket(self) -> socket.socket | None:
        """The UDPROS send socket (None before the node starts and after it closes), e.g. to see
        that nothing reads it."""
        return self._udp_sock

    @property
    def udp_family(self) -> int | None:
        """The address family of the UDPROS socket (what a subscriber's host must resolve to), or None
        while there is none (before the node starts, after it closes)."""
        sock = self._udp_sock
        return None if sock is None else sock.family

    def send_udp(self, datagrams: list[bytes], addr: tuple) -> bool:
        """Send datagrams from the UDPROS socket; safe from any thread (a ``sendto`` each on a
        non-blocking socket, never queued). ``addr`` should be a resolved address: a host name here
        costs a resolver lookup per datagram (the publisher resolves a subscriber's host once per
        link). False if the kernel refused one (a full send buffer, an unreachable address: the rest
        of that message is not sent) or there is no socket."""
        sock = self._udp_sock
        if sock is None:
            return False
        try:
            for d in datagrams:
                sock.sendto(d, addr)
        except OSError:
            return False
        return True
