"""`cotrans emulate-ft` as a separate process and `cotrans ft --json` against it, on loopback."""

from __future__ import annotations

import json
import time

import pytest

from cotrans.cli import main
from sim_backend.experiments.launch import free_port, start_emulated_ft, stop_process


@pytest.fixture
def emulator_process():
    proc, port, http_port = start_emulated_ft("--http-port", "0", "--rate", "1000",
                                              "--wrench", "1", "2", "3", "0.1", "0.2", "0.3")
    try:
        yield port, http_port
    finally:
        stop_process(proc)


def test_ft_json_reports_statistics_and_the_last_wrench_in_si_units(emulator_process, capsys) -> None:
    port, http_port = emulator_process
    t0 = time.monotonic()
    rc = main(["ft", "--sensor", f"127.0.0.1:{port}", "--http-port", str(http_port), "--duration", "1.5",
               "--rate", "500", "--json"])
    assert rc == 0 and time.monotonic() - t0 < 10
    doc = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert doc["units"] == {"force": "N", "torque": "N·m"}
    assert doc["last_wrench"] == pytest.approx([1, 2, 3, 0.1, 0.2, 0.3], abs=1e-6)
    assert doc["good"] > 500 and doc["lost"] == 0 and doc["bad_datagrams"] == 0
    assert 400 < doc["rate_hz"] < 600  # the --rate set the box to 500 Hz


def test_ft_with_no_sensor_at_all_exits_2_naming_the_missing_page_and_stream(capsys) -> None:
    rc = main(["ft", "--sensor", "127.0.0.1:9", "--http-port", "1", "--duration", "0.2"])
    assert rc == 2
    err = capsys.readouterr().err
    assert "netftapi2.xml" in err and "no RDT data from 127.0.0.1:9" in err


@pytest.fixture
def emulator_without_web_page():
    proc, port, http_port = start_emulated_ft("--http-port", "-1", "--rate", "1000",
                                              "--wrench", "1", "2", "3", "0.1", "0.2", "0.3")
    assert http_port is None
    try:
        yield port
    finally:
        stop_process(proc)


def test_ft_without_the_web_page_still_reports_the_stream_in_raw_counts(emulator_without_web_page, capsys) -> None:
    no_http = free_port()  # a port nobody serves HTTP on
    rc = main(["ft", "--sensor", f"127.0.0.1:{emulator_without_web_page}", "--http-port", str(no_http),
               "--duration", "1.0", "--json"])
    captured = capsys.readouterr()
    doc = json.loads(captured.out.strip().splitlines()[-1])
    assert rc == 0 and doc["errors"] == []
    assert doc["last_wrench"] is None and doc["units"] == {"force": "counts", "torque": "counts"}
    assert doc["last_counts"] == pytest.approx([1e6, 2e6, 3e6, 1e5, 2e5, 3e5], rel=1e-5)  # 1e6 counts per N, N·m
    assert "netftapi2.xml" in doc["calibration_missing"] and doc["good"] > 500 and doc["lost"] == 0
    assert "no calibration" in captured.err


def test_ft_rate_asked_of_a_box_without_its_web_page_exits_1_but_reports_the_stream(emulator_without_web_page,
                                                                                  capsys) -> None:
    rc = main(["ft", "--sensor", f"127.0.0.1:{emulator_without_web_page}", "--http-port", "1", "--rate", "500",
               "--duration", "0.5", "--json"])
    doc = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert rc == 1 and len(doc["errors"]) == 1 and doc["errors"][0].startswith("--rate 500:")
    assert doc["good"] > 200  # the stream itself was read
