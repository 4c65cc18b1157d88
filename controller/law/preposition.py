"""Pre-positioning into the allowed region before the SMC engages (paper §3.4, §8.2 vii).

The one-side SMC assumes the state starts inside the allowed region; started 90° away (experiment 2)
its level-1 gains would be far too aggressive. This move turns the tool toward the level-1
references with a rate- and acceleration-limited proportional law on the wrapped RPY errors, holds
the tool's position where the move began, and steers the redundancy toward the home posture q₀:

    ṗ_d = [k_p·(p_start − p);  clip(k·e_rpy, ±ω_max) rate-limited by ±a_max·Tₛ  +  clip(K_i·∫e_rpy, ±ω_i)]
    q̇ = J⁺·ṗ_d + N_J·k_home·(q₀ − q)

(the stack's solver, here on two velocity-level tasks). The integral (K_i = 0 in the paper's
profile) makes up for a velocity loop that does not give what it is told, a bias or a stiction
band, which the proportional law alone leaves at rate / k short of the goal. It integrates
only near the goal (k·|e| under ω_max) and only while the tool turns toward it at less than half
of k·|e| (measured, ``work.p_dot``): where the loop gives what it is told the move is the
proportional one. Axes that level 1 leaves free keep the
angle they had when the move began. The move is done when every constrained error is under
``done_fraction`` of its bound and the RPY rates are slow.
"""

from __future__ import annotations

from controller.law.constraints import wrap
from controller.law.jit import jit
from controller.law.records import NQ
from controller.law.stack import solve_rows


@jit
def needed(model, work):
    """True when some constrained angle of ``work.rpy`` is outside its bound."""
    for a in range(3):
        if model.pp_axis[a] and abs(wrap(work.rpy[a] - model.pp_ref[a])) >= model.pp_dev[a]:
            return True
    return False


@jit
def begin(model, state, work):
    """Start a move from the current pose (``work.position``, ``work.rpy``)."""
    for i in range(3):
        state.pp_start[i] = work.position[i]
        state.pp_target[i] = model.pp_ref[i] if model.pp_axis[i] else work.rpy[i]
        state.pp_rate[i] = 0.0
        state.pp_integral[i] = 0.0
    state.pp_elapsed = 0.0


@jit
def step(model, state, work, q):
    """This tick's joint velocity of the move (rad/s) into ``work.v7``, from the kinematics at q."""
    state.pp_elapsed += model.ts
    for i in range(3):
        e = wrap(state.pp_target[i] - work.rpy[i])
        wish = min(max(model.pp_gain * e, -model.pp_rate_max), model.pp_rate_max)
        state.pp_rate[i] += min(max(wish - state.pp_rate[i], -model.pp_step_max), model.pp_step_max)
        sg = 1.0 if e >= 0.0 else -1.0
        stalled = sg * work.p_dot[3 + i] < 0.5 * model.pp_gain * abs(e)  # toward the goal at under half of k·|e|
        if model.pp_integral_gain > 0.0 and abs(model.pp_gain * e) < model.pp_rate_max and stalled:
            s = state.pp_integral[i] + model.pp_integral_gain * e * model.ts
            state.pp_integral[i] = min(max(s, -model.pp_integral_max), model.pp_integral_max)
        work.p_dot_d[i] = model.pp_position_gain * (state.pp_start[i] - work.position[i])
        work.p_dot_d[3 + i] = state.pp_rate[i] + state.pp_integral[i]
    N, v = work.N, work.qdd
    for i in range(NQ):
        v[i] = 0.0
        for j in range(NQ):
            N[i, j] = 1.0 if i == j else 0.0
    solve_rows(state, work, work.J, work.p_dot_d, 6, model.rank_tol, True, False)  # J·q̇ = ṗ_d
    for i in range(NQ):
        v[i] = work.delta[i]
    for i in range(NQ):  # then I·q̇ = k_home·(q₀ − q) in what is left: (I·N)⁺ = N
        acc = 0.0
        for j in range(NQ):
            acc += N[i, j] * (model.pp_home_gain * (model.q0[j] - q[j]) - v[j])
        work.v7[i] = v[i] + acc  # (work.qdd, used here as scratch, is zeroed by the tick: no stack was solved)


@jit
def done(model, state, work):
    """True when every constrained angle is within ``done_fraction`` of its bound and the move's
    RPY rate is no faster than the proportional law allows at the edge of that region."""
    widest = max(model.pp_dev[0], max(model.pp_dev[1], model.pp_dev[2]))
    slow = model.pp_gain * model.pp_done_fraction * widest + 1e-9
    for a in range(3):
        if model.pp_axis[a] and abs(wrap(state.pp_target[a] - work.rpy[a])) > model.pp_done_fraction * model.pp_dev[a]:
            return False
        if abs(state.pp_rate[a]) > slow:
            return False
    return True


@jit
def timed_out(model, state):
    return state.pp_elapsed > model.pp_timeout
