"""Test oracle: the controller's law in numpy, one tick of the paper's algorithm (§7) plus the safety layer.

This is how the controller ran before its law was compiled whole (:mod:`controller.law`), kept as
the readable statement the law is tested against (``tests/controller/test_controller_law.py``):

0. q̇ from the position samples, the tool's load out of the wrench, q̇ for the levels;
1. check the inputs (finite, fresh, |F| under the limit) — else a latched protective stop;
2. kinematics p = l(q), J, J_n (Pinocchio); ṗ = J·q̇; Ḟ by backward difference of the filtered wrench;
3. *pre-positioning* while the tool is outside the level-1 bounds (§3.4), then *engaged*:
   build the levels guard → 1 → 2 → 3 → 4 (each adapting its weights W with the ASG), solve the
   priority stack, q̇_c ← q̇_c,prev + Tₛ·q̈_c;
4. pass the command through the safety layer and remember what was sent.
"""

from __future__ import annotations

import math
import time

import numpy as np

from contract.settings import validate_settings
from contract.stop_codes import StopCode
from controller.config import AXES, ControllerConfig, GuardConfig, default_config
from controller.core import LevelSnapshot, Phase, TickInputs, TickStatus, build_model
from controller.law.records import MAX_PREDICTIVE_PASSES
from controller.robot_model import SawyerModel
from controller.safety import StopReason
from tests.support.oracle.smc import AdaptiveSwitchingGain
from controller.tool_load import ToolLoad
from tests.support.oracle.estimation import VelocityEstimate, estimate
from tests.support.oracle.levels import (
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
from tests.support.oracle.preposition import Prepositioner
from tests.support.oracle.priority import PrioritySolution, PrioritySolver
from tests.support.oracle.safety import SafetyLayer, ViolationWatch


def _deg(values: tuple[float, ...]) -> np.ndarray:
    return np.radians(np.asarray(values, dtype=float))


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
    centred = {AXES.index(a): math.radians(l1.ref_deg[AXES.index(a)]) for a in l1.axes}
    levels.append(SpeedReductionLevel(config.level3.k_v, config.level3.u_plus, config.level3.centring_gain, centred,
                                      config.level3.angle_damping))
    levels.append(HomePostureLevel(_deg(config.level4.q0_deg), config.level4.k_v, config.level4.k_p))
    return levels


class NumpyController:
    """Test oracle: the controller's law in numpy over readable objects (levels, adaptive gains,
    violation watches, the safety layer), as it ran before the law was compiled whole. Same
    interface as :class:`controller.core.CooperativeController` (``tick``, ``reset``,
    ``reset_stop``, ``reset_refusal``, ``phase``), so differential tests drive both alike.

    Args:
        config: the controller configuration (default: the paper profile).
        model: a kinematic model; built from ``config.tool`` when omitted.
    """

    def __init__(self, config: ControllerConfig | None = None, model: SawyerModel | None = None) -> None:
        self.config = config if config is not None else default_config()
        validate_settings(self.config)
        self.model = model if model is not None else build_model(self.config)
        self.ts = self.config.ts_s
        self.n = self.model.nq
        self.solver = PrioritySolver(self.n, self.config.rank_tolerance)
        self._levels = build_levels(self.config, self.model)
        self._one_side = [lv for lv in self._levels if isinstance(lv, OneSideLevel)]
        # The guard and level 1 lead the stack; the safety layer never trades them for speed.
        self._protected = sum(1 for lv in self._levels if lv.name in ("guard", "level1"))
        free = {"level2": self.config.level2.min_free_fraction, "speed": self.config.level3.min_free_fraction}
        self.tolerances = [free.get(lv.name) for lv in self._levels]
        """Per level, the stack's relative truncation tolerance (its ``min_free_fraction``; None: the solver's own)."""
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
        back = self.config.safety.push_return_s
        self._push_return_step = 1.0 if back == 0.0 else min(1.0, self.ts / back)
        self.velocity = VelocityEstimate(self.config)
        self.reset()

    @property
    def levels(self) -> list[Level]:
        """The priority stack, highest first (guard, 1, 2, 3, 4), with its state as of the last tick."""
        return self._levels

    @property
    def one_side(self) -> list[OneSideLevel]:
        """The one-side levels of the stack, highest first, as of the last tick."""
        return self._one_side

    @property
    def stop_reason(self) -> StopReason | None:
        return self.safety.stop_reason

    @property
    def stop_count(self) -> int:
        return self.safety.stop_count

    def reset(self) -> None:
        """Forget all history: zero command, no wrench history, ASG gains back to their initial values."""
        self.dq_cmd = np.zeros(self.n)
        self._sent = np.zeros(self.n)  # the last command
        self.push_scale = self._push_scale_now = 1.0  # the share of the push the barrier let through
        self.velocity.reset()
        self.wrench_prev: np.ndarray | None = None
        self.phase: Phase | None = None
        for level in self._levels:
            level.reset()
        for _, watch, _ in self.watches:
            watch.reset()
        self.safety.reset()
        self.tool_load.reset()

    def sensor_biased(self, q: np.ndarray) -> None:
        """Tell the tool-load compensation that the sensor was zeroed with the tool hanging still at
        joint positions ``q`` (rad). Whoever biases the sensor calls this."""
        self.tool_load.sensor_biased(q)

    def tick(self, inputs: TickInputs) -> tuple[np.ndarray, TickStatus]:
        """Run one control period and return (q̇_c to send in rad/s, status)."""
        t0 = time.perf_counter_ns()
        q = inputs.q
        dq, wrench = estimate(inputs, self.n, self.velocity, self.tool_load, self._sent)
        if dq is not inputs.dq or wrench is not inputs.wrench:
            inputs = TickInputs(q, dq, wrench, inputs.now_ns, inputs.joint_stamp_ns, inputs.wrench_stamp_ns,
                                inputs.joint_sample_ns)
        out, status = self._numpy_tick(inputs, t0)
        self._sent = out
        return out, status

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
                    safety.trigger(StopCode.PREPOSITION_TIMEOUT,
                                   preposition_timeout_s=self.config.preposition.timeout_s)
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

    def _violation_watches(self) -> list[tuple[OneSideLevel, ViolationWatch, StopCode]]:
        """One watch per protected level: (level, watch, stop code)."""
        sc = self.config.safety
        out = []
        for lv in self._one_side:
            if lv.name == "guard":
                units = tuple("rad" if n.startswith("j") else ("m/rad" if n == "reach" else "m") for n in lv.names)
                per = {"rad": math.radians(sc.guard_excess_deg), "m/rad": sc.guard_excess_reach, "m": sc.guard_excess_m}
                allowance = np.array([per[u] for u in units])
                out.append((lv, ViolationWatch(lv.names, allowance, units, sc.violation_time_s), StopCode.GUARD_VIOLATED))
            elif lv.name == "level1":
                units = ("rad",) * len(lv.names)
                allowance = np.full(len(lv.names), math.radians(sc.level1_excess_deg))
                out.append((lv, ViolationWatch(lv.names, allowance, units, sc.violation_time_s), StopCode.ORIENTATION_LOST))
        return out

    def _watch_violations(self) -> None:
        for level, watch, code in self.watches:
            message = watch.update(level.sigma, self.ts)
            if message is not None:
                self.safety.trigger(code, **{f"{level.name}_violation": f"{level.name}: {message}"})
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
        self.push_scale = self._push_scale_now  # once a tick: the push comes back by one step per tick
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
        solution = self.solver.solve(rows, self.tolerances)
        tols = self.tolerances
        without = self.solver.solve([*rows[:p], rows[p + 1]], [*tols[:p], tols[p + 1]])
        c = solution.contributions
        high = sum(c[:p]) if p else np.zeros(self.n)
        push = solution.qdd - without.qdd
        scale = min(self._barrier_scale(prev, solution.qdd, push), self.push_scale + self._push_return_step)
        self._push_scale_now = scale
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
            self.safety.trigger(StopCode.OUTSIDE_ALLOWED_REGION)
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
        self.safety.reset()
        for _, watch, _ in self.watches:
            watch.reset()
        self.phase = None
        self.wrench_prev = None
        self.velocity.deviation = None

    def take_state(self, law) -> None:
        """Take the state of ``law`` (a :class:`controller.core.CooperativeController` of the same
        configuration): its state record (and the gradients and drifts of its last tick's work record)
        and its estimators, into these objects. A differential test calls this before each tick, so
        both tick from the same state and a difference is that tick's own."""
        if law.tool_load.enabled:
            raise NotImplementedError("take_state copies no tool-load state; compare without a tool load")
        from controller.law import records as R

        d, w = law._state[0], law._work[0]
        phases = {R.PREPOSITIONING: Phase.PREPOSITIONING, R.ENGAGED: Phase.ENGAGED, R.STOPPED: Phase.STOPPED}
        self.phase = phases.get(int(d["phase"]))
        self.dq_cmd = d["dq_cmd"].copy()
        self.push_scale = float(d["push_scale"])
        self.wrench_prev = d["wrench_prev"].copy() if d["has_wrench_prev"] else None
        self.safety.stop_reason, self.safety.stop_count = law.stop_reason, law.stop_count
        slots = {"guard": R.GUARD, "level1": R.LEVEL1, "level2": R.LEVEL2}
        for lv in self._one_side:
            slot, m = slots[lv.name], len(lv.names)
            lv.gains.gain = d["gain"][slot, :m].copy()
            lv.gains.violated_run = [int(x) for x in d["run"][slot, :m]]
            lv.sigma, lv.phi = d["sigma"][slot, :m].copy(), d["phi"][slot, :m].copy()
            lv.active, lv.predicted = d["active"][slot, :m].astype(bool), d["predicted"][slot, :m].astype(bool)
            lv._G = w["G"][slot, :m].copy()
            lv._rate_prev, lv._drift = w["rate_prev"][slot, :m].copy(), w["drift"][slot, :m].copy()
            lv._horizon = w["horizon"][slot, :m].copy()
            lv._rate_sent = d["rate_sent"][slot, :m].copy() if d["has_sent"][slot] else None
        for lv, watch, _ in self.watches:
            watch.since = d["since"][slots[lv.name], : len(watch.names)].copy()
        pp = self.prepositioner
        pp.start_position, pp.target = d["pp_start"].copy(), d["pp_target"].copy()
        pp.rate, pp.elapsed_s = d["pp_rate"].copy(), float(d["pp_elapsed"])
        self._sent = d["dq_cmd"].copy()
        v = self.velocity
        v.last_sample = (d["last_q"].copy(), int(d["last_ns"]), d["last_v"].copy()) if d["has_last"] else None
        v.deviation = d["deviation"].copy() if d["has_deviation"] else None
        v.deviation_sample = (int(d["deviation_ns"]), d["deviation_q"].copy()) if d["has_deviation"] else None
