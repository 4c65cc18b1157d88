"""Fault injection on the emulator's links: what a bad network or a bad cable does to messages.

Four links, one per direction of the two hardware links:

* ``rdt`` — RDT datagrams from the sensor to its client;
* ``rdt_requests`` — RDT requests from the client to the sensor;
* ``joint_states`` — ``/robot/joint_states`` messages from the robot (UDPROS or TCPROS alike);
* ``joint_command`` — ``/robot/limb/right/joint_command`` messages to the robot.

Each link passes every message through :class:`FaultyLink`, which applies, in this order: blackout,
independent loss, bursty loss (a Gilbert–Elliott channel), corruption (bit flips) and truncation,
duplication, reordering (held back behind the next message) and latency with jitter (order kept).
Every fault it injects is counted in :class:`FaultCounters`.

A fault *spec* is text: ``link.field=value`` items separated by commas, semicolons or spaces, e.g.
``rdt.loss=0.05,joint_command.latency_ms=20,joint_command.jitter_ms=5,all.duplicate=0.01``; ``all``
means every link. ``blackout_s=2`` starts a blackout ``blackout_at_s`` seconds after the spec is
applied (0: at once).
"""

from __future__ import annotations

import asyncio
import dataclasses
import math
import random
import time
from dataclasses import dataclass, field
from typing import Callable

LINKS = ("rdt", "rdt_requests", "joint_states", "joint_command")
"""The links faults can be set on."""

Deliver = Callable[[bytes], None]


class FaultSpecError(ValueError):
    """A fault spec that cannot be applied; the message names the item and what is allowed."""


@dataclass(frozen=True)
class LinkFaults:
    """The faults of one link; all zero is a perfect link."""

    loss: float = 0.0
    """Probability that a message is lost, independently of the others."""
    burst_loss: float = 0.0
    """Long-run fraction lost in bursts (Gilbert–Elliott: every message in the bad state is lost)."""
    burst_len: float = 5.0
    """Mean length of a burst (messages); the bad state is left with probability 1/burst_len."""
    latency_ms: float = 0.0
    """Added one-way delay (ms)."""
    jitter_ms: float = 0.0
    """Uniform ± variation of the delay (ms); order is kept (a later message never overtakes)."""
    duplicate: float = 0.0
    """Probability that a message is delivered twice."""
    reorder: float = 0.0
    """Probability that a message is held back and delivered after the next one."""
    corrupt: float = 0.0
    """Probability that 1–3 random bits of a message are flipped."""
    truncate: float = 0.0
    """Probability that a message is cut short at a random length."""
    blackout_s: float = 0.0
    """Length of a blackout (s): nothing passes."""
    blackout_at_s: float = 0.0
    """When the blackout starts, in s after these faults are applied."""

    def validate(self, link: str) -> None:
        for f in ("loss", "burst_loss", "duplicate", "reorder", "corrupt", "truncate"):
            v = getattr(self, f)
            if not 0.0 <= v <= 1.0:
                raise FaultSpecError(f"{link}.{f} is a probability, 0–1; got {v}")
        if not 0.0 <= self.burst_loss < 1.0:
            raise FaultSpecError(f"{link}.burst_loss must be below 1; got {self.burst_loss}")
        if not (math.isfinite(self.burst_len) and self.burst_len >= 1.0):  # nan would pass "< 1" unnoticed
            raise FaultSpecError(f"{link}.burst_len is a mean length in messages, finite and ≥ 1; got {self.burst_len}")
        for f in ("latency_ms", "jitter_ms", "blackout_s", "blackout_at_s"):
            v = getattr(self, f)
            if not (math.isfinite(v) and v >= 0.0):
                raise FaultSpecError(f"{link}.{f} must be a finite number ≥ 0; got {v}")
        if self.jitter_ms > self.latency_ms:
            raise FaultSpecError(f"{link}.jitter_ms ({self.jitter_ms}) cannot exceed latency_ms ({self.latency_ms})")

    @property
    def active(self) -> bool:
        return self != LinkFaults()


FIELDS = tuple(f.name for f in dataclasses.fields(LinkFaults))


def parse_spec(spec: str, base: dict[str, LinkFaults] | None = None) -> dict[str, LinkFaults]:
    """Faults per link from a spec, on top of ``base`` (all links perfect when omitted)."""
    return _parse(spec, base)[0]


def _parse(spec: str, base: dict[str, LinkFaults] | None) -> tuple[dict[str, LinkFaults], set[str]]:
    out = dict(base) if base is not None else {name: LinkFaults() for name in LINKS}
    touched: set[str] = set()
    for item in spec.replace(";", ",").replace(" ", ",").split(","):
        item = item.strip()
        if not item:
            continue
        if "=" not in item or "." not in item.split("=", 1)[0]:
            raise FaultSpecError(f"fault item {item!r}: write link.field=value, e.g. rdt.loss=0.05")
        key, raw = item.split("=", 1)
        link, name = key.strip().split(".", 1)
        links = LINKS if link == "all" else (link,)
        if link != "all" and link not in LINKS:
            raise FaultSpecError(f"fault item {item!r}: unknown link {link!r}; links are {', '.join(LINKS)} or all")
        if name not in FIELDS:
            raise FaultSpecError(f"fault item {item!r}: unknown field {name!r}; fields are {', '.join(FIELDS)}")
        try:
            value = float(raw)
        except ValueError:
            raise FaultSpecError(f"fault item {item!r}: {raw!r} is not a number") from None
        for ln in links:
            out[ln] = dataclasses.replace(out[ln], **{name: value})
            touched.add(ln)
    for ln, faults in out.items():
        faults.validate(ln)
    return out, touched


def describe(faults: dict[str, LinkFaults]) -> str:
    """The spec that gives ``faults`` (only the fields that differ from a perfect link)."""
    default = LinkFaults()
    items = [f"{ln}.{f}={_exact(getattr(lf, f))}" for ln, lf in faults.items() for f in FIELDS
             if getattr(lf, f) != getattr(default, f)]
    return ",".join(items) or "none"


def _exact(value: float) -> str:
    """``value`` short (``5``, ``0.05``) where that is exact, else every digit it needs to parse back."""
    short = f"{value:g}"
    return short if float(short) == value else repr(value)


@dataclass
class FaultCounters:
    """What a link did to the messages offered to it."""

    offered: int = 0
    delivered: int = 0
    """Deliveries, duplicates included."""
    lost: int = 0
    """Dropped by independent loss."""
    lost_burst: int = 0
    """Dropped in a Gilbert–Elliott burst."""
    blacked_out: int = 0
    """Dropped during a blackout."""
    corrupted: int = 0
    truncated: int = 0
    duplicated: int = 0
    reordered: int = 0
    delayed: int = 0
    """Messages given added latency."""

    def as_dict(self) -> dict[str, int]:
        return dataclasses.asdict(self)

    @property
    def dropped(self) -> int:
        return self.lost + self.lost_burst + self.blacked_out


@dataclass
class _Held:
    data: bytes
    deliver: Deliver
    handle: asyncio.TimerHandle | None = None


class FaultyLink:
    """One direction of one link: offer each message with :meth:`send`.

    Delays use the running asyncio loop's timers, so :meth:`send` must be called from that loop
    (every emulator endpoint is an asyncio protocol). Without faults a message is delivered at once.
    """

    REORDER_HOLD_S = 0.05
    """A held-back message goes out anyway after this long if no next message comes."""

    def __init__(self, name: str, faults: LinkFaults | None = None, seed: int = 0,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.name = name
        self.counters = FaultCounters()
        self._rng = random.Random(f"{seed}:{name}")
        self._clock = clock
        self._bad = False  # Gilbert–Elliott state
        self._last_due = 0.0
        self._in_flight = 0
        """Messages scheduled for later and not yet delivered."""
        self._held: _Held | None = None
        self.configure(faults or LinkFaults())

    def configure(self, faults: LinkFaults) -> None:
        """Apply new faults from now on (a blackout in them starts ``blackout_at_s`` from now)."""
        faults.validate(self.name)
        self.faults = faults
        now = self._clock()
        self.blackout = (now + faults.blackout_at_s, now + faults.blackout_at_s + faults.blackout_s) \
            if faults.blackout_s > 0 else None
        lf = faults
        self._ge_leave = 1.0 / lf.burst_len
        # stationary P(bad) = p / (p + r) = burst_loss  →  p = burst_loss · r / (1 − burst_loss)
        self._ge_enter = lf.burst_loss * self._ge_leave / (1.0 - lf.burst_loss) if lf.burst_loss > 0 else 0.0

    def send(self, data: bytes, deliver: Deliver) -> None:
        """Offer one message; ``deliver`` is called with what comes out (0, 1 or 2 times, maybe later)."""
        c, f, rng = self.counters, self.faults, self._rng
        c.offered += 1
        now = self._clock()
        if self.blackout is not None and self.blackout[0] <= now < self.blackout[1]:
            c.blacked_out += 1
            return
        if f.loss and rng.random() < f.loss:
            c.lost += 1
            return
        if self._ge_enter:
            self._bad = (rng.random() >= self._ge_leave) if self._bad else (rng.random() < self._ge_enter)
            if self._bad:
                c.lost_burst += 1
                return
        if f.corrupt and data and rng.random() < f.corrupt:
            buf = bytearray(data)
            for _ in range(rng.randint(1, 3)):
                i = rng.randrange(len(buf) * 8)
                buf[i >> 3] ^= 1 << (i & 7)
            data = bytes(buf)
            c.corrupted += 1
        if f.truncate and len(data) > 1 and rng.random() < f.truncate:
            data = data[: rng.randrange(1, len(data))]
            c.truncated += 1
        copies = 1
        if f.duplicate and rng.random() < f.duplicate:
            copies = 2
            c.duplicated += 1
        held, self._held = self._held, None
        if f.reorder and held is None and rng.random() < f.reorder:
            c.reordered += 1
            self._held = _Held(data, deliver)
            self._held.handle = asyncio.get_running_loop().call_later(self.REORDER_HOLD_S, self._release_held)
            return
        for _ in range(copies):
            self._schedule(data, deliver)
        if held is not None:  # the held-back one goes out right after the message that overtook it
            if held.handle is not None:
                held.handle.cancel()
            self._schedule(held.data, held.deliver)

    def _release_held(self) -> None:
        held, self._held = self._held, None
        if held is not None:
            self._schedule(held.data, held.deliver)

    def _schedule(self, data: bytes, deliver: Deliver) -> None:
        f = self.faults
        loop = asyncio.get_running_loop()
        if not f.latency_ms:
            if self._in_flight:  # messages delayed before a reconfiguration go first, due or not
                self._last_due += 1e-6
                self._in_flight += 1
                loop.call_at(self._last_due, self._out_later, data, deliver)
            else:
                self._out(data, deliver)
            return
        delay = (f.latency_ms + self._rng.uniform(-f.jitter_ms, f.jitter_ms)) * 1e-3
        # Strictly after the previous one: never overtake it, and timers due at the same instant
        # have no defined order.
        due = max(loop.time() + delay, self._last_due + 1e-6)
        self._last_due = due
        self.counters.delayed += 1
        self._in_flight += 1
        loop.call_at(due, self._out_later, data, deliver)

    def _out_later(self, data: bytes, deliver: Deliver) -> None:
        self._in_flight -= 1
        self._out(data, deliver)

    def _out(self, data: bytes, deliver: Deliver) -> None:
        self.counters.delivered += 1
        try:
            deliver(data)
        except OSError:  # a closed socket at shutdown: the message is simply not sent
            pass


@dataclass
class FaultPlan:
    """The four links of an emulator, configured together."""

    seed: int = 0
    links: dict[str, FaultyLink] = field(default_factory=dict)

    def __post_init__(self) -> None:
        for name in LINKS:
            self.links.setdefault(name, FaultyLink(name, seed=self.seed))

    def apply(self, spec: str) -> dict[str, LinkFaults]:
        """Parse ``spec`` on top of the current faults and apply it to every link it names (a
        blackout in it starts counting now); the other links keep theirs untouched."""
        faults, touched = _parse(spec, self.current())
        for name in touched:
            self.links[name].configure(faults[name])
        return faults

    def reset(self) -> None:
        """All links perfect again (counters kept)."""
        for link in self.links.values():
            link.configure(LinkFaults())

    def current(self) -> dict[str, LinkFaults]:
        return {name: link.faults for name, link in self.links.items()}

    def report(self) -> dict:
        """Faults and counters per link, JSON-ready."""
        return {
            "spec": describe(self.current()),
            "links": {name: {"faults": dataclasses.asdict(link.faults), "counters": link.counters.as_dict()}
                      for name, link in self.links.items()},
        }
