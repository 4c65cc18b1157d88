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
def solve_rows(s, A, b, m, tol, fresh, warm):
    """One level A·q̈ = b (m rows) against ``s.N`` and ``s.qdd``: its increment into ``s.delta``,
    and N updated. ``warm``: start the
    eigen-decomposition from the speed level's last one (its six rows change little per tick)."""
    N, qdd, delta, Bm = s.N, s.qdd, s.delta, s.Bm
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
        s.res[i] = r
    threshold = tol * fro ** 0.5
    t2 = threshold * threshold
    for j in range(NQ):
        delta[j] = 0.0
    if m == 1:  # closed form: B⁺ = Bᵀ/‖B‖², N ← N − BᵀB/‖B‖²
        s2 = 0.0
        for j in range(NQ):
            s2 += Bm[0, j] * Bm[0, j]
        if s2 > t2:
            f = s.res[0] / s2
            for j in range(NQ):
                delta[j] = Bm[0, j] * f
            for i in range(NQ):
                for j in range(NQ):
                    N[i, j] -= Bm[0, i] * (Bm[0, j] / s2)
        return
    U, lam = s.U, s.lam
    if m == 2:
        eig_2x2(Bm, U, lam)
    else:
        M = s.M
        gram(Bm, m, M)
        if warm:
            sym_eig_warm(M, m, U, lam, s.W_speed, s.warm[1])
            s.warm[1] = True
        else:
            sym_eig(M, m, U, lam)
    v = s.v7
    for e in range(m):  # each retained direction: Vr_e = Bᵀu_e/s_e
        if not lam[e] > t2:
            continue
        sv = math.sqrt(lam[e])
        proj = 0.0
        for i in range(m):
            proj += U[i, e] * s.res[i]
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
def solve_stack(p, s, dq, q, with_push):
    """Strict-priority solve of guard → 1 → 2 → 3 → 4 into ``s.qdd`` and ``s.contrib``;
    ``with_push`` False leaves levels 2 and 4 out (the second solve of :func:`solve_blocks`). ``s.keep`` gets the projector after the protected
    levels."""
    N, qdd, delta = s.N, s.qdd, s.delta
    for i in range(NQ):
        qdd[i] = 0.0
        for j in range(NQ):
            N[i, j] = 1.0 if i == j else 0.0
            s.keep[i, j] = N[i, j]
    fresh = True
    for lv in range(p.n_levels):
        kind = p.kind[lv]
        if kind == ONE_SIDE:
            slot = p.slot[lv]
            if slot == LEVEL2 and not with_push:
                continue
            rows = s.rows[slot]
            if rows == 0:
                for j in range(NQ):
                    s.contrib[lv, j] = 0.0
                if lv == p.protected - 1:
                    s.keep[:, :] = N
                continue
            solve_rows(s, s.A[slot], s.b[slot], rows, p.tol[lv], fresh, False)
        elif kind == SPEED:
            for i in range(6):
                s.b3[i] = -p.k3_v * s.p_dot[i] - p.u3_plus * np.sign(s.p_dot[i])
            for i in range(p.m[LEVEL1]):  # the centring term (0 in the paper's law): level 1's angles pulled to their reference
                a = p.l1_axes[i]
                s.b3[3 + a] -= p.k3_c * wrap(s.rpy[a] - p.l1_ref[i])
            solve_rows(s, s.J, s.b3, 6, p.tol[lv], fresh, True)
        elif not with_push:
            continue
        else:  # HOME: A = I, so (I·N)⁺ = N and nothing is left after it
            for i in range(NQ):
                s.b4[i] = -p.k4_v * dq[i] + p.k4_p * (p.q0[i] - q[i])
            for i in range(NQ):
                acc = 0.0
                for j in range(NQ):
                    acc += N[i, j] * (s.b4[j] - qdd[j])
                delta[i] = acc
            for i in range(NQ):
                for j in range(NQ):
                    N[i, j] = 0.0
        for j in range(NQ):
            qdd[j] = delta[j] if fresh else qdd[j] + delta[j]
            s.contrib[lv, j] = delta[j]
        fresh = False
        if lv == p.protected - 1:
            s.keep[:, :] = N


@jit
def barrier(p, s):
    """How much of the push ``s.blk_push`` the guard's and level 1's rows let through: the largest
    factor in [0, 1] such that no row of theirs approaches its bound faster than −σ/τ, with τ the
    longer of ``approach_time`` and Tₛ + K, or faster than it goes without the push where that is
    faster already. Only for the levels with predictive activation."""
    ts, prev = p.ts, s.dq_cmd
    scale = 1.0
    for slot in range(2):
        if not p.present[slot] or not p.predictive[slot]:
            continue
        for i in range(p.m[slot]):
            base = 0.0
            grow = 0.0
            for j in range(NQ):
                base += s.G[slot, i, j] * (prev[j] + ts * (s.qdd[j] - s.blk_push[j]))
                grow += s.G[slot, i, j] * s.blk_push[j]
            grow *= ts
            tau = max(p.approach_time, ts + p.k[slot, i])
            room = max(-s.sigma[slot, i] / tau, base) - base
            if grow > BARRIER_SLACK and grow * scale > room:
                scale = max(0.0, room / grow)
    return scale


@jit
def solve_blocks(p, s, dq, q):
    """The stack solved without and with the operator's push, and the admission blocks (rad/s²):
    each protected level (``s.high``), the correction (``s.blk_rest``: the speed reduction alone,
    below the protected levels) and the push (``s.blk_push``: what level 2, the speed reduction's
    answer to it and the home posture add), scaled by :func:`barrier`; their sum in ``s.total``.
    Scaling the push hands level 2's directions back to the speed reduction, so a push held back
    near a bound is braked along its own direction instead of coasting on."""
    pr = p.protected
    solve_stack(p, s, dq, q, False)
    for j in range(NQ):
        s.qdd0[j] = s.qdd[j]
    solve_stack(p, s, dq, q, True)
    for j in range(NQ):
        acc = 0.0
        for lv in range(pr):
            acc += s.contrib[lv, j]
        s.high[j] = acc
        s.blk_rest[j] = s.qdd0[j] - acc
        s.blk_push[j] = s.qdd[j] - s.qdd0[j]
    scale = barrier(p, s)
    for j in range(NQ):
        s.total[j] = s.qdd[j] if scale == 1.0 else s.qdd0[j] + scale * s.blk_push[j]
        s.blk_push[j] *= scale


