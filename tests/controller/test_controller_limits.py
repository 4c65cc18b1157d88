"""The controller near its limits: pushes into the workspace's edges, a yaw torque that runs the
wrist into its limit, and the joint velocity the levels use.

The closed loop here is kinematic (joints follow the command through the 30 Hz lag of
:class:`sim_backend.world.kinematic.KinematicPlant`) and the operator is a constant force, as a person
leaning on the handle: the controller follows at its speed cap until a limit stops it, so these
runs spend most of their time with the limits binding.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from controller.config import load_config
from controller.core import CooperativeController, Phase, TickInputs
from controller.law.estimation import velocity_estimate
from controller.law.model import new_state, new_work, reset_state
from sim_backend.world.kinematic import KinematicPlant

TS = 0.02
PUSH_S = 2.0
"""Each random push keeps its direction this long (s)."""


def _push_run(seed: int, seconds: float = 12.0) -> dict:
    """Start 0.15 rad (σ per joint) from home, then push with N(0, 6) N per base axis, a new push
    every 2 s, no torque. Returns the largest roll/pitch deviation while engaged (deg), the stop
    codes, and the guard rows that were in force."""
    rng = np.random.default_rng(seed)
    ctl = CooperativeController()
    q0 = np.radians(ctl.config.level4.q0_deg) + rng.normal(0.0, 0.15, 7)
    plant = KinematicPlant(q=q0.copy(), bandwidth_hz=30.0)
    force = np.zeros(3)
    worst, stops, guard = 0.0, [], set()
    for k in range(int(seconds / TS)):
        if k % int(PUSH_S / TS) == 0:
            force = rng.normal(0.0, 6.0, 3)
        kin = ctl.model.kinematics(plant.q)
        wrench = np.concatenate([kin.rotation.T @ force, np.zeros(3)])
        now = int(k * TS * 1e9)
        dq_cmd, status = ctl.tick(TickInputs(plant.q.copy(), plant.dq.copy(), wrench, now, now, now))
        if status.phase is Phase.ENGAGED:
            roll = math.degrees(abs(math.remainder(kin.rpy[0] - math.pi, 2.0 * math.pi)))
            worst = max(worst, roll, math.degrees(abs(kin.rpy[1])))
        if status.stop is not None and not stops:
            stops.append(status.stop.code)
        guard.update(status.active_in("guard"))
        plant.step(dq_cmd, TS)
    return {"worst_deg": worst, "stops": stops, "guard": guard}


@pytest.fixture(scope="module")
def push_runs() -> list[dict]:
    return [_push_run(seed) for seed in range(24)]


def test_random_pushes_into_the_workspace_edges_end_without_a_protective_stop(push_runs) -> None:
    # Before the push was admitted last and held back by the barrier, 5 of 12 such runs ended in
    # orientation_lost or guard_violated (the issue counted 6), with roll or pitch up to 9° out.
    assert [r["stops"] for r in push_runs] == [[]] * len(push_runs)
    assert sum(bool(r["guard"]) for r in push_runs) >= 12  # the pushes do reach the guard
    assert max(r["worst_deg"] for r in push_runs) < 4.0


def test_random_pushes_keep_roll_and_pitch_within_bound_and_band(push_runs) -> None:
    """Where the guard's rows and level 1's do not fit the acceleration box together, the safety
    layer scales them as one (``SafetyLayer._limited_ordered``). Admitted one after the other, the
    guard's brake took the box and 8 of these 24 runs lost roll or pitch, by up to 3.4° (seed 8,
    pushed into the reach floor)."""
    band = math.degrees(TS * load_config().level1.u_plus)
    assert max(r["worst_deg"] for r in push_runs) <= 1.0 + band


def _yaw_torque_run() -> dict:
    """A constant 0.5 N·m about the tool axis (above F_γ,0 = 0.2 N·m) for 10 s, no force."""
    ctl = CooperativeController()
    plant = KinematicPlant(q=np.radians(ctl.config.level4.q0_deg), bandwidth_hz=30.0)
    band = math.degrees(TS * ctl.config.level1.u_plus)
    yaw0, worst, turned = None, 0.0, 0.0
    for k in range(int(10.0 / TS)):
        kin = ctl.model.kinematics(plant.q)
        now = int(k * TS * 1e9)
        dq_cmd, status = ctl.tick(TickInputs(plant.q.copy(), plant.dq.copy(), np.array([0, 0, 0, 0, 0, 0.5]),
                                             now, now, now))
        assert status.stop is None, status.stop
        yaw0 = kin.rpy[2] if yaw0 is None else yaw0
        turned = max(turned, abs(math.degrees(math.remainder(kin.rpy[2] - yaw0, 2.0 * math.pi))))
        roll = math.degrees(abs(math.remainder(kin.rpy[0] - math.pi, 2.0 * math.pi)))
        worst = max(worst, roll, math.degrees(abs(kin.rpy[1])))
        plant.step(dq_cmd, TS)
    return {"worst_deg": worst, "band_deg": band, "turned_deg": turned,
            "wrist_room_rad": ctl.model.upper[6] - plant.q[6], "margin_rad": math.radians(ctl.config.guard.margin_deg)}


@pytest.fixture(scope="module")
def yaw_run() -> dict:
    return _yaw_torque_run()


def test_a_constant_yaw_torque_turns_the_tool_into_the_wrist_limit_without_a_stop(yaw_run) -> None:
    """Level 2 turns yaw at full rate above F_γ,0 until j6 nears its limit, and the stack holds:
    before, this run stopped on orientation_lost after 1.6 s with pitch 4.8° out."""
    assert yaw_run["turned_deg"] > 40.0
    assert yaw_run["wrist_room_rad"] < yaw_run["margin_rad"] + 0.05  # j6 ends at its guard margin
    assert yaw_run["worst_deg"] < 1.5


def test_a_constant_yaw_torque_keeps_roll_and_pitch_within_bound_and_band(yaw_run) -> None:
    """Once j6 is at its margin and yaw goes on through the other joints, the guard and level 1 are
    admitted together; one after the other, pitch reached 1.25°."""
    assert yaw_run["worst_deg"] <= 1.0 + yaw_run["band_deg"]


def _filter_at_5_hz():
    """Step 0's filter alone, on fresh records of a profile with the 5 Hz velocity filter, the last
    command ``sent`` in them: (law, state, work, filtered, alpha, sent), where ``filtered(dq,
    sample_ns)`` gives the estimate for a sample of reported velocity dq (rad/s) stamped sample_ns."""
    law = CooperativeController(load_config(overrides={"velocity_filter_hz": 5.0})).law  # the profile's law model
    state, work = new_state(law), new_work()
    reset_state(law, state, work)  # as the face's reset() leaves its records
    sent = np.linspace(-0.1, 0.1, 7)
    state["dq_cmd"][0] = sent  # as if this had been the last command

    def filtered(dq: np.ndarray, sample_ns: int) -> np.ndarray:
        velocity_estimate(law.record, state, work, np.zeros(7), dq, sample_ns, False, True)  # step 0, filter only
        return work["v_est"][0].copy()

    return law, state, work, filtered, 1.0 - math.exp(-2.0 * math.pi * 5.0 * TS), sent


def test_the_levels_see_the_last_command_plus_the_low_passed_deviation_of_the_measured_velocity() -> None:
    law, state, work, filtered, alpha, sent = _filter_at_5_hz()
    first = filtered(sent + 0.01, 10_000_000)
    np.testing.assert_allclose(first, sent + 0.01, atol=1e-15)  # the first reading is taken as it is
    second = filtered(sent + 0.03, 20_000_000)
    np.testing.assert_allclose(second, sent + 0.01 + alpha * 0.02, atol=1e-15)
    assert np.isnan(filtered(np.full(7, np.nan), 30_000_000)).all()
    np.testing.assert_allclose(state["deviation"][0], 0.01 + alpha * 0.02, atol=1e-15)  # NaN left out of it
    reset_state(law, state, work)  # what the face's reset() does
    assert not state["has_deviation"][0]


def test_a_tick_without_a_new_joint_sample_keeps_the_deviation_and_follows_the_new_command() -> None:
    """A joint state lost or late: the old sample against the new command would read the command's
    own change as the robot lagging it (here 0.05 rad/s on every joint), and the levels would brake a
    lag that is not there. The deviation holds until a sample it has not seen comes."""
    _, state, _, filtered, alpha, sent = _filter_at_5_hz()
    filtered(sent + 0.01, 10_000_000)
    state["dq_cmd"][0] = sent + 0.05  # the next command, and no new sample before the next tick
    np.testing.assert_allclose(filtered(sent + 0.01, 10_000_000), sent + 0.05 + 0.01, atol=1e-15)
    np.testing.assert_allclose(state["deviation"][0], 0.01, atol=1e-15)
    # The next sample is taken in against the command then.
    np.testing.assert_allclose(filtered(sent + 0.07, 20_000_000), sent + 0.05 + 0.01 + alpha * 0.01, atol=1e-15)
