"""The hand as physiology has it (issue 24): its impedance from the model's equations is what the Hand
produces at the 1 kHz step; the default person is passive from 0 to 15 Hz and the hand of before is not
below 5 Hz; the named hands load through the TOML loader; the delayed-impedance profile is the hand of
before, bit for bit; the hand's mass rides stably on a light handle; tremor grows with force."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from contract.errors import ConfigError
from contract.settings import load_toml
from tests.support.oracle import hand_before_24 as before
from sim_backend.experiments.robustness import IDEAL_HAND
from sim_backend.world.hand import HAND_PROFILES, Hand, OperatorConfig, profile_overrides
from sim_backend.world.hand_impedance import impedance, measured_impedance, passive_below
from sim_backend.world.physics import WorldConfig, load_plant

R0 = np.eye(3)
ZERO = np.zeros(3)
FREQUENCIES_HZ = [0.5, 1.9, 3.0, 5.0, 8.0, 12.0]
"""Where the simulated hand is fitted against the analytical Z (Hz)."""
RELATIVE_TOLERANCE = 0.05
"""|Re Z simulated − Re Z analytical| ≤ this × |Z analytical| + :data:`ABSOLUTE_TOLERANCE`: the 1 kHz step's
own error (trapezoidal hand mass, semi-implicit reflex low-pass, delays in whole steps) stays below it."""
ABSOLUTE_TOLERANCE = 0.5
"""N·s/m (N·m·s/rad for the turn: scaled by the torsion over the linear stiffness)."""


def quiet(op: OperatorConfig) -> OperatorConfig:
    """``op`` linearised: no tremor, no stiffness wander (what the analytical Z describes)."""
    return replace(op, tremor_force_n=0.0, tremor_force_fraction=0.0, stiffness_variation=0.0)


@pytest.mark.parametrize("name", sorted(HAND_PROFILES))
def test_the_analytical_net_damping_is_what_the_hand_produces_at_the_1_khz_step(name: str) -> None:
    op = quiet(OperatorConfig.profile(name))
    z = impedance(op, FREQUENCIES_HZ)
    sim = measured_impedance(op, FREQUENCIES_HZ, settle_s=2.0)
    assert (np.abs(sim.real - z.real) <= RELATIVE_TOLERANCE * np.abs(z) + ABSOLUTE_TOLERANCE).all(), (z.real, sim.real)


def test_the_torsional_grip_follows_the_same_model_as_the_linear_one() -> None:
    op = quiet(OperatorConfig())
    f = [1.0, 5.0]
    z = impedance(op, f, "torsion")
    sim = measured_impedance(op, f, amplitude=0.01, channel="torsion", settle_s=2.0)
    scale = op.torsion_nm_rad / op.stiffness_n_m
    assert (np.abs(sim.real - z.real) <= RELATIVE_TOLERANCE * np.abs(z) + ABSOLUTE_TOLERANCE * scale).all()
    assert passive_below(op, channel="torsion") >= 0.0


def test_the_default_hand_is_passive_from_0_to_15_hz_and_the_delayed_impedance_hand_is_not_below_5_hz() -> None:
    default = OperatorConfig()
    assert passive_below(default, 15.0) >= 0.0
    for factor in (1.0 - default.stiffness_variation, 1.0 + default.stiffness_variation):  # braced or relaxed
        wandered = replace(default, stiffness_n_m=default.stiffness_n_m * factor,
                           damping_n_s_m=default.damping_n_s_m * factor)
        assert passive_below(wandered, 15.0) >= 0.0
    old = OperatorConfig.profile("delayed_impedance")
    below_5 = np.linspace(0.05, 4.95, 99)
    assert (impedance(old, below_5).real < 0).all()
    # the reference's [E] figure: Re Z = B(1 − f + f cos ωτ) − f K sin(ωτ)/ω, −1.4 N·s/m at 1.9 Hz
    assert impedance(old, [1.9]).real[0] == pytest.approx(-1.43, abs=0.01)
    assert passive_below(OperatorConfig.profile("stiff_grip")) > 0.0
    chasing = impedance(OperatorConfig.profile("chasing"), [0.5, 1.0, 2.0]).real
    assert (chasing < -5.0).all()  # the chasing person supplies energy below 1/(2τ) = 2.5 Hz


@pytest.mark.parametrize("name", sorted(HAND_PROFILES))
def test_each_named_hand_loads_through_the_toml_loader_as_dotted_overrides_or_a_table(name: str, tmp_path) -> None:
    op = OperatorConfig.profile(name)
    assert load_plant("realistic", profile_overrides(name)).operator == op
    lines = ["[operator]"]
    for dotted, value in profile_overrides(name).items():
        text = f'"{value}"' if isinstance(value, str) else (list(value) if isinstance(value, tuple) else value)
        lines.append(f"{dotted.split('.', 1)[1]} = {text}")
    path = tmp_path / f"{name}.toml"
    path.write_text("\n".join(lines) + "\n")
    assert load_plant(path).operator == op  # a plant file with an [operator] table
    alone = tmp_path / f"{name}-hand.toml"
    alone.write_text("\n".join(lines[1:]) + "\n")
    assert load_toml(OperatorConfig, alone) == op  # or the hand's own table


def test_the_ideal_hand_overrides_of_the_robustness_matrix_are_the_ideal_hand() -> None:
    assert load_toml(WorldConfig, None, IDEAL_HAND).operator == OperatorConfig.ideal()
    assert OperatorConfig.ideal().is_ideal


@pytest.mark.parametrize("overrides, field", [
    ({"operator.reflex_share": 1.5}, "operator.reflex_share"),
    ({"operator.model": "robotic"}, "operator.model"),
    ({"operator.voluntary_delay_s": -0.2}, "operator.voluntary_delay_s"),
    ({"operator.hand_mass_kg": 1.0, "operator.grip_stiffness_n_m": 0.0}, "operator.grip_stiffness_n_m"),
])
def test_the_world_config_refuses_a_bad_hand_naming_the_operator_field(overrides: dict, field: str) -> None:
    with pytest.raises(ConfigError) as err:
        load_plant("realistic", overrides)
    assert err.value.field == field


def test_the_delayed_impedance_profile_is_the_hand_before_issue_24_bit_for_bit() -> None:
    new_op, old_op = OperatorConfig.profile("delayed_impedance"), before.OperatorConfig()
    new, old = Hand(seed=5), before.Hand(seed=5)
    rng = np.random.default_rng(11)
    for n in range(3000):
        held = n % 1000 < 900  # it lets go and takes the handle again
        pos, vel, w = rng.normal(0, 0.01, 3), rng.normal(0, 0.05, 3), rng.normal(0, 0.2, 3)
        angle = 0.2 * math.sin(n * 1e-3 * 3.0)
        rot = np.array([[math.cos(angle), -math.sin(angle), 0.0], [math.sin(angle), math.cos(angle), 0.0], [0, 0, 1.0]])
        for hand in (new, old):
            hand.grasped, hand.target, hand.velocity, hand.turn_rad, hand.turn_rate = held, ZERO, ZERO, 0.1, 0.0
        a, b = new.pull(new_op, pos, vel, rot, w), old.pull(old_op, pos, vel, rot, w)
        if b is None:
            assert a is None
        else:
            assert np.array_equal(a[0], b[0]) and a[1] == b[1]


def test_the_default_hand_rides_stably_on_a_light_free_handle_at_the_1_khz_step() -> None:
    # a 0.2 kg handle (lighter than any tool on the arm), free, coupled explicitly as the physics couples it
    op = quiet(OperatorConfig())
    hand = Hand(dt_s=1e-3)
    hand.grasped, hand.target, hand.velocity = True, ZERO, ZERO
    x, v, mass, dt = np.array([0.01, 0.0, 0.0]), np.zeros(3), 0.2, 1e-3
    peak = []
    for n in range(5000):
        force, _ = hand.pull(op, x, v, R0, ZERO)
        v = v + dt * force / mass
        x = x + dt * v
        peak.append(abs(x[0]))
    assert max(peak[-1000:]) < 1e-4  # released 1 cm from the intent, it settles there, with no ringing left
    assert np.isfinite(hand.hand_state).all()


def test_the_tremor_grows_with_the_force_exerted() -> None:
    rest, fraction = 0.03, 0.005
    op = OperatorConfig.ideal(tremor_force_n=rest, tremor_force_fraction=fraction)
    hand = Hand(dt_s=1e-3)
    hand.grasped, hand.target, hand.velocity = True, np.array([0.02, 0.0, 0.0]), ZERO
    f = np.array([hand.pull(op, ZERO, ZERO, R0, ZERO)[0] for _ in range(20000)])
    pulled = op.stiffness_n_m * 0.02  # 6 N along x
    assert f[:, 0].mean() == pytest.approx(pulled, abs=0.01)
    assert (f - f.mean(axis=0)).std(axis=0) == pytest.approx([rest + fraction * pulled] * 3, rel=0.15)
