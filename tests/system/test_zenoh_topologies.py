"""Across hosts and who may command the robot, on loopback: two routers with the bridge and the
controller on different ones, a client-mode monitor, and the secure profile in which only the
controller's identity may put on …/cmd/**."""

from __future__ import annotations

import asyncio
import json
import shutil
import time
from pathlib import Path

import numpy as np
import pytest
import zenoh

from contract.zenoh_io import Keys, ZenohConfig, open_session
from tests.support.cell_harness import Cell, command
from sim_backend.experiments.launch import free_port
from tests.support.waiting import until

pytestmark = pytest.mark.usefixtures("compiled_law")  # the bridge daemon runs in this process (cell_harness.Cell)

REPO = Path(__file__).resolve().parents[2]


def router(port: int, connect: tuple[str, ...] = ()) -> zenoh.Session:
    return open_session(ZenohConfig(mode="router", listen=(f"tcp/127.0.0.1:{port}",), connect=connect))


def test_bridge_and_controller_on_two_routers_and_a_client_monitor() -> None:
    async def run() -> None:
        pa, pb = free_port(), free_port()
        ra = router(pa)
        rb = router(pb, connect=(f"tcp/127.0.0.1:{pa}",))
        try:
            daemon_z = ZenohConfig(mode="client", listen=(), connect=(f"tcp/127.0.0.1:{pa}",))
            ctrl_z = ZenohConfig(mode="client", listen=(), connect=(f"tcp/127.0.0.1:{pb}",))
            async with Cell(daemon_z, ctrl_z) as cell:
                monitor = open_session(ZenohConfig(mode="client", listen=(), connect=(f"tcp/127.0.0.1:{pb}",)))
                seen: list[str] = []
                sub = monitor.declare_subscriber(Keys().all, lambda s: seen.append(str(s.key_expr)))
                driver = asyncio.create_task(cell.drive([0.2, 0, 0, 0, 0, 0, 0], 10.0))
                await until(lambda: cell.daemon.sent[0] > 0.15, 10, "commands across the two routers")
                await until(lambda: Keys().health in seen and Keys().wrench in seen, 5, "the monitor to see the cell")
                driver.cancel()
                sub.undeclare()
                monitor.close()
        finally:
            rb.close()
            ra.close()

    asyncio.run(run())


def _secure_router(tmp: Path, port: int) -> zenoh.Session:
    creds = tmp / "credentials.txt"
    shutil.copy(REPO / "deploy/zenoh/credentials.txt.example", creds)
    cfg = zenoh.Config.from_file(str(REPO / "deploy/zenoh/router-secure.json5"))
    cfg.insert_json5("listen/endpoints", json.dumps([f"tcp/127.0.0.1:{port}"]))
    cfg.insert_json5("transport/auth/usrpwd/dictionary_file", json.dumps(str(creds)))
    return zenoh.open(cfg)


def _client(tmp: Path, user: str, password: str, port: int) -> ZenohConfig:
    path = tmp / f"client-{user}.json5"
    path.write_text(json.dumps({
        "mode": "client", "connect": {"endpoints": [f"tcp/127.0.0.1:{port}"]},
        "scouting": {"multicast": {"enabled": False}},
        "transport": {"auth": {"usrpwd": {"user": user, "password": password}}},
    }))
    return ZenohConfig(mode="client", listen=(), config_file=str(path))


def test_only_the_controller_may_command_the_robot_under_the_secure_profile(tmp_path) -> None:
    async def run() -> None:
        port = free_port()
        r = _secure_router(tmp_path, port)
        try:
            bridge_z = _client(tmp_path, "bridge@sawyer", "change-me-bridge@sawyer", port)
            ctrl_z = _client(tmp_path, "controller@sawyer", "change-me-controller@sawyer", port)
            async with Cell(bridge_z, ctrl_z) as cell:
                viewer = open_session(_client(tmp_path, "viewer", "change-me-viewer", port))
                health: list[dict] = []
                sub = viewer.declare_subscriber(cell.keys.health, lambda s: health.append(json.loads(s.payload.to_string())))
                pub = viewer.declare_publisher(cell.keys.cmd)
                # The controller holds still; the viewer tries to drive joint 0 at 0.3 rad/s.
                ctrl = asyncio.create_task(cell.drive([0.0] * 7, 10.0))
                t_end = time.monotonic() + 1.5
                while time.monotonic() < t_end:
                    pub.put(command([0.3, 0, 0, 0, 0, 0, 0]))
                    await asyncio.sleep(0.005)
                assert np.abs(cell.daemon.sent).max() == 0.0  # nothing of the viewer's reached the robot
                assert cell.robot.arm.dq[0] == 0.0
                await until(lambda: len(health) > 3, 3, "monitoring to keep working for the viewer")
                ctrl.cancel()
                # The same put from the controller's identity is forwarded: the ACL is what stopped it.
                drive = asyncio.create_task(cell.drive([0.3, 0, 0, 0, 0, 0, 0], 5.0))
                await until(lambda: cell.daemon.sent[0] > 0.25, 5, "the controller's command to pass")
                drive.cancel()
                sub.undeclare()
                viewer.close()
        finally:
            r.close()

    asyncio.run(run())


def test_a_wrong_password_cannot_even_connect(tmp_path) -> None:
    port = free_port()
    r = _secure_router(tmp_path, port)
    try:
        cfg = _client(tmp_path, "viewer", "wrong", port)
        try:
            s = open_session(cfg)
        except zenoh.ZError:
            return
        s.close()
        raise AssertionError("a wrong password opened a session")
    finally:
        r.close()


def test_a_json5_file_that_does_not_name_multicast_scouting_gets_it_off(tmp_path) -> None:
    """Zenoh's own default is multicast scouting on (it reaches every host on the network); only a file
    that sets it keeps its choice. A comment that mentions it does not count."""
    from contract.zenoh_io import session_config

    def multicast(text: str) -> bool:
        path = tmp_path / "z.json5"
        path.write_text(text)
        return json.loads(session_config(ZenohConfig(config_file=str(path))).get_json("scouting/multicast/enabled"))

    assert multicast('{ mode: "peer" }') is False
    assert multicast('// multicast scouting: left to zenoh\n{ mode: "peer", /* multicast: on */ }') is False
    assert multicast('{ scouting: { multicast: { enabled: true } } }') is True
    assert multicast('{ scouting: { multicast: { enabled: false } } }') is False
    assert json.loads(session_config(ZenohConfig()).get_json("scouting/multicast/enabled")) is False
    with open_session(ZenohConfig(config_file=str(tmp_path / "z.json5"))) as session:  # and it opens
        assert str(session.info.zid())
