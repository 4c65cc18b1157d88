"""The bridge's rules, apart from its sockets: what its watchdogs make of when each input last came,
and how fast the wrench is put on Zenoh.

Everything here is a plain object or function of monotonic times (s) handed in, so tests drive it
with timestamps. :class:`bridge.daemon.BridgeDaemon` feeds it from the drivers and Zenoh, latches
what it finds in a :class:`contract.stops.StopLatch`, and ramps the command down with
:meth:`controller.safety.CommandClamp.stop_step`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol

from bridge.site_config import WatchdogConfig
from contract.stop_codes import StopCode

Cause = tuple[str, str]
"""A stop cause: (its :attr:`StopCode.word <contract.stop_codes.StopCode.word>`, what is wrong, in words)."""

WRENCH_BURST = 2.0
"""Tokens of the wrench publish-rate bucket: how many samples may pass back to back."""


class RobotReport(Protocol):
    """The fields of the robot's ``/robot/state`` the watchdog reads (``RobotAssemblyState``)."""

    enabled: bool
    stopped: bool
    error: bool
    estop_button: int
    estop_source: int


@dataclass
class InputTimes:
    """When each input last came (monotonic s; 0: never yet), and what came with it."""

    wrench_t: float = 0.0
    arm_t: float = 0.0
    """Joint states."""
    command_t: float = 0.0
    force_n: float = 0.0
    """|F| of the latest record (N)."""
    controller_alive: bool = False
    """The controller's liveliness token is there."""
    controller_seen: bool = False
    """The controller's token has been seen: its loss is a stop from then on."""
    robot_enabled_seen: bool = False
    """The robot has reported itself enabled: its stop, disable or error is a stop from then on."""

    def wrench(self, now: float, fx: float, fy: float, fz: float) -> None:
        """A record came at ``now`` with this force (N)."""
        self.wrench_t = now
        self.force_n = math.sqrt(fx * fx + fy * fy + fz * fz)

    def command(self, now: float) -> None:
        self.command_t = now

    def token(self, alive: bool) -> None:
        """The controller's liveliness token appeared (True) or went (False)."""
        self.controller_alive = alive
        self.controller_seen = self.controller_seen or alive

    def robot(self, state: RobotReport | None) -> None:
        """The robot's latest ``/robot/state`` (None: none yet)."""
        if state is not None and state.enabled and not state.stopped:
            self.robot_enabled_seen = True

    def command_stale(self, now: float, w: WatchdogConfig, has_command: bool) -> bool:
        """``has_command``: the bridge holds a command (none before the first, nor after a reset that
        cleared a stop)."""
        return not has_command or now - self.command_t > w.command_timeout_s


def cause(code: StopCode, **facts: object) -> Cause:
    """The bridge's cause ``code``, its detail from ``facts`` (the registry's bridge template)."""
    return code.word, code.detail("bridge", facts)


def robot_cause(state: RobotReport | None, enabled_seen: bool) -> Cause | None:
    """The robot's own state as a stop cause, once it has been enabled (see :func:`waiting`)."""
    if state is None or not enabled_seen:
        return None
    if state.estop_button == 1:  # ESTOP_BUTTON_PRESSED
        return cause(StopCode.ROBOT_ESTOP)
    if state.error:
        return cause(StopCode.ROBOT_ERROR)
    if state.stopped:
        return cause(StopCode.ROBOT_STOPPED, estop_source=state.estop_source)
    if not state.enabled:
        return cause(StopCode.ROBOT_DISABLED)
    return None


def stop_cause(now: float, seen: InputTimes, w: WatchdogConfig, state: RobotReport | None) -> Cause | None:
    """The first stop cause present at ``now`` among the inputs seen so far: a stale wrench, stale
    joint states, the controller's token gone, |F| over the limit, the robot's own stop."""
    if seen.wrench_t and now - seen.wrench_t > w.wrench_timeout_s:
        return cause(StopCode.STALE_WRENCH, wrench_age_ms=(now - seen.wrench_t) * 1e3,
                     wrench_timeout_ms=w.wrench_timeout_s * 1e3)
    if seen.arm_t and now - seen.arm_t > w.joint_state_timeout_s:
        return cause(StopCode.STALE_JOINT_STATE, joint_age_ms=(now - seen.arm_t) * 1e3)
    if w.require_controller_alive and seen.controller_seen and not seen.controller_alive:
        return cause(StopCode.CONTROLLER_LOST)
    if seen.force_n > w.force_limit_n:
        return cause(StopCode.FORCE_LIMIT, force_n=seen.force_n, force_limit_n=w.force_limit_n)
    return robot_cause(state, seen.robot_enabled_seen)


def command_cause(now: float, seen: InputTimes, w: WatchdogConfig, has_command: bool, engaged: bool) -> Cause | None:
    """Commands that stopped coming while the bridge was engaged (before the first, it only waits)."""
    if engaged and seen.command_stale(now, w, has_command):
        return cause(StopCode.STALE_COMMAND, command_age_ms=(now - seen.command_t) * 1e3,
                     command_timeout_ms=w.command_timeout_s * 1e3)
    return None


def waiting(seen: InputTimes, w: WatchdogConfig, state: RobotReport | None) -> str | None:
    """What the bridge waits for before it forwards a command (idle, not a stop), or None. A robot
    that has not published ``/robot/state`` (``state`` None) is not waited for."""
    if not seen.wrench_t:
        return "no wrench yet"
    if not seen.arm_t:
        return "no joint states yet"
    if w.require_controller_alive and not seen.controller_seen:
        return "the controller's liveliness token has not appeared yet"
    if state is not None and not seen.robot_enabled_seen:
        return "the robot has not reported itself enabled yet"
    return None


class WrenchRate:
    """The wrench's publish-rate limit: a token bucket at ``rate_hz`` holding ``burst`` tokens, so a
    stream at the rate passes whole despite its arrival jitter (a minimum spacing would drop every
    sample that comes a little early) and a faster one is thinned to the rate. ``rate_hz`` 0: no limit."""

    def __init__(self, rate_hz: float, burst: float = WRENCH_BURST) -> None:
        self.rate_hz, self.burst = rate_hz, burst
        self.tokens, self.t = burst, 0.0

    def due(self, now: float) -> bool:
        """Whether a put may happen at ``now`` (it takes a token if so)."""
        if self.rate_hz == 0:
            return True
        tokens = min(self.burst, self.tokens + (now - self.t) * self.rate_hz)
        self.t = now
        if tokens >= 1.0:
            self.tokens = tokens - 1.0
            return True
        self.tokens = tokens
        return False
