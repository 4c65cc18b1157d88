"""The safety layer's limits on the command, compiled: always on, outside the paper's law.

The command is q̇_c = q̇_prev + Tₛ·q̈, and the limits are convex in q̈: a box for the joint
accelerations, the joint velocities and the braking room before each position limit, and a ball
for the tool's linear speed. So a contribution is scaled by the largest factor in [0, 1] that keeps
the sum inside them rather than clipped joint by joint, which would break the priorities.

* :func:`admit_ordered`: the engaged tick's admission of its blocks (the protected levels, the
  corrections, the operator's push), see its docstring;
* :func:`clamp`: one block within the limits, for the pre-positioning move and for the bridge's
  last clamp before the robot (:class:`controller.safety.CommandClamp`);
* :func:`ramp_down`: one tick of a protective stop.
"""

from __future__ import annotations

import math

import numpy as np

from controller.law.jit import jit
from controller.law.records import BARRIER_SLACK, NQ

V_MAX, A_MAX, LOWER, UPPER, BRAKE_UP, BRAKE_DOWN = range(6)
"""Rows of a limits array (6, NQ): velocity limit (rad/s) and acceleration limit (rad/s²), both
times the speed ratio; position limits (rad); and the positions inside which even the full velocity
limit leaves room to brake before the position limit (rad)."""


def limits_array(v_max: np.ndarray, a_max: np.ndarray, lower: np.ndarray, upper: np.ndarray) -> np.ndarray:
    """The limits array of :data:`V_MAX` … :data:`BRAKE_DOWN` from the joints' limits (rad/s,
    rad/s², rad; the speed ratio already applied)."""
    lim = np.empty((6, NQ))
    lim[V_MAX], lim[A_MAX], lim[LOWER], lim[UPPER] = v_max, a_max, lower, upper
    braking = lim[V_MAX] ** 2 / (2.0 * lim[A_MAX])
    lim[BRAKE_UP], lim[BRAKE_DOWN] = lim[UPPER] - braking, lim[LOWER] + braking
    return lim


@jit
def tool_speed2(J, prev, ts, x):
    """|J_v·(prev + Tₛ·x)|² (m²/s²), J_v the first three rows of J."""
    total = 0.0
    for r in range(3):
        acc = 0.0
        for i in range(NQ):
            acc += J[r, i] * (prev[i] + ts * x[i])
        total += acc * acc
    return total


@jit
def ball_terms(J, prev, ts, x, d):
    """(a·a, a·δ, δ·δ) for the tool velocity a = J_v·(prev + Tₛ·x) and its change δ = Tₛ·J_v·d per
    unit step along d: |a + t·δ|² = a·a + 2t·a·δ + t²·δ·δ."""
    aa = ad = dd = 0.0
    for r in range(3):
        a = 0.0
        dv = 0.0
        for i in range(NQ):
            a += J[r, i] * (prev[i] + ts * x[i])
            dv += ts * J[r, i] * d[i]
        aa += a * a
        ad += a * dv
        dd += dv * dv
    return aa, ad, dd


@jit
def ball_scale(J, prev, ts, x, d, cap):
    """Largest t in [0, 1] with |v(x) + t·Tₛ·J_v·d| ≤ cap, for |v(x)| ≤ cap. A step that changes
    the tool's velocity by less than BARRIER_SLACK (m/s: a motion in J_v's null space, such as the
    home posture's, up to round-off) passes whole: at |v(x)| = cap, round-off on the sign of a·δ
    would otherwise admit all of it or none."""
    aa, ad, dd = ball_terms(J, prev, ts, x, d)
    if dd <= BARRIER_SLACK * BARRIER_SLACK:
        return 1.0
    if aa + 2.0 * ad + dd <= cap * cap:
        return 1.0
    disc = ad * ad - dd * (aa - cap * cap)
    return max(0.0, min(1.0, (-ad + math.sqrt(max(disc, 0.0))) / dd))


@jit
def velocity_box(lim, q, prev, ts, share, v_up, v_down, lo, hi):
    """The command's velocity bounds at q (rad): −v_down ≤ q̇ ≤ v_up, both ≥ 0 (rad/s), ``share``
    of the velocity limit, tightened near a position limit to the speed that can still brake before
    it; and the box [lo, hi] of joint accelerations (rad/s²) that this tick may command after
    ``prev`` (rad/s) within them and the acceleration limit (where the two disagree, the
    acceleration limit wins). ``lim`` is the limits' array (rows :data:`V_MAX` … :data:`BRAKE_DOWN`)."""
    near = False
    for i in range(NQ):
        near = near or q[i] > lim[BRAKE_UP, i] or q[i] < lim[BRAKE_DOWN, i]
    for i in range(NQ):
        vm = lim[V_MAX, i] * share
        a = lim[A_MAX, i]
        if near:
            v_up[i] = min(vm, math.sqrt(2.0 * a * max(lim[UPPER, i] - q[i], 0.0)))
            v_down[i] = min(vm, math.sqrt(2.0 * a * max(q[i] - lim[LOWER, i], 0.0)))
        else:
            v_up[i] = v_down[i] = vm
        lo[i] = max(-a, min((-v_down[i] - prev[i]) / ts, a))
        hi[i] = min(a, max((v_up[i] - prev[i]) / ts, -a))


@jit
def bounds(model, state, work, q):
    """The velocity bounds and the boxes of this engaged tick: at the full limits, and at the
    push's share of them (1 − ``reserve``)."""
    velocity_box(model.limits, q, state.dq_cmd, model.ts, 1.0, work.v_up, work.v_down, work.lo, work.hi)
    velocity_box(model.limits, q, state.dq_cmd, model.ts, 1.0 - model.reserve, work.v_up_t, work.v_down_t, work.lo_t,
                 work.hi_t)


@jit
def admit(work, prev, ts, d, lo, hi, ball, cap):
    """x ← x + t·d with the largest t in [0, 1] that keeps each joint inside [lo, hi] or, where x
    is past a bound already, not going further; with ``ball``, also keeps the tool speed within
    max(cap, its speed at x)."""
    x = work.x
    t = 1.0
    for i in range(NQ):
        if d[i] > BARRIER_SLACK:
            t = min(t, max(hi[i] - x[i], 0.0) / d[i])
        elif d[i] < -BARRIER_SLACK:
            t = min(t, min(lo[i] - x[i], 0.0) / d[i])
    if t > 0.0 and ball:
        aa, _, _ = ball_terms(work.J, prev, ts, x, d)
        t = min(t, ball_scale(work.J, prev, ts, x, d, max(cap, math.sqrt(aa))))
    if t > 0.0:
        for i in range(NQ):
            x[i] += t * d[i]


@jit
def brake_to_cap(work, prev, ts, x, brake, cap):
    """The smallest β in [0, 1] bringing the tool speed to the cap along ``brake``, or as much as
    the box allows."""
    b_max = 1.0
    for i in range(NQ):
        d = brake[i]
        if d > BARRIER_SLACK:
            b_max = min(b_max, max(work.hi[i] - x[i], 0.0) / d)
        elif d < -BARRIER_SLACK:
            b_max = min(b_max, min(work.lo[i] - x[i], 0.0) / d)
    aa, ad, dd = ball_terms(work.J, prev, ts, x, brake)
    if dd == 0.0:
        return 0.0
    disc = ad * ad - dd * (aa - cap * cap)
    if disc < 0.0:
        return b_max
    return max(0.0, min(b_max, (-ad - math.sqrt(disc)) / dd))


@jit
def ramp_down(lim, ts, prev, out):
    """One tick of a protective stop into ``out``: the command ``prev`` (rad/s) toward zero along its
    own direction, every joint within its acceleration limit, all reaching zero together."""
    ratio = np.inf
    for i in range(NQ):
        mag = abs(prev[i])
        if mag > 0.0:
            ratio = min(ratio, lim[A_MAX, i] * ts / mag)
    f = 1.0 - min(1.0, ratio)
    for i in range(NQ):
        out[i] = prev[i] * f


@jit
def clamp(lim, ts, cap, J, prev, qdd, q, out, x, lo, hi, v_up, v_down):
    """The command prev + Tₛ·q̈ within the limits, into ``out`` (rad/s): q̈ (rad/s²) is scaled by the
    largest factor that keeps it inside the box at q and the tool's speed under ``cap`` (m/s; J's
    first three rows are the tool's linear Jacobian at q). If the last command alone is already
    over the cap (J changed under it), it is first scaled back onto the cap as far as the box
    allows. ``x``, ``lo``, ``hi``, ``v_up``, ``v_down`` are scratch (NQ each). Returns False, with
    the stop ramp in ``out``, if q̈ is not finite."""
    total = 0.0
    for i in range(NQ):
        total += qdd[i] * qdd[i]
    if not math.isfinite(total):
        ramp_down(lim, ts, prev, out)
        return False
    velocity_box(lim, q, prev, ts, 1.0, v_up, v_down, lo, hi)
    inside = True
    for i in range(NQ):
        out[i] = prev[i] + ts * qdd[i]
        inside = inside and abs(qdd[i]) <= lim[A_MAX, i] and -v_down[i] <= out[i] <= v_up[i]
    if inside and tool_speed2(J, prev, ts, qdd) <= cap * cap:
        return True  # the common case: nothing to limit
    for i in range(NQ):
        x[i] = min(max(0.0, lo[i]), hi[i])
    speed2 = tool_speed2(J, prev, ts, x)
    if speed2 > cap * cap:
        scale = cap / math.sqrt(speed2)
        for i in range(NQ):
            goal = ((prev[i] + ts * x[i]) * scale - prev[i]) / ts
            x[i] = min(max(goal, lo[i]), hi[i])
    t = 1.0
    for i in range(NQ):
        if qdd[i] > 0.0:
            t = min(t, (hi[i] - x[i]) / qdd[i])
        elif qdd[i] < 0.0:
            t = min(t, (lo[i] - x[i]) / qdd[i])
    if t > 0.0:
        t = min(t, ball_scale(J, prev, ts, x, qdd, cap))
        if t > 0.0:
            for i in range(NQ):
                x[i] += t * qdd[i]
    for i in range(NQ):
        out[i] = prev[i] + ts * x[i]
    return True


@jit
def admit_ordered(model, state, work, q):
    """The engaged tick's command prev + Tₛ·Σ blocks within the limits, into ``work.out``: the
    blocks are the protected levels (``work.high``: the guard and level 1), the corrections
    (``work.blk_rest``: the speed reduction) and the operator's push (``work.blk_push``), admitted so:

    1. the protected levels pass whole if they fit the box; else they are admitted together,
       scaled by the largest factor that fits, and the push is left out (level 2 yields to the
       guard and level 1). Together, because level 1's rows cancel what the guard's answer does
       to roll and pitch;
    2. the corrections, as far as they fit the box;
    3. the push, as far as it fits its share of the limits (1 − ``reserve``) and of the speed cap;
    4. if the tool is still over the speed cap, the part of the command the protected levels
       leave free (``work.keep``) is braked as little as brings it back, within the box.

    Returns False, with the stop ramp in ``work.out``, if q̈ was not finite."""
    prev, ts, qdd, cap = state.dq_cmd, model.ts, work.total, model.tool_speed_max
    total = 0.0
    for i in range(NQ):
        total += qdd[i] * qdd[i]
    if not math.isfinite(total):
        ramp_down(model.limits, ts, prev, work.out)
        return False
    share = 1.0 - model.reserve
    inside = True
    slack = BARRIER_SLACK  # saturated joints sit on their bound: round-off past it is not a limit
    for i in range(NQ):
        work.out[i] = prev[i] + ts * qdd[i]
        inside = (inside and abs(qdd[i]) <= model.limits[A_MAX, i] + slack
                  and -work.v_down_t[i] - ts * slack <= work.out[i] <= work.v_up_t[i] + ts * slack)
    if inside and tool_speed2(work.J, prev, ts, qdd) <= (share * cap) ** 2:
        return True  # the common case: nothing to limit
    x, lo, hi, c = work.x, work.lo, work.hi, work.cand
    for i in range(NQ):
        x[i] = min(max(0.0, lo[i]), hi[i])
    pr = model.protected
    split = False  # the protected part does not fit: admit it scaled as one, and no push
    if pr > 0:
        fits = True
        for i in range(NQ):
            c[i] = x[i] + work.high[i]
            fits = fits and lo[i] <= c[i] <= hi[i]
        if fits:
            x[:] = c
        else:
            split = True
    if split:
        admit(work, prev, ts, work.high, lo, hi, False, cap)
    admit(work, prev, ts, work.blk_rest, lo, hi, False, cap)
    if not split:
        admit(work, prev, ts, work.blk_push, work.lo_t, work.hi_t, True, share * cap)
    if tool_speed2(work.J, prev, ts, x) > cap * cap:
        brake = work.brake
        for i in range(NQ):
            u = 0.0
            if pr > 0:
                for j in range(NQ):
                    u += work.keep[i, j] * (prev[j] + ts * x[j])
            else:
                u = prev[i] + ts * x[i]
            brake[i] = -u / ts
        beta = brake_to_cap(work, prev, ts, x, brake, cap)
        for i in range(NQ):
            x[i] += beta * brake[i]
    for i in range(NQ):
        work.out[i] = prev[i] + ts * x[i]
    return True


