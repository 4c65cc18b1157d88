"""Test oracle: the safety layer in numpy, as the controller ran it before the law was compiled whole
(the law's own is :mod:`controller.law.limits`). Always on, outside the paper's control law.

Every command leaving the controller passes :meth:`SafetyLayer.filter`. The command is
q̇_c = q̇_prev + Tₛ·Σᵢ Δq̈ᵢ, the sum of the priority levels' contributions, and the layer guarantees:

1. finite values (a non-finite contribution triggers a protective stop);
2. joint acceleration ≤ limit × speed ratio with respect to the previous command;
3. joint velocity ≤ URDF limit × speed ratio, and braking room before each joint's position limit;
4. tool linear speed ≤ the cap (default 0.25 m/s).

It does so *without breaking the priorities*. All limits are convex in q̈ (a box for 1–3, a ball in
tool velocity for 4), so a contribution can be scaled by the largest s ∈ [0, 1] that keeps the sum
inside them. The protected contributions (the joint-limit guard and level 1) are admitted first,
whole if they fit and otherwise scaled together (the engaged controller's admission) or with the
part of the previous command they leave free (the motion the operator drove) braked as little as
needed to make room (the other callers'). The remaining levels are then admitted
as one block, scaled together. Each lower contribution lies in the null space of the higher ones, so
scaling it never disturbs them; clipping joints one by one would, and scaling level 2 and level 3
separately would cut level 3's cleanup of level 2's side effects on roll and pitch first.

A protective stop is raised by :meth:`SafetyLayer.check_inputs` on non-finite or stale inputs and on
|F| above the limit, or by the caller (:meth:`trigger`). It is latched with its reason until
:meth:`reset`; while stopped the command decelerates to zero along its current direction, every
joint within its acceleration limit, all joints reaching zero together.
"""

from __future__ import annotations

import math
import numpy as np

from contract.stop_codes import StopCode
from controller.config import SafetyConfig
from controller.law.records import BARRIER_SLACK
from controller.safety import StopReason


def stop_reason(code: StopCode, **facts: object) -> StopReason:
    """The stop ``code`` in words, as the registry has the controller say it from ``facts``."""
    return StopReason(code.word, code.detail("controller", facts))


class ViolationWatch:
    """Times how long each constraint row stays beyond its bound by more than its allowance.

    The one-side SMC lets σ touch 0 and chatter about it; a row that stays clearly positive means
    the stack can no longer hold it (the guard outvoted, the robot out of reach), and carrying on
    would be moving blind. :meth:`update` returns the first row that has been so for ``hold_s``.

    Args:
        names: row names (for the stop's detail).
        allowance: how far past 0 each σ may be before its clock runs (the row's own unit).
        units: each row's unit, for the message.
        hold_s: how long a row may stay past its allowance (s).
    """

    def __init__(self, names: tuple[str, ...], allowance: np.ndarray, units: tuple[str, ...], hold_s: float) -> None:
        self.names = names
        self.allowance = np.asarray(allowance, dtype=float)
        self.units = units
        self.hold_s = hold_s
        self.since = np.zeros(len(names))

    def reset(self) -> None:
        self.since[:] = 0.0

    def update(self, sigma: np.ndarray, dt: float) -> str | None:
        """Advance the clocks by ``dt`` (s) with this tick's σ; the message of a row held too long, or None."""
        over = sigma > self.allowance
        self.since = np.where(over, self.since + dt, 0.0)
        if self.since[int(np.argmax(self.since))] < self.hold_s:
            return None
        return self.message(sigma)

    def message(self, sigma: np.ndarray) -> str:
        """What the longest-held row's clock says, for a stop's detail (σ of the tick that stopped)."""
        worst = int(np.argmax(self.since))
        unit = self.units[worst]
        excess = float(sigma[worst] - self.allowance[worst])
        scale, shown = (180.0 / np.pi, "°") if unit == "rad" else (1.0, f" {unit}")
        return (f"{self.names[worst]} has been past its bound by more than {self.allowance[worst] * scale:.3g}{shown} "
                f"for {self.since[worst]:.2f} s (now {excess * scale:.3g}{shown} more); the stack cannot hold it")


class SafetyLayer:
    """Clamps and protective stops for the joint velocity command.

    Args:
        config: limits and timeouts.
        velocity_limit: URDF joint velocity limits (rad/s), shape (n,).
        acceleration_limit: joint acceleration limits (rad/s²), shape (n,).
        lower, upper: joint position limits (rad), shape (n,).
        ts: control period (s).
    """

    def __init__(
        self,
        config: SafetyConfig,
        velocity_limit: np.ndarray,
        acceleration_limit: np.ndarray,
        lower: np.ndarray,
        upper: np.ndarray,
        ts: float,
    ) -> None:
        self.config = config
        self.v_max = np.asarray(velocity_limit, dtype=float) * config.speed_ratio
        self.a_max = np.asarray(acceleration_limit, dtype=float) * config.speed_ratio
        self.lower = np.asarray(lower, dtype=float)
        self.upper = np.asarray(upper, dtype=float)
        self.ts = ts
        self.dv_max = self.a_max * ts
        self._two_a = 2.0 * self.a_max
        # Inside these, even the full velocity limit leaves room to brake before the position limit.
        braking = self.v_max**2 / self._two_a
        self._brake_up = self.upper - braking
        self._brake_down = self.lower + braking
        self.stop_reason: StopReason | None = None
        self.stop_count = 0

    def set_period(self, ts: float) -> None:
        """Change the time between commands (s) the acceleration clamp assumes; for a caller whose
        commands are not periodic (the bridge forwards each one as it arrives)."""
        self.ts = ts
        self.dv_max = self.a_max * ts

    @property
    def stopped(self) -> bool:
        return self.stop_reason is not None

    def trigger(self, code: StopCode, **facts: object) -> None:
        """Latch a protective stop, in the registry's words from ``facts`` (the first reason is kept
        until :meth:`reset`)."""
        if self.stop_reason is None:
            self.stop_reason = stop_reason(code, **facts)
            self.stop_count += 1

    def reset(self) -> None:
        """Clear a latched stop; the caller decides when it is safe (e.g. an operator's reset)."""
        self.stop_reason = None

    def check_inputs(
        self,
        q: np.ndarray,
        dq: np.ndarray,
        wrench: np.ndarray,
        joint_age_s: float,
        wrench_age_s: float,
    ) -> None:
        """Trigger a stop if the inputs are unusable: non-finite, stale, or a force over the limit."""
        f2 = float(wrench[0] * wrench[0] + wrench[1] * wrench[1] + wrench[2] * wrench[2])
        # Fast path: sums of squares are finite iff every element is (barring absurd magnitudes,
        # which then fall through to the element-wise checks below).
        if (
            math.isfinite(float(q @ q) + float(dq @ dq) + float(wrench @ wrench))
            and joint_age_s <= self.config.joint_state_timeout_s
            and wrench_age_s <= self.config.wrench_timeout_s
            and f2 <= self.config.force_limit_n * self.config.force_limit_n
        ):
            return
        problem = self.input_problem(q, dq, wrench, joint_age_s, wrench_age_s)
        if problem is not None and self.stop_reason is None:
            self.stop_reason = problem
            self.stop_count += 1

    def input_problem(self, q: np.ndarray, dq: np.ndarray, wrench: np.ndarray, joint_age_s: float,
                      wrench_age_s: float) -> StopReason | None:
        """What makes these inputs unusable (non-finite, stale, a force over the limit), or None.
        Pure: also what an operator's reset is refused for while it lasts."""
        c = self.config
        if not (np.isfinite(q).all() and np.isfinite(dq).all()):
            return stop_reason(StopCode.NON_FINITE_JOINT_STATE)
        if not np.isfinite(wrench).all():
            return stop_reason(StopCode.NON_FINITE_WRENCH)
        if not joint_age_s <= c.joint_state_timeout_s:
            return stop_reason(StopCode.STALE_JOINT_STATE, joint_age_ms=joint_age_s * 1e3,
                               joint_timeout_ms=c.joint_state_timeout_s * 1e3)
        if not wrench_age_s <= c.wrench_timeout_s:
            return stop_reason(StopCode.STALE_WRENCH, wrench_age_ms=wrench_age_s * 1e3,
                               wrench_timeout_ms=c.wrench_timeout_s * 1e3)
        f = math.sqrt(float(wrench[0] ** 2 + wrench[1] ** 2 + wrench[2] ** 2))
        if f > c.force_limit_n:
            return stop_reason(StopCode.FORCE_LIMIT, force_n=f, force_limit_n=c.force_limit_n)
        return None

    def filter(
        self,
        dq_prev: np.ndarray,
        contributions: list[np.ndarray],
        q: np.ndarray,
        J_lin: np.ndarray,
        total: np.ndarray | None = None,
        protected: int = 0,
        keep: np.ndarray | None = None,
        ordered_tail: bool = False,
    ) -> np.ndarray:
        """Return the command to send (rad/s).

        Args:
            dq_prev: the command sent last tick (rad/s).
            contributions: joint accelerations (rad/s²) in priority order, highest first; their sum
                is what the controller wants. Ignored while stopped.
            q: measured joint positions (rad), for the braking room before the position limits.
            J_lin: the tool's linear Jacobian (3, n) at q.
            total: the sum of ``contributions`` if the caller has it already.
            protected: how many leading contributions must pass whole if at all possible (the
                joint-limit guard and level 1: the load's orientation is never traded for speed).
                The contributions after them are admitted as one block, scaled together: that way
                level 3 keeps cancelling what level 2's push does to the directions nobody above owns
                (scaled one by one, level 2's side effects on pitch would pass while level 3 is cut).
            keep: the projector onto the directions the protected levels leave free; when a limit
                blocks them, the part of ``dq_prev`` in those directions (the operator-driven
                motion) is braked, as little as needed, to make room.
            ordered_tail: the engaged controller's admission (:meth:`_limited_ordered`): the
                contributions after the protected ones are the corrections and then the
                operator's push, admitted one after the other; the push alone is kept out of the
                reserve (``reserve_fraction``), and the speed cap is kept by braking the free part
                of the command rather than by cutting contributions.
        """
        if self.stop_reason is not None:
            return self.stop_step(dq_prev)
        qdd = sum(contributions) if total is None else total
        ts = self.ts
        if not math.isfinite(float(qdd @ qdd)):
            self.trigger(StopCode.NON_FINITE_COMMAND)
            return self.stop_step(dq_prev)
        a = self.a_max
        share = 1.0 - self.config.reserve_fraction if ordered_tail else 1.0  # the push's share of the limits
        v_up, v_down = self.velocity_bounds(q, share)
        out = dq_prev + ts * qdd
        v = J_lin @ out
        # Saturated joints sit on their bound: round-off past it is not a reason to limit.
        slack = BARRIER_SLACK if ordered_tail else 0.0
        if (
            float(v @ v) <= (share * self.config.tool_speed_max_mps) ** 2
            and (np.abs(qdd) <= a + slack).all()
            and (out <= v_up + ts * slack).all()
            and (out >= -v_down - ts * slack).all()
        ):
            return out  # the common case: nothing to limit
        lo, hi = self.box(dq_prev, q)
        if ordered_tail:
            return self._limited_ordered(dq_prev, contributions, lo, hi, self.box(dq_prev, q, share), J_lin,
                                         protected, keep)
        return self._limited(dq_prev, contributions, lo, hi, J_lin, protected, keep)

    def barrier_scale(self, dq_prev: np.ndarray, qdd: np.ndarray, push: np.ndarray, G: np.ndarray,
                      sigma: np.ndarray, horizon: np.ndarray) -> float:
        """The largest s in [0, 1] such that the command dq_prev + Tₛ·(qdd − (1 − s)·push) (rad/s)
        brings no row of σ (G = ∂σ̇/∂q̇, shape (m, n)) towards its bound faster than −σ/τ, with τ
        the longer of ``approach_time_s`` and the row's ``horizon`` (Tₛ + K: faster, the push alone
        would switch the row's SMC on), or faster than it goes without the push where that is
        faster already: the push never makes a row approach quicker than the barrier allows, and
        never has to undo what the rest of the command does."""
        if G.shape[0] == 0:
            return 1.0
        ts = self.ts
        base = G @ (dq_prev + ts * (qdd - push))
        grow = ts * (G @ push)
        room = np.maximum(-sigma / np.maximum(self.config.approach_time_s, horizon), base) - base
        s = 1.0
        for g, r in zip(grow.tolist(), room.tolist()):
            if g > BARRIER_SLACK and g * s > r:
                s = max(0.0, r / g)
        return s

    def velocity_bounds(self, q: np.ndarray, share: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
        """(v_up, v_down), both ≥ 0 (rad/s): the command must stay in [−v_down, v_up]; ``share`` of
        the velocity limit, tightened near q_min/q_max by the room needed to brake."""
        v_max = self.v_max if share == 1.0 else self.v_max * share
        if (q > self._brake_up).any() or (q < self._brake_down).any():
            v_up = np.minimum(v_max, np.sqrt(self._two_a * np.maximum(self.upper - q, 0.0)))
            v_down = np.minimum(v_max, np.sqrt(self._two_a * np.maximum(q - self.lower, 0.0)))
            return v_up, v_down
        return v_max, v_max

    def box(self, dq_prev: np.ndarray, q: np.ndarray, share: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
        """(lo, hi): the joint accelerations (rad/s²) this tick may command after ``dq_prev`` (rad/s)
        at ``q`` (rad), within the acceleration limits and the velocity bounds of
        :meth:`velocity_bounds` for ``share`` (where the two disagree, the acceleration limit wins)."""
        v_up, v_down = self.velocity_bounds(q, share)
        a, ts = self.a_max, self.ts
        lo = np.maximum(-a, np.minimum((-v_down - dq_prev) / ts, a))
        hi = np.minimum(a, np.maximum((v_up - dq_prev) / ts, -a))
        return lo, hi

    def _limited_ordered(
        self,
        dq_prev: np.ndarray,
        blocks: list[np.ndarray],
        lo: np.ndarray,
        hi: np.ndarray,
        push_box: tuple[np.ndarray, np.ndarray],
        J_lin: np.ndarray,
        protected: int,
        keep: np.ndarray | None,
    ) -> np.ndarray:
        """The engaged controller's admission: ``blocks`` are the protected levels, the corrections
        and the push (rad/s²), in that order.

        1. The protected levels pass whole if they fit the box [lo, hi]; else they are admitted
           together, scaled by the largest factor that fits, and the push is left out (level 2
           yields to the guard and level 1). Together, not one after the other: level 1's rows
           cancel what the guard's answer does to roll and pitch, and a guard admitted first had
           taken the box that this cancelling needed (a push into the reach floor lost roll by
           2.4° while the guard braked).
        2. The corrections (the speed reduction) are admitted as far as they fit the box.
        3. The push is admitted as far as it fits ``push_box`` and the speed cap less the reserve.
        4. If the tool is still above the speed cap (the protected levels, or the Jacobian's change
           under a capped command, took it there), the free part of the command (``keep`` applied to
           it: the directions the protected levels leave free) is braked as little as brings it
           back, within the box (as far as the box allows: the cap never makes the guard or level 1
           give).

        Written over Python floats: with 7 joints and a few levels this beats numpy's per-call cost.
        """
        ts = self.ts
        cap = self.config.tool_speed_max_mps
        lo_l, hi_l, prev = lo.tolist(), hi.tolist(), dq_prev.tolist()
        rows = J_lin.tolist()
        n = len(prev)
        x = [min(max(0.0, lo_l[i]), hi_l[i]) for i in range(n)]
        rest = list(blocks[protected:])
        if protected:
            high = sum(blocks[:protected]).tolist()
            c = [x[i] + high[i] for i in range(n)]
            if all(lo_l[i] <= c[i] <= hi_l[i] for i in range(n)):
                x = c
            else:  # scaled together, so level 1 still cancels what the guard does to roll and pitch
                s = self._room(x, high, lo_l, hi_l)
                x = [x[i] + s * high[i] for i in range(n)]
                rest = rest[:-1]
        push = len(blocks) - 1 - protected if len(rest) == len(blocks) - protected else -1
        for k, block in enumerate(rest):
            if k == push:
                lo_b, hi_b = push_box[0].tolist(), push_box[1].tolist()
            else:
                lo_b, hi_b = lo_l, hi_l
            delta = block.tolist()
            s = self._room(x, delta, lo_b, hi_b)
            if s > 0.0 and k == push:
                a = self._velocity(rows, prev, ts, x)
                dv = [ts * sum(r[i] * delta[i] for i in range(n)) for r in rows]
                share = 1.0 - self.config.reserve_fraction
                s = min(s, self.ball_scale(a, dv, max(share * cap, math.sqrt(sum(c * c for c in a)))))
            if s > 0.0:
                x = [x[i] + s * delta[i] for i in range(n)]
        v = self._velocity(rows, prev, ts, x)
        if sum(c * c for c in v) > cap * cap:
            u = np.array([prev[i] + ts * x[i] for i in range(n)])
            free = (u if keep is None else keep @ u).tolist()
            brake = [-f / ts for f in free]
            beta = self._brake_to_cap(x, brake, lo_l, hi_l, v, rows, cap)
            x = [x[i] + beta * brake[i] for i in range(n)]
        return dq_prev + ts * np.array(x)

    @staticmethod
    def _velocity(rows: list[list[float]], prev: list[float], ts: float, x: list[float]) -> list[float]:
        """The tool's linear velocity J_v·(prev + Tₛ·x) (m/s)."""
        n = len(prev)
        return [sum(r[i] * (prev[i] + ts * x[i]) for i in range(n)) for r in rows]

    @staticmethod
    def _room(x: list[float], delta: list[float], lo: list[float], hi: list[float]) -> float:
        """The largest s in [0, 1] with x + s·delta in [lo, hi]; a joint already past a bound may come
        back, not go further, and a step within BARRIER_SLACK of zero (round-off on a saturated joint)
        constrains nothing."""
        s = 1.0
        for i in range(len(x)):
            d = delta[i]
            if d > BARRIER_SLACK:
                s = min(s, max(hi[i] - x[i], 0.0) / d)
            elif d < -BARRIER_SLACK:
                s = min(s, min(lo[i] - x[i], 0.0) / d)
        return s

    def _brake_to_cap(self, x: list[float], brake: list[float], lo: list[float], hi: list[float],
                      v: list[float], rows: list[list[float]], cap: float) -> float:
        """The smallest β in [0, 1] with |v + β·Tₛ·J_v·brake| ≤ cap, or, where the box allows less,
        the largest β the box allows (x + β·brake in [lo, hi] for x in the box)."""
        b_max = self._room(x, brake, lo, hi)
        ts = self.ts
        dv = [ts * sum(r[i] * brake[i] for i in range(len(x))) for r in rows]
        aa = sum(c * c for c in v)
        ad = sum(p * q for p, q in zip(v, dv))
        dd = sum(c * c for c in dv)
        if dd == 0.0:
            return 0.0
        disc = ad * ad - dd * (aa - cap * cap)
        if disc < 0.0:  # braking this way never reaches the cap: brake as far as the box allows
            return b_max
        return max(0.0, min(b_max, (-ad - math.sqrt(disc)) / dd))

    def _limited(
        self,
        dq_prev: np.ndarray,
        contributions: list[np.ndarray],
        lo: np.ndarray,
        hi: np.ndarray,
        J_lin: np.ndarray,
        protected: int = 0,
        keep: np.ndarray | None = None,
    ) -> np.ndarray:
        """Admit the contributions highest first, each scaled to fit (see the module docstring).

        Written over Python floats: with 7 joints and a few levels this beats numpy's per-call cost.
        """
        ts = self.ts
        cap = self.config.tool_speed_max_mps
        lo_l, hi_l, prev = lo.tolist(), hi.tolist(), dq_prev.tolist()
        rows = J_lin.tolist()
        n = len(prev)
        x = [min(max(0.0, lo_l[i]), hi_l[i]) for i in range(n)]

        def tool_velocity(qdd: list[float]) -> list[float]:
            return self._velocity(rows, prev, ts, qdd)

        v0 = tool_velocity(x)
        speed2 = sum(c * c for c in v0)
        if speed2 > cap * cap:
            # J changed under an already capped command: start from the command scaled back onto the cap
            # (as far as the box allows); the levels' contributions are then admitted from there.
            scale = cap / math.sqrt(speed2)
            goal = [((prev[i] + ts * x[i]) * scale - prev[i]) / ts for i in range(n)]
            x = [min(max(goal[i], lo_l[i]), hi_l[i]) for i in range(n)]
        tail = contributions[protected:]
        rest = [sum(tail)] if tail else []
        if protected:
            high = sum(contributions[:protected]).tolist()
            c = [x[i] + high[i] for i in range(n)]
            if self._fits(c, lo_l, hi_l, tool_velocity(c), cap):
                x = c
            elif keep is not None:
                brake = (-(keep @ dq_prev) / ts).tolist()
                beta = self._least_brake(c, brake, lo_l, hi_l, tool_velocity(c), rows, cap)
                if beta is not None:
                    x = [c[i] + beta * brake[i] for i in range(n)]
                else:  # cannot make room: admit the protected part scaled, then the rest
                    rest = list(contributions[:protected]) + rest
        for delta_arr in rest:
            delta = delta_arr.tolist()
            s = 1.0
            for i in range(n):
                d = delta[i]
                if d > 0.0:
                    s = min(s, (hi_l[i] - x[i]) / d)
                elif d < 0.0:
                    s = min(s, (lo_l[i] - x[i]) / d)
            if s <= 0.0:
                continue
            a = tool_velocity(x)
            dv = [ts * sum(r[i] * delta[i] for i in range(n)) for r in rows]
            s = min(s, self.ball_scale(a, dv, cap))
            if s > 0.0:
                x = [x[i] + s * delta[i] for i in range(n)]
        return dq_prev + ts * np.array(x)

    @staticmethod
    def _fits(x: list[float], lo: list[float], hi: list[float], v: list[float], cap: float) -> bool:
        return all(lo[i] <= x[i] <= hi[i] for i in range(len(x))) and sum(c * c for c in v) <= cap * cap

    def _least_brake(
        self,
        c: list[float],
        brake: list[float],
        lo: list[float],
        hi: list[float],
        v: list[float],
        rows: list[list[float]],
        cap: float,
    ) -> float | None:
        """Smallest β in [0, 1] with c + β·brake inside the box and the speed ball, or None."""
        b_lo, b_hi = 0.0, 1.0
        for i in range(len(c)):
            d = brake[i]
            if d > 0.0:
                b_lo, b_hi = max(b_lo, (lo[i] - c[i]) / d), min(b_hi, (hi[i] - c[i]) / d)
            elif d < 0.0:
                b_lo, b_hi = max(b_lo, (hi[i] - c[i]) / d), min(b_hi, (lo[i] - c[i]) / d)
            elif not lo[i] <= c[i] <= hi[i]:
                return None
        ts = self.ts
        dv = [ts * sum(r[i] * brake[i] for i in range(len(c))) for r in rows]
        aa = sum(x * x for x in v)
        ad = sum(x * y for x, y in zip(v, dv))
        dd = sum(x * x for x in dv)
        if dd == 0.0:
            if aa > cap * cap:
                return None
        else:
            disc = ad * ad - dd * (aa - cap * cap)
            if disc < 0.0:
                return None
            root = math.sqrt(disc)
            b_lo, b_hi = max(b_lo, (-ad - root) / dd), min(b_hi, (-ad + root) / dd)
        return b_lo if b_lo <= b_hi else None

    def stop_step(self, dq_prev: np.ndarray) -> np.ndarray:
        """One tick of a protective stop: toward zero along the current direction, within the limits."""
        mag = np.abs(dq_prev)
        with np.errstate(divide="ignore", invalid="ignore"):
            ratios = np.where(mag > 0.0, self.dv_max / mag, np.inf)
        s = min(1.0, float(np.min(ratios)))
        return dq_prev * (1.0 - s)

    @staticmethod
    def ball_scale(a: list[float], d: list[float], cap: float) -> float:
        """Largest s in [0, 1] with |a + s·d| ≤ cap, for |a| ≤ cap; a d under BARRIER_SLACK (m/s, round-off
        on a null-space motion) passes whole."""
        dd = sum(x * x for x in d)
        if dd <= BARRIER_SLACK * BARRIER_SLACK:
            return 1.0
        ad = sum(x * y for x, y in zip(a, d))
        aa = sum(x * x for x in a)
        if aa + 2.0 * ad + dd <= cap * cap:
            return 1.0
        disc = ad * ad - dd * (aa - cap * cap)
        return max(0.0, min(1.0, (-ad + math.sqrt(max(disc, 0.0))) / dd))
