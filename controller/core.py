"""The controller: the control law behind a readable face.

The law itself (:mod:`controller.law`) is compiled and works on records; this module builds them
from a configuration, feeds each tick its inputs, and puts what happened in words and arrays:

0. the tool's own weight and inertia out of the wrench (:mod:`controller.tool_load`, if its mass is
   configured), on the velocity differenced from the positions; then the sensor's drift since its
   bias (:mod:`controller.rebias`, if ``rebias.enabled``), and, with a hand-on signal named
   (``operator.hand_on_signal``), no push while it says off;
1. the law's tick (:func:`controller.law.tick.tick`): q̇ from the samples, the input checks, the
   kinematics, the phase (pre-positioning, engaged, stopped), the levels, the solve and the safety
   layer;
2. a stop the tick latched, put in words (:class:`controller.safety.StopReason`), and the tick's
   status (:class:`TickStatus`).

It is pure: no clocks are read except for measuring its own compute time, and all time arrives as
arguments (monotonic ns).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from enum import Enum
from typing import Any, Callable, NamedTuple

import numpy as np

from contract.settings import validate_settings
from contract.stop_codes import StopCode
from controller.config import ControllerConfig, default_config
from controller.errors import InputError
from controller.law import records
from controller.law.estimation import velocity_estimate
from controller.law.limits import A_MAX, V_MAX
from controller.law.model import LawModel, build_law_model, new_state, new_work, reset_state, reset_stop
from controller.law.records import STATUS, new_record
from controller.law.tick import inputs_problem, tick as law_tick
from controller.robot_model import SawyerModel, build_model
from controller.safety import StopReason
from controller.smc import chattering_bound
from controller.rebias import BiasTracker
from controller.tool_load import ToolLoad


class Phase(str, Enum):
    """What the controller is doing."""

    PREPOSITIONING = "prepositioning"
    ENGAGED = "engaged"
    STOPPED = "stopped"


_PHASES = {records.PREPOSITIONING: Phase.PREPOSITIONING, records.ENGAGED: Phase.ENGAGED,
           records.STOPPED: Phase.STOPPED}


@dataclass
class TickInputs:
    """Inputs of one tick.

    Attributes:
        q: measured joint positions (rad), right_j0 … right_j6.
        dq: measured joint velocities (rad/s).
        wrench: operator wrench on the tool, tool frame, bias removed [Fx Fy Fz Tx Ty Tz] (N, N·m).
        now_ns: monotonic time of this tick (ns).
        joint_stamp_ns: monotonic arrival time of the joint states used (ns).
        wrench_stamp_ns: monotonic arrival time of the wrench used (ns).
        joint_sample_ns: the joint states' header stamp (ns, the robot's clock), for the velocity from
            positions (``ControllerConfig.velocity_source``); None: the arrival time stands for it.
        hand_on: the operator's hand-on signal (``operator.hand_on_signal``, the cuff): True on, False
            off, None none fresh (counts as off for the push, and gives the re-bias no licence).
    """

    q: np.ndarray
    dq: np.ndarray
    wrench: np.ndarray
    now_ns: int
    joint_stamp_ns: int
    wrench_stamp_ns: int
    joint_sample_ns: int | None = None
    hand_on: bool | None = None


class LevelSnapshot(NamedTuple):
    """The state of one one-side level after a tick (arrays per constraint, in ``names`` order)."""

    name: str
    names: tuple[str, ...]
    phi: np.ndarray
    sigma: np.ndarray
    active: np.ndarray
    predicted: np.ndarray
    weights: np.ndarray
    u_plus: float


class TickStatus:
    """What a tick did, for ``…/controller/status`` and for tests.

    Attributes:
        phase: what the controller did this tick.
        levels: one snapshot per one-side level (guard, level1, level2), highest first.
        qdd_levels: per level, its contribution to q̈_c (rad/s²), before the safety limits.
        qdd: the solver's q̈_c (rad/s²), before the safety limits.
        rpy: tool roll, pitch, yaw (rad).
        tool_speed_mps: linear tool speed of the command sent (m/s).
        stop: the latched protective stop, if any.
        stop_count: protective stops since the controller was built.
        compute_us: the tick's own compute time (µs).
        ts: control period (s), for the chattering bound.
        rebias: the re-bias's state (:meth:`controller.rebias.BiasTracker.as_dict`), or None when the
            status was not made by a controller.
    """

    __slots__ = ("phase", "_levels", "_qdd_levels", "_qdd", "_rpy", "tool_speed_mps", "stop", "stop_count",
                 "compute_us", "ts", "rebias")

    _levels: tuple[LevelSnapshot, ...] | None  # None: not built yet (_RecordStatus)

    def __init__(self, phase: Phase, levels: tuple[LevelSnapshot, ...], qdd_levels: dict[str, np.ndarray],
                 qdd: np.ndarray, rpy: np.ndarray, tool_speed_mps: float, stop: StopReason | None,
                 stop_count: int, compute_us: float, ts: float) -> None:
        self.phase, self._levels, self._qdd_levels, self._qdd, self._rpy = phase, levels, qdd_levels, qdd, rpy
        self.tool_speed_mps, self.stop, self.stop_count = tool_speed_mps, stop, stop_count
        self.compute_us, self.ts = compute_us, ts
        self.rebias: dict[str, object] | None = None

    # read-only, so that a status read from the law's record builds them only when asked (_RecordStatus)
    @property
    def levels(self) -> tuple[LevelSnapshot, ...]:
        assert self._levels is not None  # given to the constructor
        return self._levels

    @property
    def qdd_levels(self) -> dict[str, np.ndarray]:
        return self._qdd_levels

    @property
    def qdd(self) -> np.ndarray:
        return self._qdd

    @property
    def rpy(self) -> np.ndarray:
        return self._rpy

    def level(self, name: str) -> LevelSnapshot:
        for snap in self.levels:
            if snap.name == name:
                return snap
        raise KeyError(f"no one-side level {name!r}; have {[s.name for s in self.levels]}")

    @property
    def active(self) -> list[str]:
        """Constraints in force this tick, as ``level.constraint`` (predicted rows included)."""
        return [
            f"{s.name}.{n}" for s in self.levels for n, a, p in zip(s.names, s.active, s.predicted) if a or p
        ]

    def active_in(self, name: str) -> list[str]:
        """The constraints of level ``name`` in force this tick (predicted rows included); [] if it has none."""
        return [n for s in self.levels if s.name == name for n, a, p in zip(s.names, s.active, s.predicted) if a or p]

    def chattering_bound(self) -> dict[str, np.ndarray]:
        """Eq. (20), Tₛ·u⁺·diag(W), per level and constraint (units of φ)."""
        return {s.name: chattering_bound(self.ts, s.u_plus, s.weights) for s in self.levels}

    def to_dict(self) -> dict[str, Any]:
        """A JSON-ready view (lists and floats)."""

        def per_constraint(values: Callable[[LevelSnapshot], np.ndarray]) -> dict[str, dict[str, float]]:
            return {s.name: {n: float(v) for n, v in zip(s.names, values(s))} for s in self.levels}

        bounds = self.chattering_bound()
        return {
            "phase": self.phase.value,
            "phi": per_constraint(lambda s: s.phi),
            "sigma": per_constraint(lambda s: s.sigma),
            "active": self.active,
            "W": per_constraint(lambda s: s.weights),
            "chattering_bound": per_constraint(lambda s: bounds[s.name]),
            "qdd_levels": {k: [float(x) for x in v] for k, v in self.qdd_levels.items()},
            "qdd": [float(x) for x in self.qdd],
            "rpy_deg": [math.degrees(float(x)) for x in self.rpy],
            "tool_speed_mps": self.tool_speed_mps,
            "stop": None if self.stop is None else {"code": self.stop.code, "detail": self.stop.detail},
            "stop_count": self.stop_count,
            "compute_us": self.compute_us,
            **({} if self.rebias is None else {"rebias": self.rebias}),
        }


class _RecordStatus(TickStatus):
    """A :class:`TickStatus` read from the law's status record: it holds a copy of the record (as
    raw bytes of :data:`controller.law.records.STATUS`) and builds the per-level arrays only when
    they are read (most ticks' statuses are never looked at). Which rows are in force comes as one bit mask
    per one-side level, so the loop's per-tick ``active_in`` costs next to nothing."""

    __slots__ = ("_raw", "_meta", "_in_force")

    def __init__(self, raw: np.ndarray, meta: "_StatusMeta", in_force: list[int], phase: Phase,
                 tool_speed_mps: float, stop: StopReason | None, stop_count: int, compute_us: float,
                 ts: float) -> None:
        self._raw, self._meta, self._in_force, self._levels = raw, meta, in_force, None
        self.phase, self.tool_speed_mps, self.stop, self.stop_count = phase, tool_speed_mps, stop, stop_count
        self.compute_us, self.ts, self.rebias = compute_us, ts, None

    @property
    def levels(self) -> tuple[LevelSnapshot, ...]:
        if self._levels is None:
            t = self._raw.view(STATUS)[0]
            self._levels = tuple(
                LevelSnapshot(name, names, t["phi"][slot, :m].copy(), t["sigma"][slot, :m].copy(),
                              t["active"][slot, :m].astype(bool), t["predicted"][slot, :m].astype(bool),
                              t["gain"][slot, :m].copy(), u_plus)
                for name, names, slot, m, u_plus in self._meta.one_side
            )
        return self._levels

    def active_in(self, name: str) -> list[str]:
        for lv_name, names, slot, m, _ in self._meta.one_side:
            if lv_name == name:
                mask = self._in_force[slot]
                return [names[i] for i in range(m) if mask >> i & 1] if mask else []
        return []

    @property
    def active(self) -> list[str]:
        return [f"{name}.{row}" for name, *_ in self._meta.one_side for row in self.active_in(name)]

    @property
    def qdd_levels(self) -> dict[str, np.ndarray]:
        t = self._raw.view(STATUS)[0]
        if not t["solved"]:
            return {}
        return {name: t["contrib"][i].copy() for i, name in enumerate(self._meta.stack)}

    @property
    def qdd(self) -> np.ndarray:
        return self._raw.view(STATUS)[0]["qdd"].copy()

    @property
    def rpy(self) -> np.ndarray:
        return self._raw.view(STATUS)[0]["rpy"].copy()


class _StatusMeta(NamedTuple):
    """What a status needs besides its record: the stack's level names, and per one-side
    level (name, row names, slot, rows, u⁺)."""

    stack: tuple[str, ...]
    one_side: tuple[tuple[str, tuple[str, ...], int, int, float], ...]


class CooperativeController:
    """The four-level adaptive one-side SMC with pre-positioning and the safety layer.

    Its state is the law's state record, in one place; the properties below read it.

    Args:
        config: the controller configuration (default: the paper profile).
        model: a kinematic model; built from ``config.tool`` when omitted.

    Raises:
        ConfigError: the configuration is invalid, or asks for more than the law takes.
    """

    def __init__(self, config: ControllerConfig | None = None, model: SawyerModel | None = None) -> None:
        self.config = config if config is not None else default_config()
        validate_settings(self.config)
        self.model = model if model is not None else build_model(self.config)
        self.ts = self.config.ts_s
        self.n = self.model.nq
        self.law: LawModel = build_law_model(self.config, self.model)
        self._model = self.law.record
        self._state, self._work, self._status = new_state(self.law), new_work(), new_record(STATUS)
        self._status_bytes = self._status.view(np.uint8)  # copying raw bytes is ~30× faster than the record
        self._state_scratch, self._status_scratch = self._state.copy(), self._status.copy()  # for prime()
        self._out = self._work["out"][0]  # views into the records
        self._tool_speed = self._work["tool_speed"]
        self._in_force = self._status["in_force"][0]
        self._meta = _StatusMeta(self.law.levels, tuple(
            (lv.name, lv.rows, lv.slot, len(lv.rows), lv.u_plus) for lv in self.law.one_side))
        t = self.config.tool
        self.tool_load = ToolLoad(self.model, t.load_mass_kg, t.load_com_m, t.load_accel_filter_hz)
        self.rebias = BiasTracker(self.config.rebias, self.ts)
        """The controller's own re-bias between grasps (``[rebias]``)."""
        self._signal = bool(self.config.operator.hand_on_signal)
        self.stop_reason: StopReason | None = None
        """The latched protective stop in words, or None."""
        self._warm_up()
        self.reset()

    def _warm_up(self) -> None:
        """Compile the law now (or load it from Numba's cache), on scratch records: the first tick
        must not stall the loop. Further signatures are then refused rather than compiled mid-run
        (see :meth:`_call`)."""
        home = self._model[0]["q0"].copy()
        for phase in (records.NOT_STARTED, records.ENGAGED):
            state = new_state(self.law)
            state[0]["phase"] = phase
            law_tick(self._model, state, new_work(), new_record(STATUS), home, np.zeros(self.n), np.zeros(6), 0.0, 0.0,
                     0, True)
        velocity_estimate(self._model, new_state(self.law), new_work(), home, np.zeros(self.n), 0, True, False)
        inputs_problem(self._model, home, np.zeros(self.n), np.zeros(6), 0.0, 0.0)
        for fn in (law_tick, velocity_estimate, inputs_problem):
            fn.disable_compile()

    @property
    def phase(self) -> Phase | None:
        """What the last tick did; None before the first tick and after a reset."""
        return _PHASES.get(int(self._state[0]["phase"]))

    @property
    def dq_cmd(self) -> np.ndarray:
        """The last command (rad/s), a copy."""
        return self._state[0]["dq_cmd"].copy()

    @property
    def stop_count(self) -> int:
        """Protective stops since the controller was built."""
        return int(self._state[0]["stop_count"])

    @property
    def velocity_limit(self) -> np.ndarray:
        """The joints' velocity limits the command keeps (rad/s, the speed ratio applied)."""
        return self._model[0]["limits"][V_MAX].copy()

    @property
    def acceleration_limit(self) -> np.ndarray:
        """The joints' acceleration limits the command keeps (rad/s², the speed ratio applied)."""
        return self._model[0]["limits"][A_MAX].copy()

    def level_state(self, name: str) -> LevelSnapshot:
        """One-side level ``name``'s state as of the last tick (σ, φ, the rows in force, W)."""
        lv = self.law.names(name)
        d, m = self._state[0], len(lv.rows)
        return LevelSnapshot(lv.name, lv.rows, d["phi"][lv.slot, :m].copy(), d["sigma"][lv.slot, :m].copy(),
                             d["active"][lv.slot, :m].astype(bool), d["predicted"][lv.slot, :m].astype(bool),
                             d["gain"][lv.slot, :m].copy(), lv.u_plus)

    def reset(self) -> None:
        """Forget all history: zero command, no wrench history, the switching gains back to their
        start, no stop latched, the next tick a first one."""
        reset_state(self.law, self._state, self._work)
        self.stop_reason = None
        self.tool_load.reset()  # the offset stays: the sensor keeps its bias

    def sensor_biased(self, q: np.ndarray) -> None:
        """Tell the tool-load compensation that the sensor was zeroed with the tool hanging still at
        joint positions ``q`` (rad). Whoever biases the sensor calls this; the re-bias's offset goes
        back to zero."""
        self.tool_load.sensor_biased(q)
        self.rebias.sensor_biased()

    def tick(self, inputs: TickInputs) -> tuple[np.ndarray, TickStatus]:
        """Run one control period and return (q̇_c to send in rad/s, status)."""
        t0 = time.perf_counter_ns()
        q, dq, wrench = inputs.q, inputs.dq, inputs.wrench
        if q.shape != (self.n,) or dq.shape != (self.n,) or wrench.shape != (6,):
            raise InputError(f"tick needs q and dq of shape ({self.n},) and a wrench of shape (6,), "
                             f"got {q.shape}, {dq.shape}, {wrench.shape}")
        sample_ns = int(inputs.joint_stamp_ns if inputs.joint_sample_ns is None else inputs.joint_sample_ns)
        difference = True  # dq is the robot's report: the law differences the positions where the profile asks
        if self.tool_load.enabled:  # on the velocity of the samples, before the filter around the command
            dq = self._differenced(q, dq, sample_ns)
            wrench = self.tool_load.operator_wrench(q, dq, wrench, sample_ns)
            difference = False  # done just now
        if self.rebias.enabled:
            wrench = self.rebias.operator_wrench(wrench, dq, inputs.hand_on if self._signal else None)
        if self._signal and inputs.hand_on is not True and self._below_force_limit(wrench):
            wrench = np.zeros(6)  # an enabling device let go: no push; a force over the limit still stops
        joint_age_s = (inputs.now_ns - inputs.joint_stamp_ns) * 1e-9
        wrench_age_s = (inputs.now_ns - inputs.wrench_stamp_ns) * 1e-9
        code = self._call(self._state, self._work, self._status, q, dq, wrench, joint_age_s, wrench_age_s, sample_ns,
                          difference)
        if code != records.NO_STOP:
            self.stop_reason = self.describe_stop(code, wrench, joint_age_s, wrench_age_s)
        status = _RecordStatus(
            self._status_bytes.copy(), self._meta, self._in_force.tolist(), _PHASES[int(self._state[0]["phase"])],
            float(self._tool_speed[0]), self.stop_reason, self.stop_count, (time.perf_counter_ns() - t0) * 1e-3,
            self.ts,
        )
        if self.rebias.enabled or self._signal:
            status.rebias = {**self.rebias.as_dict(), "hand_on": inputs.hand_on if self._signal else None}
        return self._out.copy(), status

    def _below_force_limit(self, wrench: np.ndarray) -> bool:
        """Whether the wrench's force is finite and within ``safety.force_limit_n`` (N)."""
        f = float(wrench[0] ** 2 + wrench[1] ** 2 + wrench[2] ** 2)
        return math.isfinite(f) and f <= self.config.safety.force_limit_n ** 2

    def prime(self, inputs: TickInputs) -> None:
        """Run the law once on a scratch copy of the state, and discard the result.

        At 50 Hz the process sleeps 20 ms between ticks and other processes run meanwhile, so a tick
        finds its code and data out of the caches and takes 3–5× as long as a warm one. The loop calls
        this shortly before a deadline, with the inputs it has then. It runs on the tick's own work
        record (nothing in it carries to the next tick, and this warms it) and changes no state: the
        next :meth:`tick` returns what it would have returned without it."""
        if self.tool_load.enabled:  # its kinematics too; the model's data is scratch between calls
            self.model.point_velocity(inputs.q, inputs.dq, self.tool_load.com)
        np.copyto(self._state_scratch, self._state)
        sample_ns = int(inputs.joint_stamp_ns if inputs.joint_sample_ns is None else inputs.joint_sample_ns)
        self._call(self._state_scratch, self._work, self._status_scratch, inputs.q, inputs.dq, inputs.wrench,
                   (inputs.now_ns - inputs.joint_stamp_ns) * 1e-9, (inputs.now_ns - inputs.wrench_stamp_ns) * 1e-9,
                   sample_ns, True)

    def differenced_velocity(self, q: np.ndarray, dq: np.ndarray, sample_ns: int) -> np.ndarray:
        """The velocity from this position sample and the last one (rad/s), as the tick's step 0 takes
        it (:func:`controller.law.estimation.differenced`; the reported ``dq`` where the profile or the
        stamps say so). It advances the estimate's memory, as a tick would."""
        return self._differenced(q, dq, int(sample_ns))

    def _call(self, state: np.ndarray, work: np.ndarray, status: np.ndarray, q: np.ndarray, dq: np.ndarray,
              wrench: np.ndarray, joint_age_s: float, wrench_age_s: float, sample_ns: int, difference: bool) -> int:
        """The law's tick (:func:`controller.law.tick.tick`, its arguments in its order) over the model
        record and these records; returns its stop code. Inputs of another dtype or layout (the law is
        compiled for contiguous float64 only) are converted first."""
        try:
            return law_tick(self._model, state, work, status, q, dq, wrench, joint_age_s, wrench_age_s, sample_ns,
                            difference)
        except TypeError:
            q, dq, wrench = (np.ascontiguousarray(x, dtype=float) for x in (q, dq, wrench))
            return law_tick(self._model, state, work, status, q, dq, wrench, float(joint_age_s), float(wrench_age_s),
                            sample_ns, difference)

    def _differenced(self, q: np.ndarray, dq: np.ndarray, sample_ns: int) -> np.ndarray:
        """The estimate's first step alone (differenced, not filtered), a copy; inputs converted as
        :meth:`_call` does."""
        try:
            velocity_estimate(self._model, self._state, self._work, q, dq, sample_ns, True, False)
        except TypeError:
            q, dq = (np.ascontiguousarray(x, dtype=float) for x in (q, dq))
            velocity_estimate(self._model, self._state, self._work, q, dq, sample_ns, True, False)
        return self._work[0]["v_est"].copy()

    def describe_stop(self, code: int, wrench: np.ndarray, joint_age_s: float, wrench_age_s: float) -> StopReason:
        """The stop the law latched with ``code``, in words: its registry entry's word and controller
        detail (:class:`contract.stop_codes.StopCode`), from :meth:`_stop_facts`, with the tick's
        operator wrench (N, N·m) and its inputs' ages (s). :meth:`tick` words its own latch with it
        (:attr:`stop_reason`); a recorded code (a replay, a status log) is worded the same way.

        Raises:
            StopCodeError: the registry has no such code, or its detail needs a fact this face does
                not give (add it to :meth:`_stop_facts`).
        """
        stop = StopCode.of(code)
        return StopReason(stop.word, stop.detail("controller", self._stop_facts(stop, wrench, joint_age_s,
                                                                                wrench_age_s)))

    def _stop_facts(self, stop: StopCode, wrench: np.ndarray, joint_age_s: float,
                    wrench_age_s: float) -> dict[str, object]:
        """The facts ``stop``'s controller detail names, from the tick's inputs (s, N) and the
        configuration; the violations from the law's records. Only those it names are computed."""
        c = self.config.safety
        known: dict[str, Callable[[], object]] = {
            "joint_age_ms": lambda: joint_age_s * 1e3,
            "joint_timeout_ms": lambda: c.joint_state_timeout_s * 1e3,
            "wrench_age_ms": lambda: wrench_age_s * 1e3,
            "wrench_timeout_ms": lambda: c.wrench_timeout_s * 1e3,
            "force_n": lambda: math.sqrt(float(wrench[0] ** 2 + wrench[1] ** 2 + wrench[2] ** 2)),
            "force_limit_n": lambda: c.force_limit_n,
            "preposition_timeout_s": lambda: self.config.preposition.timeout_s,
            "guard_violation": lambda: self._violation(records.GUARD),
            "level1_violation": lambda: self._violation(records.LEVEL1),
        }
        return {name: known[name]() for name in stop.facts("controller") if name in known}

    def _violation(self, slot: int) -> str:
        """What the longest-held row's violation clock of ``slot`` says (σ of the tick that stopped)."""
        lv = next(lv for lv in self.law.one_side if lv.slot == slot)
        state, model = self._state[0], self._model[0]
        worst = int(self._work[0]["watch_row"])
        unit, allowance = lv.units[worst], float(model["allowance"][slot, worst])
        excess = float(state["sigma"][slot, worst]) - allowance
        scale, shown = (180.0 / math.pi, "°") if unit == "rad" else (1.0, f" {unit}")
        return (f"{lv.name}: {lv.rows[worst]} has been past its bound by more than {allowance * scale:.3g}{shown} "
                f"for {float(state['since'][slot, worst]):.2f} s (now {excess * scale:.3g}{shown} more); "
                "the stack cannot hold it")

    def reset_refusal(self, inputs: TickInputs | None) -> str | None:
        """Why an operator's reset must be refused now, in words, or None: no inputs to check, or
        inputs that would stop the controller again at once (non-finite, stale, a force over the
        limit, on the raw wrench). Changes nothing."""
        if inputs is None:
            return "there are no joint states and wrench to check yet"
        joint_age_s = (inputs.now_ns - inputs.joint_stamp_ns) * 1e-9
        wrench_age_s = (inputs.now_ns - inputs.wrench_stamp_ns) * 1e-9
        q, dq, wrench = (np.ascontiguousarray(x, dtype=float) for x in (inputs.q, inputs.dq, inputs.wrench))
        code = inputs_problem(self._model, q, dq, wrench, float(joint_age_s), float(wrench_age_s))
        if code == records.NO_STOP:
            return None
        stop = StopCode.of(code)
        return f"{stop.word}: {stop.detail('controller', self._stop_facts(stop, wrench, joint_age_s, wrench_age_s))}"

    def reset_stop(self) -> None:
        """Clear a latched protective stop; the next tick re-decides between pre-positioning and engaging."""
        reset_stop(self._state)
        self.stop_reason = None

