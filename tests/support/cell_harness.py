"""A bridge cell in one process, for tests: emulated master, Sawyer and Net F/T, the bridge daemon,
and a Zenoh session that plays the controller (liveliness token and commands)."""

from __future__ import annotations

import asyncio
import json
import time

from bridge.daemon import BridgeDaemon
from bridge.site_config import RobotConfig, SensorConfig, SiteConfig, WatchdogConfig
from contract.cdr import JointStateCdr, Stamp
from contract.robot import ARM_JOINTS
from contract.zenoh_io import Keys, ZenohConfig, open_session
from sim_backend.devices.intera_robot import EmulatedSawyer, sawyer_parameters
from sim_backend.devices.netft import EmulatedNetFT, NetFTEmulatorConfig
from sim_backend.devices.ros_master import EmulatedRosMaster
from sim_backend.experiments.launch import free_port
from tests.support.waiting import until


def command(dq) -> bytes:
    return JointStateCdr(Stamp.from_ns(time.time_ns()), "", list(ARM_JOINTS), [], list(dq), []).encode()


class Cell:
    """Emulators + daemon + a Zenoh 'controller', all in this process.

    ``daemon_zenoh`` and ``controller_zenoh`` default to a loopback peer pair.
    """

    def __init__(self, daemon_zenoh: ZenohConfig | None = None, controller_zenoh: ZenohConfig | None = None) -> None:
        self.wrench = [0.0] * 6
        self.daemon_zenoh = daemon_zenoh
        self.controller_zenoh = controller_zenoh

    async def __aenter__(self) -> "Cell":
        self.master = EmulatedRosMaster(port=0, params=sawyer_parameters())
        await self.master.start()
        self.robot = EmulatedSawyer(self.master.uri)
        await self.robot.start()
        self.box = EmulatedNetFT(NetFTEmulatorConfig(port=0, http_port=0, rate_hz=1000), lambda t: self.wrench)
        await self.box.start()
        self.endpoint = f"tcp/127.0.0.1:{free_port()}"
        zdaemon = self.daemon_zenoh or ZenohConfig(listen=(self.endpoint,))
        cfg = SiteConfig(
            sensor=SensorConfig(host="127.0.0.1", rdt_port=self.box.port, http_port=self.box.http_port),
            robot=RobotConfig(master_uri=self.master.uri, advertise_host="127.0.0.1", command_timeout_s=1.0),
            watchdog=WatchdogConfig(),
            zenoh=zdaemon,
        )
        self.cfg = cfg
        self.daemon = BridgeDaemon(cfg)
        self.stop = asyncio.Event()
        self.task = asyncio.create_task(self.daemon.run(self.stop))
        self.keys = Keys()
        self.session = open_session(self.controller_zenoh or ZenohConfig(listen=(), connect=(self.endpoint,)))
        self.health: list[dict] = []
        self.sub = self.session.declare_subscriber(
            self.keys.health, lambda s: self.health.append(json.loads(s.payload.to_string())))
        self.token = self.session.liveliness().declare_token(self.keys.alive("controller"))
        self.pub = self.session.declare_publisher(self.keys.cmd)
        await until(lambda: self.robot.enabled and self.daemon.stop_reason is None, 15, "the cell to come up")
        return self

    async def drive(self, dq, seconds: float) -> None:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self.pub.put(command(dq))
            await asyncio.sleep(0.01)

    async def __aexit__(self, *exc) -> None:
        self.sub.undeclare()
        if self.token is not None:
            self.token.undeclare()
        self.session.close()
        self.stop.set()
        await asyncio.wait_for(self.task, 10)
        await self.box.close()
        await self.robot.close()
        await self.master.close()


