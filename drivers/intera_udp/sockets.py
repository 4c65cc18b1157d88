"""The few sockets the node owns itself instead of leaving them to an asyncio transport.

* :func:`bind_udp`: a non-blocking UDP socket bound to a host (name or address) and a port, as
  ``loop.create_datagram_endpoint(local_addr=…)`` binds one: every address the name resolves to is
  tried in turn.
* :func:`dup_nonblocking`: a second, non-blocking socket object on a connected socket's connection
  (``os.dup`` of its descriptor), for writing to it outside the transport that owns the first.
"""

from __future__ import annotations

import asyncio
import os
import socket


async def bind_udp(host: str, port: int = 0) -> socket.socket:
    """A non-blocking UDP socket bound to ``host``:``port`` (0: the kernel picks one); OSError if no
    address of ``host`` can be bound."""
    try:  # an address needs no resolver thread
        infos = socket.getaddrinfo(host, port, type=socket.SOCK_DGRAM, flags=socket.AI_NUMERICHOST)
    except socket.gaierror:
        infos = await asyncio.get_running_loop().getaddrinfo(host, port, type=socket.SOCK_DGRAM)
    error: OSError | None = None
    for family, kind, proto, _, addr in infos:
        sock = socket.socket(family, kind, proto)
        try:
            sock.setblocking(False)
            sock.bind(addr)
            return sock
        except OSError as exc:
            sock.close()
            error = exc
    raise error or OSError(f"{host!r} resolves to no address a UDP socket can bind")


def dup_nonblocking(sock: socket.socket | object) -> socket.socket:
    """A non-blocking socket on the same connection as ``sock`` (anything with ``fileno()``, e.g. the
    ``asyncio.trsock.TransportSocket`` a transport gives). The connection stays open until both are
    closed, so the owner of the copy must close it."""
    copy = socket.socket(fileno=os.dup(sock.fileno()))  # type: ignore[attr-defined]
    copy.setblocking(False)
    return copy
