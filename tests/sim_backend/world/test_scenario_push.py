"""Scenarios for what failed before: the ``push`` step (a constant wrench), hand-speed and wrench scaling,
the seeded random pushes, and the shipped ``yaw_torque`` and ``fast_twist``."""

from __future__ import annotations

import math

import numpy as np
import pytest

from controller.config import Level4Config
from controller.robot_model import SawyerModel
from sim_backend.world.scenario import (ScenarioError, ScenarioRunner, load_scenario, parse_scenario, random_pushes,
                                        scaled, scenario_names)

HANDLE = np.array([0.6, 0.1, 0.3])


def play(runner: ScenarioRunner, until: float, handle: np.ndarray = HANDLE, t0: float = 0.0, dt: float = 0.001):
    """Commands at each millisecond from ``t0`` to ``until`` (a robot that is commanded and still)."""
    out = []
    for k in range(int(round((until - t0) / dt)) + 1):
        out.append(runner.update(t0 + k * dt, handle, moving=False, commanded=True))
    return out


def two_pushes() -> ScenarioRunner:
    return ScenarioRunner(parse_scenario({"steps": [
        {"action": "grasp"},
        {"action": "push", "force_n": [4.0, 0.0, 0.0], "torque_nm": 0.3, "seconds": 1.0, "ramp_s": 0.2},
        {"action": "push", "force_n": [0.0, -2.0, 0.0], "seconds": 1.0, "ramp_s": 0.4},
        {"action": "dwell", "seconds": 0.5},
        {"action": "release"},
    ]}))


def test_a_push_ramps_to_its_wrench_then_the_next_push_ramps_from_it() -> None:
    cmds = play(two_pushes(), 2.4)
    at = {round(k * 0.001, 3): c for k, c in enumerate(cmds)}
    assert at[0.1].phase == "push" and at[0.1].push_force == pytest.approx([2.0, 0.0, 0.0])  # half-way (smoothstep)
    assert at[0.1].push_torque_nm == pytest.approx(0.15)
    assert at[0.5].push_force == pytest.approx([4.0, 0.0, 0.0]) and at[0.5].push_torque_nm == pytest.approx(0.3)
    assert at[1.2].push_force == pytest.approx([2.0, -1.0, 0.0]) and at[1.2].push_torque_nm == pytest.approx(0.15)
    assert at[1.9].push_force == pytest.approx([0.0, -2.0, 0.0])
    assert all(c.grasped for c in cmds[:2300])


def test_after_a_push_the_hand_takes_the_handle_where_it_is_with_no_push_and_no_turn() -> None:
    runner = two_pushes()
    play(runner, 1.999)
    moved = HANDLE + [0.1, -0.05, 0.0]  # the pushes moved the handle
    cmd = runner.update(2.001, moved, moving=False, commanded=True)
    assert cmd.phase == "dwell" and cmd.push_force is None and cmd.push_torque_nm == 0.0
    assert np.allclose(cmd.target, moved) and cmd.turn_rad == 0.0 and np.allclose(cmd.velocity, 0.0)


def test_the_push_fields_are_read_as_written() -> None:
    sc = parse_scenario({"steps": [{"action": "grasp"},
                                   {"action": "push", "force_n": [1, 2, 3], "torque_nm": -0.5, "seconds": 4}]})
    step = sc.steps[1]
    assert step.force_n == (1.0, 2.0, 3.0) and step.torque_nm == -0.5 and step.seconds == 4.0 and step.ramp_s == 0.1
    assert step.duration() == 4.0 and sc.scripted_duration() == 4.0


@pytest.mark.parametrize("steps, words", [
    ([{"action": "grasp"}, {"action": "push", "force_n": [1, 2], "seconds": 1}], r"bad.toml: steps\[1\]\.force_n must have 3 entries"),
    ([{"action": "grasp"}, {"action": "push", "force_n": [1, "x", 0], "seconds": 1}], r"steps\[1\]\.force_n\[1\] must be a number"),
    ([{"action": "grasp"}, {"action": "push", "torque_nm": True, "seconds": 1}], r"steps\[1\]\.torque_nm must be a number"),
    ([{"action": "grasp"}, {"action": "push", "force_n": [1, 0, 0]}], r"steps\[1\]\.seconds must be > 0 in a push"),
    ([{"action": "grasp"}, {"action": "push", "seconds": 1, "ramp_s": 2}], r"steps\[1\]\.ramp_s must be between 0"),
    ([{"action": "grasp"}, {"action": "push", "seconds": 1, "ramp_s": -0.1}], r"steps\[1\]\.ramp_s must be between 0"),
    ([{"action": "push", "force_n": [1, 0, 0], "seconds": 1}], r"steps\[0\] pushes, but a push needs the hand on the handle"),
    ([{"action": "grasp"}, {"action": "release"}, {"action": "push", "seconds": 1}], r"steps\[2\] pushes, but a push needs the hand on the handle"),
    ([{"action": "move", "by_m": [0.1, 0, 0], "force_n": [1, 0, 0]}], r"steps\[0\]\.force_n only applies to a push"),
    ([{"action": "dwell", "seconds": 1, "torque_nm": 0.3}], r"steps\[0\]\.torque_nm only applies to a push"),
])
def test_a_bad_push_is_refused_naming_the_field(steps: list, words: str) -> None:
    with pytest.raises(ScenarioError, match=words):
        parse_scenario({"steps": steps}, "bad.toml")


@pytest.mark.parametrize("by_m", [[1e308, 1e308, 0.0], [11.0, 0.0, 0.0]])
def test_a_move_beyond_any_reach_is_refused_instead_of_being_timed(by_m: list) -> None:
    """A move of [1e308, 1e308, 0] m used to get an infinite duration (and a run that never ends)."""
    with pytest.raises(ScenarioError, match="beyond any arm's reach"):
        parse_scenario({"steps": [{"action": "move", "by_m": by_m}]}, "huge.toml")
    assert parse_scenario({"steps": [{"action": "move", "by_m": [1.0, 0.0, 0.0]}]}).scripted_duration() > 0


def test_a_step_whose_duration_is_not_finite_is_refused() -> None:
    with pytest.raises(ScenarioError, match="not a finite number of seconds"):
        parse_scenario({"steps": [{"action": "move", "by_m": [1.0, 0, 0], "speed_mps": 1e-320, "accel_mps2": 1e-320}]})


def test_hand_speed_scaling_keeps_the_path_and_divides_the_time() -> None:
    base = load_scenario("experiment1")
    fast = scaled(base, speed=3.0)
    moves = [(a, b) for a, b in zip(base.steps, fast.steps) if a.action == "move"]
    assert moves and all(b.by_m == a.by_m and b.turn_deg == a.turn_deg for a, b in moves)
    assert all(b.speed_mps == pytest.approx(3 * a.speed_mps) for a, b in moves)
    assert all(b.duration() == pytest.approx(a.duration() / 3) for a, b in moves)
    assert max(s.speed_mps for s in fast.steps if s.action == "move") == pytest.approx(0.3)
    twist = scaled(load_scenario("fast_twist"), speed=0.5)
    assert next(s for s in twist.steps if s.action == "turn").seconds == pytest.approx(10.0)
    assert scaled(base) is base


def test_wrench_scaling_scales_the_pushes_only() -> None:
    sc = scaled(load_scenario("yaw_torque"), wrench=1.5)
    push = next(s for s in sc.steps if s.action == "push")
    assert push.torque_nm == pytest.approx(0.6) and push.seconds == 6.0


@pytest.mark.parametrize("speed, wrench", [(0.0, 1.0), (-1.0, 1.0), (math.inf, 1.0), (1.0, -0.5), (1.0, math.nan)])
def test_a_bad_scale_is_refused(speed: float, wrench: float) -> None:
    with pytest.raises(ScenarioError, match="scale"):
        scaled(load_scenario("push_release"), speed=speed, wrench=wrench)


def test_random_pushes_repeat_with_their_seed_and_differ_between_seeds() -> None:
    a, b = random_pushes(5), random_pushes(5)
    assert a == b and a.name == "random_pushes_5"
    assert random_pushes(6).steps != a.steps and random_pushes(6).start_q != a.start_q
    assert load_scenario("random_pushes:5") == a and load_scenario("random_pushes") == random_pushes(0)
    with pytest.raises(ScenarioError, match="seed"):
        load_scenario("random_pushes:x")


def test_random_pushes_are_six_two_second_pushes_of_6_n_per_axis_from_0_15_rad_off_home() -> None:
    home = np.radians(Level4Config().q0_deg)
    model = SawyerModel()
    forces, offsets = [], []
    for seed in range(40):
        sc = random_pushes(seed)
        pushes = [s for s in sc.steps if s.action == "push"]
        assert len(pushes) == 6 and all(s.seconds == 2.0 and s.torque_nm == 0.0 for s in pushes)
        assert [s.action for s in sc.steps][:2] == ["settle", "grasp"] and sc.steps[-2].action == "release"
        forces += [s.force_n for s in pushes]
        q = np.array(sc.start_q)
        assert np.all(q >= model.lower) and np.all(q <= model.upper)
        offsets.append(q - home)
    assert np.std(forces) == pytest.approx(6.0, rel=0.1) and abs(np.mean(forces)) < 0.6
    assert np.std(offsets) == pytest.approx(0.15, rel=0.15)


def test_the_yaw_torque_scenario_twists_above_f_gamma_0_for_several_seconds_with_the_glass() -> None:
    sc = load_scenario("yaw_torque")
    push = next(s for s in sc.steps if s.action == "push")
    assert push.torque_nm > 0.2 and push.seconds >= 5.0 and push.force_n == (0.0, 0.0, 0.0)
    assert sc.payload and sc.controller["level2.guide_yaw"] is True


def test_the_fast_twist_scenario_turns_the_wrist_150_degrees_in_5_seconds() -> None:
    sc = load_scenario("fast_twist")
    turn = next(s for s in sc.steps if s.action == "turn")
    assert turn.turn_deg == 150.0 and turn.seconds == 5.0
    assert {"yaw_torque", "fast_twist", "experiment1", "experiment2", "push_release"} <= set(scenario_names())


def test_the_hand_lets_go_once_the_robot_has_been_out_of_command_for_its_reaction_time() -> None:
    from sim_backend.world.scenario import LET_GO_AFTER_S, ScenarioRunner, load_scenario

    def play(gap_s: float) -> ScenarioRunner:
        runner = ScenarioRunner(load_scenario("push_release"))
        handle = np.zeros(3)
        t = 0.0
        while not runner.grasped:  # settle under command, then grasp
            runner.update(t, handle, False, True)
            t += 0.001
        end = t + 1.0
        while t < end:  # pushing, the robot commanded; then it stops for gap_s, then resumes
            runner.update(t, handle, True, True)
            t += 0.001
        stop_end = t + gap_s
        while t < stop_end:
            runner.update(t, handle, False, False)
            t += 0.001
        runner.update(t, handle, True, True)
        return runner

    brief = play(LET_GO_AFTER_S - 0.1)  # a hiccup shorter than a person's reaction: the hand stays
    assert brief.grasped and brief.let_go == 0
    stopped = play(LET_GO_AFTER_S + 0.1)  # a stop: the person takes their hand off
    assert not stopped.grasped and stopped.let_go == 1
