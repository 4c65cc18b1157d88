"""The PyBullet world on the ideal plant (exact physics: a 30 Hz lag, rigid joints, the simulator's
joint states, a sensor with white noise only): the sensor reads what an ATI sensor would, the joints
track like the paper's model of Sawyer's loop, and the disturbances act; the scenario runner plays
its steps. The realistic plant has its own tests (tests/sim_backend/world/test_plant_*.py)."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from contract.robot import NEUTRAL_POSE

from controller.robot_model import SawyerModel
from sim_backend.world.hand import OperatorConfig
from sim_backend.world.physics import SawyerWorld, ToolBodyConfig, WorldConfig, load_plant
from sim_backend.world.scenario import ScenarioError, ScenarioRunner, load_scenario, parse_scenario, scenario_names

IDEAL = replace(load_plant("ideal"), operator=OperatorConfig.ideal())
QUIET = replace(IDEAL.sensor, force_noise_n=(0.0,) * 3, torque_noise_nm=(0.0,) * 3)


@pytest.fixture
def world(sawyer_world):
    """``world(**fields)``: a world on the ideal plant with a noiseless sensor and ``fields`` replaced."""

    def make(**kwargs) -> SawyerWorld:
        return sawyer_world(replace(IDEAL, **{"sensor": QUIET, **kwargs}))

    return make


def run(w: SawyerWorld, seconds: float) -> None:
    for _ in range(int(round(seconds / w.dt))):
        w.step()


def test_the_world_tool_frame_is_the_controllers_tool_frame(world) -> None:
    w = world()
    p, R = SawyerModel().tool_pose(np.array(NEUTRAL_POSE))
    assert np.allclose(w.position, p, atol=1e-3)
    assert np.allclose(w.rotation, R, atol=1e-3)


def test_at_rest_the_sensor_reads_the_weight_of_plate_and_payload_with_the_payloads_pitch_torque(world) -> None:
    w = world(tool=ToolBodyConfig(payload=True))
    run(w, 0.2)
    t = w.config.tool
    g = w.rotation.T @ np.array([0.0, 0.0, -9.81])  # gravity in the sensor frame
    force = g * (t.plate_mass_kg + t.payload_mass_kg)
    torque = np.cross(w.plate_com, g * t.plate_mass_kg) + np.cross(np.array(t.payload_xyz_m), g * t.payload_mass_kg)
    assert np.allclose(w.wrench[:3], force, atol=0.01)
    assert np.allclose(w.wrench[3:], torque, atol=0.002)
    assert abs(w.wrench[4]) > 0.04  # the shot glass off centre: a pitch torque shows


def test_a_pull_on_the_handle_reads_as_the_operators_force_in_the_sensor_frame(world) -> None:
    w = world()
    run(w, 0.1)
    rest = w.wrench.copy()
    w.hand.grasped = True
    w.hand.target = w.handle_position + np.array([0.0, 0.02, 0.0])  # 2 cm along +y of the base
    run(w, 0.3)
    pulled = w.wrench - rest
    expected = w.rotation.T @ np.array([0.0, w.config.operator.stiffness_n_m * 0.02, 0.0])  # the arm holds still
    assert np.allclose(pulled[:3], expected, atol=0.05)
    assert np.allclose(pulled, w.operator_wrench, atol=0.05)
    assert np.linalg.norm(pulled[3:5]) > 0.1  # the handle is below the sensor: a pull gives a moment about it


def test_a_wrist_turn_reads_as_a_yaw_torque_from_the_grip(world) -> None:
    w = world()
    run(w, 0.1)
    rest = w.wrench.copy()
    w.hand.grasped = True
    w.hand.target = w.handle_position.copy()
    w.hand.turn_rad = math.radians(10.0)
    run(w, 0.3)
    expected = w.config.operator.torsion_nm_rad * math.radians(10.0)
    assert w.wrench[5] - rest[5] == pytest.approx(expected, rel=0.05)


def test_the_sensor_is_low_passed_at_73_hz(world) -> None:
    w = world()
    run(w, 0.1)
    rest = w.wrench[:3].copy()
    w.hand.grasped = True
    w.hand.target = w.handle_position + np.array([0.0, 0.02, 0.0])
    w.step()  # the force is applied within this step; the reaction shows after it
    first = np.linalg.norm(w.wrench[:3] - rest)
    run(w, 0.05)
    final = np.linalg.norm(w.wrench[:3] - rest)
    alpha = 1.0 - math.exp(-2.0 * math.pi * 73.0 * w.dt)
    assert first == pytest.approx(alpha * final, rel=0.1)


def test_joint_velocity_follows_a_step_with_a_30_hz_lag(world) -> None:
    w = world()
    cmd = np.zeros(7)
    cmd[0] = 0.2
    w.set_command(cmd)
    tau = 1.0 / (2.0 * math.pi * 30.0)
    run(w, tau)
    assert w.dq[0] == pytest.approx(0.2 * (1 - math.exp(-1)), rel=0.1)
    run(w, 10 * tau)
    assert w.dq[0] == pytest.approx(0.2, rel=0.01)


def test_commands_are_clipped_to_the_urdf_velocity_limits_and_non_finite_ones_dropped(world) -> None:
    w = world()
    w.set_command(np.array([10.0, math.nan, 0, 0, 0, 0, -10.0]))
    assert w.command[0] == pytest.approx(w.v_max[0]) and w.command[1] == 0.0 and w.command[6] == pytest.approx(-w.v_max[6])


def test_a_velocity_bias_makes_the_joints_drift_and_stiction_swallows_small_commands(world) -> None:
    bias = (0.01, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    w = world(velocity_loop=replace(IDEAL.velocity_loop, bias_rad_s=bias))
    q0 = w.q.copy()
    run(w, 1.0)
    assert w.q[0] - q0[0] == pytest.approx(0.01, rel=0.1)
    w2 = world(velocity_loop=replace(IDEAL.velocity_loop, stiction_rad_s=0.05))
    q0 = w2.q.copy()
    cmd = np.zeros(7)
    cmd[3] = 0.04
    w2.set_command(cmd)
    run(w2, 0.5)
    assert abs(w2.q[3] - q0[3]) < 1e-3


def test_every_shipped_scenario_parses_and_the_issue_names_are_there() -> None:
    names = scenario_names()
    assert {"experiment1", "experiment2", "push_release"} <= set(names)
    for name in names:
        sc = load_scenario(name)
        assert sc.steps and sc.scripted_duration() > 0


@pytest.mark.parametrize("doc, words", [
    ({"steps": [{"action": "jump"}]}, "action must be one of"),
    ({"steps": [{"action": "move", "by_m": [1, 2]}]}, r"steps\[0\]\.by_m must have 3 entries"),
    ({"steps": [{"action": "move", "speed": 1}]}, r"steps\[0\]\.speed is not a field of Step"),
    ({"steps": [{"action": "move", "speed_mps": -1}]}, "must be positive"),
    ({"steps": []}, "at least one"),
    ({"steps": [{"action": "dwell"}], "colour": "red"}, "colour is not a field of Scenario"),
    ({"steps": [{"action": "dwell"}], "disturbances": {"wind": 1}}, "disturbances"),
    ({"steps": [{"action": "dwell"}], "operator_damping_n_s_m": -3}, "operator_damping_n_s_m"),
])
def test_a_bad_scenario_is_refused_naming_the_field(doc: dict, words: str) -> None:
    with pytest.raises(ScenarioError, match=words):
        parse_scenario(doc, "bad.toml")


def test_the_runner_waits_for_a_still_commanded_robot_then_grasps_moves_and_releases() -> None:
    sc = parse_scenario({"steps": [
        {"action": "settle", "still_s": 0.2}, {"action": "grasp"},
        {"action": "move", "by_m": [0.1, 0.0, 0.0], "speed_mps": 0.1, "turn_deg": 20.0},
        {"action": "release"}, {"action": "dwell", "seconds": 0.5},
    ]})
    runner = ScenarioRunner(sc)
    handle = np.array([0.5, 0.1, 0.2])
    t, dt = 0.0, 0.001
    hand = runner.update(t, handle, moving=False, commanded=False)
    while t < 1.0:  # not commanded yet: it keeps waiting
        t += dt
        hand = runner.update(t, handle, moving=False, commanded=False)
    assert hand.phase == "settle" and not hand.grasped
    start = t
    while not hand.grasped:
        t += dt
        hand = runner.update(t, handle, moving=False, commanded=True)
    assert t - start == pytest.approx(0.2, abs=0.01)
    peak = 0.0
    while hand.grasped:
        t += dt
        hand = runner.update(t, handle, moving=True, commanded=True)
        peak = max(peak, float(np.linalg.norm(hand.velocity)))
        last_target, last_turn = hand.target, hand.turn_rad
    assert np.allclose(last_target, handle + [0.1, 0.0, 0.0], atol=1e-3)
    assert last_turn == pytest.approx(math.radians(20.0), abs=1e-3)
    assert peak == pytest.approx(0.1, rel=0.01)
    while not hand.done:
        t += dt
        hand = runner.update(t, handle, moving=False, commanded=True)
    assert [e for _, e in runner.events if e in ("grasp", "release", "done")] == ["grasp", "release", "done"]


def test_a_settle_gives_up_its_seconds_after_the_first_command_not_after_the_emulator_started() -> None:
    """A cell brought up by hand (the emulator first, the daemon and controller half a minute later) must
    not find the hand already holding on: the give-up clock starts with the first command."""
    sc = parse_scenario({"steps": [{"action": "settle", "seconds": 2.0}, {"action": "grasp"},
                                   {"action": "dwell", "seconds": 1.0}]})
    runner = ScenarioRunner(sc)
    handle = np.array([0.5, 0.1, 0.2])
    t, dt = 0.0, 0.01
    while t < 30.0:  # nobody commands the robot for 30 s: the hand waits, with no give-up counted
        hand = runner.update(t, handle, moving=False, commanded=False)
        t += dt
    assert hand.phase == "settle" and runner.settle_timeouts == 0
    first = t
    while not hand.grasped:  # commanded but never still (pre-positioning): given up 2 s after the first command
        hand = runner.update(t, handle, moving=True, commanded=True)
        t += dt
    assert t - first == pytest.approx(2.0, abs=0.02) and runner.settle_timeouts == 1


def test_a_scenario_sets_payload_start_posture_and_disturbances_of_the_world() -> None:
    from sim_backend.world.physics import world_config_for

    sc = parse_scenario({"payload": True, "start_q": [0.1, -1.0, 0.0, 2.0, 0.0, 0.5, 3.0],
                         "operator_stiffness_n_m": 500, "operator_damping_n_s_m": 30,
                         "disturbances": {"noise_rad_s": 0.001}, "steps": [{"action": "dwell", "seconds": 1.0}]})
    cfg = world_config_for(sc, replace(WorldConfig(), seed=4))
    assert cfg.tool.payload and cfg.start_q[0] == 0.1 and cfg.velocity_loop.noise_rad_s == 0.001 and cfg.seed == 4
    assert cfg.operator.stiffness_n_m == 500 and cfg.operator.damping_n_s_m == 30
