"""Our ROS 1 node against real ROS 1 from Debian's packages: rosmaster, rospy, and a roscpp node
compiled here for UDPROS. Each test skips, saying which package is missing, where ROS is absent."""

from __future__ import annotations

import asyncio
import os
import shutil
import subprocess
import time
import xmlrpc.client
from pathlib import Path

import pytest

from drivers.intera_udp.node import RosNode
from drivers.intera_udp.ros1_msgs import Float64, JointState, String
from drivers.intera_udp.xmlrpc_http import call
from sim_backend.experiments.launch import free_port, stop_process
from tests.support.waiting import until

pytestmark = pytest.mark.ros

PEERS = Path(__file__).resolve().parents[1] / "support" / "ros_peers"
SYSTEM_PYTHON = "/usr/bin/python3"
ROSMASTER = shutil.which("rosmaster")


def _system_rospy() -> bool:
    if not Path(SYSTEM_PYTHON).exists():
        return False
    probe = subprocess.run([SYSTEM_PYTHON, "-c", "import rospy, std_msgs.msg, sensor_msgs.msg"], capture_output=True)
    return probe.returncode == 0


needs_master = pytest.mark.skipif(ROSMASTER is None, reason="rosmaster missing: apt-get install python3-rosmaster")
needs_rospy = pytest.mark.skipif(
    not _system_rospy(), reason="rospy missing: apt-get install python3-rospy python3-sensor-msgs python3-std-msgs"
)
needs_roscpp = pytest.mark.skipif(
    shutil.which("g++") is None or not Path("/usr/include/ros/ros.h").exists(),
    reason="roscpp headers or g++ missing: apt-get install libroscpp-dev libsensor-msgs-dev libstd-msgs-dev g++",
)


def stop(proc: subprocess.Popen) -> str:
    """End a process we started, by its PID; return what it printed."""
    return stop_process(proc)[1]


@pytest.fixture(scope="module")
def master_uri():
    if ROSMASTER is None:
        pytest.skip("rosmaster missing: apt-get install python3-rosmaster")
    port = free_port()
    proc = subprocess.Popen([ROSMASTER, "--core", "-p", str(port)], stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    uri = f"http://127.0.0.1:{port}/"
    deadline = time.monotonic() + 15
    while True:
        try:
            xmlrpc.client.ServerProxy(uri).getSystemState("/probe")
            break
        except OSError:
            if time.monotonic() > deadline or proc.poll() is not None:
                raise RuntimeError(f"rosmaster did not come up: {stop(proc)}")
            time.sleep(0.1)
    yield uri
    stop(proc)


def ros_env(master: str) -> dict[str, str]:
    return {**os.environ, "ROS_MASTER_URI": master, "ROS_IP": "127.0.0.1", "ROS_HOME": "/tmp/cotrans-ros-home"}


def rospy_peer(master: str, *args: str) -> subprocess.Popen:
    return subprocess.Popen([SYSTEM_PYTHON, str(PEERS / "rospy_peer.py"), *args], env=ros_env(master),
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)


@needs_master
def test_master_api_registration_lookup_params_and_unregister_on_exit(master_uri) -> None:
    async def run() -> None:
        master = xmlrpc.client.ServerProxy(master_uri)
        master.setParam("/probe", "/robot_config/right_config/joint_names", [f"right_j{i}" for i in range(7)])
        async with RosNode("/cotrans_probe", master_uri) as node:
            await node.publisher("/probe/out", Float64)
            await node.subscriber("/probe/in", String, lambda m, t: None)
            pubs, subs, _ = await node.master.get_system_state()
            assert ["/probe/out", ["/cotrans_probe"]] in pubs and ["/probe/in", ["/cotrans_probe"]] in subs
            assert await node.master.lookup_node("/cotrans_probe") == node.uri
            assert (await node.master.get_param("/robot_config/right_config/joint_names"))[6] == "right_j6"
            code, _, pid = await call(node.uri, "getPid", "/probe")  # our own slave API, same loop
            assert code == 1 and pid == os.getpid()
        pubs, subs, _ = master.getSystemState("/probe")[2]
        assert not any("/cotrans_probe" in nodes for _, nodes in pubs + subs)

    asyncio.run(run())


@needs_master
@needs_rospy
def test_rospy_publisher_reaches_our_subscriber_falling_back_to_tcpros(master_uri) -> None:
    async def run() -> None:
        async with RosNode("/cotrans_sub", master_uri) as node:
            got: list[JointState] = []
            # rospy has no UDPROS: asked for it first, it answers TCPROS, and we follow.
            sub = await node.subscriber("/peer/joint_states", JointState, lambda m, t: got.append(m), prefer_udp=True)
            peer = rospy_peer(master_uri, "pub_joint_states", "4")
            try:
                await until(lambda: len(got) >= 20, 15.0)
            finally:
                stop(peer)
            assert sub.stats.transport == "TCPROS" and sub.stats.bad_frames == 0
            assert got[-1].name[1] == "right_j0" and len(got[-1].position) == 9
            assert sub.stats.gaps == 0

    asyncio.run(run())


@needs_master
@needs_rospy
def test_our_latched_publisher_reaches_a_rospy_subscriber_that_comes_later(master_uri) -> None:
    async def run() -> None:
        async with RosNode("/cotrans_pub", master_uri) as node:
            pub = await node.publisher("/peer/timeout", Float64, latch=True)
            pub.publish(Float64(0.2))  # before anyone listens: latching must deliver it
            peer = rospy_peer(master_uri, "echo_float64", "/peer/timeout")
            deadline = time.monotonic() + 20
            while peer.poll() is None and time.monotonic() < deadline:
                await asyncio.sleep(0.05)
            out = stop(peer)
            assert "data 0.2" in out, out

    asyncio.run(run())


@needs_master
@needs_rospy
def test_a_subscriber_with_the_wrong_md5_is_refused_with_an_error_header(master_uri) -> None:
    async def run() -> None:
        async with RosNode("/cotrans_strict", master_uri) as node:
            pub = await node.publisher("/peer/words", String)
            peer = rospy_peer(master_uri, "sub_wrong_type", "/peer/words")
            try:
                await until(lambda: pub.refused >= 1, 15.0)
            finally:
                stop(peer)
            assert pub.subscriber_count == 0

    asyncio.run(run())


@pytest.fixture(scope="module")
def cpp_peer(tmp_path_factory) -> Path:
    exe = tmp_path_factory.mktemp("roscpp") / "cpp_peer"
    cmd = ["g++", "-O1", "-o", str(exe), str(PEERS / "cpp_peer.cpp"), "-lroscpp", "-lrosconsole",
           "-lroscpp_serialization", "-lrostime", "-lxmlrpcpp", "-lcpp_common", "-lboost_system"]
    subprocess.run(cmd, check=True, capture_output=True, timeout=180)
    return exe


@needs_master
@needs_roscpp
def test_udpros_both_ways_with_a_compiled_roscpp_node(master_uri, cpp_peer) -> None:
    async def run() -> None:
        async with RosNode("/cotrans_udp", master_uri) as node:
            pub = await node.publisher("/cpp/cmd", Float64)
            got: list[JointState] = []
            sub = await node.subscriber("/cpp/joint_states", JointState, lambda m, t: got.append(m), prefer_udp=True)
            peer = subprocess.Popen([str(cpp_peer)], env=ros_env(master_uri), stdout=subprocess.PIPE,
                                    stderr=subprocess.STDOUT, text=True)
            try:
                await until(lambda: len(got) >= 50 and pub.subscriber_count >= 1, 20.0)
                assert pub.transport_of("/cpp_peer") == "UDPROS"
                for i in range(5):
                    pub.publish(Float64(i + 0.5))
                    await asyncio.sleep(0.05)
                await asyncio.sleep(0.3)
            finally:
                out = stop(peer)
            assert sub.stats.transport == "UDPROS" and sub.stats.bad_frames == 0
            assert got[-1].name == [f"right_j{i}" for i in range(7)]
            assert "cmd 4.500000" in out, out

    asyncio.run(run())
