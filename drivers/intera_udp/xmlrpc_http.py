"""A small asyncio XML-RPC server over HTTP/1.0–1.1, for the ROS 1 slave API and the emulated master,
and the client call the rest of the driver uses.

The server is bounded against peers that are slow, oversized or many, so such a peer costs one
connection slot for a bounded time and nothing else:

* at most ``max_connections`` connections at once (default 64). One more closes the connection that
  has waited longest for a request (``evicted_idle``), so idle peers cannot lock out a caller; if
  every connection is in the middle of a request, the newcomer is answered 503 and closed at once
  (``refused_connections``);
* a whole-request deadline ``timeout_s`` (default 10 s) from the first byte of a request to the last
  byte of its body — a peer that drips its head a byte at a time (slowloris) is cut off there and
  answered 408 (``timed_out``); writing the answer has the same deadline;
* an idle timeout ``idle_timeout_s`` (default 10 s) for the wait before a request's first byte, on
  a new connection and between keep-alive requests (``idle_closed``);
* a head of at most ``max_head`` bytes (16 KiB) and 100 header lines (431), a body of at most
  ``max_body`` bytes (1 MiB; a larger Content-Length is answered 400 before any of the body is read);
  these count in ``bad_requests`` and ``too_large``. A connection buffers at most
  ``max_head + 64 KiB + max_body`` bytes.

Malformed requests are answered 400 (or the status :class:`HttpRequestError` carries) and counted; a
handler that raises becomes an XML-RPC fault. Parsing is done by the pure functions of
:mod:`.http_request`.

The client, :func:`call`, reads answers with the same parser (no DTD, bounded nesting), at most
:data:`MAX_RESPONSE_BYTES`, without gzip, and at most 4 KiB of an error answer's body.
"""

from __future__ import annotations

import asyncio
import logging
import time
import xmlrpc.client
from typing import Any, Callable

from drivers.intera_udp.errors import HttpRequestError, RosDecodeError
from drivers.intera_udp.http_request import (
    MAX_BODY_BYTES,
    MAX_HEAD_BYTES,
    MAX_HEADER_LINES,
    RequestReader,
    decode_xmlrpc_request,
    decode_xmlrpc_response,
    status_response,
)

log = logging.getLogger(__name__)

Handler = Callable[..., Any]

_CHUNK = 65536
"""Bytes asked of the socket per read."""
MAX_RESPONSE_BYTES = 16 * 1024 * 1024
"""An XML-RPC answer larger than this is refused by :func:`call` (getSystemState of a big graph is
a few hundred kB)."""


class _RequestTimeout(Exception):
    """The whole-request deadline passed (internal to the server)."""


class XmlRpcServer:
    """Serve ``methods`` (name → callable, sync or async) on ``host:port`` (0 = any free port).

    Args:
        methods: XML-RPC method name → handler; the handler's return value is the answer.
        host: the address to listen on.
        port: the TCP port, 0 for any free one (read :attr:`port` after :meth:`start`).
        max_body: the largest request body accepted, bytes.
        timeout_s: the whole-request deadline (first byte to last body byte), and the deadline for
            writing the answer, seconds.
        idle_timeout_s: how long a connection may wait before a request's first byte, seconds.
        max_connections: connections served at once; more are refused at once.
        max_head: the largest request head (request line and headers) accepted, bytes.

    Counters: ``calls``, ``bad_requests``, ``too_large`` (a subset of ``bad_requests``),
    ``timed_out``, ``idle_closed``, ``evicted_idle``, ``refused_connections``, ``handler_errors``,
    ``internal_errors``;
    :meth:`stats` returns them all with :attr:`active_connections`.
    """

    def __init__(
        self,
        methods: dict[str, Handler],
        host: str,
        port: int = 0,
        max_body: int = MAX_BODY_BYTES,
        timeout_s: float = 10.0,
        *,
        idle_timeout_s: float = 10.0,
        max_connections: int = 64,
        max_head: int = MAX_HEAD_BYTES,
    ) -> None:
        if max_connections < 1:
            raise ValueError(f"max_connections must be at least 1, got {max_connections}")
        self.methods = methods
        self.host, self.port = host, port
        self.max_body = max_body
        self.timeout_s = timeout_s
        self.idle_timeout_s = idle_timeout_s
        self.max_connections = max_connections
        self.max_head = max_head
        self.calls = 0
        self.bad_requests = 0
        self.too_large = 0
        self.timed_out = 0
        self.idle_closed = 0
        self.evicted_idle = 0
        self.refused_connections = 0
        self.handler_errors = 0
        self.internal_errors = 0
        self._open: dict[asyncio.StreamWriter, float | None] = {}
        """Open connections → since when (loop time, s) each waits for a request; None while busy."""
        self._server: asyncio.base_events.Server | None = None

    async def start(self) -> None:
        self._server = await asyncio.start_server(self._serve, self.host, self.port)
        self.port = self._server.sockets[0].getsockname()[1]

    async def close(self) -> None:
        """Stop listening and close every open connection."""
        if self._server is not None:
            self._server.close()
            for writer in list(self._open):
                writer.close()
            await self._server.wait_closed()

    @property
    def uri(self) -> str:
        return f"http://{self.host}:{self.port}/"

    @property
    def active_connections(self) -> int:
        """Connections being served now."""
        return len(self._open)

    @property
    def idle_connections(self) -> int:
        """Open connections waiting for a request (the ones a newcomer may evict)."""
        return sum(1 for since in self._open.values() if since is not None)

    def stats(self) -> dict[str, int]:
        """Every counter, plus the connections open now."""
        return {
            "calls": self.calls,
            "bad_requests": self.bad_requests,
            "too_large": self.too_large,
            "timed_out": self.timed_out,
            "idle_closed": self.idle_closed,
            "evicted_idle": self.evicted_idle,
            "refused_connections": self.refused_connections,
            "handler_errors": self.handler_errors,
            "internal_errors": self.internal_errors,
            "active_connections": self.active_connections,
            "idle_connections": self.idle_connections,
        }

    # --- transport --------------------------------------------------------------------------------

    async def _serve(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        if len(self._open) >= self.max_connections and not self._evict_idle():
            self.refused_connections += 1
            if self.refused_connections == 1:
                log.warning("XML-RPC server %s: more than %d connections, refusing (further ones are only counted)",
                            self.uri, self.max_connections)
            try:
                writer.write(status_response(503, f"more than {self.max_connections} connections open"))
            except (ConnectionError, RuntimeError):
                pass
            writer.close()
            return
        self._open[writer] = asyncio.get_running_loop().time()
        try:
            await self._serve_requests(reader, writer)
        except HttpRequestError as exc:
            self.bad_requests += 1
            self.too_large += exc.too_large
            if self.bad_requests == 1:
                log.warning("XML-RPC server %s: bad request (%s); further ones are only counted", self.uri, exc)
            await self._answer_and_close(writer, status_response(exc.status, str(exc)))
        except _RequestTimeout:
            self.timed_out += 1
            await self._answer_and_close(writer, status_response(408, f"request not complete within {self.timeout_s:g} s"))
        except (ConnectionError, asyncio.IncompleteReadError, asyncio.TimeoutError):
            pass  # a peer that left, or one that stopped reading our answer
        except Exception:  # never let one connection take the server down
            self.internal_errors += 1
            log.exception("XML-RPC server %s: unexpected error", self.uri)
        finally:
            self._open.pop(writer, None)
            writer.close()

    def _evict_idle(self) -> bool:
        """Close the connection that has waited longest for a request; False if none is waiting."""
        waiting = [(since, id(w), w) for w, since in self._open.items() if since is not None]
        if not waiting:
            return False
        victim = min(waiting)[2]
        del self._open[victim]
        victim.close()  # its handler sees end of stream and returns
        self.evicted_idle += 1
        return True

    async def _read(self, reader: asyncio.StreamReader, n: int, deadline: float) -> bytes:
        remaining = deadline - asyncio.get_running_loop().time()
        if remaining <= 0:
            raise _RequestTimeout
        try:
            return await asyncio.wait_for(reader.read(n), remaining)
        except asyncio.TimeoutError:
            raise _RequestTimeout from None

    async def _serve_requests(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        loop = asyncio.get_running_loop()
        requests = RequestReader(self.max_head, self.max_body, MAX_HEADER_LINES)
        deadline: float | None = None  # of the request under way
        while True:
            request = requests.next_request()
            if request is None:
                if requests.idle:  # wait for the first byte of the next request
                    if writer not in self._open:
                        return  # evicted
                    self._open[writer] = loop.time()
                    try:
                        chunk = await asyncio.wait_for(reader.read(_CHUNK), self.idle_timeout_s)
                    except asyncio.TimeoutError:
                        self.idle_closed += 1
                        return
                    if writer not in self._open:
                        return  # evicted while its first bytes were arriving
                    self._open[writer] = None
                    deadline = loop.time() + self.timeout_s
                else:
                    if deadline is None:  # pipelined: the next request began with the last one's bytes
                        deadline = loop.time() + self.timeout_s
                    chunk = await self._read(reader, _CHUNK, deadline)
                if not chunk:
                    if requests.in_request:
                        self.bad_requests += 1  # left in the middle of a request
                    return
                requests.feed(chunk)
                continue
            head, body = request
            deadline = None
            response = (await self.dispatch(body)).encode("utf-8", "replace")
            writer.write(
                b"HTTP/1.1 200 OK\r\nContent-Type: text/xml\r\n"
                + f"Content-Length: {len(response)}\r\n".encode()
                + (b"Connection: keep-alive\r\n\r\n" if head.keep_alive else b"Connection: close\r\n\r\n")
                + response
            )
            try:
                await asyncio.wait_for(writer.drain(), self.timeout_s)
            except asyncio.TimeoutError:
                self.timed_out += 1  # the peer does not read its answer
                return
            if not head.keep_alive:
                return

    async def _answer_and_close(self, writer: asyncio.StreamWriter, data: bytes) -> None:
        try:
            writer.write(data)
            await asyncio.wait_for(writer.drain(), 1.0)
        except (ConnectionError, RuntimeError, asyncio.TimeoutError):
            pass

    # --- XML-RPC ------------------------------------------------------------------------------------

    async def dispatch(self, body: bytes) -> str:
        """The XML-RPC answer (a result or a fault) to one request body, as the server answers it over
        HTTP: a bad body, an unknown method, bad arguments and a failing handler are faults, counted in
        ``bad_requests`` and ``handler_errors``, never raised."""
        try:
            method, params = decode_xmlrpc_request(body)
        except RosDecodeError as exc:
            self.bad_requests += 1
            return _fault(str(exc))
        handler = self.methods.get(method)
        if handler is None:
            return _fault(f"unknown method {method[:100]!r}")
        self.calls += 1
        try:
            result = handler(*params)
            if asyncio.iscoroutine(result):
                result = await result
        except TypeError as exc:
            return _fault(f"{method}: bad arguments ({_text(exc)})")
        except Exception as exc:  # a handler bug must not take the server down
            self.handler_errors += 1
            if self.handler_errors <= 3:
                log.exception("XML-RPC %s failed", method)
            return _fault(f"{method} failed: {type(exc).__name__}: {_text(exc)}")
        try:
            return xmlrpc.client.dumps((result,), methodresponse=True, allow_none=True)
        except (TypeError, ValueError, OverflowError, RecursionError) as exc:
            self.handler_errors += 1
            return _fault(f"{method} returned a value XML-RPC cannot carry: {_text(exc)}")


def _text(exc: BaseException) -> str:
    """``str(exc)``, bounded; an exception about a peer's value may hold any of it."""
    try:
        return str(exc)[:300]
    except Exception:
        return type(exc).__name__


def _fault(message: str) -> str:
    return xmlrpc.client.dumps(xmlrpc.client.Fault(1, message[:2000]), methodresponse=True)


# --- client -------------------------------------------------------------------------------------------


async def call(uri: str, method: str, *params: Any, timeout_s: float = 5.0) -> Any:
    """One XML-RPC call from async code (the stdlib client runs in a thread, with a timeout).

    The answer is parsed by :func:`.http_request.decode_xmlrpc_response`: at most
    :data:`MAX_RESPONSE_BYTES`, no DTD, no gzip; a malformed one raises :class:`RosDecodeError`, a
    fault :class:`xmlrpc.client.Fault`."""

    def blocking() -> Any:
        transport = _TimeoutTransport(timeout_s)
        proxy = xmlrpc.client.ServerProxy(uri, transport=transport, allow_none=True, use_builtin_types=True)
        try:
            return getattr(proxy, method)(*params)
        finally:
            transport.close()  # no keep-alive connection left for the server to time out

    return await asyncio.wait_for(asyncio.to_thread(blocking), timeout_s + 1.0)


class _TimeoutTransport(xmlrpc.client.Transport):
    """The stdlib transport with a socket timeout, a deadline on reading the answer, a size cap, no
    gzip, and the hardened parser."""

    accept_gzip_encoding = False

    def __init__(self, timeout_s: float, max_response: int = MAX_RESPONSE_BYTES) -> None:
        super().__init__(use_builtin_types=True)
        self.timeout_s = timeout_s
        self.max_response = max_response

    def make_connection(self, host):  # type: ignore[override]
        conn = super().make_connection(host)
        conn.timeout = self.timeout_s
        return conn

    def single_request(self, host, handler, request_body, verbose=False):  # type: ignore[override]
        try:
            conn = self.send_request(host, handler, request_body, verbose)
            resp = conn.getresponse()
            if resp.status == 200:
                return self.parse_response(resp)
            resp.read(4096)  # a short look, never the whole of what an error answer claims
            self.close()
        except xmlrpc.client.Fault:
            raise
        except Exception:
            self.close()  # the connection is in an unknown state
            raise
        raise xmlrpc.client.ProtocolError(host + handler, resp.status, resp.reason, dict(resp.getheaders()))

    def parse_response(self, response):  # type: ignore[override]
        if response.getheader("Content-Encoding", "identity").lower() not in ("identity", ""):
            raise RosDecodeError(f"XML-RPC answer with Content-Encoding {response.getheader('Content-Encoding')!r}, "
                                 "which was not asked for")
        deadline = time.monotonic() + self.timeout_s
        data = bytearray()
        while chunk := response.read(_CHUNK):
            data += chunk
            if len(data) > self.max_response:
                raise RosDecodeError(f"XML-RPC answer exceeds {self.max_response} bytes")
            if time.monotonic() > deadline:
                raise RosDecodeError(f"XML-RPC answer not complete within {self.timeout_s:g} s")
        return decode_xmlrpc_response(data)
