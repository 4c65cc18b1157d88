"""The constraints of the one-side levels: σ, σ̇ and G = ∂σ̇/∂q̇ per row (paper §3, §5).

* the guard: joint limits with a margin, the reach floor (the smallest singular value of the
  scaled Jacobian), the radius from the shoulder, and fence planes;
* level 1, eqs. (25)–(29): |wrap(θ − θ_ref)| − θ_max for the constrained RPY axes, G = H₁·J;
* level 2, eqs. (30)–(33): ‖F_lin‖ − F_l,0 (and |T_z| − F_γ,0 when yaw is guided), G = −H₂·J_n,
  with σ̇ the backward difference of σ.

Each writes its rows into its slot of the state and work records (``state.sigma``, ``work.sigma_dot``,
``work.G``).
"""

from __future__ import annotations

import math

import numpy as np

from controller.law.jit import jit
from controller.law.linalg import cross, gram, sym_eig_warm
from controller.law.records import GUARD, LEVEL1, LEVEL2, NQ


@jit
def guard_rows(model, state, work, q, dq):
    """Joint limits (with the margin), reach, radius and fences into slot GUARD, in that order:
    σ in rad, m/rad and m; the radius row counts the shoulder's own motion with q₀."""
    sig, sd, G = state.sigma[GUARD], work.sigma_dot[GUARD], work.G[GUARD]
    for i in range(NQ):
        for j in range(NQ):
            G[i, j] = 0.0
            G[NQ + i, j] = 0.0
        G[i, i] = 1.0
        G[NQ + i, i] = -1.0
        sig[i] = q[i] - model.jl_upper[i]
        sd[i] = dq[i]
        sig[NQ + i] = -q[i] + model.jl_lower[i]
        sd[NQ + i] = -dq[i]
    r = 2 * NQ
    if model.reach:
        reach_row(model, state, work, dq, r)
        r += 1
    if model.radius:
        c0, s0 = math.cos(q[0]), math.sin(q[0])
        x0, y0, z0 = model.shoulder0[0], model.shoulder0[1], model.shoulder0[2]
        shx, shy = c0 * x0 - s0 * y0, s0 * x0 + c0 * y0
        dx, dy, dz = work.position[0] - shx, work.position[1] - shy, work.position[2] - z0
        dist = math.sqrt(dx * dx + dy * dy + dz * dz)
        nx, ny, nz = (dx / dist, dy / dist, dz / dist) if dist > 0.0 else (0.0, 0.0, 0.0)
        rate = 0.0
        for j in range(NQ):
            jx, jy = work.J[0, j], work.J[1, j]
            if j == 0:  # the shoulder's own motion with q₀
                jx, jy = jx + shy, jy - shx
            G[r, j] = nx * jx + ny * jy + nz * work.J[2, j]
            rate += G[r, j] * dq[j]
        sig[r] = dist - model.max_radius
        sd[r] = rate
        r += 1
    for f in range(model.n_fences):
        nx, ny, nz = model.fence_n[f, 0], model.fence_n[f, 1], model.fence_n[f, 2]
        rate = 0.0
        for j in range(NQ):
            G[r, j] = -(nx * work.J[0, j] + ny * work.J[1, j] + nz * work.J[2, j])
            rate += G[r, j] * dq[j]
        sig[r] = model.fence_d[f] - (nx * work.position[0] + ny * work.position[1] + nz * work.position[2])
        sd[r] = rate
        r += 1


@jit
def reach_row(model, state, work, dq, r):
    """The reach row r: floor − s_min([J_v; L·J_ω]) (m/rad) and the analytic gradient of the
    smallest singular value, through the chain's joint axes and origins."""
    L = model.reach_length
    A, AAt, U, lam = work.A6, work.gram6, work.U6, work.lam6
    for j in range(NQ):
        for i in range(3):
            A[i, j] = work.Jw[i, j]
            A[3 + i, j] = L * work.Jw[3 + i, j]
    gram(A, 6, AAt)
    sym_eig_warm(AAt, 6, U, lam, state.W_reach, state.warm[0])
    state.warm[0] = True
    smin = math.sqrt(max(lam[0], 0.0))
    state.sigma[GUARD, r] = model.reach_floor - smin
    G = work.G[GUARD]
    if smin > model.reach_skip * model.reach_floor:  # far from the floor: σ̇ = 0, no gradient (it cannot bind now)
        for j in range(NQ):
            G[r, j] = 0.0
        work.sigma_dot[GUARD, r] = 0.0
        return
    # v = Aᵀu/s; c_k = J_k,v × u_p + L·z_k × u_w
    upx, upy, upz, uwx, uwy, uwz = U[0, 0], U[1, 0], U[2, 0], U[3, 0], U[4, 0], U[5, 0]
    v = work.v7
    for j in range(NQ):
        acc = 0.0
        for i in range(6):
            acc += A[i, j] * U[i, 0]
        v[j] = acc / smin if smin > 0.0 else 0.0
    c = work.c3
    for k in range(NQ):
        jx, jy, jz = work.Jw[0, k], work.Jw[1, k], work.Jw[2, k]
        zx, zy, zz = work.Jw[3, k], work.Jw[4, k], work.Jw[5, k]
        ax, ay, az = cross(jx, jy, jz, upx, upy, upz)
        bx, by, bz = cross(zx, zy, zz, uwx, uwy, uwz)
        c[k, 0], c[k, 1], c[k, 2] = ax + L * bx, ay + L * by, az + L * bz
    # term 1 (i ≤ k): z_i · Σ_{k ≥ i} v_k c_k, a suffix sum
    acc = work.acc3
    acc[0] = acc[1] = acc[2] = 0.0
    for i in range(NQ - 1, -1, -1):
        acc[0] += v[i] * c[i, 0]
        acc[1] += v[i] * c[i, 1]
        acc[2] += v[i] * c[i, 2]
        work.grad[i] = work.Jw[3, i] * acc[0] + work.Jw[4, i] * acc[1] + work.Jw[5, i] * acc[2]
    # term 2 (i > k): J_i,v · (u_p × Σ_{k < i} v_k z_k), a prefix sum
    acc[0] = acc[1] = acc[2] = 0.0
    for i in range(1, NQ):
        acc[0] += v[i - 1] * work.Jw[3, i - 1]
        acc[1] += v[i - 1] * work.Jw[4, i - 1]
        acc[2] += v[i - 1] * work.Jw[5, i - 1]
        cx, cy, cz = cross(upx, upy, upz, acc[0], acc[1], acc[2])
        work.grad[i] += work.Jw[0, i] * cx + work.Jw[1, i] * cy + work.Jw[2, i] * cz
    rate = 0.0
    for j in range(NQ):
        G[r, j] = -work.grad[j]
        rate += G[r, j] * dq[j]
    work.sigma_dot[GUARD, r] = rate


@jit
def wrap(a):
    """Angle wrapped to (−π, π] (as ``controller.orientation.wrap_angle``)."""
    w = np.fmod(a + math.pi, 2.0 * math.pi)  # C fmod, as math.fmod
    if w <= 0.0:
        w += 2.0 * math.pi
    return w - math.pi


@jit
def level1_rows(model, state, work):
    """|wrap(θ − θ_ref)| − θ_max for the constrained axes, G = H₁·J (eqs. (25)–(29))."""
    for i in range(model.m[LEVEL1]):
        a = model.l1_axes[i]
        e = wrap(work.rpy[a] - model.l1_ref[i])
        sg = 1.0 if e >= 0.0 else -1.0
        state.sigma[LEVEL1, i] = abs(e) - model.l1_dev[i]
        work.sigma_dot[LEVEL1, i] = sg * work.p_dot[3 + a]
        for j in range(NQ):
            work.G[LEVEL1, i, j] = sg * work.J[3 + a, j]


@jit
def level2_rows(model, state, work):
    """‖F_lin‖ − F_l,0 and |T_z| − F_γ,0, G = −H₂·J_n, σ̇ the backward difference of σ
    (eqs. (30)–(33); the paper's Ḟ·F/‖F‖ reads 2‖F‖/Tₛ when the wrench flips every tick)."""
    w, rt = work.wrench_f, work.wrench_rate
    mag = math.sqrt(w[0] * w[0] + w[1] * w[1] + w[2] * w[2])
    ux, uy, uz = (w[0] / mag, w[1] / mag, w[2] / mag) if mag > 0.0 else (0.0, 0.0, 0.0)
    ts = model.ts
    px, py, pz = w[0] - ts * rt[0], w[1] - ts * rt[1], w[2] - ts * rt[2]  # last tick's wrench
    state.sigma[LEVEL2, 0] = mag - model.f_threshold
    work.sigma_dot[LEVEL2, 0] = (mag - math.sqrt(px * px + py * py + pz * pz)) / ts
    for j in range(NQ):
        work.G[LEVEL2, 0, j] = -(ux * work.Jn[0, j] + uy * work.Jn[1, j] + uz * work.Jn[2, j])
    if model.guide_yaw:
        sg = 1.0 if w[5] >= 0.0 else -1.0
        state.sigma[LEVEL2, 1] = abs(w[5]) - model.t_threshold
        work.sigma_dot[LEVEL2, 1] = (abs(w[5]) - abs(w[5] - ts * rt[5])) / ts
        for j in range(NQ):
            work.G[LEVEL2, 1, j] = -(sg * work.Jn[5, j])


