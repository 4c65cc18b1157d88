"""One tick of the control law, every phase (paper §7, pseudo-code lines 1–26, and the safety layer).

:func:`tick` runs over the model, data and status records (:mod:`controller.law.records`):

0. q̇ from the joint-state samples (:mod:`controller.law.estimation`);
1. check the inputs: finite, fresh, |F| under the limit, or a latched protective stop;
2. kinematics p = l(q), J, J_n (:mod:`controller.law.kinematics`); ṗ = J·q̇; the wrench low-passed
   and its backward difference;
3. by phase:

   * not started (the first tick, or the first after a reset): engage if the tool is inside the
     level-1 bounds, else pre-position (or stop, if pre-positioning is disabled);
   * pre-positioning: one step of the move (:mod:`controller.law.preposition`), clamped; engaged
     once it is done, stopped if it times out;
   * engaged: the levels guard → 1 → 2 → 3 → 4 (:mod:`controller.law.constraints`,
     :mod:`controller.law.one_side`), the stack solved with and without the push
     (:mod:`controller.law.stack`), admitted within the limits (:mod:`controller.law.limits`),
     re-solved while predictive activation adds rows; then the violation watches;
   * stopped: the stop ramp, until an operator's reset (:func:`controller.law.model.reset_stop`);

4. q̇_c ← the command sent, for the next tick (the paper's q̇_c,prev).

The command goes to ``data.out``; a tick returns the stop code it latched (``records.NO_STOP`` if
none), and the code and the data say why, for the caller to put in words.
"""

from __future__ import annotations

import math

from controller.law.constraints import guard_rows, level1_rows, level2_rows
from controller.law.estimation import estimate
from controller.law.jit import jit
from controller.law.kinematics import kinematics
from controller.law.limits import admit_ordered, bounds, clamp, ramp_down
from controller.law import preposition
from controller.law.one_side import one_side_rows, predicted_rows
from controller.law.records import (
    ENGAGED, FORCE_LIMIT, GUARD, GUARD_VIOLATED, LEVEL1, LEVEL2, MAX_PREDICTIVE_PASSES, MAX_ROWS, NO_STOP,
    NON_FINITE_COMMAND, NON_FINITE_JOINT_STATE, NON_FINITE_WRENCH, NOT_STARTED, NQ, ORIENTATION_LOST,
    OUTSIDE_ALLOWED_REGION, PREPOSITION_TIMEOUT, PREPOSITIONING, SINGULAR_ORIENTATION, STALE_JOINT_STATE,
    STALE_WRENCH, STOPPED,
)
from controller.law.stack import solve_blocks


@jit
def input_problem(p, q, dq, wrench, joint_age_s, wrench_age_s):
    """What makes these inputs unusable, as a stop code (``NO_STOP`` if nothing): non-finite joint
    states or wrench, joint states or wrench older than their timeouts (s), |F| over the limit (N).
    Pure: also what an operator's reset is refused for while it lasts."""
    total = joint_age_s + wrench_age_s
    for i in range(NQ):
        total += q[i] * q[i] + dq[i] * dq[i]
    for i in range(6):
        total += wrench[i] * wrench[i]
    f2 = wrench[0] * wrench[0] + wrench[1] * wrench[1] + wrench[2] * wrench[2]
    if (math.isfinite(total) and joint_age_s <= p.joint_timeout and wrench_age_s <= p.wrench_timeout
            and f2 <= p.force_limit * p.force_limit):
        return NO_STOP  # the fast path: sums of squares are finite iff every element is
    for i in range(NQ):
        if not (math.isfinite(q[i]) and math.isfinite(dq[i])):
            return NON_FINITE_JOINT_STATE
    for i in range(6):
        if not math.isfinite(wrench[i]):
            return NON_FINITE_WRENCH
    if not joint_age_s <= p.joint_timeout:
        return STALE_JOINT_STATE
    if not wrench_age_s <= p.wrench_timeout:
        return STALE_WRENCH
    if math.sqrt(f2) > p.force_limit:
        return FORCE_LIMIT
    return NO_STOP


@jit
def latch(s, code):
    """Latch a protective stop with ``code``; the first one is kept until a reset. Returns the
    code if it was latched now, else NO_STOP."""
    if s.stopped:
        return NO_STOP
    s.stopped = True
    s.stop_code = code
    s.stop_count += 1
    return code


@jit
def tick(M, D, T, q, dq, wrench, joint_age_s, wrench_age_s, sample_ns, raw):
    """One control period over the model, data and status records M, D, T (one-element arrays of
    ``MODEL``, ``DATA``, ``STATUS``): q (rad), q̇ (rad/s; the robot's reported velocity if ``raw``,
    else one already differenced from the positions), the operator's wrench on the tool in the
    tool frame (N, N·m), the inputs' ages (s) and the joint states' stamp (ns, for the velocity
    from the positions). The command goes to ``D.out`` (rad/s); returns the stop code latched this
    tick, or ``NO_STOP``."""
    p, s = M[0], D[0]
    estimate(p, s, q, dq, sample_ns, raw, True)
    latched = step(p, s, q, s.v_est, wrench, joint_age_s, wrench_age_s)
    publish(s, T[0])
    return latched


@jit
def step(p, s, q, dq, wrench, joint_age_s, wrench_age_s):
    """The tick on the records themselves after step 0 (see :func:`tick`), q̇ estimated."""
    latched = NO_STOP
    if not s.stopped:  # while stopped, the first reason stands
        problem = input_problem(p, q, dq, wrench, joint_age_s, wrench_age_s)
        if problem != NO_STOP:
            latched = latch(s, problem)
    s.solved = False
    if s.stopped:
        # never the kinematics on non-finite inputs; ramp the last command down
        for i in range(NQ):
            s.q_safe[i] = q[i] if math.isfinite(q[i]) else 0.0
        kinematics(p, s, s.q_safe)
        ramp_down(p.limits, p.ts, s.dq_cmd, s.out)
        s.phase = STOPPED
    elif not kinematics(p, s, q):
        latched = latch(s, SINGULAR_ORIENTATION)
        ramp_down(p.limits, p.ts, s.dq_cmd, s.out)
        s.phase = STOPPED
    else:
        filter_wrench(p, s, wrench)
        for i in range(6):
            acc = 0.0
            for j in range(NQ):
                acc += s.J[i, j] * dq[j]
            s.p_dot[i] = acc
        if s.phase == NOT_STARTED:
            if not preposition.needed(p, s):
                s.phase = ENGAGED
            elif p.pp_enabled:
                s.phase = PREPOSITIONING
                preposition.begin(p, s)
            else:
                latched = latch(s, OUTSIDE_ALLOWED_REGION)
                s.phase = STOPPED
        if s.phase == PREPOSITIONING:
            preposition.step(p, s, q)
            for i in range(NQ):
                s.delta[i] = (s.v7[i] - s.dq_cmd[i]) / p.ts
            if not clamp(p.limits, p.ts, p.tool_speed_max, s.J, s.dq_cmd, s.delta, q, s.out, s.x, s.lo, s.hi,
                         s.v_up, s.v_down):
                latched = latch(s, NON_FINITE_COMMAND)
            if preposition.done(p, s):
                s.phase = ENGAGED
            elif preposition.timed_out(p, s):
                code = latch(s, PREPOSITION_TIMEOUT)
                latched = latched if latched != NO_STOP else code
        elif s.phase == ENGAGED:
            code = engaged(p, s, q, dq)
            latched = latched if latched != NO_STOP else code
        else:  # refused to engage this very tick
            ramp_down(p.limits, p.ts, s.dq_cmd, s.out)
        if s.stopped:
            s.phase = STOPPED
    for slot in range(2):  # G·q̇_c as sent, for the next tick's drift (predictive levels only)
        if p.present[slot] and p.predictive[slot]:
            if s.solved:
                for i in range(p.m[slot]):
                    acc = 0.0
                    for j in range(NQ):
                        acc += s.G[slot, i, j] * s.out[j]
                    s.rate_sent[slot, i] = acc
            s.has_sent[slot] = s.solved
    if not s.solved:
        for j in range(NQ):
            s.qdd[j] = 0.0
    speed2 = 0.0
    for r in range(3):
        acc = 0.0
        for i in range(NQ):
            acc += s.J[r, i] * s.out[i]
        speed2 += acc * acc
    s.tool_speed = math.sqrt(speed2)
    s.dq_cmd[:] = s.out
    return latched


@jit
def filter_wrench(p, s, wrench):
    """The wrench low-passed (``filter_alpha``; the first one as it is) into ``s.wrench_f``, and its
    backward difference (N/s, N·m/s; 0 on the first) into ``s.wrench_rate``."""
    ts = p.ts
    for i in range(6):
        if s.has_wrench_prev and p.filter_alpha != 1.0:
            wf = s.wrench_prev[i] + p.filter_alpha * (wrench[i] - s.wrench_prev[i])
        else:
            wf = wrench[i]
        s.wrench_rate[i] = (wf - s.wrench_prev[i]) / ts if s.has_wrench_prev else 0.0
        s.wrench_f[i] = wf
        s.wrench_prev[i] = wf
    s.has_wrench_prev = True


@jit
def engaged(p, s, q, dq):
    """The engaged branch: the levels, the solve and the limits, the watches. Returns the stop code
    it latched, or NO_STOP."""
    ts = p.ts
    # rows of every one-side level, then solve and limit, re-solving for predicted rows
    if p.present[GUARD]:
        guard_rows(p, s, q, dq)
        one_side_rows(p, s, GUARD)
    if p.present[LEVEL1]:
        level1_rows(p, s)
        one_side_rows(p, s, LEVEL1)
    level2_rows(p, s)
    one_side_rows(p, s, LEVEL2)
    finite = True
    bounds(p, s, q)
    for attempt in range(MAX_PREDICTIVE_PASSES + 1):
        solve_blocks(p, s, dq, q)
        finite = admit_ordered(p, s, q)
        if attempt == MAX_PREDICTIVE_PASSES or not finite:
            break
        for i in range(NQ):
            s.v7[i] = (s.out[i] - s.dq_cmd[i]) / ts  # q̈ the limited command implies
        added = False
        for slot in range(3):
            if p.present[slot] and p.predictive[slot]:
                added = predicted_rows(p, s, slot, s.v7) or added
        if not added:
            break
    s.solved = True
    latched = NO_STOP if finite else latch(s, NON_FINITE_COMMAND)
    if p.watch[GUARD] and watch(p, s, GUARD):
        code = latch(s, GUARD_VIOLATED)
        latched = latched if latched != NO_STOP else code
    elif p.watch[LEVEL1] and watch(p, s, LEVEL1):
        code = latch(s, ORIENTATION_LOST)
        latched = latched if latched != NO_STOP else code
    if s.stopped:  # held too long past a bound: brake instead of carrying on
        ramp_down(p.limits, ts, s.dq_cmd, s.out)
    return latched


@jit
def watch(p, s, lv):
    """Advance slot lv's violation clocks; True when a row has been past its allowance for
    ``hold_s`` (its index in ``s.watch_row``)."""
    worst, worst_t = 0, -1.0
    for i in range(p.m[lv]):
        if s.sigma[lv, i] > p.allowance[lv, i]:
            s.since[lv, i] += p.ts
        else:
            s.since[lv, i] = 0.0
        if s.since[lv, i] > worst_t:
            worst, worst_t = i, s.since[lv, i]
    s.watch_row = worst
    return worst_t >= p.hold_s


@jit
def publish(s, t):
    """Copy what the status reports from the state into the status record."""
    t.phi[:, :] = s.phi
    t.sigma[:, :] = s.sigma
    t.active[:, :] = s.active
    t.predicted[:, :] = s.predicted
    t.gain[:, :] = s.gain
    t.contrib[:, :] = s.contrib
    t.qdd[:] = s.qdd
    t.rpy[:] = s.rpy
    t.solved = s.solved
    for lv in range(3):  # rows in force (active or predicted) as a bit mask per slot: bit i = row i
        mask = 0
        for i in range(MAX_ROWS):
            if s.active[lv, i] or s.predicted[lv, i]:
                mask |= 1 << i
        t.in_force[lv] = mask


@jit
def inputs_problem(M, q, dq, wrench, joint_age_s, wrench_age_s):
    """:func:`input_problem` over the model record M (a one-element array), for callers outside
    the law (an operator's reset is refused while this is not ``NO_STOP``)."""
    return input_problem(M[0], q, dq, wrench, joint_age_s, wrench_age_s)
