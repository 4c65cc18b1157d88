"""End to end: emulated Net F/T and Sawyer, the bridge daemon and the controller as four processes
over real sockets and a real Zenoh session; commands flow, a watchdog fires, SIGTERM is clean."""

from __future__ import annotations

import json
import tempfile
import time
from pathlib import Path

import pytest

from contract.cdr import JointStateCdr
from contract.zenoh_io import Keys, ZenohConfig, open_session
from sim_backend.experiments.launch import cli_process as spawn
from sim_backend.experiments.launch import free_port, start_emulated_ft, start_emulated_robot
from sim_backend.experiments.launch import stop_process as end
from tests.support.waiting import wait_for

pytestmark = pytest.mark.usefixtures("compiled_law")  # starts the bridge and the controller as processes


def check_recording(path: Path, keys: Keys) -> None:
    """The MCAP file is complete and its CDR channels decode with mcap_ros2, as Foxglove would."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        summary = reader.get_summary()
        assert summary is not None and summary.statistics.message_count > 100
        topics = {c.topic for c in summary.channels.values()}
        assert {keys.wrench, keys.joint_states, keys.cmd, keys.health, keys.controller_status} <= topics
        seen = set()
        for schema, channel, message, decoded in reader.iter_decoded_messages(topics=[keys.wrench, keys.joint_states]):
            seen.add(channel.topic)
            if channel.topic == keys.joint_states:
                assert list(decoded.name)[0] == "right_j0"
            if len(seen) == 2:
                break
        assert seen == {keys.wrench, keys.joint_states}


@pytest.mark.stack
def test_commands_flow_end_to_end_then_a_stale_sensor_stops_the_robot_and_sigterm_is_clean() -> None:
    ft, rdt_port, http_port = start_emulated_ft("--http-port", "0", "--rate", "1000")
    robot, master = start_emulated_robot()
    procs = [ft, robot]
    try:
        zport = free_port()
        daemon = spawn("daemon", "--set", "sensor.host=127.0.0.1", "--set", f"sensor.rdt_port={rdt_port}",
                       "--set", f"sensor.http_port={http_port}", "--set", f"robot.master_uri={master}",
                       "--set", "robot.advertise_host=127.0.0.1", "--set", f'zenoh.listen=["tcp/127.0.0.1:{zport}"]')
        procs.append(daemon)
        endpoint = f"tcp/127.0.0.1:{zport}"
        controller = spawn("controller", "--set", f'zenoh.connect=["{endpoint}"]')
        procs.append(controller)
        mcap_path = Path(tempfile.mkdtemp()) / "run.mcap"
        recorder = spawn("record", str(mcap_path), "--connect", endpoint)
        procs.append(recorder)

        keys = Keys()
        health: list[dict] = []
        status: list[dict] = []
        cmds: list[JointStateCdr] = []
        session = open_session(ZenohConfig(listen=(), connect=(endpoint,)))
        subs = [
            session.declare_subscriber(keys.health, lambda s: health.append(json.loads(s.payload.to_string()))),
            session.declare_subscriber(keys.controller_status, lambda s: status.append(json.loads(s.payload.to_string()))),
            session.declare_subscriber(keys.cmd, lambda s: cmds.append(JointStateCdr.decode(bytes(s.payload.to_bytes())))),
        ]
        try:
            wait_for(lambda: status and status[-1]["phase"] == "engaged", 40, "the controller to engage")
            wait_for(lambda: health and health[-1]["state"] == "engaged" and health[-1]["commands"]["forwarded"] > 50,
                     20, "the bridge to forward commands")
            wait_for(lambda: len(cmds) > 50, 10, "commands on the cmd key")
            assert cmds[-1].name[0] == "right_j0" and len(cmds[-1].velocity) == 7
            assert health[-1]["watchdogs"]["controller_alive"] is True
            # The monitor joins the running cell (started with the others, its 3 s could end before the
            # cell is up on a slow machine), and sees it before the sensor goes.
            monitor = spawn("monitor", "--json", "--duration", "3", "--connect", endpoint, drain=True)
            procs.append(monitor)
            wait_for(lambda: any(keys.wrench in ln and keys.controller_status in ln for ln in monitor.output_lines),
                     15, "the monitor to see the wrench and the controller's status")

            t_kill = time.monotonic()
            end(ft)  # the sensor goes away
            wait_for(lambda: health[-1]["stop"] is not None, 5, "a protective stop")
            stopped_after = time.monotonic() - t_kill
            assert health[-1]["stop"]["code"] == "stale_wrench"
            assert stopped_after < 0.1 + 0.3  # wrench timeout + the health report period and slack
            wait_for(lambda: not any(health[-1]["commands"]["last_sent"]), 3, "the command to ramp to zero")
        finally:
            for s in subs:
                s.undeclare()
            session.close()

        monitor.wait(timeout=15)  # it stops by itself after --duration 3: let it print every line
        rc_m, out_m, _ = end(monitor, timeout_s=15)
        lines = [json.loads(ln) for ln in out_m.splitlines() if ln.startswith("{")]
        assert lines and any(keys.wrench in ln and keys.controller_status in ln for ln in lines)
        assert max(ln.get(keys.joint_states, {}).get("rate_hz", 0) for ln in lines) > 50

        rc_rec, out_rec, dt_rec = end(recorder)
        assert rc_rec == 0 and dt_rec < 2.0
        check_recording(mcap_path, keys)
        from cotrans.cli import main

        figs = mcap_path.parent / "figs"
        assert main(["plot", str(mcap_path), "--out", str(figs)]) == 0
        pngs = sorted(figs.glob("fig*.png"))
        assert [p.name.split("_")[0] for p in pngs] == ["fig10", "fig11", "fig12", "fig13", "fig14", "fig9"]
        assert all(p.stat().st_size > 10_000 for p in pngs)

        rc_c, out_c, dt_c = end(controller)
        rc_d, out_d, dt_d = end(daemon)
        assert rc_c == 0 and rc_d == 0, out_c + out_d
        assert dt_d < 2.0, f"daemon took {dt_d:.2f} s to stop"
        rc_r, out_r, _ = end(robot)
        final = json.loads([ln for ln in out_r.splitlines() if ln.startswith("{")][-1])
        assert final["commands_received"] > 50
    finally:
        for p in procs:
            if p.poll() is None:
                end(p)


@pytest.mark.parametrize(
    ("argv", "field"),
    [
        (["daemon", "--set", "watchdog.speed_ratio=2"], "watchdog.speed_ratio"),
        (["daemon", "--set", "sensor.hots=1.2.3.4"], "sensor.hots"),
        (["daemon", "--set", "robot.command_timeout_s=3"], "robot.command_timeout_s"),
        (["controller", "--set", "zenoh.mode=broker"], "zenoh.mode"),
    ],
)
def test_a_bad_config_stops_start_up_naming_the_field(argv, field) -> None:
    from cotrans.cli import main

    with pytest.raises(SystemExit) as info:
        main(argv)
    assert field in str(info.value)
