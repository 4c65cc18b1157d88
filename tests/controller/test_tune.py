"""cotrans tune (controller/tune.py): the paper's §8.1 steps on identified figures, a profile that loads."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest

from controller.config import PROFILES_DIR, load_config
from controller.tune import BAND_FRACTION, Figures, TuneError, tune, tune_from_file

QUIET = Figures(28.0, (0.009, 0.009, 0.018), (0.0005, 0.0005, 0.0005), 0.3, 0.02, 0.25, (0.024, 0.0, 0.042))


def test_a_robot_at_the_papers_bandwidth_gets_the_cell_profile_with_its_measured_load() -> None:
    cfg, _ = tune(QUIET)
    cell = load_config(PROFILES_DIR / "cell.toml")
    assert cfg.tool.load_mass_kg == 0.25 and cfg.tool.load_com_m == (0.024, 0.0, 0.042)
    for name in ("ts_s", "wrench_filter_hz", "velocity_filter_hz"):
        assert getattr(cfg, name) == pytest.approx(getattr(cell, name))
    for sec in ("level1", "level2", "level3", "level4", "guard"):
        a, b = getattr(cfg, sec), getattr(cell, sec)
        for f in ("k", "u_plus", "k_v", "k_p", "f_l0_n", "f_gamma0_nm", "centring_gain"):
            if hasattr(b, f):
                assert getattr(a, f) == pytest.approx(getattr(b, f)), f"{sec}.{f}"


@pytest.mark.parametrize(("f_rc", "ts"), [(15.0, 0.04), (8.0, 0.07), (30.0, 0.02), (50.0, 0.01)])
def test_the_control_period_puts_the_sliding_mode_frequency_below_the_robots_bandwidth(f_rc: float, ts: float) -> None:
    cfg, _ = tune(Figures(f_rc, QUIET.force_noise_n, QUIET.torque_noise_nm))
    assert cfg.ts_s == pytest.approx(ts)
    assert 1.0 / (2.0 * cfg.ts_s) <= f_rc
    # the kinematic poles scale with Tₛ: 1/K1·Tₛ and K3,v·Tₛ as in the paper's §8.2
    assert cfg.level1.k[0] / cfg.ts_s == pytest.approx(0.05 / 0.02)
    assert cfg.level3.k_v == pytest.approx(1.0 / (2.0 * cfg.ts_s) / 5.0, rel=1e-3)
    # eq. (20): level 1's chattering band stays within its share of the 1° bound, and below it u1+/K1,
    # the acceleration that met the bound (11) at the cell profile's Tₛ, is kept
    assert cfg.ts_s * cfg.level1.u_plus <= BAND_FRACTION * math.radians(1.0)
    capped = BAND_FRACTION * math.radians(1.0) / cfg.ts_s
    assert cfg.level1.u_plus == pytest.approx(min(cfg.level1.k[0] * 0.05 / 0.05, capped), rel=1e-4)


def test_the_force_thresholds_rise_above_a_noisy_sensor() -> None:
    cfg, text = tune(Figures(28.0, (0.2, 0.2, 0.3), (0.002, 0.002, 0.03), 3.0, 0.2))
    assert cfg.level2.f_l0_n == pytest.approx(10 * (0.2**2 + 0.2**2 + 0.3**2) ** 0.5 + 0.3, rel=1e-3)
    assert cfg.level2.f_gamma0_nm == pytest.approx(10 * 0.03 + 0.02, rel=1e-3)
    assert "Step 6" in text


def test_the_tuned_profile_loads_with_load_config_and_explains_each_step(tmp_path: Path) -> None:
    doc = {"velocity_loop": {"f_rc_hz": 15.0}, "sensor": {"noise": [0.01, 0.01, 0.02, 5e-4, 5e-4, 5e-4],
                                                          "drift_per_10min": [0.1, 0.2, 0.3, 0.01, 0.01, 0.01]},
           "load": {"mass_kg": 0.75, "com_m": [0.048, 0.0, 0.054]}}
    path = tmp_path / "identified.json"
    path.write_text(json.dumps(doc))
    text = tune_from_file(path)
    for step in ("Step 1", "Step 2", "Step 3", "Step 4", "Step 5", "Step 6", "Step 7"):
        assert step in text
    out = tmp_path / "tuned.toml"
    out.write_text(text)
    cfg = load_config(out)
    assert cfg.ts_s == pytest.approx(0.04) and cfg.tool.load_mass_kg == 0.75


def test_figures_without_the_bandwidth_step_say_which_step_to_run() -> None:
    with pytest.raises(TuneError, match="--only bandwidth"):
        Figures.from_identified({"sensor": {}})
