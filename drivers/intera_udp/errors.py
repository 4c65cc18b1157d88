"""Errors of the Intera / ROS 1 driver; all derive from :class:`InteraError`."""

from __future__ import annotations

import reprlib

_SHORT = reprlib.Repr()
_SHORT.maxlevel, _SHORT.maxstring, _SHORT.maxother, _SHORT.maxlong = 2, 60, 60, 40
_SHORT.maxlist = _SHORT.maxtuple = _SHORT.maxdict = 4


def short_repr(value: object) -> str:
    """A repr of a value a peer sent, bounded in length and depth, for error messages."""
    try:
        return _SHORT.repr(value)
    except Exception:  # a repr that raises tells nothing; its type does
        return f"<{type(value).__name__}>"


class InteraError(Exception):
    """Base class of every error raised by :mod:`drivers.intera_udp`."""


class RosDecodeError(InteraError, ValueError):
    """Bytes that are not a valid ROS 1 message, connection header, UDPROS datagram, XML-RPC request
    or response; the message says what was wrong (truncated, an absurd length, bad UTF-8 …)."""


class HttpRequestError(RosDecodeError):
    """An HTTP request head (the transport of XML-RPC) that the server refuses.

    ``status`` is the HTTP status to answer with: 400 malformed or a Content-Length over the body
    limit, 405 not POST, 411 no Content-Length, 431 head too large, 501 a Transfer-Encoding,
    505 not HTTP/1.x. :attr:`too_large` marks the refusals for size."""

    def __init__(self, status: int, message: str, too_large: bool = False) -> None:
        super().__init__(message)
        self.status = status
        self.too_large = too_large
