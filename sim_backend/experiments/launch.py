"""Start cotrans commands as separate processes and end them by PID — for tests and benchmarks.

The emulators print their addresses on one line at start; :func:`start_emulated_ft`,
:func:`start_emulated_robot` and :func:`start_emulator` read it, so callers can bind to port 0 and
still find them.
"""

from __future__ import annotations

import os
import re
import signal
import socket
import subprocess
import sys
import threading
import time
from dataclasses import dataclass


def free_port() -> int:
    """A TCP port on 127.0.0.1 that was free a moment ago."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def cli_process(*args: str, drain: bool = False) -> subprocess.Popen:
    """``cotrans <args>`` in a new process with unbuffered, captured output.

    With ``drain`` a thread reads the output as it comes into ``proc.output_lines`` (so a long run
    never blocks on a full pipe); :func:`stop_process` returns it all the same."""
    proc = subprocess.Popen([sys.executable, "-m", "cotrans.cli", *args], stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True, env={**os.environ, "PYTHONUNBUFFERED": "1"})
    if drain:
        drain_output(proc)
    return proc


def drain_output(proc: subprocess.Popen) -> None:
    """Read ``proc``'s text output on a thread as it comes, into ``proc.output_lines`` (a list of lines,
    ``proc.output_event`` set at each new one), so that a long run never blocks on a full pipe and
    :func:`stop_process` returns it all the same; for a process started another way than
    :func:`cli_process` (its own environment, another namespace)."""
    proc.output_lines = []
    proc.output_event = threading.Event()  # set at every new line

    def read() -> None:
        for line in proc.stdout:
            proc.output_lines.append(line)
            proc.output_event.set()

    proc.output_reader = threading.Thread(target=read, daemon=True)
    proc.output_reader.start()


def stop_process(proc: subprocess.Popen, timeout_s: float = 10.0) -> tuple[int, str, float]:
    """SIGTERM by PID (SIGKILL if it hangs); returns (exit code, what it printed, seconds to exit)."""
    t0 = time.monotonic()
    if proc.poll() is None:
        os.kill(proc.pid, signal.SIGTERM)
    reader = getattr(proc, "output_reader", None)
    if reader is not None:
        try:
            proc.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            os.kill(proc.pid, signal.SIGKILL)
            proc.wait(timeout=5)
        reader.join(timeout=5)
        return proc.returncode, "".join(proc.output_lines), time.monotonic() - t0
    try:
        out, _ = proc.communicate(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        os.kill(proc.pid, signal.SIGKILL)
        out, _ = proc.communicate(timeout=5)
    return proc.returncode, out or "", time.monotonic() - t0


def start_emulated_ft(*args: str) -> tuple[subprocess.Popen, int, int | None]:
    """``cotrans emulate-ft --port 0 …``; returns (process, RDT port, HTTP port or None)."""
    proc = cli_process("emulate-ft", "--port", "0", *args)
    line = proc.stdout.readline()
    m = re.search(r"udp/[\d.]+:(\d+), HTTP (\w+)", line)
    if m is None:
        stop_process(proc)
        raise RuntimeError(f"the emulated Net F/T did not start: {line!r}")
    return proc, int(m.group(1)), int(m.group(2)) if m.group(2).isdigit() else None


def start_emulated_robot() -> tuple[subprocess.Popen, str]:
    """``cotrans emulate-robot --port 0``; returns (process, ROS master URI)."""
    proc = cli_process("emulate-robot", "--port", "0")
    line = proc.stdout.readline()
    uri = line.strip().rsplit(" ", 1)[-1]
    if not uri.startswith("http://"):
        stop_process(proc)
        raise RuntimeError(f"the emulated robot did not start: {line!r}")
    return proc, uri


@dataclass(frozen=True)
class CellAddresses:
    """Where ``cotrans emulate`` serves the hardware's endpoints."""

    rdt_port: int
    http_port: int | None
    master_uri: str


BANNER = re.compile(r"emulated cell: RDT udp/[\d.]+:(\d+), HTTP (\w+), ROS master (\S+),")


def start_emulator(*args: str, timeout_s: float = 30.0) -> tuple[subprocess.Popen, CellAddresses]:
    """``cotrans emulate --rdt-port 0 --http-port 0 --ros-port 0 …``; returns (process, addresses).

    Lines before the banner (PyBullet prints its build time when imported) are skipped."""
    proc = cli_process("emulate", "--rdt-port", "0", "--http-port", "0", "--ros-port", "0", *args, drain=True)
    deadline = time.monotonic() + timeout_s
    m = None
    while m is None:
        m = next((BANNER.search(x) for x in proc.output_lines if BANNER.search(x)), None)
        if m is None and (time.monotonic() > deadline or proc.poll() is not None):
            _, out, _ = stop_process(proc)
            raise RuntimeError(f"the emulator did not start within {timeout_s:.0f} s: {out[-2000:]!r}")
        if m is None:
            proc.output_event.wait(0.1)
            proc.output_event.clear()
    http = int(m.group(2)) if m.group(2).isdigit() else None
    return proc, CellAddresses(int(m.group(1)), http, m.group(3))
