"""Errors of the Intera / ROS 1 driver; all derive from :class:`InteraError`."""

from __future__ import annotations


class InteraError(Exception):
    """Base class of every error raised by :mod:`drivers.intera_udp`."""


class RosDecodeError(InteraError, ValueError):
    """Bytes that are not a valid ROS 1 message, connection header or UDPROS datagram; the message
    says what was wrong (truncated, an absurd length, bad UTF-8 …)."""
