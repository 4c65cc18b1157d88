"""The bridge's rules driven with timestamps, without sockets: the stop causes and their order, what
the bridge waits for at start-up, the stale-command rule, and the wrench's publish-rate bucket."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pytest

from bridge.site_config import WatchdogConfig
from bridge.watchdog import InputTimes, WrenchRate, command_cause, robot_cause, stop_cause, waiting

W = WatchdogConfig()  # 100 ms timeouts, 40 N, the controller's token required


@dataclass
class Report:
    enabled: bool = True
    stopped: bool = False
    error: bool = False
    estop_button: int = 0
    estop_source: int = 0


def fresh(now: float) -> InputTimes:
    """Every input seen just now, the controller alive, the robot enabled."""
    seen = InputTimes()
    seen.wrench(now, 1.0, 0.0, 0.0)
    seen.arm_t = now
    seen.command(now)
    seen.token(True)
    seen.robot(Report())
    return seen


def test_fresh_inputs_have_no_cause_and_each_stale_input_is_named_with_its_age() -> None:
    seen = fresh(10.0)
    assert stop_cause(10.05, seen, W, Report()) is None
    assert stop_cause(10.15, seen, W, Report()) == ("stale_wrench", "no wrench for 150 ms (limit 100 ms)")
    seen.wrench(10.15, 0.0, 0.0, 0.0)
    assert stop_cause(10.15, seen, W, Report()) == ("stale_joint_state", "no joint states for 150 ms")


def test_the_causes_come_in_order_stale_inputs_first_then_the_token_the_force_and_the_robot() -> None:
    seen = fresh(10.0)
    seen.token(False)
    seen.wrench(10.0, 30.0, 30.0, 0.0)  # |F| 42.4 N
    state = Report(stopped=True)
    assert stop_cause(10.15, seen, W, state)[0] == "stale_wrench"
    assert stop_cause(10.0, seen, W, state)[0] == "controller_lost"
    seen.token(True)
    assert stop_cause(10.0, seen, W, state) == ("force_limit", "|F| = 42.4 N exceeds 40.0 N")
    seen.wrench(10.0, 3.0, 4.0, 0.0)
    assert stop_cause(10.0, seen, W, state) == ("robot_stopped", "the robot reports itself stopped (e-stop source 0)")


def test_a_token_never_seen_or_not_required_is_no_cause() -> None:
    seen = fresh(10.0)
    seen.controller_seen = seen.controller_alive = False
    assert stop_cause(10.0, seen, W, Report()) is None
    seen.token(True)
    seen.token(False)
    assert stop_cause(10.0, seen, W, Report())[0] == "controller_lost"
    assert stop_cause(10.0, seen, WatchdogConfig(require_controller_alive=False), Report()) is None


@pytest.mark.parametrize(("report", "code"), [
    (Report(estop_button=1, stopped=True, enabled=False), "robot_estop"),
    (Report(error=True, stopped=True), "robot_error"),
    (Report(stopped=True), "robot_stopped"),
    (Report(enabled=False), "robot_disabled"),
    (Report(), None),
])
def test_the_robots_own_state_is_a_cause_once_it_has_been_enabled(report: Report, code: str | None) -> None:
    got = robot_cause(report, enabled_seen=True)
    assert (got and got[0]) == code
    assert robot_cause(report, enabled_seen=False) is None  # a robot not yet enabled is waited for
    assert robot_cause(None, enabled_seen=True) is None  # a node without /robot/state


def test_enabled_is_seen_only_from_an_enabled_unstopped_report() -> None:
    seen = InputTimes()
    seen.robot(None)
    seen.robot(Report(enabled=True, stopped=True))
    seen.robot(Report(enabled=False))
    assert not seen.robot_enabled_seen
    seen.robot(Report())
    assert seen.robot_enabled_seen


def test_start_up_waits_for_each_input_in_turn_and_then_for_nothing() -> None:
    seen = InputTimes()
    assert waiting(seen, W, Report()) == "no wrench yet"
    seen.wrench(1.0, 0.0, 0.0, 0.0)
    assert waiting(seen, W, Report()) == "no joint states yet"
    seen.arm_t = 1.0
    assert waiting(seen, W, Report()) == "the controller's liveliness token has not appeared yet"
    seen.token(True)
    assert waiting(seen, W, Report(enabled=False)) == "the robot has not reported itself enabled yet"
    assert waiting(seen, W, None) is None  # a robot that publishes no /robot/state is not waited for
    seen.robot(Report())
    assert waiting(seen, W, Report()) is None
    assert stop_cause(100.0, InputTimes(), W, None) is None  # nothing seen: nothing can be stale


def test_commands_that_stop_coming_are_a_cause_only_while_engaged() -> None:
    seen = fresh(10.0)
    assert command_cause(10.05, seen, W, has_command=True, engaged=True) is None
    assert command_cause(10.15, seen, W, has_command=True, engaged=True) == \
        ("stale_command", "no command for 150 ms (limit 100 ms)")
    assert command_cause(10.15, seen, W, has_command=True, engaged=False) is None  # idle: it only waits
    assert seen.command_stale(10.05, W, has_command=False)  # a reset dropped the command: nothing to forward


def test_a_stream_at_the_publish_rate_passes_whole_despite_its_arrival_jitter() -> None:
    rng = np.random.default_rng(0)
    t = np.sort(100.0 + np.arange(5000) * 1e-3 + rng.uniform(-3e-4, 3e-4, 5000))  # 1 kHz ± 0.3 ms
    rate = WrenchRate(1000.0)
    assert sum(rate.due(float(x)) for x in t) == 5000


def test_a_faster_stream_is_thinned_to_the_rate_and_zero_means_every_sample() -> None:
    t = 100.0 + np.arange(7000) / 7000.0  # one second of a 7 kHz box
    rate = WrenchRate(1000.0)
    assert 1000 <= sum(rate.due(float(x)) for x in t) <= 1003  # the rate, plus the bucket's burst
    unlimited = WrenchRate(0.0)
    assert sum(unlimited.due(float(x)) for x in t) == 7000
