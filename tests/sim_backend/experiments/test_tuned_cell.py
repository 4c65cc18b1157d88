"""Identify and tune on a plant unlike the default one (issue 25 §2): the tuned profile passes what the
default profile fails on a 15 Hz servo; on an 8 Hz servo the realistic plant's own wrist loop diverges."""

from __future__ import annotations

import math

import numpy as np
import pytest

from controller.config import PROFILES_DIR, load_config
from controller.robot_model import build_model
from controller.tune import Figures, tune
from sim_backend.experiments.demo import scenario_config
from sim_backend.experiments.identify_cell import WorldCell
from sim_backend.experiments.robustness import matrix, run_cell
from sim_backend.world.physics import SawyerWorld, load_plant
from sim_backend.world.scenario import load_scenario


def test_a_scenario_on_a_given_profile_keeps_its_task_and_the_profiles_tuning(tmp_path) -> None:
    cfg, text = tune(Figures(15.0, (0.01, 0.01, 0.02), (5e-4, 5e-4, 5e-4), 0.3, 0.02, 0.25, (0.024, 0.0, 0.042)))
    path = tmp_path / "tuned.toml"
    path.write_text(text)
    on_profile = scenario_config(load_scenario("experiment2"), profile=path)
    assert on_profile.ts_s == pytest.approx(0.04) and on_profile.level1.u_plus == cfg.level1.u_plus
    assert on_profile.level1.axes == ("roll", "pitch", "yaw") and on_profile.level1.ref_deg[0] == 210.0
    assert on_profile.tool.load_mass_kg == 0.25


@pytest.mark.slow
def test_on_a_15_hz_servo_the_identified_and_tuned_profile_passes_experiment_1_where_the_default_fails() -> None:
    # the matrix's own cell: identify on a world of that plant in lockstep, tune, run experiment 1,
    # and the same run with the default profile beside it
    cell = next(c for c in matrix() if c.name == "servo bandwidth 15 Hz · experiment1")
    assert cell.tuned
    result = run_cell(cell)
    assert result.default is not None and not result.error, result.error
    assert result.default.passed is False and "angles" in result.default.failures
    assert result.tuned["f_rc_hz"] == pytest.approx(15.0, rel=0.15)
    assert result.tuned["ts_s"] == pytest.approx(0.04)
    assert result.passed, (result.failures, result.max_dev_deg, result.limit_deg, result.rest_s)


def test_on_an_8_hz_servo_the_realistic_plants_wrist_loop_diverges_with_no_controller_at_all() -> None:
    # why no profile can pass the 8 Hz cells: a 0.05 rad/s step on right_j6 alone, nothing else
    # commanded, makes the joint swing at tens of rad/s (15 Hz: it follows with a small overshoot)
    model = build_model(load_config(PROFILES_DIR / "cell.toml"))
    peaks = {}
    for bandwidth_hz in (8.0, 15.0):
        cell = WorldCell(SawyerWorld(load_plant("realistic", {"velocity_loop.bandwidth_hz": bandwidth_hz})), model)
        try:
            rec = cell.run(lambda t, q: np.array([0, 0, 0, 0, 0, 0, 0.05 if t < 1.0 else 0.0]), 3.0)
        finally:
            cell.world.close()
        peaks[bandwidth_hz] = float(np.abs(rec.dq[:, 6]).max())
    assert peaks[15.0] < 0.1
    assert peaks[8.0] > 10.0, peaks
    assert math.isfinite(peaks[8.0])
