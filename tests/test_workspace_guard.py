"""Workspace constraints of the guard level (issue 9, in progress): each σ and gradient against
finite differences, rows that enter only when active, and the divergence they are there to prevent."""

from __future__ import annotations

import math

import numpy as np
import pytest

from controller.config import GuardConfig, load_config
from controller.core import CooperativeController, guard_constraints
from controller.errors import ConfigError
from controller.levels import (
    FenceConstraint,
    RadiusConstraint,
    ReachConstraint,
    TickContext,
    smallest_singular_value_gradient,
    world_jacobian,
)
from controller.robot_model import NEUTRAL_POSE, SawyerModel

MODEL = SawyerModel()


def context(q: np.ndarray, dq: np.ndarray | None = None) -> TickContext:
    kin = MODEL.kinematics(np.array(q, dtype=float))
    dq = np.zeros(7) if dq is None else dq
    return TickContext(kin, dq, np.zeros(6), np.zeros(6), kin.J @ dq, np.zeros(7), 0.02)


def numeric_gradient(constraint, q: np.ndarray, h: float = 1e-6) -> np.ndarray:
    rows = []
    for i in range(7):
        e = np.zeros(7)
        e[i] = h
        rows.append((constraint.evaluate(context(q + e))[0] - constraint.evaluate(context(q - e))[0]) / (2 * h))
    return np.array(rows).T


def poses(n: int = 4) -> list[np.ndarray]:
    rng = np.random.default_rng(7)
    return [np.array(NEUTRAL_POSE) + rng.normal(0.0, 0.4, 7) for _ in range(n)]


def test_the_world_jacobian_columns_are_axis_cross_lever_and_axis() -> None:
    q = poses(1)[0]
    jac = world_jacobian(MODEL.kinematics(q))
    p = MODEL.kinematics(q).position
    for k in range(7):
        z = jac[3:, k]
        origin = MODEL.joint_origin(f"right_j{k}", q)
        assert np.allclose(jac[:3, k], np.cross(z, p - origin), atol=1e-9)


@pytest.mark.parametrize("q", poses())
def test_the_smallest_singular_value_gradient_is_exact(q: np.ndarray) -> None:
    def s_min(x: np.ndarray) -> float:
        return smallest_singular_value_gradient(world_jacobian(MODEL.kinematics(x)), 0.3)[0]

    _, grad = smallest_singular_value_gradient(world_jacobian(MODEL.kinematics(q)), 0.3)
    h = 1e-6
    fd = np.array([(s_min(q + h * e) - s_min(q - h * e)) / (2 * h) for e in np.eye(7)])
    assert np.allclose(grad, fd, atol=1e-7)


@pytest.mark.parametrize("constraint", [
    ReachConstraint(0.08, 0.3),
    RadiusConstraint(0.78, MODEL.joint_origin("right_j1", np.zeros(7))),
    FenceConstraint([(np.array([0.0, 0.0, 1.0]), 0.05), (np.array([0.6, -0.8, 0.0]), -0.3)], ("table", "wall")),
], ids=["reach", "radius", "fences"])
def test_each_workspace_constraint_rate_is_its_gradient_times_the_joint_velocity(constraint) -> None:
    for q in poses():
        dq = np.linspace(-0.3, 0.3, 7)
        sigma, sigma_dot, G = constraint.evaluate(context(q, dq))
        assert np.allclose(G, numeric_gradient(constraint, q), atol=1e-6)
        assert np.allclose(sigma_dot, G @ dq)


def test_the_radius_is_measured_from_the_shoulder_and_the_fence_from_its_plane() -> None:
    q = np.array(NEUTRAL_POSE)
    p = MODEL.kinematics(q).position
    shoulder = MODEL.joint_origin("right_j1", q)
    sigma, _, _ = RadiusConstraint(0.5, MODEL.joint_origin("right_j1", np.zeros(7))).evaluate(context(q))
    assert sigma[0] == pytest.approx(np.linalg.norm(p - shoulder) - 0.5)
    sigma, _, _ = FenceConstraint([(np.array([0.0, 0.0, 1.0]), 0.3)], ("table",)).evaluate(context(q))
    assert sigma[0] == pytest.approx(0.3 - p[2])


def test_a_box_fence_is_six_named_planes_and_a_bad_fence_is_refused_by_name() -> None:
    g = GuardConfig(fence_planes=((0.0, 0.0, 2.0, 0.1),), fence_box_m=(0.2, -0.5, 0.0, 0.9, 0.5, 0.8))
    fences = g.fences()
    assert [name for _, _, name in fences] == ["plane0", "box_x_min", "box_x_max", "box_y_min", "box_y_max",
                                              "box_z_min", "box_z_max"]
    assert fences[0][0] == (0.0, 0.0, 1.0) and fences[0][1] == pytest.approx(0.05)  # normalised
    with pytest.raises(ConfigError, match="fence_planes"):
        load_config(None, {"guard.fence_planes": [[0.0, 0.0, 0.0, 1.0]]})
    with pytest.raises(ConfigError, match="fence_box_m"):
        load_config(None, {"guard.fence_box_m": [1.0, 0.0, 0.0, 0.5, 1.0, 1.0]})


def test_workspace_rows_join_the_guard_level_only_when_active() -> None:
    cfg = load_config(None, {"guard.reach": True, "guard.max_radius_m": 0.78,
                             "guard.fence_planes": [[0.0, 0.0, 1.0, 0.0]]})
    constraints, weights = guard_constraints(cfg.guard, MODEL)
    assert weights.shape == (14 + 3,)
    ctl = CooperativeController(cfg)
    guard = ctl.levels[0]
    assert guard.name == "guard" and guard.names[-3:] == ("reach", "radius", "plane0")
    A, b = guard.rows(context(np.array(NEUTRAL_POSE)))
    assert A.shape[0] == 0  # everything inside: the guard takes no degree of freedom
    stretched = np.array([0.0, -0.25, 0.0, 0.35, 0.0, 1.45, 3.3161])  # elbow nearly straight, 0.8 m out
    A, b = guard.rows(context(stretched))
    active = [n for n, a in zip(guard.names, guard.active) if a]
    assert "radius" in active and "reach" in active and "plane0" not in active
    assert A.shape[0] == len(active) and np.all(b < 0)


def test_without_the_workspace_guard_a_pull_to_the_edge_loses_the_orientation() -> None:
    """Issue 9's finding, reproduced in the kinematic closed loop: the reason for the guard."""
    from sim_backend.lockstep import run_lockstep
    from sim_backend.scenario import load_scenario
    from sim_backend.trace import summarize

    sc = load_scenario("pull_to_edge")
    result = run_lockstep(sc, load_config(None, dict(sc.controller)), plant="kinematic")
    s = summarize(result.trace, result.facts)
    assert max(s["max_dev_deg"].values()) > 3.0  # far outside the ±1° bound
    yaw = np.degrees([x.rpy[2] for x in result.trace])
    assert np.ptp(np.unwrap(np.radians(yaw))) > math.radians(45.0)  # and the tool spins about its axis
