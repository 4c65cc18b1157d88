"""The safety layer: clamps that keep priorities, and protective stops that say why."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from contract.robot import NEUTRAL_POSE
from controller.config import SafetyConfig
from controller.robot_model import SawyerModel
from controller.safety import SafetyLayer

MODEL = SawyerModel()
TS = 0.02
Q = np.array(NEUTRAL_POSE)
J_LIN = MODEL.kinematics(Q).J[:3]


def layer(**kw) -> SafetyLayer:
    cfg = SafetyConfig(**kw)
    return SafetyLayer(cfg, MODEL.velocity_limit, MODEL.acceleration_limit, MODEL.lower, MODEL.upper, TS)


def speed(dq: np.ndarray) -> float:
    return float(np.linalg.norm(J_LIN @ dq))


vectors = st.lists(st.floats(-50, 50, allow_nan=False), min_size=7, max_size=7).map(np.array)


@settings(max_examples=200, deadline=None)
@given(st.lists(vectors, min_size=1, max_size=4), st.lists(st.floats(-0.3, 0.3), min_size=7, max_size=7).map(np.array))
def test_any_request_leaves_within_velocity_acceleration_and_tool_speed_limits(contribs, prev) -> None:
    s = layer()
    if speed(prev) > 0.25:  # a previous command the layer itself could have sent
        prev = prev * (0.25 / speed(prev))
    out = s.filter(prev, contribs, Q, J_LIN)
    assert np.isfinite(out).all()
    assert (np.abs(out) <= s.v_max + 1e-12).all()
    assert (np.abs(out - prev) <= s.dv_max + 1e-12).all()
    assert speed(out) <= 0.25 + 1e-9


def test_higher_priority_contribution_is_kept_whole_when_it_fits() -> None:
    s = layer()
    high = np.zeros(7)
    high[3] = 1.0  # well inside the acceleration limit
    low = np.full(7, 40.0)  # saturates
    out = s.filter(np.zeros(7), [high, low], Q, J_LIN, protected=1)
    qdd = out / TS
    # The low contribution was scaled, the high one not: what remains of qdd beyond `high` is along `low`.
    rest = qdd - high
    assert np.allclose(rest / np.linalg.norm(rest), low / np.linalg.norm(low), atol=1e-9)


def test_levels_below_the_protected_ones_are_scaled_together() -> None:
    s = layer()
    push = np.full(7, 40.0)  # saturates
    cleanup = np.array([0.0, -30.0, 0.0, 10.0, 0.0, -5.0, 0.0])  # what level 3 does about its side effects
    out = s.filter(np.zeros(7), [push, cleanup], Q, J_LIN)
    total = push + cleanup
    qdd = out / TS
    assert np.allclose(qdd / np.linalg.norm(qdd), total / np.linalg.norm(total), atol=1e-9)


def test_unsaturated_request_passes_untouched() -> None:
    s = layer()
    qdd = np.array([0.1, -0.2, 0.05, 0.0, 0.1, 0.0, -0.1])
    assert np.allclose(s.filter(np.zeros(7), [qdd], Q, J_LIN), TS * qdd)


def test_joint_is_not_driven_into_its_position_limit() -> None:
    s = layer()
    q = Q.copy()
    q[0] = MODEL.upper[0]  # at the limit: no more positive velocity
    out = s.filter(np.zeros(7), [np.eye(7)[0] * 5.0], q, J_LIN)
    assert out[0] <= 1e-12


def test_stop_decelerates_along_the_path_within_limits_and_reaches_zero() -> None:
    s = layer()
    dq = np.array([0.5, -0.3, 0.2, 0.4, -0.6, 0.8, 1.0]) * 0.5
    s.trigger("test", "requested by the test")
    trace = [dq]
    for _ in range(100):
        trace.append(s.filter(trace[-1], [np.full(7, 100.0)], Q, J_LIN))
    trace = np.array(trace)
    assert np.allclose(trace[-1], 0.0)
    assert (np.abs(np.diff(trace, axis=0)) <= s.dv_max + 1e-12).all()
    # Same direction throughout: every command is a non-negative multiple of the first.
    ratios = trace[:, 0] / trace[0, 0]
    assert np.allclose(trace, ratios[:, None] * trace[0], atol=1e-12) and (np.diff(ratios) <= 1e-12).all()
    # All joints reach zero on the same tick.
    zero_ticks = {int(np.argmax(np.abs(trace[:, j]) < 1e-15)) for j in range(7)}
    assert len(zero_ticks) == 1


@pytest.mark.parametrize(
    ("q", "dq", "wrench", "ages", "code"),
    [
        (np.full(7, np.nan), np.zeros(7), np.zeros(6), (0.0, 0.0), "non_finite_joint_state"),
        (Q, np.array([0, 0, np.inf, 0, 0, 0, 0.0]), np.zeros(6), (0.0, 0.0), "non_finite_joint_state"),
        (Q, np.zeros(7), np.array([0, np.nan, 0, 0, 0, 0.0]), (0.0, 0.0), "non_finite_wrench"),
        (Q, np.zeros(7), np.zeros(6), (0.5, 0.0), "stale_joint_state"),
        (Q, np.zeros(7), np.zeros(6), (0.0, 0.2), "stale_wrench"),
        (Q, np.zeros(7), np.array([30.0, 30.0, 0, 0, 0, 0]), (0.0, 0.0), "force_limit"),
    ],
)
def test_bad_inputs_latch_a_protective_stop_with_a_reason(q, dq, wrench, ages, code) -> None:
    s = layer()
    s.check_inputs(q, dq, wrench, *ages)
    assert s.stopped and s.stop_reason.code == code and s.stop_reason.detail
    s.check_inputs(Q, np.zeros(7), np.zeros(6), 0.0, 0.0)
    assert s.stop_reason.code == code  # latched
    s.reset()
    assert not s.stopped


def test_force_just_under_the_limit_does_not_stop() -> None:
    s = layer()
    s.check_inputs(Q, np.zeros(7), np.array([39.9, 0, 0, 0, 0, 0]), 0.0, 0.0)
    assert not s.stopped


def test_non_finite_request_stops_and_still_sends_a_finite_command() -> None:
    s = layer()
    prev = np.full(7, 0.1)
    out = s.filter(prev, [np.full(7, np.nan)], Q, J_LIN)
    assert s.stop_reason.code == "non_finite_command"
    assert np.isfinite(out).all() and (np.abs(out) <= np.abs(prev)).all()
