"""`cotrans doctor` against `cotrans emulate` as a process: with matching site settings every check
passes; a wrong advertise_host (the ROS_IP failure) is named, with its fix."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from sim_backend.experiments.launch import free_port, start_emulator, stop_process


@pytest.fixture(scope="module")
def emulated_cell():
    port = free_port()
    proc, cell = start_emulator("--listen", f"tcp/127.0.0.1:{port}", "--connect", f"tcp/127.0.0.1:{port}")
    try:
        yield cell, port
    finally:
        stop_process(proc)


def doctor(cell, zenoh_port: int, *sets: str) -> tuple[int, dict]:
    args = ["--set", "sensor.host=127.0.0.1", "--set", f"sensor.rdt_port={cell.rdt_port}",
            "--set", f"sensor.http_port={cell.http_port}", "--set", f"robot.master_uri={cell.master_uri}",
            "--set", "robot.advertise_host=127.0.0.1", "--set", "zenoh.listen=[]", "--set", 'zenoh.mode="client"',
            "--set", f'zenoh.connect=["tcp/127.0.0.1:{zenoh_port}"]', *sets]
    out = subprocess.run([sys.executable, "-m", "cotrans.cli", "doctor", "--json", "--sample-s", "1.5", *args],
                         capture_output=True, text=True, timeout=60)
    return out.returncode, json.loads(out.stdout.strip().splitlines()[-1])


def test_against_the_emulated_cell_with_matching_settings_every_check_passes(emulated_cell) -> None:
    cell, port = emulated_cell
    rc, doc = doctor(cell, port)
    failed = [c for c in doc["checks"] if not c["ok"]]
    assert rc == 0 and doc["ok"] is True and failed == []
    names = [c["name"] for c in doc["checks"]]
    assert names == ["sensor web page", "sensor calibration", "sensor RDT rate", "sensor stream",
                     "advertise_host is this machine's", "robot master", "publisher of /robot/state",
                     "publisher of /robot/joint_states", "the robot connects back", "joint states", "robot clock",
                     "command timeout", "zenoh router", "zenoh identity", "zenoh other robots"]
    by = {c["name"]: c for c in doc["checks"]}
    assert "over UDPROS" in by["joint states"]["detail"] and "1000 Hz" in by["sensor RDT rate"]["detail"]
    assert by["zenoh identity"]["detail"].startswith("no ACL on this router")  # the emulator's peer: no ACL
    assert by["zenoh other robots"]["detail"].startswith("no other robot on this router")
    assert all(c["fix"] is None for c in doc["checks"])


def test_a_wrong_advertise_host_is_named_as_the_ros_ip_failure(emulated_cell) -> None:
    cell, port = emulated_cell
    # 127.0.0.2 is this machine's, but our servers listen on 127.0.0.1 only: the robot cannot reach
    # what we advertise, as with a ROS_IP on the wrong network.
    rc, doc = doctor(cell, port, "--set", "robot.bind_host=127.0.0.1", "--set", "robot.advertise_host=127.0.0.2")
    by = {c["name"]: c for c in doc["checks"]}
    assert rc == 1 and doc["ok"] is False
    assert by["advertise_host is this machine's"]["ok"] is True
    back = by["the robot connects back"]
    assert back["ok"] is False and "127.0.0.2" in back["detail"] and "ROS_IP" in back["fix"]
    assert by["robot master"]["ok"] is True and by["sensor stream"]["ok"] is True  # the rest is still checked


def test_an_advertise_host_that_is_not_this_machines_is_refused_with_the_fix(emulated_cell) -> None:
    cell, port = emulated_cell
    rc, doc = doctor(cell, port, "--set", "robot.advertise_host=192.0.2.1")  # TEST-NET-1: nobody's
    by = {c["name"]: c for c in doc["checks"]}
    assert rc == 1
    assert by["advertise_host is this machine's"]["ok"] is False and "ROS_IP" in by["advertise_host is this machine's"]["fix"]


def test_nobody_on_the_zenoh_endpoint_is_a_failed_check_with_its_fix(emulated_cell) -> None:
    cell, _ = emulated_cell
    rc, doc = doctor(cell, free_port())
    by = {c["name"]: c for c in doc["checks"]}
    assert rc == 1 and by["zenoh router"]["ok"] is False and "cotrans router" in by["zenoh router"]["fix"]
