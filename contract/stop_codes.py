"""Every protective stop of the cell, in one table: :class:`StopCode`.

Each member is one stop: its number, its word (the member's name in lower case, ``stale_wrench``:
what ``…/bridge/health`` and ``…/controller/status`` carry as the stop's ``code``), what clears its
cause and what the operator does next, and the sentence each process that latches it writes, as a
template over named facts (``"the wrench is {wrench_age_ms:.0f} ms old (limit {wrench_timeout_ms:.0f} ms)"``).

The control law latches the numbers (its compiled code takes them as plain ints, derived from this
table when :mod:`controller.law.records` is imported); the controller's face, the bridge's watchdog
and the stop latch (:mod:`contract.stops`) read the words, the guidance and the templates here. A
new stop is one member below, and the place that latches it.

Sources: ``controller`` (the law's stops, put in words by the controller's face) and ``bridge``
(its watchdog's). Pure: no I/O.
"""

from __future__ import annotations

from enum import IntEnum
from string import Formatter
from typing import Literal, Mapping

Source = Literal["controller", "bridge"]
"""A process that latches stops."""

NO_STOP = 0
"""The law's "no stop latched" (its ``stop_code`` field and a tick's return value); no member has it."""

_RESET = "then `cotrans reset`"


class StopCodeError(ValueError):
    """A stop code, word or source the table does not have, or a detail missing one of its facts."""


class StopCode(IntEnum):
    """The protective stops, numbered; see the module docstring.

    Attributes (besides the number):
        clears: what clears the cause, in words.
        next_step: what the operator does next, in words.
        details: per source that latches it, the detail's template (:meth:`str.format` fields are
            the facts it needs, e.g. ``{force_n:.1f}`` in N).
    """

    clears: str
    next_step: str
    details: Mapping[Source, str]

    def __new__(cls, number: int, clears: str, next_step: str, details: Mapping[Source, str]) -> "StopCode":
        member = int.__new__(cls, number)
        member._value_ = number
        member.clears, member.next_step, member.details = clears, next_step, details
        return member

    # the control law's (numbers 1-11 are its stop_code field; keep them)
    NON_FINITE_JOINT_STATE = (
        1, "the joint states are finite again", f"check the robot's joint states (`cotrans robot`), {_RESET}",
        {"controller": "joint positions or velocities contain NaN or inf"})
    NON_FINITE_WRENCH = (
        2, "the wrench is finite again", f"check the sensor (`cotrans ft`), {_RESET}",
        {"controller": "the wrench contains NaN or inf"})
    STALE_JOINT_STATE = (
        3, "the joint states arrive again within their timeout", f"check the robot's network and `cotrans robot`, {_RESET}",
        {"controller": "joint states are {joint_age_ms:.0f} ms old (limit {joint_timeout_ms:.0f} ms)",
         "bridge": "no joint states for {joint_age_ms:.0f} ms"})
    STALE_WRENCH = (
        4, "the wrench arrives again within its timeout", f"check the Net F/T's power, cable and `cotrans ft`, {_RESET}",
        {"controller": "the wrench is {wrench_age_ms:.0f} ms old (limit {wrench_timeout_ms:.0f} ms)",
         "bridge": "no wrench for {wrench_age_ms:.0f} ms (limit {wrench_timeout_ms:.0f} ms)"})
    FORCE_LIMIT = (
        5, "the force drops back under the limit", f"let go of the tool and make sure nothing presses on it, {_RESET}",
        {"controller": "|F| = {force_n:.1f} N exceeds {force_limit_n:.1f} N",
         "bridge": "|F| = {force_n:.1f} N exceeds {force_limit_n:.1f} N"})
    NON_FINITE_COMMAND = (
        6, "nothing: it is the control law's own", "check the profile's gains, then `cotrans reset`",
        {"controller": "the control law produced NaN or inf; check the inputs and gains"})
    GUARD_VIOLATED = (
        7, "nothing to wait for: the reset pre-positions the tool first",
        f"move the cause of the pull away from the arm, {_RESET}",
        {"controller": "{guard_violation}"})
    ORIENTATION_LOST = (
        8, "nothing to wait for: the reset pre-positions the tool back into its bounds",
        f"make sure the load is held and nothing pulls on it, {_RESET}",
        {"controller": "{level1_violation}"})
    OUTSIDE_ALLOWED_REGION = (
        9, "the tool is inside the level-1 bounds (pre-positioning is off in the profile)",
        f"jog the robot until the tool is inside its bounds, or enable `preposition` in the profile, {_RESET}",
        {"controller": "the tool starts outside the level-1 bounds and pre-positioning is disabled; "
                       "enable it or move the robot"})
    PREPOSITION_TIMEOUT = (
        10, "nothing to wait for: the reset tries the move again", f"make sure nothing holds the arm back, {_RESET}",
        {"controller": "the tool did not reach the level-1 bounds within {preposition_timeout_s:.0f} s"})
    SINGULAR_ORIENTATION = (
        11, "nothing to wait for: the reset pre-positions the tool away from pitch ±90°",
        f"jog the tool's pitch away from ±90° if the reset stops again, {_RESET}",
        {"controller": "the tool's pitch reached ±90°, where roll and yaw rates are undefined; "
                       "move the tool away from it before the reset"})
    # the bridge's own (their numbers go nowhere: the wire carries the words)
    STALE_COMMAND = (
        12, "nothing to wait for: after the reset the bridge forwards the next command",
        f"check that the controller runs and is not stopped itself (`cotrans monitor`), {_RESET}",
        {"bridge": "no command for {command_age_ms:.0f} ms (limit {command_timeout_ms:.0f} ms)"})
    CONTROLLER_LOST = (
        13, "the controller's liveliness token is back", f"start the controller again (`cotrans controller`), {_RESET}",
        {"bridge": "the controller's liveliness token is gone"})
    ROBOT_ESTOP = (
        14, "the robot's e-stop button is released", f"release the e-stop button, {_RESET} (it resets and enables the arm)",
        {"bridge": "the robot's e-stop button is pressed"})
    ROBOT_STOPPED = (
        15, "the robot is reset (the reset does it, unless its e-stop is pressed)",
        f"find out why the robot stopped (its display, its log), {_RESET}",
        {"bridge": "the robot reports itself stopped (e-stop source {estop_source})"})
    ROBOT_ERROR = (
        16, "the robot no longer reports an error",
        "read the robot's error on its display or log, clear it there, then `cotrans reset`",
        {"bridge": "the robot reports an error"})
    ROBOT_DISABLED = (
        17, "the robot is enabled again (the reset does it)", f"find out who disabled the arm, {_RESET}",
        {"bridge": "the robot reports itself disabled"})

    @property
    def word(self) -> str:
        """The stop's word, as the status, the health and the latch carry it (``stale_wrench``)."""
        return self.name.lower()

    @classmethod
    def of(cls, code: int | str) -> "StopCode":
        """The member with this number or word.

        Raises:
            StopCodeError: no stop has it (a new stop needs its member in this table).
        """
        try:
            return _BY_WORD[code] if isinstance(code, str) else cls(code)
        except (KeyError, ValueError):
            known = ", ".join(f"{c.value} {c.word}" for c in cls)
            raise StopCodeError(f"unknown stop code {code!r}: add it to contract.stop_codes.StopCode "
                                f"(known: {known})") from None

    def facts(self, source: Source) -> tuple[str, ...]:
        """The names of the facts ``source``'s detail of this stop needs (see :meth:`detail`)."""
        return tuple(name for _, name, _, _ in Formatter().parse(self._template(source)) if name)

    def detail(self, source: Source, facts: Mapping[str, object]) -> str:
        """``source``'s sentence for this stop, from ``facts`` (extra facts are ignored).

        Raises:
            StopCodeError: ``source`` does not latch this stop, or a fact it needs is missing.
        """
        missing = [name for name in self.facts(source) if name not in facts]
        if missing:
            raise StopCodeError(f"the {source}'s detail of {self.word} needs {', '.join(missing)}, which "
                                f"its caller did not give")
        return self._template(source).format_map(facts)

    def _template(self, source: Source) -> str:
        try:
            return self.details[source]
        except KeyError:
            raise StopCodeError(f"{self.word} has no detail for the {source} (it latches only "
                                f"{', '.join(self.details)}): add one to contract.stop_codes.StopCode") from None


_BY_WORD = {code.word: code for code in StopCode}


def latched_by(source: Source) -> tuple[StopCode, ...]:
    """The stops ``source`` can latch, in number order."""
    return tuple(code for code in StopCode if source in code.details)
