"""The control law's records: the model (constants), the state, the work and a tick's status.

As Pinocchio splits ``Model`` from ``Data``, the law keeps what never changes after construction
apart from what a tick reads and writes, and what a tick carries to the next apart from what it
only works with:

* :data:`MODEL`: the kinematic chain, the levels' gains and bounds, the safety limits and the
  pre-positioning move (built from a :class:`controller.config.ControllerConfig` by
  :func:`controller.law.model.build_law_model`);
* :data:`STATE`: everything a tick carries to the next: the phase, the latched stop, the last
  command, the filtered wrench, the velocity estimate's memory, the adaptive gains, the violation
  clocks, the one-side levels' last σ, φ and rows in force, the pre-positioning move, and the
  eigenvectors the next eigen-decompositions start from;
* :data:`WORK`: a tick's outputs (the command, q̈ and its levels' shares, the RPY, the tool's
  speed) and its scratch (the kinematics, the rows, the solver's and the limits' arrays), so that
  a tick allocates nothing. A tick writes every field of it before it reads it, so nothing in it
  carries to the next tick (the levels' shares stay from the last solved tick, and are read only
  after a solve);
* :data:`STATUS`: what a tick's status reports, copied out of the state and the work once per tick.

Each is a NumPy structured dtype used as a one-element array (:func:`new_record`), so that compiled
functions take it by reference. One-side levels occupy fixed *slots* (:data:`GUARD`, :data:`LEVEL1`,
:data:`LEVEL2`) of up to :data:`MAX_ROWS` constraint rows each. Units are SI (rad, m, s, N) and
frames are those of ``docs/architecture.md``.
"""

from __future__ import annotations

import numpy as np

from contract.stop_codes import NO_STOP as _NO_STOP, latched_by

NQ = 7
"""Joints of the arm (the law is specialised to the Sawyer's seven)."""

MAX_ROWS = 32
"""Constraint rows per one-side level: 14 joint limits, reach, radius and up to 16 fences."""

MAX_FENCES = MAX_ROWS - 2 * NQ - 2
"""Fence planes the guard takes besides its joint limits, reach and radius rows."""

MAX_LEVELS = 5
"""Levels of the stack: guard, 1, 2, 3 (speed), 4 (home)."""

GUARD, LEVEL1, LEVEL2 = 0, 1, 2
"""Slots of the one-side levels."""

ONE_SIDE, SPEED, HOME = 0, 1, 2
"""Kinds of level in the stack."""

MAX_PREDICTIVE_PASSES = 2
"""Re-solves allowed per tick for predictive activation (each adds rows; two cover the cases seen)."""

BARRIER_SLACK = 1e-9
"""Below this, a block's share in a joint (rad/s²) or a push's change of a row's rate does not
count against a bound: a push in the null space of a row in force, or a block's share in a joint
that the others hold, is 0 up to round-off, and round-off on either side of 0 must not decide
between admitting a block and stopping it. Likewise a row is predicted to switch on only when φ̂
passes this (the barrier brings rows to φ̂ = 0 exactly, where round-off would pick the side), and
a command passes the limits' fast path up to it (a joint held on its bound sits there exactly)."""

# Phases (STATE.phase).
NOT_STARTED = -1
"""No tick since construction or since a reset: the next one decides between the two below."""
PREPOSITIONING, ENGAGED, STOPPED = 0, 1, 2

# Stop codes (STATE.stop_code; a tick returns the code it latched, or NO_STOP): the registry's
# (contract.stop_codes.StopCode), each of the law's as a plain int of this module named as its
# member (FORCE_LIMIT = 5 …), since the compiled code takes module-level ints as constants.
NO_STOP = _NO_STOP
globals().update({_code.name: int(_code) for _code in latched_by("controller")})

_B = MAX_ROWS * (MAX_PREDICTIVE_PASSES + 1)  # rows of a level with its predicted rows
_S = 3  # one-side slots

MODEL = np.dtype([
    # kinematic chain: joint i's placement in its parent (R, p), its axis, the tool in joint 7
    ("chain_R", "f8", (NQ, 3, 3)), ("chain_p", "f8", (NQ, 3)), ("axis", "f8", (NQ, 3)),
    ("tool_R", "f8", (3, 3)), ("tool_p", "f8", (3,)),
    ("ts", "f8"), ("rank_tol", "f8"), ("filter_alpha", "f8"),
    # step 0: q̇ from the positions, and the filter's step around the command (1: none)
    ("from_positions", "u1"), ("velocity_alpha", "f8"),
    # the stack, highest first: kind, one-side slot, truncation tolerance
    ("n_levels", "i8"), ("kind", "i8", (MAX_LEVELS,)), ("slot", "i8", (MAX_LEVELS,)),
    ("tol", "f8", (MAX_LEVELS,)), ("protected", "i8"),
    # one-side slots: rows, K, initial W, μ·Tₛ, floor, window, u⁺, predictive, adaptive
    ("present", "u1", (_S,)), ("m", "i8", (_S,)), ("k", "f8", (_S, MAX_ROWS)),
    ("w0", "f8", (_S, MAX_ROWS)), ("mu_ts", "f8", (_S, MAX_ROWS)), ("w_floor", "f8", (_S, MAX_ROWS)),
    ("window", "i8", (_S,)), ("u_plus", "f8", (_S,)), ("predictive", "u1", (_S,)), ("adaptive", "u1", (_S,)),
    # guard: joint limits with the margin, reach, radius, fences
    ("jl_upper", "f8", (NQ,)), ("jl_lower", "f8", (NQ,)),
    ("reach", "b1"), ("reach_floor", "f8"), ("reach_length", "f8"), ("reach_skip", "f8"),
    ("radius", "b1"), ("max_radius", "f8"), ("shoulder0", "f8", (3,)),
    ("n_fences", "i8"), ("fence_n", "f8", (MAX_ROWS, 3)), ("fence_d", "f8", (MAX_ROWS,)),
    # level 1 (axes, references, bounds) and level 2 (thresholds)
    ("l1_axes", "i8", (3,)), ("l1_ref", "f8", (3,)), ("l1_dev", "f8", (3,)),
    ("f_threshold", "f8"), ("t_threshold", "f8"), ("guide_yaw", "b1"),
    # levels 3 and 4 (k4_gate: the pull home scaled by the push, level4.pull_with_push)
    ("k3_v", "f8"), ("u3_plus", "f8"), ("k3_c", "f8"), ("k3_w", "f8"), ("q0", "f8", (NQ,)), ("k4_v", "f8"), ("k4_p", "f8"),
    ("k4_gate", "u1"),
    # safety layer and the input checks
    ("limits", "f8", (6, NQ)), ("tool_speed_max", "f8"),  # rows: controller.law.limits.V_MAX …
    ("approach_time", "f8"), ("reserve", "f8"), ("push_return_step", "f8"),
    ("force_limit", "f8"), ("joint_timeout", "f8"), ("wrench_timeout", "f8"),
    # violation watches (guard and level 1)
    ("watch", "u1", (_S,)), ("allowance", "f8", (_S, MAX_ROWS)), ("hold_s", "f8"),
    # pre-positioning (§3.4): per axis whether level 1 constrains it, its reference and bound;
    # gains, rate and acceleration limits, the done test, the timeout, the pull toward q0, the
    # integral's gain (1/s², 0 = none) and cap (rad/s)
    ("pp_enabled", "u1"), ("pp_axis", "u1", (3,)), ("pp_ref", "f8", (3,)), ("pp_dev", "f8", (3,)),
    ("pp_gain", "f8"), ("pp_position_gain", "f8"), ("pp_rate_max", "f8"), ("pp_step_max", "f8"),
    ("pp_done_fraction", "f8"), ("pp_timeout", "f8"), ("pp_home_gain", "f8"),
    ("pp_integral_gain", "f8"), ("pp_integral_max", "f8"),
])
"""The law's constants (one record). Flag arrays are u1: Numba takes no bool sub-arrays."""

STATE = np.dtype([
    # the phase, the latched stop, the last command sent (the paper's q̇_c,prev), the filtered wrench
    ("phase", "i8"), ("stopped", "u1"), ("stop_code", "i8"), ("stop_count", "i8"),
    ("dq_cmd", "f8", (NQ,)), ("wrench_prev", "f8", (6,)), ("has_wrench_prev", "b1"),
    # the one-side levels: the adaptive gains and their runs, the violation clocks, and the last
    # tick's σ, φ and rows in force (what the face reports between ticks), the rates last sent
    ("gain", "f8", (_S, MAX_ROWS)), ("run", "i8", (_S, MAX_ROWS)), ("since", "f8", (_S, MAX_ROWS)),
    ("sigma", "f8", (_S, MAX_ROWS)), ("phi", "f8", (_S, MAX_ROWS)),
    ("active", "u1", (_S, MAX_ROWS)), ("predicted", "u1", (_S, MAX_ROWS)),
    ("rate_sent", "f8", (_S, MAX_ROWS)), ("has_sent", "u1", (_S,)),
    # the share of the operator's push the barrier let through last tick (safety.push_return_s)
    ("push_scale", "f8"),
    # step 0: the last differenced sample (q, its velocity, its stamp), the filter's deviation and
    # the sample it last took in (its stamp and q)
    ("last_q", "f8", (NQ,)), ("last_v", "f8", (NQ,)), ("last_ns", "i8"), ("has_last", "u1"),
    ("deviation", "f8", (NQ,)), ("has_deviation", "u1"), ("deviation_ns", "i8"), ("deviation_q", "f8", (NQ,)),
    # the pre-positioning move: where it holds the tool (m), its RPY target, its RPY rate, its time,
    # the integral's part of its RPY rate (rad/s)
    ("pp_start", "f8", (3,)), ("pp_target", "f8", (3,)), ("pp_rate", "f8", (3,)), ("pp_elapsed", "f8"),
    ("pp_integral", "f8", (3,)),
    # the eigenvectors the reach row's and the speed level's eigen-decompositions start from
    ("W_reach", "f8", (6, 6)), ("W_speed", "f8", (6, 6)), ("warm", "u1", (2,)),
])
"""What a tick carries to the next (one record): see the module docstring."""

WORK = np.dtype([
    # outputs of the tick: the command (rad/s), the solver's q̈ and its levels' shares, the pose's
    # RPY, the tool's speed, the row the violation watch last looked at
    ("out", "f8", (NQ,)), ("qdd", "f8", (NQ,)), ("contrib", "f8", (MAX_LEVELS, NQ)), ("solved", "u1"),
    ("rpy", "f8", (3,)), ("tool_speed", "f8"), ("watch_row", "i8"),
    # the share of the push the barrier let through (state.push_scale takes the last solve's)
    ("push_scale", "f8"),
    # step 0's estimate of q̇
    ("v_est", "f8", (NQ,)),
    # kinematics at q, the filtered wrench and its rate, ṗ
    ("position", "f8", (3,)), ("R", "f8", (3, 3)), ("J", "f8", (6, NQ)), ("Jn", "f8", (6, NQ)),
    ("Jw", "f8", (6, NQ)), ("joint_p", "f8", (NQ, 3)), ("joint_z", "f8", (NQ, 3)),
    ("wrench_f", "f8", (6,)), ("wrench_rate", "f8", (6,)), ("p_dot", "f8", (6,)),
    # the one-side levels' σ̇ and G, and predictive activation's rates, drifts and horizons
    ("sigma_dot", "f8", (_S, MAX_ROWS)), ("G", "f8", (_S, MAX_ROWS, NQ)),
    ("rate_prev", "f8", (_S, MAX_ROWS)), ("drift", "f8", (_S, MAX_ROWS)), ("horizon", "f8", (_S, MAX_ROWS)),
    # scratch: rows per one-side slot, the solver, the reach constraint, the safety filter
    ("A", "f8", (_S, _B, NQ)), ("b", "f8", (_S, _B)), ("rows", "i8", (_S,)),
    ("b3", "f8", (6,)), ("b4", "f8", (NQ,)),
    ("N", "f8", (NQ, NQ)), ("keep", "f8", (NQ, NQ)), ("Bm", "f8", (_B, NQ)), ("gram", "f8", (_B, _B)),
    ("U", "f8", (_B, _B)), ("lam", "f8", (_B,)), ("res", "f8", (_B,)), ("v7", "f8", (NQ,)),
    ("A6", "f8", (6, NQ)), ("gram6", "f8", (6, 6)), ("U6", "f8", (6, 6)), ("lam6", "f8", (6,)),
    ("grad", "f8", (NQ,)), ("c3", "f8", (NQ, 3)), ("acc3", "f8", (3,)),
    ("x", "f8", (NQ,)), ("lo", "f8", (NQ,)), ("hi", "f8", (NQ,)), ("v_up", "f8", (NQ,)),
    ("v_down", "f8", (NQ,)), ("cand", "f8", (NQ,)), ("brake", "f8", (NQ,)), ("delta", "f8", (NQ,)),
    ("q_safe", "f8", (NQ,)), ("p_dot_d", "f8", (6,)),
    # the admission blocks
    ("qdd0", "f8", (NQ,)), ("total", "f8", (NQ,)), ("high", "f8", (NQ,)),
    ("blk_rest", "f8", (NQ,)), ("blk_push", "f8", (NQ,)), ("lo_t", "f8", (NQ,)), ("hi_t", "f8", (NQ,)),
    ("v_up_t", "f8", (NQ,)), ("v_down_t", "f8", (NQ,)),
])
"""A tick's outputs and workspace (one record): see the module docstring."""

STATUS = np.dtype([
    ("phi", "f8", (_S, MAX_ROWS)), ("sigma", "f8", (_S, MAX_ROWS)), ("active", "u1", (_S, MAX_ROWS)),
    ("predicted", "u1", (_S, MAX_ROWS)), ("gain", "f8", (_S, MAX_ROWS)),
    ("contrib", "f8", (MAX_LEVELS, NQ)), ("qdd", "f8", (NQ,)), ("rpy", "f8", (3,)),
    ("in_force", "i8", (_S,)), ("solved", "u1"),
])
"""What a tick's status reports (one record, copied once per tick): a compact subset of STATE and WORK."""


def new_record(dtype: np.dtype) -> np.ndarray:
    """A zeroed record of ``dtype`` as a one-element array (compiled functions take arrays: records
    passed by value would be copies)."""
    return np.zeros(1, dtype=dtype)
