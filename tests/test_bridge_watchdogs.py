"""Each bridge watchdog fires within its timeout and ramps the command to zero within the limits.

The daemon runs in-process against the in-process emulators; this test plays the controller on a
real Zenoh session (liveliness token and commands)."""

from __future__ import annotations

import asyncio
import json
import socket
import time

import numpy as np
import pytest

from bridge.cdr import JointStateCdr, Stamp
from bridge.daemon import BridgeDaemon
from bridge.site_config import RobotConfig, SensorConfig, SiteConfig, WatchdogConfig
from bridge.zenoh_io import Keys, ZenohConfig, open_session
from controller.robot_model import ARM_JOINTS
from sim_backend.intera_robot import EmulatedSawyer, sawyer_parameters
from sim_backend.netft_emulator import EmulatedNetFT, EmulatorConfig
from sim_backend.ros_master import EmulatedRosMaster


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


async def until(predicate, timeout_s: float, what: str) -> float:
    t0 = time.monotonic()
    while not predicate():
        if time.monotonic() - t0 > timeout_s:
            raise AssertionError(f"timed out waiting for {what}")
        await asyncio.sleep(0.005)
    return time.monotonic() - t0


def command(dq) -> bytes:
    return JointStateCdr(Stamp.from_ns(time.time_ns()), "", list(ARM_JOINTS), [], list(dq), []).encode()


class Cell:
    """Emulators + daemon + a Zenoh 'controller', all in this process."""

    def __init__(self) -> None:
        self.wrench = [0.0] * 6

    async def __aenter__(self) -> "Cell":
        self.master = EmulatedRosMaster(port=0, params=sawyer_parameters())
        await self.master.start()
        self.robot = EmulatedSawyer(self.master.uri)
        await self.robot.start()
        self.box = EmulatedNetFT(EmulatorConfig(port=0, http_port=0, rate_hz=1000), lambda t: self.wrench)
        await self.box.start()
        self.endpoint = f"tcp/127.0.0.1:{free_port()}"
        cfg = SiteConfig(
            sensor=SensorConfig(host="127.0.0.1", rdt_port=self.box.port, http_port=self.box.http_port),
            robot=RobotConfig(master_uri=self.master.uri, advertise_host="127.0.0.1", command_timeout_s=1.0),
            watchdog=WatchdogConfig(),
            zenoh=ZenohConfig(listen=(self.endpoint,)),
        )
        self.cfg = cfg
        self.daemon = BridgeDaemon(cfg)
        self.stop = asyncio.Event()
        self.task = asyncio.create_task(self.daemon.run(self.stop))
        self.keys = Keys()
        self.session = open_session(ZenohConfig(listen=(), connect=(self.endpoint,)))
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


def ramp_ok(daemon: BridgeDaemon, trace: list[np.ndarray]) -> None:
    steps = np.abs(np.diff(np.array(trace), axis=0))
    assert (steps <= daemon.safety.dv_max + 1e-9).all()


@pytest.mark.parametrize("fault", ["stale_command", "stale_wrench", "stale_joint_state", "controller_lost", "force_limit"])
def test_each_watchdog_fires_within_its_timeout_and_ramps_to_zero(fault: str) -> None:
    async def run() -> None:
        async with Cell() as cell:
            d = cell.daemon
            driver = asyncio.create_task(cell.drive([0.3, 0, 0, 0, 0, 0, 0], 30.0))
            await until(lambda: d.sent[0] > 0.25, 5, "the forwarded command to reach the request")
            trace: list[np.ndarray] = []
            t0 = time.monotonic()
            if fault == "stale_command":
                driver.cancel()
            elif fault == "stale_wrench":
                cell.box.pause(5.0)
            elif fault == "stale_joint_state":
                cell.robot.silent_until = time.monotonic() + 5.0
            elif fault == "controller_lost":
                cell.token.undeclare()
                cell.token = None
            elif fault == "force_limit":
                cell.wrench = [45.0, 0, 0, 0, 0, 0]

            def sampled() -> bool:
                trace.append(d.sent.copy())
                return not d.sent.any()

            await until(sampled, 3, "the command to reach zero")
            elapsed = time.monotonic() - t0
            timeout = {"stale_command": 0.1, "stale_wrench": 0.1, "stale_joint_state": 0.1,
                       "controller_lost": 0.05, "force_limit": 0.0}[fault]
            ramp = 0.3 / (d.safety.a_max[0])  # time to decelerate 0.3 rad/s at the clamp
            assert elapsed <= timeout + ramp + 0.25, f"{fault}: zero after {elapsed:.3f} s"
            ramp_ok(d, trace)
            if fault != "stale_command":
                assert d.stop_reason is not None and d.stop_reason["code"] == fault
                await until(lambda: cell.health and cell.health[-1]["stop"] is not None, 1, "health to report it")
                assert cell.health[-1]["stop"]["code"] == fault
            sent_before = d.forwarded
            await asyncio.sleep(0.2)
            assert d.forwarded == sent_before  # at rest the bridge stops sending: the robot's timeout holds
            driver.cancel()

    asyncio.run(run())
