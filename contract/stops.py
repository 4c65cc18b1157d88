"""One stop model for the cell's processes: idle → engaged → stopped (latched) → reset → idle.

The bridge daemon and the controller process each hold a :class:`StopLatch`. A protective stop
latches with its code, a sentence, the wall-clock time, and what clears it and what the operator
does next, in words (the stop's entry in :class:`contract.stop_codes.StopCode`). Nothing clears it
but an operator's reset (``cotrans reset`` or a query on ``…/bridge/reset`` and
``…/controller/reset``), and a reset is refused, with the reason, while the cause is still there:
a reset into stale inputs, a pressed e-stop or a force over the limit would only stop again, or
worse, not stop.

Both processes report ``StopLatch.as_dict()`` (in ``…/bridge/health`` and ``…/controller/status``
under ``"latch"``), and answer a reset with :meth:`ResetReply.to_json`, so ``cotrans monitor`` and
``cotrans reset`` read one format. Pure: no I/O, no clock but the one the caller passes.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from typing import Literal

from contract.stop_codes import StopCode

State = Literal["idle", "engaged", "stopped"]
"""idle: up, not moving the robot (no command yet, or waiting for inputs); engaged: commanding it;
stopped: a protective stop is latched."""


@dataclass(frozen=True)
class Stop:
    """A latched protective stop.

    Raises:
        StopCodeError: ``code`` is no stop's word (:class:`contract.stop_codes.StopCode`).
    """

    code: str
    """Short and stable, for programs: a :attr:`StopCode.word <contract.stop_codes.StopCode.word>`
    (``stale_wrench``, ``robot_estop`` …)."""
    detail: str
    """A sentence for people, with the numbers."""
    source: str
    """The process that latched it: ``bridge`` or ``controller``."""
    t_wall: float
    """When it latched (s since the epoch)."""

    def __post_init__(self) -> None:
        StopCode.of(self.code)

    @property
    def clears(self) -> str:
        """What clears the stop's cause, in words."""
        return StopCode.of(self.code).clears

    @property
    def next_step(self) -> str:
        """What the operator does next, in words."""
        return StopCode.of(self.code).next_step

    def as_dict(self) -> dict:
        return {"code": self.code, "detail": self.detail, "source": self.source, "t": self.t_wall,
                "clears": self.clears, "next_step": self.next_step}


@dataclass(frozen=True)
class ResetReply:
    """A process's answer to a reset."""

    source: str
    ok: bool
    state: State
    """The state after the reset (or, refused, the state it stays in)."""
    reason: str
    """What happened, in words: what was cleared, or why it was refused."""

    def to_json(self) -> str:
        return json.dumps({"source": self.source, "ok": self.ok, "state": self.state, "reason": self.reason})

    @classmethod
    def from_json(cls, text: str) -> "ResetReply":
        """Parse a reply; :class:`ValueError` naming what is wrong with it."""
        try:
            d = json.loads(text)
            reply = cls(str(d["source"]), bool(d["ok"]), d["state"], str(d["reason"]))
        except (json.JSONDecodeError, KeyError, TypeError) as exc:
            raise ValueError(f"not a reset reply ({exc}): {text[:80]!r}") from None
        if reply.state not in ("idle", "engaged", "stopped"):
            raise ValueError(f"a reset reply with an unknown state {reply.state!r}")
        return reply


class StopLatch:
    """The state machine of one process. Not thread-safe: one thread drives it.

    Args:
        source: the process's role, ``bridge`` or ``controller``.
    """

    def __init__(self, source: str) -> None:
        self.source = source
        self.state: State = "idle"
        self.stop: Stop | None = None
        self.stops = 0
        """Stops latched since start."""
        self.resets = 0
        """Resets that cleared a stop."""
        self.refused = 0
        """Resets refused because the cause was still there."""

    def engage(self) -> None:
        """idle → engaged (commanding the robot); no effect while stopped."""
        if self.state == "idle":
            self.state = "engaged"

    def latch(self, code: str, detail: str, t_wall: float) -> bool:
        """Latch a stop with the word ``code``; True if it is new (a second cause while stopped keeps
        the first). :class:`contract.stop_codes.StopCodeError` if no stop has that word."""
        if self.stop is not None:
            return False
        self.stop = Stop(code, detail, self.source, t_wall)
        self.state = "stopped"
        self.stops += 1
        return True

    def reset(self, cause_now: str | None) -> ResetReply:
        """The operator's reset. ``cause_now``: why the stop's cause (or any stop cause) is still
        there, in words, or None if nothing is; a reset is refused while there is one."""
        if self.stop is None:
            return ResetReply(self.source, True, self.state, "nothing was latched")
        if cause_now is not None:
            self.refused += 1
            return ResetReply(self.source, False, self.state,
                              f"refused: {cause_now} (latched {self.stop.code}; it clears when {self.stop.clears})")
        cleared = self.stop
        self.stop = None
        self.state = "idle"
        self.resets += 1
        return ResetReply(self.source, True, self.state, f"cleared {cleared.code}: {cleared.detail}")

    def as_dict(self) -> dict:
        """The state for status and health: ``state``, ``stop`` (None or :meth:`Stop.as_dict`), counters."""
        return {"state": self.state, "stop": None if self.stop is None else self.stop.as_dict(),
                "stops": self.stops, "resets": self.resets, "refused": self.refused}
