"""The settings' error, shared by every package that loads a TOML configuration."""

from __future__ import annotations


class ConfigError(ValueError):
    """A configuration value is missing, of the wrong type or out of range.

    A package may subclass it (``ScenarioError``) to word its messages its own way; every member of
    the family names the dotted field and says what is wrong.

    Attributes:
        field: dotted path of the offending field, e.g. ``"level2.f_l0_n"``, relative to the table
            that was checked (:meth:`under` puts it under its parent's field).
        problem: what is wrong with it, and what to write instead, in words.
        source: the file (or the scenario) the value came from, when known.
    """

    def __init__(self, field: str, problem: str, source: str | None = None) -> None:
        self.field = field
        self.problem = problem
        self.source = source
        super().__init__(self.message())

    def message(self) -> str:
        """The text the error shows (``str(error)``)."""
        where = f"{self.source}: " if self.source else ""
        return f"{where}config field '{self.field}': {self.problem}"

    def under(self, table: str) -> ConfigError:
        """The same error, its field named from the parent table ``table`` (:func:`dotted`)."""
        return type(self)(dotted(table, self.field), self.problem, self.source)

    def __reduce__(self) -> tuple[type, tuple[str, str, str | None]]:  # pickled whole (multiprocessing)
        return type(self), (self.field, self.problem, self.source)


def dotted(table: str, field: str) -> str:
    """The dotted name of ``field`` inside ``table``: ``zenoh`` + ``listen`` → ``zenoh.listen``,
    ``steps`` + ``[2].ramp_s`` → ``steps[2].ramp_s``; an empty side leaves the other."""
    if not table or not field:
        return table or field
    return table + field if field.startswith("[") else f"{table}.{field}"
