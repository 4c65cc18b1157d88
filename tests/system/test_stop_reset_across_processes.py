"""One stop model across processes: the emulator, a router, the bridge daemon and the controller each
a process of their own (sim_backend.experiments.stack). A stale sensor latches a stop in the bridge and in the
controller; `cotrans reset` (a process too, over Zenoh) is refused by both while the sensor is still
silent, nothing clears when it comes back, and a second reset clears both and the robot is commanded
again; the monitor says why the cell is stopped and what to do next."""

from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path

import pytest

from controller.config import profile_as_toml
from sim_backend.experiments.demo import scenario_config
from sim_backend.experiments.launch import cli_process
from sim_backend.experiments.launch import stop_process as end
from sim_backend.experiments.stack import FullStack, StackOptions
from sim_backend.world.scenario import load_scenario
from tests.support.waiting import wait_for

pytestmark = pytest.mark.stack

HOLD = """name = "hold"
description = "Nobody touches the handle: the controller holds the tool while the test stops and resets the cell."
payload = false

[controller]
"level1.u_plus" = 0.05
"level3.u_plus" = 0.01

[[steps]]
action = "settle"
seconds = 20.0

[[steps]]
action = "dwell"
seconds = 90.0
label = "hold"
"""


def reset(stack: FullStack) -> tuple[int, dict]:
    """`cotrans reset --json` as its own process against the stack's router: (exit code, its JSON)."""
    out = subprocess.run([sys.executable, "-m", "cotrans.cli", "reset", "--connect", stack.hub_endpoint, "--json"],
                         capture_output=True, text=True, timeout=30)
    return out.returncode, json.loads(out.stdout.strip().splitlines()[-1])


def latch(doc: dict | None) -> dict:
    return (doc or {}).get("latch") or {}


def test_a_stale_sensor_latches_both_processes_and_only_a_reset_after_it_returns_clears_them(tmp_path: Path) -> None:
    scenario_path = tmp_path / "hold.toml"
    scenario_path.write_text(HOLD)
    config = scenario_config(load_scenario(str(scenario_path)), 0.2)
    profile = tmp_path / "profile.toml"
    profile.write_text(profile_as_toml(config))
    stack = FullStack(StackOptions(scenario=str(scenario_path), profile_path=profile, input_timeout_s=0.2, hub="router"))
    monitor = None
    try:
        stack.start()
        wait_for(lambda: (stack.status.last or {}).get("phase") == "engaged"
                 and latch(stack.health.last).get("state") == "engaged", 90, "the controller to engage")
        assert latch(stack.health.last)["stops"] == 0 and latch(stack.status.last)["stops"] == 0

        stack.query_emulator("rdt.blackout_s=4")
        t_fault = time.monotonic()
        wait_for(lambda: latch(stack.health.last).get("stop") and latch(stack.status.last).get("stop"), 5,
                 "both processes to latch a stop")
        assert latch(stack.health.last)["stop"]["code"] == "stale_wrench"
        assert latch(stack.status.last)["stop"]["code"] == "stale_wrench"

        monitor = cli_process("monitor", "--connect", stack.hub_endpoint, "--duration", "3", drain=True)
        rc, doc = reset(stack)  # the sensor is still silent
        assert time.monotonic() - t_fault < 4.0, "the reset came after the blackout; the test is too slow here"
        assert rc == 1 and doc["ok"] is False and doc["missing"] == []
        by = {r["source"]: r for r in doc["replies"]}
        assert by["bridge"]["ok"] is False and by["bridge"]["reason"].startswith("refused: no wrench for")
        assert by["controller"]["ok"] is False and by["controller"]["reason"].startswith("refused: stale_wrench")
        monitor.wait(timeout=15)  # it ends by itself after --duration: let it print every line
        _, monitor_out, _ = end(monitor, timeout_s=15)
        monitor = None
        assert "cell: STOPPED" in monitor_out and "bridge latched stale_wrench" in monitor_out
        assert "next: check the Net F/T" in monitor_out

        wait_for(lambda: time.monotonic() - t_fault > 5.0 and (stack.ft_status.last or {}).get("stale") is False,
                 15, "the sensor to stream again")
        time.sleep(1.0)  # the wrench is fresh again: still nothing clears by itself
        assert latch(stack.health.last)["state"] == "stopped" and latch(stack.status.last)["state"] == "stopped"
        forwarded = stack.health.last["commands"]["forwarded"]

        rc, doc = reset(stack)
        assert rc == 0 and doc["ok"] is True, doc
        assert {r["source"]: r["reason"].split(":")[0] for r in doc["replies"]} == \
            {"bridge": "cleared stale_wrench", "controller": "cleared stale_wrench"}
        wait_for(lambda: (stack.status.last or {}).get("phase") == "engaged"
                 and latch(stack.health.last).get("state") == "engaged"
                 and stack.health.last["commands"]["forwarded"] > forwarded + 20, 30,
                 "the controller to engage and the bridge to forward again")
        assert latch(stack.health.last)["resets"] == 1 and latch(stack.status.last)["resets"] == 1
        assert latch(stack.health.last)["refused"] == 1 and latch(stack.status.last)["refused"] == 1
    finally:
        if monitor is not None:
            end(monitor)
        stack.stop()
