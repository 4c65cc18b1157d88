"""Errors raised by the controller package.

Every error derives from :class:`ControllerError`, so a caller can catch the package as a whole.
Messages name what was wrong and, where it helps, what to do about it. A bad profile raises
:class:`contract.errors.ConfigError`, the settings' error every package shares.
"""

from __future__ import annotations


class ControllerError(Exception):
    """Base class of every error raised by :mod:`controller`."""


class ModelError(ControllerError):
    """The robot description could not be loaded or lacks a frame or joint the controller needs."""


class InputError(ControllerError, ValueError):
    """A tick received inputs of the wrong shape (not the same as non-finite values, which stop safely)."""
