"""The secure profile's ACL (deploy/zenoh/router-secure.json5): who may change the cell's state.

A real secure router (user/password, the shipped ACL) with every process a client under its own
identity. What is proved here:

* only the operator identity can read or change the emulator's faults — the emulator runs as a process
  with the shipped client-emulator.json5; other identities' queries, wildcard ones included, get no
  reply and change nothing;
* only the controller and the operator can bias the sensor through the real bridge daemon, and nobody
  else can answer the controller's bias request;
* a viewer cannot reach the robot with wildcard command keys (``cotrans/**``, ``**``), which a deny
  rule on ``cotrans/*/cmd/**`` does not catch — the exact command key is covered by
  tests/system/test_zenoh_topologies.py::test_only_the_controller_may_command_the_robot_under_the_secure_profile;
* nobody but the bridge can feed the controller a wrench or joint states;
* nobody but the controller can hold the controller's liveliness token, whose loss stops the robot.
"""

from __future__ import annotations

import asyncio
import json
import time
from pathlib import Path

import numpy as np
import pytest
import zenoh

from contract.zenoh_io import Keys, ZenohConfig, open_session
from tests.support.cell_harness import Cell, command
from sim_backend.experiments.launch import free_port
from tests.system.test_zenoh_topologies import _client, _secure_router
from tests.support.waiting import until, wait_for

pytestmark = pytest.mark.usefixtures("compiled_law")  # the bridge daemon runs in this process (cell_harness.Cell)

REPO = Path(__file__).resolve().parents[2]
KEYS = Keys()
WILDCARDS = ("cotrans/**", "**", "cotrans/sawyer/*/*")
"""Selectors that intersect every key of the cell (the last one all two-chunk keys under the robot)."""


def identity(tmp: Path, user: str, port: int) -> ZenohConfig:
    """A client session config for ``user``, a role of robot sawyer (its shipped client file, identity
    ``<role>@sawyer``, with the router's test port) or a reader of credentials.txt.example (a file
    written for the test)."""
    shipped = REPO / f"deploy/zenoh/client-{user}.json5"
    if shipped.exists():
        return ZenohConfig(mode="client", listen=(), connect=(f"tcp/127.0.0.1:{port}",), config_file=str(shipped))
    return _client(tmp, user, f"change-me-{user}", port)


@pytest.fixture
def secure_port(tmp_path):
    """A secure router on a free loopback port, closed afterwards; yields the port."""
    port = free_port()
    router = _secure_router(tmp_path, port)
    try:
        yield port
    finally:
        router.close()


def ok_replies(session: zenoh.Session, selector: str, payload: str | None = None, timeout_s: float = 1.0) -> list[str]:
    """The payloads of the successful replies to one query (bounded by ``timeout_s``)."""
    return [r.ok.payload.to_string() for r in session.get(selector, payload=payload, timeout=timeout_s) if r.ok]


# --- the emulator's faults --------------------------------------------------------------------------


def test_only_the_operator_can_read_or_change_the_emulators_faults(tmp_path, secure_port, emulator) -> None:
    emulator(
        "--connect", f"tcp/127.0.0.1:{secure_port}", "--set", 'zenoh.mode="client"',
        "--set", f'zenoh.config_file="{REPO / "deploy/zenoh/client-emulator.json5"}"')
    sessions: dict[str, zenoh.Session] = {}
    try:
        for user in ("operator", "viewer", "monitor", "bridge", "controller"):
            sessions[user] = open_session(identity(tmp_path, user, secure_port))
        operator = sessions["operator"]

        def faults(payload: str | None = None) -> dict:
            docs = [json.loads(x) for x in ok_replies(operator, KEYS.emulator_faults, payload, 2.0)]
            assert len(docs) == 1, f"expected the emulator's one answer, got {docs}"
            return docs[0]

        def ready() -> bool:
            replies = ok_replies(operator, KEYS.emulator_faults, None, 2.0)
            return bool(replies) and "still starting" not in json.loads(replies[0]).get("error", "")

        wait_for(ready, 20, "the emulator to answer the operator on the secure router")
        assert faults()["spec"] == "none"

        truth: list[str] = []
        sub = sessions["monitor"].declare_subscriber(KEYS.emulator_truth, lambda s: truth.append(str(s.key_expr)))
        denied = [name for name in sessions if name != "operator"]
        for attempt in ("rdt.loss=0.5", "reset"):
            for name in denied:
                for selector in (KEYS.emulator_faults, *WILDCARDS):
                    assert ok_replies(sessions[name], selector, attempt) == [], f"{name} reached the faults with {selector}"
            expected = "none" if attempt != "reset" else "rdt.loss=0.25"
            assert faults()["spec"] == expected, f"{attempt!r} from an unauthorised identity changed the faults"
            if attempt == "rdt.loss=0.5":  # now give the others something to reset
                set_doc = faults("rdt.loss=0.25")
                assert set_doc["ok"] is True and set_doc["spec"] == "rdt.loss=0.25"
        assert faults("reset")["spec"] == "none"
        # The emulator is connected and its puts pass the ACL: the denials above were the ACL's.
        wait_for(lambda: len(truth) > 3, 5, "a monitor to receive the emulator's truth")
        sub.undeclare()
    finally:
        for s in sessions.values():
            s.close()


# --- the bridge: bias, commands, inputs, the controller's liveliness -----------------------------------


def secure_cell(tmp: Path, port: int) -> Cell:
    """The in-process cell (real bridge daemon, emulated box and robot) with the bridge and its stand-in
    controller on the secure router under their own identities."""
    return Cell(identity(tmp, "bridge", port), identity(tmp, "controller", port))


async def query(session: zenoh.Session, selector: str) -> list[str]:
    """A query from a thread: the bridge answers from this event loop."""
    return await asyncio.to_thread(ok_replies, session, selector)


def test_only_the_controller_and_the_operator_can_bias_the_sensor(tmp_path, secure_port) -> None:
    async def run() -> None:
        async with secure_cell(tmp_path, secure_port) as cell:
            others = {u: open_session(identity(tmp_path, u, secure_port)) for u in ("viewer", "monitor", "emulator", "operator")}
            try:
                cell.wrench = [4.0, 0.0, 0.0, 0.0, 0.0, 0.0]  # under load: a bias would zero it
                await asyncio.sleep(0.1)
                for name in ("viewer", "monitor", "emulator"):
                    for selector in (KEYS.ft_bias, *WILDCARDS):
                        assert await query(others[name], selector) == [], f"{name} reached the bias with {selector}"
                await asyncio.sleep(0.3)  # a bias request that got through would have reached the box by now
                assert cell.box.bias_counts == [0] * 6, "an unauthorised query biased the sensor"

                # A viewer's queryables cannot answer the controller's request in the bridge's place.
                fakes = [others["viewer"].declare_queryable(k, lambda q: q.reply(KEYS.ft_bias, "fake"))
                         for k in (KEYS.ft_bias, "cotrans/**")]
                replies = await query(cell.session, KEYS.ft_bias)
                assert [json.loads(r) for r in replies] == [{"biased": True}]
                await until(lambda: cell.box.bias_counts[0] > 0, 2, "the controller's bias to reach the box")
                for f in fakes:
                    f.undeclare()

                cell.box.bias_counts = [0] * 6
                assert len(await query(others["operator"], KEYS.ft_bias)) == 1
                await until(lambda: cell.box.bias_counts[0] > 0, 2, "the operator's bias to reach the box")
            finally:
                for s in others.values():
                    s.close()

    asyncio.run(run())


def test_a_viewers_wildcard_command_does_not_reach_the_robot(tmp_path, secure_port) -> None:
    keys = list(WILDCARDS) + ["cotrans/sawyer/cmd/*", "cotrans/*/cmd/joint_velocity"]
    # Without an ACL each of these keys reaches the bridge's command subscriber.
    a = open_session(ZenohConfig(listen=(f"tcp/127.0.0.1:{free_port()}",)))
    got: list[str] = []
    sub = a.declare_subscriber(KEYS.cmd, lambda s: got.append(str(s.key_expr)))
    for k in keys:
        a.put(k, b"x")
    wait_for(lambda: len(got) == len(keys), 2, "wildcard puts to reach a command subscriber")
    sub.undeclare()
    a.close()

    async def run() -> None:
        async with secure_cell(tmp_path, secure_port) as cell:
            viewer = open_session(identity(tmp_path, "viewer", secure_port))
            try:
                ctrl = asyncio.create_task(cell.drive([0.0] * 7, 10.0))  # the controller holds still
                t_end = time.monotonic() + 1.0
                while time.monotonic() < t_end:
                    for k in keys:
                        viewer.put(k, command([0.3, 0, 0, 0, 0, 0, 0]))
                    await asyncio.sleep(0.01)
                ctrl.cancel()
                assert np.abs(cell.daemon.sent).max() == 0.0
                assert cell.daemon.bad_commands == 0  # nothing of the viewer's arrived at all
                assert cell.robot.arm.dq[0] == 0.0
            finally:
                viewer.close()

    asyncio.run(run())


def test_only_the_bridge_can_feed_the_controller_its_wrench_and_joint_states(tmp_path, secure_port) -> None:
    async def run() -> None:
        async with secure_cell(tmp_path, secure_port) as cell:
            received: list[bytes] = []
            subs = [cell.session.declare_subscriber(k, lambda s: received.append(bytes(s.payload.to_bytes())))
                    for k in (KEYS.wrench, KEYS.joint_states)]
            forgers = [open_session(identity(tmp_path, u, secure_port)) for u in ("viewer", "monitor", "operator", "emulator")]
            try:
                for _ in range(20):
                    for s in forgers:
                        for k in (KEYS.wrench, KEYS.joint_states, *WILDCARDS):
                            s.put(k, b"forged")
                    await asyncio.sleep(0.01)
                await asyncio.sleep(0.3)
                assert len(received) > 100  # the bridge's own samples arrive
                assert b"forged" not in received
            finally:
                for s in forgers:
                    s.close()
                for sub in subs:
                    sub.undeclare()

    asyncio.run(run())


def test_a_forged_controller_liveliness_token_does_not_keep_the_robot_going(tmp_path, secure_port) -> None:
    async def run() -> None:
        async with secure_cell(tmp_path, secure_port) as cell:
            viewer = open_session(identity(tmp_path, "viewer", secure_port))
            try:
                await until(lambda: cell.daemon.seen.controller_alive, 3, "the bridge to see the controller first")
                cell.token.undeclare()
                cell.token = None
                await until(lambda: not cell.daemon.seen.controller_alive, 3, "the bridge to see the controller go")
                forged = [viewer.liveliness().declare_token(k) for k in
                          (KEYS.alive("controller"), "cotrans/sawyer/alive/*", "cotrans/**")]
                await asyncio.sleep(1.0)
                assert not cell.daemon.seen.controller_alive
                assert cell.daemon.stop_reason is not None and cell.daemon.stop_reason["code"] == "controller_lost"
                for t in forged:
                    t.undeclare()
                # The controller's own token is seen again: the ACL, not the link, kept the viewer's out.
                cell.token = cell.session.liveliness().declare_token(KEYS.alive("controller"))
                await until(lambda: cell.daemon.seen.controller_alive, 3, "the bridge to see the controller's token")
            finally:
                viewer.close()

    asyncio.run(run())


# --- the operator's reset --------------------------------------------------------------------------


def test_only_the_operator_can_reset_a_latched_stop(tmp_path, secure_port) -> None:
    async def run() -> None:
        async with secure_cell(tmp_path, secure_port) as cell:
            users = ("viewer", "monitor", "emulator", "operator")
            others = {u: open_session(identity(tmp_path, u, secure_port)) for u in users}
            try:
                cell.wrench = [45.0, 0.0, 0.0, 0.0, 0.0, 0.0]  # over the force limit: a stop
                await until(lambda: cell.daemon.stop_reason is not None, 3, "the force-limit stop")
                cell.wrench = [0.0] * 6
                await asyncio.sleep(0.2)  # the cause has gone: only the reset is missing
                for name in ("viewer", "monitor", "emulator"):
                    for selector in (KEYS.bridge_reset, *WILDCARDS):
                        assert await query(others[name], selector) == [], f"{name} reached the reset with {selector}"
                assert await query(cell.session, KEYS.bridge_reset) == [], "the controller identity reset the bridge"
                assert cell.daemon.stop_reason["code"] == "force_limit" and cell.daemon.latch.resets == 0
                replies = [json.loads(r) for r in await query(others["operator"], KEYS.bridge_reset)]
                assert [(r["source"], r["ok"]) for r in replies] == [("bridge", True)]
                assert cell.daemon.stop_reason is None

                # The controller serves its own reset (as controller/loop.py does), and again only the
                # operator's query reaches it; nobody else can answer it in the controller's place.
                asked: list[str] = []
                served = cell.session.declare_queryable(
                    KEYS.controller_reset, lambda q: (asked.append("x"), q.reply(KEYS.controller_reset, "served")))
                fake = others["viewer"].declare_queryable(
                    KEYS.controller_reset, lambda q: q.reply(KEYS.controller_reset, "fake"))
                await asyncio.sleep(0.3)
                for name in ("viewer", "monitor", "emulator"):  # (the viewer's own fake answers it locally)
                    assert "served" not in await query(others[name], KEYS.controller_reset)
                assert asked == []
                assert await query(others["operator"], KEYS.controller_reset) == ["served"]
                served.undeclare()
                fake.undeclare()
            finally:
                for s in others.values():
                    s.close()

    asyncio.run(run())
