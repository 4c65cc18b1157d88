"""The emulated robot's loop-delay histogram: at the physics step that applies each JointCommand it
counts ``time.time() − header.stamp``, so with the bridge's contract (the stamp is that of the joint-state
sample the command was computed from) it measures sample → applied, the robot's own path included.
In-process over loopback ROS (the master, the robot node on the PyBullet world, a sender node)."""

from __future__ import annotations

import asyncio
import time
from dataclasses import replace

import numpy as np

from contract.latency import window
from contract.robot import ARM_JOINTS
from drivers.intera_udp.node import RosNode
from drivers.intera_udp.ros1_msgs import Header, JointCommand
from sim_backend.devices.emulator import PhysicsArm
from sim_backend.devices.intera_robot import EmulatedSawyer, sawyer_parameters
from sim_backend.devices.ros_master import EmulatedRosMaster
from sim_backend.world.hand import OperatorConfig
from sim_backend.world.physics import SawyerWorld, load_plant
from tests.support.waiting import until

SAMPLE_AGE_S = 0.010
"""How old the joint-state sample each command claims to come from is when the command is sent (s)."""
COMMANDS = 100


def _run(plant: str) -> tuple[EmulatedSawyer, list[float], float]:
    """Send :data:`COMMANDS` velocity commands at 100 Hz stamped :data:`SAMPLE_AGE_S` before their
    sending; the robot, the receipt − stamp of each (s) and the world's robot path delay (s)."""
    world = SawyerWorld(replace(load_plant(plant), operator=OperatorConfig.ideal()))
    path = world.config.velocity_loop.robot_path_delay_s
    holder: dict[str, EmulatedSawyer] = {}

    async def run() -> None:
        async with EmulatedRosMaster(port=0, params=sawyer_parameters()) as master:
            arm = PhysicsArm(world, None, lambda: holder["robot"].commanded)
            async with EmulatedSawyer(master.uri, arm=arm) as robot:
                holder["robot"] = robot
                robot.enabled = True
                sender = RosNode("/loop_delay_test", master.uri)
                await sender.start()
                try:
                    pub = await sender.publisher("/robot/limb/right/joint_command", JointCommand)
                    assert await pub.wait_for_subscriber(5.0)
                    for seq in range(1, COMMANDS + 1):
                        stamp = time.time() - SAMPLE_AGE_S
                        pub.publish(JointCommand(Header.at(stamp, seq), JointCommand.VELOCITY_MODE, list(ARM_JOINTS),
                                                 velocity=[0.01, 0, 0, 0, 0, 0, 0]))
                        await asyncio.sleep(0.01)
                    await until(lambda: robot.loop_delay.n >= robot.commands_received >= COMMANDS - 2,
                                what="every command applied")
                finally:
                    await sender.close()
                    # Let the master's publisherUpdate for the closed sender land before the robot's node
                    # closes: its subscriber's close() iterates the connection tasks that update pops
                    # (drivers/intera_udp/subscriber.py, a RuntimeError when the two interleave).
                    await asyncio.sleep(0.3)

    try:
        asyncio.run(run())
    finally:
        world.close()
    robot = holder["robot"]
    return robot, list(robot.command_latencies_s), path


def test_the_loop_delay_counts_apply_minus_stamp_with_the_robots_path_delay_in_it() -> None:
    robot, receipt, path = _run("realistic")
    assert path == 0.002
    counts = window(robot.loop_delay.snapshot())
    assert robot.loop_delay.n == robot.commands_received == len(receipt)
    low_ms = min(counts) / 1e3  # the lower edge of the lowest bin
    # Never applied before the stamp's age and its trip to the listener (receipt − stamp) and the
    # robot's 2 ms path:
    assert min(receipt) >= SAMPLE_AGE_S
    # (less a bin, and 0.1 ms: the receipt's wall clock is read after the arrival's monotonic one)
    assert low_ms >= (min(receipt) + path) * 1e3 - robot.loop_delay.bin_us / 1e3 - 0.1
    doc = robot.loop_delay_ms()
    assert doc["count"] == robot.loop_delay.n
    # … and within a physics step of that: the 1 kHz loop takes it at the next step (ms).
    expected_ms = (float(np.median(receipt)) + path) * 1e3
    assert expected_ms - 0.1 <= doc["p50"] <= expected_ms + 1.5
    assert doc["p50"] <= doc["p99"]
