"""One tick of the control law, every phase (paper §7, pseudo-code lines 1–26, and the safety layer).

:func:`tick` runs over the model, state, work and status records (:mod:`controller.law.records`):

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

The command goes to ``work.out``; a tick returns the stop code it latched (``records.NO_STOP`` if
none), and the code and the records say why, for the caller to put in words.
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
def input_problem(model, q, dq, wrench, joint_age_s, wrench_age_s):
    """What makes these inputs unusable, as a stop code (``NO_STOP`` if nothing): non-finite joint
    states or wrench, joint states or wrench older than their timeouts (s), |F| over the limit (N).
    Pure: also what an operator's reset is refused for while it lasts."""
    total = joint_age_s + wrench_age_s
    for i in range(NQ):
        total += q[i] * q[i] + dq[i] * dq[i]
    for i in range(6):
        total += wrench[i] * wrench[i]
    f2 = wrench[0] * wrench[0] + wrench[1] * wrench[1] + wrench[2] * wrench[2]
    if (math.isfinite(total) and joint_age_s <= model.joint_timeout and wrench_age_s <= model.wrench_timeout
            and f2 <= model.force_limit * model.force_limit):
        return NO_STOP  # the fast path: sums of squares are finite iff every element is
    for i in range(NQ):
        if not (math.isfinite(q[i]) and math.isfinite(dq[i])):
            return NON_FINITE_JOINT_STATE
    for i in range(6):
        if not math.isfinite(wrench[i]):
            return NON_FINITE_WRENCH
    if not joint_age_s <= model.joint_timeout:
        return STALE_JOINT_STATE
    if not wrench_age_s <= model.wrench_timeout:
        return STALE_WRENCH
    if math.sqrt(f2) > model.force_limit:
        return FORCE_LIMIT
    return NO_STOP


@jit
def latch(state, code):
    """Latch a protective stop with ``code``; the first one is kept until a reset. Returns the
    code if it was latched now, else NO_STOP."""
    if state.stopped:
        return NO_STOP
    state.stopped = True
    state.stop_code = code
    state.stop_count += 1
    return code


@jit
def tick(model_rec, state_rec, work_rec, status_rec, q, dq, wrench, joint_age_s, wrench_age_s, sample_ns,
         difference):
    """One control period over the model, state, work and status records (one-element arrays of
    ``MODEL``, ``STATE``, ``WORK``, ``STATUS``): q (rad), q̇ (rad/s), the operator's wrench on the
    tool in the tool frame (N, N·m), the inputs' ages (s), the joint states' stamp (ns) and
    ``difference``: q̇ is the robot's report, to be differenced from the positions and their
    stamps where the profile asks for it (False: q̇ was differenced already). The command goes to
    ``work_rec.out`` (rad/s); returns the stop code latched this tick, or ``NO_STOP``."""
    model, state, work = model_rec[0], state_rec[0], work_rec[0]
    estimate(model, state, work, q, dq, sample_ns, difference, True)
    latched = step(model, state, work, q, work.v_est, wrench, joint_age_s, wrench_age_s)
    publish(state, work, status_rec[0])
    return latched


@jit
def step(model, state, work, q, dq, wrench, joint_age_s, wrench_age_s):
    """The tick on the records themselves after step 0 (see :func:`tick`), q̇ estimated."""
    latched = NO_STOP
    if not state.stopped:  # while stopped, the first reason stands
        problem = input_problem(model, q, dq, wrench, joint_age_s, wrench_age_s)
        if problem != NO_STOP:
            latched = latch(state, problem)
    work.solved = False
    if state.stopped:
        # never the kinematics on non-finite inputs; ramp the last command down
        for i in range(NQ):
            work.q_safe[i] = q[i] if math.isfinite(q[i]) else 0.0
        kinematics(model, work, work.q_safe)
        ramp_down(model.limits, model.ts, state.dq_cmd, work.out)
        state.phase = STOPPED
    elif not kinematics(model, work, q):
        latched = latch(state, SINGULAR_ORIENTATION)
        ramp_down(model.limits, model.ts, state.dq_cmd, work.out)
        state.phase = STOPPED
    else:
        filter_wrench(model, state, work, wrench)
        for i in range(6):
            acc = 0.0
            for j in range(NQ):
                acc += work.J[i, j] * dq[j]
            work.p_dot[i] = acc
        if state.phase == NOT_STARTED:
            if not preposition.needed(model, work):
                state.phase = ENGAGED
            elif model.pp_enabled:
                state.phase = PREPOSITIONING
                preposition.begin(model, state, work)
            else:
                latched = latch(state, OUTSIDE_ALLOWED_REGION)
                state.phase = STOPPED
        if state.phase == PREPOSITIONING:
            preposition.step(model, state, work, q)
            for i in range(NQ):
                work.delta[i] = (work.v7[i] - state.dq_cmd[i]) / model.ts
            if not clamp(model.limits, model.ts, model.tool_speed_max, work.J, state.dq_cmd, work.delta, q, work.out,
                         work.x, work.lo, work.hi, work.v_up, work.v_down):
                latched = latch(state, NON_FINITE_COMMAND)
            if preposition.done(model, state, work):
                state.phase = ENGAGED
            elif preposition.timed_out(model, state):
                code = latch(state, PREPOSITION_TIMEOUT)
                latched = latched if latched != NO_STOP else code
        elif state.phase == ENGAGED:
            code = engaged(model, state, work, q, dq)
            latched = latched if latched != NO_STOP else code
        else:  # refused to engage this very tick
            ramp_down(model.limits, model.ts, state.dq_cmd, work.out)
        if state.stopped:
            state.phase = STOPPED
    for slot in range(2):  # G·q̇_c as sent, for the next tick's drift (predictive levels only)
        if model.present[slot] and model.predictive[slot]:
            if work.solved:
                for i in range(model.m[slot]):
                    acc = 0.0
                    for j in range(NQ):
                        acc += work.G[slot, i, j] * work.out[j]
                    state.rate_sent[slot, i] = acc
            state.has_sent[slot] = work.solved
    if not work.solved:
        for j in range(NQ):
            work.qdd[j] = 0.0
    speed2 = 0.0
    for r in range(3):
        acc = 0.0
        for i in range(NQ):
            acc += work.J[r, i] * work.out[i]
        speed2 += acc * acc
    work.tool_speed = math.sqrt(speed2)
    state.dq_cmd[:] = work.out
    return latched


@jit
def filter_wrench(model, state, work, wrench):
    """The wrench low-passed (``filter_alpha``; the first one as it is) into ``work.wrench_f``, and its
    backward difference (N/s, N·m/s; 0 on the first) into ``work.wrench_rate``."""
    ts = model.ts
    for i in range(6):
        if state.has_wrench_prev and model.filter_alpha != 1.0:
            wf = state.wrench_prev[i] + model.filter_alpha * (wrench[i] - state.wrench_prev[i])
        else:
            wf = wrench[i]
        work.wrench_rate[i] = (wf - state.wrench_prev[i]) / ts if state.has_wrench_prev else 0.0
        work.wrench_f[i] = wf
        state.wrench_prev[i] = wf
    state.has_wrench_prev = True


@jit
def engaged(model, state, work, q, dq):
    """The engaged branch: the levels, the solve and the limits, the watches. Returns the stop code
    it latched, or NO_STOP."""
    ts = model.ts
    # rows of every one-side level, then solve and limit, re-solving for predicted rows
    if model.present[GUARD]:
        guard_rows(model, state, work, q, dq)
        one_side_rows(model, state, work, GUARD)
    if model.present[LEVEL1]:
        level1_rows(model, state, work)
        one_side_rows(model, state, work, LEVEL1)
    level2_rows(model, state, work)
    one_side_rows(model, state, work, LEVEL2)
    finite = True
    bounds(model, state, work, q)
    for attempt in range(MAX_PREDICTIVE_PASSES + 1):
        solve_blocks(model, state, work, dq, q)
        finite = admit_ordered(model, state, work, q)
        if attempt == MAX_PREDICTIVE_PASSES or not finite:
            break
        for i in range(NQ):
            work.v7[i] = (work.out[i] - state.dq_cmd[i]) / ts  # q̈ the limited command implies
        added = False
        for slot in range(3):
            if model.present[slot] and model.predictive[slot]:
                added = predicted_rows(model, state, work, slot, work.v7) or added
        if not added:
            break
    work.solved = True
    state.push_scale = work.push_scale
    latched = NO_STOP if finite else latch(state, NON_FINITE_COMMAND)
    if model.watch[GUARD] and watch(model, state, work, GUARD):
        code = latch(state, GUARD_VIOLATED)
        latched = latched if latched != NO_STOP else code
    elif model.watch[LEVEL1] and watch(model, state, work, LEVEL1):
        code = latch(state, ORIENTATION_LOST)
        latched = latched if latched != NO_STOP else code
    if state.stopped:  # held too long past a bound: brake instead of carrying on
        ramp_down(model.limits, ts, state.dq_cmd, work.out)
    return latched


@jit
def watch(model, state, work, lv):
    """Advance slot lv's violation clocks; True when a row has been past its allowance for
    ``hold_s`` (its index in ``work.watch_row``)."""
    worst, worst_t = 0, -1.0
    for i in range(model.m[lv]):
        if state.sigma[lv, i] > model.allowance[lv, i]:
            state.since[lv, i] += model.ts
        else:
            state.since[lv, i] = 0.0
        if state.since[lv, i] > worst_t:
            worst, worst_t = i, state.since[lv, i]
    work.watch_row = worst
    return worst_t >= model.hold_s


@jit
def publish(state, work, status):
    """Copy what the status reports from the state and the tick's outputs into the status record."""
    status.phi[:, :] = state.phi
    status.sigma[:, :] = state.sigma
    status.active[:, :] = state.active
    status.predicted[:, :] = state.predicted
    status.gain[:, :] = state.gain
    status.contrib[:, :] = work.contrib
    status.qdd[:] = work.qdd
    status.rpy[:] = work.rpy
    status.solved = work.solved
    for lv in range(3):  # rows in force (active or predicted) as a bit mask per slot: bit i = row i
        mask = 0
        for i in range(MAX_ROWS):
            if state.active[lv, i] or state.predicted[lv, i]:
                mask |= 1 << i
        status.in_force[lv] = mask


@jit
def inputs_problem(model_rec, q, dq, wrench, joint_age_s, wrench_age_s):
    """:func:`input_problem` over the model record (a one-element array), for callers outside the
    law (an operator's reset is refused while this is not ``NO_STOP``)."""
    return input_problem(model_rec[0], q, dq, wrench, joint_age_s, wrench_age_s)
