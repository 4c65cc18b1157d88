"""The estimators of ``cotrans identify`` (bridge/identify/estimators.py) on synthetic records with known answers."""

from __future__ import annotations

import math

import numpy as np
import pytest

from bridge.identify import estimators as est


def test_a_sine_fit_recovers_amplitude_and_phase_through_noise_offset_and_trend() -> None:
    rng = np.random.default_rng(1)
    t = np.sort(rng.uniform(0.0, 2.0, 400))
    y = 0.3 * np.sin(2 * math.pi * 7.0 * t + 0.4) + 0.05 + 0.02 * t + rng.normal(0, 0.01, t.size)
    fit = est.fit_sine(t, y, 7.0)
    assert fit.amplitude == pytest.approx(0.3, rel=0.01)
    assert fit.phase_rad == pytest.approx(0.4, abs=0.01)
    assert fit.amplitude_sd == pytest.approx(0.01 * math.sqrt(2 / 400), rel=0.2)


def _first_order(f: np.ndarray, fb: float, delay: float) -> tuple[np.ndarray, np.ndarray]:
    h = 1.0 / (1.0 + 1j * f / fb) * np.exp(-2j * math.pi * f * delay)
    return np.abs(h), np.angle(h)


def test_a_first_order_loop_gives_its_corner_as_bandwidth_and_its_dead_time_as_delay() -> None:
    f = np.array([2.0, 3.0, 4.5, 6.0, 8.0, 10.0, 13.0, 17.0, 22.0, 28.0, 35.0, 45.0])
    for fb in (30.0, 15.0, 8.0):
        gain, phase = _first_order(f, fb, 0.004)
        fit = est.fit_loop(f, gain, phase)
        assert fit.bandwidth_hz == pytest.approx(fb, rel=0.03)
        assert fit.delay_s == pytest.approx(0.004, abs=0.0005)
        assert not fit.above_sweep


def test_a_loop_faster_than_the_sweep_is_reported_as_at_least_its_top() -> None:
    f = np.array([2.0, 5.0, 10.0, 20.0, 45.0])
    gain, phase = _first_order(f, 200.0, 0.0)
    fit = est.fit_loop(f, gain, phase)
    assert fit.above_sweep and fit.bandwidth_hz == 45.0


def test_a_joint_that_does_not_follow_at_all_is_an_error_that_asks_if_it_is_enabled() -> None:
    with pytest.raises(est.EstimationError, match="enabled"):
        est.fit_loop(np.array([1.0, 2.0, 3.0]), np.zeros(3), np.zeros(3))


def test_noise_and_drift_per_axis_come_from_a_still_record() -> None:
    rng = np.random.default_rng(2)
    t = np.arange(0.0, 30.0, 0.01)
    sigma = np.array([0.01, 0.02, 0.03, 0.001, 0.002, 0.003])
    slope = np.array([0.3, -0.3, 0.0, 0.02, 0.0, -0.02]) / 600.0
    w = rng.normal(0, 1, (t.size, 6)) * sigma + np.outer(t, slope) + 1.0
    fit = est.fit_noise(t, w)
    assert np.allclose(fit.noise, sigma, rtol=0.05)
    assert np.allclose(fit.white_noise, sigma, rtol=0.1)
    assert np.allclose(fit.drift_per_10min, slope * 600, atol=4 * np.array(fit.drift_sd_per_10min))


def test_a_slow_sway_raises_the_noise_but_not_its_white_part() -> None:
    rng = np.random.default_rng(3)
    t = np.arange(0.0, 20.0, 0.01)
    w = rng.normal(0, 0.01, (t.size, 6)) + 0.05 * np.sin(2 * math.pi * 1.3 * t)[:, None]
    fit = est.fit_noise(t, w)
    assert all(n > 0.03 for n in fit.noise)
    assert np.allclose(fit.white_noise, 0.01, rtol=0.15)


def _rotation(axis: np.ndarray, angle: float) -> np.ndarray:
    axis = axis / np.linalg.norm(axis)
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + math.sin(angle) * k + (1 - math.cos(angle)) * k @ k


def _postures(mass: float, com: np.ndarray, bias: np.ndarray, rate: np.ndarray, noise: float, seed: int):
    rng = np.random.default_rng(seed)
    rots = [_rotation(np.array([1.0, 0, 0]), math.pi)]  # the tool facing down
    for ax, ang in (((1, 0, 0), 0.8), ((0, 1, 0), 0.8), ((1, 1, 0), -0.8), ((0, 1, 0), -0.8), ((0, 0, 1), 1.5)):
        rots.append(rots[0] @ _rotation(np.array(ax, float), ang))
    g = np.array([est.gravity_in_tool(r) for r in rots])
    t = np.arange(len(rots)) * 5.0
    f = mass * g
    tq = np.cross(com, f)
    w = np.hstack([f, tq]) + bias + np.outer(t, rate) + rng.normal(0, noise, (len(rots), 6))
    return g, w, t


def test_the_load_fit_recovers_mass_centre_of_mass_and_bias() -> None:
    com = np.array([0.024, 0.0, 0.042])
    bias = np.array([0.5, -0.3, 2.0, 0.02, -0.01, 0.005])
    g, w, _ = _postures(0.25, com, bias, np.zeros(6), 1e-3, 4)
    fit = est.fit_load(g, w)
    assert fit.mass_kg == pytest.approx(0.25, rel=0.01)
    assert np.allclose(fit.com_m, com, atol=1e-3)
    assert np.allclose(fit.bias, bias, atol=5e-3)
    assert fit.mass_sd_kg < 0.005


def test_a_linearly_drifting_bias_is_fitted_when_the_postures_carry_their_times() -> None:
    com = np.array([0.048, 0.0, 0.054])
    rate = np.array([0.01, -0.01, 0.02, 0.001, 0.0, -0.001])
    g, w, t = _postures(0.75, com, np.zeros(6), rate, 1e-4, 5)
    plain = est.fit_load(g, w)
    fit = est.fit_load(g, w, t)
    assert fit.mass_kg == pytest.approx(0.75, rel=0.005)
    assert np.allclose(fit.com_m, com, atol=5e-4)
    assert np.allclose(fit.bias_rate, rate, atol=1e-3)
    assert abs(plain.mass_kg - 0.75) > abs(fit.mass_kg - 0.75)


def test_postures_that_turn_the_tool_about_gravity_only_cannot_tell_the_load_from_the_bias() -> None:
    rots = [_rotation(np.array([0, 0, 1.0]), a) for a in (0.0, 1.0, 2.0, 3.0)]
    g = np.array([est.gravity_in_tool(r) for r in rots])
    with pytest.raises(est.EstimationError, match="tilt the tool"):
        est.fit_load(g, np.zeros((4, 6)))
