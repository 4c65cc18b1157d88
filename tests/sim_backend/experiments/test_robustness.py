"""The robustness matrix (sim_backend/experiments/robustness.py): its table, the overrides it validates, the metrics
it computes from the ground truth, its pass rule, and two cells run through the real lockstep runs."""

from __future__ import annotations

import io
import json
import math

import numpy as np
import pytest

from cotrans.cli import main
from sim_backend.experiments import robustness
from sim_backend.experiments.results import LevelCounts, RunFacts
from sim_backend.experiments.ride import WHIRL_SHARE_LIMIT
from sim_backend.experiments.robustness import (Cell, CellResult, RobustnessError, Scale, hand_free_travel, heat_map,
                                                matrix, measure, missing_field, quick_matrix, run_matrix, select_cells,
                                                world_for)
from sim_backend.world.physics import WorldConfig
from sim_backend.world.truth import TraceSample

DT = 0.02


def synthetic_trace(drift_mps: float, grasp_until: float = 2.0, coast_until: float = 2.4, end: float = 13.0,
                    pre_grasp_motion: bool = False) -> list[TraceSample]:
    """Held and moved at 0.1 m/s along x until ``grasp_until``; coasting at 0.05 m/s to ``coast_until``;
    then drifting at ``drift_mps`` along y until ``end``. Roll 180.3°, pitch −0.6° throughout."""
    trace, x, y = [], 0.0, 0.0
    for k in range(int(round(end / DT)) + 1):
        t = k * DT
        grasped = 0.5 <= t < grasp_until
        if t < 0.5:
            speed = 0.05 if pre_grasp_motion else 0.0
            x += speed * DT
        elif grasped:
            speed = 0.1
            x += speed * DT
        elif t < coast_until:
            speed = 0.05
            x += speed * DT
        else:
            speed = drift_mps
            y += speed * DT
        rpy = (math.radians(180.3), math.radians(-0.6), 0.0)
        trace.append(TraceSample(t, (x, y, 0.3), rpy, speed, grasped, "push" if grasped else "after"))
    return trace


def facts(stops: list[str] | None = None) -> RunFacts:
    return RunFacts(constrained={"roll": (180.0, 1.0), "pitch": (0.0, 1.0)}, band_deg={"roll": 0.006, "pitch": 0.006},
                    counts=LevelCounts(ticks=100, level1=10, level2=40), safety_stops=stops or [])


def test_hand_free_travel_counts_from_a_second_after_release_and_not_before_the_grasp() -> None:
    path, window = hand_free_travel(synthetic_trace(0.0005, pre_grasp_motion=True))
    assert window == pytest.approx(13.0 - 3.0, abs=DT)  # from release + 1 s to the end
    assert path == pytest.approx(0.0005 * window, rel=1e-6)  # the coast and the pre-grasp motion are not counted


def test_the_metrics_of_a_synthetic_run_are_the_known_numbers() -> None:
    r = measure(CellResult(Cell("test", "", "push_release")), synthetic_trace(0.0005), facts())
    assert r.max_dev_deg == pytest.approx({"roll": 0.3, "pitch": 0.6})
    assert r.limit_deg == pytest.approx({"roll": 1.006, "pitch": 1.006})
    assert r.level1_frac == 0.1 and r.level2_frac == 0.4
    assert r.released and r.rest_s == pytest.approx(0.4, abs=DT)  # below 5 mm/s from 2.4 s, released at 2.0 s
    assert r.travel_per_10s_m == pytest.approx(0.005, rel=1e-3)
    assert r.passed and r.failures == []
    ride_parts = [1.0 - r.ride["spill_margin"]]
    if r.ride["whirl_share"] is not None:  # a hold too short to resolve 1.2 Hz has none
        ride_parts.append(r.ride["whirl_share"] / WHIRL_SHARE_LIMIT)
    assert r.severity == pytest.approx(max(0.6 / 1.006, *ride_parts))  # the worst criterion over its limit


def test_drift_over_a_centimetre_per_10_s_with_no_hand_fails_on_travel_and_rest() -> None:
    r = measure(CellResult(Cell("test", "", "push_release")), synthetic_trace(0.0015), facts())
    assert r.travel_per_10s_m == pytest.approx(0.015, rel=1e-3)
    assert r.rest_s is not None and r.rest_s == pytest.approx(0.4, abs=DT)  # 1.5 mm/s is below 5 mm/s: at rest
    assert r.failures == ["travel"] and r.severity == pytest.approx(1.5, rel=1e-3)


def test_a_tool_that_never_comes_to_rest_fails_on_rest() -> None:
    r = measure(CellResult(Cell("test", "", "push_release")), synthetic_trace(0.006), facts())
    assert r.rest_s is None and "rest" in r.failures and not r.passed


def test_a_late_rest_fails_and_an_angle_past_bound_plus_band_fails() -> None:
    r = measure(CellResult(Cell("test", "", "push_release")), synthetic_trace(0.0, coast_until=3.2), facts())
    assert r.rest_s == pytest.approx(1.2, abs=DT) and r.failures == ["rest"]
    r.max_dev_deg["pitch"] = 1.007  # just past 1° + 0.006°
    assert r.failures == ["angles", "rest"]


def test_a_stop_fails_a_cell_unless_it_is_meant_to_stop_and_one_meant_to_stop_must() -> None:
    trace = synthetic_trace(0.0)
    assert measure(CellResult(Cell("t", "", "s")), trace, facts(["orientation_lost"])).failures == ["stop"]
    meant = Cell("t", "", "s", expect_stop=True)
    assert measure(CellResult(meant), trace, facts(["orientation_lost"])).passed
    assert measure(CellResult(meant), trace, facts()).failures == ["no stop"]


def test_the_matrix_covers_every_disturbance_on_the_three_scenarios_and_the_yaw_and_twist_cases() -> None:
    cells = matrix()
    for disturbance in ("velocity noise", "velocity bias", "stiction", "servo bandwidth", "joint stiffness",
                        "gravity-model error", "F/T drift", "F/T noise", "tremor", "payload", "hand speed"):
        rows = [c for c in cells if c.disturbance == disturbance]
        assert {c.scenario for c in rows} == {"experiment1", "experiment2", "push_release"}, disturbance
        assert 2 <= len({c.level for c in rows}) <= 3, disturbance
    assert {c.scenario for c in cells if c.disturbance == "constant yaw torque"} == {"yaw_torque"}
    assert {c.scenario for c in cells if c.disturbance == "fast twist"} == {"fast_twist"}
    assert len({c.name for c in cells}) == len(cells)
    top = {c.scenario: c.speed for c in cells if c.disturbance == "hand speed" and c.level == "0.3 m/s"}
    assert top == pytest.approx({"experiment1": 3.0, "experiment2": 3.75, "push_release": 3.0})  # 0.3 m/s everywhere


def test_the_quick_subset_is_small_and_has_an_ideal_cell() -> None:
    cells = quick_matrix()
    assert 3 <= len(cells) <= 5 and any(c.plant == "ideal" for c in cells)


def test_an_override_naming_no_worldconfig_field_is_refused_by_name() -> None:
    assert missing_field(WorldConfig, "velocity_loop.noise_rad_s") == ""
    assert "'velocity_loop.noise': is not a field of VelocityLoopConfig" in missing_field(WorldConfig, "velocity_loop.noise")
    with pytest.raises(RobustnessError, match=r"'velocity_loop.wobble'.*VelocityLoopConfig|velocity_loop has no field 'wobble'"):
        world_for(Cell("bad", "", "push_release", world=(("velocity_loop.wobble", 1.0),)))
    with pytest.raises(RobustnessError, match="noise_rad_s"):
        world_for(Cell("bad", "", "push_release", world=(("velocity_loop.noise_rad_s", "loud"),)))


def test_a_cell_on_a_field_the_plant_lacks_is_kept_unavailable_with_the_reason(monkeypatch) -> None:
    monkeypatch.setattr(robustness, "_rows", lambda: [
        ("cable drag", [("1 N", {"world": {"cable.drag_n": 1.0}})], ("push_release",)),
        ("velocity noise", [("1 mrad/s", {"world": {"velocity_loop.noise_rad_s": 0.001}})], ("push_release",)),
    ])
    drag, noise = matrix()
    assert "cable.drag_n" in drag.unavailable and not noise.unavailable
    r = CellResult(drag)
    assert r.passed is None and r.row()["available"] is False and "cable.drag_n" in r.row()["unavailable"]


def test_scaled_overrides_are_taken_from_the_plant_profile() -> None:
    base = world_for(Cell("none", "", "push_release"))
    cfg = world_for(Cell("x", "", "push_release", world=(("tool.payload_mass_kg", Scale(3.0)),)))
    assert cfg.tool.payload_mass_kg == pytest.approx(3.0 * base.tool.payload_mass_kg)


def test_a_filter_that_matches_nothing_is_an_error_naming_the_name_form() -> None:
    with pytest.raises(RobustnessError, match="names look like"):
        select_cells(False, "no such disturbance")
    assert main(["robustness", "--only", "no such disturbance"]) == 2


def test_the_heat_map_is_written_for_every_kind_of_cell(tmp_path) -> None:
    good = measure(CellResult(Cell("none", "", "push_release")), synthetic_trace(0.0), facts()).row()
    bad = measure(CellResult(Cell("tremor", "1 N", "experiment1")), synthetic_trace(0.003), facts(["x"])).row()
    na = CellResult(Cell("joint stiffness", "× 0.5", "experiment2", unavailable="no field")).row()
    own = measure(CellResult(Cell("fast twist", "5 s", "fast_twist")), synthetic_trace(0.0), facts()).row()
    doc = {"plant": "test", "passed": 2, "total": 3, "cells": [good, bad, na, own]}
    heat_map(doc, tmp_path / "map.png")
    assert (tmp_path / "map.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_the_report_counts_stress_cells_apart_and_only_cells_that_could_not_run_as_unavailable(tmp_path) -> None:
    cells = [Cell("none", "", "push_release"), Cell("tremor", "1 N", "experiment1"),
             Cell("stiff grip", "1500 N/m", "push_release", stress=True),
             Cell("joint stiffness", "× 0.5", "experiment2", unavailable="no field")]

    def runner(cell: Cell) -> CellResult:  # each cell measured on a synthetic trace: the first passes, the rest fail
        return measure(CellResult(cell), synthetic_trace(0.0 if cell.name == cells[0].name else 0.003), facts())

    doc = run_matrix(cells, tmp_path, stream=io.StringIO(), workers=1, runner=runner)
    assert (doc["passed"], doc["total"], doc["stress_passed"], doc["stress_total"], doc["unavailable"]) == (1, 2, 0, 1, 1)
    assert "(1 unavailable)" in (tmp_path / "robustness.md").read_text()


@pytest.mark.slow  # two lockstep runs on PyBullet, in worker processes
@pytest.mark.usefixtures("compiled_law")
def test_two_real_cells_run_in_two_workers_and_the_ideal_one_passes(tmp_path) -> None:
    by_name = {c.name: c for c in matrix()}
    cells = [by_name["ideal plant and hand · push_release"], by_name["velocity noise 3 mrad/s · push_release"]]
    out = io.StringIO()
    doc = run_matrix(cells, tmp_path, stream=out, workers=2)
    assert {p.name for p in tmp_path.iterdir()} >= {"robustness.json", "robustness.md", "robustness.png"}
    assert json.loads((tmp_path / "robustness.json").read_text()) == doc
    assert doc["total"] == 2 and [r["name"] for r in doc["cells"]] == [c.name for c in cells]
    assert "2/2" in out.getvalue()  # the progress bar reached the end
    for row in doc["cells"]:
        assert row["error"] is None and row["released"] and set(row["max_dev_deg"]) == {"roll", "pitch"}
        assert 0 <= row["level1_active_frac"] <= 1 and 0 < row["level2_active_frac"] <= 1
        assert row["travel_window_s"] >= 10.0  # the run goes on after the scenario so 10 s can be judged
        assert row["limit_deg"]["roll"] == pytest.approx(1.0 + row["band_deg"]["roll"], abs=1e-3)
    ideal = doc["cells"][0]
    assert ideal["pass"] is True, ideal
    assert ideal["rest_s"] <= 1.0 and ideal["travel_per_10s_mm"] < 10.0 and ideal["safety_stops"] == []
    assert "| ideal plant and hand | — | push_release | yes |" in (tmp_path / "robustness.md").read_text()
    assert np.isfinite(doc["cells"][1]["severity"])


def test_a_glass_is_judged_only_on_a_plate_the_task_holds_level() -> None:
    from controller.config import load_config

    assert robustness.plate_level(load_config(None, {}))  # roll 180°, pitch 0: the paper's experiment 1
    assert not robustness.plate_level(load_config(None, {"level1.ref_deg": [210.0, 0.0, 0.0]}))  # experiment 2
    r = CellResult(Cell("t", "", "experiment2"), ride={"spill_margin": -2.0, "whirl_share": 0.05}, carries_glass=False)
    assert r.glass_holds and "spill" not in r.failures
    r.carries_glass = True
    assert not r.glass_holds
