"""The ride's figures (sim_backend.experiments.ride) on traces whose answers are known in closed form."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from contract.errors import ConfigError
from contract.settings import section, validate_settings
from sim_backend.experiments.ride import (WHIRL_SHARE_LIMIT, Glass, accelerations, height_oscillation, ride,
                                          surface_rise)
from sim_backend.world.truth import TraceSample

DT = 0.02  # the trace's 50 Hz


def trace_of(x: np.ndarray, z: np.ndarray | None = None, t: np.ndarray | None = None,
             grasped: np.ndarray | None = None) -> list[TraceSample]:
    """A level tool (roll 180°, pitch 0) moving along x (and z), held throughout unless said otherwise."""
    t = np.arange(len(x)) * DT if t is None else t
    z = np.full(len(x), 0.5) if z is None else z
    held = np.ones(len(x), bool) if grasped is None else grasped
    return [TraceSample(float(ti), (float(xi), 0.0, float(zi)), (math.pi, 0.0, 0.0), 0.0, bool(g), "move")
            for ti, xi, zi, g in zip(t, x, z, held)]


def test_the_acceleration_is_exact_for_a_parabola_on_uneven_sampling_and_blind_to_the_sliding_modes_chatter():
    rng = np.random.default_rng(1)
    t = np.cumsum(rng.uniform(0.015, 0.025, 200))
    pos = np.stack([1.5 * t**2, -0.5 * t**2 + t, np.zeros_like(t)], axis=1)
    np.testing.assert_allclose(accelerations(t, pos)[2:-2], np.tile([3.0, -1.0, 0.0], (196, 1)), atol=1e-9)
    t = np.arange(0, 4, DT)
    chatter = np.zeros((len(t), 3))
    chatter[:, 0] = 1e-4 * (-1.0) ** np.arange(len(t))  # velocity switching every 20 ms: f_SM = 25 Hz
    assert np.abs(accelerations(t, chatter)[2:-2]).max() < 1e-9


def test_a_slow_guiding_motion_has_no_whirl_and_a_2_hz_sway_is_all_whirl():
    t = np.arange(0, 20, DT)
    slow = ride(trace_of(0.3 * (1 - np.cos(2 * math.pi * 0.1 * t))))
    sway = ride(trace_of(0.01 * np.sin(2 * math.pi * 2.0 * t)))
    assert slow.whirl_share < 0.01
    assert sway.whirl_share > 0.95
    assert slow.whirl_share < WHIRL_SHARE_LIMIT < sway.whirl_share


def test_the_height_oscillation_is_peak_to_peak_around_the_moving_mean():
    t = np.arange(0, 20, DT)
    z = 0.5 + 0.1 * t + 0.004 * np.sin(2 * math.pi * 2.0 * t)  # a slow climb the person means, a 2 Hz saw
    assert height_oscillation(t, z, [(0, len(t))]) == pytest.approx(0.008, rel=0.05)


def test_a_steady_acceleration_spills_the_glass_above_the_quasi_static_limit_and_not_below():
    glass = Glass()
    limit = glass.quasi_static_limit_mps2
    assert limit == pytest.approx(9.81 * 2 * 5 / 45)
    t = np.arange(0, 30, DT)
    ramp = np.clip(t / 10, 0, 1)  # eased in over 10 s, so the slosh mode is barely excited
    for factor, spills in ((0.9, False), (1.1, True)):
        a = factor * limit * ramp
        x = np.cumsum(np.cumsum(a) * DT) * DT
        r = ride(trace_of(x), glass)
        assert r.spills is spills, (factor, r)
    r = ride(trace_of(np.cumsum(np.cumsum(0.9 * limit * ramp) * DT) * DT), glass)
    assert r.spill_margin == pytest.approx(0.1, abs=0.03)


def test_the_slosh_figure_amplifies_a_sway_at_the_mode_and_follows_a_slow_one():
    glass = Glass()
    assert glass.mode_hz == pytest.approx(4.5, abs=0.1)  # reference §4: 4.5–4.8 Hz
    t = np.arange(0, 20, DT)
    peak = 0.5  # m/s², a quarter of the quasi-static limit
    envelope = np.clip(t / 2, 0, 1)
    rises = {}
    for f_hz in (1.0, glass.mode_hz):
        w = 2 * math.pi * f_hz
        r = ride(trace_of(envelope * peak / w**2 * np.sin(w * t)), glass)
        assert not r.spills  # quasi-static: a quarter of the limit
        rises[f_hz] = r.slosh_rise_max_m / r.surface_rise_max_m
    assert rises[1.0] == pytest.approx(1.05, abs=0.1)
    assert rises[glass.mode_hz] > 5.0


def test_a_tilted_plate_raises_the_liquid_at_the_wall_by_r_tan_tilt():
    glass = Glass()
    tilt = math.radians(5.0)
    c, s = math.cos(tilt), math.sin(tilt)
    rot = np.array([[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, -1.0]]) @ np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])
    n = 500
    rise = surface_rise(np.repeat(rot[None], n, 0), np.zeros((n, 3)), glass)
    np.testing.assert_allclose(rise, glass.diameter_m / 2 * math.tan(tilt), rtol=1e-6)


def test_only_the_held_stretches_count_and_a_run_never_held_has_no_ride():
    t = np.arange(0, 10, DT)
    x = np.where(t < 5, 0.0, 0.01 * np.sin(2 * math.pi * 2.0 * t))  # it sways only after the hand let go
    held = t < 5
    assert ride(trace_of(x, grasped=held)).acc_p99_mps2 < 1e-9
    never = ride(trace_of(x, grasped=np.zeros(len(t), bool)))
    assert math.isnan(never.acc_rms_mps2) and never.as_dict()["acc_rms_mps2"] is None


def test_a_sample_delivered_twice_or_late_is_left_out_rather_than_dividing_by_zero():
    t = np.arange(0, 10, DT)
    x = 0.01 * np.sin(2 * math.pi * 0.3 * t)
    clean = trace_of(x)
    messy = clean[:100] + [clean[99], clean[50]] + clean[100:]
    assert ride(messy).as_dict() == ride(clean).as_dict()


@pytest.mark.parametrize("field", ["diameter_m", "depth_m", "freeboard_m", "damping_ratio"])
@pytest.mark.parametrize("value", [0.0, -0.01, math.nan, math.inf])
def test_a_glass_figure_that_is_not_a_positive_number_is_refused_by_its_field_name(field, value):
    with pytest.raises(ConfigError) as caught, section("glass"):
        validate_settings(replace(Glass(), **{field: value}))
    assert caught.value.field == f"glass.{field}"
    assert "positive" in caught.value.problem
    validate_settings(Glass())  # the default glass passes
