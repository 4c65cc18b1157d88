"""Errors of the Net F/T driver; all derive from :class:`NetFTError`."""

from __future__ import annotations

from contract.errors import ConfigError


class NetFTError(Exception):
    """Base class of every error raised by :mod:`drivers.ati_netft`."""


class NetFTConfigError(NetFTError, ConfigError):
    """A client setting out of range (:class:`~.client.StreamSettings`, :class:`~.client.ReceiveSettings`),
    named by its dotted field (``reception.drain_period_s``) with what to write instead."""


class RDTDecodeError(NetFTError, ValueError):
    """Bytes that are not a valid RDT request, record or datagram; the message says what was wrong."""


class CalibrationError(NetFTError):
    """Counts per unit are unknown: the box's /netftapi2.xml could not be read or parsed and no
    override was configured. The driver refuses to guess (1e6 is wrong for many boxes)."""


class NetFTTimeout(NetFTError, TimeoutError):
    """The sensor did not answer in time (no sample after START and its retries)."""
