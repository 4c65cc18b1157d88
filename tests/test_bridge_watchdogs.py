"""Each bridge watchdog fires within its timeout and ramps the command to zero within the limits.

The daemon runs in-process against the in-process emulators; the test plays the controller on a
real Zenoh session (liveliness token and commands)."""

from __future__ import annotations

import asyncio
import time

import numpy as np
import pytest

from bridge.daemon import BridgeDaemon
from cell_harness import Cell
from sim_backend.intera_robot import EmulatedSawyer
from waiting import until


def ramp_ok(daemon: BridgeDaemon, robot: EmulatedSawyer, trace: list[np.ndarray]) -> None:
    """The ramp went monotonically to zero, and no command the robot obeyed, ramp-up included, changed
    faster than the acceleration clamp (by the commands' own stamps; 10 % for stamp-vs-clamp timing)."""
    mags = np.abs(np.array(trace))
    assert (np.diff(mags, axis=0) <= 1e-12).all()
    assert (robot.peak_acceleration <= daemon.safety.a_max * 1.1).all(), robot.peak_acceleration / daemon.safety.a_max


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
            # Slack: the health period, the event loop, and this VM's whole-machine pauses (measured
            # up to ≈ 130 ms, every process at once; see the README's demo notes).
            assert elapsed <= timeout + ramp + 0.5, f"{fault}: zero after {elapsed:.3f} s"
            ramp_ok(d, cell.robot, trace)
            if fault != "stale_command":
                assert d.stop_reason is not None and d.stop_reason["code"] == fault
                await until(lambda: cell.health and cell.health[-1]["stop"] is not None, 1, "health to report it")
                assert cell.health[-1]["stop"]["code"] == fault
            sent_before = d.forwarded
            await asyncio.sleep(0.2)
            assert d.forwarded == sent_before  # at rest the bridge stops sending: the robot's timeout holds
            driver.cancel()

    asyncio.run(run())


def test_shutdown_is_clean_within_a_second_stop_sent_unregistered_zero_command() -> None:
    async def run() -> None:
        async with Cell() as cell:
            d = cell.daemon
            driver = asyncio.create_task(cell.drive([0.2, 0, 0, 0, 0, 0, 0], 10.0))
            await until(lambda: d.sent[0] > 0.15, 5, "motion")
            received_before = cell.robot.commands_received
            t0 = time.monotonic()
            cell.stop.set()
            await asyncio.wait_for(cell.task, 5)
            took = time.monotonic() - t0
            driver.cancel()
            assert took < 1.0, f"shutdown took {took:.2f} s"
            await until(lambda: not cell.box.streaming, 1, "the Net F/T to be told STOP")
            pubs, subs, _ = cell.master.system_state("/probe")[2]
            assert not any("/cotrans_intera" in nodes for _, nodes in pubs + subs)  # unregistered
            assert cell.robot.commands_received > received_before  # the final zero commands arrived
            assert not cell.robot.target.any()
            cell.task = asyncio.create_task(asyncio.sleep(0))  # already stopped: let __aexit__ through

    asyncio.run(run())
