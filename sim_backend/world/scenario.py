"""Operator scenarios: what the person's hand does, step by step, read from TOML.

A scenario file (``sim_backend/world/scenarios/<name>.toml``) has a few top-level settings and an array of
``[[steps]]``; each step has an ``action``:

* ``settle`` — wait until the robot is commanded and still (the controller has engaged and finished
  pre-positioning) for ``still_s``; give up after ``seconds`` (counted in ``settle_timeouts``),
  counted from the step's start or, before the robot was ever commanded, from its first command: the
  person waits for the robot to be switched on, however long the cell takes to come up;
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
from collections.abc import Mapping
from dataclasses import dataclass, field, fields, replace
from pathlib import Path
from typing import Any

import numpy as np

from contract.errors import ConfigError
from contract.settings import build, read_toml, validate_settings

SCENARIO_DIR = Path(__file__).resolve().parent / "scenarios"
"""Where the named scenarios live."""

ACTIONS = ("settle", "grasp", "move", "turn", "dwell", "push", "release")
PUSH_FIELDS = ("force_n", "torque_nm", "ramp_s")
"""Step fields that only a ``push`` takes."""
MAX_MOVE_M = 10.0
"""The longest ``move`` a scenario may script (m): several times any arm's reach, so a typo in by_m is
refused instead of being timed (a move of 1e308 m took an infinite duration)."""


class ScenarioError(ConfigError):
    """A scenario that cannot be used: a :class:`~contract.errors.ConfigError` whose message reads as a
    sentence, the file first (``bad.toml: steps[2].ramp_s must be between 0 and …``); an empty field is
    the scenario as a whole."""

    def message(self) -> str:
        where = f"{self.source}: " if self.source else ""
        return f"{where}{self.field} {self.problem}" if self.field else f"{where}{self.problem}"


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

    def validate(self) -> None:
        if self.action not in ACTIONS:
            raise ConfigError("action", f"must be one of {ACTIONS}, got {self.action!r}")
        if self.action != "push":
            unused = Step(self.action)
            for name in PUSH_FIELDS:
                if getattr(self, name) != getattr(unused, name):
                    raise ConfigError(name, f"only applies to a push, not to {self.action!r}; leave it out")
        for name in ("speed_mps", "accel_mps2"):
            if not getattr(self, name) > 0:
                raise ConfigError(name, f"must be positive, got {getattr(self, name)!r}")
        for name in ("seconds", "still_s"):
            if not getattr(self, name) >= 0:
                raise ConfigError(name, f"cannot be negative, got {getattr(self, name)!r}")
        if self.action == "move" and not math.hypot(*self.by_m) <= MAX_MOVE_M:  # hypot: no overflow on 1e308
            raise ConfigError("by_m", f"is a move of {math.hypot(*self.by_m):.3g} m, beyond any arm's reach "
                                      f"(Sawyer's is 1.26 m); moves are at most {MAX_MOVE_M:g} m")
        if not math.isfinite(self.duration()):
            raise ConfigError("", "has a duration that is not a finite number of seconds; check its numbers")
        if self.action == "push":
            if not self.seconds > 0:
                raise ConfigError("seconds", f"must be > 0 in a push (how long the hand pushes), got {self.seconds!r}")
            if not 0 <= self.ramp_s <= self.seconds:
                raise ConfigError("ramp_s", f"must be between 0 and the push's seconds ({self.seconds:g}), "
                                            f"got {self.ramp_s!r}")


@dataclass(frozen=True)
class Disturbances:
    """What a scenario's ``[disturbances]`` sets on the emulated robot's velocity loop: each field is the
    :class:`sim_backend.world.plant.VelocityLoopConfig` field of that name, checked as it is there;
    None keeps the plant's own."""

    stiction_rad_s: float | None = None
    bias_rad_s: tuple[float, ...] | None = None
    noise_rad_s: float | None = None
    bandwidth_hz: float | None = None
    command_delay_s: float | None = None

    def overrides(self) -> dict[str, Any]:
        """The fields set, as VelocityLoopConfig field → value."""
        return {f.name: getattr(self, f.name) for f in fields(self) if getattr(self, f.name) is not None}

    def validate(self) -> None:
        if self.overrides():
            from sim_backend.world.plant import VelocityLoopConfig  # the plant's own checks, on its defaults

            validate_settings(replace(VelocityLoopConfig(), **self.overrides()))


@dataclass(frozen=True)
class Scenario:
    """A parsed scenario file (its top-level fields, and its steps)."""

    name: str
    """Shown by the demo and the reports; a file's name when it has none."""
    description: str = ""
    steps: tuple[Step, ...] = ()
    """The script, one ``[[steps]]`` entry each; at least one."""
    payload: bool = False
    """Carry the shot glass."""
    start_q: tuple[float, ...] | None = None
    """Joint positions at start (rad), right_j0 … right_j6; None: the plant's."""
    operator_stiffness_n_m: float | None = None
    """The hand's stiffness (N/m, :attr:`sim_backend.world.hand.OperatorConfig.stiffness_n_m`); None: the plant's."""
    operator_damping_n_s_m: float | None = None
    """The hand's damping (N·s/m); None: the plant's."""
    controller: dict[str, Any] = field(default_factory=dict)
    """Controller profile overrides (dotted name → value), checked when the profile is loaded."""
    disturbances: Disturbances = field(default_factory=Disturbances)
    """Velocity-loop settings of the emulated robot."""

    def scripted_duration(self) -> float:
        """Sum of the steps' scripted durations (s), settles excluded."""
        return sum(s.duration() for s in self.steps)

    def validate(self) -> None:
        if not self.steps:
            raise ConfigError("steps", "needs at least one [[steps]] entry")
        if self.start_q is not None and len(self.start_q) != 7:
            raise ConfigError("start_q", f"must list the 7 joint positions (rad), got {len(self.start_q)}")
        for name in ("operator_stiffness_n_m", "operator_damping_n_s_m"):
            value = getattr(self, name)
            if value is not None and not value >= 0:
                raise ConfigError(name, f"must be a number ≥ 0, got {value!r}")
        holding = False
        for i, step in enumerate(self.steps):
            if step.action == "push" and not holding:
                raise ConfigError(f"steps[{i}]", "pushes, but a push needs the hand on the handle: put a grasp before it")
            holding = True if step.action == "grasp" else False if step.action == "release" else holding


def scenario_names() -> list[str]:
    """The scenarios shipped with cotrans."""
    return sorted(p.stem for p in SCENARIO_DIR.glob("*.toml"))


def load_scenario(name_or_path: str | Path) -> Scenario:
    """A shipped scenario by name (``experiment1``), any scenario file by path, or ``random_pushes[:SEED]``
    (generated by :func:`random_pushes`).

    Raises:
        ScenarioError: no such scenario, a file that cannot be read, or a field that is unknown, mistyped
            or out of range (:func:`parse_scenario`).
    """
    text = str(name_or_path)
    if text == RANDOM_PUSHES or text.startswith(RANDOM_PUSHES + ":"):
        seed = text.partition(":")[2] or "0"
        if not seed.isdigit():
            raise ScenarioError("", f"{text}: the random pushes' seed after ':' must be a whole number ≥ 0")
        return random_pushes(int(seed))
    path = Path(name_or_path)
    if not path.suffix:
        path = SCENARIO_DIR / f"{name_or_path}.toml"
        if not path.is_file():
            raise ScenarioError("", f"no scenario named {name_or_path!r}; shipped: {', '.join(scenario_names())}")
    try:
        doc = read_toml(path)
    except ConfigError as exc:
        raise ScenarioError(exc.field, exc.problem) from None
    return parse_scenario(doc, str(path))


def parse_scenario(doc: Mapping[str, Any], where: str = "scenario") -> Scenario:
    """Build a :class:`Scenario` from a TOML document (its name, when it has none, is ``where``'s stem),
    through the settings loader: unknown, mistyped or out-of-range fields are refused by name.

    Raises:
        ScenarioError: naming ``where`` and the field.
    """
    try:
        return build(Scenario, {"name": Path(where).stem, **doc})
    except ConfigError as exc:
        raise ScenarioError(exc.field, exc.problem, where) from None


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
        self._first_commanded_t: float | None = None
        """When the robot was first commanded (s), None before."""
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
            if self._first_commanded_t is None:
                self._first_commanded_t = t
            self._uncommanded_since = None
        elif self._first_commanded_t is not None and self._uncommanded_since is None:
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
                if self._first_commanded_t is None:
                    elapsed = 0.0  # no give-up before the robot was ever commanded
                else:
                    elapsed = t - max(self.step_start, self._first_commanded_t)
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
        raise ScenarioError("", f"the hand's speed scale must be a positive number, got {speed!r}", scenario.name)
    if not (math.isfinite(wrench) and wrench >= 0):
        raise ScenarioError("", f"the push's wrench scale must be a number ≥ 0, got {wrench!r}", scenario.name)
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
        raise ScenarioError("", f"needs sigma_n ≥ 0, period_s > 0, duration_s ≥ period_s and start_sigma_rad ≥ 0; "
                                f"got {sigma_n!r}, {period_s!r}, {duration_s!r}, {start_sigma_rad!r}", RANDOM_PUSHES)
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
                    "level3.centring_gain": 6.25, "safety.push_return_s": 0.3},
    )
