"""The Sawyer link against the emulated master and robot, the real ROS tools against the emulator,
and bad input at every entry point."""

from __future__ import annotations

import asyncio
import json
import os
import queue
import shutil
import socket
import struct
import subprocess
import threading
import time

import numpy as np
import pytest

from drivers.intera_udp import udpros
from drivers.intera_udp.node import RosNode
from drivers.intera_udp.ros1_msgs import Float64, JointState
from drivers.intera_udp.sawyer import SawyerLink
from sim_backend.devices.intera_robot import EmulatedSawyer, sawyer_parameters
from sim_backend.devices.ros_master import EmulatedRosMaster
from sim_backend.experiments.launch import free_port, start_emulated_robot, stop_process
from tests.support.waiting import until


def sawyer_test(body):
    """Run ``body(master, robot, link)`` with an emulated master + robot and a link, all on loopback."""

    async def run() -> None:
        async with EmulatedRosMaster(port=0, params=sawyer_parameters()) as master:
            async with EmulatedSawyer(master.uri) as robot, SawyerLink(master.uri) as link:
                await until(lambda: link.arm is not None and link.state is not None)
                await body(master, robot, link)

    asyncio.run(run())


def test_joint_states_arrive_over_udpros_mapped_by_name() -> None:
    async def body(master, robot, link) -> None:
        await asyncio.sleep(1.2)
        s = link.stats()["joint_states"]
        assert s["transport"] == "UDPROS" and s["gaps"] == 0 and s["bad_frames"] == 0
        assert 80 < s["rate_hz"] < 120  # 100 Hz by default
        assert link.arm.position.shape == (7,) and link.arm.position[3] == pytest.approx(2.18)
        assert link.stats()["robot_state"]["type"] == "intera_core_msgs/RobotAssemblyState"

    sawyer_test(body)


def test_commands_are_held_back_until_the_robot_listens_and_ignored_while_disabled() -> None:
    async def body(master, robot, link) -> None:
        assert await link.command_ready(2.0)
        assert link.send_velocity(np.full(7, 0.1))
        await until(lambda: robot.commands_ignored >= 1)  # not enabled yet
        await link.enable()
        assert link.state.enabled and robot.enabled

    sawyer_test(body)


def test_velocity_command_moves_the_arm_and_the_timeout_holds_it() -> None:
    async def body(master, robot, link) -> None:
        await link.enable()
        await link.set_command_timeout(0.1)
        await until(lambda: robot.command_timeout_s == pytest.approx(0.1))
        await link.command_ready(2.0)
        q0 = link.arm.position.copy()
        for _ in range(50):
            link.send_velocity(np.array([0.2, 0, 0, 0, 0, 0, 0]))
            await asyncio.sleep(0.01)
        moved = link.arm.position[0] - q0[0]
        assert moved > 0.05
        await asyncio.sleep(0.5)  # commands stopped: the robot times out and holds
        held = link.arm.position.copy()
        await asyncio.sleep(0.3)
        assert robot.timeouts >= 1 and np.allclose(link.arm.position, held, atol=1e-6)

    sawyer_test(body)


def test_position_mode_reaches_its_target_within_the_speed_ratio() -> None:
    async def body(master, robot, link) -> None:
        await link.enable()
        await link.set_command_timeout(1.0)
        await link.command_ready(2.0)
        target = link.arm.position + np.array([0.1, -0.1, 0.05, 0, 0, 0, 0.2])
        for _ in range(300):
            link.send_position(target)
            await asyncio.sleep(0.01)
            if np.allclose(link.arm.position, target, atol=2e-3):
                break
        assert np.allclose(link.arm.position, target, atol=2e-3)
        assert np.abs(robot.arm.dq).max() <= 0.3 * robot.arm.v_max.max() + 1e-9

    sawyer_test(body)


def test_stop_reset_and_the_joint_state_rate() -> None:
    async def body(master, robot, link) -> None:
        await link.enable()
        await link.stop()
        await until(lambda: link.state.stopped and not link.state.enabled)
        await link.enable()  # resets the stop first
        assert link.state.enabled and not link.state.stopped
        await link.set_joint_state_rate(500)
        await asyncio.sleep(2.3)
        assert link.joint_state_rate_hz > 400

    sawyer_test(body)


def test_link_falls_back_to_tcpros_when_udp_is_not_granted() -> None:
    async def body(master, robot, link) -> None:
        tcp = SawyerLink(master.uri, node_name="/tcp_only", prefer_udp=False)
        async with tcp:
            await until(lambda: tcp.arm is not None)
            assert tcp.stats()["joint_states"]["transport"] == "TCPROS"

    sawyer_test(body)


def test_emulated_master_serves_the_sdk_parameters_and_replaces_a_duplicate_node() -> None:
    async def run() -> None:
        async with EmulatedRosMaster(port=0, params=sawyer_parameters()) as master:
            async with RosNode("/dup", master.uri) as a:
                assert (await a.master.get_param("/robot_config/right_config/joint_names"))[0] == "right_j0"
                assert (await a.master.get_param("/named_poses/right/poses/neutral"))[6] == pytest.approx(3.3161)
                await a.publisher("/x", Float64)
                async with RosNode("/dup", master.uri) as b:
                    await b.publisher("/y", Float64)
                    await until(lambda: a.shutdown_requested is not None)
                    assert "same name" in a.shutdown_requested

    asyncio.run(run())


# --- bad input -------------------------------------------------------------------------------------


def _raw_http(port: int, payload: bytes) -> bytes:
    with socket.create_connection(("127.0.0.1", port), timeout=5) as s:
        s.sendall(payload)
        s.shutdown(socket.SHUT_WR)
        chunks = []
        while chunk := s.recv(65536):
            chunks.append(chunk)
    return b"".join(chunks)


def test_malformed_xmlrpc_and_oversized_bodies_are_answered_and_counted() -> None:
    async def run() -> None:
        async with EmulatedRosMaster(port=0) as master:
            port = int(master.uri.rsplit(":", 1)[1].strip("/"))
            garbage = b"<methodCall><methodName>getPid</methodName><params><param>"
            reply = await asyncio.to_thread(
                _raw_http, port, b"POST / HTTP/1.0\r\nContent-Length: %d\r\n\r\n" % len(garbage) + garbage
            )
            assert b"200 OK" in reply and b"malformed" in reply
            huge = await asyncio.to_thread(_raw_http, port, b"POST / HTTP/1.0\r\nContent-Length: 999999999\r\n\r\n")
            assert b"400" in huge
            nonsense = await asyncio.to_thread(_raw_http, port, b"GET /\r\n\r\n")
            assert b"400" in nonsense
            assert master.bad_requests == 3
            async with RosNode("/still_fine", master.uri) as node:  # the master kept working
                await node.publisher("/ok", Float64)
                assert await node.master.lookup_node("/still_fine") == node.uri

    asyncio.run(run())


def test_bad_tcpros_peers_are_dropped_without_blocking_the_others() -> None:
    async def run() -> None:
        async with EmulatedRosMaster(port=0) as master, RosNode("/pub", master.uri) as node:
            pub = await node.publisher("/t", Float64)
            hang_r, hang_w = await asyncio.open_connection("127.0.0.1", node.tcp_port)  # says nothing
            big_r, big_w = await asyncio.open_connection("127.0.0.1", node.tcp_port)
            big_w.write(struct.pack("<I", 10**9))  # absurd header length
            await big_w.drain()
            junk_r, junk_w = await asyncio.open_connection("127.0.0.1", node.tcp_port)
            junk_w.write(struct.pack("<I", 8) + b"\x03\x00\x00\x00abc!")  # a field without '='
            await junk_w.drain()
            got = []
            async with RosNode("/sub", master.uri) as other:
                await other.subscriber("/t", Float64, lambda m, t: got.append(m.data))
                await pub.wait_for_subscriber(3.0)
                pub.publish(Float64(1.5))
                await until(lambda: got == [1.5])
            await until(lambda: node.bad_connections >= 2)
            for w in (hang_w, big_w, junk_w):
                w.close()

    asyncio.run(run())


def test_truncated_frames_and_bad_udpros_datagrams_are_counted() -> None:
    async def run() -> None:
        async with EmulatedRosMaster(port=0) as master, RosNode("/pub", master.uri) as node:
            pub = await node.publisher("/js", JointState)
            async with RosNode("/sub", master.uri) as other:
                sub = await other.subscriber("/js", JointState, lambda m, t: None, prefer_udp=True)
                await pub.wait_for_subscriber(3.0)
                await until(lambda: sub.stats.transport == "UDPROS")
                link = pub.udp_links[0]
                for bad in (b"\x01", udpros.split_message(b"\x01\x02", link.connection_id, 9)[0]):
                    node.endpoint.send_udp([bad], link.addr)
                pub.publish(JointState(name=["a"], position=[1.0]))
                await until(lambda: sub.stats.received >= 2)
                assert sub.stats.bad_frames == 1 and sub.stats.received == 2

    asyncio.run(run())


# --- real ROS tools against the emulator -------------------------------------------------------------


@pytest.fixture
def emulator_master():
    proc, uri = start_emulated_robot()
    try:
        yield uri
    finally:
        stop_process(proc)


def _ros_env(uri: str) -> dict[str, str]:
    return {**os.environ, "ROS_MASTER_URI": uri, "ROS_IP": "127.0.0.1", "ROS_HOME": "/tmp/cotrans-ros-home"}


@pytest.mark.ros
@pytest.mark.skipif(shutil.which("rostopic") is None, reason="rostopic missing: apt-get install python3-rostopic python3-sensor-msgs")
def test_rostopic_echo_and_pub_work_against_the_emulated_robot(emulator_master) -> None:
    out = subprocess.run(["rostopic", "echo", "-n", "1", "/robot/joint_states"], env=_ros_env(emulator_master),
                         capture_output=True, text=True, timeout=30)
    assert "right_j0" in out.stdout and "torso_t0" in out.stdout, out.stdout + out.stderr
    subprocess.run(["rostopic", "pub", "-1", "/robot/joint_state_publish_rate", "std_msgs/UInt16", "data: 250"],
                   env=_ros_env(emulator_master), capture_output=True, text=True, timeout=30, check=True)

    async def measure() -> float:
        async with SawyerLink(emulator_master, node_name="/rate_probe") as link:
            await asyncio.sleep(2.2)
            return link.joint_state_rate_hz

    assert 200 < asyncio.run(measure()) < 300


def test_cli_robot_json_against_the_emulated_robot(emulator_master, capsys) -> None:
    from cotrans.cli import main

    assert main(["robot", "--master", emulator_master, "--enable", "--duration", "1.5", "--json"]) == 0
    doc = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert doc["joint_states"]["transport"] in ("UDPROS", "TCPROS") and doc["joint_states"]["received"] > 50
    assert doc["robot_state"]["enabled"] is True and doc["names"][0] == "right_j0"
    assert doc["last_position"][3] == pytest.approx(2.18)


def _publish_joint_states_only(ready: "queue.Queue[str]", stop: "threading.Event") -> None:
    """A master and one node publishing /robot/joint_states at 100 Hz, and no /robot/state (the
    robot's Intera node half up): the case where ``cotrans robot`` used to blame the master."""
    from controller.robot_model import ARM_JOINTS as NAMES
    from drivers.intera_udp.ros1_msgs import Header

    async def run() -> None:
        async with EmulatedRosMaster(port=0) as master, RosNode("/joint_states_only", master.uri) as node:
            pub = await node.publisher("/robot/joint_states", JointState)
            ready.put(master.uri)
            seq = 0
            while not stop.is_set():
                seq += 1
                pub.publish(JointState(Header.at(time.time(), seq), list(NAMES), [0.1] * 7, [0.0] * 7, [0.0] * 7))
                await asyncio.sleep(0.01)

    asyncio.run(run())


@pytest.fixture
def joint_states_only_master():
    ready: queue.Queue[str] = queue.Queue()
    stop = threading.Event()
    thread = threading.Thread(target=_publish_joint_states_only, args=(ready, stop), daemon=True)
    thread.start()
    try:
        yield ready.get(timeout=10)
    finally:
        stop.set()
        thread.join(timeout=10)


def test_cli_robot_reports_the_joint_states_and_why_the_robot_state_is_missing(joint_states_only_master, capsys) -> None:
    from cotrans.cli import main

    assert main(["robot", "--master", joint_states_only_master, "--duration", "2", "--json"]) == 0
    captured = capsys.readouterr()
    doc = json.loads(captured.out.strip().splitlines()[-1])
    assert doc["joint_states"]["received"] > 50 and doc["last_position"] == pytest.approx([0.1] * 7)
    assert doc["robot_state"] is None and doc["error"] is None
    assert "no node publishes /robot/state" in doc["robot_state_missing"]
    assert "joint states are coming" in doc["robot_state_missing"] and "master answers" in doc["robot_state_missing"]
    assert "no /robot/state" in captured.err


def test_cli_robot_enable_without_a_robot_state_fails_with_the_reason(joint_states_only_master, capsys) -> None:
    from cotrans.cli import main

    assert main(["robot", "--master", joint_states_only_master, "--enable", "--duration", "1", "--json"]) == 1
    captured = capsys.readouterr()
    doc = json.loads(captured.out.strip().splitlines()[-1])
    assert doc["error"].startswith("--enable: no /robot/state within 5 s: the master answers, but no node publishes")
    assert doc["joint_states"]["received"] > 50  # still reported


def test_cli_robot_with_no_master_exits_2_naming_the_master(capsys) -> None:
    from cotrans.cli import main

    port = free_port()  # a port nobody listens on
    assert main(["robot", "--master", f"http://127.0.0.1:{port}", "--duration", "0.5", "--json"]) == 2
    assert f"cannot reach the ROS master at http://127.0.0.1:{port}/" in capsys.readouterr().err
