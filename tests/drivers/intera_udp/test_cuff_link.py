"""The wrist cuff from the emulated robot to the Sawyer link (issue 25 §3): its state over TCPROS at
the robot's rate, the squeeze following the hand, the fault that holds it, and its configuration."""

from __future__ import annotations

import asyncio
import time

from drivers.intera_udp.io_msgs import CUFF_CONFIG_TOPIC, IODeviceConfiguration
from drivers.intera_udp.node import RosNode
from drivers.intera_udp.sawyer import CuffState, SawyerLink
from sim_backend.devices.intera_robot import CUFF_STATE_RATE_HZ, EmulatedSawyer, sawyer_parameters
from sim_backend.devices.ros_master import EmulatedRosMaster
from tests.support.waiting import until


def test_the_cuff_s_squeeze_follows_the_hand_and_a_held_fault_over_tcpros() -> None:
    async def run() -> None:
        seen: list[CuffState] = []
        async with EmulatedRosMaster(port=0, params=sawyer_parameters()) as master:
            async with EmulatedSawyer(master.uri) as robot, SawyerLink(master.uri, cuff=True,
                                                                        on_cuff=seen.append) as link:
                grasped = [False]
                robot.cuff_source = lambda: grasped[0]
                await until(lambda: link.cuff is not None)
                assert link.cuff.signals == {"right_button_lower": False, "right_button_upper": False,
                                             "right_cuff": False}
                n0, t0 = len(seen), time.monotonic()
                await asyncio.sleep(2.0)
                rate = (len(seen) - n0) / (time.monotonic() - t0)
                assert 0.7 * CUFF_STATE_RATE_HZ < rate < 1.5 * CUFF_STATE_RATE_HZ  # 5 Hz, as the robot's config says
                grasped[0] = True
                t_grasp = time.monotonic_ns()
                await until(lambda: link.cuff.signals["right_cuff"] is True)
                assert (link.cuff.t_ns - t_grasp) * 1e-9 < 0.1  # a change goes out at once, not at the next 5 Hz tick
                robot.cuff_hold = False  # the fault: the squeeze held off while the hand holds
                await until(lambda: link.cuff.signals["right_cuff"] is False)
                robot.cuff_hold = None
                await until(lambda: link.cuff.signals["right_cuff"] is True)
                assert link.bad_cuff_states == 0

    asyncio.run(run())


def test_the_cuff_s_configuration_is_latched_for_intera_interface() -> None:
    async def run() -> None:
        got: list[IODeviceConfiguration] = []
        async with EmulatedRosMaster(port=0, params=sawyer_parameters()) as master:
            async with EmulatedSawyer(master.uri):
                node = RosNode("/config_reader", master.uri)
                await node.start()
                try:
                    await node.subscriber(CUFF_CONFIG_TOPIC, IODeviceConfiguration, lambda m, t: got.append(m))
                    await until(lambda: bool(got))
                finally:
                    await node.close()
        assert got[0].device[0] == "cuff"  # intera_interface.Cuff waits for this name
        assert got[0].time != (0, 0)  # IOInterface.is_config_valid: a time that is not zero

    asyncio.run(run())
