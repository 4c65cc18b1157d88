"""The stop model (contract/stops.py): latched until reset, a reset refused while the cause is there,
one JSON shape for both processes, and words for every stop either process can latch."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest

from contract.stops import GUIDANCE, ResetReply, StopLatch
from controller.config import SafetyConfig
from controller.core import CooperativeController, TickInputs
from controller.law.records import STOP_WORDS

REPO = Path(__file__).resolve().parents[1]


def test_a_stop_stays_latched_with_its_first_cause_until_a_reset() -> None:
    latch = StopLatch("bridge")
    latch.engage()
    assert latch.state == "engaged"
    assert latch.latch("stale_wrench", "no wrench for 120 ms", 1.0) is True
    assert latch.latch("force_limit", "|F| = 45 N", 2.0) is False  # the first cause is kept
    latch.engage()  # no effect while stopped
    d = latch.as_dict()
    assert d["state"] == "stopped" and d["stop"]["code"] == "stale_wrench" and d["stop"]["t"] == 1.0
    assert d["stop"]["next_step"].endswith("then `cotrans reset`") and d["stops"] == 1


def test_a_reset_is_refused_while_the_cause_is_there_and_clears_once_it_is_gone() -> None:
    latch = StopLatch("controller")
    latch.latch("force_limit", "|F| = 45.0 N exceeds 40.0 N", 1.0)
    refused = latch.reset("force_limit: |F| = 44.0 N exceeds 40.0 N")
    assert (refused.ok, refused.state) == (False, "stopped")
    assert refused.reason.startswith("refused: force_limit: |F| = 44.0 N") and "clears when the force drops" in refused.reason
    ok = latch.reset(None)
    assert (ok.ok, ok.state, ok.reason) == (True, "idle", "cleared force_limit: |F| = 45.0 N exceeds 40.0 N")
    assert (latch.stops, latch.resets, latch.refused) == (1, 1, 1)
    assert latch.reset(None).reason == "nothing was latched"


def test_reset_replies_round_trip_and_a_bad_one_is_named() -> None:
    reply = ResetReply("bridge", False, "stopped", "refused: no wrench for 300 ms")
    assert ResetReply.from_json(reply.to_json()) == reply
    for bad in ("not json", '{"source": "bridge"}', '{"source": "b", "ok": true, "state": "flying", "reason": ""}'):
        with pytest.raises(ValueError, match="reset reply"):
            ResetReply.from_json(bad)


def test_every_stop_code_the_processes_can_latch_has_words_for_the_operator() -> None:
    sources = [REPO / "bridge/watchdog.py", REPO / "bridge/daemon.py"]
    codes: set[str] = set(STOP_WORDS[1:])  # every stop the control law can latch
    for path in sources:
        text = path.read_text(encoding="utf-8")
        codes |= set(re.findall(r'(?:trigger|StopReason)\(\s*"([a-z_]+)"', text))
        codes |= set(re.findall(r'return "([a-z_]+)", \(?f?"', text))
        codes |= set(re.findall(r'cause = "([a-z_]+)",', text))
    assert {"stale_wrench", "force_limit", "robot_estop", "stale_command", "preposition_timeout"} <= codes
    assert codes <= set(GUIDANCE), f"no guidance for {sorted(codes - set(GUIDANCE))}"


def test_the_controller_refuses_a_reset_into_inputs_that_would_stop_it_again() -> None:
    ctl = CooperativeController()
    q = np.radians([0.0, -60.0, 0.0, 120.0, 0.0, 30.0, 0.0])
    fresh = TickInputs(q, np.zeros(7), np.zeros(6), 10**9, 10**9, 10**9)
    assert ctl.reset_refusal(None) == "there are no joint states and wrench to check yet"
    assert ctl.reset_refusal(fresh) is None
    stale = TickInputs(q, np.zeros(7), np.zeros(6), 10**9, 10**9, 10**9 - 300_000_000)
    assert ctl.reset_refusal(stale).startswith("stale_wrench: the wrench is 300 ms old")
    limit = SafetyConfig().force_limit_n
    pressed = TickInputs(q, np.zeros(7), np.array([limit + 5.0, 0, 0, 0, 0, 0]), 10**9, 10**9, 10**9)
    assert ctl.reset_refusal(pressed).startswith("force_limit: |F| = 45.0 N")
