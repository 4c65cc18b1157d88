"""Linux network namespaces joined by veth pairs, for tests of a robot network across hosts.

Every namespace, link and address is made by :class:`Network` and removed when it closes (deleting a
namespace deletes its ends of the veth pairs); processes started in a namespace are ended by PID
first. Needs root (CAP_NET_ADMIN); :func:`unavailable` says why not, for a skip.
"""

from __future__ import annotations

import os
import subprocess
import sys
from dataclasses import dataclass, field

from sim_backend.experiments.launch import drain_output, stop_process


def _ip(*args: str) -> None:
    out = subprocess.run(["ip", *args], capture_output=True, text=True, timeout=10)
    if out.returncode:
        raise RuntimeError(f"ip {' '.join(args)}: {out.stderr.strip()}")


def unavailable() -> str | None:
    """Why namespaces cannot be made here, or None."""
    if os.geteuid() != 0:
        return "network namespaces need root (CAP_NET_ADMIN)"
    probe = f"cot-probe-{os.getpid()}"
    try:
        _ip("netns", "add", probe)
    except (RuntimeError, FileNotFoundError, subprocess.TimeoutExpired) as exc:
        return f"cannot make a network namespace: {exc}"
    _ip("netns", "del", probe)
    return None


@dataclass
class Network:
    """Namespaces named ``<prefix>-<name>``; :meth:`link` joins two with a veth pair and /24 addresses."""

    prefix: str = field(default_factory=lambda: f"cot{os.getpid() % 100000}")
    namespaces: list[str] = field(default_factory=list)
    procs: list[subprocess.Popen] = field(default_factory=list)
    _links: int = 0

    def ns(self, name: str) -> str:
        full = f"{self.prefix}-{name}"
        if full not in self.namespaces:
            _ip("netns", "add", full)
            self.namespaces.append(full)
            _ip("-n", full, "link", "set", "lo", "up")
        return full

    def link(self, a: str, addr_a: str, b: str, addr_b: str) -> None:
        """A veth pair between namespaces ``a`` and ``b`` with ``addr_a``/24 and ``addr_b``/24."""
        self._links += 1
        va, vb = f"{self.prefix}a{self._links}", f"{self.prefix}b{self._links}"
        na, nb = self.ns(a), self.ns(b)
        _ip("link", "add", va, "type", "veth", "peer", "name", vb)
        _ip("link", "set", va, "netns", na)
        _ip("link", "set", vb, "netns", nb)
        for ns, dev, addr in ((na, va, addr_a), (nb, vb, addr_b)):
            _ip("-n", ns, "addr", "add", f"{addr}/24", "dev", dev)
            _ip("-n", ns, "link", "set", dev, "up")

    def run(self, name: str, *cmd: str, timeout_s: float = 60.0) -> subprocess.CompletedProcess:
        """Run ``cmd`` in namespace ``name`` to its end (bounded by ``timeout_s``)."""
        return subprocess.run(["ip", "netns", "exec", self.ns(name), *cmd], capture_output=True, text=True,
                              timeout=timeout_s)

    def cotrans(self, name: str, *args: str) -> subprocess.Popen:
        """``cotrans <args>`` in namespace ``name``, its output drained into ``proc.output_lines``
        (``ip netns exec`` execs the command, so the PID is cotrans's own)."""
        proc = subprocess.Popen(["ip", "netns", "exec", self.ns(name), sys.executable, "-m", "cotrans.cli", *args],
                                stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                                env={**os.environ, "PYTHONUNBUFFERED": "1"})
        drain_output(proc)
        self.procs.append(proc)
        return proc

    def listeners(self, name: str) -> list[tuple[str, str]]:
        """(protocol, local address:port) of every listening TCP and bound UDP socket in namespace ``name``."""
        out = self.run(name, "ss", "-H", "-l", "-n", "-t", "-u", timeout_s=10).stdout
        rows = []
        for line in out.splitlines():
            parts = line.split()
            if len(parts) >= 5:
                rows.append((parts[0], parts[4]))
        return rows

    def close(self) -> None:
        for proc in reversed(self.procs):
            stop_process(proc)
        self.procs.clear()
        for ns in reversed(self.namespaces):
            subprocess.run(["ip", "netns", "del", ns], capture_output=True, timeout=10)
        self.namespaces.clear()
