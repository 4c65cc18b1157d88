"""Plant profiles: the realistic plant is WorldConfig's default and its TOML says the same; the ideal
plant is today's exact model; scenario disturbances act on either plant."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from contract.errors import ConfigError
from sim_backend.world.hand import OperatorConfig
from sim_backend.world.physics import SawyerWorld, WorldConfig, load_plant, plant_names, world_config_for
from sim_backend.world.scenario import parse_scenario


def test_the_realistic_profile_file_is_the_dataclass_default() -> None:
    assert {"ideal", "realistic"} <= set(plant_names())
    assert load_plant("realistic") == WorldConfig()
    assert WorldConfig().velocity_loop.model == "torque"


def test_the_ideal_profile_is_the_lag_model_with_exact_joint_states_and_an_unlimited_sensor() -> None:
    cfg = load_plant("ideal")
    assert cfg.velocity_loop.model == "lag" and cfg.velocity_loop.torque_scale == 3.0
    assert not cfg.joint_states.measured and cfg.joint_states.publish_hz == 1000.0
    assert cfg.sensor.force_drift_n_10min == 0.0 and cfg.sensor.force_range_n == (0.0, 0.0, 0.0)
    w = SawyerWorld(replace(cfg, operator=OperatorConfig.ideal()))
    try:
        assert w.servo is None
        for _ in range(5):
            w.step()
            assert np.array_equal(w.q, w.q_true) and np.array_equal(w.dq, w.dq_true)
    finally:
        w.close()


@pytest.mark.parametrize("overrides, field", [
    ({"velocity_loop.model": "perfect"}, "velocity_loop.model"),
    ({"elasticity.stiffness_nm_rad": [100.0] * 6}, "elasticity.stiffness_nm_rad"),
    ({"friction.static_nm": [0.0] * 7}, "friction.static_nm[0]"),
    ({"joint_states.publish_hz": 0.0}, "joint_states.publish_hz"),
    ({"sensor.force_range_n": [-1.0, 1.0, 1.0]}, "sensor.force_range_n"),
    ({"velocity_loop.command_delay_s": -0.01}, "velocity_loop.command_delay_s"),
    ({"velocity_loop.noise_rad_s": -0.01}, "velocity_loop.noise_rad_s"),
    ({"sensor.force_drift_n_10min": -0.1}, "sensor.force_drift_n_10min"),
    ({"tool.plate_mass_kg": 0.0}, "tool.plate_mass_kg"),
    ({"tool.payload": True, "tool.payload_mass_kg": 0.0}, "tool.payload_mass_kg"),
    ({"tool.plate_size_m": [0.19, 0.0, 0.003]}, "tool.plate_size_m"),
    ({"operator.reflex_share": 1.5}, "operator.reflex_share"),
    ({"velocity_loop.nosie_rad_s": 0.01}, "velocity_loop.nosie_rad_s"),
])
def test_a_bad_plant_field_is_refused_by_name(overrides: dict, field: str) -> None:
    with pytest.raises(ConfigError) as err:
        load_plant("realistic", overrides)
    assert err.value.field == field


def test_a_plant_file_of_ones_own_loads_over_the_defaults(tmp_path) -> None:
    path = tmp_path / "soft.toml"
    path.write_text("[elasticity]\nstiffness_nm_rad = [300.0, 300.0, 150.0, 150.0, 40.0, 40.0, 40.0]\n")
    cfg = load_plant(path)
    assert cfg.elasticity.stiffness_nm_rad[0] == 300.0 and cfg.velocity_loop.model == "torque"


def _drift_and_deadband(base: WorldConfig) -> tuple[float, float]:
    sc = parse_scenario({"disturbances": {"bias_rad_s": [0.01, 0, 0, 0, 0, 0, 0], "stiction_rad_s": 0.05},
                         "steps": [{"action": "dwell", "seconds": 1.0}]})
    cfg = world_config_for(sc, replace(base, operator=OperatorConfig.ideal()))
    w = SawyerWorld(cfg)
    try:
        q0 = w.q_true.copy()
        cmd = np.zeros(7)
        cmd[0], cmd[3] = 0.05, 0.04  # j0: 0.05 + 0.01 bias − 0.05 stiction = 0.01 rad/s; j3 swallowed
        w.set_command(cmd)
        for _ in range(1000):
            w.step()
        return float(w.q_true[0] - q0[0]), float(abs(w.q_true[3] - q0[3]))
    finally:
        w.close()


@pytest.mark.parametrize("plant", ["realistic", "ideal"])
def test_scenario_bias_and_stiction_act_on_either_plant(plant: str) -> None:
    moved, swallowed = _drift_and_deadband(load_plant(plant))
    assert moved == pytest.approx(0.01, rel=0.15)
    assert swallowed < 1e-3


def test_a_scenario_bandwidth_sets_the_torque_loops_gains() -> None:
    sc = parse_scenario({"disturbances": {"bandwidth_hz": 15.0}, "steps": [{"action": "dwell", "seconds": 1.0}]})
    slow = SawyerWorld(world_config_for(sc))
    fast = SawyerWorld(WorldConfig())
    try:
        assert slow.servo.velocity_gain == pytest.approx(0.5 * fast.servo.velocity_gain)
        assert slow.servo.integral_gain == pytest.approx(0.25 * fast.servo.integral_gain)
    finally:
        slow.close()
        fast.close()


def test_a_scenario_command_delay_holds_each_command_back_by_that_much_on_top_of_the_robot_path() -> None:
    sc = parse_scenario({"disturbances": {"command_delay_s": 0.02}, "steps": [{"action": "dwell", "seconds": 1.0}]})
    w = SawyerWorld(world_config_for(sc, replace(WorldConfig(), operator=OperatorConfig.ideal())))
    try:
        assert w.config.velocity_loop.robot_path_delay_s == pytest.approx(0.002)
        first, second = np.full(7, 0.01), np.full(7, 0.02)
        w.set_command(first)
        seen = []
        for k in range(60):  # 1 ms steps; a second command 10 ms after the first
            if k == 10:
                w.set_command(second)
            w.step()
            seen.append(w.command[0])
        # 20 ms extra + the robot's 2 ms: the step at world time 22 ms tracks the first command, 32 ms the
        # second: none earlier, none lost.
        assert seen[:22] == [0.0] * 22 and seen[22:32] == [0.01] * 10 and seen[32:] == [0.02] * 28
    finally:
        w.close()


@pytest.mark.parametrize("plant, steps", [("realistic", 2), ("ideal", 0)])
def test_the_robot_path_delays_every_command_by_the_plants_figure_and_reports_the_step_that_applies_it(
        plant: str, steps: int) -> None:
    """The realistic plant's robot takes 2 ms (listener → motor controller → joint boards) from a command
    to its loops, whoever gives it; the ideal plant none. The tag comes back at the step that applies it."""
    w = SawyerWorld(replace(load_plant(plant), operator=OperatorConfig.ideal()))
    try:
        applied: list[tuple[str, float]] = []
        w.on_command_applied = lambda tag: applied.append((tag, w.time_s))
        for _ in range(3):
            w.step()
        given = w.time_s
        w.set_command(np.full(7, 0.01), tag="a")
        seen = []
        for _ in range(5):
            seen.append(w.command[0] if not applied else None)
            w.step()
        assert applied == [("a", pytest.approx(given + steps * w.dt))]
        assert w.command[0] == 0.01 and seen[:steps] == [0.0] * steps
    finally:
        w.close()
