"""The ``cotrans`` command line: it parses the arguments and dispatches to :mod:`cotrans.commands`.

The parser is built from :data:`COMMANDS`, one :class:`Command` per subcommand (its name, its help
line, the function that adds its flags, the ``commands.cmd_*`` it runs); flags that several commands
share come from one helper each (:func:`_settings_flags`, :func:`_zenoh_flags`, :func:`_robot_flag`).
``cotrans --help`` lists the subcommands, ``cotrans COMMAND --help`` their flags.

Subcommands:

* studies and settings: ``paper dc-motor`` (the paper's §6 DC-motor study, Figs. 4–6 and its table),
  ``profile show`` (a controller profile as it resolves, or the error naming the bad field);
* the hardware, one endpoint at a time: ``ft`` (stream a Net F/T, print wrench and link statistics),
  ``robot`` (talk to a Sawyer or the emulated one, print its state);
* the emulator: ``emulate-ft`` (the emulated Net F/T alone), ``emulate-robot`` (the emulated ROS master
  and Sawyer alone), ``emulate`` (the PyBullet cell behind both endpoints, with a scenario and faults);
* runs of the whole stack: ``demo`` (emulator, bridge and controller over Zenoh, or ``--lockstep``,
  with figures and results), ``faults`` (the fault matrix), ``robustness`` (the robustness matrix in
  lockstep), ``soak`` (minutes of guided motion with moderate faults);
* the cell's processes: ``daemon`` (the bridge), ``controller``, ``doctor`` (preflight of the robot
  network with the daemon's settings), ``router`` (a Zenoh router), ``acl`` (the secure profile's router
  file, its credentials lines, or one identity's client file);
* measuring and tuning: ``identify`` (the cell's velocity loop, sensor noise and tool load, through
  the bridge), ``tune`` (a controller profile from those figures, the paper's §8.1);
* the operator's tools: ``record`` (every cotrans key into MCAP), ``monitor`` (a live view, also to
  Foxglove), ``reset`` (the latched protective stops), ``plot`` (the paper's Figs. 9–14 from an MCAP file).
"""

from __future__ import annotations

import argparse
from dataclasses import dataclass
from typing import Callable, Sequence

from cotrans import commands
from cotrans.commands import PLANT_HELP

Flags = Callable[[argparse.ArgumentParser], None]
"""Adds one command's flags to its parser."""


@dataclass(frozen=True)
class Command:
    """One subcommand.

    Attributes:
        name: what follows ``cotrans`` (or its group's name).
        help: the line ``--help`` shows for it.
        run: the ``commands.cmd_*`` it runs with the parsed namespace (None for a group).
        flags: adds its flags.
        subcommands: a group's subcommands (``cotrans paper dc-motor``), chosen under ``dest``.
        dest: the namespace attribute naming the chosen subcommand of a group.
    """

    name: str
    help: str
    run: Callable[[argparse.Namespace], int] | None = None
    flags: Flags = lambda p: None
    subcommands: tuple[Command, ...] = ()
    dest: str = ""


# --- flags several commands share -------------------------------------------------------------------


def _settings_flags(p: argparse.ArgumentParser, config_help: str, set_help: str = "override one field") -> None:
    """``--config FILE`` and the repeatable ``--set NAME=VALUE`` of a command that loads typed TOML settings."""
    p.add_argument("--config", help=config_help)
    p.add_argument("--set", action="append", default=[], metavar="NAME=VALUE", help=set_help)


def _robot_flag(p: argparse.ArgumentParser) -> None:
    """``--robot``: the ``<robot>`` of the Zenoh key space."""
    p.add_argument("--robot", default="sawyer", help="the <robot> of the key space")


def _zenoh_flags(p: argparse.ArgumentParser, zenoh_config_help: str, *, robot: bool) -> None:
    """The Zenoh session of an operator's tool (``commands._zenoh_from``): ``--connect``, ``--mode``,
    ``--zenoh-config``; with ``robot``, :func:`_robot_flag` between the last two (where ``--help`` has it)."""
    p.add_argument("--connect", action="append", default=[], help="Zenoh endpoint(s) (default tcp/127.0.0.1:7447)")
    p.add_argument("--mode", default="peer", help="Zenoh mode (peer or client)")
    if robot:
        _robot_flag(p)
    p.add_argument("--zenoh-config", help=zenoh_config_help)


# --- each command's flags ---------------------------------------------------------------------------


def _dc_motor_flags(p: argparse.ArgumentParser) -> None:
    p.add_argument("--out", required=True, help="directory for fig4.png, fig5.png, fig6.png")
    p.add_argument("--json", help="also write the table as JSON here")
    p.add_argument("--duration", type=float, default=6.0, help="simulated time per case (s), default 6")


def _profile_show_flags(p: argparse.ArgumentParser) -> None:
    p.add_argument("--profile", help="a profile TOML file (default: the paper's §8.2 set)")
    p.add_argument("--set", action="append", default=[], metavar="NAME=VALUE", help="override one field")


def _ft_flags(p: argparse.ArgumentParser) -> None:
    p.add_argument("--sensor", required=True, help="HOST or HOST:PORT of the sensor (RDT port 49152 by default)")
    p.add_argument("--http-port", type=int, default=80, help="its web server, for netftapi2.xml (default 80)")
    p.add_argument("--rate", type=int, help="set the box's RDT output rate first (Hz, 1–7000)")
    p.add_argument("--duration", type=float, help="stop after this many seconds")
    p.add_argument("--bias", action="store_true", help="hardware-bias the sensor after starting")
    p.add_argument("--buffered", action="store_true", help="buffered streaming (several records per datagram)")
    p.add_argument("--json", action="store_true",
                   help="print the final statistics as one JSON object. Without the box's web page the stream "
                        "is read in raw counts (calibration_missing says why); exit 1 if --rate or --bias "
                        "fails, 2 if no stream comes")
    p.add_argument("--counts-per-force", type=float, help="override cfgcpf when the box has no HTTP")
    p.add_argument("--counts-per-torque", type=float, help="override cfgcpt when the box has no HTTP")
    p.add_argument("--force-unit", default="N", help="units of the override (default N)")
    p.add_argument("--torque-unit", default="Nm", help="units of the override (default Nm)")


def _emulate_ft_flags(p: argparse.ArgumentParser) -> None:
    p.add_argument("--host", default="127.0.0.1", help="address to bind (default 127.0.0.1)")
    p.add_argument("--port", type=int, default=49152, help="RDT UDP port (default 49152)")
    p.add_argument("--http-port", type=int, default=8080, help="HTTP port (default 8080; -1 = no HTTP)")
    p.add_argument("--rate", type=int, default=1000, help="RDT output rate in Hz (default 1000)")
    p.add_argument("--records-per-datagram", type=int, default=1, help="RDT buffer size, 1–40 (default 1)")
    p.add_argument("--wrench", type=float, nargs=6, default=[0.0] * 6, metavar="W", help="constant wrench, N and N·m")


def _emulate_flags(p: argparse.ArgumentParser) -> None:
    _settings_flags(p, "emulator settings TOML (fields of sim_backend.devices.emulator.EmulatorSettings)",
                    "override one settings field")
    p.add_argument("--scenario", help="scenario name (experiment1, experiment2, push_release) or TOML file")
    p.add_argument("--faults", help="fault spec, e.g. rdt.loss=0.05,joint_command.latency_ms=20")
    p.add_argument("--host", help="address every endpoint binds (default 127.0.0.1)")
    p.add_argument("--rdt-port", type=int, help="RDT UDP port (default 49152; 0 = free)")
    p.add_argument("--http-port", type=int, help="Net F/T HTTP port (default 8080; 0 = free; -1 = none)")
    p.add_argument("--ros-port", type=int, help="ROS master port (default 11311; 0 = free)")
    p.add_argument("--rate", type=int, help="RDT output rate in Hz (default 1000)")
    p.add_argument("--seed", type=int, help="seed of the sensor noise and the fault draws (default 0)")
    p.add_argument("--robot", help="the <robot> of the Zenoh key space (default sawyer)")
    # The emulator's own session: None (not []) leaves its settings' endpoints in force.
    p.add_argument("--connect", action="append", help="Zenoh endpoint to connect to (default tcp/127.0.0.1:7447)")
    p.add_argument("--listen", action="append", help="Zenoh endpoint to listen on (default tcp/127.0.0.1:0)")
    p.add_argument("--plant", default="realistic", help=PLANT_HELP)


def _input_timeout_flag(p: argparse.ArgumentParser, default_help: str) -> None:
    p.add_argument("--input-timeout", type=float, default=0.2,
                   help=f"stale-input timeout of controller and bridge in s (default 0.2{default_help})")


def _demo_flags(p: argparse.ArgumentParser) -> None:
    p.add_argument("--scenario", default="experiment1", help="scenario name or file (default experiment1)")
    p.add_argument("--faults", help="fault spec for the emulator's links")
    p.add_argument("--out", default="demo-out", help="directory for the MCAP, the figures and the profile")
    p.add_argument("--json", help="also write the results as JSON here")
    p.add_argument("--lockstep", action="store_true",
                   help="headless: controller in-process on a simulated clock, no sockets (fast)")
    _input_timeout_flag(p, "; a cell uses 0.1")
    p.add_argument("--plant", default="realistic", help=PLANT_HELP)
    p.add_argument("--profile", help="run the scenario's task on this controller profile (e.g. cotrans tune's); "
                                     "default: the paper's with the scenario's overrides")


def _faults_flags(p: argparse.ArgumentParser) -> None:
    p.add_argument("--quick", action="store_true", help="a representative subset (CI)")
    p.add_argument("--out", default="out/faults", help="directory for faults.md, faults.json and the profile")
    p.add_argument("--json", help="also write the report as JSON here")
    p.add_argument("--md", help="also put the table into this Markdown file, between its fault-matrix markers")
    p.add_argument("--only", help="run only cells whose name contains this, e.g. 'RDT loss'")
    _input_timeout_flag(p, ", as the demo")
    p.add_argument("--plant", default="realistic", help=PLANT_HELP)


def _robustness_flags(p: argparse.ArgumentParser) -> None:
    p.add_argument("--quick", action="store_true", help="a small subset (the test suite)")
    p.add_argument("--only", help="run only cells whose name contains this, e.g. 'velocity noise' or 'experiment2'")
    p.add_argument("--out", default="out/robustness", help="directory for robustness.{md,json,png}")
    p.add_argument("--json", help="also write the report as JSON here")
    p.add_argument("--md", help="also put the table into this Markdown file, between its robustness-matrix markers")
    p.add_argument("--plant", default="realistic", help="plant profile the cells run on (default realistic)")
    p.add_argument("--workers", type=int, default=2, help="worker processes (default 2)")


def _soak_flags(p: argparse.ArgumentParser) -> None:
    p.add_argument("--minutes", type=float, default=10.0, help="length of the motion (default 10)")
    p.add_argument("--faults", help="fault spec (default: 2%% loss on every link, 5±1 ms on the robot's links; '' for none)")
    p.add_argument("--out", default="out/soak", help="directory for soak.json, the scenario and the profile")
    p.add_argument("--json", help="also write the report as JSON here")


def _robot_flags(p: argparse.ArgumentParser) -> None:
    p.add_argument("--master", required=True, help="the robot's ROS master URI, e.g. http://sawyer.local:11311")
    p.add_argument("--advertise", default="127.0.0.1", help="the IP of this machine that the robot can reach")
    p.add_argument("--enable", action="store_true",
                   help="enable the arm (needs /robot/state). Exit 1 if the enable fails or no joint states "
                        "come; a missing /robot/state alone is reported, not fatal; exit 2 if the master fails")
    p.add_argument("--duration", type=float, help="stop after this many seconds")
    p.add_argument("--tcp", action="store_true", help="joint states over TCPROS instead of UDPROS")
    p.add_argument("--json", action="store_true", help="print the final statistics as one JSON object")


def _emulate_robot_flags(p: argparse.ArgumentParser) -> None:
    p.add_argument("--host", default="127.0.0.1", help="address to bind and advertise (default 127.0.0.1)")
    p.add_argument("--port", type=int, default=11311, help="master port (default 11311; 0 picks one)")


def _daemon_flags(p: argparse.ArgumentParser) -> None:
    _settings_flags(p, "site TOML (see site.toml)")


def _doctor_flags(p: argparse.ArgumentParser) -> None:
    _settings_flags(p, "site TOML (see site.toml), as for `cotrans daemon`")
    p.add_argument("--sample-s", type=float, default=2.0, help="how long to sample each stream (s, default 2)")
    p.add_argument("--json", action="store_true",
                   help='one JSON object {"ok", "checks": [{"name", "ok", "detail", "fix"}]}; exit 1 if a check fails')


def _controller_flags(p: argparse.ArgumentParser) -> None:
    _settings_flags(p, "loop TOML (fields of controller.loop.LoopConfig)")


def _view_flags(p: argparse.ArgumentParser) -> None:
    """What ``record`` and ``monitor`` share: how long, the Zenoh session, the Foxglove view's profile."""
    p.add_argument("--duration", type=float, help="stop after this many seconds")
    _zenoh_flags(p, "a zenoh json5 file for this session (an identity under the secure profile)", robot=True)
    p.add_argument("--profile", help="controller profile TOML for the Foxglove view (tool offsets, level-1 "
                                     "reference and bounds; default: the paper's)")


def _record_flags(p: argparse.ArgumentParser) -> None:
    p.add_argument("file", help="the .mcap file to write")
    _view_flags(p)
    p.add_argument("--no-view", action="store_true",
                   help="leave out the Foxglove view's topics (/tf, /robot_description, /markers, /constraints)")


def _monitor_flags(p: argparse.ArgumentParser) -> None:
    _view_flags(p)
    p.add_argument("--json", action="store_true", help="one JSON line per second")
    p.add_argument("--foxglove", action="store_true",
                   help="also serve the cell live to Foxglove over its WebSocket protocol")
    p.add_argument("--port", type=int, default=8765, help="the Foxglove WebSocket port (default 8765; 0 = free)")
    p.add_argument("--foxglove-host", default="127.0.0.1",
                   help="the address the Foxglove server binds (default 127.0.0.1; a wildcard is refused)")


def _reset_flags(p: argparse.ArgumentParser) -> None:
    _robot_flag(p)
    p.add_argument("--only", choices=("bridge", "controller"), help="reset one of them only")
    _zenoh_flags(p, "a zenoh json5 file (deploy/zenoh/client-operator.json5 under the secure profile)", robot=False)
    p.add_argument("--timeout", type=float, default=5.0, help="how long to wait for both answers (s, default 5)")
    p.add_argument("--json", action="store_true",
                   help='one JSON object {"ok", "replies", "missing"}. Exit 0 if all cleared (or had nothing), '
                        "1 if one refused (the cause is still there), 2 if one did not answer")


def _router_flags(p: argparse.ArgumentParser) -> None:
    p.add_argument("--listen", action="append", default=[],
                   help="endpoint to listen on, an interface's address, e.g. tcp/192.168.1.10:7447 (default loopback)")
    p.add_argument("--connect", action="append", default=[], help="another router to connect to")
    p.add_argument("--config", help="a zenoh json5 file (e.g. deploy/zenoh/router-secure.json5)")
    p.add_argument("--rt-priority", type=int, default=0, choices=range(100), metavar="0-99",
                   help="SCHED_FIFO priority of the router's threads (0: the normal scheduler); "
                        "the controller's commands cross it")


def _acl_flags(p: argparse.ArgumentParser) -> None:
    p.add_argument("--robot", action="append", default=[], metavar="NAME",
                   help="a robot of the site (its robot_name); repeat for each robot behind the router (default sawyer)")
    p.add_argument("--dictionary-file", default="deploy/zenoh/credentials.txt",
                   help="the router's credentials file (default deploy/zenoh/credentials.txt)")
    p.add_argument("--listen", default="tcp/127.0.0.1:7447", help="the router's endpoint (default tcp/127.0.0.1:7447)")
    what = p.add_mutually_exclusive_group()
    what.add_argument("--credentials", action="store_true",
                      help="print the credentials file's lines instead (user:password, passwords to change)")
    what.add_argument("--client", choices=("bridge", "controller", "emulator", "operator"),
                      help="print this role's client file instead (one --robot), connecting to --listen")


def _plot_flags(p: argparse.ArgumentParser) -> None:
    p.add_argument("file", help="an MCAP file from cotrans record")
    p.add_argument("--out", required=True, help="directory for the PNG files")
    p.add_argument("--profile", help="the controller profile used (bounds and thresholds); default: paper")
    _robot_flag(p)


def _identify_flags(p: argparse.ArgumentParser) -> None:
    p.add_argument("--only", action="append", default=[], metavar="STEP",
                   help="run only these steps: bandwidth, sensor, load (repeat or comma-separate; default all)")
    p.add_argument("--yes", action="store_true", help="do not ask before each step moves the robot")
    p.add_argument("--out", default="identified.json", help="the JSON of every figure (default identified.json)")
    p.add_argument("--profile-out", help="also write the profile fragment (the [tool] load, with provenance) here")
    p.add_argument("--profile", help="the controller profile whose tool frame is used (default controller/profiles/cell.toml)")
    p.add_argument("--joints", default="0,1,2,3,4,5,6", help="joints whose loop is measured (default 0,1,2,3,4,5,6)")
    p.add_argument("--noise-s", type=float, default=20.0, help="length of the still record (s, default 20)")
    p.add_argument("--input-timeout", type=float, default=0.2,
                   help="stop when the joint states or the wrench are older than this (s, default 0.2)")
    _zenoh_flags(p, "a zenoh json5 file (the controller's identity under the secure profile)", robot=True)


def _tune_flags(p: argparse.ArgumentParser) -> None:
    p.add_argument("identified", help="the JSON cotrans identify wrote")
    p.add_argument("--out", help="the profile TOML to write (default: print it)")
    p.add_argument("--base", help="the profile for the fields §8.1 does not decide (default controller/profiles/cell.toml)")


COMMANDS: tuple[Command, ...] = (
    Command("paper", "reproductions of the paper's studies", dest="study", subcommands=(
        Command("dc-motor", "§6: one-side vs conventional SMC, FSG vs ASG on a DC motor",
                commands.cmd_paper_dc_motor, _dc_motor_flags),
    )),
    Command("profile", "controller profiles", dest="action", subcommands=(
        Command("show", "print a profile as it resolves", commands.cmd_profile_show, _profile_show_flags),
    )),
    Command("ft", "stream an ATI Net F/T over RDT and print wrench and link statistics", commands.cmd_ft, _ft_flags),
    Command("emulate-ft", "run the emulated Net F/T alone", commands.cmd_emulate_ft, _emulate_ft_flags),
    Command("emulate", "run the emulated cell (PyBullet Sawyer, Net F/T, ROS master) with a scenario",
            commands.cmd_emulate, _emulate_flags),
    Command("demo", "the full stack on the emulator: a scenario, its figures and results", commands.cmd_demo,
            _demo_flags),
    Command("faults", "the fault matrix: push_release once per fault, with a report table", commands.cmd_faults,
            _faults_flags),
    Command("robustness", "the robustness matrix: each plant and hand disturbance in lockstep, with a table and a "
                          "heat map", commands.cmd_robustness, _robustness_flags),
    Command("soak", "minutes of guided motion with moderate faults: memory, sockets, threads, timing",
            commands.cmd_soak, _soak_flags),
    Command("robot", "talk to a Sawyer over ROS 1 and print its state and joint states", commands.cmd_robot,
            _robot_flags),
    Command("emulate-robot", "run the emulated ROS master and Sawyer alone", commands.cmd_emulate_robot,
            _emulate_robot_flags),
    Command("daemon", "the bridge daemon: Net F/T and Sawyer on Zenoh, with watchdogs", commands.cmd_daemon,
            _daemon_flags),
    Command("doctor", "preflight of the robot network with the daemon's settings: sensor, robot, Zenoh",
            commands.cmd_doctor, _doctor_flags),
    Command("controller", "the controller process over Zenoh", commands.cmd_controller, _controller_flags),
    Command("identify", "measure the cell through the bridge: the velocity loop, the sensor's noise, the tool's load",
            commands.cmd_identify, _identify_flags),
    Command("tune", "the paper's §8.1 design steps on what identify measured: a controller profile",
            commands.cmd_tune, _tune_flags),
    Command("record", "record every cotrans key into MCAP", commands.cmd_record, _record_flags),
    Command("monitor", "live view of every cotrans key", commands.cmd_monitor, _monitor_flags),
    Command("reset", "reset the latched protective stops of the bridge and the controller", commands.cmd_reset,
            _reset_flags),
    Command("router", "a Zenoh router (Python session in router mode) for multi-host cells", commands.cmd_router,
            _router_flags),
    Command("acl", "the secure profile's router file (per-robot identities and ACL) for the site's robots",
            commands.cmd_acl, _acl_flags),
    Command("plot", "figures like the paper's Figs. 9–14 from a recorded MCAP file", commands.cmd_plot, _plot_flags),
)
"""Every subcommand, in the order ``cotrans --help`` lists them."""


def _add(sub: argparse._SubParsersAction, command: Command) -> None:
    """Add ``command`` (and a group's subcommands) under ``sub``; a leaf runs ``args.func(args)``."""
    p = sub.add_parser(command.name, help=command.help)
    command.flags(p)
    if command.subcommands:
        group = p.add_subparsers(dest=command.dest, required=True)
        for child in command.subcommands:
            _add(group, child)
    else:
        p.set_defaults(func=command.run)


def build_parser() -> argparse.ArgumentParser:
    """The whole command line, from :data:`COMMANDS`; the top-level choice is ``args.command``."""
    parser = argparse.ArgumentParser(prog="cotrans", description="human-robot cooperative transport")
    sub = parser.add_subparsers(dest="command", required=True)
    for command in COMMANDS:
        _add(sub, command)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    return int(args.func(args))


if __name__ == "__main__":
    raise SystemExit(main())
