"""The person's hand (sim_backend/world/hand.py): the ideal hand is an exact spring-damper; the delayed-impedance
hand sees the handle late; every hand trembles in its band, braces and relaxes repeatably from its seed, and
pushes with a constant wrench when the scenario says so. (The physiological hand's dynamics:
tests/sim_backend/world/test_hand_physiology.py.)"""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest

from contract.errors import ConfigError
from contract.settings import validate_settings
from sim_backend.world.hand import Hand, OperatorConfig

DT = 1e-3
R0 = np.eye(3)
ZERO = np.zeros(3)


def hold(hand: Hand, target: np.ndarray, velocity: np.ndarray = ZERO, turn: float = 0.0, rate: float = 0.0) -> None:
    hand.grasped, hand.target, hand.velocity, hand.turn_rad, hand.turn_rate = True, target, velocity, turn, rate


def rz(angle: float) -> np.ndarray:
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def test_the_ideal_hand_is_exactly_the_spring_damper_and_the_torsional_grip() -> None:
    op = OperatorConfig.ideal()
    assert op.is_ideal and not OperatorConfig().is_ideal
    hand = Hand()
    hold(hand, np.array([0.5, 0.1, 0.3]), np.array([0.1, 0.0, 0.0]), turn=0.2, rate=0.5)
    hand.pull(op, np.array([0.5, 0.1, 0.3]), ZERO, R0, ZERO)  # the grip closes at R0
    p, v, w = np.array([0.49, 0.11, 0.3]), np.array([0.02, 0.0, 0.01]), np.array([0.0, 0.0, 0.1])
    force, tz = hand.pull(op, p, v, rz(0.05), w)
    expected = op.stiffness_n_m * (hand.target - p) + op.damping_n_s_m * (hand.velocity - v)
    assert np.array_equal(force, expected)
    assert tz == pytest.approx(op.torsion_nm_rad * (0.2 - 0.05) + op.torsion_damping_nm_s_rad * (0.5 - 0.1), rel=1e-12)


def test_the_ideal_hand_caps_its_force_and_torque() -> None:
    op = OperatorConfig.ideal()
    hand = Hand()
    hold(hand, np.array([1.0, 0.0, 0.0]), turn=3.0)
    force, tz = hand.pull(op, ZERO, ZERO, R0, ZERO)
    assert np.linalg.norm(force) == pytest.approx(op.max_force_n) and tz == op.max_torque_nm


def test_a_handle_step_reaches_the_delayed_part_of_the_spring_exactly_the_reaction_delay_later() -> None:
    op = OperatorConfig.ideal(model="delayed_impedance", reaction_delay_s=0.05, delayed_fraction=0.4, damping_n_s_m=0.0)
    hand = Hand(dt_s=DT)
    hold(hand, ZERO)
    for _ in range(100):
        hand.pull(op, ZERO, ZERO, R0, ZERO)
    moved = np.array([0.01, 0.0, 0.0])  # the handle jumps 1 cm along +x
    forces = [hand.pull(op, moved, ZERO, R0, ZERO)[0][0] for _ in range(80)]
    k = op.stiffness_n_m
    assert forces[0] == pytest.approx(-0.6 * k * 0.01)  # the part that needs no nerve acts at once
    assert forces[49] == pytest.approx(-0.6 * k * 0.01)  # 49 steps later the feedback still sees the old handle
    assert forces[50] == pytest.approx(-k * 0.01)  # 50 ms later all of it does
    assert forces[79] == pytest.approx(-k * 0.01)


def test_with_all_of_it_delayed_the_grip_sees_the_tool_turn_late_too() -> None:
    op = OperatorConfig.ideal(model="delayed_impedance", reaction_delay_s=0.02, delayed_fraction=1.0,
                              torsion_damping_nm_s_rad=0.0)
    hand = Hand(dt_s=DT)
    hold(hand, ZERO)
    hand.pull(op, ZERO, ZERO, R0, ZERO)
    torques = [hand.pull(op, ZERO, ZERO, rz(0.1), ZERO)[1] for _ in range(25)]
    assert torques[19] == pytest.approx(0.0, abs=1e-12)  # 19 ms after the turn it still sees the old tool
    assert torques[20] == pytest.approx(-op.torsion_nm_rad * 0.1)  # 20 ms after, it sees the turn


def tremor_series(op: OperatorConfig, seconds: float, seed: int = 0) -> np.ndarray:
    hand = Hand(seed=seed, dt_s=DT)
    hold(hand, ZERO)
    return np.array([hand.pull(op, ZERO, ZERO, R0, ZERO)[0] for _ in range(int(seconds / DT))])


def test_the_tremor_has_its_rms_force_per_axis_and_all_its_power_in_its_6_to_12_hz_band() -> None:
    op = OperatorConfig.ideal(tremor_force_n=0.03)
    assert op.tremor_band_hz == (6.0, 12.0)
    f = tremor_series(op, 20.0)
    assert np.sqrt((f**2).mean(axis=0)) == pytest.approx([0.03] * 3, rel=0.15)
    spectrum = np.abs(np.fft.rfft(f, axis=0)) ** 2
    freq = np.fft.rfftfreq(len(f), DT)
    band = (freq >= 5.9) & (freq <= 12.1)
    assert (spectrum[band].sum(axis=0) / spectrum.sum(axis=0) > 0.99).all()
    assert not np.allclose(f[:, 0], f[:, 1])  # each axis trembles on its own


def test_the_tremor_rides_on_a_push_too() -> None:
    op = OperatorConfig.ideal(tremor_force_n=0.05)
    hand = Hand(dt_s=DT)
    hand.follow(SimpleNamespace(grasped=True, target=ZERO, velocity=ZERO, turn_rad=0.0, turn_rate=0.0,
                                push_force=np.array([3.0, 0.0, 0.0]), push_torque_nm=0.0))
    fx = np.array([hand.pull(op, ZERO, ZERO, R0, ZERO)[0][0] for _ in range(2000)])
    assert fx.mean() == pytest.approx(3.0, abs=0.01) and fx.std() == pytest.approx(0.05, rel=0.3)


def stiffness_walk(op: OperatorConfig, seconds: float, seed: int) -> np.ndarray:
    hand = Hand(seed=seed, dt_s=DT)
    out = []
    for _ in range(int(seconds / DT)):
        hand.pull(op, ZERO, ZERO, R0, ZERO)  # the walk goes on whether or not the hand holds the handle
        out.append(hand.stiffness_factor)
    return np.array(out)


def test_the_grip_stiffness_wanders_slowly_within_its_range_and_repeats_with_the_seed() -> None:
    op = OperatorConfig.ideal(stiffness_variation=0.5, stiffness_time_s=2.0)
    a = stiffness_walk(op, 60.0, seed=3)
    assert a.min() >= 0.5 and a.max() <= 1.5
    assert a.max() - a.min() > 0.5  # it does wander over a minute
    assert np.abs(np.diff(a)).max() < 0.02  # slowly: no jumps between 1 ms steps
    lag = int(0.5 / DT)
    assert np.corrcoef(a[:-lag], a[lag:])[0, 1] > 0.6  # half a second apart it is still much the same
    assert np.array_equal(a, stiffness_walk(op, 60.0, seed=3))
    assert not np.allclose(a, stiffness_walk(op, 60.0, seed=4))


def test_the_stiffness_factor_scales_spring_damper_and_grip_together() -> None:
    op = OperatorConfig.ideal(stiffness_variation=0.5)
    hand = Hand(seed=1)
    hold(hand, np.array([0.01, 0.0, 0.0]), np.array([0.1, 0.0, 0.0]), turn=0.1)
    for _ in range(500):
        force, tz = hand.pull(op, ZERO, ZERO, R0, ZERO)
    k = hand.stiffness_factor
    assert k != 1.0
    assert force[0] == pytest.approx(k * (op.stiffness_n_m * 0.01 + op.damping_n_s_m * 0.1))
    assert tz == pytest.approx(k * op.torsion_nm_rad * 0.1)


def test_a_push_applies_its_wrench_wherever_the_handle_is_and_then_the_grip_starts_afresh() -> None:
    op = OperatorConfig.ideal()
    hand = Hand()
    push = SimpleNamespace(grasped=True, target=ZERO, velocity=ZERO, turn_rad=0.0, turn_rate=0.0,
                           push_force=np.array([1.0, -2.0, 3.0]), push_torque_nm=0.4)
    hand.follow(push)
    for p in (ZERO, np.array([0.3, 0.2, 0.1])):
        force, tz = hand.pull(op, p, np.array([0.1, 0.0, 0.0]), rz(0.7), ZERO)
        assert np.array_equal(force, [1.0, -2.0, 3.0]) and tz == 0.4
    after = SimpleNamespace(grasped=True, target=np.array([0.3, 0.2, 0.1]), velocity=ZERO, turn_rad=0.0,
                            turn_rate=0.0, push_force=None, push_torque_nm=0.0)
    hand.follow(after)
    force, tz = hand.pull(op, np.array([0.3, 0.2, 0.1]), ZERO, rz(1.2), ZERO)
    assert np.allclose(force, 0.0) and tz == pytest.approx(0.0)  # the grip closes on the tool as it is now


def test_letting_go_applies_nothing() -> None:
    hand = Hand()
    assert hand.pull(OperatorConfig(), ZERO, ZERO, R0, ZERO) is None


@pytest.mark.parametrize("fields, field, words", [
    ({"reaction_delay_s": -0.1}, "reaction_delay_s", "finite number ≥ 0"),
    ({"tremor_force_n": math.nan}, "tremor_force_n", "finite number ≥ 0"),
    ({"stiffness_variation": 1.0}, "stiffness_variation", "must be below 1"),
    ({"delayed_fraction": 1.5}, "delayed_fraction", "between 0 and 1"),
    ({"stiffness_time_s": 0.0}, "stiffness_time_s", "positive"),
    ({"tremor_band_hz": (12.0, 8.0)}, "tremor_band_hz", "0 < low < high"),
])
def test_a_bad_operator_config_is_refused_by_validate_naming_the_field(fields: dict, field: str, words: str) -> None:
    from sim_backend.world.physics import WorldConfig

    op = OperatorConfig(**fields)  # a dataclass is built as given; the settings' validation checks it, as every one
    with pytest.raises(ConfigError, match=words) as err:
        validate_settings(op)
    assert err.value.field == field
    with pytest.raises(ConfigError, match=words) as err:
        validate_settings(WorldConfig(operator=op))
    assert err.value.field == f"operator.{field}"  # in a world, named from its table
    with pytest.raises(ConfigError):
        Hand().pull(op, ZERO, ZERO, R0, ZERO)  # and the hand refuses to use it


def test_a_tremor_band_beyond_the_physics_nyquist_frequency_is_refused() -> None:
    hand = Hand(dt_s=0.01)
    with pytest.raises(ConfigError, match="Nyquist") as err:
        hand.pull(OperatorConfig(tremor_band_hz=(40.0, 60.0)), ZERO, ZERO, R0, ZERO)
    assert err.value.field == "tremor_band_hz"


def test_the_kinematic_world_seeds_its_hand_from_the_world_and_a_run_repeats_exactly() -> None:
    from controller.config import load_config
    from sim_backend.experiments.lockstep import run_lockstep
    from sim_backend.world.kinematic import KinematicWorld
    from sim_backend.world.physics import WorldConfig
    from sim_backend.world.scenario import load_scenario

    world = KinematicWorld(WorldConfig(seed=7))
    assert world.hand.seed == 7 and world.hand.dt_s == world.dt
    sc = load_scenario("push_release")
    config = load_config(None, sc.controller)
    runs = [run_lockstep(sc, config, WorldConfig(seed=seed), max_s=60.0, physics="kinematic").trace for seed in (1, 1, 2)]
    assert [s.position for s in runs[0]] == [s.position for s in runs[1]]  # the same seed: the same hand, to the bit
    assert [s.position for s in runs[0]] != [s.position for s in runs[2]]
