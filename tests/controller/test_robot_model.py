"""Sawyer kinematics: forward kinematics at the neutral pose and both Jacobians against finite differences."""

from __future__ import annotations

import math

import numpy as np
import pinocchio as pin
import pytest

from contract.robot import ARM_JOINTS, NEUTRAL_POSE, SAWYER_URDF
from controller.errors import ModelError
from controller.orientation import wrap_angle
from controller.robot_model import Offset, SawyerModel

RNG = np.random.default_rng(7)


def random_configurations(model: SawyerModel, count: int) -> list[np.ndarray]:
    lo, hi = model.lower * 0.8, model.upper * 0.8
    out = []
    while len(out) < count:
        q = RNG.uniform(lo, hi)
        if abs(model.kinematics(q).rpy[1]) < math.radians(70):  # stay off the RPY singularity
            out.append(q)
    return out


def test_neutral_pose_puts_the_hand_where_the_sdk_sample_says() -> None:
    kin = SawyerModel().kinematics(np.array(NEUTRAL_POSE))
    assert kin.position == pytest.approx([0.450, 0.161, 0.216], abs=2e-3)
    roll, pitch, _ = np.degrees(kin.rpy)
    assert abs(abs(roll) - 180.0) < 0.1
    assert abs(pitch) < 0.1


def test_urdf_carries_the_joint_table_limits() -> None:
    m = SawyerModel()
    assert m.lower[1] == pytest.approx(-3.8095) and m.upper[1] == pytest.approx(2.2736)
    assert m.velocity_limit == pytest.approx([1.74, 1.328, 1.957, 1.957, 3.485, 3.485, 4.545])
    assert m.upper[6] == pytest.approx(4.7124)


def test_rpy_jacobian_matches_finite_differences() -> None:
    m = SawyerModel(tool_offset=Offset((0.02, -0.01, 0.08), (0.1, 0.0, 0.3)))
    h = 1e-6
    for q in random_configurations(m, 10):
        kin = m.kinematics(q)
        J_fd = np.empty((6, 7))
        for j in range(7):
            dq = np.zeros(7)
            dq[j] = h
            a, b = m.kinematics(q + dq), m.kinematics(q - dq)
            J_fd[:3, j] = (a.position - b.position) / (2 * h)
            J_fd[3:, j] = [wrap_angle(x - y) / (2 * h) for x, y in zip(a.rpy, b.rpy)]
        assert np.abs(kin.J - J_fd).max() < 1e-5


def test_tool_frame_jacobian_matches_finite_differences() -> None:
    m = SawyerModel(sensor_offset=Offset((0.0, 0.0, 0.05)), tool_offset=Offset((0.1, 0.0, 0.02), (0.0, 0.2, 0.0)))
    h = 1e-6
    for q in random_configurations(m, 10):
        kin = m.kinematics(q)
        R = kin.rotation
        Jn_fd = np.empty((6, 7))
        for j in range(7):
            dq = np.zeros(7)
            dq[j] = h
            pa, Ra = m.tool_pose(q + dq)
            pb, Rb = m.tool_pose(q - dq)
            Jn_fd[:3, j] = R.T @ (pa - pb) / (2 * h)
            Jn_fd[3:, j] = pin.log3(Rb.T @ Ra) / (2 * h)
        assert np.abs(kin.Jn - Jn_fd).max() < 1e-5


def test_a_tool_fixed_point_s_velocity_matches_finite_differences_of_its_position() -> None:
    m = SawyerModel(tool_offset=Offset((0.02, -0.01, 0.08), (0.1, 0.0, 0.3)))
    point = np.array([0.05, -0.02, 0.07])  # tool frame
    h = 1e-6
    for q in random_configurations(m, 10):
        dq = RNG.normal(0.0, 0.5, 7)
        rotation, v = m.point_velocity(q, dq, point)
        pa, Ra = m.tool_pose(q + h * dq)
        pb, Rb = m.tool_pose(q - h * dq)
        v_fd = ((pa + Ra @ point) - (pb + Rb @ point)) / (2 * h)
        assert np.abs(v - v_fd).max() < 1e-6
        np.testing.assert_allclose(rotation, m.tool_pose(q)[1], atol=1e-12)


def test_tool_offset_moves_the_tool_frame_along_the_hand_axes() -> None:
    q = np.array(NEUTRAL_POSE)
    hand = SawyerModel().kinematics(q)
    tool = SawyerModel(tool_offset=Offset((0.0, 0.0, 0.12))).kinematics(q)
    assert tool.position == pytest.approx(hand.position + hand.rotation @ [0.0, 0.0, 0.12], abs=1e-12)


def test_joint_order_is_right_j0_to_right_j6() -> None:
    m = SawyerModel()
    assert tuple(m.model.names[i] for i in range(1, 8)) == ARM_JOINTS


def test_missing_or_broken_urdf_is_refused_with_the_path(tmp_path) -> None:
    with pytest.raises(ModelError, match="not found"):
        SawyerModel(tmp_path / "nope.urdf")
    bad = tmp_path / "bad.urdf"
    bad.write_text(SAWYER_URDF.read_text().replace('name="right_j3"', 'name="elbow"'))
    with pytest.raises(ModelError, match="right_j0"):
        SawyerModel(bad)
