"""Every listener binds configured interfaces only, loopback by default.

The emulator, the bridge daemon and the controller run as processes with their default bind settings
on loopback; the kernel's socket tables (``/proc/<pid>/net/{tcp,tcp6,udp,udp6}``), matched to the
socket inodes in ``/proc/<pid>/fd``, list every listening TCP socket and every bound UDP socket each
process holds, and each must be on 127.0.0.0/8 (or ::1): none on 0.0.0.0 or ::. The typed config
refuses wildcard bind addresses before anything starts.
"""

from __future__ import annotations

import ipaddress
import json
import os
import socket
import sys
from dataclasses import dataclass
from pathlib import Path
from urllib.parse import urlsplit

import pytest

from bridge.site_config import RobotConfig, SensorConfig, SiteConfig
from contract.addresses import endpoint_host, is_wildcard
from contract.errors import ConfigError
from contract.settings import load_toml
from contract.zenoh_io import Keys, ZenohConfig, open_session
from sim_backend.devices.emulator import EmulatorSettings
from sim_backend.experiments.launch import cli_process, free_port, start_emulator, stop_process
from tests.support.waiting import wait_for

pytestmark = [pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads Linux's /proc socket tables"),
              pytest.mark.usefixtures("compiled_law")]  # starts the bridge and the controller as processes

TCP_LISTEN = "0A"
"""The LISTEN state in /proc/net/tcp."""


@dataclass(frozen=True)
class BoundSocket:
    """One socket a process holds that others can send to: a listening TCP socket or a bound UDP socket."""

    table: str
    """The /proc/net table it was found in: tcp, tcp6, udp or udp6."""
    address: ipaddress.IPv4Address | ipaddress.IPv6Address
    """Its local address."""
    port: int
    """Its local port."""
    remote: tuple[ipaddress.IPv4Address | ipaddress.IPv6Address, int]
    """The peer a connected UDP socket is limited to (0.0.0.0 or :: and port 0 when it is not connected)."""

    @property
    def on_loopback(self) -> bool:
        """Reachable from this host only (127.0.0.0/8, ::1 or an IPv4-mapped loopback address)."""
        mapped = getattr(self.address, "ipv4_mapped", None)
        return self.address.is_loopback or (mapped is not None and mapped.is_loopback)

    def __str__(self) -> str:
        return f"{self.table} {self.address}:{self.port}"


def _proc_address(field: str) -> tuple[ipaddress.IPv4Address | ipaddress.IPv6Address, int]:
    """``0100007F:1F90`` → (127.0.0.1, 8080): /proc prints each 32-bit word of the address in host order."""
    hex_address, hex_port = field.split(":")
    words = [bytes.fromhex(hex_address[i:i + 8]) for i in range(0, len(hex_address), 8)]
    if sys.byteorder == "little":
        words = [w[::-1] for w in words]
    return ipaddress.ip_address(b"".join(words)), int(hex_port, 16)


def socket_inodes(pid: int) -> set[int]:
    """Inodes of the sockets among ``pid``'s open file descriptors."""
    inodes = set()
    fd_dir = Path(f"/proc/{pid}/fd")
    for fd in fd_dir.iterdir():
        try:
            target = os.readlink(fd)
        except OSError:  # closed while we looked
            continue
        if target.startswith("socket:["):
            inodes.add(int(target[len("socket:["):-1]))
    return inodes


def bound_sockets(pid: int) -> list[BoundSocket]:
    """Every listening TCP socket and every bound UDP socket (IPv4 and IPv6) that ``pid`` owns.

    The tables under /proc/<pid>/net list the whole network namespace; a socket is the process's when
    its inode is one of the process's file descriptors."""
    mine = socket_inodes(pid)
    found = []
    for table in ("tcp", "tcp6", "udp", "udp6"):
        path = Path(f"/proc/{pid}/net/{table}")
        if not path.exists():  # no IPv6 in this kernel
            continue
        for line in path.read_text().splitlines()[1:]:
            cols = line.split()
            local, remote, state, inode = cols[1], cols[2], cols[3], int(cols[9])
            if inode not in mine:
                continue
            if table.startswith("tcp") and state != TCP_LISTEN:
                continue  # a connection, not a listener
            address, port = _proc_address(local)
            if port == 0:
                continue  # not bound yet
            found.append(BoundSocket(table, address, port, _proc_address(remote)))
    return found


def assert_loopback_only(name: str, sockets: list[BoundSocket]) -> None:
    exposed = [str(s) for s in sockets if not s.on_loopback]
    assert not exposed, (f"{name} listens beyond this host on {exposed}; bind it to a configured interface "
                         "(loopback by default)")


# --- the survey itself ------------------------------------------------------------------------------


def test_the_socket_survey_finds_loopback_and_wildcard_listeners_of_a_process() -> None:
    """The check below is only as good as this: it must see a wildcard listener when there is one."""
    with socket.socket() as lo_tcp, socket.socket() as any_tcp, \
            socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as any_udp:
        lo_tcp.bind(("127.0.0.1", 0))
        lo_tcp.listen()
        any_tcp.bind(("0.0.0.0", 0))
        any_tcp.listen()
        any_udp.bind(("0.0.0.0", 0))
        found = {(s.table, s.port): s for s in bound_sockets(os.getpid())}
        lo = found[("tcp", lo_tcp.getsockname()[1])]
        assert lo.on_loopback and str(lo.address) == "127.0.0.1"
        assert not found[("tcp", any_tcp.getsockname()[1])].on_loopback
        assert not found[("udp", any_udp.getsockname()[1])].on_loopback
        if socket.has_ipv6:
            with socket.socket(socket.AF_INET6, socket.SOCK_DGRAM) as any6:
                try:
                    any6.bind(("::", 0))
                except OSError:
                    return  # IPv6 disabled on this host
                found6 = {(s.table, s.port): s for s in bound_sockets(os.getpid())}
                assert not found6[("udp6", any6.getsockname()[1])].on_loopback


# --- the processes ----------------------------------------------------------------------------------


@dataclass
class RunningCell:
    emulator: object
    daemon: object
    controller: object
    zenoh_port: int
    rdt_port: int
    http_port: int
    master_port: int


class HealthWatch:
    """This test's own Zenoh session on the daemon's endpoint, keeping the latest ``…/bridge/health``."""

    def __init__(self, endpoint: str, procs: list) -> None:
        self.procs = procs
        self.latest: dict | None = None
        self.session = open_session(ZenohConfig(listen=("tcp/127.0.0.1:0",), connect=(endpoint,)))
        self.sub = self.session.declare_subscriber(Keys().health, self._on_health)

    def _on_health(self, sample) -> None:
        self.latest = json.loads(sample.payload.to_string())

    def fresh(self, need_controller: bool) -> bool:
        """The daemon streams the wrench and joint states (and sees the controller, if asked)."""
        for p in self.procs:
            if p.poll() is not None:
                raise AssertionError(f"a process exited early: {''.join(p.output_lines)[-2000:]}")
        if self.latest is None:
            return False
        w = self.latest["watchdogs"]
        return w["wrench_age_s"] < 0.5 and w["joint_state_age_s"] < 0.5 and (w["controller_alive"] or not need_controller)

    def close(self) -> None:
        self.sub.undeclare()
        self.session.close()


def start_emulator_and_daemon(zport: int, procs: list, *daemon_sets: str):
    """``cotrans emulate`` and ``cotrans daemon`` on loopback (appended to ``procs`` as they start);
    returns the emulator's addresses. ``daemon_sets`` are further ``--set`` values."""
    endpoint = f"tcp/127.0.0.1:{zport}"
    emulator, addr = start_emulator("--connect", endpoint)
    procs.append(emulator)
    sets = ["sensor.host=127.0.0.1", f"sensor.rdt_port={addr.rdt_port}", f"sensor.http_port={addr.http_port}",
            f"robot.master_uri={addr.master_uri}", f'zenoh.listen=["{endpoint}"]', *daemon_sets]
    procs.append(cli_process("daemon", *[a for x in sets for a in ("--set", x)], drain=True))
    return addr


@pytest.fixture(scope="module")
def cell():
    """``cotrans emulate``, ``cotrans daemon`` and ``cotrans controller`` as processes with their default
    bind settings, fully up: the daemon streams the wrench and joint states and sees the controller."""
    zport = free_port()
    procs: list = []
    watch = None
    try:
        addr = start_emulator_and_daemon(zport, procs)
        watch = HealthWatch(f"tcp/127.0.0.1:{zport}", procs)
        wait_for(lambda: watch.fresh(False), 30, "the daemon to stream the emulator's wrench and joint states")
        procs.append(cli_process("controller", "--set", f'zenoh.connect=["tcp/127.0.0.1:{zport}"]', drain=True))
        wait_for(lambda: watch.fresh(True), 30, "the daemon to see the controller's liveliness token")
        yield RunningCell(*procs, zport, addr.rdt_port, addr.http_port, urlsplit(addr.master_uri).port)
    finally:
        if watch is not None:
            watch.close()
        for p in reversed(procs):  # the controller first, as a cell stops
            stop_process(p)


@pytest.mark.stack
def test_every_emulator_endpoint_listens_on_loopback_only(cell: RunningCell) -> None:
    sockets = bound_sockets(cell.emulator.pid)
    ports = {(s.table.rstrip("6"), s.port) for s in sockets}
    # The survey sees the endpoints the bridge talks to: RDT, HTTP, the ROS master.
    assert {("udp", cell.rdt_port), ("tcp", cell.http_port), ("tcp", cell.master_port)} <= ports
    assert_loopback_only("the emulator", sockets)


@pytest.mark.stack
def test_every_daemon_socket_binds_loopback_only(cell: RunningCell) -> None:
    sockets = bound_sockets(cell.daemon.pid)
    # Its Zenoh listener and the Net F/T client's socket, connected to the emulated box.
    assert ("tcp", cell.zenoh_port) in {(s.table.rstrip("6"), s.port) for s in sockets}
    assert any(s.table.startswith("udp") and s.remote[1] == cell.rdt_port for s in sockets)
    assert_loopback_only("the bridge daemon", sockets)


@pytest.mark.stack
def test_the_controller_listens_on_loopback_only(cell: RunningCell) -> None:
    assert_loopback_only("the controller", bound_sockets(cell.controller.pid))


@pytest.mark.stack
def test_the_daemon_binds_the_addresses_configured_for_the_sensor_and_robot_networks() -> None:
    """Stand-ins for two robot-network interfaces on loopback: 127.0.0.2 toward the sensor, 127.0.0.3
    toward the robot (Linux routes all of 127.0.0.0/8 to lo)."""
    zport = free_port()
    procs: list = []
    watch = None
    try:
        addr = start_emulator_and_daemon(zport, procs, "sensor.bind_host=127.0.0.2",
                                         "robot.advertise_host=127.0.0.3", "robot.bind_host=127.0.0.3")
        watch = HealthWatch(f"tcp/127.0.0.1:{zport}", procs)
        wait_for(lambda: watch.fresh(False), 30, "the daemon to stream over the configured addresses")
        sockets = bound_sockets(procs[1].pid)
        rdt = [s for s in sockets if s.table == "udp" and s.remote[1] == addr.rdt_port]
        assert [str(s.address) for s in rdt] == ["127.0.0.2"]
        ros = {str(s.address) for s in sockets if s.port != zport and s not in rdt}
        assert ros == {"127.0.0.3"}  # slave API, TCPROS, UDPROS: the robot node's listeners
    finally:
        if watch is not None:
            watch.close()
        for p in reversed(procs):
            stop_process(p)


# --- the typed config refuses wildcards ---------------------------------------------------------------


@pytest.mark.parametrize(("overrides", "field"), [
    ({"robot.bind_host": "0.0.0.0"}, "robot.bind_host"),
    ({"robot.bind_host": "::"}, "robot.bind_host"),
    ({"robot.advertise_host": "0.0.0.0"}, "robot.advertise_host"),
    ({"robot.advertise_host": ""}, "robot.advertise_host"),
    ({"robot.advertise_host": "192.168.1.10", "robot.bind_host": "127.0.0.1"}, "robot.bind_host"),
    ({"sensor.bind_host": "0.0.0.0"}, "sensor.bind_host"),
    ({"sensor.host": "192.168.1.1", "sensor.bind_host": "127.0.0.1"}, "sensor.bind_host"),
    ({"zenoh.listen": ["tcp/0.0.0.0:7447"]}, "zenoh.listen"),
    ({"zenoh.listen": ["tcp/[::]:7447"]}, "zenoh.listen"),
    ({"zenoh.listen": []}, "zenoh.listen"),
])
def test_the_daemon_refuses_a_bind_address_that_would_listen_on_every_interface(overrides: dict, field: str) -> None:
    with pytest.raises(ConfigError) as info:
        load_toml(SiteConfig, None, overrides)
    assert info.value.field == field
    assert "every interface" in str(info.value) or "cannot reach" in str(info.value) or "is loopback" in str(info.value)


def test_bind_addresses_default_to_following_the_peer_and_accept_an_interface_address() -> None:
    robot = RobotConfig(advertise_host="192.168.1.10")
    assert robot.listen_host == "192.168.1.10"  # bind what the robot is told to reach
    assert RobotConfig().listen_host == "127.0.0.1"
    load_toml(SiteConfig, None, {"robot.advertise_host": "192.168.1.10", "robot.bind_host": "192.168.1.10",
                                 "sensor.host": "192.168.1.1", "sensor.bind_host": "192.168.1.10"})
    load_toml(SiteConfig, None, {"zenoh.mode": "client", "zenoh.listen": []})  # a client never listens
    assert SensorConfig().bind_host == ""  # the kernel's address toward the sensor; the socket is connected


@pytest.mark.parametrize(("endpoint", "host", "wildcard"), [
    ("tcp/127.0.0.1:7447", "127.0.0.1", False),
    ("tcp/[::]:7447#iface=lo", "[::]", True),
    ("udp/0.0.0.0:0?rel=1", "0.0.0.0", True),
    ("tcp/sawyer.local:7447", "sawyer.local", False),
    ("unixsock-stream/tmp/zenoh.sock", None, False),
])
def test_a_zenoh_endpoints_host_is_read_without_its_options_and_a_wildcard_one_is_known(
        endpoint: str, host: str | None, wildcard: bool) -> None:
    assert endpoint_host(endpoint) == host
    assert (host is not None and is_wildcard(host)) == wildcard


@pytest.mark.parametrize(("overrides", "field"), [
    ({"host": "0.0.0.0"}, "host"),
    ({"host": ""}, "host"),
    ({"zenoh.listen": ["tcp/0.0.0.0:0"]}, "zenoh.listen"),
])
def test_the_emulator_refuses_a_wildcard_bind_address(overrides: dict, field: str) -> None:
    with pytest.raises(ConfigError) as info:
        load_toml(EmulatorSettings, None, overrides)
    assert info.value.field == field


@pytest.mark.parametrize("argv, said", [
    (["emulate-ft", "--host", "0.0.0.0", "--port", "0", "--http-port", "-1"], "'--host': '0.0.0.0' binds every interface"),
    (["emulate-robot", "--host", "::", "--port", "0"], "'--host': '::' binds every interface"),
    (["router", "--listen", "tcp/0.0.0.0:0"], "--listen 'tcp/0.0.0.0:0' listens on every interface"),
])
def test_the_standalone_emulators_and_the_router_refuse_a_wildcard_address(argv: list, said: str) -> None:
    proc = cli_process(*argv)
    try:
        out, _ = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            stop_process(proc)
    assert proc.returncode not in (0, None) and said in out, out
