"""The operator's probes of the cell's devices and processes: read the Net F/T or the robot for a
while, and ask the bridge and the controller to reset their stops.

Each reports what came even when part of its peer is missing, and fails only on what was asked of
it. They print nothing themselves: live lines go to the ``on_line`` the caller gives, warnings to
its ``on_warning`` as they arise (the command line prints both), and the result says what happened.
"""

from __future__ import annotations

import asyncio
import json
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from contract.robot import ARM_JOINTS
from contract.stops import ResetReply
from contract.zenoh_io import Keys, ZenohConfig, open_session


class ProbeError(RuntimeError):
    """The probe could not talk to its peer at all (no master, no socket): nothing could be asked."""


@dataclass
class FtOptions:
    """What ``cotrans ft`` asks of the box."""

    host: str
    port: int
    http_port: int
    duration_s: float | None = None
    """Read this long (s); None: until cancelled."""
    rate_hz: int | None = None
    """Set the RDT output rate first (over HTTP)."""
    bias: bool = False
    buffered: bool = False
    counts_per_force: float | None = None
    counts_per_torque: float | None = None
    """Both, or neither: the calibration by hand instead of from the box's web page."""
    force_unit: str = "N"
    torque_unit: str = "Nm"


@dataclass
class Report:
    """What a probe found: the document ``--json`` prints, and the errors (warnings went to ``on_warning``)."""

    doc: dict[str, Any]
    errors: list[str] = field(default_factory=list)


async def probe_ft(o: FtOptions, on_line: Callable[[str], None] | None = None,
                   on_warning: Callable[[str], None] | None = None) -> Report:
    """Read the Net F/T's stream for ``o.duration_s``. Without its web page the stream is still read,
    in raw counts (``calibration_missing`` says why). Errors: no records at all, or a failed
    ``rate_hz`` or ``bias``. Raises :class:`ProbeError` when the stream cannot be opened."""
    from drivers.ati_netft.calibration import Calibration, fetch_calibration, set_rdt_rate
    from drivers.ati_netft.client import NetFTClient, StreamSettings
    from drivers.ati_netft.errors import NetFTError

    cal_missing: str | None = None
    errors: list[str] = []
    try:
        if o.counts_per_force is not None or o.counts_per_torque is not None:
            if o.counts_per_force is None or o.counts_per_torque is None:
                raise NetFTError("give both --counts-per-force and --counts-per-torque, or neither")
            cal = Calibration(o.counts_per_force, o.counts_per_torque, o.force_unit, o.torque_unit)
        else:
            try:
                cal = await asyncio.to_thread(fetch_calibration, o.host, o.http_port)
            except NetFTError as exc:
                cal_missing = f"{exc}; the stream is read in raw counts"
                cal = Calibration(1.0, 1.0, "N", "Nm", source="none: raw counts")
                if on_warning is not None:
                    on_warning(f"no calibration: {cal_missing}")
        if o.rate_hz is not None:
            try:
                await asyncio.to_thread(set_rdt_rate, o.host, o.rate_hz, o.http_port)
            except NetFTError as exc:
                errors.append(f"--rate {o.rate_hz}: {exc}")
        async with NetFTClient(o.host, o.port, calibration=cal, stream=StreamSettings(buffered=o.buffered)) as ft:
            if o.bias:
                try:
                    await ft.bias()
                except NetFTError as exc:
                    errors.append(f"--bias: {exc}")
            loop = asyncio.get_running_loop()
            deadline = None if o.duration_s is None else loop.time() + o.duration_s
            while deadline is None or loop.time() < deadline:
                await asyncio.sleep(0.2 if deadline is None else min(0.2, max(0.0, deadline - loop.time())))
                if on_line is not None and ft.latest is not None:
                    w, st = ft.latest.wrench, ft.stats
                    unit_f, unit_t = ("counts", "counts") if cal_missing else ("N", "N·m")
                    on_line(f"F [{w[0]:8.3f} {w[1]:8.3f} {w[2]:8.3f}] {unit_f}  T [{w[3]:7.4f} {w[4]:7.4f} {w[5]:7.4f}] {unit_t}  "
                            f"{st.rate_hz:7.1f} Hz good {st.good} lost {st.lost} ooo {st.out_of_order} "
                            f"dup {st.duplicate} bad {st.bad_datagrams} status 0x{ft.latest.status:08x}")
            stats = ft.stats.as_dict()
            latest = ft.latest
    except NetFTError as exc:
        raise ProbeError(str(exc)) from None
    if latest is None:
        errors.append(f"no RDT records from {o.host}:{o.port} ({stats['bad_datagrams']} bad datagrams)")
    keys = ("good", "lost", "out_of_order", "duplicate", "bad_datagrams", "error_status", "rate_hz")
    doc: dict[str, Any] = {k: stats[k] for k in keys}
    raw = None if latest is None else [float(x) for x in latest.wrench]
    doc["last_wrench"] = None if cal_missing else raw
    doc["last_counts"] = raw if cal_missing else None
    doc["calibration_missing"] = cal_missing
    doc["units"] = {"force": "counts", "torque": "counts"} if cal_missing else {"force": "N", "torque": "N·m"}
    doc["errors"] = errors
    return Report(doc, errors)


async def probe_robot(master: str, advertise: str, prefer_udp: bool = True, enable: bool = False,
                      duration_s: float | None = None, on_line: Callable[[str], None] | None = None,
                      on_warning: Callable[[str], None] | None = None) -> Report:
    """Read the robot's joint states (and ``/robot/state``, if it is published) for ``duration_s``;
    with ``enable``, enable it first. Errors: no complete joint states, or a failed enable. A missing
    ``/robot/state`` is a warning with the master's reason. Raises :class:`ProbeError` when the master
    or our own node cannot be reached."""
    from drivers.intera_udp.errors import InteraError
    from drivers.intera_udp.sawyer import SawyerLink

    error: str | None = None
    try:
        async with SawyerLink(master, advertise_host=advertise, prefer_udp=prefer_udp) as robot:
            if enable:
                try:
                    await robot.enable()
                except InteraError as exc:
                    error = f"--enable: {exc}"
            loop = asyncio.get_running_loop()
            deadline = None if duration_s is None else loop.time() + duration_s
            while error is None and (deadline is None or loop.time() < deadline):
                await asyncio.sleep(0.5 if deadline is None else max(0.0, min(0.5, deadline - loop.time())))
                if on_line is not None and robot.arm is not None:
                    s = robot.stats()
                    js, st = s["joint_states"], s["robot_state"] or {}
                    q = " ".join(f"{x:+.3f}" for x in robot.arm.position)
                    on_line(f"q [{q}] rad  {js['rate_hz']:6.1f} Hz {js['transport']} gaps {js['gaps']}  "
                            f"enabled {st.get('enabled')} stopped {st.get('stopped')}")
            stats = robot.stats()
            state_reason = await robot.missing_state_reason()
            last = None if robot.arm is None else [float(x) for x in robot.arm.position]
    except InteraError as exc:
        raise ProbeError(str(exc)) from None
    if error is None and last is None:
        error = (f"no complete joint states on /robot/joint_states "
                 f"({stats['joint_states']['received']} received, {stats['joint_states']['incomplete']} incomplete)")
    doc = {"joint_states": stats["joint_states"], "robot_state": stats["robot_state"],
           "robot_state_missing": state_reason, "names": list(ARM_JOINTS), "last_position": last, "error": error}
    if state_reason is not None and on_warning is not None:
        on_warning(f"no /robot/state: {state_reason}")
    return Report(doc, [] if error is None else [error])


@dataclass
class ResetOutcome:
    """The answers to a reset: each process's reply, and who did not answer (or answered garbage)."""

    replies: dict[str, ResetReply]
    missing: list[str]

    @property
    def cleared(self) -> bool:
        return not self.missing and all(r.ok for r in self.replies.values())

    def as_json(self) -> str:
        return json.dumps({"ok": self.cleared, "replies": [json.loads(r.to_json()) for r in self.replies.values()],
                           "missing": self.missing})


def request_reset(zenoh: ZenohConfig, robot: str, only: str | None = None, timeout_s: float = 3.0) -> ResetOutcome:
    """Ask the bridge and the controller of ``robot`` (or ``only`` one of them) to reset their latched
    stops; each answers for itself. A fresh session learns of the queryables within a moment, so
    who has not answered is asked again until ``timeout_s``."""
    keys = Keys(robot)
    pending = {role: key for role, key in (("bridge", keys.bridge_reset), ("controller", keys.controller_reset))
               if not only or role == only}
    replies: dict[str, ResetReply] = {}
    bad: list[str] = []
    session = open_session(zenoh)
    try:
        deadline = time.monotonic() + timeout_s
        while pending and time.monotonic() < deadline:
            for role, key in list(pending.items()):
                for r in session.get(key, timeout=max(0.5, deadline - time.monotonic())):
                    if not r.ok:
                        continue
                    try:
                        replies[role] = ResetReply.from_json(r.ok.payload.to_string())
                    except ValueError as exc:
                        bad.append(f"{role}: {exc}")
                    pending.pop(role, None)
            if pending:
                time.sleep(0.2)
    finally:
        session.close()
    missing = [f"no answer from the {role} on {key} within {timeout_s:g} s: is it running, and may this "
               f"identity reset? (under the secure profile only `operator` may)" for role, key in pending.items()]
    return ResetOutcome(replies, missing + bad)
