"""Errors raised by the controller package.

Every error derives from :class:`ControllerError`, so a caller can catch the package as a whole.
Messages name what was wrong and, where it helps, what to do about it.
"""

from __future__ import annotations


class ControllerError(Exception):
    """Base class of every error raised by :mod:`controller`."""


class ConfigError(ControllerError, ValueError):
    """A controller configuration value is missing, of the wrong type or out of range.

    Attributes:
        field: dotted path of the offending field, e.g. ``"level2.f_l0_n"``.
    """

    def __init__(self, field: str, problem: str) -> None:
        self.field = field
        self.problem = problem
        super().__init__(f"config field '{field}': {problem}")


class ModelError(ControllerError):
    """The robot description could not be loaded or lacks a frame or joint the controller needs."""


class InputError(ControllerError, ValueError):
    """A tick received inputs of the wrong shape (not the same as non-finite values, which stop safely)."""
