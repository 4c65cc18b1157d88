"""The sensor's bias between grasps (controller/rebias.py, issue 25 §3): what a hand-off window takes,
what it never takes, and the hand-on signal as an enabling device, at the tracker and at the face."""

from __future__ import annotations

import numpy as np
import pytest

from contract.errors import ConfigError
from controller.config import RebiasConfig, load_config
from controller.core import CooperativeController, Phase, TickInputs
from controller.rebias import BiasTracker

TS = 0.02
NOISE = np.array([0.0125, 0.0125, 0.025, 0.00075, 0.00075, 0.00075])  # the Gamma's, as the defaults
REST = np.zeros(7)


def _feed(tracker: BiasTracker, force: np.ndarray, seconds: float, rng: np.random.Generator,
          tremor_n: float = 0.0, hand_on: bool | None = None, dq: np.ndarray = REST, t0: float = 0.0) -> np.ndarray:
    """Feed ``seconds`` of ticks: ``force`` (6,) plus the sensor's noise and, if given, a hand's tremor
    (RMS per force axis, sinusoids in 6–12 Hz); returns the last wrench the tracker gave out."""
    out = force
    phases = rng.uniform(0, 2 * np.pi, (3, 4))
    freqs = rng.uniform(6.0, 12.0, (3, 4))
    for k in range(int(round(seconds / TS))):
        t = t0 + k * TS
        w = force + NOISE * rng.standard_normal(6)
        if tremor_n:
            w[:3] += tremor_n * np.sqrt(2.0 / 4) * np.sin(2 * np.pi * freqs * t + phases).sum(axis=1)
        out = tracker.operator_wrench(w, dq, hand_on)
    return out


def _tracker(**fields: object) -> BiasTracker:
    return BiasTracker(RebiasConfig(enabled=True, **fields), TS)


def test_a_steady_drift_at_rest_is_taken_out_of_the_wrench() -> None:
    rng = np.random.default_rng(1)
    tr = _tracker()
    drift = np.array([0.3, -0.2, 0.25, 0.01, -0.01, 0.02])
    out = _feed(tr, drift, 2.0, rng)
    assert tr.count >= 1 and tr.refused == ""
    assert np.allclose(tr.offset, drift, atol=5 * NOISE / np.sqrt(50))
    assert np.linalg.norm(out[:3]) < 0.1  # what the law gets: the noise around zero


def test_a_trembling_light_grasp_at_rest_is_not_taken_for_bias() -> None:
    """A hand resting on the handle with 1 N, under F_l,0, the tool still: its tremor at rest
    (0.03 N RMS per axis, reference §4) is over twice the sensor's noise, so no window is steady."""
    rng = np.random.default_rng(2)
    tr = _tracker()
    grasp = np.array([0.6, 0.5, -0.6, 0.0, 0.0, 0.0])
    _feed(tr, grasp, 20.0, rng, tremor_n=0.03)
    assert tr.count == 0 and np.all(tr.offset == 0.0)
    assert tr.refused.startswith("not steady")


def test_a_steady_grasp_beyond_one_step_is_refused_whole() -> None:
    """Should a hand ever hold as steadily as the sensor, one re-bias takes at most max_step_n: a
    force farther from the offset is refused, not clipped, however long it is held."""
    rng = np.random.default_rng(3)
    tr = _tracker(max_step_n=0.5)
    _feed(tr, np.array([0.8, 0.0, 0.0, 0.0, 0.0, 0.0]), 20.0, rng)
    assert tr.count == 0 and np.all(tr.offset == 0.0)
    assert tr.refused.startswith("too far from the offset")


def test_what_a_steady_light_grasp_can_take_is_bounded_and_given_back_after_the_release() -> None:
    rng = np.random.default_rng(4)
    tr = _tracker(max_step_n=0.5)
    light = np.array([0.4, 0.0, 0.0, 0.0, 0.0, 0.0])
    _feed(tr, light, 5.0, rng)
    assert np.linalg.norm(tr.offset[:3]) <= 0.5  # never more than one step, held for 5 s
    after = _feed(tr, np.zeros(6), 0.02, rng)
    assert np.linalg.norm(after[:3]) <= 0.5 < 2.0  # on letting go: under F_l,0, the tool does not move
    _feed(tr, np.zeros(6), 3.0, rng)
    assert np.linalg.norm(tr.offset[:3]) < 0.05  # the next hand-off windows take it back


def test_a_force_that_creeps_while_the_tool_rests_stops_at_the_offset_cap() -> None:
    rng = np.random.default_rng(5)
    tr = _tracker(max_step_n=0.5, max_offset_n=1.5)
    refusals = []
    for k in range(12):  # +0.3 N a window, as steady as the sensor
        _feed(tr, np.array([0.3 * (k + 1), 0.0, 0.0, 0.0, 0.0, 0.0]), 1.0, rng)
        refusals.append(tr.refused)
        assert np.linalg.norm(tr.offset[:3]) <= 1.5
    assert any("cap" in r for r in refusals)


def test_a_moving_tool_is_never_re_biased() -> None:
    rng = np.random.default_rng(6)
    tr = _tracker()
    moving = np.full(7, 0.02)  # 20 mrad/s on every joint: over the 10 mrad/s of rest
    _feed(tr, np.array([0.3, 0.0, 0.0, 0.0, 0.0, 0.0]), 5.0, rng, dq=moving)
    assert tr.count == 0


def test_with_the_hand_on_signal_off_a_drift_past_a_step_is_taken() -> None:
    rng = np.random.default_rng(7)
    tr = _tracker(max_step_n=0.5)
    drift = np.array([2.5, -1.0, 0.5, 0.0, 0.0, 0.05])
    _feed(tr, drift, 2.0, rng, hand_on=False)
    assert tr.count >= 1 and np.allclose(tr.offset, drift, atol=0.02)


def test_with_the_hand_on_signal_off_a_drift_that_walks_within_the_window_is_taken() -> None:
    rng = np.random.default_rng(10)
    walking, plain = _tracker(), _tracker()
    for k in range(100):  # 0.2 N/s: far from steady against 0.0125 N of noise
        drift = np.array([1.0 + 0.004 * k, 0.0, 0.0, 0.0, 0.0, 0.0])
        walking.operator_wrench(drift + NOISE * rng.standard_normal(6), REST, False)
        plain.operator_wrench(drift + NOISE * rng.standard_normal(6), REST, None)
    assert walking.count >= 1 and abs(walking.offset[0] - 1.3) < 0.1
    assert plain.count == 0 and plain.refused.startswith("not steady")  # without the signal: refused


def test_with_the_hand_on_signal_on_nothing_is_taken() -> None:
    rng = np.random.default_rng(8)
    tr = _tracker()
    _feed(tr, np.array([0.2, 0.0, 0.0, 0.0, 0.0, 0.0]), 10.0, rng, hand_on=True)
    assert tr.count == 0


def test_the_box_s_own_bias_zeroes_the_offset() -> None:
    rng = np.random.default_rng(9)
    tr = _tracker()
    _feed(tr, np.array([0.3, 0.0, 0.0, 0.0, 0.0, 0.0]), 2.0, rng)
    assert tr.count >= 1
    tr.sensor_biased()
    assert np.all(tr.offset == 0.0)


def test_a_step_that_could_hide_a_push_past_level_2_s_threshold_is_refused_by_name() -> None:
    with pytest.raises(ConfigError, match="rebias.max_step_n"):
        load_config(overrides={"rebias.enabled": True, "rebias.max_step_n": 2.0})
    with pytest.raises(ConfigError, match="hand_on_signal"):
        load_config(overrides={"operator.hand_on_signal": "left_cuff"})
    with pytest.raises(ConfigError, match="spread_factor"):
        load_config(overrides={"rebias.spread_factor": 0.5})


def test_the_paper_profile_neither_re_biases_nor_reads_a_hand_on_signal() -> None:
    c = load_config()
    assert c.rebias.enabled is False and c.operator.hand_on_signal == ""


# --- at the controller's face, in lockstep ------------------------------------------------------------


def _controller(**overrides: object) -> CooperativeController:
    return CooperativeController(load_config(overrides={"level1.u_plus": 0.05, **overrides}))


def _home(ctrl: CooperativeController) -> np.ndarray:
    return np.radians(np.asarray(ctrl.config.level4.q0_deg, dtype=float))


def _run(ctrl: CooperativeController, wrenches, hand_on: bool | None = None, rng=None):
    """Tick the controller at its home posture, the arm held still (q fixed, dq zero), with these
    wrenches; returns the statuses and commands."""
    rng = rng or np.random.default_rng(0)
    q = _home(ctrl)
    out = []
    for k, w in enumerate(wrenches):
        ns = (k + 1) * 20_000_000
        noisy = w + NOISE * rng.standard_normal(6)
        dq_cmd, status = ctrl.tick(TickInputs(q, np.zeros(7), noisy, ns, ns, ns, ns, hand_on))
        out.append((dq_cmd, status))
    return out


def test_the_controller_re_biases_a_drift_at_rest_and_reports_it_in_its_status() -> None:
    ctrl = _controller(**{"rebias.enabled": True})
    drift = np.array([0.4, 0.0, 0.0, 0.0, 0.0, 0.0])
    runs = _run(ctrl, [drift] * 150)
    doc = runs[-1][1].to_dict()
    assert doc["rebias"]["count"] >= 1 and doc["rebias"]["enabled"] is True
    assert abs(doc["rebias"]["offset"][0] - 0.4) < 0.02
    assert "phase" in doc and "stop_count" in doc  # an older reader's keys are all still there


def test_without_re_bias_or_signal_the_status_keeps_its_old_layout() -> None:
    ctrl = _controller()
    doc = _run(ctrl, [np.zeros(6)] * 3)[-1][1].to_dict()
    assert "rebias" not in doc


def test_with_the_hand_on_signal_off_a_push_is_not_followed_and_on_it_is() -> None:
    push = np.array([6.0, 0.0, 0.0, 0.0, 0.0, 0.0])  # past F_l,0 = 2 N
    off = _controller(**{"operator.hand_on_signal": "right_cuff"})
    runs_off = _run(off, [push] * 50, hand_on=False)
    assert all(s.phase is Phase.ENGAGED for _, s in runs_off[5:])
    assert max(float(np.max(np.abs(c))) for c, _ in runs_off[5:]) < 1e-3
    on = _controller(**{"operator.hand_on_signal": "right_cuff"})
    runs_on = _run(on, [push] * 50, hand_on=True)
    assert max(float(np.max(np.abs(c))) for c, _ in runs_on[5:]) > 0.01
    stale = _controller(**{"operator.hand_on_signal": "right_cuff"})
    runs_stale = _run(stale, [push] * 50, hand_on=None)  # no fresh cuff state: as off
    assert max(float(np.max(np.abs(c))) for c, _ in runs_stale[5:]) < 1e-3


def test_with_the_hand_on_signal_off_a_force_over_the_limit_still_stops() -> None:
    ctrl = _controller(**{"operator.hand_on_signal": "right_cuff"})
    runs = _run(ctrl, [np.array([60.0, 0.0, 0.0, 0.0, 0.0, 0.0])] * 5, hand_on=False)
    assert runs[-1][1].stop is not None and runs[-1][1].stop.code == "force_limit"


def test_the_hand_on_reader_takes_a_payload_that_is_not_the_cuff_s_as_no_signal() -> None:
    from controller.inputs import HandOnSignal

    reader = HandOnSignal("right_cuff", 0.5)
    reader.put(b'{"device": "robot/cuff", "signals": {"right_cuff": true}}', 1_000)
    assert reader.value(2_000) is True
    for bad in (b"not json", b'{"signals": {"right_cuff": 1}}', b'{"signals": {}}', b"[]"):
        reader.put(bad, 3_000)
        assert reader.value(4_000) is None
