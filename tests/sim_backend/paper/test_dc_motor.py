"""The paper's §6 DC-motor study: the outcome the paper reports, and the CLI that writes it."""

from __future__ import annotations

import json

import numpy as np
import pytest

from cotrans.cli import main
from sim_backend.paper.dc_motor import PAPER_CASES, REFERENCE_6_1, simulate


@pytest.fixture(scope="module")
def table() -> dict[str, dict[str, float]]:
    from sim_backend.paper.dc_motor import run_paper_cases

    return run_paper_cases()[1]


E_MAX = 2.0
SLACK = 0.05  # deg/s: the discrete chattering around the band edge (Tₛ·|L_gφ|·u⁺ ≤ 0.3 deg/s on φ)


def test_low_fixed_gain_loses_the_sliding_mode(table) -> None:
    m = table["fsg_low"]
    assert m["max_abs_error"] > E_MAX + 1.0
    assert m["frac_outside"] > 0.2


def test_high_fixed_gain_and_adaptive_gain_keep_the_error_inside_the_band(table) -> None:
    for case in ("fsg_high", "asg"):
        assert table[case]["max_abs_error"] <= E_MAX + SLACK, case


def test_adaptive_gain_gets_there_with_clearly_less_gain_effort_and_chattering(table) -> None:
    high, asg = table["fsg_high"], table["asg"]
    assert asg["mean_gain"] < 0.5 * high["mean_gain"]
    assert asg["rms_control"] < 0.8 * high["rms_control"]
    assert asg["chattering_band"] < 0.5 * high["chattering_band"]


def test_conventional_smc_keeps_the_error_at_zero_by_switching_all_the_time(table) -> None:
    m = table["conventional"]
    assert m["max_abs_error"] < 0.2
    assert m["frac_active"] == 1.0
    assert m["switch_rate_hz"] > 200.0
    assert m["chattering_band"] == pytest.approx(m["chattering_bound"], rel=0.05)  # eq. (20)


def test_one_side_smc_acts_only_at_the_band_edge(table) -> None:
    m = table["one_side"]
    assert m["max_abs_error"] <= E_MAX + SLACK
    assert m["frac_active"] < 0.25
    assert m["switch_rate_hz"] < 10.0


def test_adaptive_gain_rises_while_the_constraint_stays_violated() -> None:
    asg = next(c for c in PAPER_CASES if c.name == "asg")
    tr = simulate(asg, duration_s=1.0)
    assert tr.gain.max() > 45.0 + 30.0  # it had to climb above u⁺(0) = 45
    assert tr.gain.min() >= 1.0  # never below its floor


def test_reference_matches_section_6_1() -> None:
    w0, _ = REFERENCE_6_1(0.0)
    w_peak, _ = REFERENCE_6_1(0.5 / (1.33 / 2))
    assert np.degrees(w0) == pytest.approx(0.0, abs=1e-9)
    assert np.degrees(w_peak) == pytest.approx(50.0, abs=1e-6)


def test_cli_writes_three_figures_and_the_json_table(tmp_path, capsys) -> None:
    out, js = tmp_path / "figs", tmp_path / "t.json"
    assert main(["paper", "dc-motor", "--out", str(out), "--json", str(js), "--duration", "2"]) == 0
    for name in ("fig4.png", "fig5.png", "fig6.png"):
        data = (out / name).read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 10_000
    doc = json.loads(js.read_text())
    assert set(doc["cases"]) == {"fsg_high", "fsg_low", "asg", "conventional", "one_side"}
    keys = {"max_abs_error", "frac_outside", "mean_gain", "max_gain", "rms_control", "chattering_band", "frac_active"}
    for row in doc["cases"].values():
        assert keys <= set(row)
    assert "fsg_low" in capsys.readouterr().out


def test_cli_profile_show_names_the_bad_field_and_exits_2(capsys) -> None:
    assert main(["profile", "show", "--set", "level2.f_l0_n=-3"]) == 2
    assert "level2.f_l0_n" in capsys.readouterr().err
    assert main(["profile", "show", "--set", "level1.u_plus=0.01"]) == 0
    assert "u_plus = 0.01" in capsys.readouterr().out
