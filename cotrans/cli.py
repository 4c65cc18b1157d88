"""The ``cotrans`` command line.

Subcommands:

* ``cotrans paper dc-motor --out DIR [--json FILE]`` — the paper's §6 DC-motor study: figures like
  Figs. 4–6 and the table of outcomes per case;
* ``cotrans profile show [--profile FILE] [--set name=value …]`` — print a controller profile as it
  resolves (defaults, file, overrides), or the error naming the bad field;
* ``cotrans ft --sensor HOST[:PORT] …`` — stream a Net F/T and print wrench and link statistics;
* ``cotrans emulate-ft …`` — run the emulated Net F/T alone;
* ``cotrans robot --master URI …`` — talk to a Sawyer (or the emulated one) and print its state;
* ``cotrans emulate-robot [--port 11311]`` — run the emulated ROS master and Sawyer alone;
* ``cotrans emulate --scenario NAME [--faults SPEC]`` — the PyBullet cell behind both endpoints;
* ``cotrans demo [--scenario NAME] [--faults SPEC] [--out DIR] [--json FILE] [--lockstep]`` — the
  full stack (emulator, bridge, controller as processes over Zenoh) with figures and results;
* ``cotrans robustness [--quick] [--only NAME] [--json FILE] [--md FILE] [--out DIR]`` — the robustness
  matrix: each plant and hand disturbance on the scenarios, in lockstep, with a table and a heat map;
* ``cotrans daemon --config site.toml [--set name=value …]`` — the bridge daemon;
* ``cotrans controller [--config loop.toml] [--set name=value …]`` — the controller process.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import signal
import sys
import threading
import time
from pathlib import Path
from typing import Sequence

COLUMNS = (
    ("max_abs_error", "max|e| deg/s"),
    ("frac_outside", "t(|e|>emax)"),
    ("mean_gain", "mean u+ V"),
    ("max_gain", "max u+ V"),
    ("rms_control", "rms u V"),
    ("chattering_band", "band deg/s"),
    ("chattering_bound", "(20) deg/s"),
    ("frac_active", "t(active)"),
)


def _signal_event() -> threading.Event:
    """An event set by SIGINT or SIGTERM, for the commands that run until told to stop."""
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    return stop


def _async_signal_event() -> asyncio.Event:
    """The same inside a running event loop."""
    stop = asyncio.Event()
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(sig, stop.set)
    return stop


def format_table(rows: dict[str, dict[str, float]]) -> str:
    """A fixed-width text table of the DC-motor metrics."""
    head = f"{'case':<14}" + "".join(f"{label:>14}" for _, label in COLUMNS)
    lines = [head, "-" * len(head)]
    for name, m in rows.items():
        lines.append(f"{name:<14}" + "".join(f"{m[key]:>14.3f}" for key, _ in COLUMNS))
    return "\n".join(lines)


def cmd_paper_dc_motor(args: argparse.Namespace) -> int:
    from sim_backend.dc_motor import run_paper_cases
    from sim_backend.paper_figures import write_figures

    traces, table = run_paper_cases(duration_s=args.duration)
    paths = write_figures(traces, Path(args.out))
    print(format_table(table))
    for p in paths:
        print(f"wrote {p}")
    if args.json:
        jp = Path(args.json)
        jp.parent.mkdir(parents=True, exist_ok=True)
        jp.write_text(json.dumps({"cases": table}, indent=2) + "\n")
        print(f"wrote {jp}")
    return 0


def cmd_profile_show(args: argparse.Namespace) -> int:
    from contract.errors import ConfigError
    from contract.settings import parse_override
    from controller.config import load_config, profile_as_toml

    try:
        overrides = dict(parse_override(s) for s in args.set)
        config = load_config(args.profile, overrides)
    except ConfigError as exc:
        print(f"cotrans: {exc}", file=sys.stderr)
        return 2
    sys.stdout.write(profile_as_toml(config))
    return 0


def _host_port(text: str, default_port: int) -> tuple[str, int]:
    host, _, port = text.rpartition(":") if ":" in text else (text, "", "")
    try:
        return host, int(port) if port else default_port
    except ValueError:
        raise SystemExit(f"cotrans: --sensor must be HOST or HOST:PORT, got {text!r}") from None


async def _run_ft(args: argparse.Namespace) -> int:

    from drivers.ati_netft.calibration import Calibration, fetch_calibration, set_rdt_rate
    from drivers.ati_netft.client import NetFTClient
    from drivers.ati_netft.errors import NetFTError
    from drivers.ati_netft.rdt import RDT_PORT

    # Report what came, even when part of the box is missing: without its web page the stream is
    # still read, in raw counts (calibration null, with the reason). Fail only on what was asked
    # for: records on the stream always, the rate with --rate, the bias with --bias.
    host, port = _host_port(args.sensor, RDT_PORT)
    cal_missing: str | None = None
    errors: list[str] = []
    try:
        if args.counts_per_force is not None or args.counts_per_torque is not None:
            if args.counts_per_force is None or args.counts_per_torque is None:
                raise NetFTError("give both --counts-per-force and --counts-per-torque, or neither")
            cal = Calibration(args.counts_per_force, args.counts_per_torque, args.force_unit, args.torque_unit)
        else:
            try:
                cal = await asyncio.to_thread(fetch_calibration, host, args.http_port)
            except NetFTError as exc:
                cal_missing = f"{exc}; the stream is read in raw counts"
                cal = Calibration(1.0, 1.0, "N", "Nm", source="none: raw counts")
                print(f"cotrans ft: no calibration: {cal_missing}", file=sys.stderr)
        if args.rate is not None:
            try:
                await asyncio.to_thread(set_rdt_rate, host, args.rate, args.http_port)
            except NetFTError as exc:
                errors.append(f"--rate {args.rate}: {exc}")
        async with NetFTClient(host, port, calibration=cal, buffered=args.buffered) as ft:
            if args.bias:
                try:
                    await ft.bias()
                except NetFTError as exc:
                    errors.append(f"--bias: {exc}")
            deadline = None if args.duration is None else asyncio.get_running_loop().time() + args.duration
            while deadline is None or asyncio.get_running_loop().time() < deadline:
                await asyncio.sleep(0.2 if deadline is None else min(0.2, max(0.0, deadline - asyncio.get_running_loop().time())))
                if not args.json and ft.latest is not None:
                    w, st = ft.latest.wrench, ft.stats
                    unit_f, unit_t = ("counts", "counts") if cal_missing else ("N", "N·m")
                    print(
                        f"F [{w[0]:8.3f} {w[1]:8.3f} {w[2]:8.3f}] {unit_f}  T [{w[3]:7.4f} {w[4]:7.4f} {w[5]:7.4f}] {unit_t}  "
                        f"{st.rate_hz:7.1f} Hz good {st.good} lost {st.lost} ooo {st.out_of_order} "
                        f"dup {st.duplicate} bad {st.bad_datagrams} status 0x{ft.latest.status:08x}",
                        flush=True,
                    )
            stats = ft.stats.as_dict()
            latest = ft.latest
    except NetFTError as exc:
        print(f"cotrans ft: {exc}", file=sys.stderr)
        return 2
    if latest is None:
        errors.append(f"no RDT records from {host}:{port} ({stats['bad_datagrams']} bad datagrams)")
    if args.json:
        keys = ("good", "lost", "out_of_order", "duplicate", "bad_datagrams", "error_status", "rate_hz")
        doc = {k: stats[k] for k in keys}
        raw = None if latest is None else [float(x) for x in latest.wrench]
        doc["last_wrench"] = None if cal_missing else raw
        doc["last_counts"] = raw if cal_missing else None
        doc["calibration_missing"] = cal_missing
        doc["units"] = {"force": "counts", "torque": "counts"} if cal_missing else {"force": "N", "torque": "N·m"}
        doc["errors"] = errors
        print(json.dumps(doc))
    for e in errors:
        print(f"cotrans ft: {e}", file=sys.stderr)
    return 1 if errors else 0


def cmd_ft(args: argparse.Namespace) -> int:

    try:
        return asyncio.run(_run_ft(args))
    except KeyboardInterrupt:
        return 130


def _refuse_wildcard(what: str, flag: str, host: str) -> None:
    """Exit with the reason when ``host`` (a command's bind address) would listen on every interface."""
    from bridge.site_config import check_bind_host
    from contract.errors import ConfigError

    try:
        check_bind_host(flag, host)
    except ConfigError as exc:
        raise SystemExit(f"cotrans {what}: {exc}") from None


def cmd_emulate_ft(args: argparse.Namespace) -> int:
    from sim_backend.netft_emulator import EmulatedNetFT, EmulatorConfig, constant

    _refuse_wildcard("emulate-ft", "--host", args.host)

    async def run() -> None:
        config = EmulatorConfig(
            host=args.host, port=args.port, http_port=None if args.http_port < 0 else args.http_port,
            rate_hz=args.rate, records_per_datagram=args.records_per_datagram,
        )
        box = EmulatedNetFT(config, constant(args.wrench))
        await box.start()
        print(f"emulated Net F/T: RDT udp/{args.host}:{box.port}, HTTP {box.http_port}, {args.rate} Hz", flush=True)
        await _async_signal_event().wait()
        await box.close()

    asyncio.run(run())
    return 0


async def _run_robot(args: argparse.Namespace) -> int:

    from drivers.intera_udp.errors import InteraError
    from drivers.intera_udp.sawyer import SawyerLink

    # Report what came, even when part of the robot is missing; fail only on what was asked for:
    # joint states always, the robot's state (and the enable) with --enable.
    error: str | None = None
    try:
        async with SawyerLink(args.master, advertise_host=args.advertise, prefer_udp=not args.tcp) as robot:
            if args.enable:
                try:
                    await robot.enable()
                except InteraError as exc:
                    error = f"--enable: {exc}"
            loop = asyncio.get_running_loop()
            deadline = None if args.duration is None else loop.time() + args.duration
            while error is None and (deadline is None or loop.time() < deadline):
                await asyncio.sleep(0.5 if deadline is None else max(0.0, min(0.5, deadline - loop.time())))
                if not args.json and robot.arm is not None:
                    s = robot.stats()
                    js, st = s["joint_states"], s["robot_state"] or {}
                    q = " ".join(f"{x:+.3f}" for x in robot.arm.position)
                    print(f"q [{q}] rad  {js['rate_hz']:6.1f} Hz {js['transport']} gaps {js['gaps']}  "
                          f"enabled {st.get('enabled')} stopped {st.get('stopped')}", flush=True)
            stats = robot.stats()
            state_reason = await robot.missing_state_reason()
            last = None if robot.arm is None else [float(x) for x in robot.arm.position]
    except InteraError as exc:  # the master or our own node: nothing could be asked of the robot
        print(f"cotrans robot: {exc}", file=sys.stderr)
        return 2
    if error is None and last is None:
        error = (f"no complete joint states on /robot/joint_states "
                 f"({stats['joint_states']['received']} received, {stats['joint_states']['incomplete']} incomplete)")
    if state_reason is not None:
        print(f"cotrans robot: no /robot/state: {state_reason}", file=sys.stderr)
    if args.json:
        from contract.robot import ARM_JOINTS

        print(json.dumps({"joint_states": stats["joint_states"], "robot_state": stats["robot_state"],
                          "robot_state_missing": state_reason, "names": list(ARM_JOINTS),
                          "last_position": last, "error": error}))
    if error is not None:
        print(f"cotrans robot: {error}", file=sys.stderr)
        return 1
    return 0


def cmd_robot(args: argparse.Namespace) -> int:

    try:
        return asyncio.run(_run_robot(args))
    except KeyboardInterrupt:
        return 130


def cmd_emulate_robot(args: argparse.Namespace) -> int:
    from sim_backend.intera_robot import EmulatedSawyer, sawyer_parameters
    from sim_backend.ros_master import EmulatedRosMaster

    _refuse_wildcard("emulate-robot", "--host", args.host)

    async def run() -> None:
        async with EmulatedRosMaster(args.host, args.port, sawyer_parameters()) as master:
            async with EmulatedSawyer(master.uri, host=args.host) as robot:
                print(f"emulated Sawyer: ROS master {master.uri}", flush=True)
                await _async_signal_event().wait()
                lat = sorted(robot.command_latencies_s)
                pick = (lambda f: lat[min(len(lat) - 1, int(f * len(lat)))] if lat else None)
                print(json.dumps({"commands_received": robot.commands_received, "commands_ignored": robot.commands_ignored,
                                  "command_latency_s": {"p50": pick(0.5), "p99": pick(0.99), "n": len(lat)}}), flush=True)

    asyncio.run(run())
    return 0


PLANT_HELP = "the emulated robot and sensor: realistic (default), ideal, or a plant TOML file (sim_backend/plants/)"


def _plant(name: str, command: str):
    """The plant profile ``name`` as a WorldConfig, or None after saying why it cannot be used."""
    from contract.errors import ConfigError
    from sim_backend.physics import load_plant

    try:
        return load_plant(name)
    except (ConfigError, OSError) as exc:
        from sim_backend.physics import plant_names

        print(f"cotrans {command}: plant {name!r}: {exc} (shipped plants: {', '.join(plant_names())})", file=sys.stderr)
        return None


def cmd_emulate(args: argparse.Namespace) -> int:
    import logging

    from sim_backend.emulator import Emulator, EmulatorSettings
    from sim_backend.faults import FaultSpecError
    from sim_backend.scenario import ScenarioError

    logging.basicConfig(level=logging.WARNING, format="%(asctime)s %(name)s %(levelname)s %(message)s")
    flags = {"host": args.host, "rdt_port": args.rdt_port, "http_port": args.http_port, "ros_port": args.ros_port,
             "rdt_rate_hz": args.rate, "scenario": args.scenario, "faults": args.faults, "seed": args.seed,
             "robot_name": args.robot}
    sets = list(args.set) + [f"{k}={json.dumps(v)}" for k, v in flags.items() if v is not None]
    if args.listen:
        sets.append(f"zenoh.listen={json.dumps(args.listen)}")
    if args.connect:
        sets.append(f"zenoh.connect={json.dumps(args.connect)}")
    settings = _load(EmulatorSettings, args.config, sets, "emulate")
    world = _plant(args.plant, "emulate")
    if world is None:
        return 2

    async def run() -> None:
        async with Emulator(settings, world=world) as em:
            print(em.banner(), flush=True)
            await _async_signal_event().wait()
            print(json.dumps(em.report()), flush=True)

    try:
        asyncio.run(run())
    except (FaultSpecError, ScenarioError) as exc:
        print(f"cotrans emulate: {exc}", file=sys.stderr)
        return 2
    return 0


def cmd_demo(args: argparse.Namespace) -> int:
    from sim_backend.demo import DemoError, DemoOptions, run_demo

    if _plant(args.plant, "demo") is None:
        return 2
    opts = DemoOptions(scenario=args.scenario, faults=args.faults or "", out=Path(args.out),
                       json_path=Path(args.json) if args.json else None, lockstep=args.lockstep,
                       input_timeout_s=args.input_timeout, plant=args.plant)
    try:
        run_demo(opts)
    except DemoError as exc:
        print(f"cotrans demo: {exc}", file=sys.stderr)
        return 2
    return 0


def cmd_faults(args: argparse.Namespace) -> int:
    from sim_backend.fault_matrix import matrix, quick_matrix, run_matrix, update_document

    cells = quick_matrix() if args.quick else matrix()
    if args.only:
        cells = [c for c in cells if args.only.lower() in c.name.lower()]
        if not cells:
            print(f"cotrans faults: no cell matches {args.only!r}; names look like 'RDT loss 5%'", file=sys.stderr)
            return 2
    if _plant(args.plant, "faults") is None:
        return 2
    doc = run_matrix(cells, Path(args.out), input_timeout_s=args.input_timeout, plant=args.plant)
    return _matrix_report(args, doc, update_document)


def _write_json(path: Path, doc: dict) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(doc, indent=2) + "\n")


def _matrix_report(args: argparse.Namespace, doc: dict, update_document) -> int:
    """A matrix's ``--json`` and ``--md`` outputs; exit status 0 only if every cell passed."""
    if args.json:
        _write_json(Path(args.json), doc)
    if args.md:
        update_document(Path(args.md), doc)
    return 0 if doc["passed"] == doc["total"] else 1


def cmd_robustness(args: argparse.Namespace) -> int:
    from sim_backend.robustness import RobustnessError, run_matrix, select_cells, update_document

    try:
        doc = run_matrix(select_cells(args.quick, args.only, args.plant), Path(args.out), workers=args.workers)
    except RobustnessError as exc:
        print(f"cotrans robustness: {exc}", file=sys.stderr)
        return 2
    return _matrix_report(args, doc, update_document)


def cmd_soak(args: argparse.Namespace) -> int:
    from sim_backend.soak import MODERATE_FAULTS, SoakError, run_soak

    try:
        report = run_soak(args.minutes, Path(args.out), MODERATE_FAULTS if args.faults is None else args.faults)
    except SoakError as exc:
        print(f"cotrans soak: {exc}", file=sys.stderr)
        return 2
    if args.json:
        _write_json(Path(args.json), report)
    return 0 if report["memory_ok"] and report["resources_stable"] else 1


def _load(cls, path, sets, what: str):
    from contract.errors import ConfigError
    from contract.settings import load_toml, parse_override

    try:
        return load_toml(cls, path, dict(parse_override(x) for x in sets))
    except ConfigError as exc:
        raise SystemExit(f"cotrans {what}: {exc}") from None


def cmd_daemon(args: argparse.Namespace) -> int:
    import logging

    from bridge.daemon import BridgeDaemon
    from bridge.site_config import SiteConfig

    cfg = _load(SiteConfig, args.config, args.set, "daemon")
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(levelname)s %(message)s")

    async def run() -> None:
        await BridgeDaemon(cfg).run(_async_signal_event())

    try:
        asyncio.run(run())
    except Exception as exc:  # a start-up failure: say what and exit non-zero
        print(f"cotrans daemon: {exc}", file=sys.stderr)
        return 2
    return 0


def cmd_doctor(args: argparse.Namespace) -> int:
    """The preflight of the robot network: exit 0 if every check passes, 1 if one fails."""
    import logging

    from bridge.doctor import as_json, render, run_checks
    from bridge.site_config import SiteConfig

    cfg = _load(SiteConfig, args.config, args.set, "doctor")
    logging.basicConfig(level=logging.ERROR)  # the checklist says what failed; the drivers' warnings repeat it
    checks = asyncio.run(run_checks(cfg, args.sample_s))
    print(json.dumps(as_json(checks)) if args.json else render(checks), flush=True)
    return 0 if all(c.ok for c in checks) else 1


def cmd_controller(args: argparse.Namespace) -> int:
    import logging

    from controller.loop import ControllerLoop, LoopConfig

    cfg = _load(LoopConfig, args.config, args.set, "controller")
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(levelname)s %(message)s")
    stop = _signal_event()
    try:
        ControllerLoop(cfg).run(stop)
    except Exception as exc:
        print(f"cotrans controller: {exc}", file=sys.stderr)
        return 2
    return 0


def _zenoh_from(args: argparse.Namespace):
    from contract.zenoh_io import ZenohConfig

    return ZenohConfig(mode=args.mode, listen=(), connect=tuple(args.connect or ["tcp/127.0.0.1:7447"]),
                       config_file=getattr(args, "zenoh_config", None) or "")


def cmd_reset(args: argparse.Namespace) -> int:
    """Ask the bridge and the controller to reset their latched stops; each answers for itself."""
    from contract.stops import ResetReply
    from contract.zenoh_io import Keys, open_session

    keys = Keys(args.robot)
    pending = {role: key for role, key in (("bridge", keys.bridge_reset), ("controller", keys.controller_reset))
               if not args.only or role == args.only}
    replies: dict[str, ResetReply] = {}
    bad: list[str] = []
    session = open_session(_zenoh_from(args))
    try:
        deadline = time.monotonic() + args.timeout
        # A fresh session learns of the queryables within a moment: ask again, only who has not answered.
        while pending and time.monotonic() < deadline:
            for role, key in list(pending.items()):
                for r in session.get(key, timeout=max(0.5, deadline - time.monotonic())):
                    if not r.ok:
                        continue
                    try:
                        replies[role] = ResetReply.from_json(r.ok.payload.to_string())
                    except ValueError as exc:
                        bad.append(f"{role}: {exc}")
                    pending.pop(role, None)
            if pending:
                time.sleep(0.2)
    finally:
        session.close()
    missing = [f"no answer from the {role} on {key} within {args.timeout:g} s: is it running, and may this "
               f"identity reset? (under the secure profile only `operator` may)" for role, key in pending.items()]
    if args.json:
        print(json.dumps({"ok": not missing and not bad and all(r.ok for r in replies.values()),
                          "replies": [json.loads(r.to_json()) for r in replies.values()], "missing": missing + bad}))
    else:
        for role, r in replies.items():
            print(f"{role}: {'ok' if r.ok else 'REFUSED'}, {r.state}: {r.reason}")
        for line in missing + bad:
            print(f"cotrans reset: {line}", file=sys.stderr)
    if missing or bad:
        return 2
    return 0 if all(r.ok for r in replies.values()) else 1


def _live_view(args: argparse.Namespace):
    """The Foxglove view of ``--robot`` with the controller profile of ``--profile`` (the paper's by default)."""
    from bridge.live_view import LiveView
    from contract.errors import ConfigError
    from controller.config import load_config

    try:
        return LiveView(args.robot, load_config(args.profile or None))
    except ConfigError as exc:
        raise SystemExit(f"cotrans {args.func.__name__.removeprefix('cmd_')}: --profile {exc}") from None


def cmd_record(args: argparse.Namespace) -> int:
    from bridge.record import Recorder
    from contract.zenoh_io import Keys, open_session

    view = None if args.no_view else _live_view(args)
    stop = _signal_event()
    session = open_session(_zenoh_from(args))
    rec = Recorder(session, Keys(args.robot).all, args.file, view=view)
    try:
        stop.wait(args.duration)
    finally:
        rec.close()
        session.close()
    print(f"wrote {args.file}: {rec.messages} messages", flush=True)
    return 0


def cmd_monitor(args: argparse.Namespace) -> int:
    from bridge.monitor import Monitor, render
    from contract.zenoh_io import Keys, open_session

    stop = _signal_event()
    live = sub = None
    if args.foxglove:
        from bridge.live_view import FoxgloveServer

        _refuse_wildcard("monitor", "--foxglove-host", args.foxglove_host)
        view = _live_view(args)
        try:
            live = FoxgloveServer(view, args.foxglove_host, args.port)
        except RuntimeError as exc:  # the port is taken
            raise SystemExit(f"cotrans monitor: --port {args.port}: {exc}") from None
        print(f"Foxglove live view: ws://{args.foxglove_host}:{live.port} — open {live.app_url()}", flush=True)
    session = open_session(_zenoh_from(args))
    mon = Monitor(session, Keys(args.robot).all)
    if live is not None:
        sub = session.declare_subscriber(Keys(args.robot).all,
                                         lambda s: live.on_sample(str(s.key_expr), bytes(s.payload.to_bytes())))
    deadline = None if args.duration is None else time.monotonic() + args.duration
    try:
        while not stop.wait(1.0):
            snap = mon.snapshot()
            print(json.dumps(snap) if args.json else render(snap) + "\n", flush=True)
            if deadline is not None and time.monotonic() >= deadline:
                break
    finally:
        if sub is not None:
            sub.undeclare()
        mon.close()
        session.close()
        if live is not None:
            live.close()
    return 0


def cmd_router(args: argparse.Namespace) -> int:
    from bridge.site_config import check_zenoh_listeners
    from contract.errors import ConfigError
    from contract.zenoh_io import ZenohConfig, open_session

    cfg = ZenohConfig(mode="router", listen=tuple(args.listen), connect=tuple(args.connect), config_file=args.config or "")
    if args.listen:  # none named: loopback (contract.zenoh_io.open_session), or what the json5 file says
        try:
            check_zenoh_listeners(cfg)
        except ConfigError as exc:
            raise SystemExit(f"cotrans router: --listen {exc.problem}") from None
    stop = _signal_event()
    session = open_session(cfg)
    if args.rt_priority:  # Zenoh's threads exist now; the router has no others
        from contract.realtime import enter_realtime

        print(f"zenoh router: {enter_realtime(args.rt_priority, whole_process=True)}", flush=True)
    print(f"zenoh router {session.info.zid()} listening on {list(args.listen) or '(config)'}", flush=True)
    try:
        stop.wait()
    finally:
        session.close()
    return 0


def cmd_plot(args: argparse.Namespace) -> int:
    from bridge.plots import plot_file

    try:
        paths = plot_file(args.file, args.out, args.profile, args.robot)
    except (OSError, ValueError) as exc:
        print(f"cotrans plot: {exc}", file=sys.stderr)
        return 2
    for p in paths:
        print(f"wrote {p}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="cotrans", description="human-robot cooperative transport")
    sub = parser.add_subparsers(dest="command", required=True)

    paper = sub.add_parser("paper", help="reproductions of the paper's studies")
    paper_sub = paper.add_subparsers(dest="study", required=True)
    dc = paper_sub.add_parser("dc-motor", help="§6: one-side vs conventional SMC, FSG vs ASG on a DC motor")
    dc.add_argument("--out", required=True, help="directory for fig4.png, fig5.png, fig6.png")
    dc.add_argument("--json", help="also write the table as JSON here")
    dc.add_argument("--duration", type=float, default=6.0, help="simulated time per case (s), default 6")
    dc.set_defaults(func=cmd_paper_dc_motor)

    profile = sub.add_parser("profile", help="controller profiles")
    profile_sub = profile.add_subparsers(dest="action", required=True)
    show = profile_sub.add_parser("show", help="print a profile as it resolves")
    show.add_argument("--profile", help="a profile TOML file (default: the paper's §8.2 set)")
    show.add_argument("--set", action="append", default=[], metavar="NAME=VALUE", help="override one field")
    show.set_defaults(func=cmd_profile_show)

    ft = sub.add_parser("ft", help="stream an ATI Net F/T over RDT and print wrench and link statistics")
    ft.add_argument("--sensor", required=True, help="HOST or HOST:PORT of the sensor (RDT port 49152 by default)")
    ft.add_argument("--http-port", type=int, default=80, help="its web server, for netftapi2.xml (default 80)")
    ft.add_argument("--rate", type=int, help="set the box's RDT output rate first (Hz, 1–7000)")
    ft.add_argument("--duration", type=float, help="stop after this many seconds")
    ft.add_argument("--bias", action="store_true", help="hardware-bias the sensor after starting")
    ft.add_argument("--buffered", action="store_true", help="buffered streaming (several records per datagram)")
    ft.add_argument("--json", action="store_true",
                    help="print the final statistics as one JSON object. Without the box's web page the stream "
                         "is read in raw counts (calibration_missing says why); exit 1 if --rate or --bias "
                         "fails, 2 if no stream comes")
    ft.add_argument("--counts-per-force", type=float, help="override cfgcpf when the box has no HTTP")
    ft.add_argument("--counts-per-torque", type=float, help="override cfgcpt when the box has no HTTP")
    ft.add_argument("--force-unit", default="N", help="units of the override (default N)")
    ft.add_argument("--torque-unit", default="Nm", help="units of the override (default Nm)")
    ft.set_defaults(func=cmd_ft)

    em = sub.add_parser("emulate-ft", help="run the emulated Net F/T alone")
    em.add_argument("--host", default="127.0.0.1", help="address to bind (default 127.0.0.1)")
    em.add_argument("--port", type=int, default=49152, help="RDT UDP port (default 49152)")
    em.add_argument("--http-port", type=int, default=8080, help="HTTP port (default 8080; -1 = no HTTP)")
    em.add_argument("--rate", type=int, default=1000, help="RDT output rate in Hz (default 1000)")
    em.add_argument("--records-per-datagram", type=int, default=1, help="RDT buffer size, 1–40 (default 1)")
    em.add_argument("--wrench", type=float, nargs=6, default=[0.0] * 6, metavar="W", help="constant wrench, N and N·m")
    em.set_defaults(func=cmd_emulate_ft)

    ec = sub.add_parser("emulate", help="run the emulated cell (PyBullet Sawyer, Net F/T, ROS master) with a scenario")
    ec.add_argument("--config", help="emulator settings TOML (fields of sim_backend.emulator.EmulatorSettings)")
    ec.add_argument("--set", action="append", default=[], metavar="NAME=VALUE", help="override one settings field")
    ec.add_argument("--scenario", help="scenario name (experiment1, experiment2, push_release) or TOML file")
    ec.add_argument("--faults", help="fault spec, e.g. rdt.loss=0.05,joint_command.latency_ms=20")
    ec.add_argument("--host", help="address every endpoint binds (default 127.0.0.1)")
    ec.add_argument("--rdt-port", type=int, help="RDT UDP port (default 49152; 0 = free)")
    ec.add_argument("--http-port", type=int, help="Net F/T HTTP port (default 8080; 0 = free; -1 = none)")
    ec.add_argument("--ros-port", type=int, help="ROS master port (default 11311; 0 = free)")
    ec.add_argument("--rate", type=int, help="RDT output rate in Hz (default 1000)")
    ec.add_argument("--seed", type=int, help="seed of the sensor noise and the fault draws (default 0)")
    ec.add_argument("--robot", help="the <robot> of the Zenoh key space (default sawyer)")
    ec.add_argument("--connect", action="append", help="Zenoh endpoint to connect to (default tcp/127.0.0.1:7447)")
    ec.add_argument("--listen", action="append", help="Zenoh endpoint to listen on (default tcp/127.0.0.1:0)")
    ec.add_argument("--plant", default="realistic", help=PLANT_HELP)
    ec.set_defaults(func=cmd_emulate)

    dm = sub.add_parser("demo", help="the full stack on the emulator: a scenario, its figures and results")
    dm.add_argument("--scenario", default="experiment1", help="scenario name or file (default experiment1)")
    dm.add_argument("--faults", help="fault spec for the emulator's links")
    dm.add_argument("--out", default="demo-out", help="directory for the MCAP, the figures and the profile")
    dm.add_argument("--json", help="also write the results as JSON here")
    dm.add_argument("--lockstep", action="store_true",
                    help="headless: controller in-process on a simulated clock, no sockets (fast)")
    dm.add_argument("--input-timeout", type=float, default=0.2,
                    help="stale-input timeout of controller and bridge in s (default 0.2; a cell uses 0.1)")
    dm.add_argument("--plant", default="realistic", help=PLANT_HELP)
    dm.set_defaults(func=cmd_demo)

    fm = sub.add_parser("faults", help="the fault matrix: push_release once per fault, with a report table")
    fm.add_argument("--quick", action="store_true", help="a representative subset (CI)")
    fm.add_argument("--out", default="out/faults", help="directory for faults.md, faults.json and the profile")
    fm.add_argument("--json", help="also write the report as JSON here")
    fm.add_argument("--md", help="also put the table into this Markdown file, between its fault-matrix markers")
    fm.add_argument("--only", help="run only cells whose name contains this, e.g. 'RDT loss'")
    fm.add_argument("--input-timeout", type=float, default=0.2,
                    help="stale-input timeout of controller and bridge in s (default 0.2, as the demo)")
    fm.add_argument("--plant", default="realistic", help=PLANT_HELP)
    fm.set_defaults(func=cmd_faults)

    rm = sub.add_parser("robustness", help="the robustness matrix: each plant and hand disturbance in lockstep, "
                                           "with a table and a heat map")
    rm.add_argument("--quick", action="store_true", help="a small subset (the test suite)")
    rm.add_argument("--only", help="run only cells whose name contains this, e.g. 'velocity noise' or 'experiment2'")
    rm.add_argument("--out", default="out/robustness", help="directory for robustness.{md,json,png}")
    rm.add_argument("--json", help="also write the report as JSON here")
    rm.add_argument("--md", help="also put the table into this Markdown file, between its robustness-matrix markers")
    rm.add_argument("--plant", default="realistic", help="plant profile the cells run on (default realistic)")
    rm.add_argument("--workers", type=int, default=2, help="worker processes (default 2)")
    rm.set_defaults(func=cmd_robustness)

    sk = sub.add_parser("soak", help="minutes of guided motion with moderate faults: memory, sockets, threads, timing")
    sk.add_argument("--minutes", type=float, default=10.0, help="length of the motion (default 10)")
    sk.add_argument("--faults", help="fault spec (default: 2%% loss on every link, 5±1 ms on the robot's links; '' for none)")
    sk.add_argument("--out", default="out/soak", help="directory for soak.json, the scenario and the profile")
    sk.add_argument("--json", help="also write the report as JSON here")
    sk.set_defaults(func=cmd_soak)

    rb = sub.add_parser("robot", help="talk to a Sawyer over ROS 1 and print its state and joint states")
    rb.add_argument("--master", required=True, help="the robot's ROS master URI, e.g. http://sawyer.local:11311")
    rb.add_argument("--advertise", default="127.0.0.1", help="the IP of this machine that the robot can reach")
    rb.add_argument("--enable", action="store_true",
                    help="enable the arm (needs /robot/state). Exit 1 if the enable fails or no joint states "
                         "come; a missing /robot/state alone is reported, not fatal; exit 2 if the master fails")
    rb.add_argument("--duration", type=float, help="stop after this many seconds")
    rb.add_argument("--tcp", action="store_true", help="joint states over TCPROS instead of UDPROS")
    rb.add_argument("--json", action="store_true", help="print the final statistics as one JSON object")
    rb.set_defaults(func=cmd_robot)

    er = sub.add_parser("emulate-robot", help="run the emulated ROS master and Sawyer alone")
    er.add_argument("--host", default="127.0.0.1", help="address to bind and advertise (default 127.0.0.1)")
    er.add_argument("--port", type=int, default=11311, help="master port (default 11311; 0 picks one)")
    er.set_defaults(func=cmd_emulate_robot)

    dm = sub.add_parser("daemon", help="the bridge daemon: Net F/T and Sawyer on Zenoh, with watchdogs")
    dm.add_argument("--config", help="site TOML (see site.toml)")
    dm.add_argument("--set", action="append", default=[], metavar="NAME=VALUE", help="override one field")
    dm.set_defaults(func=cmd_daemon)

    dr = sub.add_parser("doctor", help="preflight of the robot network with the daemon's settings: sensor, robot, Zenoh")
    dr.add_argument("--config", help="site TOML (see site.toml), as for `cotrans daemon`")
    dr.add_argument("--set", action="append", default=[], metavar="NAME=VALUE", help="override one field")
    dr.add_argument("--sample-s", type=float, default=2.0, help="how long to sample each stream (s, default 2)")
    dr.add_argument("--json", action="store_true",
                    help='one JSON object {"ok", "checks": [{"name", "ok", "detail", "fix"}]}; exit 1 if a check fails')
    dr.set_defaults(func=cmd_doctor)

    ct = sub.add_parser("controller", help="the controller process over Zenoh")
    ct.add_argument("--config", help="loop TOML (fields of controller.loop.LoopConfig)")
    ct.add_argument("--set", action="append", default=[], metavar="NAME=VALUE", help="override one field")
    ct.set_defaults(func=cmd_controller)

    for name, helptext in (("record", "record every cotrans key into MCAP"), ("monitor", "live view of every cotrans key")):
        p = sub.add_parser(name, help=helptext)
        if name == "record":
            p.add_argument("file", help="the .mcap file to write")
        p.add_argument("--duration", type=float, help="stop after this many seconds")
        p.add_argument("--connect", action="append", default=[], help="Zenoh endpoint(s) (default tcp/127.0.0.1:7447)")
        p.add_argument("--mode", default="peer", help="Zenoh mode (peer or client)")
        p.add_argument("--robot", default="sawyer", help="the <robot> of the key space")
        p.add_argument("--zenoh-config", help="a zenoh json5 file for this session (an identity under the secure profile)")
        p.add_argument("--profile", help="controller profile TOML for the Foxglove view (tool offsets, level-1 "
                                         "reference and bounds; default: the paper's)")
        if name == "record":
            p.add_argument("--no-view", action="store_true",
                           help="leave out the Foxglove view's topics (/tf, /robot_description, /markers, /constraints)")
        if name == "monitor":
            p.add_argument("--json", action="store_true", help="one JSON line per second")
            p.add_argument("--foxglove", action="store_true",
                           help="also serve the cell live to Foxglove over its WebSocket protocol")
            p.add_argument("--port", type=int, default=8765, help="the Foxglove WebSocket port (default 8765; 0 = free)")
            p.add_argument("--foxglove-host", default="127.0.0.1",
                           help="the address the Foxglove server binds (default 127.0.0.1; a wildcard is refused)")
        p.set_defaults(func=cmd_record if name == "record" else cmd_monitor)

    rs = sub.add_parser("reset", help="reset the latched protective stops of the bridge and the controller")
    rs.add_argument("--robot", default="sawyer", help="the <robot> of the key space")
    rs.add_argument("--only", choices=("bridge", "controller"), help="reset one of them only")
    rs.add_argument("--connect", action="append", default=[], help="Zenoh endpoint(s) (default tcp/127.0.0.1:7447)")
    rs.add_argument("--mode", default="peer", help="Zenoh mode (peer or client)")
    rs.add_argument("--zenoh-config", help="a zenoh json5 file (deploy/zenoh/client-operator.json5 under the secure profile)")
    rs.add_argument("--timeout", type=float, default=5.0, help="how long to wait for both answers (s, default 5)")
    rs.add_argument("--json", action="store_true",
                    help='one JSON object {"ok", "replies", "missing"}. Exit 0 if all cleared (or had nothing), '
                         "1 if one refused (the cause is still there), 2 if one did not answer")
    rs.set_defaults(func=cmd_reset)

    rt = sub.add_parser("router", help="a Zenoh router (Python session in router mode) for multi-host cells")
    rt.add_argument("--listen", action="append", default=[],
                    help="endpoint to listen on, an interface's address, e.g. tcp/192.168.1.10:7447 (default loopback)")
    rt.add_argument("--connect", action="append", default=[], help="another router to connect to")
    rt.add_argument("--config", help="a zenoh json5 file (e.g. deploy/zenoh/router-secure.json5)")
    rt.add_argument("--rt-priority", type=int, default=0, choices=range(100), metavar="0-99",
                    help="SCHED_FIFO priority of the router's threads (0: the normal scheduler); "
                         "the controller's commands cross it")
    rt.set_defaults(func=cmd_router)

    pl = sub.add_parser("plot", help="figures like the paper's Figs. 9–14 from a recorded MCAP file")
    pl.add_argument("file", help="an MCAP file from cotrans record")
    pl.add_argument("--out", required=True, help="directory for the PNG files")
    pl.add_argument("--profile", help="the controller profile used (bounds and thresholds); default: paper")
    pl.add_argument("--robot", default="sawyer", help="the <robot> of the key space")
    pl.set_defaults(func=cmd_plot)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    return int(args.func(args))


if __name__ == "__main__":
    raise SystemExit(main())
