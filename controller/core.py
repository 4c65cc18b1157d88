"""The controller core: one tick of the paper's algorithm (§7) plus the safety layer.

Each tick (paper pseudo-code, lines 1–26):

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
from controller.robot_model import Offset, SawyerModel
from controller.safety import SafetyLayer, StopReason, ViolationWatch
from controller.smc import AdaptiveSwitchingGain, chattering_bound


MAX_PREDICTIVE_PASSES = 2
"""Re-solves allowed per tick for predictive activation (each adds rows; two cover the cases seen)."""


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
    """

    q: np.ndarray
    dq: np.ndarray
    wrench: np.ndarray
    now_ns: int
    joint_stamp_ns: int
    wrench_stamp_ns: int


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


@dataclass(slots=True)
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

    phase: Phase
    levels: tuple[LevelSnapshot, ...]
    qdd_levels: dict[str, np.ndarray]
    qdd: np.ndarray
    rpy: np.ndarray
    tool_speed_mps: float
    stop: StopReason | None
    stop_count: int
    compute_us: float
    ts: float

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


def _deg(values: tuple[float, ...]) -> np.ndarray:
    return np.radians(np.asarray(values, dtype=float))


def build_model(config: ControllerConfig) -> SawyerModel:
    """The Sawyer model with the configured sensor and tool offsets."""
    t = config.tool
    return SawyerModel(
        sensor_offset=Offset(t.sensor_xyz_m, tuple(_deg(t.sensor_rpy_deg))),
        tool_offset=Offset(t.tool_xyz_m, tuple(_deg(t.tool_rpy_deg))),
    )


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
        levels.append(
            OneSideLevel(
                "guard",
                constraints,
                np.full(weights.size, g.k),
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

    Args:
        config: the controller configuration (default: the paper profile).
        model: a kinematic model; built from ``config.tool`` when omitted.
    """

    def __init__(self, config: ControllerConfig | None = None, model: SawyerModel | None = None) -> None:
        self.config = config if config is not None else default_config()
        self.config.validate()
        self.model = model if model is not None else build_model(self.config)
        self.ts = self.config.ts_s
        self.n = self.model.nq
        self.solver = PrioritySolver(self.n, self.config.rank_tolerance)
        self.levels = build_levels(self.config, self.model)
        self.one_side = [lv for lv in self.levels if isinstance(lv, OneSideLevel)]
        # The guard and level 1 lead the stack; the safety layer never trades them for speed.
        self._protected = sum(1 for lv in self.levels if lv.name in ("guard", "level1"))
        free = {"level2": self.config.level2.min_free_fraction, "speed": self.config.level3.min_free_fraction}
        self._tolerances = [free.get(lv.name) for lv in self.levels]
        self.predictive_levels = [
            (i, lv) for i, lv in enumerate(self.levels) if isinstance(lv, OneSideLevel) and lv.predictive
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
        fc = self.config.wrench_filter_hz
        self._filter_alpha = 1.0 if fc == 0.0 else 1.0 - math.exp(-2.0 * math.pi * fc * self.ts)
        self.reset()

    def reset(self) -> None:
        """Forget all history: zero command, no wrench history, ASG gains back to their initial values."""
        self.dq_cmd = np.zeros(self.n)
        self.wrench_prev: np.ndarray | None = None
        self.phase: Phase | None = None
        for level in self.levels:
            level.reset()
        for _, watch, _ in self.watches:
            watch.reset()
        self.safety.reset()

    def tick(self, inputs: TickInputs) -> tuple[np.ndarray, TickStatus]:
        """Run one control period and return (q̇_c to send in rad/s, status)."""
        t0 = time.perf_counter_ns()
        q, dq, wrench = inputs.q, inputs.dq, inputs.wrench
        if q.shape != (self.n,) or dq.shape != (self.n,) or wrench.shape != (6,):
            raise InputError(
                f"tick needs q and dq of shape ({self.n},) and a wrench of shape (6,), "
                f"got {q.shape}, {dq.shape}, {wrench.shape}"
            )
        safety = self.safety
        safety.check_inputs(
            q, dq, wrench,
            (inputs.now_ns - inputs.joint_stamp_ns) * 1e-9,
            (inputs.now_ns - inputs.wrench_stamp_ns) * 1e-9,
        )
        qdd = np.zeros(self.n)
        qdd_levels: dict[str, np.ndarray] = {}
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
                qdd = solution.qdd
                self._watch_violations()
                if self.safety.stopped:  # held too long past a bound: brake instead of carrying on
                    out = self.safety.stop_step(self.dq_cmd)
                qdd_levels = {lv.name: c for lv, c in zip(self.levels, solution.contributions)}
            else:  # refused to engage this very tick (outside the bounds, pre-positioning disabled)
                out = safety.stop_step(self.dq_cmd)
            if safety.stopped:
                self.phase = Phase.STOPPED
        self.dq_cmd = out
        tool_v = kin.J[:3] @ out
        status = TickStatus(
            phase=self.phase,
            levels=tuple(
                LevelSnapshot(lv.name, lv.names, lv.phi, lv.sigma, lv.active, lv.predicted, lv.gains.gain, lv.u_plus)
                for lv in self.one_side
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
        for lv in self.one_side:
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
        """Solve the stack and pass it through the safety layer; while a predictive level finds that the
        *limited* command would push a constraint out within the tick, add its rows and do it again
        (at most ``MAX_PREDICTIVE_PASSES`` times). The check runs on the limited command because the
        limits scale lower levels, which can change what reaches a higher level's constraint."""
        rows = [level.rows(ctx) for level in self.levels]
        prev, kin = self.dq_cmd, ctx.kin
        for attempt in range(MAX_PREDICTIVE_PASSES + 1):
            solution = self.solver.solve(rows, self._tolerances)
            keep = solution.projectors[self._protected - 1] if self._protected else None
            out = self.safety.filter(
                prev, solution.contributions, kin.q, kin.J[:3], solution.qdd, self._protected, keep
            )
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

    def reset_stop(self) -> None:
        """Clear a latched protective stop; the next tick re-decides between pre-positioning and engaging."""
        self.safety.reset()
        for _, watch, _ in self.watches:
            watch.reset()
        self.phase = None
        self.wrench_prev = None
