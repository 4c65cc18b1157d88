"""The emulated cell as a process: its endpoints carry the physics, its faults are injected and
counted on each link, and they can be changed while it runs through the Zenoh queryable."""

from __future__ import annotations

import asyncio
import json
import os
import shutil
import subprocess
import sys
import time

import numpy as np
import pytest

from contract.robot import NEUTRAL_POSE
from contract.zenoh_io import Keys, ZenohConfig, open_session
from drivers.ati_netft.calibration import fetch_calibration
from drivers.ati_netft.client import NetFTClient
from drivers.intera_udp.sawyer import SawyerLink
from sim_backend.experiments.launch import free_port


@pytest.fixture
def cell(emulator):
    """``cotrans emulate`` with no scenario, reachable over Zenoh at a fresh loopback endpoint."""
    sessions = []

    def start(*args: str):
        endpoint = f"tcp/127.0.0.1:{free_port()}"
        session = open_session(ZenohConfig(mode="router", listen=(endpoint,)))
        sessions.append(session)
        proc, addr = emulator("--connect", endpoint, *args)
        return proc, addr, session

    yield start
    for session in sessions:  # before the emulators stop (the emulator fixture's teardown)
        session.close()


def query_faults(session, payload: str | None = None) -> dict:
    deadline = time.monotonic() + 10.0
    while time.monotonic() < deadline:  # the emulator's session may still be connecting
        replies = list(session.get(Keys().emulator_faults, payload=payload, timeout=2.0))
        doc = json.loads(replies[0].ok.payload.to_string()) if replies else None
        if doc is not None and "still starting" not in doc.get("error", ""):
            return doc
        time.sleep(0.2)
    raise AssertionError("the emulator's faults queryable never answered")


def test_the_rdt_stream_carries_the_simulated_sensor_and_every_injected_loss_shows_as_a_gap(cell) -> None:
    proc, addr, session = cell("--faults", "rdt.loss=0.1")

    async def stream() -> tuple[dict, list[float], dict]:
        cal = await asyncio.to_thread(fetch_calibration, "127.0.0.1", addr.http_port)
        async with NetFTClient("127.0.0.1", addr.rdt_port, calibration=cal) as ft:
            await asyncio.sleep(2.0)
            # Freeze the emulator's count before comparing: a long blackout stops deliveries, and
            # what was already sent arrives meanwhile. (Comparing after STOP raced the emulator's
            # 1 kHz stream against the STOP reaching it; a loaded machine let 3 records through.)
            await asyncio.to_thread(query_faults, session, "rdt.blackout_s=60")
            await asyncio.sleep(0.3)
            report = await asyncio.to_thread(query_faults, session)
            return ft.stats.as_dict(), list(ft.latest.wrench), report

    stats, wrench, report = asyncio.run(stream())
    rdt = report["links"]["rdt"]["counters"]
    assert rdt["lost"] > 100 and rdt["blacked_out"] > 0
    assert rdt["delivered"] == stats["good"]
    # Each RDT datagram carries one numbered record, so the client's gaps are the drops, except drops
    # just before the blackout: no later record shows their gap (more than 5 in a row: p = 1e-6).
    assert 0 <= rdt["lost"] - stats["lost"] <= 5
    # The plate hangs below the sensor (roll 180°): its weight pulls along +z of the sensor frame.
    assert 1.2 < wrench[2] < 1.8


def test_faults_change_while_running_and_a_bad_spec_is_refused_by_name(cell) -> None:
    proc, addr, session = cell()
    assert query_faults(session)["spec"] == "none"
    bad = query_faults(session, "rdt.loss=2")
    assert bad["ok"] is False and "probability" in bad["error"]
    good = query_faults(session, "rdt.blackout_s=0.5,joint_states.duplicate=0.2")
    assert good["ok"] is True and good["spec"] == "rdt.blackout_s=0.5,joint_states.duplicate=0.2"

    async def stream() -> tuple[int, int]:
        cal = await asyncio.to_thread(fetch_calibration, "127.0.0.1", addr.http_port)
        async with NetFTClient("127.0.0.1", addr.rdt_port, calibration=cal) as ft:
            await asyncio.sleep(0.5)
            before = ft.stats.good
            await asyncio.to_thread(query_faults, session, "rdt.blackout_s=0.4")  # a new one starts now
            await asyncio.sleep(1.0)
            return before, ft.stats.good

    before, after = asyncio.run(stream())
    report = query_faults(session)
    assert report["links"]["rdt"]["counters"]["blacked_out"] > 0
    assert after - before < 800  # 1 s at 1 kHz minus what the blackout ate
    assert query_faults(session, "reset")["spec"] == "none"


def test_joint_commands_drive_the_simulated_arm_and_truncated_ones_are_counted_not_obeyed(cell) -> None:
    proc, addr, session = cell()

    async def drive() -> tuple[float, float]:
        async with SawyerLink(addr.master_uri, "127.0.0.1", prefer_udp=True) as robot:
            await robot.wait_for_state(5.0)
            await robot.enable()
            q0 = float(robot.arm.position[0])
            for _ in range(50):
                robot.send_velocity(np.array([0.2, 0, 0, 0, 0, 0, 0]))
                await asyncio.sleep(0.01)
            moved = float(robot.arm.position[0]) - q0
            query_faults(session, "joint_command.truncate=1")
            q1 = float(robot.arm.position[0])
            for _ in range(50):
                robot.send_velocity(np.array([0.2, 0, 0, 0, 0, 0, 0]))
                await asyncio.sleep(0.01)
            await asyncio.sleep(0.3)  # the command timeout (0.2 s by default) has held the arm
            return moved, float(robot.arm.position[0]) - q1

    truths: list[dict] = []
    sub = session.declare_subscriber(Keys().emulator_truth, lambda s: truths.append(json.loads(s.payload.to_string())))
    moved, moved_truncated = asyncio.run(drive())
    time.sleep(1.1)  # the truth's loop delay is remade once a second
    sub.undeclare()
    report = query_faults(session)
    assert moved > 0.05  # ≈ 0.2 rad/s for 0.5 s, less the 30 Hz lag
    assert abs(moved_truncated) < 0.05  # only the last good command's tail, until the timeout
    truncated = report["links"]["joint_command"]["counters"]["truncated"]
    assert truncated >= 45
    assert report["endpoints"]["robot"]["command_bad_frames"] == truncated
    # Each good command stamped at its sending: applied − stamp is the hop plus the robot's 2 ms path.
    delay = report["loop_delay_ms"]
    assert delay["count"] >= 45 and 2.0 <= delay["p50"] <= delay["p99"]
    assert truths and truths[-1]["loop_delay_ms"]["count"] == delay["count"]


@pytest.mark.ros
@pytest.mark.skipif(shutil.which("rostopic") is None, reason="rostopic missing: apt-get install python3-rostopic")
def test_real_rostopic_reads_the_simulated_joints_from_the_emulated_cell(cell) -> None:
    proc, addr, session = cell()
    env = {**os.environ, "ROS_MASTER_URI": addr.master_uri, "ROS_IP": "127.0.0.1", "ROS_HOME": "/tmp/cotrans-ros-home"}
    out = subprocess.run(["rostopic", "echo", "-n", "1", "/robot/joint_states"], env=env, capture_output=True,
                         text=True, timeout=30)
    assert out.returncode == 0, out.stderr
    assert "right_j0" in out.stdout
    position = next(line for line in out.stdout.splitlines() if line.startswith("position:"))
    values = [float(x) for x in position.split(":", 1)[1].strip(" []").split(",")]
    assert values[4] == pytest.approx(NEUTRAL_POSE[3], abs=0.01)  # right_j3 of the 9 names, at rest in neutral


@pytest.mark.parametrize("args, words", [
    (["--set", "rdt_rate_hz=9000"], "rdt_rate_hz"),
    (["--faults", "rdt.loss=3"], "faults"),
    (["--scenario", "no_such_scenario"], "no scenario named"),
])
def test_a_bad_emulator_setting_stops_start_up_naming_it(args: list[str], words: str) -> None:
    out = subprocess.run([sys.executable, "-m", "cotrans.cli", "emulate", "--rdt-port", "0", "--ros-port", "0",
                          "--http-port", "0", *args], capture_output=True, text=True, timeout=60)
    assert out.returncode != 0
    assert words in out.stderr


def test_the_cuff_s_squeeze_is_held_and_let_go_through_the_faults_query(cell) -> None:
    proc, addr, session = cell()
    assert query_faults(session)["cuff_hold"] == "follow"
    bad = query_faults(session, "cuff sideways")
    assert bad["ok"] is False and "on, off, follow" in bad["error"]

    async def read(hold: str) -> bool | None:
        assert query_faults(session, f"cuff {hold}")["cuff_hold"] == hold
        async with SawyerLink(addr.master_uri, "127.0.0.1", cuff=True) as robot:
            deadline = time.monotonic() + 5.0
            while robot.cuff is None and time.monotonic() < deadline:
                await asyncio.sleep(0.05)
            return None if robot.cuff is None else robot.cuff.signals["right_cuff"]

    assert asyncio.run(read("on")) is True  # no scenario: no hand, yet the fault holds the squeeze on
    assert asyncio.run(read("off")) is False
    assert asyncio.run(read("follow")) is False  # no hand on the handle
