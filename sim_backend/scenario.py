"""Operator scenarios: what the person's hand does, step by step, read from TOML.

A scenario file (``sim_backend/scenarios/<name>.toml``) has a few top-level settings and an array of
``[[steps]]``; each step has an ``action``:

* ``settle`` — wait until the robot is commanded and still (the controller has engaged and finished
  pre-positioning) for ``still_s``; give up after ``seconds`` (counted in ``settle_timeouts``);
* ``grasp`` — take the handle where it is (the spring starts relaxed);
* ``move`` — move the hand by ``by_m`` = [dx, dy, dz] (m, base frame) at ``speed_mps`` with
  ``accel_mps2`` ramps, turning the wrist by ``turn_deg`` about the tool z axis meanwhile;
* ``turn`` — hold the hand still and turn the wrist by ``turn_deg`` in ``seconds``;
* ``dwell`` — hold the hand still for ``seconds``;
* ``release`` — let go of the handle.

Top level: ``name``, ``description``, ``payload`` (carry the shot glass), ``start_q`` (rad, optional),
``operator_stiffness_n_m`` and ``operator_damping_n_s_m`` (optional), ``[disturbances]`` (fields of
:class:`sim_backend.physics.VelocityLoopConfig`: ``stiction_rad_s``, ``bias_rad_s``, ``noise_rad_s``,
``bandwidth_hz``) and ``[controller]`` with profile overrides in the
``cotrans profile show --set`` form (``"level1.ref_deg" = [210.0, 0.0, 0.0]``), which the demo
applies to the controller it starts.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

SCENARIO_DIR = Path(__file__).resolve().parent / "scenarios"
"""Where the named scenarios live."""

ACTIONS = ("settle", "grasp", "move", "turn", "dwell", "release")


class ScenarioError(ValueError):
    """A scenario file that cannot be used; the message names the file and the field."""


@dataclass(frozen=True)
class Step:
    """One step of the operator's script (fields unused by an action keep their defaults)."""

    action: str
    """One of :data:`ACTIONS`."""
    by_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    """``move``: hand displacement (m, base frame)."""
    speed_mps: float = 0.1
    """``move``: cruise speed of the hand (m/s)."""
    accel_mps2: float = 0.3
    """``move``: acceleration and deceleration of the hand (m/s²)."""
    turn_deg: float = 0.0
    """``move``/``turn``: how far the wrist turns about the tool z axis (deg, right-handed); the
    torsional spring of the grip turns that into the yaw torque the sensor feels."""
    seconds: float = 0.0
    """``turn``/``dwell``: duration (s); ``settle``: give-up time (s, 0 = 60)."""
    still_s: float = 0.5
    """``settle``: how long the robot must be still (s)."""
    label: str = ""
    """Phase name shown by the demo (defaults to the action)."""

    @property
    def phase(self) -> str:
        return self.label or self.action

    def duration(self) -> float:
        """Scripted duration (s); ``settle`` has none (it waits for the robot)."""
        if self.action == "move":
            dist = float(np.linalg.norm(self.by_m))
            v, a = self.speed_mps, self.accel_mps2
            if dist <= v * v / a:  # triangular profile: never reaches cruise speed
                return 2.0 * math.sqrt(dist / a)
            return dist / v + v / a
        if self.action in ("turn", "dwell"):
            return self.seconds
        return 0.0


@dataclass(frozen=True)
class Scenario:
    """A parsed scenario file."""

    name: str
    description: str
    steps: tuple[Step, ...]
    payload: bool = False
    start_q: tuple[float, ...] | None = None
    operator_stiffness_n_m: float | None = None
    operator_damping_n_s_m: float | None = None
    controller: dict[str, Any] = field(default_factory=dict)
    """Controller profile overrides (dotted name → value)."""
    disturbances: dict[str, Any] = field(default_factory=dict)
    """Velocity-loop settings of the emulated robot (field → value)."""

    def scripted_duration(self) -> float:
        """Sum of the steps' scripted durations (s), settles excluded."""
        return sum(s.duration() for s in self.steps)


def scenario_names() -> list[str]:
    """The scenarios shipped with cotrans."""
    return sorted(p.stem for p in SCENARIO_DIR.glob("*.toml"))


def load_scenario(name_or_path: str | Path) -> Scenario:
    """A shipped scenario by name (``experiment1``) or any scenario file by path."""
    path = Path(name_or_path)
    if not path.suffix:
        path = SCENARIO_DIR / f"{name_or_path}.toml"
        if not path.is_file():
            raise ScenarioError(f"no scenario named {name_or_path!r}; shipped: {', '.join(scenario_names())}")
    try:
        doc = tomllib.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ScenarioError(f"scenario file not found: {path}") from None
    except UnicodeDecodeError as exc:
        raise ScenarioError(f"{path}: not UTF-8 text ({exc})") from None
    except ValueError as exc:  # TOMLDecodeError, or tomllib's own ValueError for an integer over 4300 digits
        raise ScenarioError(f"{path}: not valid TOML ({exc})") from None
    return parse_scenario(doc, str(path))


def parse_scenario(doc: dict[str, Any], where: str = "scenario") -> Scenario:
    """Build a :class:`Scenario` from a TOML document, refusing unknown or bad fields by name."""
    known = {"name", "description", "payload", "start_q", "operator_stiffness_n_m", "operator_damping_n_s_m",
             "controller", "disturbances", "steps"}
    for key in doc:
        if key not in known:
            raise ScenarioError(f"{where}: unknown field {key!r} (known: {', '.join(sorted(known))})")
    raw_steps = doc.get("steps")
    if not isinstance(raw_steps, list) or not raw_steps:
        raise ScenarioError(f"{where}: needs at least one [[steps]] entry")
    step_fields = {f for f in Step.__dataclass_fields__}
    steps = []
    for i, raw in enumerate(raw_steps):
        at = f"{where}: steps[{i}]"
        if not isinstance(raw, dict):
            raise ScenarioError(f"{at}: a step is a table with an action, got {raw!r}")
        unknown = set(raw) - step_fields
        if unknown:
            raise ScenarioError(f"{at}: unknown field(s) {sorted(unknown)}")
        action = raw.get("action")
        if action not in ACTIONS:
            raise ScenarioError(f"{at}: action must be one of {ACTIONS}, got {action!r}")
        values = dict(raw)
        if "by_m" in values:
            by = values["by_m"]
            if not (isinstance(by, list) and len(by) == 3):
                raise ScenarioError(f"{at}: by_m must be three numbers [dx, dy, dz] in m, got {by!r}")
            values["by_m"] = tuple(_number(x, f"{at}: by_m[{j}]") for j, x in enumerate(by))
        for name in ("speed_mps", "accel_mps2", "turn_deg", "seconds", "still_s"):
            if name in values:
                values[name] = _number(values[name], f"{at}: {name}")
        if not isinstance(values.get("label", ""), str):
            raise ScenarioError(f"{at}: label must be a string, got {values['label']!r}")
        step = Step(**values)
        if step.speed_mps <= 0 or step.accel_mps2 <= 0:
            raise ScenarioError(f"{at}: speed_mps and accel_mps2 must be positive")
        if step.seconds < 0 or step.still_s < 0:
            raise ScenarioError(f"{at}: seconds and still_s cannot be negative")
        steps.append(step)
    start_q = doc.get("start_q")
    if start_q is not None:
        if not (isinstance(start_q, list) and len(start_q) == 7):
            raise ScenarioError(f"{where}: start_q must list the 7 joint positions (rad)")
        start_q = tuple(_number(x, f"{where}: start_q[{j}]") for j, x in enumerate(start_q))
    payload = doc.get("payload", False)
    if not isinstance(payload, bool):
        raise ScenarioError(f"{where}: payload must be true or false, got {payload!r}")
    controller = doc.get("controller", {})
    if not isinstance(controller, dict):
        raise ScenarioError(f"{where}: [controller] must be a table of profile overrides")
    disturbances = doc.get("disturbances", {})
    allowed = {"stiction_rad_s", "bias_rad_s", "noise_rad_s", "bandwidth_hz"}
    if not isinstance(disturbances, dict) or set(disturbances) - allowed:
        raise ScenarioError(f"{where}: [disturbances] takes only {', '.join(sorted(allowed))}")
    bias = disturbances.get("bias_rad_s")
    if bias is not None and not (isinstance(bias, list) and len(bias) == 7):
        raise ScenarioError(f"{where}: disturbances.bias_rad_s must list 7 joint velocity biases (rad/s)")
    world: dict[str, Any] = {}
    for k, v in disturbances.items():
        at = f"{where}: disturbances.{k}"
        if k == "bias_rad_s":
            world[k] = tuple(_number(x, f"{at}[{j}]") for j, x in enumerate(v))
            continue
        world[k] = _number(v, at)  # the other three are one number each
        if world[k] < 0 or (k == "bandwidth_hz" and world[k] == 0):
            raise ScenarioError(f"{at} must be {'positive' if k == 'bandwidth_hz' else '≥ 0'}, got {v!r}")
    return Scenario(
        name=str(doc.get("name", Path(where).stem)),
        description=str(doc.get("description", "")),
        steps=tuple(steps),
        payload=payload,
        start_q=start_q,
        operator_stiffness_n_m=_positive_or_none(doc, "operator_stiffness_n_m", where),
        operator_damping_n_s_m=_positive_or_none(doc, "operator_damping_n_s_m", where),
        controller=dict(controller),
        disturbances=world,
    )


def _positive_or_none(doc: dict[str, Any], name: str, where: str) -> float | None:
    value = doc.get(name)
    if value is None:
        return None
    number = _number(value, f"{where}: {name}")
    if number < 0:
        raise ScenarioError(f"{where}: {name} must be a number ≥ 0, got {value!r}")
    return number


def _number(value: Any, what: str) -> float:
    """A TOML number as a finite float; bools, text, overflowing integers, nan and inf are refused."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ScenarioError(f"{what} must be a number, got {value!r}")
    try:
        number = float(value)
    except OverflowError:
        raise ScenarioError(f"{what} must be a finite number, got an integer too large for a float") from None
    if not math.isfinite(number):
        raise ScenarioError(f"{what} must be a finite number, got {value!r}")
    return number


@dataclass
class HandCommand:
    """The runner's output for one instant."""

    grasped: bool
    target: np.ndarray
    """Hand position (m, base frame)."""
    velocity: np.ndarray
    """Hand velocity (m/s, base frame)."""
    turn_rad: float
    """Wrist turn since the grasp about the tool z axis (rad)."""
    turn_rate: float
    """Its rate (rad/s)."""
    phase: str
    step: int
    """Index of the current step (len(steps) when done)."""
    done: bool


class ScenarioRunner:
    """Plays a scenario against the world's time; call :meth:`update` every physics step.

    The runner only sees what a person would: where the handle is, whether the robot moves and
    whether it is under command. Scenario time starts at the first call.
    """

    def __init__(self, scenario: Scenario) -> None:
        self.scenario = scenario
        self.index = 0
        self.step_start = 0.0
        self.grasped = False
        self.hand = np.zeros(3)
        self.hand_start = np.zeros(3)
        self.turn = 0.0
        self.turn_start = 0.0
        self.still_since: float | None = None
        self.settle_timeouts = 0
        self.events: list[tuple[float, str]] = []
        """(time, phase) of each step as it starts, and (time, "done") at the end."""
        self._started = False

    @property
    def done(self) -> bool:
        return self.index >= len(self.scenario.steps)

    def _advance(self, t: float, handle: np.ndarray) -> None:
        self.index += 1
        self.step_start = t
        self.hand_start = self.hand.copy()
        self.turn_start = self.turn
        self.still_since = None
        self._enter(t, handle)

    def _enter(self, t: float, handle: np.ndarray) -> None:
        if self.done:
            self.events.append((t, "done"))
            return
        step = self.scenario.steps[self.index]
        self.events.append((t, step.phase))
        if step.action == "grasp":
            self.grasped = True
            self.hand = handle.copy()
            self.hand_start = handle.copy()
            self.turn = self.turn_start = 0.0
        elif step.action == "release":
            self.grasped = False

    def update(self, t: float, handle: np.ndarray, moving: bool, commanded: bool) -> HandCommand:
        """The hand at time ``t`` (s) given the handle position (m), whether the robot moves, and
        whether it is receiving commands."""
        if not self._started:
            self._started = True
            self.hand = handle.copy()
            self.hand_start = handle.copy()
            self.step_start = t
            self._enter(t, handle)
        velocity = np.zeros(3)
        turn_rate = 0.0
        while not self.done:
            step = self.scenario.steps[self.index]
            elapsed = t - self.step_start
            if step.action in ("grasp", "release"):
                self._advance(t, handle)
                continue
            if step.action == "settle":
                if commanded and not moving:
                    self.still_since = t if self.still_since is None else self.still_since
                else:
                    self.still_since = None
                timeout = step.seconds or 60.0
                if (self.still_since is not None and t - self.still_since >= step.still_s) or elapsed >= timeout:
                    if elapsed >= timeout:
                        self.settle_timeouts += 1
                    self._advance(t, handle)
                    continue
                break
            if elapsed >= step.duration():
                if step.action == "move":
                    self.hand = self.hand_start + np.asarray(step.by_m)
                if step.action in ("move", "turn"):
                    self.turn = self.turn_start + math.radians(step.turn_deg)
                self._advance(t, handle)
                continue
            total = math.radians(step.turn_deg)
            if step.action == "move":
                dist = float(np.linalg.norm(step.by_m))
                s, v = _trapezoid(elapsed, dist, step.speed_mps, step.accel_mps2)
                direction = np.asarray(step.by_m) / max(dist, 1e-12)
                self.hand = self.hand_start + direction * s
                velocity = direction * v
                frac = s / dist if dist > 0 else elapsed / step.duration()
                self.turn = self.turn_start + total * frac
                turn_rate = total * (v / dist if dist > 0 else 1.0 / step.duration())
            elif step.action == "turn":
                u = elapsed / step.duration()
                self.turn = self.turn_start + total * (3 * u * u - 2 * u**3)
                turn_rate = total * 6 * u * (1 - u) / step.duration()
            break
        phase = "done" if self.done else self.scenario.steps[self.index].phase
        return HandCommand(self.grasped, self.hand.copy(), velocity, self.turn, turn_rate, phase, self.index, self.done)


def _trapezoid(t: float, dist: float, v: float, a: float) -> tuple[float, float]:
    """Distance and speed at time ``t`` along a rest-to-rest trapezoidal profile."""
    if dist <= v * v / a:
        t_half = math.sqrt(dist / a)
        if t < t_half:
            return 0.5 * a * t * t, a * t
        td = min(2 * t_half - t, t_half)
        return dist - 0.5 * a * max(td, 0.0) ** 2, a * max(td, 0.0)
    t_acc = v / a
    total = dist / v + t_acc
    if t < t_acc:
        return 0.5 * a * t * t, a * t
    if t < total - t_acc:
        return 0.5 * a * t_acc**2 + v * (t - t_acc), v
    td = max(total - t, 0.0)
    return dist - 0.5 * a * td * td, a * td
