"""The settings' error, shared by every package that loads a TOML configuration."""

from __future__ import annotations


class ConfigError(ValueError):
    """A configuration value is missing, of the wrong type or out of range.

    Attributes:
        field: dotted path of the offending field, e.g. ``"level2.f_l0_n"``.
        problem: what is wrong with it, in words.
    """

    def __init__(self, field: str, problem: str) -> None:
        self.field = field
        self.problem = problem
        super().__init__(f"config field '{field}': {problem}")
