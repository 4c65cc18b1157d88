"""The request side of XML-RPC over HTTP/1.x — pure: bytes in, typed values out; no sockets, no clocks.

* :func:`head_end` finds where a request head ends in a buffer (the blank line);
* :func:`parse_request_head` turns the head's bytes into a :class:`RequestHead` and refuses what an
  XML-RPC server should not accept (a malformed line, a head over its limits, a Content-Length over
  the body limit, a Transfer-Encoding), raising :class:`HttpRequestError` with the status to answer;
* :func:`check_xmlrpc_post` adds what XML-RPC needs on top (POST with a Content-Length);
* :class:`RequestReader` splits a byte stream, fed in whatever chunks the socket gives, into
  requests (head, body), bounded in what it buffers;
* :func:`decode_xmlrpc_request` and :func:`decode_xmlrpc_response` parse XML-RPC bodies with expat,
  refusing any DTD (the only door to entity expansion) and values nested deeper than
  :data:`MAX_NESTING`, and raising :class:`RosDecodeError`;
* :func:`status_response` is the byte string of an error answer with a one-line text body.

Line ends may be CRLF or a bare LF (old clients send either); header names are case-insensitive.
"""

from __future__ import annotations

import re
import xmlrpc.client
from dataclasses import dataclass
from typing import Any
from xml.parsers import expat

from drivers.intera_udp.errors import HttpRequestError, RosDecodeError

MAX_HEAD_BYTES = 16 * 1024
"""Request line plus header lines, bytes (real XML-RPC clients send about 200)."""
MAX_HEADER_LINES = 100
"""Header lines after the request line."""
MAX_BODY_BYTES = 1 << 20
"""Request body, bytes (a large ``publisherUpdate`` is a few kB)."""
MAX_NESTING = 100
"""Arrays and structs nested deeper than this are refused: ROS values nest a few levels, and deeper
ones would make every later repr() or re-encoding recurse past Python's limit."""

_HEAD_END = re.compile(rb"\r?\n\r?\n")
_LEADING_BLANK = re.compile(rb"[\r\n]*")
_TOKEN = r"[!#$%&'*+.^_`|~0-9A-Za-z-]+"
_REQUEST_LINE = re.compile(rf"({_TOKEN}) ([^\x00-\x20\x7f]+) HTTP/([0-9])\.([0-9])")
_HEADER_NAME = re.compile(_TOKEN)
_BAD_VALUE_CHAR = re.compile(r"[\x00-\x08\x0a-\x1f\x7f]")
_DIGITS = re.compile(r"[0-9]{1,18}")

REASONS = {
    400: "Bad Request",
    405: "Method Not Allowed",
    408: "Request Timeout",
    411: "Length Required",
    413: "Content Too Large",
    431: "Request Header Fields Too Large",
    500: "Internal Server Error",
    501: "Not Implemented",
    503: "Service Unavailable",
    505: "HTTP Version Not Supported",
}


@dataclass(frozen=True)
class RequestHead:
    """A parsed request head.

    Attributes:
        method: e.g. ``POST``.
        target: the request target as sent, e.g. ``/`` or ``/RPC2``.
        version: ``(1, 0)`` or ``(1, 1)``.
        headers: (lower-case name, value) pairs in the order received.
        content_length: the body length in bytes, None when the request has no Content-Length.
        keep_alive: whether the peer wants the connection kept after the answer.
    """

    method: str
    target: str
    version: tuple[int, int]
    headers: tuple[tuple[str, str], ...]
    content_length: int | None
    keep_alive: bool

    def header(self, name: str) -> str | None:
        """The first value of header ``name`` (any case), or None."""
        name = name.lower()
        for key, value in self.headers:
            if key == name:
                return value
        return None


def strip_leading_blank_lines(buf: bytes | bytearray) -> int:
    """How many bytes of CR/LF precede a request (RFC 9112 §2.2 asks servers to skip them)."""
    return _LEADING_BLANK.match(buf).end()  # type: ignore[union-attr]  # matches the empty string at worst


def head_end(buf: bytes | bytearray, start: int = 0) -> int:
    """The offset just past the blank line that ends the head in ``buf``, or -1 if it has not arrived.

    ``start`` is where to begin looking (bytes already searched, minus 3 so that a blank line
    split across two reads is still found)."""
    m = _HEAD_END.search(buf, max(0, start))
    return -1 if m is None else m.end()


def parse_request_head(
    head: bytes | bytearray,
    *,
    max_head_bytes: int = MAX_HEAD_BYTES,
    max_header_lines: int = MAX_HEADER_LINES,
    max_body_bytes: int = MAX_BODY_BYTES,
) -> RequestHead:
    """Parse a request head: the request line and header lines, up to and including the blank line.

    Raises:
        HttpRequestError: the head is malformed or over a limit; ``status`` says what to answer.
    """
    if len(head) > max_head_bytes:
        raise HttpRequestError(431, f"request head of {len(head)} bytes exceeds {max_head_bytes}", too_large=True)
    text = bytes(head).decode("latin-1")
    lines = text.split("\n")
    lines = [line[:-1] if line.endswith("\r") else line for line in lines]
    while lines and lines[-1] == "":
        lines.pop()
    first = 0
    while first < len(lines) and lines[first] == "":
        first += 1
    if first == len(lines):
        raise HttpRequestError(400, "empty request head")
    request_line, header_lines = lines[first], lines[first + 1 :]
    m = _REQUEST_LINE.fullmatch(request_line)
    if m is None:
        raise HttpRequestError(400, f"malformed request line {request_line[:80]!r} (want 'METHOD target HTTP/1.x')")
    method, target = m.group(1), m.group(2)
    version = (int(m.group(3)), int(m.group(4)))
    if version[0] != 1:
        raise HttpRequestError(505, f"HTTP/{version[0]}.{version[1]} is not served, only HTTP/1.0 and HTTP/1.1")
    if len(header_lines) > max_header_lines:
        raise HttpRequestError(431, f"{len(header_lines)} header lines exceed {max_header_lines}", too_large=True)

    headers: list[tuple[str, str]] = []
    for line in header_lines:
        if line == "":
            raise HttpRequestError(400, "blank line inside the request head")
        if line[0] in " \t":
            raise HttpRequestError(400, f"folded header line {line[:40]!r} (obsolete line folding is refused)")
        name, sep, value = line.partition(":")
        if not sep or _HEADER_NAME.fullmatch(name) is None:
            raise HttpRequestError(400, f"malformed header line {line[:80]!r} (want 'Name: value')")
        value = value.strip(" \t")
        if _BAD_VALUE_CHAR.search(value):
            raise HttpRequestError(400, f"header {name!r} carries a control character")
        headers.append((name.lower(), value))

    length: int | None = None
    keep_alive = version >= (1, 1)
    for name, value in headers:
        if name == "content-length":
            if _DIGITS.fullmatch(value) is None:
                raise HttpRequestError(400, f"Content-Length {value[:40]!r} is not a decimal number of bytes")
            n = int(value)
            if length is not None and n != length:
                raise HttpRequestError(400, f"conflicting Content-Length headers ({length} and {n})")
            length = n
        elif name == "transfer-encoding":
            raise HttpRequestError(501, f"Transfer-Encoding {value[:40]!r} is not supported; send a Content-Length")
        elif name == "connection":
            tokens = {t.strip().lower() for t in value.split(",")}
            if "close" in tokens:
                keep_alive = False
            elif "keep-alive" in tokens:
                keep_alive = True
    if length is not None and length > max_body_bytes:
        raise HttpRequestError(400, f"Content-Length {length} exceeds the limit of {max_body_bytes} bytes", too_large=True)
    return RequestHead(method, target, version, tuple(headers), length, keep_alive)


def check_xmlrpc_post(head: RequestHead) -> int:
    """The body length of an XML-RPC call; raises :class:`HttpRequestError` unless it is a POST with a
    Content-Length."""
    if head.method != "POST":
        raise HttpRequestError(405, f"method {head.method!r} is not served; XML-RPC is POST")
    if head.content_length is None:
        raise HttpRequestError(411, "an XML-RPC POST needs a Content-Length")
    return head.content_length


class RequestReader:
    """Incremental split of an HTTP/1.x byte stream into XML-RPC requests — pure, like
    :class:`.tcpros.FrameReader` for TCPROS.

    :meth:`feed` it what the socket gives, then take complete requests with :meth:`next_request`
    until it returns None. A head that has not ended within ``max_head_bytes``, a Content-Length
    over ``max_body_bytes``, or anything :func:`parse_request_head` or :func:`check_xmlrpc_post`
    refuses raises :class:`HttpRequestError` as soon as it is seen, so at most
    ``max_head_bytes + max_body_bytes`` plus one fed chunk is ever buffered.
    """

    def __init__(self, max_head_bytes: int = MAX_HEAD_BYTES, max_body_bytes: int = MAX_BODY_BYTES,
                 max_header_lines: int = MAX_HEADER_LINES) -> None:
        self.max_head_bytes = max_head_bytes
        self.max_body_bytes = max_body_bytes
        self.max_header_lines = max_header_lines
        self._buf = bytearray()
        self._head: RequestHead | None = None
        self._searched = 0

    def feed(self, chunk: bytes | bytearray) -> None:
        """Append bytes received from the peer."""
        self._buf += chunk

    def next_request(self) -> tuple[RequestHead, bytes] | None:
        """The next complete request (head, body), or None until more bytes are fed."""
        if self._head is None:
            buf = self._buf
            end = head_end(buf, max(strip_leading_blank_lines(buf), self._searched - 3))
            if end < 0:
                if len(buf) > self.max_head_bytes:
                    raise HttpRequestError(431, f"request head exceeds {self.max_head_bytes} bytes without ending",
                                           too_large=True)
                self._searched = len(buf)
                return None
            head = parse_request_head(buf[:end], max_head_bytes=self.max_head_bytes,
                                      max_header_lines=self.max_header_lines, max_body_bytes=self.max_body_bytes)
            check_xmlrpc_post(head)
            del buf[:end]
            self._searched = 0
            self._head = head
        length = self._head.content_length or 0
        if len(self._buf) < length:
            return None
        body = bytes(self._buf[:length])
        del self._buf[:length]
        head, self._head = self._head, None
        return head, body

    @property
    def idle(self) -> bool:
        """True when no byte of a next request has arrived."""
        return self._head is None and not self._buf

    @property
    def in_request(self) -> bool:
        """True when part of a request (more than blank lines) has arrived but not all of it."""
        return self._head is not None or strip_leading_blank_lines(self._buf) < len(self._buf)

    @property
    def buffered(self) -> int:
        """Bytes held for requests not yet complete."""
        return len(self._buf)


def status_response(status: int, detail: str = "", keep_alive: bool = False) -> bytes:
    """A complete HTTP answer with ``status`` and ``detail`` as a short text body."""
    body = detail.encode("utf-8", "replace")[:512]
    extra = "Allow: POST\r\n" if status == 405 else ""
    return (
        f"HTTP/1.1 {status} {REASONS.get(status, 'Error')}\r\n{extra}Content-Type: text/plain; charset=utf-8\r\n"
        f"Content-Length: {len(body)}\r\nConnection: {'keep-alive' if keep_alive else 'close'}\r\n\r\n"
    ).encode("latin-1") + body


# --- XML-RPC bodies -------------------------------------------------------------------------------


def _refuse_dtd(*_: object) -> None:
    raise RosDecodeError("XML-RPC carries no DTD; a document type declaration is refused")


def _unmarshal(body: bytes, what: str) -> xmlrpc.client.Unmarshaller:
    # roscpp's XmlRpc++ ends its base64 payloads (the UDPROS header in requestTopic) with a NUL byte,
    # which XML forbids and expat rejects; NUL can carry no meaning here, so drop it.
    body = bytes(body).replace(b"\x00", b"")
    target = xmlrpc.client.Unmarshaller(use_builtin_types=True)
    target.xml(None, None)  # expat hands over str already: no second decoding
    parser = expat.ParserCreate()
    parser.buffer_text = True
    depth = 0

    def start(tag: str, attrs: object) -> None:
        nonlocal depth
        if tag in ("array", "struct"):
            depth += 1
            if depth > MAX_NESTING:
                raise RosDecodeError(f"malformed XML-RPC {what}: values nested deeper than {MAX_NESTING} arrays/structs")
        target.start(tag, attrs)

    def end(tag: str) -> None:
        nonlocal depth
        if tag in ("array", "struct"):
            depth -= 1
        target.end(tag)

    parser.StartElementHandler = start
    parser.EndElementHandler = end
    parser.CharacterDataHandler = target.data
    parser.StartDoctypeDeclHandler = _refuse_dtd
    parser.EntityDeclHandler = _refuse_dtd
    try:
        parser.Parse(body, True)
    except RosDecodeError:
        raise
    except expat.ExpatError as exc:
        raise RosDecodeError(f"malformed XML-RPC {what}: {exc}") from None
    except xmlrpc.client.ResponseError as exc:  # an unknown tag inside a <value>
        raise RosDecodeError(f"malformed XML-RPC {what}: {str(exc)[:200]}") from None
    except (ValueError, TypeError, ArithmeticError, KeyError, IndexError, AttributeError) as exc:
        # a value element that does not parse as its type (int, double, bigdecimal, base64, dateTime …)
        raise RosDecodeError(f"malformed XML-RPC {what}: bad value ({type(exc).__name__}: {str(exc)[:200]})") from None
    return target


def decode_xmlrpc_request(body: bytes | bytearray) -> tuple[str, tuple[Any, ...]]:
    """The method name and parameters of a ``<methodCall>``.

    Raises:
        RosDecodeError: not well-formed XML, not a method call, a value that does not parse, a DTD.
    """
    target = _unmarshal(body, "request")
    method = target.getmethodname()
    try:
        params = target.close()
    except xmlrpc.client.Fault:
        raise RosDecodeError("malformed XML-RPC request: a fault is an answer, not a call") from None
    except (xmlrpc.client.ResponseError, IndexError, ValueError, TypeError) as exc:
        raise RosDecodeError(f"malformed XML-RPC request: incomplete ({type(exc).__name__})") from None
    if not isinstance(method, str) or not method:
        raise RosDecodeError("malformed XML-RPC request: no <methodName>")
    return method, tuple(params)


def decode_xmlrpc_response(body: bytes | bytearray) -> tuple[Any, ...]:
    """The parameters of a ``<methodResponse>`` (one, for a well-behaved server).

    Raises:
        xmlrpc.client.Fault: the server answered with a fault (as the stdlib client does).
        RosDecodeError: anything else that is not a valid response.
    """
    target = _unmarshal(body, "response")
    if target.getmethodname() is not None:
        raise RosDecodeError("malformed XML-RPC response: a <methodCall> is not an answer")
    try:
        params = target.close()
    except xmlrpc.client.Fault as fault:
        if not isinstance(fault.faultCode, int) or not isinstance(fault.faultString, str):
            raise RosDecodeError(f"malformed XML-RPC fault: code {fault.faultCode!r}, string {fault.faultString!r}"[:300]) from None
        raise
    except (xmlrpc.client.ResponseError, IndexError, ValueError, TypeError, KeyError) as exc:
        raise RosDecodeError(f"malformed XML-RPC response: incomplete ({type(exc).__name__})") from None
    return tuple(params)
