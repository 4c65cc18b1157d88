"""A small asyncio XML-RPC server over HTTP/1.0–1.1, for the ROS 1 slave API and the emulated master.

Bounded on purpose: a request line, at most 100 header lines, a body of at most ``max_body``
bytes, each with a timeout, so a peer that hangs or floods costs one connection and nothing else.
Malformed requests are answered 400 and counted; a handler that raises becomes an XML-RPC fault.
"""

from __future__ import annotations

import asyncio
import logging
import xmlrpc.client
from typing import Any, Callable

log = logging.getLogger(__name__)

Handler = Callable[..., Any]


class XmlRpcServer:
    """Serve ``methods`` (name → callable, sync or async) on ``host:port`` (0 = any free port)."""

    def __init__(self, methods: dict[str, Handler], host: str, port: int = 0, max_body: int = 1 << 20,
                 timeout_s: float = 10.0) -> None:
        self.methods = methods
        self.host, self.port = host, port
        self.max_body = max_body
        self.timeout_s = timeout_s
        self.bad_requests = 0
        self.calls = 0
        self._server: asyncio.base_events.Server | None = None

    async def start(self) -> None:
        self._server = await asyncio.start_server(self._serve, self.host, self.port)
        self.port = self._server.sockets[0].getsockname()[1]

    async def close(self) -> None:
        if self._server is not None:
            self._server.close()
            await self._server.wait_closed()

    @property
    def uri(self) -> str:
        return f"http://{self.host}:{self.port}/"

    async def _serve(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        try:
            while True:
                request = await asyncio.wait_for(reader.readline(), self.timeout_s)

                if not request:
                    return
                length, keep_alive = None, request.endswith(b"HTTP/1.1\r\n")
                for _ in range(100):
                    line = await asyncio.wait_for(reader.readline(), self.timeout_s)
                    if line in (b"\r\n", b"\n", b""):
                        break
                    key, _, value = line.decode("latin-1").partition(":")
                    key = key.strip().lower()
                    if key == "content-length":
                        length = int(value.strip())
                    elif key == "connection":
                        keep_alive = value.strip().lower() == "keep-alive"
                else:
                    raise ValueError("too many header lines")
                if not request.startswith(b"POST ") or length is None or not 0 <= length <= self.max_body:
                    raise ValueError(f"not an XML-RPC POST with a sane Content-Length: {request[:60]!r}")
                body = await asyncio.wait_for(reader.readexactly(length), self.timeout_s)
                response = (await self._dispatch(body)).encode("utf-8")
                writer.write(
                    b"HTTP/1.1 200 OK\r\nContent-Type: text/xml\r\n"
                    + f"Content-Length: {len(response)}\r\n".encode()
                    + (b"Connection: keep-alive\r\n\r\n" if keep_alive else b"Connection: close\r\n\r\n")
                    + response
                )
                await writer.drain()
                if not keep_alive:
                    return
        except (ValueError, UnicodeDecodeError, asyncio.IncompleteReadError) as exc:
            self.bad_requests += 1
            if self.bad_requests == 1:
                log.warning("XML-RPC server %s: bad request (%s); further ones are only counted", self.uri, exc)
            try:
                writer.write(b"HTTP/1.0 400 Bad Request\r\nContent-Length: 0\r\nConnection: close\r\n\r\n")
                await writer.drain()
            except ConnectionError:
                pass
        except (asyncio.TimeoutError, ConnectionError, asyncio.CancelledError):
            pass  # an idle keep-alive peer, a peer that left, or the server closing
        except Exception:  # never let one request take the server down
            self.bad_requests += 1
            log.exception("XML-RPC server %s: unexpected error", self.uri)
        finally:
            writer.close()

    async def _dispatch(self, body: bytes) -> str:
        # roscpp's XmlRpc++ ends its base64 payloads (the UDPROS header in requestTopic) with a NUL
        # byte, which XML forbids and expat rejects; NUL can carry no meaning here, so drop it.
        body = body.replace(b"\x00", b"")
        try:
            params, method = xmlrpc.client.loads(body, use_builtin_types=True)
        except Exception as exc:  # expat raises several types on garbage
            self.bad_requests += 1
            return xmlrpc.client.dumps(xmlrpc.client.Fault(1, f"malformed XML-RPC request: {exc}"), methodresponse=True)
        handler = self.methods.get(method or "")
        if handler is None:
            return xmlrpc.client.dumps(xmlrpc.client.Fault(1, f"unknown method {method!r}"), methodresponse=True)
        self.calls += 1
        try:
            result = handler(*params)
            if asyncio.iscoroutine(result):
                result = await result
        except TypeError as exc:
            return xmlrpc.client.dumps(xmlrpc.client.Fault(1, f"{method}: bad arguments ({exc})"), methodresponse=True)
        except Exception as exc:  # a handler bug must not take the server down
            log.exception("XML-RPC %s failed", method)
            return xmlrpc.client.dumps(xmlrpc.client.Fault(1, f"{method} failed: {exc}"), methodresponse=True)
        return xmlrpc.client.dumps((result,), methodresponse=True, allow_none=True)


async def call(uri: str, method: str, *params: Any, timeout_s: float = 5.0) -> Any:
    """One XML-RPC call from async code (the stdlib client runs in a thread, with a timeout)."""

    def blocking() -> Any:
        transport = _TimeoutTransport(timeout_s)
        proxy = xmlrpc.client.ServerProxy(uri, transport=transport, allow_none=True, use_builtin_types=True)
        return getattr(proxy, method)(*params)

    return await asyncio.wait_for(asyncio.to_thread(blocking), timeout_s + 1.0)


class _TimeoutTransport(xmlrpc.client.Transport):
    def __init__(self, timeout_s: float) -> None:
        super().__init__(use_builtin_types=True)
        self.timeout_s = timeout_s

    def make_connection(self, host):  # type: ignore[override]
        conn = super().make_connection(host)
        conn.timeout = self.timeout_s
        return conn
