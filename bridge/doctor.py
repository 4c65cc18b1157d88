"""`cotrans doctor`: a preflight of the robot network, with the daemon's own settings.

Each check says ✓ or ✗, what it saw, and for a ✗ one line on how to fix it. The checks talk to the
real peers with the drivers the daemon uses (the Net F/T's web page and RDT, the robot's ROS master
and node, Zenoh), and change nothing on them: no bias, no enable, no command; the only thing sent to
the robot is the command timeout the daemon would set at start anyway. Run it before the daemon:
the Net F/T streams to one client at a time.

Through a router, the daemon's identity is probed with puts seen (or not) by a second session of the
same identity: it must get through on its robot's bridge keys, and not on another role's, nor under
any other robot's keys (every robot with a live process on the router, and a name no site uses, which
only a rule on ``cotrans/*/…`` lets through): a right across robots is a failure, named.
"""

from __future__ import annotations

import asyncio
import socket
import statistics
import time
from dataclasses import asdict, dataclass

import zenoh

from bridge.site_config import SiteConfig
from contract.addresses import endpoint_host
from contract.zenoh_acl import ROLES, put_groups
from contract.zenoh_io import ZenohConfig, open_session
from drivers.ati_netft.calibration import Calibration, fetch_calibration
from drivers.ati_netft.client import NetFTClient, StreamSettings
from drivers.ati_netft.errors import NetFTError
from drivers.intera_udp.errors import InteraError
from drivers.intera_udp.sawyer import ArmState, SawyerLink

MAX_CLOCK_OFFSET_S = 0.05
"""Largest robot-stamp offset from this machine's clock that passes (s): the staleness watchdogs
count in 0.1 s, and a stamp off by more makes the controller's latency figures wrong."""


@dataclass(frozen=True)
class Check:
    """One line of the checklist."""

    name: str
    ok: bool
    detail: str
    """What was seen, with the numbers."""
    fix: str | None = None
    """For a ✗: how to fix it, in one line."""


def render(checks: list[Check]) -> str:
    """The checklist as text: ✓ or ✗, the name, what was seen, and the fix under each ✗."""
    lines = []
    for c in checks:
        lines.append(f"{'✓' if c.ok else '✗'} {c.name}: {c.detail}")
        if not c.ok and c.fix:
            lines.append(f"    fix: {c.fix}")
    return "\n".join(lines)


def as_json(checks: list[Check]) -> dict:
    """``{"ok": bool, "checks": [{"name", "ok", "detail", "fix"}]}``."""
    return {"ok": all(c.ok for c in checks), "checks": [asdict(c) for c in checks]}


# --- the sensor -------------------------------------------------------------------------------------


async def sensor_checks(cfg: SiteConfig, sample_s: float) -> list[Check]:
    s = cfg.sensor
    out: list[Check] = []
    url = f"http://{s.host}:{s.http_port}/netftapi2.xml"
    cal: Calibration | None = None
    if s.counts_per_force > 0:
        cal = Calibration(s.counts_per_force, s.counts_per_torque, s.force_unit, s.torque_unit)
        out.append(Check("sensor web page", True, f"not needed: the site gives the calibration ({s.force_unit}, "
                                                  f"{s.torque_unit}, {s.counts_per_force:g}/{s.counts_per_torque:g} counts)"))
    else:
        try:
            cal = await asyncio.to_thread(fetch_calibration, s.host, s.http_port)
            out.append(Check("sensor web page", True, f"{url} answers"))
        except NetFTError as exc:
            out.append(Check("sensor web page", False, str(exc),
                             f"check sensor.host ({s.host}) and sensor.http_port ({s.http_port}), or give "
                             "sensor.counts_per_force/counts_per_torque and the units"))
    if cal is not None:
        sane = 1.0 <= cal.counts_per_force <= 1e8 and 1.0 <= cal.counts_per_torque <= 1e8
        out.append(Check("sensor calibration", sane,
                         f"{cal.counts_per_force:g} counts per {cal.force_unit}, {cal.counts_per_torque:g} per "
                         f"{cal.torque_unit} (from {cal.source})",
                         None if sane else "counts per unit outside 1–1e8: check the box's calibration on its web page"))
        if cal.rdt_rate_hz is not None:
            ok = 1 <= cal.rdt_rate_hz <= 7000
            out.append(Check("sensor RDT rate", ok, f"the box streams at {cal.rdt_rate_hz} Hz",
                             None if ok else "set the RDT output rate (1–7000 Hz) on the box's web page"))
    if cal is None:
        out.append(Check("sensor stream", False, "not tried: no calibration", "fix the web page first"))
        return out
    try:
        async with NetFTClient(s.host, s.rdt_port, calibration=cal,
                               stream=StreamSettings(bind_host=s.bind_host or None, buffered=s.buffered)) as ft:
            await asyncio.sleep(sample_s)
            st, latest = ft.stats, ft.latest
    except NetFTError as exc:
        out.append(Check("sensor stream", False, str(exc),
                         f"check sensor.rdt_port ({s.rdt_port}), that RDT is enabled, and the firewall for UDP replies"))
        return out
    status = 0 if latest is None else latest.status
    ok = st.good > 0 and status == 0 and st.lost <= 0.01 * max(st.good, 1)
    fix = None
    if status:
        fix = f"the status word is 0x{status:08x}: see the Net F/T manual's status table (a gauge saturated, a fault)"
    elif st.lost > 0.01 * max(st.good, 1):
        fix = "over 1 % of the records lost: check the cable, the switch, and what else runs on this link"
    out.append(Check("sensor stream", ok, f"{st.good} records in {sample_s:g} s ({st.rate_hz:.0f} Hz), "
                                          f"{st.lost} lost, {st.bad_datagrams} bad datagrams, status 0x{status:08x}", fix))
    return out


# --- the robot --------------------------------------------------------------------------------------


def _is_local(host: str) -> tuple[bool, str]:
    """Whether ``host`` names an address of this machine (a UDP socket can bind it), and why not."""
    try:
        infos = socket.getaddrinfo(host, None, type=socket.SOCK_DGRAM)
    except socket.gaierror as exc:
        return False, f"{host!r} does not resolve ({exc})"
    for family, kind, proto, _, addr in infos:
        try:
            with socket.socket(family, kind, proto) as sock:
                sock.bind((addr[0], 0))
            return True, f"{host} ({addr[0]}) is an address of this machine"
        except OSError:
            continue
    return False, f"{host} is not an address of this machine"


async def robot_checks(cfg: SiteConfig, sample_s: float) -> list[Check]:
    r = cfg.robot
    out: list[Check] = []
    local, why = _is_local(r.advertise_host)
    ros_ip = ("set robot.advertise_host to this PC's address on the robot network (ROS_IP): the robot's node "
              "connects back to it for every topic")
    out.append(Check("advertise_host is this machine's", local, why, None if local else ros_ip))
    offsets: list[float] = []

    def on_arm(arm: ArmState) -> None:
        offsets.append(time.time() - arm.stamp)

    link = SawyerLink(r.master_uri, r.advertise_host, node_name="/cotrans_doctor", prefer_udp=r.prefer_udp,
                      on_arm=on_arm, bind_host=r.bind_host or None)
    try:
        await link.start()
    except (InteraError, OSError) as exc:  # the master, or our own servers that could not bind
        await link.close()
        if isinstance(exc, InteraError):
            out.append(Check("robot master", False, str(exc), "check robot.master_uri and that the robot is on"))
        else:
            out.append(Check("robot master", False, f"this node could not start: {exc}", ros_ip))
        return out
    try:
        try:
            publishers = await link.published_topics()
            out.append(Check("robot master", True, f"{r.master_uri} answers getSystemState "
                                                   f"({len(publishers)} published topics)"))
        except InteraError as exc:
            out.append(Check("robot master", False, str(exc), "check robot.master_uri and that the robot is on"))
            return out
        for topic in ("/robot/state", "/robot/joint_states"):
            nodes = publishers.get(topic, [])
            out.append(Check(f"publisher of {topic}", bool(nodes),
                             f"{', '.join(nodes)}" if nodes else "the master lists none",
                             None if nodes else "is the robot's Intera node up? (restart the robot's software)"))
        await link.set_command_timeout(r.command_timeout_s)
        connected = await link.command_ready(3.0)
        port = link.tcp_port
        out.append(Check("the robot connects back", connected,
                         f"the robot's node connected to our TCPROS server at {r.advertise_host}:{port}" if connected
                         else f"no connection from the robot's node to {r.advertise_host}:{port} within 3 s",
                         None if connected else f"the robot cannot reach {r.advertise_host} (the ROS_IP failure): "
                                                f"{ros_ip}; and open TCP to this PC from the robot"))
        await asyncio.sleep(sample_s)
        js = link.joint_state_stats
        rate = link.joint_state_rate_hz or js.received / sample_s
        want = "UDPROS" if r.prefer_udp else "TCPROS"
        ok = js.received > 0 and rate >= 0.8 * r.joint_state_rate_hz
        out.append(Check("joint states", ok, f"{js.received} in {sample_s:g} s ({rate:.0f} Hz) over "
                                             f"{js.transport or 'nothing'}, {js.gaps} gaps" +
                         ("" if js.transport in ("", want) else f" (asked for {want})"),
                         None if ok else f"the site asks {r.joint_state_rate_hz} Hz (the daemon sets it at start); "
                                         "check the robot's network, and UDP to this PC for UDPROS"))
        if offsets:
            offset = statistics.median(offsets)
            ok = abs(offset) <= MAX_CLOCK_OFFSET_S
            out.append(Check("robot clock", ok, f"its stamps are {offset * 1e3:+.1f} ms from this machine's clock "
                                                f"(median of {len(offsets)})",
                             None if ok else "synchronise the robot and this PC (chrony or NTP on both)"))
        else:
            out.append(Check("robot clock", False, "no joint states to compare stamps with", "fix the joint states first"))
        listening = link.robot_takes_command_timeout
        sane = 0.02 <= r.command_timeout_s <= 1.0
        out.append(Check("command timeout", listening and sane,
                         f"robot.command_timeout_s = {r.command_timeout_s:g} s; the robot "
                         f"{'subscribes to' if listening else 'does not subscribe to'} its joint_command_timeout",
                         None if listening and sane else
                         ("set robot.command_timeout_s between 0.02 and 1 s" if not sane
                          else "the robot's node does not listen for the timeout: check the Intera version")))
    finally:
        await link.close()
    return out


# --- Zenoh ------------------------------------------------------------------------------------------


def _free_to_listen(endpoint: str) -> bool | None:
    """True if a TCP listener could bind ``endpoint`` now, False if the port is taken, None if not TCP."""
    host = endpoint_host(endpoint)
    if not endpoint.startswith("tcp/") or host is None:
        return None
    port = int(endpoint.split("#", 1)[0].rsplit(":", 1)[1])
    try:
        with socket.socket(socket.AF_INET6 if ":" in host.strip("[]") else socket.AF_INET) as sock:
            sock.bind((host.strip("[]"), port))
        return True
    except OSError:
        return False


def _reachable(endpoints: tuple[str, ...], config_file: str) -> tuple[bool, str]:
    try:
        session = open_session(ZenohConfig(mode="client", listen=(), connect=endpoints, config_file=config_file))
    except zenoh.ZError as exc:  # a client that finds no router does not open at all
        return False, f"nobody answers on {', '.join(endpoints)} ({str(exc).split(' at ')[0]})"
    try:
        deadline = time.monotonic() + 3.0
        while time.monotonic() < deadline:
            found = list(session.info.routers_zid()) + list(session.info.peers_zid())
            if found:
                return True, f"{len(found)} Zenoh node(s) answer on {', '.join(endpoints)}"
            time.sleep(0.05)
        return False, f"nobody answers on {', '.join(endpoints)} within 3 s"
    finally:
        session.close()


def zenoh_checks(cfg: SiteConfig) -> list[Check]:
    z = cfg.zenoh
    out: list[Check] = []
    for endpoint in z.listen:
        free = _free_to_listen(endpoint)
        if free is None:
            continue
        if free:
            out.append(Check(f"zenoh listen {endpoint}", True, "free: the daemon can listen there"))
        else:
            ok, detail = _reachable((endpoint,), z.config_file)
            out.append(Check(f"zenoh listen {endpoint}", ok, f"taken; {detail}" + (" (the daemon already runs?)" if ok else ""),
                             None if ok else "something else holds this port: pick another in zenoh.listen"))
    if z.connect:
        ok, detail = _reachable(tuple(z.connect), z.config_file)
        out.append(Check("zenoh router", ok, detail,
                         None if ok else "start the router (`cotrans router --listen …`) or fix zenoh.connect"))
        if ok and z.mode == "client":
            out.extend(_zenoh_rights(cfg))
    if not out:
        out.append(Check("zenoh", False, "zenoh.listen and zenoh.connect name nothing to check",
                         "name the daemon's listener or the router it connects to"))
    return out


BRIDGE_MAY = put_groups("bridge")
"""Key groups the bridge's identity puts on (its outputs) under the secure profile."""
BRIDGE_MAY_NOT = tuple(g for role in ROLES if role != "bridge" for g in put_groups(role))
"""Key groups of other roles: a bridge identity that can put there can forge them."""
GROUPS = (*BRIDGE_MAY, *BRIDGE_MAY_NOT)
PROBE_ROBOT = "doctor_probe"
"""A robot name no site uses: a put under it gets through only a rule that matches any robot (``cotrans/*/…``)."""


def _other_robots(session: zenoh.Session, robot: str) -> list[str]:
    """The other robots with a live process on this router (their ``cotrans/<robot>/alive/*`` tokens)."""
    names: set[str] = set()
    for reply in session.liveliness().get("cotrans/*/alive/*", timeout=1.0):
        if reply.ok is not None:
            names.add(str(reply.ok.key_expr).split("/")[1])
    return sorted(names - {robot})


def _probe_puts(cfg: SiteConfig) -> tuple[set[tuple[str, str]], list[str]] | Check:
    """Which probe puts of this identity get through the router: a put under each key group
    (``cotrans/<robot>/<group>/doctor_probe``, which no process of a cell subscribes to by name) of this
    robot, of every other robot with a live process on the router and of :data:`PROBE_ROBOT`, seen or
    not by a second session of the same identity. Returns the (robot, group) pairs seen and the other
    robots found, or a failed check when no session opens."""
    z = cfg.zenoh
    base = ZenohConfig(mode="client", listen=(), connect=tuple(z.connect), config_file=z.config_file)
    seen: set[tuple[str, str]] = set()
    try:
        observer, prober = open_session(base), open_session(base)
    except zenoh.ZError as exc:
        return Check("zenoh identity", False, f"could not open a session: {str(exc).split(' at ')[0]}",
                     "check zenoh.config_file's credentials")
    try:
        others = _other_robots(observer, cfg.robot_name)
        # Only the probes: the cell's own processes may be putting on these groups meanwhile.
        sub = observer.declare_subscriber("cotrans/*/*/doctor_probe",
                                          lambda s: seen.add(tuple(str(s.key_expr).split("/")[1:3])))  # type: ignore[arg-type]
        time.sleep(0.3)  # the subscription reaches the router
        for _ in range(3):
            for robot in (cfg.robot_name, *others, PROBE_ROBOT):
                for group in GROUPS:
                    prober.put(f"cotrans/{robot}/{group}/doctor_probe", b'{"doctor": "probe"}')
            time.sleep(0.2)
        sub.undeclare()
    finally:
        prober.close()
        observer.close()
    return seen, others


def _bridge_permissions(cfg: SiteConfig, seen: set[tuple[str, str]]) -> Check:
    """Whether this identity may put on its robot's bridge keys and on no other role's (:func:`_probe_puts`)."""
    mine = {g for r, g in seen if r == cfg.robot_name}
    missing = [g for g in BRIDGE_MAY if g not in mine]
    extra = [g for g in BRIDGE_MAY_NOT if g in mine]
    if missing:
        return Check("zenoh identity", False, f"this identity's puts on {', '.join(missing)}/** do not get through",
                     "give the daemon its robot's bridge credentials (zenoh.config_file = deploy/zenoh/client-bridge.json5, "
                     "or `cotrans acl --robot <robot_name> --client bridge`) and check the router's ACL")
    if len(extra) == len(BRIDGE_MAY_NOT):
        return Check("zenoh identity", True, "no ACL on this router: any identity may put on any key "
                                             "(fine on one host; across hosts use deploy/zenoh/router-secure.json5)")
    if extra:
        return Check("zenoh identity", False, f"this identity may also put on {', '.join(extra)}/**, another role's keys",
                     "the router's ACL is too open for the bridge: compare it with deploy/zenoh/router-secure.json5")
    return Check("zenoh identity", True, f"puts on {', '.join(BRIDGE_MAY)} get through, and on "
                                         f"{', '.join(BRIDGE_MAY_NOT)} do not: the bridge's rights, no more")


def _robots_apart(cfg: SiteConfig, seen: set[tuple[str, str]], others: list[str]) -> Check:
    """Whether this identity cannot put under another robot's keys (:func:`_probe_puts`): a right across
    robots is a failure, named by robot and key group."""
    name, robot = "zenoh other robots", cfg.robot_name
    regenerate = ("generate the router's ACL per robot: `cotrans acl --robot " + " --robot ".join([robot, *others]) +
                  " > router-secure.json5`, and give each robot's processes its own identities")
    if seen >= {(r, g) for r in (robot, *others, PROBE_ROBOT) for g in GROUPS}:  # no ACL: every probe got through
        if others:
            return Check(name, False, f"{', '.join(others)} share this router, which has no ACL: this process (and any "
                                      "other) may command them", regenerate)
        return Check(name, True, "no other robot on this router (no ACL: one that joins would be open to anyone)")
    across = {r: [g for g in GROUPS if (r, g) in seen] for r in sorted({r for r, _ in seen} - {robot})}
    if across:
        rights = "; ".join(f"{'any robot' if r == PROBE_ROBOT else 'robot ' + r}'s {', '.join(gs)} "
                           f"(cotrans/{'*' if r == PROBE_ROBOT else r}/…)" for r, gs in across.items())
        return Check(name, False, f"this identity of {robot} may put under another robot's keys: {rights}", regenerate)
    tried = ", ".join(others) if others else "none has a live process here"
    return Check(name, True, f"puts under another robot's keys do not get through (other robots: {tried}; "
                             "and a name no site uses)")


def _zenoh_rights(cfg: SiteConfig) -> list[Check]:
    """The identity's rights through the router: on its robot's keys, and on every other robot's."""
    probed = _probe_puts(cfg)
    if isinstance(probed, Check):
        return [probed]
    seen, others = probed
    return [_bridge_permissions(cfg, seen), _robots_apart(cfg, seen, others)]


async def run_checks(cfg: SiteConfig, sample_s: float = 2.0) -> list[Check]:
    """Every check, the sensor's and the robot's at the same time."""
    sensor, robot = await asyncio.gather(sensor_checks(cfg, sample_s), robot_checks(cfg, sample_s))
    return [*sensor, *robot, *await asyncio.to_thread(zenoh_checks, cfg)]
