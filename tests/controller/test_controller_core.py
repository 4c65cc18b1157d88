"""The controller core in closed loop (kinematic plant, spring operator) and its tick contract."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from contract.robot import NEUTRAL_POSE
from controller.config import PROFILES_DIR, load_config
from controller.core import CooperativeController, Phase, TickInputs
from controller.errors import InputError
from tests.support.oracle.reference import PseudoCodeController
from sim_backend.world.kinematic import KinematicPlant, SpringOperator, run_push_release

Q0 = np.array(NEUTRAL_POSE)


def deviation_deg(log: dict, ref_deg: tuple[float, float]) -> tuple[float, float]:
    rpy = np.degrees(log["rpy"])
    roll = np.abs((rpy[:, 0] - ref_deg[0] + 180.0) % 360.0 - 180.0)
    pitch = np.abs(rpy[:, 1] - ref_deg[1])
    return float(roll.max()), float(pitch.max())


@pytest.fixture(scope="module")
def paper_push() -> tuple[CooperativeController, dict]:
    ctl = CooperativeController()
    return ctl, run_push_release(ctl, Q0, np.array([1.0, 0.0, 0.0]), push_s=3.0, after_s=3.0)


def test_pushing_along_tool_x_moves_the_tool_along_tool_x(paper_push) -> None:
    ctl, log = paper_push
    x_tool = ctl.model.kinematics(Q0).rotation[:, 0]
    grasped = log["grasped"]
    moved = log["position"][grasped][-1] - log["position"][0]
    along = float(moved @ x_tool)
    assert along > 0.2  # the hand went 0.3 m; the tool follows with the force threshold's lag
    assert np.linalg.norm(moved - along * x_tool) < 0.2 * along


def test_roll_and_pitch_stay_within_bound_plus_chattering_band(paper_push) -> None:
    ctl, log = paper_push
    band = math.degrees(ctl.ts * ctl.config.level1.u_plus * max(ctl.config.level1.w))  # eq. (20)
    roll, pitch = deviation_deg(log, (180.0, 0.0))
    assert roll <= 1.0 + band and pitch <= 1.0 + band


def test_tool_comes_to_rest_after_release_within_level3_chattering(paper_push) -> None:
    ctl, log = paper_push
    after = log["t"] >= 4.0  # 1 s after the release
    pos = log["position"][after]
    assert np.linalg.norm(pos - pos[0], axis=1).max() < 2e-3  # it stays put
    # Speed is the sign(ṗ)·u₃⁺ chattering of (42), bounded by Tₛ·u₃⁺ per axis.
    assert log["tool_speed"][after].max() <= ctl.ts * ctl.config.level3.u_plus * math.sqrt(3) + 1e-6


def test_cell_profile_brings_the_tool_to_a_real_stop_after_release() -> None:
    ctl = CooperativeController(load_config(PROFILES_DIR / "cell.toml"))
    log = run_push_release(ctl, Q0, np.array([0.0, 1.0, 0.0]), push_s=2.0, after_s=3.0)
    after = log["t"] >= 3.5
    assert log["tool_speed"][after].max() < 1e-3
    roll, pitch = deviation_deg(log, (180.0, 0.0))
    assert roll <= 1.0 + 1e-3 and pitch <= 1.0 + 1e-3


def fast_push(ctl: CooperativeController, direction: list[float]) -> dict:
    """The hand outruns the 0.25 m/s tool speed cap: the limits bind on every tick."""
    return run_push_release(
        ctl, Q0, np.array(direction), hand_speed_mps=0.3, push_s=1.5, after_s=1.0,
        operator=SpringOperator(stiffness_n_m=150.0),
    )


@pytest.mark.parametrize("direction", [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, -1.0]])
def test_orientation_holds_when_the_operator_outruns_the_speed_cap(direction) -> None:
    ctl = CooperativeController()
    log = fast_push(ctl, direction)
    band = math.degrees(ctl.ts * ctl.config.level1.u_plus)
    assert max(deviation_deg(log, (180.0, 0.0))) <= 1.0 + band
    assert log["tool_speed"].max() <= ctl.config.safety.tool_speed_max_mps + 0.02


@pytest.mark.parametrize("direction", [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, -1.0]])
def test_the_paper_s_level_1_holds_at_the_speed_cap_once_the_push_is_what_the_limits_scale(direction) -> None:
    """Scaled together with the speed reduction, a push at the cap kicked σ̇ further than the
    paper's u₁⁺ could take back (2.9° of pitch with the hand at 0.3 m/s); admitted after the
    correction, the push alone gives way, and even without predictive activation the bound holds."""
    ctl = CooperativeController(load_config(overrides={"level1.predictive": False}))
    log = fast_push(ctl, direction)
    band = math.degrees(ctl.ts * ctl.config.level1.u_plus)
    assert max(deviation_deg(log, (180.0, 0.0))) <= 1.0 + band


def test_commands_never_exceed_the_safety_limits_in_closed_loop(paper_push) -> None:
    ctl, log = paper_push
    cmd = log["dq_cmd"]
    assert np.isfinite(cmd).all()
    assert (np.abs(cmd) <= ctl.velocity_limit + 1e-12).all()
    assert (np.abs(np.diff(cmd, axis=0)) <= ctl.acceleration_limit * ctl.ts + 1e-12).all()
    assert log["tool_speed"].max() <= ctl.config.safety.tool_speed_max_mps + 0.02  # measured, 30 Hz lag


def test_prepositioning_brings_experiment_2_into_its_bounds_then_engages() -> None:
    cfg = load_config(
        overrides={"level1.axes": ["roll", "pitch", "yaw"], "level1.ref_deg": [210.0, 0.0, 0.0], "level2.guide_yaw": False}
    )
    ctl = CooperativeController(cfg)
    plant = KinematicPlant(q=Q0.copy())
    phases, cmds = [], []
    for _ in range(int(20.0 / ctl.ts)):
        dq, status = ctl.tick(TickInputs(plant.q.copy(), plant.dq.copy(), np.zeros(6), 0, 0, 0))
        phases.append(status.phase)
        cmds.append(dq)
        plant.step(dq, ctl.ts)
    assert phases[0] is Phase.PREPOSITIONING and phases[-1] is Phase.ENGAGED
    assert Phase.STOPPED not in phases
    rpy = np.degrees(status.rpy)
    err = [(rpy[0] - 210.0 + 180.0) % 360.0 - 180.0, rpy[1], rpy[2]]
    assert max(abs(e) for e in err) < 1.0
    acc = np.abs(np.diff(np.array(cmds), axis=0)) / ctl.ts
    assert (acc <= ctl.acceleration_limit + 1e-9).all()


def test_prepositioning_disabled_refuses_to_engage_outside_the_bounds() -> None:
    cfg = load_config(overrides={"level1.ref_deg": [170.0, 0.0, 0.0], "preposition.enabled": False})
    ctl = CooperativeController(cfg)
    dq, status = ctl.tick(TickInputs(Q0, np.zeros(7), np.zeros(6), 0, 0, 0))
    assert status.phase is Phase.STOPPED and status.stop.code == "outside_allowed_region"
    assert not dq.any()


def test_nan_wrench_stops_safely_and_says_why() -> None:
    ctl = CooperativeController()
    q, dq = Q0.copy(), np.zeros(7)
    for _ in range(20):  # get moving
        cmd, _ = ctl.tick(TickInputs(q, dq, np.array([6.0, 0, 0, 0, 0, 0]), 0, 0, 0))
        dq = cmd
    assert np.abs(dq).max() > 0.01
    cmds = []
    for _ in range(50):
        cmd, status = ctl.tick(TickInputs(q, dq, np.array([np.nan, 0, 0, 0, 0, 0]), 0, 0, 0))
        cmds.append(cmd)
        dq = cmd
    assert status.phase is Phase.STOPPED and status.stop.code == "non_finite_wrench"
    assert np.isfinite(cmds).all() and not cmds[-1].any()


def test_stale_joint_states_stop_the_robot() -> None:
    ctl = CooperativeController()
    _, status = ctl.tick(TickInputs(Q0, np.zeros(7), np.zeros(6), now_ns=500_000_000, joint_stamp_ns=0, wrench_stamp_ns=500_000_000))
    assert status.stop.code == "stale_joint_state"
    ctl.reset_stop()
    _, status = ctl.tick(TickInputs(Q0, np.zeros(7), np.zeros(6), 0, 0, 0))
    assert status.phase is Phase.ENGAGED


def test_tick_refuses_wrong_shapes_with_a_clear_error() -> None:
    with pytest.raises(InputError, match="shape"):
        CooperativeController().tick(TickInputs(np.zeros(6), np.zeros(7), np.zeros(6), 0, 0, 0))


def test_status_reports_phi_weights_bounds_and_level_contributions() -> None:
    ctl = CooperativeController()
    ctl.tick(TickInputs(Q0, np.zeros(7), np.zeros(6), 0, 0, 0))
    _, status = ctl.tick(TickInputs(Q0, np.zeros(7), np.array([5.0, 0, 0, 0, 0, 0.5]), 0, 0, 0))
    assert "level2.force" in status.active and "level2.torque" in status.active
    assert np.allclose(sum(status.qdd_levels.values()), status.qdd)
    assert status.chattering_bound()["level2"] == pytest.approx([0.02 * 0.05 * 5.0, 0.02 * 0.05 * 4.0], rel=1e-3)
    doc = json.loads(json.dumps(status.to_dict()))
    assert doc["phase"] == "engaged" and set(doc["phi"]) == {"guard", "level1", "level2"}
    assert doc["W"]["level2"]["force"] >= 5.0


def test_fast_core_gives_the_same_command_as_the_pseudo_code_wherever_no_limit_binds() -> None:
    """The law is the paper's; the limits are not (the core scales the push last, the pseudo-code
    everything below level 1 together), so ticks where a limit binds
    are not compared, and the pseudo-code goes on from the core's command. It takes the wrench as it
    comes, and so does the core here."""
    cfg = load_config(overrides={"guard.enabled": False, "level1.predictive": False, "wrench_filter_hz": 0.0})
    fast = CooperativeController(cfg)
    ref = PseudoCodeController(cfg, fast.model)
    plant = KinematicPlant(q=Q0.copy(), bandwidth_hz=math.inf)
    op = SpringOperator()
    p, R = fast.model.tool_pose(plant.q)
    op.grasp(p, R)
    start = op.hand.copy()
    worst, compared = 0.0, 0
    for k in range(150):
        op.hand = start + R[:, 0] * 0.1 * k * fast.ts
        kin = fast.model.kinematics(plant.q)
        w = op.wrench(kin.position, kin.rotation)
        prev = ref.dq_c_prev.copy()
        a, status = fast.tick(TickInputs(plant.q.copy(), plant.dq.copy(), w, 0, 0, 0))
        b = ref.tick(plant.q.copy(), plant.dq.copy(), w)
        inside = (np.all(np.abs(status.qdd) < fast.acceleration_limit - 1e-9)
                  and np.all(np.abs(a) < 0.9 * fast.velocity_limit)
                  and status.tool_speed_mps < 0.9 * cfg.safety.tool_speed_max_mps)
        if inside and np.allclose(a, prev + fast.ts * status.qdd, rtol=0.0, atol=1e-12):  # no limit bound
            worst = max(worst, float(np.abs(a - b).max()))
            compared += 1
        ref.dq_c_prev = a.copy()
        plant.step(a, fast.ts)
    assert worst < 1e-9
    assert compared >= 40  # of 150: the paper's level 2 rides the acceleration limit every other tick


def test_an_inactive_level_1_gives_the_same_command_as_no_level_1() -> None:
    """Inactive one-side rows are dropped before the solver: they use no degree of freedom."""
    with_l1 = CooperativeController(load_config(overrides={"level1.predictive": False}))
    without = CooperativeController(load_config(overrides={"level1.axes": []}))
    q = Q0 + np.array([0.05, -0.05, 0.05, 0.05, -0.05, 0.0, 0.1])  # away from home: level 4 works
    dq = np.array([0.02, -0.01, 0.0, 0.01, 0.0, 0.0, 0.03])  # moving: level 3 works
    compared = 0
    for _ in range(50):
        w = np.array([0.5, 0.2, 0.0, 0.0, 0.0, 0.05])  # under the thresholds
        a, status = with_l1.tick(TickInputs(q, dq, w, 0, 0, 0))
        b, _ = without.tick(TickInputs(q, dq, w, 0, 0, 0))
        if any(name.startswith("level1") for name in status.active):
            break  # from here on level 1 acts, and the two must differ
        assert np.allclose(a, b, atol=1e-12)
        compared += 1
        q, dq = q + with_l1.ts * a, a
    assert compared >= 10


def test_optional_wrench_filter_is_a_first_order_low_pass() -> None:
    ctl = CooperativeController(load_config(overrides={"wrench_filter_hz": 10.0}))
    ctl.tick(TickInputs(Q0, np.zeros(7), np.zeros(6), 0, 0, 0))
    _, status = ctl.tick(TickInputs(Q0, np.zeros(7), np.array([10.0, 0, 0, 0, 0, 0]), 0, 0, 0))
    alpha = 1.0 - math.exp(-2.0 * math.pi * 10.0 * ctl.ts)
    force_sigma = status.level("level2").sigma[0]  # |F_filtered| − F_l,0
    assert force_sigma == pytest.approx(alpha * 10.0 - ctl.config.level2.f_l0_n)


def _rolled(ctl: CooperativeController, q0: np.ndarray, roll_offset_rad: float) -> np.ndarray:
    """Joint positions near ``q0`` whose tool roll is ``roll_offset_rad`` off q0's, pitch and yaw the same."""
    from controller.orientation import rpy_from_matrix

    def rpy(q: np.ndarray) -> np.ndarray:
        return np.array(rpy_from_matrix(ctl.model.kinematics(q).rotation))

    target = rpy(q0) + np.array([roll_offset_rad, 0.0, 0.0])
    q = q0.copy()
    for _ in range(20):  # Gauss-Newton on the three angles, numeric Jacobian
        err = (target - rpy(q) + math.pi) % (2 * math.pi) - math.pi
        jac = np.stack([(rpy(q + 1e-6 * e) - rpy(q)) / 1e-6 for e in np.eye(7)], axis=1)
        q = q + np.linalg.pinv(jac) @ err
    return q


def _peak_under_a_turn(angle_damping: float, rate_rad_s: float = 0.02) -> tuple[float, float]:
    """The roll's largest and last distance from its reference (rad) over 3 s in which the plant turns
    the tool about roll at ``rate_rad_s`` on top of what it is told (a servo that lags its neighbours),
    the angle starting at its reference, inside level 1's bound, with no hand on the tool."""
    from controller.orientation import rpy_from_matrix

    overrides = {"level1.axes": ["roll", "pitch"], "level3.centring_gain": 100.0, "level3.u_plus": 0.01,
                 "level3.angle_damping": angle_damping}
    ctl = CooperativeController(load_config(None, overrides))
    turn = (_rolled(ctl, Q0, 1e-4) - Q0) / 1e-4  # joint rates per rad/s of roll
    ref = rpy_from_matrix(ctl.model.kinematics(Q0).rotation)[0]
    plant = KinematicPlant(Q0.copy(), bandwidth_hz=math.inf)
    t_ns, offs = 0, []
    for _ in range(150):
        t_ns += int(ctl.ts * 1e9)
        dq, status = ctl.tick(TickInputs(plant.q.copy(), plant.dq.copy(), np.zeros(6), t_ns, t_ns, t_ns, t_ns))
        assert status.stop is None and not status.active_in("level1")
        plant.step(dq + rate_rad_s * turn, ctl.ts)
        roll = rpy_from_matrix(ctl.model.kinematics(plant.q).rotation)[0]
        offs.append(abs((roll - ref + math.pi) % (2 * math.pi) - math.pi))
    return max(offs), offs[-1]


def test_the_angle_damping_cuts_the_overshoot_of_a_turn_the_plant_adds_about_a_constrained_axis() -> None:
    # Under a steady turn the roll settles where level 3's spring and the turn balance (0.8-0.9 mrad
    # here, whatever the damper); on its way there it overshoots by 1.2 mrad with K3,v = 5 alone
    # (ζ = 0.25 with K3,c = 100) and by 0.1 mrad with K3,ω = 30 on top (ζ = 1.75).
    undamped_peak, undamped_end = _peak_under_a_turn(0.0)
    damped_peak, damped_end = _peak_under_a_turn(30.0)
    assert damped_peak - damped_end < (undamped_peak - undamped_end) / 4, (damped_peak, damped_end, undamped_peak,
                                                                          undamped_end)
    assert damped_peak < undamped_peak / 2


@pytest.mark.parametrize("gain", [0.0, 6.25])
def test_the_centring_term_brings_an_angle_back_inside_its_bound_and_without_it_the_paper_law_leaves_it(gain) -> None:
    overrides = {"level1.axes": ["roll", "pitch"], "level3.centring_gain": gain, "level3.u_plus": 0.01}
    ctl = CooperativeController(load_config(None, overrides))
    ref = math.radians(180.0)
    q = _rolled(ctl, Q0, math.radians(0.6))  # inside the ±1° bound: the one-sided level 1 leaves it be
    plant = KinematicPlant(q.copy())
    t_ns = 0
    for _ in range(150):  # 3 s with no hand on the tool
        t_ns += int(ctl.ts * 1e9)
        dq, status = ctl.tick(TickInputs(plant.q.copy(), plant.dq.copy(), np.zeros(6), t_ns, t_ns, t_ns, t_ns))
        assert status.stop is None
        plant.step(dq, ctl.ts)
    from controller.orientation import rpy_from_matrix

    roll = rpy_from_matrix(ctl.model.kinematics(plant.q).rotation)[0]
    off = abs((roll - ref + math.pi) % (2 * math.pi) - math.pi)
    if gain:  # down to the dead band the switching term u3+·sign(ṗ) leaves against the spring: u3+/K3,c
        assert off < 0.01 / gain + math.radians(0.01)
    else:
        assert off > math.radians(0.4)
