"""The controller core: one tick of the paper's algorithm (§7) plus the safety layer.

Each tick (paper pseudo-code, lines 1–26):

0. q̇ from the position samples (``velocity_source``), the tool's own weight and inertia out of
   the wrench (:mod:`controller.tool_load`, if its mass is configured), and q̇ for the levels
   (``velocity_filter_hz``);
1. check the inputs (finite, fresh, |F| under the limit) — else a latched protective stop;
2. kinematics p = l(q), J, J_n; ṗ = J·q̇; Ḟ by backward difference of the (optionally filtered) wrench;
3. *pre-positioning* while the tool is outside the level-1 bounds (§3.4), then *engaged*:
   build the levels guard → 1 → 2 → 3 → 4 (each adapting its weights W with the ASG), solve the
   priority stack, q̇_c ← q̇_c,prev + Tₛ·q̈_c (the previous *command*, not the measured velocity);
4. pass the command through the safety layer and remember what was sent.

The core is pure: no clocks are read except for measuring its own compute time, and all time
arrives as arguments (monotonic ns).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from enum import Enum
from typing import Any, Callable, NamedTuple

import numpy as np

from controller import kernel, kernel_state
from controller.config import AXES, ControllerConfig, GuardConfig, default_config
from controller.errors import InputError
from controller.levels import (
    Constraint,
    FenceConstraint,
    HomePostureLevel,
    JointLimitConstraint,
    Level,
    OneSideLevel,
    OrientationBounds,
    RadiusConstraint,
    ReachConstraint,
    SpeedReductionLevel,
    TickContext,
    WrenchThresholds,
)
from controller.preposition import Prepositioner
from controller.priority import PrioritySolution, PrioritySolver
from controller.robot_model import SawyerModel, model_with_tool
from controller.safety import SafetyLayer, StopReason, ViolationWatch
from controller.smc import AdaptiveSwitchingGain, chattering_bound
from controller.tool_load import ToolLoad


MAX_PREDICTIVE_PASSES = kernel.MAX_PREDICTIVE_PASSES


class Phase(str, Enum):
    """What the controller is doing."""

    PREPOSITIONING = "prepositioning"
    ENGAGED = "engaged"
    STOPPED = "stopped"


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
    """

    q: np.ndarray
    dq: np.ndarray
    wrench: np.ndarray
    now_ns: int
    joint_stamp_ns: int
    wrench_stamp_ns: int
    joint_sample_ns: int | None = None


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
    """

    __slots__ = ("phase", "levels", "qdd_levels", "qdd", "rpy", "tool_speed_mps", "stop", "stop_count",
                 "compute_us", "ts")

    def __init__(self, phase: Phase, levels: tuple[LevelSnapshot, ...], qdd_levels: dict[str, np.ndarray],
                 qdd: np.ndarray, rpy: np.ndarray, tool_speed_mps: float, stop: StopReason | None,
                 stop_count: int, compute_us: float, ts: float) -> None:
        self.phase, self.levels, self.qdd_levels, self.qdd, self.rpy = phase, levels, qdd_levels, qdd, rpy
        self.tool_speed_mps, self.stop, self.stop_count = tool_speed_mps, stop, stop_count
        self.compute_us, self.ts = compute_us, ts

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
        }


class _KernelTickStatus(TickStatus):
    """A :class:`TickStatus` of a compiled tick: it holds a copy of the tick's status record (as raw
    bytes of :data:`controller.kernel.STATUS`) and builds the per-level arrays only when they are
    read (most ticks' statuses are never looked at). Which rows are in force comes as one bit mask
    per one-side level, so the loop's per-tick ``active_in`` costs next to nothing."""

    __slots__ = ("_raw", "_meta", "_in_force", "_levels")

    def __init__(self, raw: np.ndarray, meta: "_StatusMeta", in_force: list[int], phase: Phase,
                 tool_speed_mps: float, stop: StopReason | None, stop_count: int, compute_us: float,
                 ts: float) -> None:
        self._raw, self._meta, self._in_force, self._levels = raw, meta, in_force, None
        self.phase, self.tool_speed_mps, self.stop, self.stop_count = phase, tool_speed_mps, stop, stop_count
        self.compute_us, self.ts = compute_us, ts

    @property
    def levels(self) -> tuple[LevelSnapshot, ...]:  # type: ignore[override]
        if self._levels is None:
            t = self._raw.view(kernel.STATUS)[0]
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
    def qdd_levels(self) -> dict[str, np.ndarray]:  # type: ignore[override]
        contrib = self._raw.view(kernel.STATUS)[0]["contrib"]
        return {name: contrib[i].copy() for i, name in enumerate(self._meta.stack)}

    @property
    def qdd(self) -> np.ndarray:  # type: ignore[override]
        return self._raw.view(kernel.STATUS)[0]["qdd"].copy()

    @property
    def rpy(self) -> np.ndarray:  # type: ignore[override]
        return self._raw.view(kernel.STATUS)[0]["rpy"].copy()


class _StatusMeta(NamedTuple):
    """What a kernel status needs besides its record: the stack's level names, and per one-side
    level (name, row names, kernel slot, rows, u⁺)."""

    stack: tuple[str, ...]
    one_side: tuple[tuple[str, tuple[str, ...], int, int, float], ...]


def _deg(values: tuple[float, ...]) -> np.ndarray:
    return np.radians(np.asarray(values, dtype=float))


def build_model(config: ControllerConfig) -> SawyerModel:
    """The Sawyer model with the configured sensor and tool offsets."""
    t = config.tool
    return model_with_tool(t.sensor_xyz_m, t.sensor_rpy_deg, t.tool_xyz_m, t.tool_rpy_deg)


def guard_constraints(g: GuardConfig, model: SawyerModel) -> tuple[list[Constraint], np.ndarray]:
    """The guard's constraint groups (joint limits, reach, radius, fences) and a weight W per row."""
    constraints: list[Constraint] = [JointLimitConstraint(model.lower, model.upper, math.radians(g.margin_deg))]
    weights = [g.w] * (2 * model.nq)
    if g.reach:
        constraints.append(ReachConstraint(g.min_singular_value, g.singular_length_m))
        weights.append(g.w_reach)
    if g.max_radius_m > 0.0:
        constraints.append(RadiusConstraint(g.max_radius_m, model.joint_origin("right_j1", np.zeros(model.nq))))
        weights.append(g.w_workspace)
    fences = g.fences()
    if fences:
        constraints.append(FenceConstraint([(np.array(n), d) for n, d, _ in fences], tuple(nm for _, _, nm in fences)))
        weights += [g.w_workspace] * len(fences)
    return constraints, np.asarray(weights, dtype=float)


def build_levels(config: ControllerConfig, model: SawyerModel) -> list[Level]:
    """The priority stack from the configuration: guard, 1, 2, 3, 4 (highest first)."""
    ts = config.ts_s
    levels: list[Level] = []
    g = config.guard
    if g.enabled:
        constraints, weights = guard_constraints(g, model)
        k = np.full(weights.size, g.k)
        braking = model.velocity_limit / model.acceleration_limit  # the speed ratio cancels out
        k[:2 * model.nq] = np.maximum(g.k, np.concatenate((braking, braking)))
        levels.append(
            OneSideLevel(
                "guard",
                constraints,
                k,
                AdaptiveSwitchingGain(weights, 0.0, weights, ts),
                g.u_plus,
                predictive=g.predictive,
            )
        )
    l1 = config.level1
    if l1.axes:
        idx = tuple(AXES.index(a) for a in l1.axes)
        sel = list(idx)
        levels.append(
            OneSideLevel(
                "level1",
                [OrientationBounds(idx, _deg(l1.ref_deg), _deg(l1.max_dev_deg))],
                np.asarray(l1.k)[sel],
                AdaptiveSwitchingGain(
                    np.asarray(l1.w)[sel], np.asarray(l1.mu)[sel], np.asarray(l1.w_floor)[sel], ts, l1.asg_window
                ),
                l1.u_plus,
                predictive=l1.predictive,
            )
        )
    l2 = config.level2
    rows = [0, 1] if l2.guide_yaw else [0]
    levels.append(
        OneSideLevel(
            "level2",
            [WrenchThresholds(l2.f_l0_n, l2.f_gamma0_nm, l2.guide_yaw)],
            np.asarray(l2.k)[rows],
            AdaptiveSwitchingGain(
                np.asarray(l2.w)[rows], np.asarray(l2.mu)[rows], np.asarray(l2.w_floor)[rows], ts, l2.asg_window
            ),
            l2.u_plus,
        )
    )
    levels.append(SpeedReductionLevel(config.level3.k_v, config.level3.u_plus))
    levels.append(HomePostureLevel(_deg(config.level4.q0_deg), config.level4.k_v, config.level4.k_p))
    return levels


class CooperativeController:
    """The four-level adaptive one-side SMC with pre-positioning and the safety layer.

    Engaged ticks run compiled (:mod:`controller.kernel`): the same algorithm as the numpy code in
    this module and :mod:`controller.levels`, which runs the rest (the first tick, pre-positioning,
    protective stops, inputs that fail the checks) and is the reference the kernel is tested
    against. The objects (``levels``, ``safety``, the watches) stay the readable state: reading
    ``levels`` or ``one_side`` brings them up to date with the kernel.

    Args:
        config: the controller configuration (default: the paper profile).
        model: a kinematic model; built from ``config.tool`` when omitted.
        compiled: run engaged ticks in the kernel; False runs every tick in numpy.
    """

    def __init__(self, config: ControllerConfig | None = None, model: SawyerModel | None = None,
                 compiled: bool = True) -> None:
        self.config = config if config is not None else default_config()
        self.config.validate()
        self.model = model if model is not None else build_model(self.config)
        self.ts = self.config.ts_s
        self.n = self.model.nq
        self.solver = PrioritySolver(self.n, self.config.rank_tolerance)
        self._levels = build_levels(self.config, self.model)
        self._one_side = [lv for lv in self._levels if isinstance(lv, OneSideLevel)]
        # The guard and level 1 lead the stack; the safety layer never trades them for speed.
        self._protected = sum(1 for lv in self._levels if lv.name in ("guard", "level1"))
        free = {"level2": self.config.level2.min_free_fraction, "speed": self.config.level3.min_free_fraction}
        self._tolerances = [free.get(lv.name) for lv in self._levels]
        self.predictive_levels = [
            (i, lv) for i, lv in enumerate(self._levels) if isinstance(lv, OneSideLevel) and lv.predictive
        ]
        m = self.model
        self.safety = SafetyLayer(self.config.safety, m.velocity_limit, m.acceleration_limit, m.lower, m.upper, self.ts)
        l1 = self.config.level1
        self.prepositioner = Prepositioner(
            self.config.preposition,
            tuple(AXES.index(a) for a in l1.axes),
            _deg(l1.ref_deg),
            _deg(l1.max_dev_deg),
            _deg(self.config.level4.q0_deg),
            self.solver,
            self.ts,
        )
        self.watches = self._violation_watches()
        t = self.config.tool
        self.tool_load = ToolLoad(m, t.load_mass_kg, t.load_com_m, t.load_accel_filter_hz)
        fc = self.config.wrench_filter_hz
        self._filter_alpha = 1.0 if fc == 0.0 else 1.0 - math.exp(-2.0 * math.pi * fc * self.ts)
        self._from_positions = self.config.velocity_source == "position"
        fv = self.config.velocity_filter_hz
        self._velocity_alpha = 1.0 if fv == 0.0 else 1.0 - math.exp(-2.0 * math.pi * fv * self.ts)
        self.kernel_unavailable = kernel_state.unsupported(self) if compiled else "compiled=False"
        """Why engaged ticks run in numpy (None: they run in the kernel)."""
        self._stale_objects = False  # the kernel's record is ahead of the objects
        if self.kernel_unavailable is None:
            self._P = kernel_state.pack_params(self)
            self._S = kernel.new_record(kernel.STATE)
            self._T = kernel.new_record(kernel.STATUS)
            self._T_bytes = self._T.view(np.uint8)  # copying raw bytes is ~30× faster than the record
            self._S_scratch, self._T_scratch = self._S.copy(), self._T.copy()  # for prime()
            self._out = self._S["out"][0]  # views into the records
            self._tool_speed = self._S["tool_speed"]
            self._in_force = self._T["in_force"][0]
            self._meta = _StatusMeta(
                tuple(lv.name for lv in self._levels),
                tuple((lv.name, lv.names, kernel_state.SLOTS[lv.name], len(lv.names), lv.u_plus)
                      for lv in self._one_side),
            )
            self._warm_up()
        self.reset()

    def _warm_up(self) -> None:
        """Compile the kernel now (or load it from Numba's cache), on scratch records: the first
        engaged tick must not stall the loop. Further signatures are then refused rather than
        compiled mid-run (see :meth:`_compiled_tick`)."""
        home = np.asarray(self._levels[-1].q0, dtype=float) if isinstance(self._levels[-1], HomePostureLevel) \
            else np.zeros(self.n)
        kernel.engaged_tick(self._P.copy(), kernel.new_record(kernel.STATE), kernel.new_record(kernel.STATUS),
                            home, np.zeros(self.n), np.zeros(6), 0.0, 0.0)
        kernel.engaged_tick.disable_compile()

    @property
    def levels(self) -> list[Level]:
        """The priority stack, highest first (guard, 1, 2, 3, 4), with its state as of the last tick."""
        self._sync_objects()
        return self._levels

    @property
    def one_side(self) -> list[OneSideLevel]:
        """The one-side levels of the stack, highest first, as of the last tick."""
        self._sync_objects()
        return self._one_side

    def _sync_objects(self) -> None:
        """Bring the objects up to date with the kernel's record after compiled ticks."""
        if self._stale_objects:
            kernel_state.pull_state(self, self._S)
            self._stale_objects = False

    def reset(self) -> None:
        """Forget all history: zero command, no wrench history, ASG gains back to their initial values."""
        self._stale_objects = False
        self.dq_cmd = np.zeros(self.n)
        self._sent = np.zeros(self.n)  # the last command, whichever path sent it
        self._velocity_deviation: np.ndarray | None = None
        self._last_sample: tuple[np.ndarray, int, np.ndarray] | None = None  # (q, stamp ns, its velocity)
        self.wrench_prev: np.ndarray | None = None
        self.phase: Phase | None = None
        for level in self._levels:
            level.reset()
        for _, watch, _ in self.watches:
            watch.reset()
        self.safety.reset()
        self.tool_load.reset()
        if self.kernel_unavailable is None:
            kernel_state.push_state(self, self._S)

    def sensor_biased(self, q: np.ndarray) -> None:
        """Tell the tool-load compensation that the sensor was zeroed with the tool hanging still at
        joint positions ``q`` (rad). Whoever biases the sensor calls this."""
        self.tool_load.sensor_biased(q)

    def tick(self, inputs: TickInputs) -> tuple[np.ndarray, TickStatus]:
        """Run one control period and return (q̇_c to send in rad/s, status)."""
        t0 = time.perf_counter_ns()
        q, dq, wrench = inputs.q, inputs.dq, inputs.wrench
        if q.shape != (self.n,) or dq.shape != (self.n,) or wrench.shape != (6,):
            raise InputError(
                f"tick needs q and dq of shape ({self.n},) and a wrench of shape (6,), "
                f"got {q.shape}, {dq.shape}, {wrench.shape}"
            )
        sample_ns = inputs.joint_stamp_ns if inputs.joint_sample_ns is None else inputs.joint_sample_ns
        if self._from_positions:
            dq = self._differenced_velocity(q, dq, sample_ns)
        if self.tool_load.enabled:
            wrench = self.tool_load.operator_wrench(q, dq, wrench, sample_ns)
        if self._velocity_alpha != 1.0:
            dq = self._estimate_velocity(dq)
        if dq is not inputs.dq or wrench is not inputs.wrench:
            inputs = TickInputs(q, dq, wrench, inputs.now_ns, inputs.joint_stamp_ns, inputs.wrench_stamp_ns,
                                inputs.joint_sample_ns)
        out, status = self._tick(inputs, t0)
        self._sent = out
        return out, status

    def prime(self, inputs: TickInputs) -> None:
        """Run the engaged tick's kernel once on a scratch copy of the state, and discard the result.

        At 50 Hz the process sleeps 20 ms between ticks and other processes run meanwhile, so a tick
        finds its code and data out of the caches and takes 3–5× as long as a warm one. The loop calls
        this shortly before a deadline, with the inputs it has then. It changes no state: the next
        :meth:`tick` returns what it would have returned without it. A no-op outside the kernel's
        phase (engaged, compiled, not stopped)."""
        if self.phase is not Phase.ENGAGED or self.kernel_unavailable is not None or self.safety.stop_reason is not None:
            return
        if self.tool_load.enabled:  # its kinematics too; the model's data is scratch between calls
            self.model.point_velocity(inputs.q, inputs.dq, self.tool_load.com)
        dq = inputs.dq if self._velocity_alpha == 1.0 else self._sent + self._filtered_deviation(inputs.dq)
        np.copyto(self._S_scratch, self._S)
        try:
            kernel.engaged_tick(self._P, self._S_scratch, self._T_scratch, inputs.q, dq, inputs.wrench,
                                (inputs.now_ns - inputs.joint_stamp_ns) * 1e-9,
                                (inputs.now_ns - inputs.wrench_stamp_ns) * 1e-9)
        except TypeError:  # inputs of another dtype: the real tick converts them, a warm-up need not
            pass

    MAX_SAMPLE_GAP_NS = 100_000_000
    """Positions further apart than this (0.1 s: ten missed samples at 100 Hz) are not differenced."""
    MIN_SAMPLE_GAP_NS = 4_000_000
    """A sample closer than this to the last differenced one (a burst: a sender catching up after a
    stall sends the same positions under stamps µs apart) keeps the last velocity, and the next
    difference spans the longer interval."""

    def _differenced_velocity(self, q: np.ndarray, dq: np.ndarray, sample_ns: int) -> np.ndarray:
        """The joint velocity (rad/s) from this position sample and the last one, over their stamps; the
        reported ``dq`` where the stamps give no interval (see ``ControllerConfig.velocity_source``)."""
        if not (np.isfinite(q).all() and np.isfinite(dq).all()):
            self._last_sample = None
            return dq  # for the safety layer to report
        last = self._last_sample
        velocity = dq
        if last is not None:
            gap = sample_ns - last[1]
            if (gap == 0 and np.array_equal(q, last[0])) or 0 < gap < self.MIN_SAMPLE_GAP_NS:
                return last[2]  # the sample the last tick used, or one of a burst
            if self.MIN_SAMPLE_GAP_NS <= gap <= self.MAX_SAMPLE_GAP_NS:
                velocity = (q - last[0]) / (gap * 1e-9)
        self._last_sample = (q.copy(), sample_ns, velocity)
        return velocity

    def _estimate_velocity(self, dq: np.ndarray) -> np.ndarray:
        """q̇ for the levels (rad/s): the last command plus the low-passed deviation of the measured
        velocity from it (see ``ControllerConfig.velocity_filter_hz``)."""
        self._velocity_deviation = self._filtered_deviation(dq)
        return self._sent + self._velocity_deviation

    def _filtered_deviation(self, dq: np.ndarray) -> np.ndarray:
        """The low-passed deviation of ``dq`` from the last command after this reading (rad/s); the
        first reading is taken as it is. Changes no state."""
        deviation = dq - self._sent
        if self._velocity_deviation is None:
            return deviation
        return self._velocity_deviation + self._velocity_alpha * (deviation - self._velocity_deviation)

    def _tick(self, inputs: TickInputs, t0: int) -> tuple[np.ndarray, TickStatus]:
        q, dq, wrench = inputs.q, inputs.dq, inputs.wrench
        if self.phase is Phase.ENGAGED and self.kernel_unavailable is None and self.safety.stop_reason is None:
            code = self._compiled_tick(q, dq, wrench, (inputs.now_ns - inputs.joint_stamp_ns) * 1e-9,
                                       (inputs.now_ns - inputs.wrench_stamp_ns) * 1e-9)
            if code != kernel.FALLBACK:
                self._stale_objects = True
                if code != kernel.OK:
                    self._kernel_stop(code)
                safety = self.safety
                return self._out.copy(), _KernelTickStatus(
                    self._T_bytes.copy(), self._meta, self._in_force.tolist(), self.phase,
                    float(self._tool_speed[0]), safety.stop_reason, safety.stop_count,
                    (time.perf_counter_ns() - t0) * 1e-3, self.ts,
                )
        self._sync_objects()
        out, status = self._numpy_tick(inputs, t0)
        if self.kernel_unavailable is None:
            kernel_state.push_state(self, self._S)
        return out, status

    def _compiled_tick(self, q: np.ndarray, dq: np.ndarray, wrench: np.ndarray, joint_age_s: float,
                       wrench_age_s: float) -> int:
        """The kernel on this tick's inputs; inputs of another dtype or layout (the kernel is compiled
        for contiguous float64 only) are converted first."""
        try:
            return kernel.engaged_tick(self._P, self._S, self._T, q, dq, wrench, joint_age_s, wrench_age_s)
        except TypeError:
            q, dq, wrench = (np.ascontiguousarray(x, dtype=float) for x in (q, dq, wrench))
            return kernel.engaged_tick(self._P, self._S, self._T, q, dq, wrench, float(joint_age_s),
                                       float(wrench_age_s))

    def _kernel_stop(self, code: int) -> None:
        """A compiled tick ended in a protective stop: latch it with its reason."""
        self._sync_objects()
        if code == kernel.NON_FINITE_COMMAND:
            self.safety.trigger("non_finite_command", "the control law produced NaN or inf; check the inputs and gains")
        else:
            for level, watch, stop_code in self.watches:
                if stop_code == ("guard_violated" if code == kernel.GUARD_VIOLATED else "orientation_lost"):
                    self.safety.trigger(stop_code, f"{level.name}: {watch.message(level.sigma)}")
        self.phase = Phase.STOPPED

    def _numpy_tick(self, inputs: TickInputs, t0: int) -> tuple[np.ndarray, TickStatus]:
        """The tick in numpy: every phase, with the input checks' full diagnostics."""
        q, dq, wrench = inputs.q, inputs.dq, inputs.wrench
        safety = self.safety
        safety.check_inputs(
            q, dq, wrench,
            (inputs.now_ns - inputs.joint_stamp_ns) * 1e-9,
            (inputs.now_ns - inputs.wrench_stamp_ns) * 1e-9,
        )
        qdd = np.zeros(self.n)
        qdd_levels: dict[str, np.ndarray] = {}
        solved = False  # the levels ran this tick
        if safety.stopped:
            # Do not touch the kinematics with possibly non-finite inputs; ramp the last command to zero.
            kin = self.model.kinematics(np.where(np.isfinite(q), q, 0.0))
            out = safety.stop_step(self.dq_cmd)
            self.phase = Phase.STOPPED
        else:
            kin = self.model.kinematics(q)
            wrench_f = self._filter_wrench(wrench)
            rate = np.zeros(6) if self.wrench_prev is None else (wrench_f - self.wrench_prev) / self.ts
            self.wrench_prev = wrench_f
            if self.phase is None:
                self.phase = self._initial_phase(kin.rpy)
                if self.phase is Phase.PREPOSITIONING:
                    self.prepositioner.begin(kin)
            if self.phase is Phase.PREPOSITIONING:
                wish = self.prepositioner.step(kin)
                out = safety.filter(self.dq_cmd, [(wish - self.dq_cmd) / self.ts], q, kin.J[:3])
                if self.prepositioner.done(kin.rpy):
                    self.phase = Phase.ENGAGED
                elif self.prepositioner.timed_out:
                    safety.trigger(
                        "preposition_timeout",
                        f"the tool did not reach the level-1 bounds within {self.config.preposition.timeout_s:.0f} s",
                    )
            elif self.phase is Phase.ENGAGED:
                ctx = TickContext(
                    kin=kin, dq=dq, wrench=wrench_f, wrench_rate=rate, p_dot=kin.J @ dq,
                    dq_cmd_prev=self.dq_cmd, ts=self.ts,
                )
                solution, out = self._solve_and_limit(ctx)
                solved = True
                qdd = solution.qdd
                self._watch_violations()
                if self.safety.stopped:  # held too long past a bound: brake instead of carrying on
                    out = self.safety.stop_step(self.dq_cmd)
                qdd_levels = {lv.name: c for lv, c in zip(self._levels, solution.contributions)}
            else:  # refused to engage this very tick (outside the bounds, pre-positioning disabled)
                out = safety.stop_step(self.dq_cmd)
            if safety.stopped:
                self.phase = Phase.STOPPED
        self.dq_cmd = out
        for lv in self._one_side:
            lv.sent(out if solved else None)
        tool_v = kin.J[:3] @ out
        status = TickStatus(
            phase=self.phase,
            levels=tuple(
                LevelSnapshot(lv.name, lv.names, lv.phi, lv.sigma, lv.active, lv.predicted, lv.gains.gain, lv.u_plus)
                for lv in self._one_side
            ),
            qdd_levels=qdd_levels,
            qdd=qdd,
            rpy=kin.rpy,
            tool_speed_mps=math.sqrt(float(tool_v @ tool_v)),
            stop=safety.stop_reason,
            stop_count=safety.stop_count,
            compute_us=(time.perf_counter_ns() - t0) * 1e-3,
            ts=self.ts,
        )
        return out, status

    def _violation_watches(self) -> list[tuple[OneSideLevel, ViolationWatch, str]]:
        """One watch per protected level: (level, watch, stop code)."""
        sc = self.config.safety
        out = []
        for lv in self._one_side:
            if lv.name == "guard":
                units = tuple("rad" if n.startswith("j") else ("m/rad" if n == "reach" else "m") for n in lv.names)
                per = {"rad": math.radians(sc.guard_excess_deg), "m/rad": sc.guard_excess_reach, "m": sc.guard_excess_m}
                allowance = np.array([per[u] for u in units])
                out.append((lv, ViolationWatch(lv.names, allowance, units, sc.violation_time_s), "guard_violated"))
            elif lv.name == "level1":
                units = ("rad",) * len(lv.names)
                allowance = np.full(len(lv.names), math.radians(sc.level1_excess_deg))
                out.append((lv, ViolationWatch(lv.names, allowance, units, sc.violation_time_s), "orientation_lost"))
        return out

    def _watch_violations(self) -> None:
        for level, watch, code in self.watches:
            message = watch.update(level.sigma, self.ts)
            if message is not None:
                self.safety.trigger(code, f"{level.name}: {message}")
                return

    def _solve_and_limit(self, ctx: TickContext) -> tuple[PrioritySolution, np.ndarray]:
        """Solve the stack within the joint limits and pass it through the safety layer; while a
        predictive level finds that the *limited* command would push a constraint out within the
        tick, add its rows and do it again (at most ``MAX_PREDICTIVE_PASSES`` times). The check runs
        on the limited command because the limits scale lower levels, which can change what reaches
        a higher level's constraint."""
        rows = [level.rows(ctx) for level in self._levels]
        prev, kin = self.dq_cmd, ctx.kin
        for attempt in range(MAX_PREDICTIVE_PASSES + 1):
            solution, blocks, total = self._solve_blocks(rows, prev)
            p = self._protected
            keep = solution.projectors[p - 1] if p else None
            out = self.safety.filter(prev, blocks, kin.q, kin.J[:3], total, p, keep, ordered_tail=True)
            if attempt == MAX_PREDICTIVE_PASSES or self.safety.stopped:
                break
            qdd_sent = (out - prev) / self.ts
            added = False
            for j, level in self.predictive_levels:
                extra = level.predicted_rows(ctx, qdd_sent)
                if extra is not None:
                    A, b = rows[j]
                    rows[j] = (np.vstack((A, extra[0])), np.concatenate((b, extra[1])))
                    added = True
            if not added:
                break
        return solution, out

    def _solve_blocks(self, rows: list[tuple[np.ndarray, np.ndarray]],
                      prev: np.ndarray) -> tuple[PrioritySolution, list[np.ndarray], np.ndarray]:
        """The stack solved twice, with the operator's push and without it, and the admission
        blocks: each protected level (guard, level 1), then the correction (the speed reduction
        alone, below the protected levels), then the push: what level 2, the speed reduction's
        answer to it and the home posture add to that, scaled by the barrier on the guard and
        level-1 rows (:meth:`SafetyLayer.barrier_scale`). Scaling the push thus hands level 2's
        directions back to the speed reduction: a push held back near a wall is braked along its
        own direction instead of coasting on, and when the limits bind it is the push that gives,
        not the damping of what the last commands set moving (scaled together, one joint at its
        velocity limit had frozen both while the load tilted away). Returns the solution with the
        push, the blocks and their sum (rad/s²)."""
        p = self._protected
        solution = self.solver.solve(rows, self._tolerances)
        tols = self._tolerances
        without = self.solver.solve([*rows[:p], rows[p + 1]], [*tols[:p], tols[p + 1]])
        c = solution.contributions
        high = sum(c[:p]) if p else np.zeros(self.n)
        push = solution.qdd - without.qdd
        scale = self._barrier_scale(prev, solution.qdd, push)
        total = solution.qdd if scale == 1.0 else without.qdd + scale * push
        return solution, [*c[:p], without.qdd - high, scale * push], total

    def _barrier_scale(self, prev: np.ndarray, qdd: np.ndarray, push: np.ndarray) -> float:
        """How much of the push the guard's and level 1's rows let through (see
        :meth:`SafetyLayer.barrier_scale`), for the levels with predictive activation: the barrier
        is the push's side of anticipating a bound (without it, the paper's law)."""
        guarded = [lv for lv in self._one_side if lv.name in ("guard", "level1") and lv.predictive]
        if not guarded:
            return 1.0
        G = np.vstack([lv._G for lv in guarded]) if len(guarded) > 1 else guarded[0]._G
        sigma = np.concatenate([lv.sigma for lv in guarded]) if len(guarded) > 1 else guarded[0].sigma
        k = np.concatenate([lv.k for lv in guarded]) if len(guarded) > 1 else guarded[0].k
        return self.safety.barrier_scale(prev, qdd, push, G, sigma, self.ts + k)

    def _initial_phase(self, rpy: np.ndarray) -> Phase:
        if not self.prepositioner.needed(rpy):
            return Phase.ENGAGED
        if not self.config.preposition.enabled:
            self.safety.trigger(
                "outside_allowed_region",
                "the tool starts outside the level-1 bounds and pre-positioning is disabled; enable it or move the robot",
            )
            return Phase.STOPPED
        return Phase.PREPOSITIONING

    def _filter_wrench(self, wrench: np.ndarray) -> np.ndarray:
        if self.wrench_prev is None or self._filter_alpha == 1.0:
            return wrench.astype(float, copy=True)
        return self.wrench_prev + self._filter_alpha * (wrench - self.wrench_prev)

    def reset_refusal(self, inputs: TickInputs | None) -> str | None:
        """Why an operator's reset must be refused now, in words, or None: no inputs to check, or
        inputs that would stop the controller again at once (non-finite, stale, a force over the
        limit; :meth:`SafetyLayer.input_problem`, on the raw wrench). Changes nothing."""
        if inputs is None:
            return "there are no joint states and wrench to check yet"
        problem = self.safety.input_problem(inputs.q, inputs.dq, inputs.wrench,
                                            (inputs.now_ns - inputs.joint_stamp_ns) * 1e-9,
                                            (inputs.now_ns - inputs.wrench_stamp_ns) * 1e-9)
        return None if problem is None else f"{problem.code}: {problem.detail}"

    def reset_stop(self) -> None:
        """Clear a latched protective stop; the next tick re-decides between pre-positioning and engaging."""
        self._sync_objects()
        self.safety.reset()
        for _, watch, _ in self.watches:
            watch.reset()
        self.phase = None
        self.wrench_prev = None
        self._velocity_deviation = None
        if self.kernel_unavailable is None:
            kernel_state.push_state(self, self._S)
