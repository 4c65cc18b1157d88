"""The stop model (contract/stops.py): latched until reset, a reset refused while the cause is there,
one JSON shape for both processes; and the registry (contract/stop_codes.py): every stop either
process can latch has its number, word, guidance and detail there, and nowhere else."""

from __future__ import annotations

import numpy as np
import pytest

from bridge.site_config import WatchdogConfig
from bridge.watchdog import InputTimes, stop_cause
from contract.stop_codes import NO_STOP, StopCode, StopCodeError, latched_by
from contract.stops import ResetReply, StopLatch
from controller.config import SafetyConfig
from controller.core import CooperativeController, TickInputs
from controller.law import records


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


def test_every_stop_in_the_registry_has_a_word_guidance_and_a_detail_for_each_process_that_latches_it() -> None:
    words = [code.word for code in StopCode]
    assert len(set(words)) == len(words) and all(w == w.lower() and " " not in w for w in words)
    assert NO_STOP not in set(StopCode)
    for code in StopCode:
        assert code.clears and code.next_step.endswith(("`cotrans reset`", "(it resets and enables the arm)")), code
        assert code.details and set(code.details) <= {"controller", "bridge"}, code
        for source in code.details:
            facts = {name: 1.0 for name in code.facts(source)}
            assert code.detail(source, facts), (code, source)
        assert StopCode.of(code.word) is code and StopCode.of(int(code)) is code
        stop = StopLatch("controller")
        stop.latch(code.word, "a detail", 1.0)
        assert stop.as_dict()["stop"]["clears"] == code.clears


def test_the_law_latches_the_registry_s_numbers_and_its_face_describes_each_of_them() -> None:
    """Every stop the controller may latch is one of the law's plain-int constants, with the
    registry's number, and the controller's face puts each in words from the registry, with every
    fact its detail names."""
    ctl = CooperativeController()
    assert records.NO_STOP == NO_STOP
    for code in latched_by("controller"):
        assert getattr(records, code.name) == int(code)
        reason = ctl.describe_stop(int(code), np.array([30.0, 40.0, 0.0, 0.0, 0.0, 0.0]), 0.25, 0.3)
        assert reason.code == code.word and reason.detail and "{" not in reason.detail
    reason = ctl.describe_stop(int(StopCode.FORCE_LIMIT), np.array([30.0, 40.0, 0.0, 0.0, 0.0, 0.0]), 0.0, 0.0)
    assert reason.detail == "|F| = 50.0 N exceeds 40.0 N"


def test_the_bridge_s_causes_are_the_registry_s_words_and_details() -> None:
    w = WatchdogConfig()
    seen = InputTimes()
    seen.wrench(10.0, 0.0, 0.0, 0.0)
    code, detail = stop_cause(10.2, seen, w, None)
    assert code == StopCode.STALE_WRENCH.word
    assert detail == StopCode.STALE_WRENCH.detail("bridge", {"wrench_age_ms": 200.0, "wrench_timeout_ms": 100.0})
    assert {c.word for c in latched_by("bridge")} >= {"stale_command", "controller_lost", "robot_estop"}


def test_an_unknown_stop_code_or_word_is_refused_with_what_to_do() -> None:
    with pytest.raises(StopCodeError, match="add it to contract.stop_codes.StopCode"):
        StopCode.of(max(StopCode) + 1)
    with pytest.raises(StopCodeError, match="unknown stop code 'cosmic_ray'"):
        StopLatch("bridge").latch("cosmic_ray", "a detail", 1.0)
    with pytest.raises(StopCodeError, match="no detail for the controller"):
        StopCode.CONTROLLER_LOST.detail("controller", {})
    with pytest.raises(StopCodeError, match="needs force_n, force_limit_n"):
        StopCode.FORCE_LIMIT.detail("bridge", {})
    with pytest.raises(StopCodeError):
        CooperativeController().describe_stop(max(StopCode) + 1, np.zeros(6), 0.0, 0.0)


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
