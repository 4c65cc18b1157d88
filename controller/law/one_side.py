"""One-side sliding mode levels (paper §2, eq. (10)) with the adaptive switching gain (§2.2).

For each row φ = σ + K·σ̇; a row with φ ≥ 0 is in force and asks K·G·q̈ = −W·u⁺, where the weight W
grows while the row stays in force for more than ``window`` ticks and shrinks when it leaves
(never below its floor; eq. (21), :func:`controller.law.adaptive_gain.adapt_gain`). With
*predictive activation* (not in the paper), a row that the solved and limited command would switch
on within the tick is added before the stack is solved again, and the rows in force brake σ toward
its bound no faster than −σ/(Tₛ + K).
"""

from __future__ import annotations

import numpy as np

from controller.law.adaptive_gain import adapt_gain
from controller.law.jit import jit
from controller.law.records import BARRIER_SLACK, NQ


@jit
def one_side_rows(model, state, work, lv):
    """φ = σ + K·σ̇, the adaptive gains, and the rows in force of slot lv (eqs. (10), (18)).
    Rows go to ``work.A[lv]``, ``work.b[lv]``; their count to ``work.rows``."""
    m, ts, u = model.m[lv], model.ts, model.u_plus[lv]
    k, gain, run = model.k[lv], state.gain[lv], state.run[lv]
    phi_max = -np.inf
    for i in range(m):
        phi = state.sigma[lv, i] + k[i] * work.sigma_dot[lv, i]
        state.phi[lv, i] = phi
        state.active[lv, i] = phi >= 0.0  # pos(0) = 1
        phi_max = max(phi_max, phi)
        if model.adaptive[lv]:
            gain[i], run[i] = adapt_gain(phi, gain[i], run[i], model.window[lv], model.w_floor[lv, i],
                                         model.mu_ts[lv, i])
    if model.predictive[lv]:
        for i in range(m):
            rate = 0.0
            for j in range(NQ):
                rate += work.G[lv, i, j] * state.dq_cmd[j]
            work.horizon[lv, i] = ts + k[i]
            work.rate_prev[lv, i] = rate
            work.drift[lv, i] = state.sigma[lv, i] + work.horizon[lv, i] * rate
            state.predicted[lv, i] = False
    n = 0
    if phi_max >= 0.0:
        for i in range(m):
            if not state.active[lv, i]:
                continue
            b = -(gain[i] * u)
            if model.predictive[lv]:
                target = min(-state.sigma[lv, i] / work.horizon[lv, i], gain[i] * u)
                drift = work.rate_prev[lv, i] - state.rate_sent[lv, i] if state.has_sent[lv] else 0.0
                b = min(b, k[i] * (target - drift - work.rate_prev[lv, i]) / ts)
            for j in range(NQ):
                work.A[lv, n, j] = k[i] * work.G[lv, i, j]
            work.b[lv, n] = b
            n += 1
    work.rows[lv] = n


@jit
def predicted_rows(model, state, work, lv, qdd):
    """Append the rows predictive activation adds to slot lv after a solve and the limits gave
    ``qdd`` (rad/s²): rows whose φ one tick ahead passes 0. Returns whether any row was added."""
    m, ts, u = model.m[lv], model.ts, model.u_plus[lv]
    if m == 0:
        return False
    k = model.k[lv]
    any_new = False
    for i in range(m):
        g = 0.0
        for j in range(NQ):
            g += work.G[lv, i, j] * qdd[j]
        phi_next = work.drift[lv, i] + (ts * work.horizon[lv, i]) * g
        if phi_next > BARRIER_SLACK and not state.active[lv, i] and not state.predicted[lv, i]:
            state.predicted[lv, i] = True
            target = min(-state.sigma[lv, i] / work.horizon[lv, i], state.gain[lv, i] * u)
            n = work.rows[lv]
            for j in range(NQ):
                work.A[lv, n, j] = k[i] * work.G[lv, i, j]
            work.b[lv, n] = k[i] * (target - work.rate_prev[lv, i]) / ts
            work.rows[lv] = n + 1
            any_new = True
    return any_new


