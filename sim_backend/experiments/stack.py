"""The full stack as processes on loopback: emulator, bridge daemon and controller over Zenoh.

:class:`FullStack` starts ``cotrans emulate``, ``cotrans daemon`` and ``cotrans controller`` (and, when
asked, ``cotrans router`` as the Zenoh hub), opens a Zenoh session of its own that collects the
emulator's truth, the controller's status and the bridge's reports, and ends every process by PID.
``cotrans demo``, ``cotrans faults`` and ``cotrans soak`` all run on it.

Topologies:

* ``hub="bridge"`` (the demo): the bridge listens and everyone connects to it, as in a cell;
* ``hub="router"`` (faults, soak): a separate router process is the hub, so that killing the bridge
  does not also cut this process off from the emulator's ground truth.
"""

from __future__ import annotations

import functools
import json
import subprocess
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from contract.realtime import realtime_permitted
from contract.zenoh_io import Keys, ZenohConfig, open_session
from sim_backend.experiments.launch import CellAddresses, cli_process, free_port, start_emulator, stop_process

PROCESSES = ("controller", "daemon", "emulator", "router")
"""The order processes are ended in: the controller first (its stop is what a cell sees)."""


class StackError(RuntimeError):
    """A process of the stack did not start or died; the message names it and shows its output."""


class Collected:
    """Samples of one key with their arrival time (monotonic s), appended from Zenoh's thread."""

    def __init__(self) -> None:
        self.items: list[tuple[float, dict]] = []

    def __call__(self, sample: Any) -> None:
        try:
            doc = json.loads(sample.payload.to_string())
        except (ValueError, UnicodeDecodeError):
            return
        self.items.append((time.monotonic(), doc))

    @property
    def last(self) -> dict | None:
        return self.items[-1][1] if self.items else None


def set_args(sets: dict[str, Any]) -> list[str]:
    """``--set key=value`` arguments for a ``cotrans`` subcommand."""
    out = []
    for k, v in sets.items():
        out += ["--set", f"{k}={v}"]
    return out


@dataclass
class StackOptions:
    """How to start the stack."""

    scenario: str
    """Scenario name or file for the emulator."""
    profile_path: Path
    """The controller's profile (TOML)."""
    input_timeout_s: float
    """Stale-input timeout of the controller's safety layer and the bridge's watchdogs (s)."""
    faults: str = ""
    """Fault spec applied by the emulator at start."""
    robot: str = "sawyer"
    """The <robot> of the key space."""
    hub: str = "bridge"
    """``bridge`` or ``router``: which process the others connect to (see the module's docstring)."""
    record: Path | None = None
    """MCAP file to record every key to (None: no recording)."""
    plant: str = "realistic"
    """The emulator's plant profile (``realistic``, ``ideal``) or a plant TOML file."""
    emulator_args: tuple[str, ...] = ()
    """More ``cotrans emulate`` arguments."""
    realtime: bool = True
    """Run the processes under SCHED_FIFO (:data:`RT_PRIORITIES`) where this machine permits it, as a
    cell PC runs its controller and bridge. Without it, other load on a shared machine stalls the
    loop and the emulated robot alike, and the extra delay makes the hand and the robot whirl."""


RT_PRIORITIES = {"controller": 80, "controller_io": 70, "daemon": 60, "router": 55, "emulator": 50}
"""SCHED_FIFO priorities of the stack (1–99): the control tick first, then what carries its inputs
and command, then the emulated robot, whose physics catches up on a late step (it is the heaviest,
and above the others it would hold back a tick)."""

TRUTH_WAIT_S = 30.0
"""How long (s) :meth:`FullStack.start` waits for the emulator's first truth before it starts the
controller. The emulator connects to the hub before the bridge listens there, and Zenoh retries a
failed connect after 1, 2, 4, 8 s: on a loaded machine the truth once came 7 s late."""


@functools.cache
def _compile_controller_law() -> None:
    """The controller and the bridge load the compiled control law (the controller's tick, the
    bridge's command clamp) from Numba's cache; on a fresh checkout it is compiled here first (once
    per process), so neither spends its start-up compiling."""
    from controller.core import CooperativeController
    from controller.safety import CommandClamp

    ctl = CooperativeController()
    m = ctl.model
    CommandClamp(ctl.config.safety, m.velocity_limit, m.acceleration_limit, m.lower, m.upper, ctl.ts)


@dataclass
class FullStack:
    """``start()``, watch :attr:`truth`, :attr:`status`, :attr:`health`, then ``stop()``."""

    opts: StackOptions
    truth: Collected = field(default_factory=Collected)
    status: Collected = field(default_factory=Collected)
    health: Collected = field(default_factory=Collected)
    robot_state: Collected = field(default_factory=Collected)
    ft_status: Collected = field(default_factory=Collected)
    procs: dict[str, subprocess.Popen] = field(default_factory=dict)
    outputs: dict[str, str] = field(default_factory=dict)
    exit_codes: dict[str, int] = field(default_factory=dict)
    cell: CellAddresses | None = None
    recorder: Any = None

    def __post_init__(self) -> None:
        self.keys = Keys(self.opts.robot)
        self.hub_endpoint = f"tcp/127.0.0.1:{free_port()}"
        self.session: Any = None
        self._subs: list[Any] = []

    def start(self) -> None:
        """Start every process and the collecting session; raises StackError if one fails to start."""
        o, hub = self.opts, self.hub_endpoint
        loopback = '["tcp/127.0.0.1:0"]'
        _compile_controller_law()
        rt = RT_PRIORITIES if o.realtime and realtime_permitted(max(RT_PRIORITIES.values())) else None
        if o.hub == "router":
            self.procs["router"] = cli_process("router", "--listen", hub,
                                               *(("--rt-priority", str(rt["router"])) if rt else ()), drain=True)
        args = ["--scenario", o.scenario, "--connect", hub, "--robot", o.robot, "--plant", o.plant, *o.emulator_args]
        if rt:
            args += ["--set", f"rt_priority={rt['emulator']}"]
        if o.faults:
            args += ["--faults", o.faults]
        try:
            self.procs["emulator"], self.cell = start_emulator(*args)
        except RuntimeError as exc:
            raise StackError(str(exc)) from None
        cell = self.cell
        zenoh_sets = ({"zenoh.listen": f'["{hub}"]', "zenoh.connect": "[]"} if o.hub == "bridge"
                      else {"zenoh.listen": loopback, "zenoh.connect": f'["{hub}"]'})
        self.procs["daemon"] = cli_process("daemon", *set_args({
            "robot_name": o.robot, "sensor.host": "127.0.0.1", "sensor.rdt_port": cell.rdt_port,
            "sensor.http_port": cell.http_port, "robot.master_uri": cell.master_uri,
            "robot.advertise_host": "127.0.0.1", "robot.cuff": "true", **zenoh_sets,  # the emulated cell has a cuff
            "watchdog.wrench_timeout_s": o.input_timeout_s, "watchdog.joint_state_timeout_s": o.input_timeout_s,
            **({"rt_priority": rt["daemon"]} if rt else {}),
        }), drain=True)
        self.session = open_session(ZenohConfig(listen=("tcp/127.0.0.1:0",), connect=(hub,)))
        if o.record is not None:
            from bridge.live_view import LiveView
            from bridge.record import Recorder
            from controller.config import load_config

            view = LiveView(o.robot, load_config(o.profile_path))
            self.recorder = Recorder(self.session, self.keys.all, o.record, view=view)
        k = self.keys
        self._subs = [self.session.declare_subscriber(key, c) for key, c in (
            (k.emulator_truth, self.truth), (k.controller_status, self.status), (k.health, self.health),
            (k.robot_state, self.robot_state), (k.ft_status, self.ft_status))]
        # The scenario waits for a commanded robot (its first settle), so the controller starts only once
        # this session hears the emulator: a run whose truth came late recorded no grasp at all.
        self._wait_for_truth(TRUTH_WAIT_S)
        self.procs["controller"] = cli_process("controller", *set_args({
            "robot_name": o.robot, "profile": f'"{o.profile_path}"', "zenoh.listen": loopback,
            "zenoh.connect": f'["{hub}"]',
            **({"rt_priority": rt["controller"], "io_rt_priority": rt["controller_io"]} if rt else {})}), drain=True)

    def _wait_for_truth(self, within_s: float) -> None:
        """Return once the emulator's truth has arrived; raise StackError after ``within_s`` s or if a
        process died meanwhile."""
        deadline = time.monotonic() + within_s
        while self.truth.last is None:
            self._raise_if_dead()
            if time.monotonic() > deadline:
                raise StackError(f"no truth from the emulator on {self.keys.emulator_truth} in {within_s:g} s: "
                                 f"it did not connect to the hub {self.hub_endpoint}")
            time.sleep(0.05)

    def _raise_if_dead(self, expected: set[str] = frozenset()) -> None:
        """Raise StackError with its output's tail if a process exited although it was not meant to."""
        dead = self.dead(expected)
        if dead:
            raise StackError(f"the {dead[0]} exited unasked with code {self.procs[dead[0]].returncode}:\n"
                             + self.output(dead[0], 1500))

    def dead(self, expected: set[str] = frozenset()) -> list[str]:
        """Processes that exited although they were not meant to."""
        return [n for n, p in self.procs.items() if n not in expected and p.poll() is not None]

    def check(self, deadline: float, expected_dead: set[str] = frozenset()) -> dict | None:
        """The latest truth; raises StackError if a process died unasked or ``deadline`` (monotonic s)
        passed before the scenario was done."""
        self._raise_if_dead(expected_dead)
        doc = self.truth.last
        if time.monotonic() > deadline and not (doc and doc.get("done")):
            raise StackError(f"the scenario did not finish in time (phase {doc.get('phase') if doc else 'unknown'}); "
                             "is the controller engaged?")
        return doc

    def output(self, name: str, tail: int = 3000) -> str:
        proc = self.procs[name]
        return "".join(getattr(proc, "output_lines", []))[-tail:]

    def query_emulator(self, payload: str = "", timeout_s: float = 3.0) -> dict:
        """Ask ``…/emulator/faults`` (empty: read; a spec; ``reset``; ``kill <endpoint>``); its JSON reply."""
        replies = self.session.get(self.keys.emulator_faults, payload=payload, timeout=timeout_s)
        for reply in replies:
            if reply.ok is not None:
                return json.loads(reply.ok.payload.to_string())
        raise StackError(f"the emulator did not answer {payload or 'a read'!r} on {self.keys.emulator_faults}")

    def kill(self, name: str) -> float:
        """SIGKILL one process of the stack by PID (a crash, no clean-up); returns the wall-clock time."""
        import os
        import signal

        proc = self.procs[name]
        t = time.time()
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=5)
        return t

    def stop(self) -> None:
        """End every process by PID (SIGTERM, then SIGKILL), then the session; keeps their output."""
        for name in PROCESSES:
            if name in self.procs and name not in self.outputs:
                self.exit_codes[name], self.outputs[name], _ = stop_process(self.procs[name])
        for sub in self._subs:
            sub.undeclare()
        self._subs = []
        if self.recorder is not None:
            self.recorder.close()
        if self.session is not None:
            self.session.close()
            self.session = None

    def __enter__(self) -> "FullStack":
        try:
            self.start()
        except BaseException:
            self.stop()
            raise
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()
