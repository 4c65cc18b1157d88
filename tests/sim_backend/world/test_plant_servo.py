"""The realistic joint servo measured on the PyBullet plant: bandwidth from the loop's gains, an arm
that yields to a push and sags under a load it does not know, torque limits, and friction."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from sim_backend.experiments.plant_response import frequency_response
from sim_backend.world.hand import OperatorConfig
from sim_backend.world.physics import SawyerWorld, ToolBodyConfig, WorldConfig, load_plant

SWEEP_HZ = (5.0, 10.0, 15.0, 20.0, 25.0, 30.0, 35.0, 40.0, 50.0)


def realistic(**fields) -> WorldConfig:
    return replace(WorldConfig(), operator=OperatorConfig.ideal(), **fields)


def test_the_measured_bandwidth_of_the_base_joint_follows_the_configured_one() -> None:
    """A sine sweep on right_j0: the −3 dB point sits near the target, and halving the target halves it."""
    nominal = frequency_response(realistic(), 0, SWEEP_HZ, periods=3, min_fit_s=0.1)
    assert nominal.bandwidth_hz == pytest.approx(30.0, rel=0.3)
    assert nominal.peak_gain < 1.3
    slow_cfg = realistic()
    slow_cfg = replace(slow_cfg, velocity_loop=replace(slow_cfg.velocity_loop, bandwidth_hz=15.0))
    slow = frequency_response(slow_cfg, 0, (2.0, 5.0, 8.0, 10.0, 12.0, 15.0, 20.0, 25.0), periods=3, min_fit_s=0.1)
    assert slow.bandwidth_hz == pytest.approx(0.5 * nominal.bandwidth_hz, rel=0.25)


def _run(w: SawyerWorld, seconds: float) -> None:
    for _ in range(int(round(seconds / w.dt))):
        w.step()


def _push_excursion(cfg: WorldConfig) -> tuple[float, float]:
    """(displacement after 1 s of a 10 N hand force with zero command, displacement 1 s after the
    hand let go) of the handle (m)."""
    w = SawyerWorld(cfg)
    try:
        start = w.handle_position.copy()
        w.hand.grasped = True
        w.hand.target = start + np.array([0.0, 10.0 / cfg.operator.stiffness_n_m, 0.0])
        _run(w, 1.0)
        pushed = float(np.linalg.norm(w.handle_position - start))
        w.hand.grasped = False
        _run(w, 1.0)
        return pushed, float(np.linalg.norm(w.handle_position - start))
    finally:
        w.close()


def test_the_arm_yields_to_a_push_like_a_spring_and_springs_back_when_let_go() -> None:
    """At zero command the velocity loop's integral is a position spring (K_i per joint): a push
    moves the tool by millimetres where the ideal plant's velocity motors hold it, and it returns."""
    pushed, after = _push_excursion(realistic())
    ideal_pushed, _ = _push_excursion(replace(load_plant("ideal"), operator=OperatorConfig.ideal()))
    assert pushed > 3 * ideal_pushed and pushed > 1e-3
    assert after < 0.2 * pushed


def test_an_unknown_payload_winds_the_springs_and_sags_the_wrist_by_its_torque_over_the_integral_gain() -> None:
    """1 kg the gravity model does not know: the springs carry its torque, and the arm sags until the
    velocity loop's integral (a position spring of K_i) holds it: sag ≈ extra torque / K_i."""
    bare = SawyerWorld(realistic())
    loaded = SawyerWorld(realistic(tool=ToolBodyConfig(payload=True, payload_mass_kg=1.0)))
    try:
        _run(bare, 1.0)
        _run(loaded, 1.0)
        extra = (loaded.servo.deflection - bare.servo.deflection) * np.asarray(WorldConfig().elasticity.stiffness_nm_rad)
        sag = loaded.q_true - bare.q_true
        j = int(np.argmax(np.abs(sag)))
        assert np.max(np.abs(extra)) > 1.0  # N·m more in the springs
        assert abs(sag[j]) > 2e-3
        assert abs(sag[j]) * loaded.servo.integral_gain[j] == pytest.approx(abs(extra[j]), rel=0.25)
    finally:
        bare.close()
        loaded.close()


def test_a_gravity_model_that_is_off_is_taken_up_by_the_integral() -> None:
    cfg = realistic(gravity_model=replace(WorldConfig().gravity_model, mass_error=-0.2))
    w = SawyerWorld(cfg)
    try:
        q0 = w.q_true.copy()
        _run(w, 1.0)
        assert np.max(np.abs(w.q_true - q0)) < 2e-3
        assert np.max(np.abs(w.servo.torque_demand - w.gravity_torque)) > 1.0  # the integral supplies the rest
    finally:
        w.close()


def test_torque_demand_stays_within_the_urdf_effort_limits_on_a_violent_command() -> None:
    w = SawyerWorld(realistic())
    try:
        cmd = np.zeros(7)
        cmd[3] = w.v_max[3]
        w.set_command(cmd)
        peak = np.zeros(7)
        for _ in range(100):
            w.step()
            peak = np.maximum(peak, np.abs(w.servo.torque_demand))
        assert peak[3] == pytest.approx(w.effort[3], rel=1e-9)  # saturated, not beyond
        assert np.all(peak <= w.effort + 1e-9)
    finally:
        w.close()


def test_static_friction_holds_a_motor_that_the_torque_loop_does_not_push_hard_enough() -> None:
    """With the torque loop off (α = 0) and a large breakaway torque, a small velocity command on the
    wrist does not move it; with the default friction the same command does."""
    base = realistic()
    sticky = replace(base, elasticity=replace(base.elasticity, torque_gain=0.0),
                     friction=replace(base.friction, coulomb_nm=(3.0,) * 7, static_nm=(5.0,) * 7))
    moved = {}
    for name, cfg in (("sticky", sticky), ("default", base)):
        w = SawyerWorld(cfg)
        try:
            q0 = w.q_true[6]
            cmd = np.zeros(7)
            cmd[6] = 0.05
            w.set_command(cmd)
            _run(w, 0.5)
            moved[name] = abs(w.q_true[6] - q0)
        finally:
            w.close()
    assert moved["default"] == pytest.approx(0.025, rel=0.2)
    assert moved["sticky"] < 0.2 * moved["default"]
