"""`cotrans emulate-ft` as a separate process and `cotrans ft --json` against it, on loopback."""

from __future__ import annotations

import json
import time

import pytest

from bridge.cli import main
from sim_backend.launch import start_emulated_ft, stop_process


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


def test_ft_without_calibration_source_refuses_with_the_reason(capsys) -> None:
    rc = main(["ft", "--sensor", "127.0.0.1:9", "--http-port", "1", "--duration", "0.2"])
    assert rc == 2
    assert "netftapi2.xml" in capsys.readouterr().err
