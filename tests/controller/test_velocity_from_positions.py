"""The joint velocity the controller works with, from successive position samples over their header
stamps (``ControllerConfig.velocity_source = "position"``), and what it does for a tool at rest."""

from __future__ import annotations

import numpy as np
import pytest

from contract.errors import ConfigError
from controller.config import load_config
from controller.core import CooperativeController
from sim_backend.experiments.robustness import matrix, run_cell

MS = 1_000_000


def test_the_velocity_is_the_position_difference_over_the_stamps_and_falls_back_to_the_reported_one() -> None:
    ctl = CooperativeController()
    q0 = np.radians(ctl.config.level4.q0_deg)
    noisy = np.full(7, 0.3)  # what the robot's differentiated velocity says
    step = np.linspace(-1e-3, 1e-3, 7)

    np.testing.assert_array_equal(ctl.differenced_velocity(q0, noisy, 0), noisy)  # the first sample
    v = ctl.differenced_velocity(q0 + step, noisy, 10 * MS)
    np.testing.assert_allclose(v, step / 0.01, rtol=1e-12)
    np.testing.assert_array_equal(ctl.differenced_velocity(q0 + step, noisy, 10 * MS), v)  # the same sample, seen again
    np.testing.assert_array_equal(ctl.differenced_velocity(q0 + 2 * step, noisy, 10 * MS), noisy)  # no new stamp
    np.testing.assert_array_equal(ctl.differenced_velocity(q0 + 3 * step, noisy, 310 * MS), noisy)  # a 0.3 s gap
    np.testing.assert_allclose(ctl.differenced_velocity(q0 + 4 * step, noisy, 330 * MS), step / 0.02, rtol=1e-9)
    # a burst after a stall: the same positions again, 5 µs later, keep the velocity; the next sample
    # is differenced against the burst's first
    burst = ctl.differenced_velocity(q0 + 4 * step, noisy, 330 * MS + 5_000)
    np.testing.assert_allclose(burst, step / 0.02, rtol=1e-9)
    np.testing.assert_allclose(ctl.differenced_velocity(q0 + 5 * step, noisy, 340 * MS), step / 0.01, rtol=1e-9)
    bad = noisy.copy()
    bad[2] = np.nan
    assert np.isnan(ctl.differenced_velocity(q0, bad, 350 * MS)[2])  # left for the safety layer to stop on


def test_the_reported_velocity_can_still_be_chosen_and_a_misspelt_source_is_refused() -> None:
    ctl = CooperativeController(load_config(overrides={"velocity_source": "reported"}))
    np.testing.assert_array_equal(ctl.differenced_velocity(np.zeros(7), np.full(7, 0.3), 0), np.full(7, 0.3))
    np.testing.assert_array_equal(ctl.differenced_velocity(np.full(7, 1e-3), np.full(7, 0.3), 10 * MS), np.full(7, 0.3))
    with pytest.raises(ConfigError, match="velocity_source"):
        load_config(overrides={"velocity_source": "encoder"})


@pytest.mark.slow  # a scenario run on PyBullet
def test_a_released_tool_stays_within_a_centimetre_per_ten_seconds_on_the_realistic_plant() -> None:
    """With the encoders' differentiated velocity, level 3 chased its noise: the resting tool drew
    15.9 mm per 10 s in this cell; from the positions, 3 mm."""
    result = run_cell(next(c for c in matrix() if c.name == "none · push_release"))
    assert not result.error, result.error
    assert result.travel_per_10s_m is not None and result.travel_per_10s_m < 0.010, result.travel_per_10s_m
    assert result.rest_s is not None and result.rest_s < 1.0
