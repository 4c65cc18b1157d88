"""The robot network for real: three Linux network namespaces joined by veth pairs.

* ``robot`` (10.77.1.2): the emulator's Net F/T and Sawyer endpoints (``cotrans emulate --host``);
* ``cell`` (10.77.1.1 on the robot network, 10.77.2.1 on the office network): a router, the bridge
  daemon and the controller;
* ``monitor`` (10.77.2.2): a second router, ``cotrans record`` and ``cotrans monitor``.

The robot and the monitor have no route to each other, and no namespace shares a loopback with
another, so every process finds the others only through the addresses it is configured with. The
demo's push-and-release runs through it; `cotrans doctor` passes there with the right settings and
names the ROS_IP failure with a wrong ``advertise_host``, as does the daemon; and no listener in any
namespace sits on a wildcard address. Under the secure profile on both routers, only the operator
behind the office router can reset the cell. Two robots with different names on the one Zenoh
network stay apart in keys, commands, resets and monitors; behind one secure router with per-robot
identities (`cotrans acl`), robot A's controller and operator identities cannot command, bias or reset
robot B, and the doctor names a cross-robot right. Everything is made by the test and
removed at its end (tests/support/netns.py); it skips, naming the reason, where namespaces cannot be made.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
import time
from pathlib import Path

import pytest

from tests.support import netns
from contract.host import HOST_STEAL_LIMIT, CpuTimes
from controller.config import profile_as_toml
from sim_backend.experiments.demo import scenario_config
from sim_backend.experiments.launch import stop_process
from sim_backend.world.scenario import load_scenario

REASON = netns.unavailable()
pytestmark = [pytest.mark.skipif(REASON is not None, reason=REASON or ""), pytest.mark.netns, pytest.mark.stack,
              pytest.mark.slow, pytest.mark.usefixtures("compiled_law")]  # the bridge and the controller as processes

ROBOT, CELL_R, CELL_O, MON = "10.77.1.2", "10.77.1.1", "10.77.2.1", "10.77.2.2"
ZENOH = 7447


def site(advertise: str = CELL_R) -> list[str]:
    """The daemon's settings for this network (as `--set` arguments)."""
    sets = {
        "sensor.host": ROBOT, "sensor.rdt_port": "49152", "sensor.http_port": "8080", "sensor.bind_host": CELL_R,
        "robot.master_uri": f"http://{ROBOT}:11311", "robot.advertise_host": advertise,
        "zenoh.mode": '"client"', "zenoh.listen": "[]", "zenoh.connect": f'["tcp/127.0.0.1:{ZENOH}"]',
        "watchdog.wrench_timeout_s": "0.2", "watchdog.joint_state_timeout_s": "0.2",
        "robot.cuff": "true",  # the emulated robot has its cuff, which the scenarios' profiles name as the hand-on signal
    }
    return [x for k, v in sets.items() for x in ("--set", f"{k}={v}")]


def wait_line(proc, predicate, timeout_s: float, what: str, start: int = 0) -> str:
    """The first output line of ``proc`` from line ``start`` on for which ``predicate`` holds, within
    ``timeout_s``."""
    deadline = time.monotonic() + timeout_s
    seen = start
    while time.monotonic() < deadline:
        lines = proc.output_lines
        for line in lines[seen:]:
            if predicate(line):
                return line
        seen = len(lines)
        if proc.poll() is not None:
            raise AssertionError(f"{what}: the process ended ({proc.returncode}): {''.join(lines)[-1500:]}")
        proc.output_event.wait(0.2)
        proc.output_event.clear()
    raise AssertionError(f"timed out after {timeout_s:g} s waiting for {what}: {''.join(proc.output_lines)[-1500:]}")


def snapshot_with(proc, predicate, timeout_s: float, what: str, fresh: bool = False) -> dict:
    """The first `cotrans monitor --json` snapshot for which ``predicate(snapshot)`` holds; with
    ``fresh``, the first printed from now on."""
    def ok(line: str) -> bool:
        try:
            return predicate(json.loads(line))
        except (json.JSONDecodeError, KeyError, TypeError):
            return False
    return json.loads(wait_line(proc, ok, timeout_s, what, len(proc.output_lines) if fresh else 0))


def latest(snap: dict, key: str) -> dict:
    return snap.get(f"cotrans/sawyer/{key}", {}).get("latest") or {}


@pytest.fixture
def network():
    net = netns.Network()
    try:
        net.link("robot", ROBOT, "cell", CELL_R)
        net.link("cell", CELL_O, "monitor", MON)
        yield net
    finally:
        net.close()


def test_push_and_release_through_a_robot_network_of_three_namespaces(network, tmp_path: Path) -> None:
    net = network
    scenario = load_scenario("push_release")
    profile = tmp_path / "profile.toml"
    profile.write_text(profile_as_toml(scenario_config(scenario, 0.2)))

    router = net.cotrans("cell", "router", "--listen", f"tcp/127.0.0.1:{ZENOH}", "--listen", f"tcp/{CELL_R}:{ZENOH}",
                         "--listen", f"tcp/{CELL_O}:{ZENOH}")
    wait_line(router, lambda x: "listening" in x, 30, "the cell's router")
    office = net.cotrans("monitor", "router", "--listen", f"tcp/{MON}:{ZENOH}", "--connect", f"tcp/{CELL_O}:{ZENOH}")
    wait_line(office, lambda x: "listening" in x, 30, "the monitor's router")
    emulator = net.cotrans("robot", "emulate", "--host", ROBOT, "--rdt-port", "49152", "--http-port", "8080",
                           "--ros-port", "11311", "--scenario", "push_release", "--set", 'zenoh.mode="client"',
                           "--set", "zenoh.listen=[]", "--connect", f"tcp/{CELL_R}:{ZENOH}")
    wait_line(emulator, lambda x: x.startswith("emulated cell:"), 60, "the emulator's banner")

    # Before the daemon takes the sensor's stream: the preflight, from the cell PC.
    doctor = net.run("cell", *_cli("doctor", "--json", "--sample-s", "1.5", *site()), timeout_s=90)
    doc = json.loads(doctor.stdout.strip().splitlines()[-1])
    assert doctor.returncode == 0 and doc["ok"], [c for c in doc["checks"] if not c["ok"]]
    # The cell PC's office address is its own, but the robot has no route to it: the ROS_IP failure.
    doctor = net.run("cell", *_cli("doctor", "--json", "--sample-s", "1", *site(advertise=CELL_O)), timeout_s=90)
    doc = json.loads(doctor.stdout.strip().splitlines()[-1])
    back = next(c for c in doc["checks"] if c["name"] == "the robot connects back")
    assert doctor.returncode == 1 and not back["ok"] and CELL_O in back["detail"] and "ROS_IP" in back["fix"]
    wrong = net.cotrans("cell", "daemon", *site(advertise=CELL_O))
    line = wait_line(wrong, lambda x: "ROS_IP" in x, 60, "the daemon to name the wrong advertise_host")
    assert f"connected back to {CELL_O}:" in line
    wrong.wait(timeout=30)
    assert wrong.returncode != 0

    recording = tmp_path / "run.mcap"
    cpu_before = CpuTimes.now()
    record = net.cotrans("monitor", "record", str(recording), "--mode", "client", "--connect", f"tcp/{MON}:{ZENOH}")
    monitor = net.cotrans("monitor", "monitor", "--json", "--mode", "client", "--connect", f"tcp/{MON}:{ZENOH}")
    net.cotrans("cell", "daemon", *site())
    net.cotrans("cell", "controller", "--set", f'profile="{profile}"', "--set", 'zenoh.mode="client"',
                "--set", "zenoh.listen=[]", "--set", f'zenoh.connect=["tcp/127.0.0.1:{ZENOH}"]')

    snap = snapshot_with(monitor, lambda s: latest(s, "emulator/truth").get("done"), 240,
                         "the scenario to end, seen from the monitor's namespace")
    health, status = latest(snap, "bridge/health"), latest(snap, "controller/status")
    # The hand waited for the robot to settle under command: the doctor's runs before the daemon took
    # longer than the scenario's settle (20 s) on a loaded machine, which once let the push play first.
    assert latest(snap, "emulator/truth")["settle_timeouts"] == 0
    assert health["latch"]["stops"] == 0 and status["latch"]["stops"] == 0 and status["stop"] is None
    assert health["commands"]["forwarded"] > 200 and health["connect_back"] is None
    # The wrench crossed both routers, at the rate it is put: with each joint state (100 Hz, the
    # bridge's sensor.with_joint_states), 90 % of it seen from the far end.
    assert snap["cotrans/sawyer/ft/wrench"]["rate_hz"] > 90

    # The listeners, in every namespace: on the configured addresses (or the namespace's own loopback).
    for name, allowed in (("robot", {ROBOT}), ("cell", {CELL_R, CELL_O, "127.0.0.1"}), ("monitor", {MON})):
        rows = net.listeners(name)
        assert rows, f"nothing listens in {name}?"
        hosts = {address.rsplit(":", 1)[0].strip("[]") for _, address in rows}
        assert hosts <= allowed, f"{name}: listeners on {sorted(hosts - allowed)} ({rows})"

    stop_process(record)
    stop_process(monitor)
    _check_recording(recording, scenario, CpuTimes.now().steal_since(cpu_before))


def light_robot(net: netns.Network, rdt_port: int, http_port: int, ros_port: int,
                wrench: tuple[float, ...] = (0.0,) * 6) -> None:
    """A sensor and a robot on the robot network without the PyBullet cell (`cotrans emulate-ft`,
    `cotrans emulate-robot`): for the tests about the network, not the control law. ``wrench``: the
    sensor's constant reading (N, N·m), which a bias zeroes."""
    ft = net.cotrans("robot", "emulate-ft", "--host", ROBOT, "--port", str(rdt_port), "--http-port", str(http_port),
                     "--wrench", *(str(w) for w in wrench))
    wait_line(ft, lambda x: "emulated Net F/T" in x, 30, "the emulated sensor")
    robot = net.cotrans("robot", "emulate-robot", "--host", ROBOT, "--port", str(ros_port))
    wait_line(robot, lambda x: "emulated Sawyer" in x, 30, "the emulated robot")


def _cli(*args: str) -> list[str]:
    return [sys.executable, "-m", "cotrans.cli", *args]


def _check_recording(path: Path, scenario, steal: float) -> None:
    """The truth recorded in the monitor's namespace: the push moved the tool, roll and pitch held
    (unless the host took more than ``HOST_STEAL_LIMIT`` of the CPU meanwhile: ``steal``)."""
    from mcap.reader import make_reader

    from controller.config import load_config

    truth = []
    with open(path, "rb") as f:
        for _, channel, message in make_reader(f).iter_messages(topics=["cotrans/sawyer/emulator/truth"]):
            truth.append(json.loads(message.data))
    grasped = [d for d in truth if d["grasped"]]
    assert len(grasped) > 50, "the hand never held the handle in the recording"
    x = [d["position"][0] for d in grasped]
    assert max(x) - min(x) > 0.1  # the 15 cm push moved the tool
    cfg = load_config(None, dict(scenario.controller))
    band = math.degrees(cfg.ts_s * cfg.level1.u_plus)  # eq. (20)'s chattering band
    roll = max(abs(math.degrees(math.remainder(d["rpy"][0] - math.pi, 2 * math.pi))) for d in grasped)
    pitch = max(abs(math.degrees(d["rpy"][1])) for d in grasped)
    if (roll > 1.0 + band or pitch > 1.0 + band) and steal > HOST_STEAL_LIMIT:
        pytest.xfail(f"the host took {steal:.0%} of this machine's CPU during the push; roll {roll:.2f}°, pitch {pitch:.2f}°")
    assert roll <= 1.0 + band and pitch <= 1.0 + band, (roll, pitch, f"host steal {steal:.1%}")


def _secure_configs(tmp: Path, uplink: str) -> dict[str, Path]:
    """The shipped secure router file for the cell PC and for the office, with this test's credentials
    file, and client files for the readers: every identity of deploy/zenoh/credentials.txt.example.
    ``uplink``: the office router's interface towards the cell, whose traffic (the cell router's) it lets
    through: its own ACL is for its own clients, which reach it on its loopback."""
    repo = Path(__file__).resolve().parents[2]
    creds = tmp / "credentials.txt"
    creds.write_text((repo / "deploy/zenoh/credentials.txt.example").read_text() + "router:change-me-router\n")
    router = (repo / "deploy/zenoh/router-secure.json5").read_text()
    router = router.replace('dictionary_file: "deploy/zenoh/credentials.txt"', f'dictionary_file: "{creds}"')
    assert str(creds) in router
    paths = {"cell_router": tmp / "router-cell.json5", "office_router": tmp / "router-office.json5"}
    paths["cell_router"].write_text(router)
    # The office router enforces the same ACL on its own clients and joins the cell's router as the
    # operator: what its clients may do there is at most what the operator may.
    office = router.replace('user: "router", password: "change-me-router"', 'user: "operator@sawyer", password: "change-me-operator@sawyer"')
    office = office.replace("    rules: [\n", "    rules: [\n      { id: \"from_the_cell\", permission: \"allow\", "
                            "flows: [\"ingress\", \"egress\"], messages: [\"put\", \"delete\", \"declare_subscriber\", "
                            "\"query\", \"reply\", \"declare_queryable\", \"liveliness_token\", \"liveliness_query\", "
                            "\"declare_liveliness_subscriber\"], key_exprs: [\"cotrans/**\"] },\n", 1)
    office = office.replace("    subjects: [\n", f"    subjects: [\n      {{ id: \"uplink\", interfaces: [\"{uplink}\"] }},\n", 1)
    office = office.replace("    policies: [\n", "    policies: [\n      { rules: [\"from_the_cell\"], subjects: [\"uplink\"] },\n", 1)
    assert 'id: "uplink"' in office and 'subjects: ["uplink"]' in office and 'id: "from_the_cell"' in office
    paths["office_router"].write_text(office)
    for user in ("bridge", "controller", "emulator", "operator"):
        paths[user] = repo / f"deploy/zenoh/client-{user}.json5"
    for user in ("monitor", "viewer"):
        paths[user] = tmp / f"client-{user}.json5"
        paths[user].write_text(json.dumps({"mode": "client", "scouting": {"multicast": {"enabled": False}},
                                           "transport": {"auth": {"usrpwd": {"user": user,
                                                                             "password": f"change-me-{user}"}}}}))
    return paths


def test_the_secure_profiles_acl_holds_across_the_two_routers(network, tmp_path: Path) -> None:
    net = network
    cfg = _secure_configs(tmp_path, uplink=f"{net.prefix}b2")  # the monitor's end of the cell–office link

    def client(role: str, endpoint: str) -> list[str]:
        return ["--set", f'zenoh.config_file="{cfg[role]}"', "--set", 'zenoh.mode="client"', "--set", "zenoh.listen=[]",
                "--set", f'zenoh.connect=["{endpoint}"]']

    router = net.cotrans("cell", "router", "--config", str(cfg["cell_router"]), "--listen", f"tcp/127.0.0.1:{ZENOH}",
                         "--listen", f"tcp/{CELL_R}:{ZENOH}", "--listen", f"tcp/{CELL_O}:{ZENOH}")
    wait_line(router, lambda x: "listening" in x, 30, "the cell's secure router")
    # The office router's clients reach it on its loopback; its office address carries only the uplink.
    office = net.cotrans("monitor", "router", "--config", str(cfg["office_router"]), "--listen", f"tcp/127.0.0.1:{ZENOH}",
                         "--connect", f"tcp/{CELL_O}:{ZENOH}")
    wait_line(office, lambda x: "listening" in x, 30, "the office's secure router")
    light_robot(net, 49152, 8080, 11311)
    plain = site()
    sets = [a for i, a in enumerate(plain) if not (a.startswith("zenoh.") or (a == "--set" and plain[i + 1].startswith("zenoh.")))]
    # The preflight with the bridge's identity: its rights under the ACL, no more; with a viewer's, not enough.
    for identity, ok in (("bridge", True), ("viewer", False)):
        out = net.run("cell", *_cli("doctor", "--json", "--sample-s", "0.5", *sets,
                                    *client(identity, f"tcp/127.0.0.1:{ZENOH}")), timeout_s=90)
        checks = {c["name"]: c for c in json.loads(out.stdout.strip().splitlines()[-1])["checks"]}
        assert checks["zenoh identity"]["ok"] is ok, checks["zenoh identity"]
        if ok:
            assert checks["zenoh identity"]["detail"].endswith("the bridge's rights, no more") and out.returncode == 0
        else:
            assert "do not get through" in checks["zenoh identity"]["detail"] and out.returncode == 1
    net.cotrans("cell", "daemon", *sets, *client("bridge", f"tcp/127.0.0.1:{ZENOH}"))
    net.cotrans("cell", "controller", *client("controller", f"tcp/127.0.0.1:{ZENOH}"))
    monitor = net.cotrans("monitor", "monitor", "--json", "--mode", "client", "--zenoh-config", str(cfg["monitor"]),
                          "--connect", f"tcp/127.0.0.1:{ZENOH}")
    # The controller's commands pass the cell router's ACL, and a reader behind the office router sees the cell.
    snapshot_with(monitor, lambda s: latest(s, "bridge/health").get("state") == "engaged"
                  and latest(s, "bridge/health")["commands"]["forwarded"] > 50, 120,
                  "the bridge to forward the controller's commands, seen from behind the office router")

    def reset(identity: str) -> tuple[int, dict]:
        out = net.run("monitor", *_cli("reset", "--json", "--timeout", "4", "--mode", "client", "--zenoh-config",
                                       str(cfg[identity]), "--connect", f"tcp/127.0.0.1:{ZENOH}"), timeout_s=60)
        return out.returncode, json.loads(out.stdout.strip().splitlines()[-1])

    rc, doc = reset("viewer")  # stopped by the office router's ACL: nobody answers
    assert rc == 2 and doc["replies"] == [] and len(doc["missing"]) == 2
    rc, doc = reset("monitor")
    assert rc == 2 and doc["replies"] == []
    rc, doc = reset("operator")  # through both routers, to both processes
    assert rc == 0, doc
    # Both answer and accept. Under load a light emulator's joint states can come 111 ms apart, and the
    # controller latches stale_joint_state (its limit is 100 ms): the operator's reset then clears it.
    assert sorted(r["source"] for r in doc["replies"] if r["ok"]) == ["bridge", "controller"], doc
    assert all(r["reason"] == "nothing was latched" or r["reason"].startswith("cleared ") for r in doc["replies"]), doc


def test_two_robots_on_one_zenoh_network_stay_apart_in_keys_commands_resets_and_monitors(network) -> None:
    net = network
    router = net.cotrans("cell", "router", "--listen", f"tcp/127.0.0.1:{ZENOH}", "--listen", f"tcp/{CELL_R}:{ZENOH}",
                         "--listen", f"tcp/{CELL_O}:{ZENOH}")
    wait_line(router, lambda x: "listening" in x, 30, "the cell's router")
    office = net.cotrans("monitor", "router", "--listen", f"tcp/{MON}:{ZENOH}", "--connect", f"tcp/{CELL_O}:{ZENOH}")
    wait_line(office, lambda x: "listening" in x, 30, "the monitor's router")
    # Two sensors and robots on the one robot network: "sawyer" and "sawyer2", each with its own bridge.
    light_robot(net, 49152, 8080, 11311)
    light_robot(net, 49153, 8081, 11312)

    net.cotrans("cell", "daemon", *site())
    second = site() + ["--set", 'robot_name="sawyer2"', "--set", "sensor.rdt_port=49153", "--set", "sensor.http_port=8081",
                       "--set", f"robot.master_uri=http://{ROBOT}:11312"]
    net.cotrans("cell", "daemon", *second)
    net.cotrans("cell", "controller", "--set", 'zenoh.mode="client"', "--set", "zenoh.listen=[]",
                "--set", f'zenoh.connect=["tcp/127.0.0.1:{ZENOH}"]')
    one = net.cotrans("monitor", "monitor", "--json", "--mode", "client", "--connect", f"tcp/{MON}:{ZENOH}")
    two = net.cotrans("monitor", "monitor", "--json", "--mode", "client", "--connect", f"tcp/{MON}:{ZENOH}",
                      "--robot", "sawyer2")

    snap1 = snapshot_with(one, lambda s: latest(s, "bridge/health").get("state") == "engaged"
                          and latest(s, "bridge/health")["commands"]["forwarded"] > 50, 120,
                          "robot 1's bridge to forward its controller's commands")
    snap2 = snapshot_with(two, lambda s: "cotrans/sawyer2/bridge/health" in s and "cotrans/sawyer2/ft/wrench" in s,
                          60, "robot 2's bridge to report")
    assert all(k.startswith("cotrans/sawyer/") for k in snap1), sorted(snap1)
    assert all(k.startswith("cotrans/sawyer2/") for k in snap2), sorted(snap2)
    health2 = snap2["cotrans/sawyer2/bridge/health"]["latest"]
    # Robot 1's controller commands robot 1 only: robot 2's bridge forwarded nothing and still waits
    # for a controller of its own.
    assert health2["commands"]["forwarded"] == 0 and health2["state"] == "idle"
    assert health2["waiting"] == "the controller's liveliness token has not appeared yet"
    out = net.run("monitor", *_cli("reset", "--json", "--robot", "sawyer2", "--timeout", "4", "--mode", "client",
                                   "--connect", f"tcp/{MON}:{ZENOH}"), timeout_s=60)
    doc = json.loads(out.stdout.strip().splitlines()[-1])
    assert [r["source"] for r in doc["replies"]] == ["bridge"]  # robot 2's bridge; robot 1's processes did not answer
    assert out.returncode == 2 and len(doc["missing"]) == 1 and "cotrans/sawyer2/controller/reset" in doc["missing"][0]


# --- two robots behind one secure router, per-robot identities ------------------------------------------

ROBOT_B = "sawyer2"
PROBE = Path(__file__).resolve().parents[1] / "support" / "zenoh_probe.py"


def _acl(*args: str) -> str:
    """What `cotrans acl <args>` prints (it needs no network)."""
    out = subprocess.run([*_cli("acl", *args)], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    return out.stdout


def _per_robot_configs(tmp: Path, robots: tuple[str, ...]) -> dict:
    """The router file `cotrans acl` generates for ``robots``, its credentials, a client file per
    identity (``cfg[role, robot]``) and one for a site monitor (``cfg["monitor"]``)."""
    names = [x for r in robots for x in ("--robot", r)]
    creds = tmp / "credentials.txt"
    creds.write_text(_acl(*names, "--credentials") + "router:change-me-router\n")
    cfg: dict = {"router": tmp / "router-secure.json5"}
    cfg["router"].write_text(_acl(*names, "--dictionary-file", str(creds)))
    for robot in robots:
        for role in ("bridge", "controller", "operator"):
            cfg[role, robot] = tmp / f"client-{role}-{robot}.json5"
            cfg[role, robot].write_text(_acl("--robot", robot, "--client", role, "--listen", f"tcp/127.0.0.1:{ZENOH}"))
    cfg["monitor"] = tmp / "client-monitor.json5"
    cfg["monitor"].write_text(json.dumps({"mode": "client", "scouting": {"multicast": {"enabled": False}},
                                          "transport": {"auth": {"usrpwd": {"user": "monitor",
                                                                            "password": "change-me-monitor"}}}}))
    return cfg


def test_two_robots_behind_one_secure_router_each_robots_identities_reach_only_its_own_keys(network, tmp_path) -> None:
    net = network
    cfg = _per_robot_configs(tmp_path, ("sawyer", ROBOT_B))
    local = f"tcp/127.0.0.1:{ZENOH}"

    def client(role: str, robot: str) -> list[str]:
        return ["--set", f'zenoh.config_file="{cfg[role, robot]}"', "--set", 'zenoh.mode="client"',
                "--set", "zenoh.listen=[]", "--set", f'zenoh.connect=["{local}"]']

    def probe(role: str, robot: str, *args: str) -> dict:
        out = net.run("cell", sys.executable, str(PROBE), "--config", str(cfg[role, robot]), "--connect", local, *args)
        assert out.returncode == 0, out.stderr[-1500:]
        return json.loads(out.stdout.strip().splitlines()[-1])

    def reset(role: str, robot: str, target: str) -> tuple[int, dict]:
        out = net.run("cell", *_cli("reset", "--json", "--robot", target, "--timeout", "3", "--mode", "client",
                                    "--zenoh-config", str(cfg[role, robot]), "--connect", local), timeout_s=60)
        return out.returncode, json.loads(out.stdout.strip().splitlines()[-1])

    def of(snap: dict, robot: str, key: str) -> dict:
        return snap.get(f"cotrans/{robot}/{key}", {}).get("latest") or {}

    router = net.cotrans("cell", "router", "--config", str(cfg["router"]), "--listen", local,
                         "--listen", f"tcp/{CELL_R}:{ZENOH}")
    wait_line(router, lambda x: "listening" in x, 30, "the site's secure router")
    light_robot(net, 49152, 8080, 11311)
    light_robot(net, 49153, 8081, 11312, wrench=(3.0, 0.0, 0.0, 0.0, 0.0, 0.0))  # robot B's sensor under 3 N
    plain = site()
    sets = [a for i, a in enumerate(plain) if not (a.startswith("zenoh.") or (a == "--set" and plain[i + 1].startswith("zenoh.")))]
    second = sets + ["--set", f'robot_name="{ROBOT_B}"', "--set", "sensor.rdt_port=49153", "--set", "sensor.http_port=8081",
                     "--set", f"robot.master_uri=http://{ROBOT}:11312"]
    net.cotrans("cell", "daemon", *second, *client("bridge", ROBOT_B))
    two = net.cotrans("cell", "monitor", "--json", "--mode", "client", "--zenoh-config", str(cfg["monitor"]),
                      "--connect", local, "--robot", ROBOT_B)
    snapshot_with(two, lambda s: of(s, ROBOT_B, "bridge/health").get("state") == "idle"
                  and abs(of(s, ROBOT_B, "ft/wrench")["force"][0] - 3.0) < 0.3, 60, "robot B's bridge to report")

    # The preflight of robot A, before its daemon takes its sensor: A's bridge identity passes and has
    # tried robot B's keys; B's bridge identity in A's settings (the wrong file) fails, naming B's keys.
    for role_of, ok in (("sawyer", True), (ROBOT_B, False)):
        out = net.run("cell", *_cli("doctor", "--json", "--sample-s", "0.5", *sets, *client("bridge", role_of)), timeout_s=90)
        checks = {c["name"]: c for c in json.loads(out.stdout.strip().splitlines()[-1])["checks"]}
        apart = checks["zenoh other robots"]
        if ok:
            assert out.returncode == 0 and apart["ok"] and f"other robots: {ROBOT_B};" in apart["detail"], checks
        else:
            assert out.returncode == 1 and not apart["ok"] and not checks["zenoh identity"]["ok"], apart
            assert f"robot {ROBOT_B}'s ft, robot, bridge (cotrans/{ROBOT_B}/…)" in apart["detail"], apart
            assert f"cotrans acl --robot sawyer --robot {ROBOT_B}" in apart["fix"]

    net.cotrans("cell", "daemon", *sets, *client("bridge", "sawyer"))
    net.cotrans("cell", "controller", *client("controller", "sawyer"))
    one = net.cotrans("cell", "monitor", "--json", "--mode", "client", "--zenoh-config", str(cfg["monitor"]),
                      "--connect", local)
    engaged = snapshot_with(one, lambda s: of(s, "sawyer", "bridge/health").get("state") == "engaged"
                            and of(s, "sawyer", "bridge/health")["commands"]["forwarded"] > 50, 120,
                            "robot A's bridge to forward its controller's commands under the per-robot ACL")
    forwarded = of(engaged, "sawyer", "bridge/health")["commands"]["forwarded"]

    # Robot A's controller identity commands robot B (the exact key and a wildcard the per-cell rules let
    # through), asks B's bias and B's reset; A's operator asks B's reset and bias. Nothing answers.
    assert probe("controller", "sawyer", "put", f"cotrans/{ROBOT_B}/cmd/joint_velocity", "cotrans/*/cmd/joint_velocity",
                 "--seconds", "1.5")["puts"] > 100
    for role in ("controller", "operator"):
        replies = probe(role, "sawyer", "query", f"cotrans/{ROBOT_B}/ft/bias", f"cotrans/{ROBOT_B}/bridge/reset")["replies"]
        assert all(r == [] for r in replies.values()), (role, replies)
    rc, doc = reset("operator", "sawyer", ROBOT_B)
    assert rc == 2 and doc["replies"] == [], doc
    # Robot B's bridge never received a command (not one decoded, not one bad), its sensor was not biased,
    # and the site monitor, which receives whatever the router lets in, never saw a command for B.
    time.sleep(1.0)
    snap = snapshot_with(two, lambda s: of(s, ROBOT_B, "bridge/health").get("state") is not None, 10, "B's health",
                         fresh=True)
    health = of(snap, ROBOT_B, "bridge/health")
    assert health["commands"]["bad"] == 0 and health["commands"]["forwarded"] == 0, health["commands"]
    assert health["watchdogs"]["command_age_s"] is None and health["state"] == "idle", health
    assert abs(of(snap, ROBOT_B, "ft/wrench")["force"][0] - 3.0) < 0.3, "robot A's identity biased robot B's sensor"
    assert not any("/cmd/" in line for line in two.output_lines), "a command for robot B got past the router"
    rc, doc = reset("operator", "sawyer", "sawyer")  # A's operator still resets A
    assert rc == 0 and sorted(r["source"] for r in doc["replies"]) == ["bridge", "controller"], doc

    # The same requests from robot B's own identities pass: the ACL, not the links, stopped A's.
    assert probe("controller", ROBOT_B, "put", f"cotrans/{ROBOT_B}/cmd/joint_velocity", "--seconds", "0.3")["puts"] > 10
    snapshot_with(two, lambda s: of(s, ROBOT_B, "bridge/health")["commands"]["bad"] > 0
                  and of(s, ROBOT_B, "bridge/health")["watchdogs"]["command_age_s"] is not None
                  and f"cotrans/{ROBOT_B}/cmd/joint_velocity" in s, 10, "B's controller identity to reach B's bridge",
                  fresh=True)
    replies = probe("controller", ROBOT_B, "query", f"cotrans/{ROBOT_B}/ft/bias")["replies"]
    assert [json.loads(r) for r in replies[f"cotrans/{ROBOT_B}/ft/bias"]] == [{"biased": True}]
    snapshot_with(two, lambda s: abs(of(s, ROBOT_B, "ft/wrench")["force"][0]) < 0.3, 10, "B's own bias to zero its sensor",
                  fresh=True)
    rc, doc = reset("operator", ROBOT_B, ROBOT_B)  # B has no controller: only its bridge answers
    assert rc == 2 and [r["source"] for r in doc["replies"]] == ["bridge"], doc
    # Robot A went on being commanded by its own controller throughout.
    snapshot_with(one, lambda s: of(s, "sawyer", "bridge/health")["commands"]["forwarded"] > forwarded, 10,
                  "robot A's bridge to go on forwarding its controller's commands", fresh=True)
