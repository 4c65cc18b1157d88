"""One-side sliding mode levels (paper §2, eq. (10)) with the adaptive switching gain (§2.2).

For each row φ = σ + K·σ̇; a row with φ ≥ 0 is in force and asks K·G·q̈ = −W·u⁺, where the weight W
grows while the row stays in force for more than ``window`` ticks and shrinks when it leaves
(never below its floor). With *predictive activation* (not in the paper), a row that the solved and
limited command would switch on within the tick is added before the stack is solved again, and the
rows in force brake σ toward its bound no faster than −σ/(Tₛ + K).
"""

from __future__ import annotations

import numpy as np

from controller.law.jit import jit
from controller.law.records import BARRIER_SLACK, NQ


@jit
def one_side_rows(p, s, lv):
    """φ = σ + K·σ̇, the adaptive gains, and the rows in force of slot lv (eqs. (10), (18)).
    Rows go to ``s.A[lv]``, ``s.b[lv]``; their count to ``s.rows``."""
    m, ts, u = p.m[lv], p.ts, p.u_plus[lv]
    k, gain, run = p.k[lv], s.gain[lv], s.run[lv]
    phi_max = -np.inf
    for i in range(m):
        phi = s.sigma[lv, i] + k[i] * s.sigma_dot[lv, i]
        s.phi[lv, i] = phi
        s.active[lv, i] = phi >= 0.0  # pos(0) = 1
        phi_max = max(phi_max, phi)
        if p.adaptive[lv]:
            if phi >= 0.0:
                f = 1.0 if run[i] >= p.window[lv] else 0.0
                run[i] += 1
            else:
                f = -1.0 if run[i] > 0 else 0.0
                run[i] = 0
            if f != 0.0:
                gain[i] = max(p.w_floor[lv, i], gain[i] + p.mu_ts[lv, i] * f)
    if p.predictive[lv]:
        for i in range(m):
            rate = 0.0
            for j in range(NQ):
                rate += s.G[lv, i, j] * s.dq_cmd[j]
            s.horizon[lv, i] = ts + k[i]
            s.rate_prev[lv, i] = rate
            s.drift[lv, i] = s.sigma[lv, i] + s.horizon[lv, i] * rate
            s.predicted[lv, i] = False
    n = 0
    if phi_max >= 0.0:
        for i in range(m):
            if not s.active[lv, i]:
                continue
            b = -(gain[i] * u)
            if p.predictive[lv]:
                target = min(-s.sigma[lv, i] / s.horizon[lv, i], gain[i] * u)
                drift = s.rate_prev[lv, i] - s.rate_sent[lv, i] if s.has_sent[lv] else 0.0
                b = min(b, k[i] * (target - drift - s.rate_prev[lv, i]) / ts)
            for j in range(NQ):
                s.A[lv, n, j] = k[i] * s.G[lv, i, j]
            s.b[lv, n] = b
            n += 1
    s.rows[lv] = n


@jit
def predicted_rows(p, s, lv, qdd):
    """Append the rows predictive activation adds to slot lv after a solve and the limits gave
    ``qdd`` (rad/s²): rows whose φ one tick ahead passes 0. Returns whether any row was added."""
    m, ts, u = p.m[lv], p.ts, p.u_plus[lv]
    if m == 0:
        return False
    k = p.k[lv]
    any_new = False
    for i in range(m):
        g = 0.0
        for j in range(NQ):
            g += s.G[lv, i, j] * qdd[j]
        phi_next = s.drift[lv, i] + (ts * s.horizon[lv, i]) * g
        if phi_next > BARRIER_SLACK and not s.active[lv, i] and not s.predicted[lv, i]:
            s.predicted[lv, i] = True
            target = min(-s.sigma[lv, i] / s.horizon[lv, i], s.gain[lv, i] * u)
            n = s.rows[lv]
            for j in range(NQ):
                s.A[lv, n, j] = k[i] * s.G[lv, i, j]
            s.b[lv, n] = k[i] * (target - s.rate_prev[lv, i]) / ts
            s.rows[lv] = n + 1
            any_new = True
    return any_new


