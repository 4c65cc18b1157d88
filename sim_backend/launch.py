"""Start cotrans commands as separate processes and end them by PID — for tests and benchmarks.

The emulators print their addresses on their first line of output; :func:`start_emulated_ft` and
:func:`start_emulated_robot` read it, so callers can bind to port 0 and still find them.
"""

from __future__ import annotations

import os
import re
import signal
import socket
import subprocess
import sys
import time


def free_port() -> int:
    """A TCP port on 127.0.0.1 that was free a moment ago."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def cli_process(*args: str) -> subprocess.Popen:
    """``cotrans <args>`` in a new process with unbuffered, captured output."""
    return subprocess.Popen([sys.executable, "-m", "bridge.cli", *args], stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True, env={**os.environ, "PYTHONUNBUFFERED": "1"})


def stop_process(proc: subprocess.Popen, timeout_s: float = 10.0) -> tuple[int, str, float]:
    """SIGTERM by PID (SIGKILL if it hangs); returns (exit code, what it printed, seconds to exit)."""
    t0 = time.monotonic()
    if proc.poll() is None:
        os.kill(proc.pid, signal.SIGTERM)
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
