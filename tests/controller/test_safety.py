"""The safety layer: clamps that keep priorities, and protective stops that say why.

The clamp of a command stream (:class:`controller.safety.CommandClamp`, the bridge's, running the
law's compiled limits) and the law's input checks and latched stops (through the controller); the
engaged tick's admission of several blocks is checked on the oracle's statement of it (the law's
is held to the oracle by ``tests/controller/test_controller_law.py``).
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from contract.robot import NEUTRAL_POSE
from controller.config import SafetyConfig
from controller.core import CooperativeController, TickInputs
from controller.robot_model import SawyerModel
from controller.safety import CommandClamp, ToolJacobian
from tests.support.oracle.safety import SafetyLayer

MODEL = SawyerModel()
TS = 0.02
Q = np.array(NEUTRAL_POSE)
J_LIN = MODEL.kinematics(Q).J[:3]


def clamp(**kw) -> CommandClamp:
    return CommandClamp(SafetyConfig(**kw), MODEL.velocity_limit, MODEL.acceleration_limit, MODEL.lower, MODEL.upper,
                        TS)


def speed(dq: np.ndarray) -> float:
    return float(np.linalg.norm(J_LIN @ dq))


vectors = st.lists(st.floats(-50, 50, allow_nan=False), min_size=7, max_size=7).map(np.array)


@settings(max_examples=200, deadline=None)
@given(vectors, st.lists(st.floats(-0.3, 0.3), min_size=7, max_size=7).map(np.array))
def test_any_request_leaves_within_velocity_acceleration_and_tool_speed_limits(wish, prev) -> None:
    s = clamp()
    if speed(prev) > 0.25:  # a previous command the clamp itself could have sent
        prev = prev * (0.25 / speed(prev))
    out = s.limit(prev, wish, Q, J_LIN)
    assert np.isfinite(out).all()
    assert (np.abs(out) <= s.v_max + 1e-12).all()
    assert (np.abs(out - prev) <= s.a_max * TS + 1e-12).all()
    assert speed(out) <= 0.25 + 1e-9


def test_a_request_over_the_limits_is_scaled_along_its_own_direction() -> None:
    s = clamp()
    wish = np.array([0.0, -3.0, 0.0, 1.0, 0.0, -0.5, 0.0])  # far past the acceleration limit in one tick
    out = s.limit(np.zeros(7), wish, Q, J_LIN)
    assert np.allclose(out / np.linalg.norm(out), wish / np.linalg.norm(wish), atol=1e-9)
    assert np.linalg.norm(out) < np.linalg.norm(wish)


def test_unsaturated_request_passes_untouched() -> None:
    s = clamp()
    qdd = np.array([0.1, -0.2, 0.05, 0.0, 0.1, 0.0, -0.1])
    assert np.allclose(s.limit(np.zeros(7), TS * qdd, Q, J_LIN), TS * qdd)


def test_joint_is_not_driven_into_its_position_limit() -> None:
    s = clamp()
    q = Q.copy()
    q[0] = MODEL.upper[0]  # at the limit: no more positive velocity
    out = s.limit(np.zeros(7), np.eye(7)[0] * 0.1, q, J_LIN)
    assert out[0] <= 1e-12


def test_the_clamp_takes_the_time_since_the_last_send() -> None:
    s = clamp()
    wish = np.full(7, 0.2)
    short = s.limit(np.zeros(7), wish, Q, J_LIN)
    s.set_period(TS / 4)  # commands bunched up: a quarter of the acceleration room
    bunched = s.limit(np.zeros(7), wish, Q, J_LIN)
    assert (np.abs(bunched) <= s.a_max * TS / 4 + 1e-12).all() and np.abs(bunched).max() < np.abs(short).max()


def test_stop_decelerates_along_the_path_within_limits_and_reaches_zero() -> None:
    s = clamp()
    dq = np.array([0.5, -0.3, 0.2, 0.4, -0.6, 0.8, 1.0]) * 0.5
    trace = [dq]
    for _ in range(100):
        trace.append(s.stop_step(trace[-1]))
    trace = np.array(trace)
    assert np.allclose(trace[-1], 0.0)
    assert (np.abs(np.diff(trace, axis=0)) <= s.a_max * TS + 1e-12).all()
    # Same direction throughout: every command is a non-negative multiple of the first.
    ratios = trace[:, 0] / trace[0, 0]
    assert np.allclose(trace, ratios[:, None] * trace[0], atol=1e-12) and (np.diff(ratios) <= 1e-12).all()
    # All joints reach zero on the same tick.
    zero_ticks = {int(np.argmax(np.abs(trace[:, j]) < 1e-15)) for j in range(7)}
    assert len(zero_ticks) == 1


def test_non_finite_request_still_sends_a_finite_command() -> None:
    s = clamp()
    prev = np.full(7, 0.1)
    out = s.limit(prev, np.full(7, np.nan), Q, J_LIN)
    assert np.isfinite(out).all() and (np.abs(out) <= np.abs(prev)).all()


@pytest.mark.parametrize(
    ("q", "dq", "wrench", "ages", "code"),
    [
        (np.full(7, np.nan), np.zeros(7), np.zeros(6), (0, 0), "non_finite_joint_state"),
        (Q, np.array([0, 0, np.inf, 0, 0, 0, 0.0]), np.zeros(6), (0, 0), "non_finite_joint_state"),
        (Q, np.zeros(7), np.array([0, np.nan, 0, 0, 0, 0.0]), (0, 0), "non_finite_wrench"),
        (Q, np.zeros(7), np.zeros(6), (500_000_000, 0), "stale_joint_state"),
        (Q, np.zeros(7), np.zeros(6), (0, 200_000_000), "stale_wrench"),
        (Q, np.zeros(7), np.array([30.0, 30.0, 0, 0, 0, 0]), (0, 0), "force_limit"),
    ],
)
def test_bad_inputs_latch_a_protective_stop_with_a_reason(q, dq, wrench, ages, code) -> None:
    ctl = CooperativeController()
    now = 10**9
    out, status = ctl.tick(TickInputs(q, dq, wrench, now, now - ages[0], now - ages[1]))
    assert status.stop is not None and status.stop.code == code and status.stop.detail
    assert np.isfinite(out).all()
    _, status = ctl.tick(TickInputs(Q, np.zeros(7), np.zeros(6), now, now, now))
    assert status.stop.code == code  # latched
    ctl.reset_stop()
    _, status = ctl.tick(TickInputs(Q, np.zeros(7), np.zeros(6), now, now, now))
    assert status.stop is None


def test_force_just_under_the_limit_does_not_stop() -> None:
    _, status = CooperativeController().tick(TickInputs(Q, np.zeros(7), np.array([39.9, 0, 0, 0, 0, 0]), 0, 0, 0))
    assert status.stop is None


# --- the engaged admission of several blocks, as the oracle states it ----------------------------

def oracle_layer() -> SafetyLayer:
    return SafetyLayer(SafetyConfig(), MODEL.velocity_limit, MODEL.acceleration_limit, MODEL.lower, MODEL.upper, TS)


def test_higher_priority_contribution_is_kept_whole_when_it_fits() -> None:
    s = oracle_layer()
    high = np.zeros(7)
    high[3] = 1.0  # well inside the acceleration limit
    low = np.full(7, 40.0)  # saturates
    out = s.filter(np.zeros(7), [high, low], Q, J_LIN, protected=1)
    qdd = out / TS
    # The low contribution was scaled, the high one not: what remains of qdd beyond `high` is along `low`.
    rest = qdd - high
    assert np.allclose(rest / np.linalg.norm(rest), low / np.linalg.norm(low), atol=1e-9)


def test_levels_below_the_protected_ones_are_scaled_together() -> None:
    s = oracle_layer()
    push = np.full(7, 40.0)  # saturates
    cleanup = np.array([0.0, -30.0, 0.0, 10.0, 0.0, -5.0, 0.0])  # what level 3 does about its side effects
    out = s.filter(np.zeros(7), [push, cleanup], Q, J_LIN)
    total = push + cleanup
    qdd = out / TS
    assert np.allclose(qdd / np.linalg.norm(qdd), total / np.linalg.norm(total), atol=1e-9)


@settings(max_examples=300, deadline=None)
@given(vectors, st.lists(st.floats(-0.4, 0.4), min_size=7, max_size=7).map(np.array),
       st.lists(st.floats(-1.0, 1.0), min_size=7, max_size=7).map(np.array))
def test_the_clamp_gives_the_oracle_s_command_for_one_block(wish, prev, dq_near) -> None:
    """The bridge's clamp (the law's compiled ``clamp``) against the oracle's one-block filter, also
    near the position limits and with a last command already over the speed cap."""
    q = np.clip(Q + dq_near * 3.0, MODEL.lower, MODEL.upper)
    J = MODEL.kinematics(q).J[:3]
    ours = clamp().limit(prev, wish * TS, q, J)
    theirs = oracle_layer().filter(prev, [(wish * TS - prev) / TS], q, J)
    np.testing.assert_allclose(ours, theirs, rtol=0, atol=1e-12)


def test_a_step_that_changes_the_tool_speed_by_round_off_passes_the_speed_ball_whole() -> None:
    """At |v| = cap, a step whose effect on the tool's velocity is round-off (a null-space motion, as
    the home posture's) has a·δ of either sign by chance; when it came out positive, and the cap
    (computed as √(a·a)) a unit in the last place under |v|, the ball admitted none of the step. On a
    robustness cell this parted the law and the oracle by 0.85 mrad/s. Now it passes whole in both."""
    import math

    from controller.law.limits import ball_scale

    a = [0.13257964863613814, 0.13943616755677565, 0.10469297933871174]  # √(a·a)² < a·a by one ulp
    cap = math.sqrt(sum(x * x for x in a))
    step = [x * 1e-16 for x in a]  # m/s: along a, so a·δ > 0
    assert SafetyLayer.ball_scale(a, step, cap) == 1.0
    J = np.hstack((np.eye(3), np.zeros((3, 4))))
    prev = np.concatenate((a, np.zeros(4)))
    d = np.concatenate((np.asarray(step) / TS, np.zeros(4)))
    assert ball_scale(J, prev, TS, np.zeros(7), d, cap) == 1.0
    # a step that does change the speed is still held to the cap
    assert ball_scale(J, prev, TS, np.zeros(7), prev * 10.0, cap) < 1e-6


def test_the_compiled_tool_jacobian_is_pinocchios_linear_rows_at_any_posture() -> None:
    jacobian = ToolJacobian(MODEL)
    rng = np.random.default_rng(11)
    for _ in range(50):
        q = rng.uniform(MODEL.lower, MODEL.upper)
        assert np.allclose(jacobian(q), MODEL.kinematics(q).J[:3], atol=1e-12)
