"""Sequence-number tracking for a stream of numbered messages — pure, shared by the drivers.

RDT records (``rdt_sequence``) and ROS messages (``header.seq``) carry a uint32 that counts up by one
per message. :class:`SequenceTracker` decides for each arriving number whether to deliver it, and
counts what the numbers say about the link:

* the next number, or a jump ahead: delivered; the skipped numbers count as **lost**;
* the same number again: a **duplicate**, dropped;
* a number a little behind: **late** (reordered), dropped — it is older than what was delivered;
* a jump too far either way to be loss or lateness: a **resync** — the publisher started over, or
  the number itself was corrupted; tracking follows it and nothing is dropped.

One more case keeps a single corrupted number from blinding the stream: after a jump ahead of more
than ``suspect_jump``, if the next number falls back in between (just after where the stream was),
the jump was a corrupted number, not loss — its "lost" count is taken back, tracking returns to the
stream, and it counts as a resync. Without that, a flipped bit 9 makes the next 512 good messages look
late and drops them all.

Differences are taken modulo 2**32, so the wrap from 0xFFFFFFFF to 0 is the next number.
"""

from __future__ import annotations

from dataclasses import dataclass


def delta(new: int, old: int) -> int:
    """``new − old`` as a signed 32-bit difference (wrap-safe)."""
    d = (new - old) & 0xFFFF_FFFF
    return d - 0x1_0000_0000 if d >= 0x8000_0000 else d


@dataclass
class SequenceTracker:
    """Feed each message's number to :meth:`accept`; read the counters."""

    late_window: int = 1000
    """A number further behind than this is a resync, not a late message."""
    gap_limit: int = 100_000
    """A jump ahead longer than this is a resync, not loss."""
    suspect_jump: int = 16
    """A jump ahead longer than this is taken back if the next number falls back into the gap."""
    restart_at: int | None = None
    """A number the publisher starts every stream with (RDT: 1): seen behind, it is a resync."""
    lost: int = 0
    duplicates: int = 0
    late: int = 0
    resyncs: int = 0

    def __post_init__(self) -> None:
        self._last: int | None = None
        self._jump: tuple[int, int] | None = None  # (number before the jump, lost it counted)

    def reset(self) -> None:
        """Forget the last number (a new stream); the counters are kept."""
        self._last, self._jump = None, None

    def accept(self, seq: int) -> bool:
        """True if the message with number ``seq`` is to be delivered."""
        last, jump = self._last, self._jump
        self._jump = None
        if last is None:
            self._last = seq
            return True
        d = delta(seq, last)
        if d == 1:
            self._last = seq
            return True
        if d == 0:
            self.duplicates += 1
            return False
        if d < 0:
            if jump is not None and 0 < delta(seq, jump[0]) <= self.suspect_jump:
                # The jump was a corrupted number: back to the stream it interrupted.
                self.lost += delta(seq, jump[0]) - 1 - jump[1]
                self.resyncs += 1
                self._last = seq
                return True
            if seq == self.restart_at or d < -self.late_window:
                self.resyncs += 1
                self._last = seq
                return True
            self.late += 1
            return False
        if d > self.gap_limit:
            self.resyncs += 1
        else:
            self.lost += d - 1
            if d > self.suspect_jump:
                self._jump = (last, d - 1)
        self._last = seq
        return True
