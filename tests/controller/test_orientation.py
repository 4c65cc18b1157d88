"""Roll-pitch-yaw helpers and the roll wrap across ±180°."""

from __future__ import annotations

import math

import numpy as np
from hypothesis import given
from hypothesis import strategies as st

from tests.support.oracle.levels import OrientationBounds, TickContext
from controller.orientation import matrix_from_rpy, rpy_from_matrix, rpy_rate_matrix_inverse, wrap_angle
from controller.robot_model import KinematicState

angles = st.floats(-50.0, 50.0, allow_nan=False)


@given(angles)
def test_wrap_angle_lands_in_half_open_interval_and_keeps_the_angle(a: float) -> None:
    w = wrap_angle(a)
    assert -math.pi < w <= math.pi
    assert math.isclose(math.cos(w), math.cos(a), abs_tol=1e-9)
    assert math.isclose(math.sin(w), math.sin(a), abs_tol=1e-9)


def test_wrap_angle_maps_minus_pi_to_pi() -> None:
    assert wrap_angle(-math.pi) == math.pi
    assert wrap_angle(3 * math.pi) == math.pi


@given(st.floats(-3.1, 3.1), st.floats(-1.5, 1.5), st.floats(-3.1, 3.1))
def test_rpy_round_trips_through_the_rotation_matrix(r: float, p: float, y: float) -> None:
    rr, pp, yy = rpy_from_matrix(matrix_from_rpy(r, p, y))
    assert math.isclose(wrap_angle(rr - r), 0.0, abs_tol=1e-9)
    assert math.isclose(pp, p, abs_tol=1e-9)
    assert math.isclose(wrap_angle(yy - y), 0.0, abs_tol=1e-9)


def test_rpy_rate_inverse_undoes_the_rate_matrix() -> None:
    p, y = 0.3, -1.1
    E = np.array(
        [[math.cos(y) * math.cos(p), -math.sin(y), 0], [math.sin(y) * math.cos(p), math.cos(y), 0], [-math.sin(p), 0, 1]]
    )
    assert np.allclose(rpy_rate_matrix_inverse(p, y) @ E, np.eye(3))


def _ctx(rpy: tuple[float, float, float]) -> TickContext:
    kin = KinematicState(
        q=np.zeros(7), position=np.zeros(3), rotation=np.eye(3), rpy=np.array(rpy), J=np.eye(6, 7), Jn=np.eye(6, 7)
    )
    return TickContext(kin=kin, dq=np.zeros(7), wrench=np.zeros(6), wrench_rate=np.zeros(6), p_dot=np.zeros(6),
                       dq_cmd_prev=np.zeros(7), ts=0.02)


def test_roll_error_is_wrapped_across_plus_minus_180_degrees() -> None:
    bounds = OrientationBounds((0,), np.radians([180.0, 0, 0]), np.radians([1.0, 1.0, 1.0]))
    below, _, g_below = bounds.evaluate(_ctx((math.radians(179.5), 0.0, 0.0)))
    above, _, g_above = bounds.evaluate(_ctx((math.radians(-179.5), 0.0, 0.0)))
    # Both sit 0.5° inside a 1° bound, on opposite sides of the reference.
    assert math.isclose(below[0], math.radians(-0.5), abs_tol=1e-12)
    assert math.isclose(above[0], math.radians(-0.5), abs_tol=1e-12)
    assert g_below[0, 3] == -1.0 and g_above[0, 3] == 1.0
    outside, _, _ = bounds.evaluate(_ctx((math.radians(-178.0), 0.0, 0.0)))
    assert math.isclose(outside[0], math.radians(1.0), abs_tol=1e-12)
