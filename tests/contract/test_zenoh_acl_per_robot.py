"""Per-robot identities (contract/zenoh_acl.py, `cotrans acl`): the generated secure profile keeps the
identities of one robot off every other robot's keys.

What is proved here, on loopback with a real router process (`cotrans router --config`, the generated
file) and a real client session per identity:

* the committed files in deploy/zenoh/ are the generator's output for the default robot, so the two
  cannot drift apart; `cotrans acl` prints the same;
* no per-robot rule names a key outside its robot's ``cotrans/<robot>/`` or uses a wildcard in place
  of the robot's name, and a robot's subjects are given that robot's rules only;
* robot a's controller cannot command, bias or reset robot b: b's stand-in bridge and controller
  receive nothing, a monitor of the whole site never sees the put (the router let nothing in), and the
  router's own log names each denial; robot a's operator cannot reset b; a's identities can neither
  hold b's controller token nor answer b's bias request; each of b's identities' own requests still
  pass (the ACL, not the links, stopped a's).

The two-robot cell with real bridge daemons, in network namespaces, is in
tests/system/test_robot_network_netns.py.
"""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
import time
from pathlib import Path

import pytest
import zenoh

from contract.errors import ConfigError
from contract.zenoh_acl import (DEFAULT_ROBOTS, READERS, ROLES, client_config, credentials_template, identity,
                                password_placeholder, router_config)
from contract.zenoh_io import Keys, ZenohConfig, open_session
from cotrans.cli import main
from sim_backend.experiments.launch import drain_output, free_port, stop_process
from tests.support.waiting import wait_for

REPO = Path(__file__).resolve().parents[2]
ANSI = re.compile(r"\x1b\[[0-9;]*m")


# --- the generator ---------------------------------------------------------------------------------


def test_the_committed_secure_files_are_the_generators_output_for_the_default_robot() -> None:
    z = REPO / "deploy/zenoh"
    assert (z / "router-secure.json5").read_text() == router_config(DEFAULT_ROBOTS), \
        "deploy/zenoh/router-secure.json5 was edited by hand: regenerate it with `cotrans acl > deploy/zenoh/router-secure.json5`"
    assert (z / "credentials.txt.example").read_text() == credentials_template(DEFAULT_ROBOTS)
    for role in ROLES:
        assert (z / f"client-{role}.json5").read_text() == client_config(role, DEFAULT_ROBOTS[0]), role


def test_cotrans_acl_prints_the_router_file_credentials_and_client_files_for_the_robots_named(capsys) -> None:
    assert main(["acl", "--robot", "a", "--robot", "b", "--dictionary-file", "/etc/cotrans/creds.txt"]) == 0
    out = capsys.readouterr().out
    assert out == router_config(("a", "b"), "/etc/cotrans/creds.txt")
    zenoh.Config.from_json5(out)  # zenoh takes it as it is
    assert main(["acl"]) == 0 and capsys.readouterr().out == router_config(DEFAULT_ROBOTS)
    assert main(["acl", "--robot", "a", "--robot", "b", "--credentials"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert [x.split(":")[0] for x in lines] == [*(f"{r}@{n}" for n in "ab" for r in ROLES), *READERS]
    assert main(["acl", "--robot", "b", "--client", "operator", "--listen", "tcp/10.0.0.1:7447"]) == 0
    client = capsys.readouterr().out
    assert '"operator@b"' in client and "tcp/10.0.0.1:7447" in client
    zenoh.Config.from_json5(client)


def test_a_bad_or_repeated_robot_name_is_refused_with_what_a_name_may_hold(capsys) -> None:
    for bad in ("*", "a/b", "a@b", "a:b", "", "$x"):
        with pytest.raises(ConfigError, match="not a robot name"):
            router_config((bad,))
    with pytest.raises(ConfigError, match="a named more than once"):
        router_config(("a", "b", "a"))
    assert main(["acl", "--robot", "a/b"]) == 2
    assert "letters, digits" in capsys.readouterr().err
    assert main(["acl", "--robot", "a", "--robot", "b", "--client", "bridge"]) == 2
    assert "name one robot" in capsys.readouterr().err


def _acl(robots: tuple[str, ...]) -> dict:
    return json.loads(zenoh.Config.from_json5(router_config(robots)).get_json("access_control"))


def test_every_rule_of_a_robots_identities_names_that_robots_keys_only() -> None:
    robots = ("a", "b", "c")
    acl = _acl(robots)
    assert acl["enabled"] is True and acl["default_permission"] == "deny"
    rules = {r["id"]: r for r in acl["rules"]}
    shared = {"read_the_site", "deliver_within_the_site"}
    for rule_id in shared:  # what every identity shares lets nothing in but reading
        if rules[rule_id]["flows"] == ["ingress"]:
            assert set(rules[rule_id]["messages"]) <= {"declare_subscriber", "declare_liveliness_subscriber",
                                                      "liveliness_query"}
    owner = {}
    for rule_id, rule in rules.items():
        if rule_id in shared:
            continue
        robot = rule_id.rsplit("@", 1)[1]
        owner[rule_id] = robot
        assert rule["permission"] == "allow" and rule["flows"] == ["ingress"]
        for key in rule["key_exprs"]:
            chunks = key.split("/")
            assert chunks[:2] == ["cotrans", robot] and "*" not in chunks[1], (rule_id, key)
    subjects = {s["id"]: s for s in acl["subjects"]}
    for policy in acl["policies"]:
        if set(policy["rules"]) == shared:
            assert set(policy["subjects"]) == set(subjects)
            continue
        (subject,) = policy["subjects"]
        robot = subject.rsplit("@", 1)[1]
        assert subjects[subject]["usernames"] == [subject]
        assert {owner[r] for r in policy["rules"]} == {robot}, policy
    assert subjects["readers"]["usernames"] == list(READERS)


# --- the generated ACL on a real router ------------------------------------------------------------


@pytest.fixture
def two_robot_router(tmp_path):
    """`cotrans router` on a free loopback port with the ACL generated for robots a and b, its denials
    logged (RUST_LOG); yields (process, port)."""
    port = free_port()
    creds = tmp_path / "credentials.txt"
    creds.write_text(credentials_template(("a", "b")) + "router:change-me-router\n")
    config = tmp_path / "router.json5"
    config.write_text(router_config(("a", "b"), str(creds), f"tcp/127.0.0.1:{port}"))
    env = {**os.environ, "PYTHONUNBUFFERED": "1", "NO_COLOR": "1",
           "RUST_LOG": "error,zenoh::net::routing::interceptor::access_control=trace"}
    proc = subprocess.Popen([sys.executable, "-m", "cotrans.cli", "router", "--config", str(config)],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env)
    drain_output(proc)
    try:
        wait_for(lambda: any("listening" in x for x in proc.output_lines), 30, "the generated router to start")
        yield proc, port
    finally:
        stop_process(proc)


def _session(tmp: Path, role: str, robot: str, port: int) -> zenoh.Session:
    path = tmp / f"client-{identity(role, robot)}.json5"
    if role in READERS:
        path.write_text(json.dumps({"mode": "client", "transport": {"auth": {"usrpwd": {
            "user": role, "password": password_placeholder(role)}}}}))
    else:
        path.write_text(client_config(role, robot, f"tcp/127.0.0.1:{port}"))
    return open_session(ZenohConfig(mode="client", listen=(), connect=(f"tcp/127.0.0.1:{port}",), config_file=str(path)))


def _replies(session: zenoh.Session, selector: str) -> list[str]:
    return [r.ok.payload.to_string() for r in session.get(selector, timeout=1.0) if r.ok]


def _denials(proc) -> list[str]:
    """The router's log lines that deny something, without colour codes."""
    return [ANSI.sub("", x) for x in proc.output_lines if "is unauthorized to" in x]


def test_robot_as_controller_cannot_command_bias_or_reset_robot_b_and_the_router_names_each_denial(
        tmp_path, two_robot_router) -> None:
    router, port = two_robot_router
    a, b = Keys("a"), Keys("b")
    roles = {(r, n): _session(tmp_path, r, n, port) for n in "ab" for r in ("bridge", "controller", "operator")}
    site = _session(tmp_path, "monitor", "", port)
    try:
        received: dict[str, list[str]] = {"b_cmd": [], "site": []}
        asked: list[str] = []
        b_bridge, b_ctrl = roles["bridge", "b"], roles["controller", "b"]

        def serve(session: zenoh.Session, key: str):
            return session.declare_queryable(key, lambda q: (asked.append(key), q.reply(key, f"served {key}")))

        held = [b_bridge.declare_subscriber(b.cmd, lambda s: received["b_cmd"].append(s.payload.to_string())),
                site.declare_subscriber("cotrans/**", lambda s: received["site"].append(str(s.key_expr))),
                serve(b_bridge, b.ft_bias), serve(b_bridge, b.bridge_reset), serve(b_ctrl, b.controller_reset)]
        time.sleep(0.5)  # the declarations reach the router and the other clients

        a_ctrl, a_op = roles["controller", "a"], roles["operator", "a"]
        for _ in range(20):
            for key in (b.cmd, "cotrans/b/cmd/**", "cotrans/*/cmd/joint_velocity"):
                a_ctrl.put(key, "from a's controller")
            a_ctrl.put(a.cmd, "a's own command")  # let in: the monitor sees these
            time.sleep(0.01)
        for session, name in ((a_ctrl, "a's controller"), (a_op, "a's operator")):
            for key in (b.ft_bias, b.bridge_reset, b.controller_reset, "cotrans/b/**"):
                assert _replies(session, key) == [], f"{name} reached {key}"
        wait_for(lambda: received["site"].count(a.cmd) == 20, 3, "the site monitor to see a's own commands")
        time.sleep(0.3)
        assert received["b_cmd"] == [] and asked == [], "robot b's processes received a's identity"
        assert not [k for k in received["site"] if k.startswith("cotrans/b/") or "*" in k], received["site"]

        # The router said no, by name: the put and each query of a's identities on b's keys.
        wait_for(lambda: any("Username(operator@a)" in x and "controller/reset" in x for x in _denials(router)), 5,
                 "the router to log the operator's denial")
        denied = _denials(router)
        for user, what in (("controller@a", f"Put (ingress) on {b.cmd}"),
                           ("controller@a", f"Query (ingress) on {b.ft_bias}"),
                           ("controller@a", f"Query (ingress) on {b.bridge_reset}"),
                           ("operator@a", f"Query (ingress) on {b.bridge_reset}"),
                           ("operator@a", f"Query (ingress) on {b.controller_reset}")):
            assert any(f"Username({user})" in x and x.rstrip().endswith(what) for x in denied), (user, what, denied[-5:])

        # Nor can a's identities hold b's controller token (whose loss stops b) or answer b's bias request.
        alive: list[str] = []
        held.append(b_bridge.liveliness().declare_subscriber(b.alive("controller"), lambda s: alive.append(str(s.kind))))
        forged = [a_ctrl.liveliness().declare_token(b.alive("controller")),
                  roles["bridge", "a"].declare_queryable(b.ft_bias, lambda q: q.reply(b.ft_bias, "a's answer"))]
        time.sleep(0.5)
        assert alive == [], "a's controller holds b's controller token"
        assert _replies(roles["controller", "b"], b.ft_bias) == [f"served {b.ft_bias}"]
        for f in forged:
            f.undeclare()
        token = roles["controller", "b"].liveliness().declare_token(b.alive("controller"))
        wait_for(lambda: alive == ["SampleKind.PUT"], 3, "b's bridge to see b's own controller token")
        token.undeclare()

        # The same requests from b's own identities pass: the ACL, not the links, stopped a's.
        roles["controller", "b"].put(b.cmd, "b's own command")
        wait_for(lambda: received["b_cmd"] == ["b's own command"], 3, "b's controller to command b")
        for key in (b.bridge_reset, b.controller_reset):
            assert _replies(roles["operator", "b"], key) == [f"served {key}"]
        for h in held:
            h.undeclare()
    finally:
        for s in (*roles.values(), site):
            s.close()
