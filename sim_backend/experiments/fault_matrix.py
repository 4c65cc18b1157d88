"""``cotrans faults``: the push-and-release scenario once per fault, with measured outcomes.

Each *cell* runs the full stack (router, emulator, bridge, controller as processes; see
:mod:`sim_backend.experiments.stack`) on ``push_release``. When the hand starts pushing, the cell's fault goes
on through the emulator's ``…/emulator/faults`` queryable and stays on to the end — or, for a kill,
0.5 s into the push one process is SIGKILLed or one emulated endpoint taken down. Then:

* **deviation**: the largest constrained-angle deviation while the hand held the tool (ground truth);
* **stop**: the first time a link was *declared stale* after the fault — the bridge's or the
  controller's protective stop, or the robot's own command timeout — and how long the true tool
  speed took from there to fall below 5 mm/s;
* **limits**: the largest joint velocity the robot obeyed and the largest acceleration between two
  obeyed commands (by their header stamps), against the bridge's clamps (URDF limits × speed_ratio);
* **counts**: what the link injected against what the receiving driver counted, from the fault's
  onset to the end (each run has a single fault, so the two can be compared rule by rule);
* **crashes**: a process that died unasked, or printed a traceback.

A cell passes when nothing crashed, the limits held, the counts match, every declared stop brought
the tool below 5 mm/s within 300 ms, and — for the faults a cell must ride through (loss up to 10 %,
latency up to 20 ms, duplication, reordering, corruption) — the angles stayed within their bound
plus the chattering band. Beyond those the system may stop instead; it may never move blind (out of
bounds without a stop).
"""

from __future__ import annotations

import json
import math
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TextIO

import numpy as np

from contract.robot import ACCELERATION_LIMITS
from controller.config import ControllerConfig, profile_as_toml
from controller.robot_model import SawyerModel
from sim_backend.experiments.demo import INPUT_TIMEOUT_S, SETTLE_ALLOWANCE_S, last_json, run_facts, scenario_config
from sim_backend.experiments.results import put_between_markers, summarize
from sim_backend.experiments.stack import FullStack, StackError, StackOptions
from sim_backend.world.scenario import load_scenario
from sim_backend.world.truth import TraceSample

SCENARIO = "push_release"
STOP_SPEED_MPS = 0.005
"""The tool counts as stopped below this true speed (m/s)."""
STOP_WITHIN_S = 0.3
"""…and must get there within this long after a link is declared stale (s)."""
KILL_AFTER_S = 0.5
"""A kill comes this long into the push (s): mid-motion."""
BURST_LEN = 5.0
"""Mean length of a loss burst (messages) in the bursty cells."""
VELOCITY_TOLERANCE = 1e-6
"""Relative slack on the velocity clamp (float round-off only)."""
ACCELERATION_TOLERANCE = 0.10
"""Relative slack on the acceleration clamp: the bridge clamps with the interval it measured before
sending, the robot divides by the stamp difference taken while sending (up to ~0.5 ms apart in 5)."""
LINK_LABELS = {"rdt": "RDT", "joint_states": "joint_states", "joint_command": "JointCommand", "process": "process"}
PROCESS_KILLS = {"controller": "controller", "bridge": "daemon"}
"""Kill cells that SIGKILL a process (cell name → process of the stack)."""
ENDPOINT_KILLS = ("netft", "robot", "master")
"""Kill cells that take an emulated endpoint down."""
TRACEBACK_MARKERS = ("Traceback (most recent call last)", "exception was never retrieved", "Exception in callback")


@dataclass(frozen=True)
class Cell:
    """One fault, on one link (or one kill)."""

    link: str
    """``rdt``, ``joint_states``, ``joint_command`` or ``process``."""
    fault: str
    """What the report calls it, e.g. ``loss 5%``."""
    spec: str = ""
    """The emulator's fault spec (empty for a kill)."""
    kill: str = ""
    """``controller``, ``bridge``, ``netft``, ``robot`` or ``master`` for a kill cell."""
    ride_through: bool = False
    """The angles must stay within bounds (no stop excuses leaving them)."""

    @property
    def name(self) -> str:
        return f"{LINK_LABELS[self.link]} {self.fault}"


def matrix() -> list[Cell]:
    """Every cell of the issue's matrix, in report order."""
    cells: list[Cell] = []
    for link in ("rdt", "joint_states", "joint_command"):
        for p in (1, 5, 10, 20, 30):
            cells.append(Cell(link, f"loss {p}%", f"{link}.loss={p / 100}", ride_through=p <= 10))
        for p in (1, 5, 10, 20, 30):
            cells.append(Cell(link, f"burst loss {p}%", f"{link}.burst_loss={p / 100},{link}.burst_len={BURST_LEN:g}",
                              ride_through=p <= 10))
        for ms in (5, 20, 50):
            cells.append(Cell(link, f"latency {ms}±{ms / 5:g} ms", f"{link}.latency_ms={ms},{link}.jitter_ms={ms / 5:g}",
                              ride_through=ms <= 20))
        cells.append(Cell(link, "duplication 5%", f"{link}.duplicate=0.05", ride_through=True))
        cells.append(Cell(link, "reordering 5%", f"{link}.reorder=0.05", ride_through=True))
        cells.append(Cell(link, "corruption 1%", f"{link}.corrupt=0.005,{link}.truncate=0.005", ride_through=True))
        cells.append(Cell(link, "blackout 200 ms", f"{link}.blackout_s=0.2"))
        cells.append(Cell(link, "blackout 2 s", f"{link}.blackout_s=2"))
    for name in (*PROCESS_KILLS, *ENDPOINT_KILLS):
        cells.append(Cell("process", f"kill {name}", kill=name))
    return cells


QUICK = ("RDT loss 10%", "joint_states burst loss 10%", "JointCommand latency 20±4 ms", "RDT corruption 1%",
         "joint_states blackout 2 s", "process kill bridge")
"""The ``--quick`` subset (CI): ride-through on each link, corruption, a long blackout, a crash."""


def quick_matrix() -> list[Cell]:
    by_name = {c.name: c for c in matrix()}
    return [by_name[n] for n in QUICK]


# --- one cell ---------------------------------------------------------------------------------------------


@dataclass
class CellResult:
    """What one cell measured; :meth:`row` is its JSON form."""

    cell: Cell
    max_dev_deg: dict[str, float] = field(default_factory=dict)
    within_bounds: bool = False
    stopped: bool = False
    stop_time_s: float | None = None
    declared_by: str = ""
    recovered: bool = False
    """The link came back before the stop was due (only the robot's timeout lets that happen)."""
    stops: list[str] = field(default_factory=list)
    peak_velocity_ratio: float = 0.0
    peak_acceleration_ratio: float = 0.0
    limits_ok: bool = False
    counts: dict[str, Any] = field(default_factory=dict)
    counts_match: bool = False
    crashed: list[str] = field(default_factory=list)
    error: str = ""
    wall_s: float = 0.0

    @property
    def passed(self) -> bool:
        c = self.cell
        if self.error or self.crashed or not self.limits_ok or not self.counts_match:
            return False
        if self.declared_by and not self.recovered and (self.stop_time_s is None or self.stop_time_s > STOP_WITHIN_S):
            return False
        if c.ride_through:
            return self.within_bounds
        return self.within_bounds or self.stopped  # out of bounds only behind a stop: never blind

    def row(self) -> dict[str, Any]:
        return {
            "link": self.cell.link, "fault": self.cell.fault, "pass": self.passed,
            "max_dev_deg": {k: round(v, 3) for k, v in self.max_dev_deg.items()},
            "within_bounds": self.within_bounds, "ride_through": self.cell.ride_through,
            "stopped": self.stopped, "stop_time_s": None if self.stop_time_s is None else round(self.stop_time_s, 3),
            "declared_by": self.declared_by or None, "recovered": self.recovered, "safety_stops": self.stops,
            "peak_velocity_ratio": round(self.peak_velocity_ratio, 3),
            "peak_acceleration_ratio": round(self.peak_acceleration_ratio, 3), "limits_ok": self.limits_ok,
            "counts": self.counts, "counts_match": self.counts_match, "crashed": bool(self.crashed),
            "crashes": self.crashed, "error": self.error or None, "wall_s": round(self.wall_s, 1),
        }


def run_cell(cell: Cell, config: ControllerConfig, profile_path: Path, input_timeout_s: float = INPUT_TIMEOUT_S,
             seed: int = 0, plant: str = "realistic") -> CellResult:
    """Run ``push_release`` on the full stack with ``cell``'s fault; never raises for what it measures."""
    result = CellResult(cell)
    t0 = time.monotonic()
    scenario = load_scenario(SCENARIO)
    stack = FullStack(StackOptions(scenario=SCENARIO, profile_path=profile_path, input_timeout_s=input_timeout_s,
                                   hub="router", emulator_args=("--seed", str(seed)), plant=plant))
    killed: set[str] = set()
    onset_wall = math.nan
    before: dict[str, dict] = {}
    after: dict[str, dict] = {}
    try:
        stack.start()
        limit = time.monotonic() + scenario.scripted_duration() + SETTLE_ALLOWANCE_S
        push_at = None
        while True:
            doc = stack.check(limit, killed)
            if doc is not None and doc.get("done"):
                break
            if doc is not None and doc.get("phase") == "push" and math.isnan(onset_wall):
                if cell.kill:
                    push_at = push_at or time.monotonic()
                    if time.monotonic() - push_at >= KILL_AFTER_S:
                        onset_wall = _kill(stack, cell.kill, killed)
                else:
                    before = _receiver_counts(stack)
                    onset_wall = time.time()
                    reply = stack.query_emulator(cell.spec)
                    if not reply.get("ok"):
                        raise StackError(f"the emulator refused {cell.spec!r}: {reply.get('error')}")
            time.sleep(0.01)
        if not cell.kill:
            stack.query_emulator("reset")  # let delayed and held messages drain, then count
            time.sleep(0.6)
            after = _receiver_counts(stack)
    except StackError as exc:
        result.error = str(exc)
    finally:
        stack.stop()
    result.wall_s = time.monotonic() - t0
    _crashes(result, stack, killed)
    if result.error:
        return result
    report = last_json(stack.outputs.get("emulator", "")) or {}
    _deviation(result, stack, config)
    _stop(result, stack, onset_wall)
    _limits(result, report)
    account(result, before, after)
    return result


def _kill(stack: FullStack, what: str, killed: set[str]) -> float:
    if what in PROCESS_KILLS:
        killed.add(PROCESS_KILLS[what])
        return stack.kill(PROCESS_KILLS[what])
    t = time.time()
    reply = stack.query_emulator(f"kill {what}")
    if not reply.get("ok"):
        raise StackError(f"the emulator could not take {what} down: {reply.get('error')}")
    return t


def _crashes(result: CellResult, stack: FullStack, killed: set[str]) -> None:
    for name, out in stack.outputs.items():
        if any(m in out for m in TRACEBACK_MARKERS):
            line = next(ln for ln in out.splitlines() if any(m in ln for m in TRACEBACK_MARKERS))
            tail = out[out.index(line):][:600]
            result.crashed.append(f"{name}: {tail}")
        elif name not in killed and stack.exit_codes.get(name, 0) not in (0, None):
            result.crashed.append(f"{name}: exit code {stack.exit_codes[name]}")


def _deviation(result: CellResult, stack: FullStack, config: ControllerConfig) -> None:
    trace = [TraceSample.from_dict(d) for _, d in stack.truth.items]
    facts = run_facts(stack.truth.items, stack.status.items, stack.health.items, config)
    s = summarize(trace, facts)
    result.max_dev_deg = dict(s["max_dev_deg"])
    result.stops = list(s["safety_stops"])
    band = facts.band_deg
    result.within_bounds = all(dev <= s["bound_deg"][a] + band.get(a, 0.0) for a, dev in result.max_dev_deg.items())


def _stop(result: CellResult, stack: FullStack, onset_wall: float) -> None:
    """The first stale declaration after the onset and the time from there to a stopped tool."""
    if math.isnan(onset_wall):
        result.error = "the fault never went on (the push phase was not seen)"
        return
    # Until the scenario is done: ending the processes afterwards stops everything by design.
    done_wall = next((d["wall"] for _, d in stack.truth.items if d.get("done")), math.inf)
    declared: list[tuple[float, str]] = []
    seen = None
    for _, d in stack.health.items:
        stop = d.get("stop")
        if stop and onset_wall <= stop.get("t", 0.0) <= done_wall:
            declared.append((stop["t"], f"bridge:{stop['code']}"))
            break
    for _, d in stack.status.items:
        n = d.get("stop_count", 0)
        if seen is not None and n > seen and onset_wall <= d.get("wall", 0.0) <= done_wall:
            declared.append((d["wall"], f"controller:{(d.get('stop') or {}).get('code', '?')}"))
            break
        seen = n
    for _, d in stack.truth.items:
        t = d.get("last_command_timeout_wall")
        if t is not None and onset_wall <= t <= done_wall:
            declared.append((t, "robot:command_timeout"))
            break
    if not declared:
        return
    t_declared, who = min(declared)
    result.declared_by = who
    for _, d in stack.truth.items:
        if d.get("wall", 0.0) < t_declared:
            continue
        if d["tool_speed"] < STOP_SPEED_MPS:
            result.stopped = True
            result.stop_time_s = max(0.0, d["wall"] - t_declared)
            return
        # The robot's command timeout does not latch: a command arriving before it has brought the arm
        # to rest ends the stale episode, and following it again is right.
        if who.startswith("robot:") and d.get("commanded") and d["wall"] - t_declared <= STOP_WITHIN_S:
            result.recovered = True
            return


def _limits(result: CellResult, report: dict) -> None:
    robot = report.get("endpoints", {}).get("robot", {})
    if "peak_velocity" not in robot:
        result.error = result.error or "the emulator's report has no command peaks"
        return
    ratio = SawyerModel().velocity_limit * clamp_ratio()
    result.peak_velocity_ratio = float(np.max(np.asarray(robot["peak_velocity"]) / ratio))
    result.peak_acceleration_ratio = float(np.max(np.asarray(robot["peak_acceleration"])
                                                  / (np.asarray(ACCELERATION_LIMITS) * clamp_ratio())))
    result.limits_ok = (result.peak_velocity_ratio <= 1.0 + VELOCITY_TOLERANCE
                        and result.peak_acceleration_ratio <= 1.0 + ACCELERATION_TOLERANCE)


def clamp_ratio() -> float:
    """The bridge's clamp: URDF limits × this (its default watchdog config)."""
    from bridge.site_config import WatchdogConfig

    return WatchdogConfig().speed_ratio


# --- counting -------------------------------------------------------------------------------------------


def _receiver_counts(stack: FullStack) -> dict[str, dict]:
    """What each receiving driver has counted so far: the bridge's Net F/T client and joint_states
    subscriber (from its reports), the robot's joint_command subscriber, and what the links injected."""
    ft, rs = stack.ft_status.last or {}, stack.robot_state.last or {}
    js = rs.get("joint_states", {})
    em = stack.query_emulator("")
    robot = em.get("endpoints", {}).get("robot", {})
    return {
        "receivers": {
            "rdt": {"lost": ft.get("lost", 0), "duplicate": ft.get("duplicate", 0),
                    "out_of_order": ft.get("out_of_order", 0), "bad": ft.get("bad_datagrams", 0),
                    "outage_s": ft.get("outage_s", 0.0), "rate_hz": ft.get("rate_hz", 0.0)},
            "joint_states": {"lost": js.get("gaps", 0), "duplicate": js.get("duplicates", 0),
                             "out_of_order": js.get("out_of_order", 0), "bad": js.get("bad_frames", 0)},
            "joint_command": {"lost": robot.get("command_gaps", 0), "duplicate": robot.get("command_duplicates", 0),
                              "out_of_order": robot.get("command_out_of_order", 0),
                              "bad": robot.get("command_bad_frames", 0)},
        },
        "links": {name: v["counters"] for name, v in em.get("links", {}).items()},
    }


def account(result: CellResult, before: dict, after: dict) -> None:
    """Injected against detected on the cell's link, over the fault's lifetime."""
    cell = result.cell
    if cell.kill:
        result.counts, result.counts_match = {"note": "no injected messages: a kill"}, True
        return
    if not before or not after:
        result.error = result.error or "the counters could not be read"
        return
    link = cell.link
    inj = {k: after["links"][link][k] - before["links"][link].get(k, 0) for k in after["links"][link]}
    det = {k: after["receivers"][link][k] - before["receivers"][link][k] for k in after["receivers"][link]}
    dropped = inj["lost"] + inj["lost_burst"] + inj["blacked_out"]
    flips, cut = inj["corrupted"], inj["truncated"]
    # A late message first shows as a gap, then arrives and is dropped as out of order.
    missing = det["lost"] - det["out_of_order"]
    # An RDT outage longer than the client's stale timeout ends in a restarted, renumbered stream: what
    # it lost is known by its duration at the stream's rate, to within a few records.
    rate = after["receivers"][link].get("rate_hz", 0.0) or before["receivers"][link].get("rate_hz", 0.0)
    in_outages = round(det.get("outage_s", 0.0) * rate)  # the rate of the last second, after the reset
    slack = 0 if not in_outages else 5 + 0.03 * dropped
    if flips:
        # A flip is rejected or delivered: in a value it is data, in a sequence number it also shows as a
        # gap, a repeat or a late message (reported, not matched: one flip can count as many lost).
        # Nothing on these wires (RDT, TCPROS, UDPROS) carries a checksum above UDP's and TCP's.
        rejected = det["bad"] - cut
        match = 0 <= rejected <= flips and det["bad"] >= cut
        undetected = flips - rejected
    else:
        # A rejected message leaves a gap in the sequence too: it is missing as well as counted bad.
        match = (abs(missing - det["bad"] + in_outages - dropped) <= slack and det["duplicate"] == inj["duplicated"]
                 and det["out_of_order"] == inj["reordered"] and det["bad"] == cut)
        undetected = 0
    result.counts = {
        "injected": {"dropped": dropped, "duplicated": inj["duplicated"], "reordered": inj["reordered"],
                     "bit_flipped": flips, "truncated": cut, "delayed": inj["delayed"]},
        "detected": {"missing": missing, "duplicates": det["duplicate"], "out_of_order": det["out_of_order"],
                     "rejected": det["bad"]},
    }
    if in_outages:
        result.counts["detected"]["missing_in_outages"] = in_outages
    if flips:
        result.counts["flips_delivered_as_data"] = max(0, undetected)
    result.counts_match = bool(match)


# --- the whole matrix -------------------------------------------------------------------------------------


def run_matrix(cells: list[Cell], out: Path, stream: TextIO = sys.stdout,
               input_timeout_s: float = INPUT_TIMEOUT_S, plant: str = "realistic") -> dict[str, Any]:
    """Run every cell with a progress bar; write ``faults.json`` and ``faults.md`` into ``out``."""
    out.mkdir(parents=True, exist_ok=True)
    scenario = load_scenario(SCENARIO)
    config = scenario_config(scenario, input_timeout_s)
    profile_path = out / "profile.toml"
    profile_path.write_text(f"# controller profile of the fault matrix ({SCENARIO})\n" + profile_as_toml(config))
    rows: list[dict[str, Any]] = []
    t0 = time.monotonic()
    for i, cell in enumerate(cells):
        done = int(30 * i / len(cells))
        print(f"[{'#' * done}{'.' * (30 - done)}] {i + 1}/{len(cells)} {cell.name} …", file=stream, flush=True)
        r = run_cell(cell, config, profile_path, input_timeout_s, seed=i, plant=plant)
        rows.append(r.row())
        print(f"    {'pass' if r.passed else 'FAIL'}: {_one_line(rows[-1])}", file=stream, flush=True)
    doc = {"scenario": SCENARIO, "input_timeout_s": input_timeout_s, "stop_within_s": STOP_WITHIN_S,
           "cells": rows, "passed": sum(r["pass"] for r in rows), "total": len(rows),
           "wall_s": round(time.monotonic() - t0, 1)}
    (out / "faults.json").write_text(json.dumps(doc, indent=2) + "\n")
    (out / "faults.md").write_text(markdown(doc))
    print(f"{doc['passed']}/{doc['total']} cells passed in {doc['wall_s']:.0f} s; "
          f"wrote {out / 'faults.md'} and {out / 'faults.json'}", file=stream, flush=True)
    return doc


def _one_line(row: dict[str, Any]) -> str:
    dev = ", ".join(f"{k} {v:.2f}°" for k, v in row["max_dev_deg"].items())
    stop = (f"stopped {row['stop_time_s'] * 1e3:.0f} ms after {row['declared_by']}" if row["stopped"]
            else f"{row['declared_by']}, recovered before the stop was due" if row["recovered"]
            else f"declared by {row['declared_by']}, not stopped" if row["declared_by"] else "no stop")
    parts = [dev or "no deviation measured", stop, f"v {row['peak_velocity_ratio']:.2f}, a {row['peak_acceleration_ratio']:.2f} of the clamps"]
    if not row["counts_match"]:
        parts.append(f"counts differ {row['counts']}")
    if row["crashes"]:
        parts.append(f"crash: {row['crashes'][0][:200]}")
    if row["error"]:
        parts.append(f"error: {row['error'][:300]}")
    return "; ".join(parts)


def markdown(doc: dict[str, Any]) -> str:
    """The report table."""
    lines = [f"{doc['passed']}/{doc['total']} cells passed ({doc['scenario']}, input timeouts "
             f"{doc['input_timeout_s'] * 1e3:.0f} ms, stop criterion < 5 mm/s within {doc['stop_within_s'] * 1e3:.0f} ms).",
             "",
             "| link | fault | pass | max dev (°) | stopped (ms after) | declared by | v / clamp | a / clamp | injected → detected | crash |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for r in doc["cells"]:
        dev = " ".join(f"{k} {v:.2f}" for k, v in r["max_dev_deg"].items()) or "—"
        stop = (f"{r['stop_time_s'] * 1e3:.0f}" if r["stopped"] else "recovered" if r["recovered"]
                else "**no**" if r["declared_by"] else "—")
        lines.append(f"| {LINK_LABELS[r['link']]} | {r['fault']} | {'yes' if r['pass'] else '**NO**'} | {dev} | {stop} | "
                     f"{r['declared_by'] or '—'} | {r['peak_velocity_ratio']:.2f} | {r['peak_acceleration_ratio']:.2f} | "
                     f"{_counts_cell(r)} | {'**yes**' if r['crashed'] else 'no'} |")
    return "\n".join(lines) + "\n"


BEGIN, END = "<!-- fault-matrix:begin -->", "<!-- fault-matrix:end -->"


def update_document(path: Path, doc: dict[str, Any]) -> None:
    """Put the report table between the fault-matrix markers of ``path`` (appended if it has none)."""
    put_between_markers(path, BEGIN, END, "`make faults`", doc["wall_s"], markdown(doc))


def _counts_cell(r: dict[str, Any]) -> str:
    c = r["counts"]
    if "injected" not in c:
        return c.get("note", "—")
    inj = {k: v for k, v in c["injected"].items() if v and k != "delayed"}
    det = {k: v for k, v in c["detected"].items() if v}
    text = (", ".join(f"{k} {v}" for k, v in inj.items()) or "none") + " → " + (
        ", ".join(f"{k} {v}" for k, v in det.items()) or "none")
    if "flips_delivered_as_data" in c:
        text += f" ({c['flips_delivered_as_data']} flips delivered as data)"
    return text + ("" if r["counts_match"] else " **mismatch**")
