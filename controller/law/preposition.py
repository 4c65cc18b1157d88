"""Pre-positioning into the allowed region before the SMC engages (paper §3.4, §8.2 vii).

The one-side SMC assumes the state starts inside the allowed region; started 90° away (experiment 2)
its level-1 gains would be far too aggressive. This move turns the tool toward the level-1
references with a rate- and acceleration-limited proportional law on the wrapped RPY errors, holds
the tool's position where the move began, and steers the redundancy toward the home posture q₀:

    ṗ_d = [k_p·(p_start − p);  clip(k·e_rpy, ±ω_max) rate-limited by ±a_max·Tₛ]
    q̇ = J⁺·ṗ_d + N_J·k_home·(q₀ − q)

(the stack's solver, here on two velocity-level tasks). Axes that level 1 leaves free keep the
angle they had when the move began. The move is done when every constrained error is under
``done_fraction`` of its bound and the RPY rates are slow.
"""

from __future__ import annotations

from controller.law.constraints import wrap
from controller.law.jit import jit
from controller.law.records import NQ
from controller.law.stack import solve_rows


@jit
def needed(p, s):
    """True when some constrained angle of ``s.rpy`` is outside its bound."""
    for a in range(3):
        if p.pp_axis[a] and abs(wrap(s.rpy[a] - p.pp_ref[a])) >= p.pp_dev[a]:
            return True
    return False


@jit
def begin(p, s):
    """Start a move from the current pose (``s.position``, ``s.rpy``)."""
    for i in range(3):
        s.pp_start[i] = s.position[i]
        s.pp_target[i] = p.pp_ref[i] if p.pp_axis[i] else s.rpy[i]
        s.pp_rate[i] = 0.0
    s.pp_elapsed = 0.0


@jit
def step(p, s, q):
    """This tick's joint velocity of the move (rad/s) into ``s.v7``, from the kinematics at q."""
    s.pp_elapsed += p.ts
    for i in range(3):
        wish = min(max(p.pp_gain * wrap(s.pp_target[i] - s.rpy[i]), -p.pp_rate_max), p.pp_rate_max)
        s.pp_rate[i] += min(max(wish - s.pp_rate[i], -p.pp_step_max), p.pp_step_max)
        s.p_dot_d[i] = p.pp_position_gain * (s.pp_start[i] - s.position[i])
        s.p_dot_d[3 + i] = s.pp_rate[i]
    N, v = s.N, s.qdd
    for i in range(NQ):
        v[i] = 0.0
        for j in range(NQ):
            N[i, j] = 1.0 if i == j else 0.0
    solve_rows(s, s.J, s.p_dot_d, 6, p.rank_tol, True, False)  # J·q̇ = ṗ_d
    for i in range(NQ):
        v[i] = s.delta[i]
    for i in range(NQ):  # then I·q̇ = k_home·(q₀ − q) in what is left: (I·N)⁺ = N
        acc = 0.0
        for j in range(NQ):
            acc += N[i, j] * (p.pp_home_gain * (p.q0[j] - q[j]) - v[j])
        s.v7[i] = v[i] + acc  # (s.qdd, used here as scratch, is zeroed by the tick: no stack was solved)


@jit
def done(p, s):
    """True when every constrained angle is within ``done_fraction`` of its bound and the move's
    RPY rate is no faster than the proportional law allows at the edge of that region."""
    widest = max(p.pp_dev[0], max(p.pp_dev[1], p.pp_dev[2]))
    slow = p.pp_gain * p.pp_done_fraction * widest + 1e-9
    for a in range(3):
        if p.pp_axis[a] and abs(wrap(s.pp_target[a] - s.rpy[a])) > p.pp_done_fraction * p.pp_dev[a]:
            return False
        if abs(s.pp_rate[a]) > slow:
            return False
    return True


@jit
def timed_out(p, s):
    return s.pp_elapsed > p.pp_timeout
