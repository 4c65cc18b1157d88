"""The workspace guard: each constraint's σ and gradient against finite differences, rows that enter
only when active, and in closed loop (kinematic and PyBullet) the walls it makes — the edge of the
reach, a joint limit, a table — against what the same pushes do without it."""

from __future__ import annotations

import math

import numpy as np
import pytest

from contract.errors import ConfigError
from controller.config import GuardConfig, load_config
from controller.core import CooperativeController, Phase, TickInputs
from tests.support.oracle.numpy_controller import NumpyController, guard_constraints
from tests.support.oracle.levels import (
    FenceConstraint,
    RadiusConstraint,
    ReachConstraint,
    TickContext,
    smallest_singular_value_gradient,
    world_jacobian,
)
from contract.robot import NEUTRAL_POSE
from controller.robot_model import SawyerModel
from tests.support.scenario_runs import play, within_bounds

MODEL = SawyerModel()
PHYSICS = [pytest.param("kinematic", marks=pytest.mark.slow), pytest.param("pybullet", marks=pytest.mark.slow)]
"""Each scenario on the kinematic world and on PyBullet: whole scenario runs, among the slow tests."""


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
    assert CooperativeController(cfg).law.names("guard").rows[-3:] == ("reach", "radius", "plane0")
    ctl = NumpyController(cfg)  # the rows one level gives, in the law's oracle
    guard = ctl.levels[0]
    assert guard.name == "guard" and guard.names[-3:] == ("reach", "radius", "plane0")
    A, b = guard.rows(context(np.array(NEUTRAL_POSE)))
    assert A.shape[0] == 0  # everything inside: the guard takes no degree of freedom
    stretched = np.array([0.0, -0.25, 0.0, 0.35, 0.0, 1.45, 3.3161])  # elbow nearly straight, 0.8 m out
    A, b = guard.rows(context(stretched))
    active = [n for n, a in zip(guard.names, guard.active) if a]
    assert "radius" in active and "reach" in active and "plane0" not in active
    assert A.shape[0] == len(active) and np.all(b < 0)


NO_WORKSPACE_GUARD = {"guard.reach": False, "guard.max_radius_m": 0.0}


def shoulder_distance(trace: list) -> np.ndarray:
    return np.array([np.linalg.norm(np.array(x.position) - MODEL.joint_origin("right_j1", np.array(x.q)))
                     for x in trace])


@pytest.mark.parametrize("physics", PHYSICS)
def test_pulling_to_the_edge_stops_the_tool_at_the_guard_and_the_orientation_holds(physics: str) -> None:
    s, trace = play("pull_to_edge", physics, profile="ideal")
    within_bounds(s)
    distance = shoulder_distance(trace)
    assert 0.78 - 0.04 < distance.max() < 0.78 + 0.03  # held at the wall; the hand went on to 1.1 m
    assert s["range_m"]["x"] < 0.45
    # The push is held back as the radius row nears its bound (the barrier), so the row itself acts
    # briefly where it used to hold the wall for the whole pull: 1.5 s kinematic with the push let back
    # at once, 0.18 s since a held-back push comes back over safety.push_return_s (0.3 s), which keeps
    # the barrier in charge for longer. The row still comes into force at the wall.
    assert s["guard_active_s"].get("radius", 0.0) > 0.1
    assert s["max_command_ratio"] <= 1.0 + 1e-9 and s["max_tool_speed"] < 0.2
    assert s["safety_stops"] == [] and s["stop_time_s"] is not None and s["stop_time_s"] < 1.0


@pytest.mark.slow  # two runs of pull_to_edge
def test_a_push_the_barrier_held_back_comes_back_over_push_return_s_so_the_wall_does_not_throw_the_tool() -> None:
    """With the cell's u2+ = 0.03, the radius row coming into force at the wall let the push's part along
    the wall pass whole: 0.21 m/s within two ticks, 6.5 s into the pull. With the scenario's
    push_return_s (0.3 s) the push comes back over 15 ticks and the tool stays under 0.2 m/s."""
    s_at_once, _ = play("pull_to_edge", "kinematic", profile="ideal", **{"safety.push_return_s": 0.0})
    s, _ = play("pull_to_edge", "kinematic", profile="ideal")
    assert s_at_once["max_tool_speed"] > 0.2 > s["max_tool_speed"]
    assert s["safety_stops"] == [] and s_at_once["safety_stops"] == []


PAPER_LEVELS_2_3 = {"level2.k": [0.05, 0.05], "level2.u_plus": 0.05, "level3.centring_gain": 0.0,
                    "safety.push_return_s": 0.0}
"""The paper's K2 and u2+ and no centring term, where the scenario sets the ride's options."""


@pytest.mark.parametrize("physics", PHYSICS)
def test_without_the_workspace_guard_the_same_pull_loses_the_orientation(physics: str) -> None:
    """Why the guard exists, reproduced without it, on the paper's law. (Roll then went 8.6° out in the
    kinematic loop; with the push held back near the bound it is 1.4° now, 12° in PyBullet. The
    scenario's centring term and K2 = 0.1 s hold it at 1.00° in the kinematic loop, but the elbow
    straightens all the same.)"""
    s, trace = play("pull_to_edge", physics, **NO_WORKSPACE_GUARD, **PAPER_LEVELS_2_3)
    assert max(s["max_dev_deg"].values()) > 1.0 + max(s["band_deg"].values())  # out of its bound
    assert shoulder_distance(trace).max() > 0.8  # the elbow straightened


@pytest.mark.slow  # two scenario runs on PyBullet
def test_when_the_orientation_stays_lost_the_safety_layer_stops_instead_of_carrying_on() -> None:
    # Without the workspace guard the pull straightens the elbow and roll goes past its bound, though
    # no longer 2° past it for 0.5 s (the push gives way first): with an allowance of 0.5° for 0.1 s
    # the watch stops the arm, and with a hold time of 100 s it lets it carry on past the allowance.
    lenient = {"safety.level1_excess_deg": 0.5, "safety.violation_time_s": 0.1}
    s, _ = play("pull_to_edge", "pybullet", **NO_WORKSPACE_GUARD, **lenient)
    assert s["safety_stops"] == ["orientation_lost"]
    # Carrying on past the edge is the paper's pull: with the scenario's cuff signal or level 4's pull
    # scaled by the push (issue 25), the unguarded straight arm ends this pull in a force_limit stop
    # instead (roll up to 52°), which is not the watch's doing; this half runs with both off.
    paper_pull = {"operator.hand_on_signal": "", "level4.pull_with_push": False}
    s, _ = play("pull_to_edge", "pybullet", **NO_WORKSPACE_GUARD, **{**lenient, "safety.violation_time_s": 100.0},
                **paper_pull)
    assert s["safety_stops"] == [] and max(s["max_dev_deg"].values()) > 1.5


@pytest.mark.slow  # four runs of a long twist, two of them without the guard
@pytest.mark.parametrize("physics", ["kinematic", "pybullet"])
def test_twisting_to_the_wrist_limit_stops_right_j6_at_its_margin_and_without_the_guard_it_reaches_the_limit(
        physics: str) -> None:
    upper = MODEL.upper[6]
    s, trace = play("pull_to_joint_limit", physics, profile="ideal")
    q6 = np.array([x.q[6] for x in trace])
    assert q6.max() <= upper - math.radians(5.0) + math.radians(0.2)
    assert s["guard_active_s"].get("j6_upper", 0.0) > 1.0
    # Level 1 holds at its bound while the twist re-routes through the shoulder; over the 30 Hz lag it
    # overshoots the ideal band of eq. (20) by a few hundredths of a degree (see the closing note).
    within_bounds(s, slack_deg=0.05)
    assert s["safety_stops"] == []
    s, trace = play("pull_to_joint_limit", physics, profile="ideal", **{"guard.enabled": False})
    assert max(x.q[6] for x in trace) > upper - math.radians(0.5)  # at the hardware limit


@pytest.mark.parametrize("physics", PHYSICS)
def test_a_table_fence_is_never_crossed_by_a_downward_push(physics: str) -> None:
    s, trace = play("push_down_on_table", physics, profile="ideal")
    lowest = min(x.position[2] for x in trace)
    assert 0.10 - 0.003 <= lowest < 0.10 + 0.02  # pressed down onto the table, not through it
    within_bounds(s)
    s, trace = play("push_down_on_table", "kinematic", **{"guard.fence_planes": []})
    assert min(x.position[2] for x in trace) < 0.0  # the same push without the fence goes through the table


def test_an_active_guard_row_is_met_exactly_before_the_transport_rows_get_what_is_left() -> None:
    cfg = load_config(None, {"guard.max_radius_m": 0.7, "level1.max_dev_deg": [0.1, 0.1, 0.1]})
    ctl = NumpyController(cfg)  # the stack's rows and solve, in the law's oracle
    q = np.array([0.0, -0.45, 0.0, 0.8, 0.0, 1.2, 3.3161])  # 0.74 m from the shoulder: radius active
    kin = MODEL.kinematics(q)
    ctx = TickContext(kin, np.full(7, 0.05), np.array([30.0, 0, 0, 0, 0, 0]), np.zeros(6), kin.J @ np.full(7, 0.05),
                      np.zeros(7), cfg.ts_s)
    rows = [level.rows(ctx) for level in ctl.levels]
    assert rows[0][0].shape[0] >= 1 and rows[1][0].shape[0] >= 1  # guard and level 1 both have rows
    qdd = ctl.solver.solve(rows, ctl.tolerances).qdd
    A, b = rows[0]
    assert np.allclose(A @ qdd, b, atol=1e-9)  # the guard's equality holds whatever the levels below want


def test_a_violation_watch_fires_only_after_a_row_stays_past_its_allowance_for_its_hold_time() -> None:
    ctl = CooperativeController()
    neutral = np.array(NEUTRAL_POSE)
    tilted = neutral.copy()
    tilted[5] += math.radians(4.0)  # roll 3° past level 1's 1° bound, past the 2° allowance
    k = 0

    def tick(q: np.ndarray):
        nonlocal k
        k += 1
        return ctl.tick(TickInputs(q, np.zeros(7), np.zeros(6), k * 20_000_000, k * 20_000_000, k * 20_000_000))[1]

    assert tick(neutral).phase is Phase.ENGAGED
    for _ in range(20):  # chattering across the bound: never continuously past the allowance
        assert tick(tilted).stop is None and tick(neutral).stop is None
    held = [tick(tilted) for _ in range(30)]
    first = next(i for i, st in enumerate(held) if st.stop is not None)
    assert first == round(0.5 / ctl.ts) - 1  # the 25th tick past it: 0.5 s held
    assert held[first].stop.detail.startswith("level1: roll has been past its bound by more than 2°")