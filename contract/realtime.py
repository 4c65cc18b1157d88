"""Real-time scheduling of the hot threads (Linux): SCHED_FIFO and CPU affinity, when permitted.

Used by the controller's loop thread and, optionally, the bridge daemon. Everything here is best
effort: without the privilege (CAP_SYS_NICE, or an RLIMIT_RTPRIO) the thread keeps the normal
scheduler and the caller is told why. On Linux, scheduling policy and affinity belong to a thread:
``pid 0`` is the calling thread, and threads created later inherit from their creator.

The kernel's real-time throttling (``/proc/sys/kernel/sched_rt_runtime_us``, 95 % by default) keeps
a runaway SCHED_FIFO thread from starving the machine.
"""

from __future__ import annotations

import logging
import os
from collections.abc import Iterable
from pathlib import Path

log = logging.getLogger(__name__)


def _threads_of_this_process() -> list[int]:
    try:
        return [int(t) for t in os.listdir("/proc/self/task")]
    except OSError:
        return [0]


def enter_realtime(priority: int, cpus: Iterable[int] = (), *, whole_process: bool = False) -> str:
    """Run the calling thread (or, with ``whole_process``, every thread the process has now) under
    SCHED_FIFO at ``priority`` (1–99; 0 leaves the policy alone) and on ``cpus`` (empty: any).

    Returns what was done, or why not (a permission error is logged and reported, never raised)."""
    cpus = set(cpus)
    targets = _threads_of_this_process() if whole_process else [0]
    done: list[str] = []
    if priority > 0:
        if not hasattr(os, "sched_setscheduler"):
            return "SCHED_FIFO not available on this platform"
        try:
            for tid in targets:
                os.sched_setscheduler(tid, os.SCHED_FIFO, os.sched_param(priority))
            done.append(f"SCHED_FIFO {priority}")
        except (PermissionError, OSError) as exc:
            log.warning("real-time scheduling not permitted (%s); keeping the normal scheduler", exc)
            done.append(f"SCHED_FIFO {priority} refused ({exc.strerror or exc})")
    if cpus:
        try:
            for tid in targets:
                os.sched_setaffinity(tid, cpus)
            done.append(f"CPUs {sorted(cpus)}")
        except (PermissionError, OSError, ValueError) as exc:
            log.warning("CPU affinity %s refused (%s)", sorted(cpus), exc)
            done.append(f"CPUs {sorted(cpus)} refused ({exc})")
    what = ", ".join(done) or "normal scheduler"
    return f"{what} ({'all threads' if whole_process else 'this thread'})"


CAP_SYS_NICE = 23
"""The capability bit that lets a process raise its scheduling policy (linux/capability.h)."""


def realtime_permitted(priority: int) -> bool:
    """Whether this process may put a thread under SCHED_FIFO at ``priority``, without trying it:
    CAP_SYS_NICE among the effective capabilities (root has it, unless a container took it away),
    or an RLIMIT_RTPRIO of at least ``priority``. The processes this one starts inherit both."""
    if not hasattr(os, "sched_setscheduler"):
        return False
    try:
        import resource

        soft, _ = resource.getrlimit(resource.RLIMIT_RTPRIO)
        if soft == resource.RLIM_INFINITY or soft >= priority:
            return True
    except (ImportError, AttributeError, OSError):
        pass
    try:
        status = Path("/proc/self/status").read_text()
    except OSError:
        return False
    for line in status.splitlines():
        if line.startswith("CapEff:"):
            return bool(int(line.split()[1], 16) >> CAP_SYS_NICE & 1)
    return False


def leave_realtime() -> None:
    """Put the calling thread back under the normal scheduler (SCHED_OTHER); a no-op if it is."""
    if hasattr(os, "sched_getscheduler") and os.sched_getscheduler(0) != os.SCHED_OTHER:
        try:
            os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
        except OSError as exc:  # lowering one's own priority is always allowed; say so if not
            log.warning("could not leave real-time scheduling: %s", exc)
