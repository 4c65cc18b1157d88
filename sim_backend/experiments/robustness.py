"""``cotrans robustness``: the paper's claim under a real arm's disturbances, one lockstep run per cell.

Each *cell* is one disturbance at one level on one scenario (``experiment1``,
``experiment2``, ``push_release``; constant yaw torque, fast twist and random pushes on their own
scenarios), run headless in lockstep (:func:`sim_backend.experiments.lockstep.run_lockstep`: the controller
in-process on a simulated clock) on the plant profile (``realistic`` by default) with the cell's
dotted overrides on :class:`sim_backend.world.physics.WorldConfig` (``{"velocity_loop.noise_rad_s": 0.003}``),
and the scenario played faster, harder or with a payload where the cell says so. After the scenario
ends the run goes on for :data:`AFTER_S` so the tool's rest can be judged over 10 s with no hand on it.

Every metric comes from the world's ground truth (the trace: the true tool pose and speed):

* **deviation**: the largest deviation of each constrained angle from the first grasp on, against the
  bound plus the chattering band (eq. 20) the controller reports (:attr:`RunFacts.band_deg`);
* **activity**: the fraction of grasped ticks with level 1 and with level 2 active;
* **rest**: from the last release to the first instant after which the tool stays below 5 mm/s;
* **travel**: the tool's path length while no hand is on it — from 1 s after each release (the rest
  criterion covers the coast) to the next grasp or the end — per 10 s of such time;
* **stops**: the controller's protective stops and their reasons;
* **ride** (:mod:`sim_backend.experiments.ride`): while a hand holds the handle, the tool's acceleration,
  its height's oscillation, the whirl share of its velocity's power and the shot glass's spill margin.

A cell passes when all six hold: within bound + band; at rest within :data:`REST_WITHIN_S` of release;
under :data:`TRAVEL_LIMIT_M` of travel per 10 s with no hand; no stop, except in a cell meant to stop,
which must stop (each stop has its reason); the glass does not spill (spill margin ≥ 0, where the
scenario carries it, its ``payload``, on a plate it holds level); the whirl share
is at most :data:`sim_backend.experiments.ride.WHIRL_SHARE_LIMIT`. A *stress* row (a hand harsher than
the physiological default) is run and reported the same way, but the count of passed cells leaves it out. A cell whose overrides name a field the plant does not
have yet is kept in the table as *unavailable*, with the reason, and never run.
"""

from __future__ import annotations

import json
import math
import multiprocessing
import sys
import time
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Callable, Iterable, TextIO

import numpy as np

from sim_backend.experiments.results import STILL_SPEED_MPS, RunFacts, put_between_markers, summarize
from sim_backend.experiments.ride import WHIRL_SHARE_LIMIT
from sim_backend.experiments.robustness_map import heat_map
from sim_backend.world.scenario import Scenario, ScenarioError, load_scenario, scaled
from sim_backend.world.truth import TraceSample

SCENARIOS = ("experiment1", "experiment2", "push_release")
"""The scenarios every plant and hand disturbance runs on."""
REST_WITHIN_S = 1.0
"""The tool must be below 5 mm/s (:data:`sim_backend.experiments.results.STILL_SPEED_MPS`) within this long of
release (s)."""
TRAVEL_LIMIT_M = 0.01
"""Largest travel allowed per :data:`TRAVEL_PER_S` with no hand on the tool (m)."""
TRAVEL_PER_S = 10.0
"""Travel is reported per this much hand-free time (s)."""
COAST_S = REST_WITHIN_S
"""Travel is counted from this long after a release (s): the coast to rest is the rest criterion's."""
AFTER_S = 10.0
"""Simulated time after the scenario's last step (s), so the hand-free window lasts at least 10 s."""
DEFAULT_PLANT = "realistic"
"""The plant profile the cells run on (``sim_backend/world/plants/<name>.toml``; WorldConfig defaults if absent)."""
WORKERS = 2
"""Worker processes (this machine has two cores)."""
IDEAL_HAND = {"operator.hand_mass_kg": 0.0, "operator.hand_inertia_kg_m2": 0.0, "operator.reflex_share": 0.0,
              "operator.voluntary_gain": 0.0, "operator.reaction_delay_s": 0.0, "operator.tremor_force_n": 0.0,
              "operator.tremor_force_fraction": 0.0, "operator.stiffness_variation": 0.0}
"""Overrides that make the hand an exact spring-damper (:meth:`sim_backend.world.hand.OperatorConfig.ideal`)."""


class RobustnessError(ValueError):
    """A cell that cannot be run as defined; the message names the cell and the field."""


@dataclass(frozen=True)
class Scale:
    """An override value given as a multiple of the plant profile's own value (elementwise for arrays)."""

    factor: float

    def resolve(self, default: Any) -> Any:
        if isinstance(default, (tuple, list)):
            return tuple(v * self.factor for v in default)
        return default * self.factor


@dataclass(frozen=True)
class Cell:
    """One disturbance at one level on one scenario."""

    disturbance: str
    """The row group, e.g. ``velocity noise``."""
    level: str
    """The level as the report shows it, e.g. ``3 mrad/s``."""
    scenario: str
    """A scenario name for :func:`sim_backend.world.scenario.load_scenario`."""
    world: tuple[tuple[str, Any], ...] = ()
    """Dotted overrides on the plant's WorldConfig (name, value or :class:`Scale`)."""
    speed: float = 1.0
    """Hand speed scale (:func:`sim_backend.world.scenario.scaled`)."""
    wrench: float = 1.0
    """Push wrench scale."""
    payload: bool | None = None
    """Carry the payload whatever the scenario says (None: as the scenario says)."""
    expect_stop: bool = False
    """The cell is meant to end in a protective stop (it then passes only if it stops, with a reason)."""
    stress: bool = False
    """A stress row (a harsher hand than the physiological default): reported honestly, but it need not
    pass, and the matrix's count of passed cells leaves it out."""
    plant: str = DEFAULT_PLANT
    """The plant profile."""
    seed: int = 0
    """WorldConfig.seed."""
    unavailable: str = ""
    """Why the cell cannot run (a field the plant does not have yet); empty when it can."""
    tuned: bool = False
    """The plant differs from the default one (its servo, sensor, payload or joints): the cell runs with the
    profile ``cotrans identify`` and ``cotrans tune`` make on it (:mod:`sim_backend.experiments.tuned_cell`),
    as that robot's user would, and once with the default profile, whose verdict the table shows beside."""

    @property
    def name(self) -> str:
        return f"{self.disturbance} {self.level} · {self.scenario}".replace("  ", " ")


# --- the table ------------------------------------------------------------------------------------------


def _rows() -> list[tuple[str, list[tuple[str, dict[str, Any]]], tuple[str, ...]]]:
    """(disturbance, [(level, cell fields)], scenarios), in report order."""
    from sim_backend.world.hand import profile_overrides

    alternating = lambda b: tuple(b if i % 2 == 0 else -b for i in range(7))  # noqa: E731
    top = lambda mps: {name: round(mps / max(s.speed_mps for s in load_scenario(name).steps  # noqa: E731
                                                 if s.action == "move"), 6) for name in SCENARIOS}
    return [
        ("none", [("", {})], SCENARIOS),
        ("ideal plant and hand", [("", {"plant": "ideal", "world": IDEAL_HAND})], SCENARIOS),
        ("velocity noise", [(f"{x * 1e3:g} mrad/s", {"world": {"velocity_loop.noise_rad_s": x}})
                            for x in (0.001, 0.003, 0.01)], SCENARIOS),
        ("velocity bias", [(f"±{x * 1e3:g} mrad/s", {"world": {"velocity_loop.bias_rad_s": alternating(x)}})
                           for x in (0.005, 0.02)], SCENARIOS),
        ("stiction", [(f"{x * 1e3:g} mrad/s", {"world": {"velocity_loop.stiction_rad_s": x}})
                      for x in (0.005, 0.02)], SCENARIOS),
        ("servo bandwidth", [(f"{x:g} Hz", {"world": {"velocity_loop.bandwidth_hz": x}, "tuned": True})
                             for x in (15.0, 8.0)],
         SCENARIOS),
        ("command delay", [(f"{x * 1e3:g} ms", {"world": {"velocity_loop.command_delay_s": x}}) for x in (0.01, 0.02, 0.04)],
         SCENARIOS),
        ("joint stiffness", [(f"× {x:g}", {"world": {"elasticity.stiffness_nm_rad": Scale(x)}, "tuned": True})
                             for x in (0.5, 0.25)],
         SCENARIOS),
        ("gravity-model error", [(f"{x:+.0%}", {"world": {"gravity_model.mass_error": x}}) for x in (-0.10, 0.10)],
         SCENARIOS),
        ("F/T drift", [(f"× {x:g}", {"world": {"sensor.force_drift_n_10min": Scale(x),
                                                "sensor.torque_drift_nm_10min": Scale(x)}, "tuned": True})
                       for x in (10.0, 30.0)],
         SCENARIOS),
        ("F/T noise", [(f"× {x:g}", {"world": {"sensor.force_noise_n": Scale(x), "sensor.torque_noise_nm": Scale(x)},
                                     "tuned": True}) for x in (4.0, 10.0)], SCENARIOS),
        ("tremor", [(f"{x:g} N", {"world": {"operator.tremor_force_n": x}}) for x in (0.1, 0.3)], SCENARIOS),
        ("reaction delay", [("voluntary 250 ms", {"world": {"operator.voluntary_delay_s": 0.25}}),
                            ("reflexes 30 + 100 ms", {"world": {"operator.short_latency_s": 0.03,
                                                                "operator.long_latency_s": 0.1}})], SCENARIOS),
        ("reflex share", [("55 %", {"world": {"operator.reflex_share": 0.55}, "stress": True})], SCENARIOS),
        ("delayed-impedance hand", [("half of 300 N/m 100 ms late", {"world": profile_overrides("delayed_impedance"),
                                                                    "stress": True})], SCENARIOS),
        ("stiff grip", [(f"{k:g} N/m", {"world": {**profile_overrides("stiff_grip"), "operator.stiffness_n_m": k,
                                                  "operator.damping_n_s_m": 0.05 * k}, "stress": True})
                        for k in (1000.0, 2000.0)], SCENARIOS),
        ("chasing hand", [("200 ms, gain 1", {"world": profile_overrides("chasing"), "stress": True})], SCENARIOS),
        ("payload", [(f"{x:g} kg", {"payload": True, "world": {"tool.payload_mass_kg": x}, "tuned": True})
                     for x in (0.3, 0.6)],
         SCENARIOS),
        ("hand speed", [(f"{x:g} m/s", {"speed_by_scenario": top(x)}) for x in (0.05, 0.2, 0.3)], SCENARIOS),
        ("constant yaw torque", [(f"{0.4 * x:g} N·m", {"wrench": x}) for x in (0.75, 1.0, 1.5)], ("yaw_torque",)),
        ("fast twist", [(f"150° in {5 / x:g} s", {"speed": x}) for x in (0.5, 1.0)], ("fast_twist",)),
        ("random pushes", [(f"seed {k}", {"scenario": f"random_pushes:{k}"}) for k in range(3)], ("random_pushes",)),
    ]


def matrix(plant: str = DEFAULT_PLANT) -> list[Cell]:
    """Every cell of the matrix, in report order; cells naming fields the plant lacks are marked unavailable."""
    from sim_backend.world.physics import WorldConfig

    cells: list[Cell] = []
    for disturbance, levels, scenarios in _rows():
        for level, fields in levels:
            for scenario in scenarios:
                spec = dict(fields)
                by_scenario = spec.pop("speed_by_scenario", {})
                speed = by_scenario.get(scenario, spec.pop("speed", 1.0))
                name = spec.pop("scenario", scenario)
                world = tuple(spec.pop("world", {}).items())
                cell_plant = spec.pop("plant", plant)
                missing = [n for n, _ in world if missing_field(WorldConfig, n)]
                why = (f"WorldConfig has no {', '.join(repr(n) for n in missing)} yet (the realistic plant does not "
                       f"model it)") if missing else ""
                cells.append(Cell(disturbance, level, name, world, speed=speed, plant=cell_plant, unavailable=why,
                                  **spec))
    return cells


QUICK = ("none · push_release", "ideal plant and hand · push_release", "velocity noise 3 mrad/s · push_release",
         "constant yaw torque 0.4 N·m · yaw_torque")
"""The ``--quick`` subset (the test suite): both plants at rest after a push, noise, and a yaw torque."""


def quick_matrix(plant: str = DEFAULT_PLANT) -> list[Cell]:
    by_name = {c.name: c for c in matrix(plant)}
    return [by_name[n] for n in QUICK]


def select(cells: list[Cell], only: str) -> list[Cell]:
    """The cells whose name contains ``only`` (case-insensitive)."""
    return [c for c in cells if only.lower() in c.name.lower()]


# --- dotted overrides on WorldConfig ----------------------------------------------------------------------


def missing_field(cls: type, dotted: str) -> str:
    """Why ``dotted`` is not a field path of the settings class ``cls`` ("" when it is), as the loader
    words it (:func:`contract.settings.field_type`)."""
    from contract.errors import ConfigError
    from contract.settings import field_type

    try:
        field_type(cls, dotted)
    except ConfigError as exc:
        return str(exc)
    return ""


def world_for(cell: Cell) -> Any:
    """The cell's :class:`~sim_backend.world.physics.WorldConfig`: plant profile + overrides, validated.

    A :class:`Scale` is resolved on the profile's own value.

    Raises:
        RobustnessError: naming the cell and the field that is unknown, mistyped or out of range.
    """
    from contract.errors import ConfigError
    from contract.settings import get_field
    from sim_backend.world.physics import load_plant

    try:
        base = load_plant(cell.plant)
        overrides: dict[str, Any] = {"seed": cell.seed}
        for name, value in cell.world:
            overrides[name] = value.resolve(get_field(base, name)) if isinstance(value, Scale) else value
        return load_plant(cell.plant, overrides)
    except ConfigError as exc:
        raise RobustnessError(f"cell {cell.name!r}: its plant overrides are refused: {exc}") from None


def scenario_for(cell: Cell) -> Scenario:
    """The cell's scenario: loaded, scaled, with the payload if the cell carries one."""
    try:
        sc = scaled(load_scenario(cell.scenario), speed=cell.speed, wrench=cell.wrench)
    except ScenarioError as exc:
        raise RobustnessError(f"cell {cell.name!r}: {exc}") from None
    return sc if cell.payload is None else replace(sc, payload=cell.payload)


# --- the metrics ------------------------------------------------------------------------------------------


def hand_free_travel(trace: list[TraceSample], coast_s: float = COAST_S) -> tuple[float, float]:
    """(path length in m, duration in s) of the tool's true position while no hand is on it, from
    ``coast_s`` after each release to the next grasp or the end of the trace; before the first grasp
    does not count (the controller may still be pre-positioning)."""
    if not trace:
        return 0.0, 0.0
    t = np.array([s.t for s in trace])
    pos = np.array([s.position for s in trace])
    grasped = np.array([s.grasped for s in trace])
    if not grasped.any():
        return 0.0, 0.0
    free = ~grasped
    free[: int(np.argmax(grasped))] = False
    releases = np.flatnonzero(grasped[:-1] & ~grasped[1:]) + 1
    for r in releases:
        free[r:] &= ~((t[r:] - t[r]) < coast_s)
    both = free[1:] & free[:-1]  # a segment counts when the hand is off at both of its ends
    path = float(np.linalg.norm(np.diff(pos, axis=0), axis=1)[both].sum())
    duration = float(np.diff(t)[both].sum())
    return path, duration


@dataclass
class CellResult:
    """What one cell measured; :meth:`row` is its JSON form."""

    cell: Cell
    max_dev_deg: dict[str, float] = field(default_factory=dict)
    limit_deg: dict[str, float] = field(default_factory=dict)
    """Bound + band per constrained angle (deg)."""
    band_deg: dict[str, float] = field(default_factory=dict)
    level1_frac: float = 0.0
    level2_frac: float = 0.0
    released: bool = False
    rest_s: float | None = None
    """Release to rest (s); None if the tool never stayed below 5 mm/s."""
    travel_m: float = 0.0
    travel_window_s: float = 0.0
    stops: list[str] = field(default_factory=list)
    ride: dict[str, Any] = field(default_factory=dict)
    """:meth:`sim_backend.experiments.ride.Ride.as_dict` of the run (empty before it ran)."""
    carries_glass: bool = True
    """The scenario carries the shot glass (its ``payload``) on a plate the task holds level
    (:func:`plate_level`): only then can the glass spill. Otherwise (push-and-release carries
    nothing, experiment 2 holds the plate 30° tilted by design) the figure is reported, unjudged."""
    settle_timeouts: int = 0
    sim_s: float = 0.0
    wall_s: float = 0.0
    error: str = ""
    default: "CellResult | None" = None
    """A tuned cell's run with the default profile (None for the others: they ran with it)."""
    tuned: dict[str, Any] = field(default_factory=dict)
    """A tuned cell's identified figures and tuned choices (:meth:`TunedProfile.summary`)."""

    @property
    def travel_per_10s_m(self) -> float | None:
        """Travel per 10 s with no hand on the tool (m); None with no hand-free time."""
        if self.travel_window_s <= 0:
            return None
        return self.travel_m * TRAVEL_PER_S / self.travel_window_s

    @property
    def within_bounds(self) -> bool:
        return bool(self.max_dev_deg) and all(d <= self.limit_deg[a] for a, d in self.max_dev_deg.items())

    @property
    def at_rest(self) -> bool:
        return self.released and self.rest_s is not None and self.rest_s <= REST_WITHIN_S

    @property
    def still(self) -> bool:
        per = self.travel_per_10s_m
        return per is not None and per < TRAVEL_LIMIT_M

    @property
    def glass_holds(self) -> bool:
        """The shot glass did not spill (a run that carries none, or that no hand ever held, holds)."""
        margin = self.ride.get("spill_margin")
        return not self.carries_glass or margin is None or margin >= 0.0

    @property
    def smooth(self) -> bool:
        """The whirl share is within :data:`WHIRL_SHARE_LIMIT` (None: too short to tell, passes)."""
        share = self.ride.get("whirl_share")
        return share is None or share <= WHIRL_SHARE_LIMIT

    @property
    def stops_ok(self) -> bool:
        if self.cell.expect_stop:
            return bool(self.stops) and all(self.stops)
        return not self.stops

    @property
    def failures(self) -> list[str]:
        """The criteria that failed, by name (empty when the cell passes)."""
        if self.cell.unavailable:
            return []
        if self.error:
            return ["error"]
        out = []
        if not self.within_bounds:
            out.append("angles")
        if not self.at_rest:
            out.append("rest")
        if not self.still:
            out.append("travel")
        if not self.stops_ok:
            out.append("stop" if not self.cell.expect_stop else "no stop")
        if not self.glass_holds:
            out.append("spill")
        if not self.smooth:
            out.append("whirl")
        return out

    @property
    def passed(self) -> bool | None:
        """True or False; None for an unavailable cell."""
        return None if self.cell.unavailable else not self.failures

    @property
    def severity(self) -> float:
        """The worst criterion as a fraction of its limit (≤ 1 passes; a wrong stop or no rest counts 2)."""
        if self.cell.unavailable or self.error:
            return math.nan
        parts = [d / self.limit_deg[a] for a, d in self.max_dev_deg.items()] or [2.0]
        parts.append(2.0 if self.rest_s is None or not self.released else self.rest_s / REST_WITHIN_S)
        per = self.travel_per_10s_m
        parts.append(2.0 if per is None else per / TRAVEL_LIMIT_M)
        if not self.stops_ok:
            parts.append(2.0)
        if self.carries_glass and self.ride.get("spill_margin") is not None:
            parts.append(1.0 - self.ride["spill_margin"])  # the rise over the freeboard
        if self.ride.get("whirl_share") is not None:
            parts.append(self.ride["whirl_share"] / WHIRL_SHARE_LIMIT)
        return float(max(parts))

    def row(self) -> dict[str, Any]:
        c = self.cell
        per = self.travel_per_10s_m
        return {
            "name": c.name, "disturbance": c.disturbance, "level": c.level, "scenario": c.scenario, "plant": c.plant,
            "overrides": {k: (f"× {v.factor:g}" if isinstance(v, Scale) else v) for k, v in c.world},
            "speed_scale": c.speed, "wrench_scale": c.wrench, "payload": c.payload, "expect_stop": c.expect_stop,
            "stress": c.stress,
            "available": not c.unavailable, "unavailable": c.unavailable or None,
            "pass": self.passed, "failures": self.failures,
            "max_dev_deg": {k: round(v, 4) for k, v in self.max_dev_deg.items()},
            "limit_deg": {k: round(v, 4) for k, v in self.limit_deg.items()},
            "band_deg": {k: round(v, 4) for k, v in self.band_deg.items()},
            "within_bounds": self.within_bounds if not c.unavailable else None,
            "level1_active_frac": round(self.level1_frac, 4), "level2_active_frac": round(self.level2_frac, 4),
            "released": self.released, "rest_s": None if self.rest_s is None else round(self.rest_s, 3),
            "travel_per_10s_mm": None if per is None else round(per * 1e3, 2),
            "travel_window_s": round(self.travel_window_s, 2),
            "safety_stops": list(self.stops), "settle_timeouts": self.settle_timeouts,
            "ride": {k: (round(v, 4) if isinstance(v, float) else v) for k, v in self.ride.items()},
            "carries_glass": self.carries_glass,
            "severity": None if math.isnan(self.severity) else round(self.severity, 3),
            "sim_s": round(self.sim_s, 2), "wall_s": round(self.wall_s, 1), "error": self.error or None,
            "profile": "tuned" if c.tuned else "default", "tuned": self.tuned or None,
            "default_profile": None if self.default is None else {
                k: v for k, v in self.default.row().items()
                if k in ("pass", "failures", "max_dev_deg", "limit_deg", "rest_s", "travel_per_10s_mm", "safety_stops",
                         "error")},
        }


def measure(result: CellResult, trace: list[TraceSample], facts: RunFacts) -> CellResult:
    """Fill ``result``'s metrics from a run's ground-truth trace and the controller's facts."""
    s = summarize(trace, facts)
    result.max_dev_deg = dict(s["max_dev_deg"])
    result.band_deg = dict(s["band_deg"])
    result.limit_deg = {a: s["bound_deg"][a] + s["band_deg"].get(a, 0.0) for a in result.max_dev_deg}
    result.level1_frac, result.level2_frac = s["level1_active_frac"], s["level2_active_frac"]
    result.released, result.rest_s = s["released"], s["stop_time_s"]
    result.travel_m, result.travel_window_s = hand_free_travel(trace)
    result.stops = list(s["safety_stops"])
    result.ride = dict(s["ride"])
    return result


def plate_level(config: Any, within_deg: float = 1.0) -> bool:
    """Whether the task holds the plate level (level 1's roll and pitch references within ``within_deg``
    of Sawyer's 180° and 0): only then does a glass ride on it. Experiment 2 holds it 30° tilted, so
    its payload is a load, not a glass."""
    ref = config.level1.ref_deg
    return abs((ref[0] - 180.0 + 180.0) % 360.0 - 180.0) <= within_deg and abs(ref[1]) <= within_deg


def run_cell(cell: Cell) -> CellResult:
    """Run one cell in lockstep and measure it; never raises for what it measures (errors go in the row)."""
    from sim_backend.experiments.demo import SETTLE_ALLOWANCE_S, scenario_config
    from sim_backend.experiments.lockstep import run_lockstep

    result = CellResult(cell)
    if cell.unavailable:
        return result
    t0 = time.monotonic()
    if cell.tuned:
        result.default = run_cell(replace(cell, tuned=False))
    try:
        world = world_for(cell)
        scenario = scenario_for(cell)
        if cell.tuned:
            from sim_backend.experiments.tuned_cell import tuned_scenario_config

            config, profile = tuned_scenario_config(scenario, world)
            result.tuned = profile.summary()
        else:
            config = scenario_config(scenario, world=world)
        result.carries_glass = scenario.payload and plate_level(config)
        limit = scenario.scripted_duration() + SETTLE_ALLOWANCE_S + AFTER_S
        run = run_lockstep(scenario, config, world, max_s=limit, after_done_s=AFTER_S)
        result.sim_s, result.settle_timeouts = run.sim_s, run.settle_timeouts
        if run.trace and run.trace[-1].phase != "done":
            result.error = f"the scenario did not finish within {limit:.0f} s of simulated time"
        measure(result, run.trace, run.facts)
    except Exception as exc:  # one broken cell must not take the matrix down; the row says what happened
        result.error = result.error or f"{type(exc).__name__}: {exc}"
    result.wall_s = time.monotonic() - t0
    return result


# --- the whole matrix -------------------------------------------------------------------------------------


def check(cells: Iterable[Cell]) -> None:
    """Refuse, before anything runs, a runnable cell whose overrides or scenario cannot be used."""
    for cell in cells:
        if not cell.unavailable:
            world_for(cell)
            scenario_for(cell)


def run_matrix(cells: list[Cell], out: Path, stream: TextIO = sys.stdout, workers: int = WORKERS,
               runner: Callable[[Cell], CellResult] = run_cell) -> dict[str, Any]:
    """Run every cell in ``workers`` processes with a progress bar; write ``robustness.json``,
    ``robustness.md`` and the heat map ``robustness.png`` into ``out``; return the report."""
    check(cells)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.monotonic()
    runnable = [c for c in cells if not c.unavailable]
    results: dict[Cell, CellResult] = {c: CellResult(c) for c in cells if c.unavailable}
    print(f"cotrans robustness: {len(runnable)} cells to run ({len(cells) - len(runnable)} unavailable) "
          f"in {workers} worker(s)", file=stream, flush=True)
    done = 0
    for r in _results(runnable, workers, runner):
        done += 1
        results[r.cell] = r
        bar = int(30 * done / max(len(runnable), 1))
        print(f"[{'#' * bar}{'.' * (30 - bar)}] {done}/{len(runnable)} {r.cell.name}: "
              f"{'pass' if r.passed else 'FAIL'} — {one_line(r.row())}", file=stream, flush=True)
    rows = [results[c].row() for c in cells]
    ran = [r for r in rows if r["available"] and not r["stress"]]
    stress = [r for r in rows if r["available"] and r["stress"]]
    default_pass = lambda r: bool((r["default_profile"] or r)["pass"])  # noqa: E731
    doc = {"plant": cells[0].plant if cells else DEFAULT_PLANT,
           "criteria": {"rest_within_s": REST_WITHIN_S, "still_speed_mps": STILL_SPEED_MPS,
                        "travel_limit_m_per_10s": TRAVEL_LIMIT_M, "coast_s": COAST_S, "after_s": AFTER_S,
                        "spill_margin_min": 0.0, "whirl_share_max": WHIRL_SHARE_LIMIT},
           "cells": rows, "passed": sum(bool(r["pass"]) for r in ran), "total": len(ran),
           "tuned_cells": sum(r["profile"] == "tuned" for r in ran),
           "default_passed": sum(default_pass(r) for r in ran), "default_stress_passed": sum(map(default_pass, stress)),
           "stress_passed": sum(bool(r["pass"]) for r in stress), "stress_total": len(stress),
           "unavailable": sum(not r["available"] for r in rows), "wall_s": round(time.monotonic() - t0, 1)}
    (out / "robustness.json").write_text(json.dumps(doc, indent=2) + "\n")
    (out / "robustness.md").write_text(markdown(doc))
    heat_map(doc, out / "robustness.png")
    print(f"{doc['passed']}/{doc['total']} cells passed ({doc['default_passed']} with the default profile in every "
          f"cell), {doc['stress_passed']}/{doc['stress_total']} stress cells ({doc['unavailable']} unavailable) in "
          f"{doc['wall_s']:.0f} s; "
          f"wrote {out / 'robustness.md'}, {out / 'robustness.json'} and {out / 'robustness.png'}",
          file=stream, flush=True)
    return doc


def _results(cells: list[Cell], workers: int, runner: Callable[[Cell], CellResult]) -> Iterable[CellResult]:
    if workers <= 1 or len(cells) <= 1:
        yield from map(runner, cells)
        return
    # spawn: a fresh interpreter per worker (no PyBullet client or numba state inherited from this one)
    with multiprocessing.get_context("spawn").Pool(min(workers, len(cells))) as pool:
        yield from pool.imap_unordered(runner, cells)


def one_line(row: dict[str, Any]) -> str:
    """A cell's outcome in one line."""
    if not row["available"]:
        return f"unavailable: {row['unavailable']}"
    if row["error"]:
        return f"error: {row['error'][:300]}"
    dev = ", ".join(f"{k} {v:.2f}/{row['limit_deg'][k]:.2f}°" for k, v in row["max_dev_deg"].items())
    rest = "no release" if not row["released"] else "never at rest" if row["rest_s"] is None else f"rest {row['rest_s']:.2f} s"
    travel = "—" if row["travel_per_10s_mm"] is None else f"{row['travel_per_10s_mm']:.1f} mm/10 s"
    stops = ", ".join(row["safety_stops"]) or "no stop"
    return (f"{dev}; L1 {100 * row['level1_active_frac']:.0f} % L2 {100 * row['level2_active_frac']:.0f} %; "
            f"{rest}; travel {travel}; {stops}; ride {ride_text(row.get('ride') or {})}")


def ride_text(ride: dict[str, Any]) -> str:
    """A cell's ride in a few words: acceleration RMS/p99, height, whirl share, spill margin."""
    if ride.get("acc_rms_mps2") is None:
        return "—"
    whirl = "—" if ride.get("whirl_share") is None else f"{ride['whirl_share']:.2f}"
    return (f"a {ride['acc_rms_mps2']:.2f}/{ride['acc_p99_mps2']:.2f} m/s², z {1e3 * ride['height_pp_m']:.1f} mm, "
            f"whirl {whirl}, glass {ride['spill_margin']:+.2f}")


def markdown(doc: dict[str, Any]) -> str:
    """The report table."""
    c = doc["criteria"]
    lines = [f"{doc['passed']}/{doc['total']} cells passed on the {doc['plant']} plant, and "
             f"{doc.get('stress_passed', 0)}/{doc.get('stress_total', 0)} stress cells (harsher hands, not counted) "
             f"({doc['unavailable']} unavailable). "
             f"Pass: every constrained angle within bound + band; below {c['still_speed_mps'] * 1e3:g} mm/s within "
             f"{c['rest_within_s']:g} s of release; under {c['travel_limit_m_per_10s'] * 1e3:g} mm of travel per 10 s "
             f"with no hand on the tool; no stop unless the cell is meant to stop; the shot glass does not spill "
             f"(margin ≥ 0); whirl share ≤ {c.get('whirl_share_max', WHIRL_SHARE_LIMIT):g}. Ride: acceleration RMS / p99 "
             f"(m/s²), height oscillation (mm), whirl share, spill margin, while a hand holds the handle. "
             f"The {doc.get('tuned_cells', 0)} cells marked *tuned* run on a plant unlike the default one, with the "
             f"profile cotrans identify and cotrans tune make on it; the last column is the default profile's verdict "
             f"there ({doc.get('default_passed', doc['passed'])}/{doc['total']} cells pass with the default profile "
             f"everywhere).",
             "",
             "| disturbance | level | scenario | pass | max dev / (bound + band) (°) | L1 / L2 active | rest after release "
             "| travel, no hand (mm/10 s) | stops | ride | default profile |",
             "|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in doc["cells"]:
        head = f"| {r['disturbance']}{' (stress)' if r.get('stress') else ''} | {r['level'] or '—'} | {r['scenario']} |"
        default = r.get("default_profile")
        beside = "(this run)" if default is None else "yes" if default["pass"] else \
            f"**NO** ({', '.join(default['failures'])})"
        if not r["available"]:
            lines.append(f"{head} n/a | {r['unavailable']} | | | | | | |")
            continue
        if r["error"]:
            lines.append(f"{head} **NO** | error: {r['error'][:200]} | | | | | | {beside} |")
            continue
        dev = "<br>".join(f"{'**' if v > r['limit_deg'][k] else ''}{k} {v:.2f} / {r['limit_deg'][k]:.3f}"
                          f"{'**' if v > r['limit_deg'][k] else ''}" for k, v in r["max_dev_deg"].items())
        rest = ("no release" if not r["released"] else "**never**" if r["rest_s"] is None
                else f"{'**' if r['rest_s'] > c['rest_within_s'] else ''}{r['rest_s']:.2f} s"
                     f"{'**' if r['rest_s'] > c['rest_within_s'] else ''}")
        tr = r["travel_per_10s_mm"]
        travel = "—" if tr is None else f"{'**' if tr >= c['travel_limit_m_per_10s'] * 1e3 else ''}{tr:.1f}" \
                                         f"{'**' if tr >= c['travel_limit_m_per_10s'] * 1e3 else ''}"
        stops = ", ".join(r["safety_stops"]) or "—"
        verdict = ("yes" if r["pass"] else f"**NO** ({', '.join(r['failures'])})") + \
            (" *tuned*" if r.get("profile") == "tuned" else "")
        ride = r.get("ride") or {}
        share = ride.get("whirl_share")
        whirl = "—" if share is None else (f"**{share:.2f}**" if share > WHIRL_SHARE_LIMIT else f"{share:.2f}")
        ride_cell = "—" if ride.get("acc_rms_mps2") is None else (
            f"{ride['acc_rms_mps2']:.2f} / {ride['acc_p99_mps2']:.2f}; {1e3 * ride['height_pp_m']:.1f} mm; {whirl}; "
            + (f"{'**' if ride['spill_margin'] < 0 else ''}{ride['spill_margin']:+.2f}{'**' if ride['spill_margin'] < 0 else ''}"
               if r.get("carries_glass", True) else f"({ride['spill_margin']:+.2f}, no glass)"))
        lines.append(f"{head} {verdict} | {dev} | {100 * r['level1_active_frac']:.0f} % / "
                     f"{100 * r['level2_active_frac']:.0f} % | {rest} | {travel} | {stops} | {ride_cell} | {beside} |")
    return "\n".join(lines) + "\n"


BEGIN, END = "<!-- robustness-matrix:begin -->", "<!-- robustness-matrix:end -->"


def update_document(path: Path, doc: dict[str, Any]) -> None:
    """Put the report table between the robustness-matrix markers of ``path`` (appended if it has none)."""
    put_between_markers(path, BEGIN, END, "`cotrans robustness`", doc["wall_s"], markdown(doc))


def select_cells(quick: bool, only: str | None, plant: str = DEFAULT_PLANT) -> list[Cell]:
    """The cells ``cotrans robustness`` runs (quick subset or all, filtered by ``only``).

    Raises:
        RobustnessError: when ``only`` matches no cell (naming what cell names look like).
    """
    cells = quick_matrix(plant) if quick else matrix(plant)
    if only:
        cells = select(cells, only)
        if not cells:
            raise RobustnessError(f"no cell matches {only!r}; names look like 'velocity noise 3 mrad/s · experiment1'")
    return cells
