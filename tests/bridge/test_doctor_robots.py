"""`cotrans doctor`'s Zenoh rights across robots (bridge/doctor.py, ``zenoh other robots``): the daemon's
identity must not be able to put under another robot's keys.

Real routers on loopback, each with an ACL: the generated per-robot one (the check passes and names
the other robot it tried), the old per-cell one whose rules match ``cotrans/*/…`` (a failure naming any
robot and the other robot's keys), a hand-written one that gives robot a's bridge robot b's controller
rights (a failure naming b's cmd and controller keys), and none at all with a second robot on the router
(a failure: anyone may command it). The probes are puts of this identity, seen or not through the
router by a second session of the same identity; robot b's presence is its bridge's liveliness token.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import zenoh

from bridge.doctor import zenoh_checks
from bridge.site_config import SiteConfig
from contract.zenoh_acl import client_config, credentials_template, router_config
from contract.zenoh_io import ZenohConfig, open_session
from sim_backend.experiments.launch import free_port


def _router(tmp: Path, port: int, text: str | None) -> zenoh.Session:
    """A router on ``port`` with the json5 ``text`` (the credentials for robots a and b), or a plain one."""
    if text is None:
        return open_session(ZenohConfig(mode="router", listen=(f"tcp/127.0.0.1:{port}",)))
    creds = tmp / "credentials.txt"
    creds.write_text(credentials_template(("a", "b")) + "router:change-me-router\n")
    cfg = zenoh.Config.from_json5(text)
    cfg.insert_json5("listen/endpoints", json.dumps([f"tcp/127.0.0.1:{port}"]))
    cfg.insert_json5("transport/auth/usrpwd/dictionary_file", json.dumps(str(creds)))
    return zenoh.open(cfg)


def _client(tmp: Path, role: str, robot: str, port: int, secure: bool) -> ZenohConfig:
    path = ""
    if secure:
        file = tmp / f"client-{role}-{robot}.json5"
        file.write_text(client_config(role, robot, f"tcp/127.0.0.1:{port}"))
        path = str(file)
    return ZenohConfig(mode="client", listen=(), connect=(f"tcp/127.0.0.1:{port}",), config_file=path)


def _checks(tmp: Path, acl: str | None) -> dict[str, dict]:
    """The doctor's Zenoh checks for robot a's bridge identity, with robot b's bridge on the router."""
    port = free_port()
    router = _router(tmp, port, acl)
    try:
        b = open_session(_client(tmp, "bridge", "b", port, acl is not None))
        token = b.liveliness().declare_token("cotrans/b/alive/bridge")
        try:
            cfg = SiteConfig(robot_name="a", zenoh=_client(tmp, "bridge", "a", port, acl is not None))
            return {c.name: {"ok": c.ok, "detail": c.detail, "fix": c.fix} for c in zenoh_checks(cfg)}
        finally:
            token.undeclare()
            b.close()
    finally:
        router.close()


def _per_cell(text: str) -> str:
    """The generated rules made per cell, as the profile was before issue 27: robot a's keys matched
    as cotrans/*/…, which includes every robot's."""
    return text.replace('"cotrans/a/', '"cotrans/*/')


def _with_cross_right(text: str) -> str:
    """Robot a's bridge also given robot b's controller outputs, as a hand edit might."""
    policy = '      { rules: ["controller_outputs@b"], subjects: ["bridge@a"] },\n'
    out = text.replace("    policies: [\n", "    policies: [\n" + policy, 1)
    assert policy in out
    return out


def test_the_generated_per_robot_acl_passes_and_names_the_other_robot_it_tried(tmp_path) -> None:
    by = _checks(tmp_path, router_config(("a", "b")))
    assert by["zenoh identity"]["ok"] and by["zenoh identity"]["detail"].endswith("the bridge's rights, no more")
    assert by["zenoh other robots"] == {
        "ok": True, "fix": None,
        "detail": "puts under another robot's keys do not get through (other robots: b; and a name no site uses)"}


@pytest.mark.parametrize("make, named", [
    (_per_cell, ("any robot's ft, robot, bridge (cotrans/*/…)", "robot b's ft, robot, bridge (cotrans/b/…)")),
    (_with_cross_right, ("robot b's cmd, controller (cotrans/b/…)",)),
], ids=["per-cell rules", "a hand-given right on b"])
def test_a_right_under_another_robots_keys_is_a_failure_that_names_it(tmp_path, make, named) -> None:
    by = _checks(tmp_path, make(router_config(("a", "b"))))
    check = by["zenoh other robots"]
    assert check["ok"] is False, check
    assert check["detail"].startswith("this identity of a may put under another robot's keys: ")
    for words in named:
        assert words in check["detail"], check["detail"]
    assert "cotrans acl --robot a --robot b" in check["fix"]
    assert by["zenoh identity"]["ok"], by["zenoh identity"]  # its own robot's rights are the bridge's still


def test_a_second_robot_on_a_router_without_acl_is_a_failure(tmp_path) -> None:
    by = _checks(tmp_path, None)
    assert by["zenoh identity"]["ok"] and by["zenoh identity"]["detail"].startswith("no ACL on this router")
    check = by["zenoh other robots"]
    assert check["ok"] is False and check["detail"].startswith("b share this router, which has no ACL")
    assert "cotrans acl --robot a --robot b" in check["fix"]
