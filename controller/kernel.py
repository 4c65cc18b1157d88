"""The engaged tick compiled: kinematics, the one-side levels, the priority solver and the safety
filter in one Numba function over explicit state.

This is the same algorithm as :meth:`controller.core.CooperativeController.tick` in the engaged
phase, written once more as loops over preallocated arrays so that LLVM can compile it: the numpy
version is the readable statement of the math (and the reference the tests compare against), this
one is what runs at 1 kHz. Each function here names its numpy twin; the steps, the order of the
operations and the branch conditions are the same, so both give the same command to round-off.

The data lives in three structured records (NumPy dtypes with named fields), built by
:mod:`controller.kernel_state` from the controller's objects and passed to :func:`engaged_tick`
together with the tick's inputs:

* ``p`` (:data:`PARAMS`): the kinematic chain, gains, bounds and limits. Fixed after construction.
* ``s`` (:data:`STATE`): what carries from tick to tick (the last command, the filtered wrench, the
  adaptive gains, the one-side levels' σ, φ and gradients, the violation clocks), the outputs of
  the tick, and scratch space, so that a tick allocates nothing.
* ``t`` (:data:`STATUS`): the part of the state a tick's status reports, copied out once per tick.

One-side levels occupy fixed *slots* (:data:`GUARD`, :data:`LEVEL1`, :data:`LEVEL2`); each has up
to :data:`MAX_ROWS` constraint rows. Units and frames are those of :mod:`controller.levels`.

What is not here stays in numpy, because it runs for a few ticks at most: the first tick,
pre-positioning, the protective-stop ramp, and the input checks' messages. The kernel checks the
inputs' fast path first and, if anything is off, returns :data:`FALLBACK` before changing any
state, so the numpy path decides with its full diagnostics.
"""

from __future__ import annotations

import math

import numba
import numpy as np

NQ = 7
"""Joints of the arm (the kernel is specialised to the Sawyer's seven)."""

MAX_ROWS = 32
"""Constraint rows per one-side level: 14 joint limits, reach, radius and up to 16 fences."""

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

# What a tick returns.
OK = 0
"""The command is in ``s.out``."""
FALLBACK = -1
"""Inputs off the fast path (non-finite, stale, over the force limit, pitch at ±90°): nothing
changed, run the numpy tick instead."""
NON_FINITE_COMMAND = 1
"""The control law produced NaN or inf: stop ramp in ``s.out``."""
GUARD_VIOLATED = 2
"""A guard row stayed past its allowance too long: stop ramp in ``s.out``."""
ORIENTATION_LOST = 3
"""A level-1 row stayed past its allowance too long: stop ramp in ``s.out``."""

_B = MAX_ROWS * (MAX_PREDICTIVE_PASSES + 1)  # rows of a level with its predicted rows
_S = 3  # one-side slots

PARAMS = np.dtype([
    # kinematic chain: joint i's placement in its parent (R, p), its axis, the tool in joint 7
    ("chain_R", "f8", (NQ, 3, 3)), ("chain_p", "f8", (NQ, 3)), ("axis", "f8", (NQ, 3)),
    ("tool_R", "f8", (3, 3)), ("tool_p", "f8", (3,)),
    ("ts", "f8"), ("rank_tol", "f8"), ("filter_alpha", "f8"),
    # the stack, highest first: kind, one-side slot, truncation tolerance
    ("n_levels", "i8"), ("kind", "i8", (MAX_LEVELS,)), ("slot", "i8", (MAX_LEVELS,)),
    ("tol", "f8", (MAX_LEVELS,)), ("protected", "i8"),
    # one-side slots: rows, K, initial W, μ, floor, window, u⁺, predictive, adaptive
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
    # levels 3 and 4
    ("k3_v", "f8"), ("u3_plus", "f8"), ("q0", "f8", (NQ,)), ("k4_v", "f8"), ("k4_p", "f8"),
    # safety layer and the input checks' fast path
    ("v_max", "f8", (NQ,)), ("a_max", "f8", (NQ,)), ("lower", "f8", (NQ,)), ("upper", "f8", (NQ,)),
    ("brake_up", "f8", (NQ,)), ("brake_down", "f8", (NQ,)), ("tool_speed_max", "f8"),
    ("approach_time", "f8"), ("reserve", "f8"),
    ("force_limit", "f8"), ("joint_timeout", "f8"), ("wrench_timeout", "f8"),
    # violation watches (guard and level 1)
    ("watch", "u1", (_S,)), ("allowance", "f8", (_S, MAX_ROWS)), ("hold_s", "f8"),
])
"""Parameters of :func:`engaged_tick` (one record). Flag arrays are u1: Numba takes no bool sub-arrays."""

STATE = np.dtype([
    # carried from tick to tick
    ("dq_cmd", "f8", (NQ,)), ("wrench_prev", "f8", (6,)), ("has_wrench_prev", "b1"),
    ("gain", "f8", (_S, MAX_ROWS)), ("run", "i8", (_S, MAX_ROWS)), ("since", "f8", (_S, MAX_ROWS)),
    ("sigma", "f8", (_S, MAX_ROWS)), ("sigma_dot", "f8", (_S, MAX_ROWS)), ("phi", "f8", (_S, MAX_ROWS)),
    ("active", "u1", (_S, MAX_ROWS)), ("predicted", "u1", (_S, MAX_ROWS)), ("G", "f8", (_S, MAX_ROWS, NQ)),
    ("rate_prev", "f8", (_S, MAX_ROWS)), ("drift", "f8", (_S, MAX_ROWS)), ("horizon", "f8", (_S, MAX_ROWS)),
    ("rate_sent", "f8", (_S, MAX_ROWS)), ("has_sent", "u1", (_S,)),
    # outputs of the tick
    ("out", "f8", (NQ,)), ("qdd", "f8", (NQ,)), ("contrib", "f8", (MAX_LEVELS, NQ)),
    ("rpy", "f8", (3,)), ("tool_speed", "f8"), ("watch_row", "i8"),
    # kinematics at q
    ("position", "f8", (3,)), ("R", "f8", (3, 3)), ("J", "f8", (6, NQ)), ("Jn", "f8", (6, NQ)),
    ("Jw", "f8", (6, NQ)), ("joint_p", "f8", (NQ, 3)), ("joint_z", "f8", (NQ, 3)),
    ("wrench_f", "f8", (6,)), ("wrench_rate", "f8", (6,)), ("p_dot", "f8", (6,)),
    # scratch: rows per one-side slot, the solver, the reach constraint, the safety filter
    ("A", "f8", (_S, _B, NQ)), ("b", "f8", (_S, _B)), ("rows", "i8", (_S,)),
    ("b3", "f8", (6,)), ("b4", "f8", (NQ,)),
    ("N", "f8", (NQ, NQ)), ("keep", "f8", (NQ, NQ)), ("Bm", "f8", (_B, NQ)), ("M", "f8", (_B, _B)),
    ("U", "f8", (_B, _B)), ("lam", "f8", (_B,)), ("res", "f8", (_B,)), ("v7", "f8", (NQ,)),
    ("A6", "f8", (6, NQ)), ("M6", "f8", (6, 6)), ("U6", "f8", (6, 6)), ("lam6", "f8", (6,)),
    ("W_reach", "f8", (6, 6)), ("W_speed", "f8", (6, 6)), ("warm", "u1", (2,)),
    ("grad", "f8", (NQ,)), ("c3", "f8", (NQ, 3)), ("acc3", "f8", (3,)),
    ("x", "f8", (NQ,)), ("lo", "f8", (NQ,)), ("hi", "f8", (NQ,)), ("v_up", "f8", (NQ,)),
    ("v_down", "f8", (NQ,)), ("cand", "f8", (NQ,)), ("brake", "f8", (NQ,)), ("delta", "f8", (NQ,)),
    # the admission blocks
    ("qdd0", "f8", (NQ,)), ("total", "f8", (NQ,)), ("high", "f8", (NQ,)),
    ("blk_rest", "f8", (NQ,)), ("blk_push", "f8", (NQ,)), ("lo_t", "f8", (NQ,)), ("hi_t", "f8", (NQ,)),
    ("v_up_t", "f8", (NQ,)), ("v_down_t", "f8", (NQ,)),
])
"""State of :func:`engaged_tick` (one record): see the module docstring."""


STATUS = np.dtype([
    ("phi", "f8", (_S, MAX_ROWS)), ("sigma", "f8", (_S, MAX_ROWS)), ("active", "u1", (_S, MAX_ROWS)),
    ("predicted", "u1", (_S, MAX_ROWS)), ("gain", "f8", (_S, MAX_ROWS)),
    ("contrib", "f8", (MAX_LEVELS, NQ)), ("qdd", "f8", (NQ,)), ("rpy", "f8", (3,)),
    ("in_force", "i8", (_S,)),
])
"""What a tick's status reports (one record, copied once per tick): a compact subset of STATE."""


def new_record(dtype: np.dtype) -> np.ndarray:
    """A zeroed record of ``dtype`` as a one-element array (the kernel takes arrays: records
    passed by value would be copies)."""
    return np.zeros(1, dtype=dtype)


_jit = numba.njit(cache=True, nogil=True, fastmath=False, error_model="numpy")


# --- small linear algebra ----------------------------------------------------------------------

@_jit
def _cross(ax, ay, az, bx, by, bz):
    return ay * bz - az * by, az * bx - ax * bz, ax * by - ay * bx


@_jit
def _sym_eig(M, m, U, lam):
    """Eigen-decomposition of the symmetric m × m block of M (cyclic Jacobi): ascending eigenvalues
    in ``lam[:m]``, eigenvectors in the columns of ``U[:m, :m]``. M's block is destroyed.
    (numpy twin: ``np.linalg.eigh``; the sizes here are 2–7, where Jacobi is accurate and cheap.)"""
    for i in range(m):
        for j in range(m):
            U[i, j] = 1.0 if i == j else 0.0
    _jacobi(M, m, U, lam)


@_jit
def _sym_eig_warm(M, m, U, lam, W, warm):
    """:func:`_sym_eig` started from the previous tick's eigenvectors W (when ``warm``): the matrix
    moves little between ticks, so Wᵀ·M·W is nearly diagonal and Jacobi needs one or two sweeps
    instead of five. W is updated with the new eigenvectors."""
    if not warm:
        _sym_eig(M, m, U, lam)
    else:
        for i in range(m):  # U ← M·W, then M ← Wᵀ·(M·W)
            for j in range(m):
                acc = 0.0
                for k in range(m):
                    acc += M[i, k] * W[k, j]
                U[i, j] = acc
        for i in range(m):
            for j in range(i, m):
                acc = 0.0
                for k in range(m):
                    acc += W[k, i] * U[k, j]
                M[i, j] = acc
                M[j, i] = acc
        for i in range(m):
            for j in range(m):
                U[i, j] = W[i, j]
        _jacobi(M, m, U, lam)
    for i in range(m):
        for j in range(m):
            W[i, j] = U[i, j]


@_jit
def _jacobi(M, m, U, lam):
    """Cyclic Jacobi rotations until M's block is diagonal, accumulated into U (U ← U·R each
    rotation); then the eigenvalues sorted ascending into ``lam``, U's columns along."""
    for _sweep in range(50):
        off = 0.0
        scale = 0.0
        for i in range(m):
            scale += M[i, i] * M[i, i]
            for j in range(i + 1, m):
                off += M[i, j] * M[i, j]
        if off <= 1e-32 * scale or off == 0.0:
            break
        for pp in range(m - 1):
            for qq in range(pp + 1, m):
                apq = M[pp, qq]
                app, aqq = M[pp, pp], M[qq, qq]
                if abs(apq) <= 1e-18 * math.sqrt(abs(app * aqq)):
                    M[pp, qq] = M[qq, pp] = 0.0  # below round-off of the diagonal
                    continue
                theta = (aqq - app) / (2.0 * apq)
                t = (1.0 if theta >= 0.0 else -1.0) / (abs(theta) + math.sqrt(theta * theta + 1.0))
                c = 1.0 / math.sqrt(t * t + 1.0)
                sn = t * c
                # the rotation zeroes M[p, q]; only rows and columns p and q change
                M[pp, pp] = app - t * apq
                M[qq, qq] = aqq + t * apq
                M[pp, qq] = M[qq, pp] = 0.0
                for r in range(m):
                    if r != pp and r != qq:
                        mrp, mrq = M[r, pp], M[r, qq]
                        M[r, pp] = M[pp, r] = c * mrp - sn * mrq
                        M[r, qq] = M[qq, r] = sn * mrp + c * mrq
                    urp, urq = U[r, pp], U[r, qq]
                    U[r, pp] = c * urp - sn * urq
                    U[r, qq] = sn * urp + c * urq
    for i in range(m):
        lam[i] = M[i, i]
    for i in range(1, m):  # insertion sort, ascending, columns of U along
        j = i
        while j > 0 and lam[j - 1] > lam[j]:
            lam[j - 1], lam[j] = lam[j], lam[j - 1]
            for r in range(m):
                U[r, j - 1], U[r, j] = U[r, j], U[r, j - 1]
            j -= 1


@_jit
def _gram(A, m, M):
    """M[:m, :m] ← A·Aᵀ for the first m rows of A (NQ columns)."""
    for i in range(m):
        for k in range(i, m):
            acc = 0.0
            for j in range(NQ):
                acc += A[i, j] * A[k, j]
            M[i, k] = acc
            M[k, i] = acc


@_jit
def _eig_2x2(B, U, lam):
    """Eigenpairs of B·Bᵀ for a two-row B in closed form (numpy twin: ``priority._eigh_2x2``)."""
    a = 0.0
    bb = 0.0
    c = 0.0
    for j in range(NQ):
        a += B[0, j] * B[0, j]
        bb += B[0, j] * B[1, j]
        c += B[1, j] * B[1, j]
    mean, half = 0.5 * (a + c), 0.5 * (a - c)
    radius = (half * half + bb * bb) ** 0.5
    lam[0], lam[1] = mean - radius, mean + radius
    if radius == 0.0:
        U[0, 0], U[0, 1], U[1, 0], U[1, 1] = 1.0, 0.0, 0.0, 1.0
        return
    if half >= 0.0:
        vx, vy = lam[1] - c, bb
    else:
        vx, vy = bb, lam[1] - a
    norm = (vx * vx + vy * vy) ** 0.5
    vx, vy = vx / norm, vy / norm
    U[0, 0], U[0, 1], U[1, 0], U[1, 1] = -vy, vx, vx, vy


# --- kinematics --------------------------------------------------------------------------------

@_jit
def kinematics(p, s, q):
    """Tool pose, RPY, J, J_n and the world Jacobian at q (numpy twin: ``SawyerModel.kinematics``,
    computed there by Pinocchio). Returns False at pitch = ±90°, where the RPY rates are undefined."""
    R = s.R
    pos = s.position
    for i in range(3):
        pos[i] = 0.0
        for j in range(3):
            R[i, j] = 1.0 if i == j else 0.0
    for k in range(NQ):
        # frame of joint k before its rotation: parent · placement
        cR, cp = p.chain_R[k], p.chain_p[k]
        px = pos[0] + R[0, 0] * cp[0] + R[0, 1] * cp[1] + R[0, 2] * cp[2]
        py = pos[1] + R[1, 0] * cp[0] + R[1, 1] * cp[1] + R[1, 2] * cp[2]
        pz = pos[2] + R[2, 0] * cp[0] + R[2, 1] * cp[1] + R[2, 2] * cp[2]
        pos[0], pos[1], pos[2] = px, py, pz
        # R ← R·cR·Rot(axis, q_k), with Rot from Rodrigues' formula
        ax, ay, az = p.axis[k, 0], p.axis[k, 1], p.axis[k, 2]
        cq, sq = math.cos(q[k]), math.sin(q[k])
        vq = 1.0 - cq
        r00, r01, r02 = cq + ax * ax * vq, ax * ay * vq - az * sq, ax * az * vq + ay * sq
        r10, r11, r12 = ay * ax * vq + az * sq, cq + ay * ay * vq, ay * az * vq - ax * sq
        r20, r21, r22 = az * ax * vq - ay * sq, az * ay * vq + ax * sq, cq + az * az * vq
        for i in range(3):
            m0 = R[i, 0] * cR[0, 0] + R[i, 1] * cR[1, 0] + R[i, 2] * cR[2, 0]
            m1 = R[i, 0] * cR[0, 1] + R[i, 1] * cR[1, 1] + R[i, 2] * cR[2, 1]
            m2 = R[i, 0] * cR[0, 2] + R[i, 1] * cR[1, 2] + R[i, 2] * cR[2, 2]
            s.joint_z[k, i] = m0 * ax + m1 * ay + m2 * az
            R[i, 0] = m0 * r00 + m1 * r10 + m2 * r20
            R[i, 1] = m0 * r01 + m1 * r11 + m2 * r21
            R[i, 2] = m0 * r02 + m1 * r12 + m2 * r22
        s.joint_p[k, 0], s.joint_p[k, 1], s.joint_p[k, 2] = px, py, pz
    tp, tR = p.tool_p, p.tool_R
    px = pos[0] + R[0, 0] * tp[0] + R[0, 1] * tp[1] + R[0, 2] * tp[2]
    py = pos[1] + R[1, 0] * tp[0] + R[1, 1] * tp[1] + R[1, 2] * tp[2]
    pz = pos[2] + R[2, 0] * tp[0] + R[2, 1] * tp[1] + R[2, 2] * tp[2]
    pos[0], pos[1], pos[2] = px, py, pz
    for i in range(3):
        m0 = R[i, 0] * tR[0, 0] + R[i, 1] * tR[1, 0] + R[i, 2] * tR[2, 0]
        m1 = R[i, 0] * tR[0, 1] + R[i, 1] * tR[1, 1] + R[i, 2] * tR[2, 1]
        m2 = R[i, 0] * tR[0, 2] + R[i, 1] * tR[1, 2] + R[i, 2] * tR[2, 2]
        R[i, 0], R[i, 1], R[i, 2] = m0, m1, m2
    # RPY (numpy twin: orientation.rpy_from_matrix) and E⁻¹ (rpy_rate_matrix_inverse)
    pitch = math.asin(max(-1.0, min(1.0, -R[2, 0])))
    roll = math.atan2(R[2, 1], R[2, 2])
    yaw = math.atan2(R[1, 0], R[0, 0])
    s.rpy[0], s.rpy[1], s.rpy[2] = roll, pitch, yaw
    cb = math.cos(pitch)
    if abs(cb) < 1e-9:
        return False
    sb, cg, sg = math.sin(pitch), math.cos(yaw), math.sin(yaw)
    for k in range(NQ):
        zx, zy, zz = s.joint_z[k, 0], s.joint_z[k, 1], s.joint_z[k, 2]
        vx, vy, vz = _cross(zx, zy, zz, px - s.joint_p[k, 0], py - s.joint_p[k, 1], pz - s.joint_p[k, 2])
        s.Jw[0, k], s.Jw[1, k], s.Jw[2, k] = vx, vy, vz
        s.Jw[3, k], s.Jw[4, k], s.Jw[5, k] = zx, zy, zz
        for i in range(3):
            s.Jn[i, k] = R[0, i] * vx + R[1, i] * vy + R[2, i] * vz
            s.Jn[3 + i, k] = R[0, i] * zx + R[1, i] * zy + R[2, i] * zz
        s.J[0, k], s.J[1, k], s.J[2, k] = vx, vy, vz
        s.J[3, k] = (cg * zx + sg * zy) / cb
        s.J[4, k] = -sg * zx + cg * zy
        s.J[5, k] = (cg * sb * zx + sg * sb * zy) / cb + zz
    return True


# --- constraints (σ, σ̇, G) of the one-side levels ---------------------------------------------

@_jit
def _guard_rows(p, s, q, dq):
    """Joint limits, reach, radius and fences into slot GUARD (numpy twins in ``controller.levels``:
    JointLimitConstraint, ReachConstraint, RadiusConstraint, FenceConstraint)."""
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
        _reach_row(p, s, dq, r)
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


@_jit
def _reach_row(p, s, dq, r):
    """The reach row: floor − s_min([J_v; L·J_ω]) and its analytic gradient (numpy twin:
    ``levels.ReachConstraint`` with ``smallest_singular_value_gradient``)."""
    L = p.reach_length
    A, M, U, lam = s.A6, s.M6, s.U6, s.lam6
    for j in range(NQ):
        for i in range(3):
            A[i, j] = s.Jw[i, j]
            A[3 + i, j] = L * s.Jw[3 + i, j]
    _gram(A, 6, M)
    _sym_eig_warm(M, 6, U, lam, s.W_reach, s.warm[0])
    s.warm[0] = True
    smin = math.sqrt(max(lam[0], 0.0))
    s.sigma[GUARD, r] = p.reach_floor - smin
    G = s.G[GUARD]
    if smin > p.reach_skip * p.reach_floor:  # far from the floor: σ̇ = 0, no gradient (see the twin)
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
        ax, ay, az = _cross(jx, jy, jz, upx, upy, upz)
        bx, by, bz = _cross(zx, zy, zz, uwx, uwy, uwz)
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
        cx, cy, cz = _cross(upx, upy, upz, acc[0], acc[1], acc[2])
        s.grad[i] += s.Jw[0, i] * cx + s.Jw[1, i] * cy + s.Jw[2, i] * cz
    rate = 0.0
    for j in range(NQ):
        G[r, j] = -s.grad[j]
        rate += G[r, j] * dq[j]
    s.sigma_dot[GUARD, r] = rate


@_jit
def _wrap(a):
    """Angle wrapped to (−π, π] (numpy twin: ``orientation.wrap_angle``)."""
    w = np.fmod(a + math.pi, 2.0 * math.pi)  # C fmod, as math.fmod
    if w <= 0.0:
        w += 2.0 * math.pi
    return w - math.pi


@_jit
def _level1_rows(p, s):
    """|wrap(θ − θ_ref)| − θ_max for the constrained axes, G = H₁·J (numpy twin: OrientationBounds)."""
    for i in range(p.m[LEVEL1]):
        a = p.l1_axes[i]
        e = _wrap(s.rpy[a] - p.l1_ref[i])
        sg = 1.0 if e >= 0.0 else -1.0
        s.sigma[LEVEL1, i] = abs(e) - p.l1_dev[i]
        s.sigma_dot[LEVEL1, i] = sg * s.p_dot[3 + a]
        for j in range(NQ):
            s.G[LEVEL1, i, j] = sg * s.J[3 + a, j]


@_jit
def _level2_rows(p, s):
    """‖F_lin‖ − F_l,0 and |T_z| − F_γ,0, G = −H₂·J_n, σ̇ the backward difference of σ (numpy twin:
    WrenchThresholds)."""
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


# --- one-side levels ---------------------------------------------------------------------------

@_jit
def _one_side_rows(p, s, lv):
    """φ = σ + K·σ̇, the adaptive gains, and the rows in force (numpy twin: ``OneSideLevel.rows`` with
    ``AdaptiveSwitchingGain.update``). Rows go to ``s.A[lv]``, ``s.b[lv]``; their count to ``s.rows``."""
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


@_jit
def _predicted_rows(p, s, lv, qdd):
    """Append the rows predictive activation adds after a solve gave ``qdd`` (numpy twin:
    ``OneSideLevel.predicted_rows``). Returns whether any row was added."""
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


# --- the priority solver -----------------------------------------------------------------------

@_jit
def _solve_rows(s, A, b, m, tol, fresh, warm):
    """One level A·q̈ = b (m rows) against ``s.N`` and ``s.qdd``: its increment into ``s.delta``,
    and N updated (numpy twin: the general branch of ``PrioritySolver.solve``). ``warm``: start the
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
        _eig_2x2(Bm, U, lam)
    else:
        M = s.M
        _gram(Bm, m, M)
        if warm:
            _sym_eig_warm(M, m, U, lam, s.W_speed, s.warm[1])
            s.warm[1] = True
        else:
            _sym_eig(M, m, U, lam)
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


@_jit
def _solve_stack(p, s, dq, q, with_push):
    """Strict-priority solve of guard → 1 → 2 → 3 → 4 into ``s.qdd`` and ``s.contrib`` (numpy twin:
    ``PrioritySolver.solve``); ``with_push`` False leaves levels 2 and 4 out (the second solve of
    ``CooperativeController._solve_blocks``). ``s.keep`` gets the projector after the protected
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
            _solve_rows(s, s.A[slot], s.b[slot], rows, p.tol[lv], fresh, False)
        elif kind == SPEED:
            for i in range(6):
                s.b3[i] = -p.k3_v * s.p_dot[i] - p.u3_plus * np.sign(s.p_dot[i])
            _solve_rows(s, s.J, s.b3, 6, p.tol[lv], fresh, True)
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


@_jit
def _barrier(p, s):
    """How much of the push ``s.blk_push`` the guard's and level 1's rows let through (numpy twin:
    ``SafetyLayer.barrier_scale`` via ``CooperativeController._barrier_scale``)."""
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


@_jit
def _solve_blocks(p, s, dq, q):
    """The stack without and with the push, the admission blocks and their sum ``s.total`` (numpy
    twin: ``CooperativeController._solve_blocks``)."""
    pr = p.protected
    _solve_stack(p, s, dq, q, False)
    for j in range(NQ):
        s.qdd0[j] = s.qdd[j]
    _solve_stack(p, s, dq, q, True)
    for j in range(NQ):
        acc = 0.0
        for lv in range(pr):
            acc += s.contrib[lv, j]
        s.high[j] = acc
        s.blk_rest[j] = s.qdd0[j] - acc
        s.blk_push[j] = s.qdd[j] - s.qdd0[j]
    scale = _barrier(p, s)
    for j in range(NQ):
        s.total[j] = s.qdd[j] if scale == 1.0 else s.qdd0[j] + scale * s.blk_push[j]
        s.blk_push[j] *= scale


# --- the safety filter -------------------------------------------------------------------------

@_jit
def _tool_speed2(s, prev, ts, x):
    """|J_v·(prev + Tₛ·x)|²."""
    total = 0.0
    for r in range(3):
        acc = 0.0
        for i in range(NQ):
            acc += s.J[r, i] * (prev[i] + ts * x[i])
        total += acc * acc
    return total


@_jit
def _ball_terms(s, prev, ts, x, d):
    """(a·a, a·δ, δ·δ) for the tool velocity a = J_v·(prev + Tₛ·x) and its change δ = Tₛ·J_v·d per
    unit step along d: |a + t·δ|² = a·a + 2t·a·δ + t²·δ·δ."""
    aa = ad = dd = 0.0
    for r in range(3):
        a = 0.0
        dv = 0.0
        for i in range(NQ):
            a += s.J[r, i] * (prev[i] + ts * x[i])
            dv += ts * s.J[r, i] * d[i]
        aa += a * a
        ad += a * dv
        dd += dv * dv
    return aa, ad, dd


@_jit
def _ball_scale(s, prev, ts, x, d, cap):
    """Largest t in [0, 1] with |v(x) + t·Tₛ·J_v·d| ≤ cap (numpy twin: ``SafetyLayer._ball_scale``)."""
    aa, ad, dd = _ball_terms(s, prev, ts, x, d)
    if dd == 0.0:
        return 1.0
    if aa + 2.0 * ad + dd <= cap * cap:
        return 1.0
    disc = ad * ad - dd * (aa - cap * cap)
    return max(0.0, min(1.0, (-ad + math.sqrt(max(disc, 0.0))) / dd))


@_jit
def _bounds(p, s, q):
    """The velocity bounds and the boxes of this tick (numpy twin: ``SafetyLayer.velocity_bounds``
    and ``SafetyLayer.box``, at share 1 and at the push's share 1 − reserve)."""
    prev, ts, share = s.dq_cmd, p.ts, 1.0 - p.reserve
    near = False
    for i in range(NQ):
        near = near or q[i] > p.brake_up[i] or q[i] < p.brake_down[i]
    for i in range(NQ):
        vm, vt = p.v_max[i], p.v_max[i] * share
        if near:
            two_a = 2.0 * p.a_max[i]
            up = math.sqrt(two_a * max(p.upper[i] - q[i], 0.0))
            down = math.sqrt(two_a * max(q[i] - p.lower[i], 0.0))
            s.v_up[i], s.v_down[i] = min(vm, up), min(vm, down)
            s.v_up_t[i], s.v_down_t[i] = min(vt, up), min(vt, down)
        else:
            s.v_up[i] = s.v_down[i] = vm
            s.v_up_t[i] = s.v_down_t[i] = vt
        a = p.a_max[i]
        s.lo[i] = max(-a, min((-s.v_down[i] - prev[i]) / ts, a))
        s.hi[i] = min(a, max((s.v_up[i] - prev[i]) / ts, -a))
        s.lo_t[i] = max(-a, min((-s.v_down_t[i] - prev[i]) / ts, a))
        s.hi_t[i] = min(a, max((s.v_up_t[i] - prev[i]) / ts, -a))


@_jit
def _admit(s, prev, ts, d, lo, hi, ball, cap):
    """x ← x + t·d with the largest t in [0, 1] that keeps each joint inside [lo, hi] or, where x
    is past a bound already, not going further; with ``ball``, also keeps the tool speed within
    max(cap, its speed at x) (numpy twin: the block loop of ``SafetyLayer._limited_ordered``)."""
    x = s.x
    t = 1.0
    for i in range(NQ):
        if d[i] > BARRIER_SLACK:
            t = min(t, max(hi[i] - x[i], 0.0) / d[i])
        elif d[i] < -BARRIER_SLACK:
            t = min(t, min(lo[i] - x[i], 0.0) / d[i])
    if t > 0.0 and ball:
        aa, _, _ = _ball_terms(s, prev, ts, x, d)
        t = min(t, _ball_scale(s, prev, ts, x, d, max(cap, math.sqrt(aa))))
    if t > 0.0:
        for i in range(NQ):
            x[i] += t * d[i]


@_jit
def _brake_to_cap(s, prev, ts, x, brake, cap):
    """The smallest β in [0, 1] bringing the tool speed to the cap along ``brake``, or as much as
    the box allows (numpy twin: ``SafetyLayer._brake_to_cap``)."""
    b_max = 1.0
    for i in range(NQ):
        d = brake[i]
        if d > BARRIER_SLACK:
            b_max = min(b_max, max(s.hi[i] - x[i], 0.0) / d)
        elif d < -BARRIER_SLACK:
            b_max = min(b_max, min(s.lo[i] - x[i], 0.0) / d)
    aa, ad, dd = _ball_terms(s, prev, ts, x, brake)
    if dd == 0.0:
        return 0.0
    disc = ad * ad - dd * (aa - cap * cap)
    if disc < 0.0:
        return b_max
    return max(0.0, min(b_max, (-ad - math.sqrt(disc)) / dd))


@_jit
def _stop_step(p, s, prev):
    """One tick of the stop ramp into ``s.out`` (numpy twin: ``SafetyLayer.stop_step``)."""
    ratio = np.inf
    for i in range(NQ):
        mag = abs(prev[i])
        if mag > 0.0:
            ratio = min(ratio, p.a_max[i] * p.ts / mag)
    f = 1.0 - min(1.0, ratio)
    for i in range(NQ):
        s.out[i] = prev[i] * f


@_jit
def _safety_filter(p, s, q):
    """The command prev + Tₛ·Σ blocks within the limits, into ``s.out`` (numpy twin:
    ``SafetyLayer.filter`` with ``ordered_tail`` and ``_limited_ordered``). Returns False if q̈ was
    not finite (stop ramp sent)."""
    prev, ts, qdd, cap = s.dq_cmd, p.ts, s.total, p.tool_speed_max
    total = 0.0
    for i in range(NQ):
        total += qdd[i] * qdd[i]
    if not math.isfinite(total):
        _stop_step(p, s, prev)
        return False
    share = 1.0 - p.reserve
    inside = True
    slack = BARRIER_SLACK  # saturated joints sit on their bound: round-off past it is not a limit
    for i in range(NQ):
        s.out[i] = prev[i] + ts * qdd[i]
        inside = (inside and abs(qdd[i]) <= p.a_max[i] + slack
                  and -s.v_down_t[i] - ts * slack <= s.out[i] <= s.v_up_t[i] + ts * slack)
    if inside and _tool_speed2(s, prev, ts, qdd) <= (share * cap) ** 2:
        return True  # the common case: nothing to limit
    x, lo, hi, c = s.x, s.lo, s.hi, s.cand
    for i in range(NQ):
        x[i] = min(max(0.0, lo[i]), hi[i])
    pr = p.protected
    split = False  # the protected part does not fit: admit it scaled as one, and no push
    if pr > 0:
        fits = True
        for i in range(NQ):
            c[i] = x[i] + s.high[i]
            fits = fits and lo[i] <= c[i] <= hi[i]
        if fits:
            x[:] = c
        else:
            split = True
    if split:
        _admit(s, prev, ts, s.high, lo, hi, False, cap)
    _admit(s, prev, ts, s.blk_rest, lo, hi, False, cap)
    if not split:
        _admit(s, prev, ts, s.blk_push, s.lo_t, s.hi_t, True, share * cap)
    if _tool_speed2(s, prev, ts, x) > cap * cap:
        brake = s.brake
        for i in range(NQ):
            u = 0.0
            if pr > 0:
                for j in range(NQ):
                    u += s.keep[i, j] * (prev[j] + ts * x[j])
            else:
                u = prev[i] + ts * x[i]
            brake[i] = -u / ts
        beta = _brake_to_cap(s, prev, ts, x, brake, cap)
        for i in range(NQ):
            x[i] += beta * brake[i]
    for i in range(NQ):
        s.out[i] = prev[i] + ts * x[i]
    return True


# --- the tick ----------------------------------------------------------------------------------

@_jit
def _watch(p, s, lv):
    """Advance slot lv's violation clocks; True when a row has been past its allowance for
    ``hold_s`` (its index in ``s.watch_row``) (numpy twin: ``ViolationWatch.update``)."""
    worst, worst_t = 0, -1.0
    for i in range(p.m[lv]):
        if s.sigma[lv, i] > p.allowance[lv, i]:
            s.since[lv, i] += p.ts
        else:
            s.since[lv, i] = 0.0
        if s.since[lv, i] > worst_t:
            worst, worst_t = i, s.since[lv, i]
    s.watch_row = worst
    return worst_t >= p.hold_s


@_jit
def _publish(s, t):
    """Copy what the status reports from the state into the status record."""
    t.phi[:, :] = s.phi
    t.sigma[:, :] = s.sigma
    t.active[:, :] = s.active
    t.predicted[:, :] = s.predicted
    t.gain[:, :] = s.gain
    t.contrib[:, :] = s.contrib
    t.qdd[:] = s.qdd
    t.rpy[:] = s.rpy
    for lv in range(_S):  # rows in force (active or predicted) as a bit mask per slot: bit i = row i
        mask = 0
        for i in range(MAX_ROWS):
            if s.active[lv, i] or s.predicted[lv, i]:
                mask |= 1 << i
        t.in_force[lv] = mask


@_jit
def engaged_tick(P, S, T, q, dq, wrench, joint_age_s, wrench_age_s):
    """One engaged tick over the parameter, state and status records P, S, T (one-element arrays
    of PARAMS, STATE, STATUS): q, dq (rad, rad/s), the operator wrench on the tool in the tool frame
    (N, N·m) and the inputs' ages (s). The command goes to ``S.out``; returns OK, FALLBACK or a stop
    code (see the module constants). (numpy twin: ``CooperativeController.tick``, engaged branch.)"""
    code = _engaged(P[0], S[0], q, dq, wrench, joint_age_s, wrench_age_s)
    if code != FALLBACK:
        _publish(S[0], T[0])
    return code


@_jit
def _engaged(p, s, q, dq, wrench, joint_age_s, wrench_age_s):
    # the input checks' fast path (SafetyLayer.check_inputs): anything else goes to numpy
    total = joint_age_s + wrench_age_s
    f2 = wrench[0] * wrench[0] + wrench[1] * wrench[1] + wrench[2] * wrench[2]
    for i in range(NQ):
        total += q[i] * q[i] + dq[i] * dq[i]
    for i in range(6):
        total += wrench[i] * wrench[i]
    if not (math.isfinite(total) and joint_age_s <= p.joint_timeout and wrench_age_s <= p.wrench_timeout
            and f2 <= p.force_limit * p.force_limit):
        return FALLBACK
    if not kinematics(p, s, q):
        return FALLBACK
    # the wrench, filtered, and its backward difference
    ts = p.ts
    for i in range(6):
        if s.has_wrench_prev and p.filter_alpha != 1.0:
            wf = s.wrench_prev[i] + p.filter_alpha * (wrench[i] - s.wrench_prev[i])
        else:
            wf = wrench[i]
        s.wrench_rate[i] = (wf - s.wrench_prev[i]) / ts if s.has_wrench_prev else 0.0
        s.wrench_f[i] = wf
        s.wrench_prev[i] = wf
    s.has_wrench_prev = True
    for i in range(6):
        acc = 0.0
        for j in range(NQ):
            acc += s.J[i, j] * dq[j]
        s.p_dot[i] = acc
    # rows of every one-side level, then solve and limit, re-solving for predicted rows
    if p.present[GUARD]:
        _guard_rows(p, s, q, dq)
        _one_side_rows(p, s, GUARD)
    if p.present[LEVEL1]:
        _level1_rows(p, s)
        _one_side_rows(p, s, LEVEL1)
    _level2_rows(p, s)
    _one_side_rows(p, s, LEVEL2)
    finite = True
    _bounds(p, s, q)
    for attempt in range(MAX_PREDICTIVE_PASSES + 1):
        _solve_blocks(p, s, dq, q)
        finite = _safety_filter(p, s, q)
        if attempt == MAX_PREDICTIVE_PASSES or not finite:
            break
        for i in range(NQ):
            s.v7[i] = (s.out[i] - s.dq_cmd[i]) / ts  # q̈ the limited command implies
        added = False
        for slot in range(3):
            if p.present[slot] and p.predictive[slot]:
                added = _predicted_rows(p, s, slot, s.v7) or added
        if not added:
            break
    code = OK if finite else NON_FINITE_COMMAND
    if p.watch[GUARD] and _watch(p, s, GUARD):
        code = code if code != OK else GUARD_VIOLATED
    elif p.watch[LEVEL1] and _watch(p, s, LEVEL1):
        code = code if code != OK else ORIENTATION_LOST
    if code != OK:
        _stop_step(p, s, s.dq_cmd)
    for slot in range(2):  # G·q̇_c as sent, for the next tick's drift (OneSideLevel.sent)
        if p.present[slot] and p.predictive[slot]:
            for i in range(p.m[slot]):
                acc = 0.0
                for j in range(NQ):
                    acc += s.G[slot, i, j] * s.out[j]
                s.rate_sent[slot, i] = acc
            s.has_sent[slot] = True
    speed2 = 0.0
    for r in range(3):
        acc = 0.0
        for i in range(NQ):
            acc += s.J[r, i] * s.out[i]
        speed2 += acc * acc
    s.tool_speed = math.sqrt(speed2)
    s.dq_cmd[:] = s.out
    return code
