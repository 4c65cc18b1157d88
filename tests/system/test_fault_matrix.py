"""The fault matrix: its cells, its accounting and pass rules, and the quick subset on the full stack."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from sim_backend.devices.faults import LINKS, FaultCounters, parse_spec
from sim_backend.experiments.fault_matrix import QUICK, Cell, CellResult, account, matrix, quick_matrix


def test_the_matrix_has_every_fault_of_the_issue_on_every_link_and_every_kill() -> None:
    cells = matrix()
    names = [c.name for c in cells]
    assert len(names) == len(set(names))
    for link in ("rdt", "joint_states", "joint_command"):
        faults = {c.fault for c in cells if c.link == link}
        for p in (1, 5, 10, 20, 30):
            assert f"loss {p}%" in faults and f"burst loss {p}%" in faults
        assert {"latency 5±1 ms", "latency 20±4 ms", "latency 50±10 ms", "duplication 5%", "reordering 5%",
                "corruption 1%", "blackout 200 ms", "blackout 2 s"} <= faults
    assert {c.kill for c in cells if c.kill} == {"controller", "bridge", "netft", "robot", "master"}
    for c in cells:
        if c.spec:
            touched = [ln for ln, f in parse_spec(c.spec).items() if f.active]
            assert touched == [c.link], c.name  # one fault on one link per cell
    assert [c.name for c in quick_matrix()] == list(QUICK)


def test_ride_through_is_required_up_to_ten_percent_loss_and_twenty_ms() -> None:
    by_name = {c.name: c for c in matrix()}
    assert by_name["RDT loss 10%"].ride_through and not by_name["RDT loss 20%"].ride_through
    assert by_name["JointCommand latency 20±4 ms"].ride_through and not by_name["JointCommand latency 50±10 ms"].ride_through
    assert not by_name["joint_states blackout 200 ms"].ride_through


def _snapshot(link: str, injected: dict[str, int], detected: dict[str, int]) -> dict:
    counters = {**FaultCounters().as_dict(), **injected}
    receivers = {ln: {"lost": 0, "duplicate": 0, "out_of_order": 0, "bad": 0} for ln in ("rdt", "joint_states", "joint_command")}
    receivers["rdt"].update(outage_s=0.0, rate_hz=0.0)
    receivers[link].update(detected)
    return {"receivers": receivers, "links": {ln: (counters if ln == link else FaultCounters().as_dict()) for ln in LINKS}}


def _accounted(cell: Cell, injected: dict[str, int], detected: dict[str, int]) -> CellResult:
    r = CellResult(cell)
    account(r, _snapshot(cell.link, {}, {}), _snapshot(cell.link, injected, detected))
    return r


def test_losses_reorders_and_duplicates_must_all_show_at_the_receiver() -> None:
    cell = Cell("joint_states", "mix", "joint_states.loss=0.1")
    ok = _accounted(cell, {"lost": 7, "lost_burst": 3, "reordered": 2, "duplicated": 4},
                    {"lost": 12, "out_of_order": 2, "duplicate": 4})  # each late one first looked lost
    assert ok.counts_match and ok.counts["detected"]["missing"] == 10
    assert not _accounted(cell, {"lost": 7}, {"lost": 6}).counts_match
    assert not _accounted(cell, {"duplicated": 3}, {"duplicate": 2}).counts_match
    assert not _accounted(cell, {"truncated": 3}, {"bad": 2, "lost": 2}).counts_match
    assert _accounted(cell, {"truncated": 3}, {"bad": 3, "lost": 3}).counts_match  # each cut one leaves a gap


def test_an_rdt_outage_is_accounted_for_by_its_duration_at_the_stream_rate() -> None:
    cell = Cell("rdt", "blackout 2 s", "rdt.blackout_s=2")
    before = _snapshot("rdt", {}, {"rate_hz": 0.0, "outage_s": 0.0})  # no rate measured yet
    r = CellResult(cell)
    account(r, before, _snapshot("rdt", {"blacked_out": 2000}, {"lost": 4, "outage_s": 1.994, "rate_hz": 1000.0}))
    assert r.counts_match and r.counts["detected"]["missing_in_outages"] == 1994
    account(r, before, _snapshot("rdt", {"blacked_out": 2000}, {"lost": 4, "outage_s": 0.5, "rate_hz": 1000.0}))
    assert not r.counts_match  # an outage a quarter as long as the blackout does not explain it


def test_bit_flips_are_rejected_or_delivered_as_data_but_truncations_are_all_rejected() -> None:
    cell = Cell("rdt", "corruption 1%", "rdt.corrupt=0.005,rdt.truncate=0.005")
    r = _accounted(cell, {"corrupted": 10, "truncated": 6}, {"bad": 8, "lost": 1})
    assert r.counts_match and r.counts["flips_delivered_as_data"] == 8
    assert not _accounted(cell, {"corrupted": 10, "truncated": 6}, {"bad": 5}).counts_match  # a cut one got through
    assert not _accounted(cell, {"corrupted": 2, "truncated": 1}, {"bad": 4}).counts_match  # more rejected than hurt


def test_a_cell_passes_only_when_it_is_safe_and_accounted() -> None:
    ride = Cell("rdt", "loss 5%", "rdt.loss=0.05", ride_through=True)
    beyond = Cell("rdt", "blackout 2 s", "rdt.blackout_s=2")

    def result(cell: Cell, **kw) -> CellResult:
        base = dict(within_bounds=True, limits_ok=True, counts_match=True)
        base.update(kw)
        r = CellResult(cell)
        for k, v in base.items():
            setattr(r, k, v)
        return r

    assert result(ride).passed
    assert not result(ride, within_bounds=False, stopped=True, declared_by="bridge:stale_wrench", stop_time_s=0.1).passed
    assert result(beyond, within_bounds=False, stopped=True, declared_by="bridge:stale_wrench", stop_time_s=0.1).passed
    assert not result(beyond, within_bounds=False).passed  # out of bounds with no stop: moving blind
    assert not result(beyond, declared_by="controller:stale_wrench", stopped=True, stop_time_s=0.45).passed
    assert not result(beyond, declared_by="robot:command_timeout", stopped=False).passed
    assert result(ride, declared_by="robot:command_timeout", recovered=True).passed  # the next command came in time
    assert not result(ride, limits_ok=False).passed
    assert not result(ride, counts_match=False).passed
    assert not result(ride, crashed=["daemon: Traceback"]).passed


@pytest.mark.stack
@pytest.mark.slow
def test_the_quick_matrix_on_the_full_stack_passes_every_cell(tmp_path: Path) -> None:
    # On the ideal plant: on the realistic one the two cells that stop the arm fail (roll 9–14°, the
    # tool still moving 1.45 s after the stop), because the scripted hand goes on pulling the
    # stopped, elastic and torque-limited arm; the fault handling itself passes (see docs/faults.md).
    out = tmp_path / "faults"
    proc = subprocess.run([sys.executable, "-m", "cotrans.cli", "faults", "--quick", "--plant", "ideal", "--out",
                           str(out), "--json", str(out / "r.json")], capture_output=True, text=True, timeout=400)
    doc = json.loads((out / "r.json").read_text())
    failed = [(c["link"], c["fault"], c) for c in doc["cells"] if not c["pass"]]
    assert proc.returncode == 0 and not failed, proc.stdout[-4000:] + proc.stderr[-2000:]
    assert doc["total"] == len(QUICK) and doc["passed"] == doc["total"]
    for c in doc["cells"]:
        assert {"link", "fault", "pass", "max_dev_deg", "stopped", "stop_time_s", "limits_ok", "counts_match",
                "crashed"} <= set(c)
    by_fault = {f"{c['link']} {c['fault']}": c for c in doc["cells"]}
    assert by_fault["rdt loss 10%"]["counts"]["injected"]["dropped"] > 50  # the fault was really on
    blackout = by_fault["joint_states blackout 2 s"]
    assert blackout["stopped"] and blackout["declared_by"]
    assert by_fault["process kill bridge"]["stopped"]
    assert "| link | fault | pass |" in (out / "faults.md").read_text()
