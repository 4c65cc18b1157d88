"""The wrist cuff from the emulated robot through the bridge to a real Zenoh session (issue 25 §3):
the squeeze arrives on ``…/robot/cuff`` as the controller reads it, and not at all unless the site asks."""

from __future__ import annotations

import asyncio
import json
import time

from bridge.daemon import BridgeDaemon
from bridge.site_config import RobotConfig, SensorConfig, SiteConfig, WatchdogConfig
from contract.zenoh_io import Keys, ZenohConfig, open_session
from controller.inputs import HandOnSignal
from sim_backend.devices.intera_robot import EmulatedSawyer, sawyer_parameters
from sim_backend.devices.netft import EmulatedNetFT, NetFTEmulatorConfig
from sim_backend.devices.ros_master import EmulatedRosMaster
from sim_backend.experiments.launch import free_port
from tests.support.waiting import until


async def _cell(cuff: bool, body) -> None:
    """An emulated master, Sawyer and Net F/T, the bridge daemon (``robot.cuff`` as given) and a Zenoh
    session connected to it; ``body(robot, session, keys)`` runs while they are up."""
    async with EmulatedRosMaster(port=0, params=sawyer_parameters()) as master:
        robot = EmulatedSawyer(master.uri)
        await robot.start()
        box = EmulatedNetFT(NetFTEmulatorConfig(port=0, http_port=0, rate_hz=1000), lambda t: [0.0] * 6)
        await box.start()
        endpoint = f"tcp/127.0.0.1:{free_port()}"
        cfg = SiteConfig(sensor=SensorConfig(host="127.0.0.1", rdt_port=box.port, http_port=box.http_port),
                         robot=RobotConfig(master_uri=master.uri, advertise_host="127.0.0.1", command_timeout_s=1.0,
                                           cuff=cuff),
                         watchdog=WatchdogConfig(), zenoh=ZenohConfig(listen=(endpoint,)))
        daemon = BridgeDaemon(cfg)
        stop = asyncio.Event()
        task = asyncio.create_task(daemon.run(stop))
        session = open_session(ZenohConfig(listen=(), connect=(endpoint,)))
        try:
            await until(lambda: robot.enabled, 15, "the bridge to enable the robot")
            await body(robot, session, Keys())
        finally:
            session.close()
            stop.set()
            await asyncio.wait_for(task, 10)
            await box.close()
            await robot.close()


def test_the_cuff_s_squeeze_reaches_the_controller_s_reader_over_zenoh() -> None:
    async def body(robot, session, keys) -> None:
        grasped = [False]
        robot.cuff_source = lambda: grasped[0]
        reader = HandOnSignal("right_cuff", 0.5)
        payloads: list[dict] = []
        subs = [session.declare_subscriber(keys.robot_cuff, reader.on_sample),
                session.declare_subscriber(keys.robot_cuff, lambda s: payloads.append(json.loads(s.payload.to_string())))]
        try:
            # Zenoh calls the two subscribers one after the other on its own thread: wait for both.
            await until(lambda: reader.value(time.monotonic_ns()) is False and payloads, 10, "the cuff's first state")
            assert payloads[-1] == {"device": "robot/cuff", "signals": {"right_button_lower": False,
                                                                       "right_button_upper": False,
                                                                       "right_cuff": False}}
            grasped[0] = True
            await until(lambda: reader.value(time.monotonic_ns()) is True, 5, "the squeeze")
            robot.cuff_hold = False  # the fault injection: held off while the hand holds
            await until(lambda: reader.value(time.monotonic_ns()) is False, 5, "the held-off squeeze")
            assert reader.value(time.monotonic_ns() + 10**9) is None  # a state older than the timeout is none
        finally:
            for s in subs:
                s.undeclare()

    asyncio.run(_cell(True, body))


def test_without_the_site_asking_nothing_is_put_on_the_cuff_s_key() -> None:
    async def body(robot, session, keys) -> None:
        got: list[object] = []
        sub = session.declare_subscriber(keys.robot_cuff, got.append)
        try:
            await asyncio.sleep(1.0)  # five of the robot's cuff states
            assert got == []
            assert robot.cuff_states_sent >= 3  # the robot sent them; the bridge did not subscribe
        finally:
            sub.undeclare()

    asyncio.run(_cell(False, body))
