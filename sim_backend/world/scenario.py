"""Operator scenarios: what the person's hand does, step by step, read from TOML.

A scenario file (``sim_backend/world/scenarios/<name>.toml``) has a few top-level settings and an array of
``[[steps]]``; each step has an ``action``:

* ``settle`` — wait until the robot is commanded and still (the controller has engaged and finished
  pre-positioning) for ``still_s``; give up after ``seconds`` (counted in ``settle_timeouts``);
* ``grasp`` — take the handle where it is (the spring starts relaxed);
* ``move`` — move the hand by ``by_m`` = [dx, dy, dz] (m, base frame) at ``speed_mps`` with
  ``accel_mps2`` ramps, turning the wrist by ``turn_deg`` about the tool z axis meanwhile;
* ``turn`` — hold the hand still and turn the wrist by ``turn_deg`` in ``seconds``;
* ``dwell`` — hold the hand still for ``seconds``;
* ``push`` — push with a constant ``force_n`` = [fx, fy, fz] (N, base frame) and ``torque_nm`` about the
  tool z axis (N·m) for ``seconds``, whatever the handle does (the paper's operator), reaching it from
  the previous push's wrench (or none) in ``ramp_s``; the hand must hold the handle. After a push the
  hand takes the handle where it is, as a fresh grasp;
* ``release`` — let go of the handle.

Top level: ``name``, ``description``, ``payload`` (carry the shot glass), ``start_q`` (rad, optional),
``operator_stiffness_n_m`` and ``operator_damping_n_s_m`` (optional), ``[disturbances]`` (fields of
:class:`sim_backend.world.physics.VelocityLoopConfig`: ``stiction_rad_s``, ``bias_rad_s``, ``noise_rad_s``,
``bandwidth_hz``, ``command_delay_s``) and ``[controller]`` with profile overrides in the
``cotrans profile show --set`` form (``"level1.ref_deg" = [210.0, 0.0, 0.0]``), which the demo
applies to the controller it starts.

:func:`scaled` plays a scenario with the hand faster or slower (and its pushes harder or softer), and
:func:`random_pushes` generates seeded random pushes (``load_scenario("random_pushes:SEED")``).
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

SCENARIO_DIR = Path(__file__).resolve().parent / "scenarios"
"""Where the named scenarios live."""

ACTIONS = ("settle", "grasp", "move", "turn", "dwell", "push", "release")
PUSH_FIELDS = ("force_n", "torque_nm", "ramp_s")
MAX_MOVE_M = 10.0
"""The longest ``move`` a scenario may script (m): several times any arm's reach, so a typo in by_m is
refused instead of being timed (a move of 1e308 m took an infinite duration)."""
"""Step fields that only a ``push`` takes."""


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
    """``turn``/``dwell``/``push``: duration (s); ``settle``: give-up time (s, 0 = 60)."""
    force_n: tuple[float, float, float] = (0.0, 0.0, 0.0)
    """``push``: the constant force the hand applies (N, base frame)."""
    torque_nm: float = 0.0
    """``push``: the constant torque about the tool z axis (N·m, right-handed)."""
    ramp_s: float = 0.1
    """``push``: time to reach ``force_n``/``torque_nm`` from the wrench before (s; smoothstep): a person
    cannot step a force in much less."""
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
        if self.action in ("turn", "dwell", "push"):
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
    """A shipped scenario by name (``experiment1``), any scenario file by path, or ``random_pushes[:SEED]``
    (generated by :func:`random_pushes`)."""
    text = str(name_or_path)
    if text == RANDOM_PUSHES or text.startswith(RANDOM_PUSHES + ":"):
        seed = text.partition(":")[2] or "0"
        if not seed.isdigit():
            raise ScenarioError(f"{text}: the random pushes' seed after ':' must be a whole number ≥ 0")
        return random_pushes(int(seed))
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
    holding = False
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
        misplaced = sorted(set(values) & set(PUSH_FIELDS)) if action != "push" else []
        if misplaced:
            raise ScenarioError(f"{at}: {', '.join(misplaced)} only apply to a push, not to {action!r}")
        if "by_m" in values:
            by = values["by_m"]
            if not (isinstance(by, list) and len(by) == 3):
                raise ScenarioError(f"{at}: by_m must be three numbers [dx, dy, dz] in m, got {by!r}")
            values["by_m"] = tuple(_number(x, f"{at}: by_m[{j}]") for j, x in enumerate(by))
        if "force_n" in values:
            force = values["force_n"]
            if not (isinstance(force, list) and len(force) == 3):
                raise ScenarioError(f"{at}: force_n must be three numbers [fx, fy, fz] in N (base frame), got {force!r}")
            values["force_n"] = tuple(_number(x, f"{at}: force_n[{j}]") for j, x in enumerate(force))
        for name in ("speed_mps", "accel_mps2", "turn_deg", "seconds", "still_s", "torque_nm", "ramp_s"):
            if name in values:
                values[name] = _number(values[name], f"{at}: {name}")
        if not isinstance(values.get("label", ""), str):
            raise ScenarioError(f"{at}: label must be a string, got {values['label']!r}")
        step = Step(**values)
        if step.speed_mps <= 0 or step.accel_mps2 <= 0:
            raise ScenarioError(f"{at}: speed_mps and accel_mps2 must be positive")
        if step.seconds < 0 or step.still_s < 0:
            raise ScenarioError(f"{at}: seconds and still_s cannot be negative")
        if action == "move" and not math.hypot(*step.by_m) <= MAX_MOVE_M:  # hypot: no overflow on 1e308
            raise ScenarioError(f"{at}: a move of {math.hypot(*step.by_m):.3g} m is beyond any arm's "
                                f"reach (Sawyer's is 1.26 m); moves are at most {MAX_MOVE_M:g} m")
        if not math.isfinite(step.duration()):
            raise ScenarioError(f"{at}: its duration is not a finite number of seconds; check its numbers")
        if action == "push":
            if step.seconds <= 0:
                raise ScenarioError(f"{at}: a push needs seconds > 0 (how long the hand pushes), got {step.seconds!r}")
            if not 0 <= step.ramp_s <= step.seconds:
                raise ScenarioError(f"{at}: ramp_s must be between 0 and the push's seconds ({step.seconds:g}), "
                                    f"got {step.ramp_s!r}")
            if not holding:
                raise ScenarioError(f"{at}: a push needs the hand on the handle: put a grasp before it")
        holding = True if action == "grasp" else False if action == "release" else holding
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
    allowed = {"stiction_rad_s", "bias_rad_s", "noise_rad_s", "bandwidth_hz", "command_delay_s"}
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
        world[k] = _number(v, at)  # the others are one number each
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
    push_force: np.ndarray | None = None
    """In a ``push``: the force the hand applies (N, base frame); None otherwise (the hand's spring acts)."""
    push_torque_nm: float = 0.0
    """In a ``push``: the torque about the tool z axis (N·m)."""


LET_GO_AFTER_S = 0.3
"""How long the robot may be out of command (a stop: no velocity commands any more, or disabled),
once it has been under command, before the person holding the handle lets go (s): they feel the arm
stop following and take their hand off, as an operator does on a protective stop. A scripted hand
that went on pulling had dragged the stopped, series-elastic arm 10–14° off in roll."""


class ScenarioRunner:
    """Plays a scenario against the world's time; call :meth:`update` every physics step.

    The runner only sees what a person would: where the handle is, whether the robot moves and
    whether it is under command. Scenario time starts at the first call. A hand on the handle lets
    go once the robot has been out of command for :data:`LET_GO_AFTER_S` (counted in :attr:`let_go`);
    the script goes on, and a later ``grasp`` takes the handle again.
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
        self.push = np.zeros(4)
        """The push wrench now: [fx, fy, fz] (N, base frame) and the torque about the tool z axis (N·m)."""
        self.push_start = np.zeros(4)
        self.settle_timeouts = 0
        self.let_go = 0
        """Times the hand let go because the robot stopped under it."""
        self._commanded_once = False
        self._uncommanded_since: float | None = None
        self.events: list[tuple[float, str]] = []
        """(time, phase) of each step as it starts, and (time, "done") at the end."""
        self._started = False

    @property
    def done(self) -> bool:
        return self.index >= len(self.scenario.steps)

    def _advance(self, t: float, handle: np.ndarray) -> None:
        leaving_push = self.scenario.steps[self.index].action == "push"
        self.index += 1
        if leaving_push and (self.done or self.scenario.steps[self.index].action != "push"):
            self.push = np.zeros(4)
            if self.grasped:  # the pushing hand takes the handle where it is now, as a fresh grasp
                self.hand = handle.copy()
                self.turn = 0.0
        self.step_start = t
        self.hand_start = self.hand.copy()
        self.turn_start = self.turn
        self.push_start = self.push.copy()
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
        if commanded:
            self._commanded_once, self._uncommanded_since = True, None
        elif self._commanded_once and self._uncommanded_since is None:
            self._uncommanded_since = t
        if self.grasped and self._uncommanded_since is not None and t - self._uncommanded_since >= LET_GO_AFTER_S:
            self.grasped = False  # the robot stopped under the hand: the person lets go
            self.let_go += 1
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
                if step.action == "push":
                    self.push = np.array([*step.force_n, step.torque_nm])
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
            elif step.action == "push":
                u = min(elapsed / step.ramp_s, 1.0) if step.ramp_s > 0 else 1.0
                goal = np.array([*step.force_n, step.torque_nm])
                self.push = self.push_start + (goal - self.push_start) * (3 * u * u - 2 * u**3)
            break
        phase = "done" if self.done else self.scenario.steps[self.index].phase
        pushing = self.grasped and not self.done and self.scenario.steps[self.index].action == "push"
        return HandCommand(self.grasped, self.hand.copy(), velocity, self.turn, turn_rate, phase, self.index, self.done,
                           self.push[:3].copy() if pushing else None, float(self.push[3]) if pushing else 0.0)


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


# --- scenarios made from others, or generated ------------------------------------------------------------


def scaled(scenario: Scenario, speed: float = 1.0, wrench: float = 1.0) -> Scenario:
    """``scenario`` with the hand ``speed`` times as fast and its pushes ``wrench`` times as hard.

    ``speed`` plays each ``move`` and ``turn`` that much faster on the same path: cruise speeds × ``speed``,
    accelerations × ``speed``², durations ÷ ``speed`` (the wrist turns along with the move); ``wrench``
    multiplies each ``push``'s force and torque. Settles, dwells and push durations are unchanged.
    """
    if not (math.isfinite(speed) and speed > 0):
        raise ScenarioError(f"{scenario.name}: the hand's speed scale must be a positive number, got {speed!r}")
    if not (math.isfinite(wrench) and wrench >= 0):
        raise ScenarioError(f"{scenario.name}: the push's wrench scale must be a number ≥ 0, got {wrench!r}")
    if speed == 1.0 and wrench == 1.0:
        return scenario
    steps = []
    for s in scenario.steps:
        if s.action == "move":
            s = replace(s, speed_mps=s.speed_mps * speed, accel_mps2=s.accel_mps2 * speed * speed)
        elif s.action == "turn":
            s = replace(s, seconds=s.seconds / speed)
        elif s.action == "push":
            s = replace(s, force_n=tuple(f * wrench for f in s.force_n), torque_nm=s.torque_nm * wrench)
        steps.append(s)
    notes = [f"hand speed × {speed:g}"] * (speed != 1.0) + [f"push wrench × {wrench:g}"] * (wrench != 1.0)
    return replace(scenario, steps=tuple(steps), description=f"{scenario.description} ({', '.join(notes)})")


RANDOM_PUSHES = "random_pushes"
"""The name of the generated scenario; ``load_scenario("random_pushes:7")`` is :func:`random_pushes` (seed 7)."""


def random_pushes(seed: int = 0, sigma_n: float = 6.0, period_s: float = 2.0, duration_s: float = 12.0,
                  start_sigma_rad: float = 0.15, home_q: tuple[float, ...] | None = None,
                  margin_rad: float = math.radians(10.0)) -> Scenario:
    """Random pushes into the workspace's edges: from a start ``start_sigma_rad`` (σ, per joint) from home, the hand pushes
    with random constant forces, N(0, ``sigma_n``) N per base axis and no torque, a new one every
    ``period_s`` for ``duration_s``, then lets go.

    Home is the controller's level-4 posture (``q0_deg`` of the paper profile) unless ``home_q`` (rad) is
    given; the start is kept ``margin_rad`` inside the URDF joint limits (outside the guard's 5° band). The
    controller is the paper's profile (roll and pitch held at 180° and 0 within ±1°, yaw guided) with
    u₁⁺ = 0.05 and u₃⁺ = 0.01 as in the shipped scenarios. Repeatable: the same ``seed`` gives the same scenario.
    """
    from controller.config import Level4Config
    from controller.robot_model import SawyerModel

    if not (sigma_n >= 0 and period_s > 0 and duration_s >= period_s and start_sigma_rad >= 0):
        raise ScenarioError(f"random_pushes: needs sigma_n ≥ 0, period_s > 0, duration_s ≥ period_s and "
                            f"start_sigma_rad ≥ 0; got {sigma_n!r}, {period_s!r}, {duration_s!r}, {start_sigma_rad!r}")
    rng = np.random.default_rng(seed)
    home = np.radians(Level4Config().q0_deg) if home_q is None else np.asarray(home_q, dtype=float)
    model = SawyerModel()
    start = np.clip(home + rng.normal(0.0, start_sigma_rad, 7), model.lower + margin_rad, model.upper - margin_rad)
    n = int(round(duration_s / period_s))
    steps = [Step("settle", seconds=40.0, label="pre-positioning"), Step("grasp")]
    for i in range(n):
        force = tuple(float(f) for f in rng.normal(0.0, sigma_n, 3))
        steps.append(Step("push", force_n=force, seconds=period_s, label=f"push {i + 1}"))
    steps += [Step("release"), Step("dwell", seconds=2.0, label="after release")]
    return Scenario(
        name=f"{RANDOM_PUSHES}_{seed}",
        description=(f"Random pushes (seed {seed}): {n} constant forces of N(0, {sigma_n:g}) N per axis, "
                     f"{period_s:g} s each, from {start_sigma_rad:g} rad (σ) from home, then a release."),
        steps=tuple(steps), payload=False, start_q=tuple(float(q) for q in start),
        controller={"level1.u_plus": 0.05, "level3.u_plus": 0.01, "level2.k": [0.15, 0.15], "level2.u_plus": 0.03,
                    "level3.centring_gain": 6.25},
    )
