"""The constraints of the one-side levels: σ, σ̇ and G = ∂σ̇/∂q̇ per row (paper §3, §5).

* the guard: joint limits with a margin, the reach floor (the smallest singular value of the
  scaled Jacobian), the radius from the shoulder, and fence planes;
* level 1, eqs. (25)–(29): |wrap(θ − θ_ref)| − θ_max for the constrained RPY axes, G = H₁·J;
* level 2, eqs. (30)–(33): ‖F_lin‖ − F_l,0 (and |T_z| − F_γ,0 when yaw is guided), G = −H₂·J_n,
  with σ̇ the backward difference of σ.

Each writes its rows into its slot of the data record (``s.sigma``, ``s.sigma_dot``, ``s.G``).
"""

from __future__ import annotations

import math

import numpy as np

from controller.law.jit import jit
from controller.law.linalg import cross, gram, sym_eig_warm
from controller.law.records import GUARD, LEVEL1, LEVEL2, NQ


@jit
def guard_rows(p, s, q, dq):
    """Joint limits (with the margin), reach, radius and fences into slot GUARD, in that order:
    σ in rad, m/rad and m; the radius row counts the shoulder's own motion with q₀."""
    sig, sd, G = s.sigma[GUARD], s.sigma_dot[GUARD], s.G[GUARD]
    for i in range(NQ):
        for j in range(NQ):
            G[i, j] = 0.0
            G[NQ + i, j] = 0.0
        G[i, i] = 1.0
        G[NQ + i, i] = -1.0
        sig[i] = q[i] - p.jl_upper[i]
        sd[i] = dq[i]
        sig[NQ + i] = -q[i] + p.jl_lower[i]
        sd[NQ + i] = -dq[i]
    r = 2 * NQ
    if p.reach:
        reach_row(p, s, dq, r)
        r += 1
    if p.radius:
        c0, s0 = math.cos(q[0]), math.sin(q[0])
        x0, y0, z0 = p.shoulder0[0], p.shoulder0[1], p.shoulder0[2]
        shx, shy = c0 * x0 - s0 * y0, s0 * x0 + c0 * y0
        dx, dy, dz = s.position[0] - shx, s.position[1] - shy, s.position[2] - z0
        dist = math.sqrt(dx * dx + dy * dy + dz * dz)
        nx, ny, nz = (dx / dist, dy / dist, dz / dist) if dist > 0.0 else (0.0, 0.0, 0.0)
        rate = 0.0
        for j in range(NQ):
            jx, jy = s.J[0, j], s.J[1, j]
            if j == 0:  # the shoulder's own motion with q₀
                jx, jy = jx + shy, jy - shx
            G[r, j] = nx * jx + ny * jy + nz * s.J[2, j]
            rate += G[r, j] * dq[j]
        sig[r] = dist - p.max_radius
        sd[r] = rate
        r += 1
    for f in range(p.n_fences):
        nx, ny, nz = p.fence_n[f, 0], p.fence_n[f, 1], p.fence_n[f, 2]
        rate = 0.0
        for j in range(NQ):
            G[r, j] = -(nx * s.J[0, j] + ny * s.J[1, j] + nz * s.J[2, j])
            rate += G[r, j] * dq[j]
        sig[r] = p.fence_d[f] - (nx * s.position[0] + ny * s.position[1] + nz * s.position[2])
        sd[r] = rate
        r += 1


@jit
def reach_row(p, s, dq, r):
    """The reach row r: floor − s_min([J_v; L·J_ω]) (m/rad) and the analytic gradient of the
    smallest singular value, through the chain's joint axes and origins."""
    L = p.reach_length
    A, M, U, lam = s.A6, s.M6, s.U6, s.lam6
    for j in range(NQ):
        for i in range(3):
            A[i, j] = s.Jw[i, j]
            A[3 + i, j] = L * s.Jw[3 + i, j]
    gram(A, 6, M)
    sym_eig_warm(M, 6, U, lam, s.W_reach, s.warm[0])
    s.warm[0] = True
    smin = math.sqrt(max(lam[0], 0.0))
    s.sigma[GUARD, r] = p.reach_floor - smin
    G = s.G[GUARD]
    if smin > p.reach_skip * p.reach_floor:  # far from the floor: σ̇ = 0, no gradient (it cannot bind this tick)
        for j in range(NQ):
            G[r, j] = 0.0
        s.sigma_dot[GUARD, r] = 0.0
        return
    # v = Aᵀu/s; c_k = J_k,v × u_p + L·z_k × u_w
    upx, upy, upz, uwx, uwy, uwz = U[0, 0], U[1, 0], U[2, 0], U[3, 0], U[4, 0], U[5, 0]
    v = s.v7
    for j in range(NQ):
        acc = 0.0
        for i in range(6):
            acc += A[i, j] * U[i, 0]
        v[j] = acc / smin if smin > 0.0 else 0.0
    c = s.c3
    for k in range(NQ):
        jx, jy, jz = s.Jw[0, k], s.Jw[1, k], s.Jw[2, k]
        zx, zy, zz = s.Jw[3, k], s.Jw[4, k], s.Jw[5, k]
        ax, ay, az = cross(jx, jy, jz, upx, upy, upz)
        bx, by, bz = cross(zx, zy, zz, uwx, uwy, uwz)
        c[k, 0], c[k, 1], c[k, 2] = ax + L * bx, ay + L * by, az + L * bz
    # term 1 (i ≤ k): z_i · Σ_{k ≥ i} v_k c_k, a suffix sum
    acc = s.acc3
    acc[0] = acc[1] = acc[2] = 0.0
    for i in range(NQ - 1, -1, -1):
        acc[0] += v[i] * c[i, 0]
        acc[1] += v[i] * c[i, 1]
        acc[2] += v[i] * c[i, 2]
        s.grad[i] = s.Jw[3, i] * acc[0] + s.Jw[4, i] * acc[1] + s.Jw[5, i] * acc[2]
    # term 2 (i > k): J_i,v · (u_p × Σ_{k < i} v_k z_k), a prefix sum
    acc[0] = acc[1] = acc[2] = 0.0
    for i in range(1, NQ):
        acc[0] += v[i - 1] * s.Jw[3, i - 1]
        acc[1] += v[i - 1] * s.Jw[4, i - 1]
        acc[2] += v[i - 1] * s.Jw[5, i - 1]
        cx, cy, cz = cross(upx, upy, upz, acc[0], acc[1], acc[2])
        s.grad[i] += s.Jw[0, i] * cx + s.Jw[1, i] * cy + s.Jw[2, i] * cz
    rate = 0.0
    for j in range(NQ):
        G[r, j] = -s.grad[j]
        rate += G[r, j] * dq[j]
    s.sigma_dot[GUARD, r] = rate


@jit
def wrap(a):
    """Angle wrapped to (−π, π] (as ``controller.orientation.wrap_angle``)."""
    w = np.fmod(a + math.pi, 2.0 * math.pi)  # C fmod, as math.fmod
    if w <= 0.0:
        w += 2.0 * math.pi
    return w - math.pi


@jit
def level1_rows(p, s):
    """|wrap(θ − θ_ref)| − θ_max for the constrained axes, G = H₁·J (eqs. (25)–(29))."""
    for i in range(p.m[LEVEL1]):
        a = p.l1_axes[i]
        e = wrap(s.rpy[a] - p.l1_ref[i])
        sg = 1.0 if e >= 0.0 else -1.0
        s.sigma[LEVEL1, i] = abs(e) - p.l1_dev[i]
        s.sigma_dot[LEVEL1, i] = sg * s.p_dot[3 + a]
        for j in range(NQ):
            s.G[LEVEL1, i, j] = sg * s.J[3 + a, j]


@jit
def level2_rows(p, s):
    """‖F_lin‖ − F_l,0 and |T_z| − F_γ,0, G = −H₂·J_n, σ̇ the backward difference of σ
    (eqs. (30)–(33); the paper's Ḟ·F/‖F‖ reads 2‖F‖/Tₛ when the wrench flips every tick)."""
    w, rt = s.wrench_f, s.wrench_rate
    mag = math.sqrt(w[0] * w[0] + w[1] * w[1] + w[2] * w[2])
    ux, uy, uz = (w[0] / mag, w[1] / mag, w[2] / mag) if mag > 0.0 else (0.0, 0.0, 0.0)
    ts = p.ts
    px, py, pz = w[0] - ts * rt[0], w[1] - ts * rt[1], w[2] - ts * rt[2]  # last tick's wrench
    s.sigma[LEVEL2, 0] = mag - p.f_threshold
    s.sigma_dot[LEVEL2, 0] = (mag - math.sqrt(px * px + py * py + pz * pz)) / ts
    for j in range(NQ):
        s.G[LEVEL2, 0, j] = -(ux * s.Jn[0, j] + uy * s.Jn[1, j] + uz * s.Jn[2, j])
    if p.guide_yaw:
        sg = 1.0 if w[5] >= 0.0 else -1.0
        s.sigma[LEVEL2, 1] = abs(w[5]) - p.t_threshold
        s.sigma_dot[LEVEL2, 1] = (abs(w[5]) - abs(w[5] - ts * rt[5])) / ts
        for j in range(NQ):
            s.G[LEVEL2, 1, j] = -(sg * s.Jn[5, j])


