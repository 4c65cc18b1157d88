"""The strict-priority solver of the stack (paper §4, eqs. (6)–(7)) and the admission blocks.

    q̈ᵢ = q̈ᵢ₋₁ + (Aᵢ·Nᵢ₋₁)⁺ (bᵢ − Aᵢ·q̈ᵢ₋₁),    Nᵢ = Nᵢ₋₁ − Vᵣ·Vᵣᵀ,    q̈₀ = 0, N₀ = I,

where Vᵣ spans the row space of Bᵢ = Aᵢ·Nᵢ₋₁ kept by the truncation s > tol·‖Aᵢ‖_F; the
pseudoinverse and the projector come from the same factorisation and the same truncation, so a
direction is either given to a level whole or left whole to the ones below. The stack is solved
with the operator's push (level 2 and the home posture) and without it, and the difference is the
push, which the guard's and level 1's barrier may scale (:func:`barrier`).
"""

from __future__ import annotations

import math

import numpy as np

from controller.law.constraints import wrap
from controller.law.jit import jit
from controller.law.linalg import eig_2x2, gram, sym_eig, sym_eig_warm
from controller.law.records import BARRIER_SLACK, LEVEL1, LEVEL2, NQ, ONE_SIDE, SPEED


@jit
def solve_rows(state, work, A, b, m, tol, fresh, warm):
    """One level A·q̈ = b (m rows) against ``work.N`` and ``work.qdd``: its increment into ``work.delta``,
    and N updated. ``warm``: start the
    eigen-decomposition from the speed level's last one (its six rows change little per tick)."""
    N, qdd, delta, Bm = work.N, work.qdd, work.delta, work.Bm
    fro = 0.0
    for i in range(m):
        for j in range(NQ):
            fro += A[i, j] * A[i, j]
            acc = 0.0
            for k in range(NQ):
                acc += A[i, k] * N[k, j]
            Bm[i, j] = acc
        r = b[i]
        if not fresh:
            for j in range(NQ):
                r -= A[i, j] * qdd[j]
        work.res[i] = r
    threshold = tol * fro ** 0.5
    t2 = threshold * threshold
    for j in range(NQ):
        delta[j] = 0.0
    if m == 1:  # closed form: B⁺ = Bᵀ/‖B‖², N ← N − BᵀB/‖B‖²
        s2 = 0.0
        for j in range(NQ):
            s2 += Bm[0, j] * Bm[0, j]
        if s2 > t2:
            f = work.res[0] / s2
            for j in range(NQ):
                delta[j] = Bm[0, j] * f
            for i in range(NQ):
                for j in range(NQ):
                    N[i, j] -= Bm[0, i] * (Bm[0, j] / s2)
        return
    U, lam = work.U, work.lam
    if m == 2:
        eig_2x2(Bm, U, lam)
    else:
        BBt = work.gram
        gram(Bm, m, BBt)
        if warm:
            sym_eig_warm(BBt, m, U, lam, state.W_speed, state.warm[1])
            state.warm[1] = True
        else:
            sym_eig(BBt, m, U, lam)
    v = work.v7
    for e in range(m):  # each retained direction: Vr_e = Bᵀu_e/s_e
        if not lam[e] > t2:
            continue
        sv = math.sqrt(lam[e])
        proj = 0.0
        for i in range(m):
            proj += U[i, e] * work.res[i]
        for j in range(NQ):
            acc = 0.0
            for i in range(m):
                acc += Bm[i, j] * U[i, e]
            v[j] = acc / sv
        for j in range(NQ):
            delta[j] += v[j] * (proj / sv)
        for i in range(NQ):
            for j in range(NQ):
                N[i, j] -= v[i] * v[j]


@jit
def solve_stack(model, state, work, dq, q, with_push):
    """Strict-priority solve of guard → 1 → 2 → 3 → 4 into ``work.qdd`` and ``work.contrib``;
    ``with_push`` False leaves levels 2 and 4 out (the second solve of :func:`solve_blocks`). ``work.keep`` gets the projector after the protected
    levels."""
    N, qdd, delta = work.N, work.qdd, work.delta
    for i in range(NQ):
        qdd[i] = 0.0
        for j in range(NQ):
            N[i, j] = 1.0 if i == j else 0.0
            work.keep[i, j] = N[i, j]
    fresh = True
    for lv in range(model.n_levels):
        kind = model.kind[lv]
        if kind == ONE_SIDE:
            slot = model.slot[lv]
            if slot == LEVEL2 and not with_push:
                continue
            rows = work.rows[slot]
            if rows == 0:
                for j in range(NQ):
                    work.contrib[lv, j] = 0.0
                if lv == model.protected - 1:
                    work.keep[:, :] = N
                continue
            solve_rows(state, work, work.A[slot], work.b[slot], rows, model.tol[lv], fresh, False)
        elif kind == SPEED:
            for i in range(6):
                work.b3[i] = -model.k3_v * work.p_dot[i] - model.u3_plus * np.sign(work.p_dot[i])
            for i in range(model.m[LEVEL1]):  # centring and angle damping (0 in the paper's law): level 1's angles pulled to their reference
                a = model.l1_axes[i]
                work.b3[3 + a] -= model.k3_c * wrap(work.rpy[a] - model.l1_ref[i]) + model.k3_w * work.p_dot[3 + a]
            solve_rows(state, work, work.J, work.b3, 6, model.tol[lv], fresh, True)
        elif not with_push:
            continue
        else:  # HOME: A = I, so (I·N)⁺ = N and nothing is left after it
            pull = push_share(model, work) * model.k4_p if model.k4_gate else model.k4_p
            for i in range(NQ):
                work.b4[i] = -model.k4_v * dq[i] + pull * (model.q0[i] - q[i])
            for i in range(NQ):
                acc = 0.0
                for j in range(NQ):
                    acc += N[i, j] * (work.b4[j] - qdd[j])
                delta[i] = acc
            for i in range(NQ):
                for j in range(NQ):
                    N[i, j] = 0.0
        for j in range(NQ):
            qdd[j] = delta[j] if fresh else qdd[j] + delta[j]
            work.contrib[lv, j] = delta[j]
        fresh = False
        if lv == model.protected - 1:
            work.keep[:, :] = N


@jit
def push_share(model, work):
    """How much of the pull home a hand's push asks for (``level4.pull_with_push``): the filtered
    wrench against level 2's thresholds, min(1, max(‖F_lin‖/F_l,0, |T_z|/F_γ,0))."""
    w = work.wrench_f
    share = math.sqrt(w[0] * w[0] + w[1] * w[1] + w[2] * w[2]) / model.f_threshold
    if model.guide_yaw:
        share = max(share, abs(w[5]) / model.t_threshold)
    return min(share, 1.0)


@jit
def barrier(model, state, work):
    """How much of the push ``work.blk_push`` the guard's and level 1's rows let through: the largest
    factor in [0, 1] such that no row of theirs approaches its bound faster than −σ/τ, with τ the
    longer of ``approach_time`` and Tₛ + K, or faster than it goes without the push where that is
    faster already. Only for the levels with predictive activation. The factor grows by at most
    ``push_return_step`` over last tick's (``state.push_scale``; 1 lets it come back at once)."""
    ts, prev = model.ts, state.dq_cmd
    scale = 1.0
    for slot in range(2):
        if not model.present[slot] or not model.predictive[slot]:
            continue
        for i in range(model.m[slot]):
            base = 0.0
            grow = 0.0
            for j in range(NQ):
                base += work.G[slot, i, j] * (prev[j] + ts * (work.qdd[j] - work.blk_push[j]))
                grow += work.G[slot, i, j] * work.blk_push[j]
            grow *= ts
            tau = max(model.approach_time, ts + model.k[slot, i])
            room = max(-state.sigma[slot, i] / tau, base) - base
            if grow > BARRIER_SLACK and grow * scale > room:
                scale = max(0.0, room / grow)
    return min(scale, state.push_scale + model.push_return_step)


@jit
def solve_blocks(model, state, work, dq, q):
    """The stack solved without and with the operator's push, and the admission blocks (rad/s²):
    each protected level (``work.high``), the correction (``work.blk_rest``: the speed reduction alone,
    below the protected levels) and the push (``work.blk_push``: what level 2, the speed reduction's
    answer to it and the home posture add), scaled by :func:`barrier`; their sum in ``work.total``.
    Scaling the push hands level 2's directions back to the speed reduction, so a push held back
    near a bound is braked along its own direction instead of coasting on."""
    pr = model.protected
    solve_stack(model, state, work, dq, q, False)
    for j in range(NQ):
        work.qdd0[j] = work.qdd[j]
    solve_stack(model, state, work, dq, q, True)
    for j in range(NQ):
        acc = 0.0
        for lv in range(pr):
            acc += work.contrib[lv, j]
        work.high[j] = acc
        work.blk_rest[j] = work.qdd0[j] - acc
        work.blk_push[j] = work.qdd[j] - work.qdd0[j]
    scale = barrier(model, state, work)
    work.push_scale = scale
    for j in range(NQ):
        work.total[j] = work.qdd[j] if scale == 1.0 else work.qdd0[j] + scale * work.blk_push[j]
        work.blk_push[j] *= scale


