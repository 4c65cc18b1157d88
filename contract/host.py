"""How much of this machine's CPU its host took: the steal time a virtual machine's kernel counts in
``/proc/stat`` (time a vCPU was ready but the hypervisor ran something else). Everything in the
machine stalls then, real-time threads too, so a test that judges the control loop's outcome reads
it to tell a starved machine from a controller that failed."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

HOST_STEAL_LIMIT = 0.05
"""Above this share of the CPU time taken by the host, a run's timing says more about the host than
about the stack."""


@dataclass(frozen=True)
class CpuTimes:
    """The ``cpu`` line of ``/proc/stat``: all CPU time and the stolen part (clock ticks)."""

    total: int
    steal: int

    @classmethod
    def now(cls) -> CpuTimes:
        """Read them now; zeros where ``/proc/stat`` is not there (not Linux)."""
        try:
            fields = Path("/proc/stat").read_text().split("\n", 1)[0].split()
        except OSError:
            return cls(0, 0)
        ticks = [int(x) for x in fields[1:]]
        # user nice system idle iowait irq softirq steal [guest guest_nice: already in user and nice]
        return cls(sum(ticks[:8]), ticks[7] if len(ticks) > 7 else 0)

    def steal_since(self, before: CpuTimes) -> float:
        """The share of the CPU time since ``before`` that the host took (0–1; 0 if none passed)."""
        total = self.total - before.total
        return (self.steal - before.steal) / total if total > 0 else 0.0
