"""What a run of the controller counts: the levels' and the guard's activity, and the ticks' timing.

:class:`ActivityCounts` is shared by the controller process (its status's ``ticks``,
``active_ticks`` and ``guard_active_s``) and the lockstep runs (``RunFacts``), so both count alike.
:class:`TickTimings` holds the process's cumulative histograms, which the status carries.
"""

from __future__ import annotations

from collections import deque

from contract.latency import LatencyHistogram
from controller.core import TickStatus

LATENESS_WINDOW = 5000
"""How many of the most recent ticks' lateness the status's p99 is taken over."""


class ActivityCounts:
    """Ticks counted, how many had a row of level 1 / level 2 in force, and per guard constraint."""

    def __init__(self) -> None:
        self.ticks = 0
        """Ticks counted in the window (see :meth:`count`)."""
        self.level1 = 0
        """Of those, ticks with a row of level 1 (orientation) in force."""
        self.level2 = 0
        """Of those, ticks with a row of level 2 (force) in force."""
        self.guard: dict[str, int] = {}
        """Guard constraint → ticks it was in force, over every tick counted, in the window or not."""

    def count(self, status: TickStatus, in_window: bool = True) -> None:
        """One tick's ``status``: the guard's rows always; the tick and its levels only ``in_window``
        (the controller process counts every tick; a lockstep run the ones while the hand holds on)."""
        if in_window:
            self.ticks += 1
            self.level1 += bool(status.active_in("level1"))
            self.level2 += bool(status.active_in("level2"))
        for name in status.active_in("guard"):
            self.guard[name] = self.guard.get(name, 0) + 1

    def active_ticks(self) -> dict[str, int]:
        """{"level1": ticks, "level2": ticks}, as the status reports them."""
        return {"level1": self.level1, "level2": self.level2}

    def guard_active_s(self, ts: float) -> dict[str, float]:
        """Guard constraint → how long it was in force (s) at the control period ``ts`` (s)."""
        return {k: n * ts for k, n in self.guard.items()}


class TickTimings:
    """The controller process's timing, cumulative from its start (µs bins)."""

    def __init__(self) -> None:
        self.jitter_us: deque[float] = deque(maxlen=LATENESS_WINDOW)
        """Lateness of the most recent ticks (µs): the status reports their p99, so a long run shows drift."""
        self.lateness_hist = LatencyHistogram()
        """Every tick's lateness behind when it was due."""
        self.wrench_latency_hist = LatencyHistogram()
        """RDT datagram arrival at the bridge → the wrench's arrival here."""
        self.busy_hist = LatencyHistogram()
        """Each tick's own duration, wake-up → command put."""
        self.joint_age_hist = LatencyHistogram()
        """The joint state's age when the tick's command is put: the robot's stamp → the put (wall
        clock; robot and controller on one host, or on clocks kept together by PTP or NTP)."""
        self.wrench_age_hist = LatencyHistogram()
        """The wrench's age when the tick's command is put: its newest record's arrival at the bridge
        → the put (the bridge's monotonic clock, so bridge and controller on one host)."""
        self.histograms: dict[str, LatencyHistogram] = {
            "lateness_hist": self.lateness_hist, "wrench_latency_hist": self.wrench_latency_hist,
            "busy_hist": self.busy_hist, "joint_age_hist": self.joint_age_hist, "wrench_age_hist": self.wrench_age_hist}
        """Each histogram under the name the status reports it by."""

    def count_lateness(self, lateness_ns: int) -> None:
        """One tick's lateness behind when it was due (ns): the rolling window and the histogram."""
        self.jitter_us.append(max(0, lateness_ns) * 1e-3)
        self.lateness_hist.add_ns(lateness_ns)
