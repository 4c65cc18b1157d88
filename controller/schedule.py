"""When the controller's tick starts: on the robot's joint states, or on a timer, with a warm-up.

``trigger = "joint_states"`` (:class:`SampleSchedule`, the default): a tick starts when the joint
state stamped one period after the last tick's arrives (the bridge puts the wrench of that instant
just before it), so the tick computes on inputs as new as the network makes them and its command
carries that state's stamp, which the robot reads as the loop's delay. The robot's clock paces the
loop; a state that has not come ``trigger_wait_s`` after it was due lets the tick run on what there
is. The schedule sleeps to half the states' spacing before the tick is due.

``trigger = "timer"`` (:class:`TimerSchedule`): deadlines k·Tₛ after the start on the monotonic
clock; a late tick never shifts the grid. The thread sleeps to ``spin_s`` before a deadline, then
spins to it, releasing the GIL at every turn so Zenoh's callbacks can still land the inputs.

Both warm the tick up when ``warm_s`` allows: they wake ``warm_s`` before the tick is due, and
``prime`` runs the tick once on a scratch state with the inputs there are
(:meth:`controller.core.CooperativeController.prime`), so the real tick finds its code and data in
the caches. On the timer, under SCHED_FIFO (whose sleeps end on time) the thread then sleeps again
to ``spin_s`` before the deadline; under the normal scheduler it spins the rest of ``warm_s``.

Each schedule counts its late ticks (more than a tenth of a period behind), missed ones (periods
with no tick) and, on joint states, the ticks that ran without their sample.
"""

from __future__ import annotations

import os
import threading
import time
from typing import Callable

from controller.inputs import LatestPayload

Prime = Callable[[int], None]
"""Runs the tick once on a scratch state with the inputs at the given monotonic time (ns)."""


def wait_until(deadline_ns: int, spin_ns: int, stop: threading.Event, prime: Prime | None = None,
               warm_ns: int = 0, resleep: bool = False) -> int:
    """Sleep until ``spin_ns`` before ``deadline_ns`` (monotonic ns), then spin to it; returns the
    wake-up time (monotonic ns), early if ``stop`` is set. With ``prime``, wake ``warm_ns`` before
    the deadline instead (if that is earlier), call ``prime(now)`` and spin the rest; with ``resleep``
    (the thread runs SCHED_FIFO) sleep again after it to ``spin_ns`` before the deadline: under the
    normal scheduler a second sleep is woken late as often as the first."""
    lead_ns = spin_ns if prime is None else max(spin_ns, warm_ns)
    remaining = deadline_ns - time.monotonic_ns()
    if remaining > lead_ns:
        time.sleep((remaining - lead_ns) * 1e-9)
    now = time.monotonic_ns()
    if prime is not None:
        # Woken late (a busy machine): no time to prime without making the tick itself late.
        if deadline_ns - now > spin_ns:
            prime(now)
        now = time.monotonic_ns()
        if resleep and deadline_ns - now > spin_ns:
            time.sleep((deadline_ns - now - spin_ns) * 1e-9)
            now = time.monotonic_ns()
    while now < deadline_ns and not stop.is_set():
        os.sched_yield()  # releases the GIL: Zenoh's callback threads may land an input meanwhile
        now = time.monotonic_ns()
    return now


class TimerSchedule:
    """Ticks at deadlines k·Tₛ on the monotonic clock, the first one period after construction.

    ``period_ns``, ``spin_ns`` and ``warm_ns`` in ns; the warm-up is skipped when ``warm_ns`` is 0
    or longer than half a period. Build it on the thread that waits: it reads that thread's policy."""

    def __init__(self, period_ns: int, spin_ns: int, warm_ns: int, prime: Prime) -> None:
        self.period_ns = period_ns
        self._spin_ns = spin_ns
        self._warm_ns = warm_ns
        self._prime = prime if 0 < warm_ns <= period_ns // 2 else None
        self._resleep = hasattr(os, "sched_getscheduler") and os.sched_getscheduler(0) == os.SCHED_FIFO
        self._next_ns = time.monotonic_ns() + period_ns
        self.lateness_ns = 0
        """The last tick's start behind its deadline (ns)."""
        self.late = 0
        """Ticks that started more than a tenth of a period late."""
        self.missed = 0
        """Whole periods lost to a late wake-up (skipped; the grid is kept)."""
        self.sample_timeouts = 0
        """Always 0 here: the timer waits for no sample."""

    def wait(self, stop: threading.Event) -> int | None:
        """Wait for the next tick; its start (monotonic ns), with :attr:`lateness_ns` set, or None
        once ``stop`` is set."""
        if stop.is_set():
            return None
        period_ns = self.period_ns
        next_ns = self._next_ns
        now = wait_until(next_ns, self._spin_ns, stop, self._prime, self._warm_ns, self._resleep)
        if stop.is_set():
            return None
        lateness = now - next_ns
        if lateness > period_ns:  # whole periods lost: skip them, keep the grid
            skipped = lateness // period_ns
            self.missed += skipped
            next_ns += skipped * period_ns
        elif lateness > period_ns // 10:
            self.late += 1
        self._next_ns = next_ns + period_ns
        self.lateness_ns = lateness
        return now


class SampleSchedule:
    """Ticks on the joint state stamped one period after the last tick's (``trigger = "joint_states"``).

    The tick is due one period after the last one's sample arrived. The schedule sleeps to half the
    states' spacing before that and waits for the sample; if it has not come ``warm_ns`` before the
    tick is due, it primes the tick there, as the timer's warm-up does (unless the sample came early:
    then the tick runs at once, cold), and waits on. The tick's lateness is the wait from the
    sample's arrival to its start. Without the sample ``wait_ns`` past due (at most half a period),
    the tick runs on what there is (counted in :attr:`sample_timeouts`), and the next is due a
    period later. All times in ns; ``warm_ns`` 0 is no warm-up."""

    def __init__(self, period_ns: int, wait_ns: int, warm_ns: int, joints: LatestPayload, prime: Prime) -> None:
        self.period_ns = period_ns
        self._wait_ns = min(wait_ns, period_ns // 2)
        self._warm_ns = warm_ns
        self._joints = joints
        self._prime = prime
        self._last_stamp = 0
        self._due_ns = time.monotonic_ns()
        self.lateness_ns = 0
        """The last tick's start behind its sample's arrival, or behind its due time without it (ns)."""
        self.late = 0
        """Ticks that started more than a tenth of a period late."""
        self.missed = 0
        """Periods whose sample never came between two that did (stamps two periods or more apart)."""
        self.sample_timeouts = 0
        """Ticks that ran without their joint state (it had not come ``wait_ns`` after it was due)."""

    def wait(self, stop: threading.Event) -> int | None:
        """Wait for the next tick; its start (monotonic ns), with :attr:`lateness_ns` set, or None
        once ``stop`` is set."""
        if stop.is_set():
            return None
        joints, period_ns, warm_ns = self._joints, self.period_ns, self._warm_ns
        last_stamp, due_ns = self._last_stamp, self._due_ns
        spacing = min(joints.spacing() or period_ns, period_ns)
        lead_ns = max(spacing // 2, warm_ns)
        remaining = due_ns - lead_ns - time.monotonic_ns()
        if remaining > 0:
            time.sleep(remaining * 1e-9)
        want = last_stamp + period_ns - spacing // 2 if last_stamp else 1
        fresh = False
        if last_stamp and warm_ns > 0:
            # Prime warm_ns before the tick is due, as close to it as the timer's warm-up, unless the
            # sample came early (then the tick runs at once, cold).
            fresh = joints.wait_stamped(want, due_ns - warm_ns, stop)
            if not fresh and not stop.is_set():
                self._prime(time.monotonic_ns())
        if not fresh:
            fresh = joints.wait_stamped(want, due_ns + self._wait_ns, stop)
        if stop.is_set():
            return None
        now = time.monotonic_ns()
        with joints.lock:
            stamp, arrival = joints.stamp_ns, joints.t_ns
        if fresh:
            lateness = now - arrival
            if last_stamp and stamp - last_stamp >= 2 * period_ns - spacing // 2:
                self.missed += (stamp - last_stamp + spacing // 2) // period_ns - 1
            self._last_stamp, self._due_ns = stamp, arrival + period_ns
        else:
            self.sample_timeouts += 1
            lateness = now - due_ns
            self._last_stamp, self._due_ns = (last_stamp + period_ns if last_stamp else 0), due_ns + period_ns
        if lateness > period_ns // 10:
            self.late += 1
        self.lateness_ns = lateness
        return now


def schedule_for(trigger: str, ts: float, spin_s: float, warm_s: float, trigger_wait_s: float,
                 joints: LatestPayload, prime: Prime) -> TimerSchedule | SampleSchedule:
    """The schedule ``trigger`` names (``joint_states`` or ``timer``; ``LoopConfig``'s fields, in s)
    at the control period ``ts`` (s); its warm-up runs only when ``warm_s`` is at most half a period."""
    period_ns = int(round(ts * 1e9))
    if trigger == "joint_states":
        warm_ns = int(warm_s * 1e9) if warm_s * 2 <= ts else 0
        return SampleSchedule(period_ns, int(trigger_wait_s * 1e9), warm_ns, joints, prime)
    return TimerSchedule(period_ns, int(spin_s * 1e9), int(warm_s * 1e9), prime)
