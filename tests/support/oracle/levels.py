"""Test oracle (the numpy statement of :mod:`controller.law.constraints` and :mod:`controller.law.one_side`).

The priority levels: each builds the rows (A, b) of its acceleration equality A·q̈_c = b.

One-side levels (the joint-limit guard, level 1 orientation bounds, level 2 force guidance) are
stacks of *constraint objects*; each constraint returns its original constraint values σ, their
rates σ̇ and the gradients G = ∂σ̇/∂q̇, so that L_gφ = K·G for φ = σ + K·σ̇. The level then keeps only
the violated rows (pos(φ) = 1): inactive rows are dropped before the solver and use no degree of
freedom. Levels 3 and 4 are plain equalities.

Frames: J is the Jacobian of [x y z α β γ] in the base frame (RPY rates), J_n the geometric Jacobian
in the tool frame; the wrench is the one the operator applies to the tool, in the tool frame.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from dataclasses import dataclass

import numpy as np

from controller.law.records import BARRIER_SLACK
from controller.orientation import wrap_angle
from tests.support.oracle.priority import IDENTITY
from controller.robot_model import KinematicState
from tests.support.oracle.smc import AdaptiveSwitchingGain, modified_constraint


@dataclass(slots=True)
class TickContext:
    """What a level may read in one tick.

    Attributes:
        kin: kinematics at the measured joint positions.
        dq: measured joint velocities (rad/s), shape (7,).
        wrench: operator wrench on the tool in the tool frame [Fx Fy Fz Tx Ty Tz] (N, N·m), filtered.
        wrench_rate: its backward difference (N/s, N·m/s).
        p_dot: tool velocity J·q̇ = [ẋ ẏ ż α̇ β̇ γ̇] (m/s, rad/s).
        dq_cmd_prev: the joint velocity command sent last tick (rad/s).
        ts: control period (s).
    """

    kin: KinematicState
    dq: np.ndarray
    wrench: np.ndarray
    wrench_rate: np.ndarray
    p_dot: np.ndarray
    dq_cmd_prev: np.ndarray
    ts: float


class Constraint(ABC):
    """A group of inequality constraints σ ≤ 0 evaluated together."""

    names: tuple[str, ...]

    @abstractmethod
    def evaluate(self, ctx: TickContext) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Return (σ, σ̇, G) with shapes (m,), (m,), (m, n), where σ̇ = G·q̇ + terms free of q̈."""


class JointLimitConstraint(Constraint):
    """q ≤ q_max − margin and q ≥ q_min + margin for every joint (rad)."""

    def __init__(self, lower: np.ndarray, upper: np.ndarray, margin: float) -> None:
        n = lower.shape[0]
        self.names = tuple(f"j{i}_upper" for i in range(n)) + tuple(f"j{i}_lower" for i in range(n))
        self.upper = upper - margin
        self.lower = lower + margin
        eye = np.eye(n)
        self.gradient = np.vstack((eye, -eye))
        self._offset = np.concatenate((-self.upper, self.lower))

    def evaluate(self, ctx: TickContext) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        G = self.gradient
        return G @ ctx.kin.q + self._offset, G @ ctx.dq, G


def world_jacobian(kin: KinematicState) -> np.ndarray:
    """The tool's geometric Jacobian [v; ω] in base axes (6 × 7): column k is [z_k × (p − p_k); z_k]."""
    return np.vstack((kin.J[:3], kin.rotation @ kin.Jn[3:]))


def _cross_rows(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise a × b for (m, 3) arrays (either may be a single 3-vector); np.cross is several times slower."""
    a0, a1, a2 = a[..., 0], a[..., 1], a[..., 2]
    b0, b1, b2 = b[..., 0], b[..., 1], b[..., 2]
    return np.stack((a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0), axis=-1)


def smallest_singular_value_gradient(jac: np.ndarray, length_m: float) -> tuple[float, np.ndarray]:
    """s_min of A = [J_v; L·J_ω] and its gradient ∂s_min/∂q (per joint), for a serial revolute chain.

    A's rows mix m/rad and rad/rad, so the angular rows are scaled by a characteristic length L (m):
    s_min is then the slowest tool speed (m/s per rad/s) in the worst direction of motion and turn.
    The gradient is analytic: ∂s/∂q_i = uᵀ(∂A/∂q_i)v with (u, v) the singular vectors of s_min, and
    for the geometric Jacobian ∂J_k/∂q_i = z_i × J_k for i ≤ k (both halves), while for i > k only
    the linear half moves, ∂J_k,v/∂q_i = z_k × J_i,v. With z_k = J_k,ω this needs J alone.
    """
    A, s, u = _scaled_smallest(jac, length_m)
    return s, _smallest_singular_gradient(jac, length_m, A, s, u)


def _scaled_smallest(jac: np.ndarray, length_m: float) -> tuple[np.ndarray, float, np.ndarray]:
    """A = [J_v; L·J_ω], its smallest singular value and left singular vector."""
    A = np.vstack((jac[:3], length_m * jac[3:]))
    lam, U = np.linalg.eigh(A @ A.T)  # 6 × 6: cheaper than an SVD of A; ascending
    return A, math.sqrt(max(float(lam[0]), 0.0)), U[:, 0]


def _smallest_singular_gradient(jac: np.ndarray, length_m: float, A: np.ndarray, s: float,
                                u: np.ndarray) -> np.ndarray:
    """∂s_min/∂q from the decomposition :func:`_scaled_smallest` gave (see the public function)."""
    v = (A.T @ u) / s if s > 0.0 else np.zeros(A.shape[1])
    up, uw = u[:3], u[3:]
    Jv, z = jac[:3].T, jac[3:].T  # (7, 3): rows are J_k,v and z_k
    # i ≤ k: uᵀ ∂A_k/∂q_i = z_i · (J_k,v × u_p + L·z_k × u_w); summed over k ≥ i with weights v_k.
    c = _cross_rows(Jv, up) + length_m * _cross_rows(z, uw)
    suffix = np.cumsum((v[:, None] * c)[::-1], axis=0)[::-1]
    term1 = (z * suffix).sum(axis=1)
    # i > k: uᵀ ∂A_k/∂q_i = u_p · (z_k × J_i,v) = J_i,v · (u_p × z_k); summed over k < i.
    prefix = np.zeros_like(z)
    np.cumsum(v[:-1, None] * z[:-1], axis=0, out=prefix[1:])
    term2 = (Jv * _cross_rows(up, prefix)).sum(axis=1)
    return term1 + term2


class ReachConstraint(Constraint):
    """Stay away from the stretched (singular) posture: s_min_floor − s_min([J_v; L·J_ω]) ≤ 0.

    σ in m/rad; σ̇ = G·q̇ with G = −∂s_min/∂q (:func:`smallest_singular_value_gradient`). Far from the
    floor (s_min above ``skip_above`` × floor) the gradient is not computed and the row reports
    σ̇ = 0: at the joint speed limits s_min moves by well under that gap within a tick, so the row
    cannot activate there, and the tick saves most of the constraint's cost.
    """

    names = ("reach",)
    skip_above = 1.5

    def __init__(self, floor: float, length_m: float) -> None:
        self.floor = floor
        self.length_m = length_m
        self._zero = np.zeros((1, 7))

    def evaluate(self, ctx: TickContext) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        jac = world_jacobian(ctx.kin)
        A, s_min, u = _scaled_smallest(jac, self.length_m)
        if s_min > self.skip_above * self.floor:
            return np.array([self.floor - s_min]), np.zeros(1), self._zero
        G = -_smallest_singular_gradient(jac, self.length_m, A, s_min, u)[None, :]
        return np.array([self.floor - s_min]), G @ ctx.dq, G


class RadiusConstraint(Constraint):
    """Keep the tool within ``max_radius`` of the shoulder (the origin of right_j1): ‖p − p_s‖ − r ≤ 0 (m).

    The shoulder moves only with right_j0, about the base z axis: ∂p_s/∂q₀ = z₀ × p_s.
    """

    names = ("radius",)

    def __init__(self, max_radius: float, shoulder_at_zero: np.ndarray) -> None:
        self.max_radius = max_radius
        self.shoulder_at_zero = np.asarray(shoulder_at_zero, dtype=float)

    def evaluate(self, ctx: TickContext) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        q0 = float(ctx.kin.q[0])
        c, s = math.cos(q0), math.sin(q0)
        x, y, zc = self.shoulder_at_zero
        shoulder = np.array((c * x - s * y, s * x + c * y, zc))
        d = ctx.kin.position - shoulder
        r = float(np.linalg.norm(d))
        n = d / r if r > 0.0 else np.zeros(3)
        Jv = ctx.kin.J[:3].copy()
        Jv[:, 0] -= np.array((-shoulder[1], shoulder[0], 0.0))  # the shoulder's own motion with q₀
        G = (n @ Jv)[None, :]
        return np.array([r - self.max_radius]), G @ ctx.dq, G


class FenceConstraint(Constraint):
    """Planes the tool origin must stay on the positive side of: d − n·p ≤ 0 for each (n, d), n a unit
    normal in the base frame (a table top is n = (0, 0, 1), d = its height plus a clearance)."""

    def __init__(self, planes: list[tuple[np.ndarray, float]], names: tuple[str, ...]) -> None:
        self.normals = np.array([n for n, _ in planes], dtype=float).reshape(-1, 3)
        self.offsets = np.array([d for _, d in planes], dtype=float)
        self.names = names

    def evaluate(self, ctx: TickContext) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        G = -(self.normals @ ctx.kin.J[:3])
        return self.offsets - self.normals @ ctx.kin.position, G @ ctx.dq, G


class OrientationBounds(Constraint):
    """|wrap(θ − θ_ref)| − θ_max ≤ 0 for a subset of roll, pitch, yaw: eqs. (25)–(27), G = H₁·J (29).

    The angle error is wrapped to (−π, π], so a reference of 180° works across the ±180° seam.
    (The paper prints H₁ with five columns; it has six, one per coordinate of p.)
    """

    def __init__(self, axes: tuple[int, ...], ref: np.ndarray, max_dev: np.ndarray) -> None:
        self.axes = axes
        self.names = tuple(("roll", "pitch", "yaw")[a] for a in axes)
        self.ref = [float(x) for x in np.asarray(ref, dtype=float)[list(axes)]]
        self.max_dev = [float(x) for x in np.asarray(max_dev, dtype=float)[list(axes)]]
        self._H = np.zeros((len(axes), 6))
        self._cols = [3 + a for a in axes]

    def errors(self, rpy: np.ndarray) -> np.ndarray:
        """Wrapped errors θ − θ_ref of the constrained axes (rad)."""
        return np.array([wrap_angle(float(rpy[a]) - r) for a, r in zip(self.axes, self.ref)])

    def evaluate(self, ctx: TickContext) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        rpy, p_dot, H = ctx.kin.rpy, ctx.p_dot, self._H
        sigma, sigma_dot = [], []
        for i, (col, ref, dev) in enumerate(zip(self._cols, self.ref, self.max_dev)):
            e = wrap_angle(float(rpy[col - 3]) - ref)
            s = 1.0 if e >= 0.0 else -1.0  # sign(); e = 0 is far inside the region, either sign works
            H[i, col] = s
            sigma.append(abs(e) - dev)
            sigma_dot.append(s * float(p_dot[col]))
        return np.array(sigma), np.array(sigma_dot), H @ ctx.kin.J


class WrenchThresholds(Constraint):
    """Level 2's constraints: ‖F_lin‖ − F_l,0 ≤ 0 (33) and, optionally, |T_z| − F_γ,0 ≤ 0 (35).

    G = −H₂·J_n with H₂ of eq. (39). The sign: with F = K_s·(p_hand − p_tool) in the tool frame,
    Ḟ = −K_s·J_n·q̇ + (hand motion), so ∂σ̇/∂q̇ = −K_s·H₂·J_n, and the equality −K₂·H₂·J_n·q̈ = −W̄₂·u₂⁺
    accelerates the tool *along* the operator's push. K_s is folded into W̄₂ (40). σ̇ comes from the
    measured wrench (§5.2), not from G·q̇: it is the backward difference of σ (‖F‖ and |T_z| now and
    at the last tick), not the paper's Ḟ·F/‖F‖ of the backward-differenced F. The two agree while the
    wrench turns little in a tick. They part when it reverses: a load shaken at the loop's Nyquist rate
    (25 Hz at Tₛ = 20 ms) flips F every tick, and Ḟ·F/‖F‖ then reads 2‖F‖/Tₛ, a force growing fast,
    where ‖F‖ stands still. On the series-elastic arm with a 0.75 kg tool, that reading kept the force
    row active after the hand let go, and its push kept the shaking going (a 25 Hz limit cycle that
    walked the tool 0.45 m).
    """

    def __init__(self, force_threshold: float, torque_threshold: float, guide_yaw: bool) -> None:
        self.force_threshold = force_threshold
        self.torque_threshold = torque_threshold
        self.guide_yaw = guide_yaw
        self.names = ("force", "torque") if guide_yaw else ("force",)
        self._H = np.zeros((len(self.names), 6))

    def evaluate(self, ctx: TickContext) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        fx, fy, fz, _, _, tz = ctx.wrench.tolist()
        rx, ry, rz, _, _, rtz = ctx.wrench_rate.tolist()
        mag = math.sqrt(fx * fx + fy * fy + fz * fz)
        H = self._H
        if mag > 0.0:
            ux, uy, uz = fx / mag, fy / mag, fz / mag
        else:
            ux = uy = uz = 0.0
        H[0, 0], H[0, 1], H[0, 2] = ux, uy, uz
        ts = ctx.ts
        # σ̇ is the backward difference of σ itself, with last tick's wrench w − Tₛ·ẇ: see the class docstring
        px, py, pz = fx - ts * rx, fy - ts * ry, fz - ts * rz
        sigma = [mag - self.force_threshold]
        sigma_dot = [(mag - math.sqrt(px * px + py * py + pz * pz)) / ts]
        if self.guide_yaw:
            s = 1.0 if tz >= 0.0 else -1.0
            H[1, 5] = s
            sigma.append(abs(tz) - self.torque_threshold)
            sigma_dot.append((abs(tz) - abs(tz - ts * rtz)) / ts)
        return np.array(sigma), np.array(sigma_dot), -(H @ ctx.kin.Jn)


class Level(ABC):
    """One priority level."""

    name: str

    @abstractmethod
    def rows(self, ctx: TickContext) -> tuple[np.ndarray | None, np.ndarray]:
        """(A, b) with only the rows in force this tick; A = ``IDENTITY`` means the identity."""

    def reset(self) -> None:
        """Forget any history (adaptive gains, previous φ)."""


class OneSideLevel(Level):
    """A level of one-side SMC constraints, eq. (10): v2m(pos(φ))·K·G·q̈ = −W·pos(φ)·u⁺.

    *Predictive activation* (optional, not in the paper). In continuous time a constraint becomes
    active the instant φ reaches 0, and from then on the projector shields it from lower levels. At
    Tₛ = 20 ms a lower level can, within one tick in which the constraint is inactive, drive σ̇ far
    above what the level's switching gain can hold: on the boundary φ̇ = σ̇ + K·σ̈ with K·σ̈ ≥ −W·u⁺,
    so sliding needs σ̇ ≤ W·u⁺ (0.005 rad/s for the paper's level 1). With ``predictive``, after the
    stack is solved and limited, the level predicts φ one tick ahead, assuming the joints follow the
    new command q̇_c,new over the tick:

        φ̂ = σ + (Tₛ + K)·G·q̇_c,new,

    and each inactive row with φ̂ > 0 joins the level with the equality G·q̇_c,new = r, where
    r = min(−σ/(Tₛ + K), W·u⁺) is the fastest approach that keeps φ̂ ≤ 0 *and* that the SMC can hold
    once it slides. The stack is then solved again. Rows are taken only when the trajectory is about
    to leave the allowed region, in the one-side spirit; the others stay free for lower levels.
    Likewise an active row whose σ̇ is above r = min(−σ/(Tₛ + K), W·u⁺) (it arrived too fast, e.g.
    through the robot's velocity lag, or it is past its bound and must come back) asks for the larger
    of the paper's correction and the one that brings G·q̇_c to r within the tick, counting the drift
    d that the posture's own change gave G·q̇_c since the last command (G·q̇_c,prev now against when
    it was sent): b = min(−W·u⁺, K·(r − d − G·q̇_c,prev)/Tₛ). Below that rate it is the paper's law
    unchanged.

    Args:
        name: level name for status reports.
        constraints: the constraint groups, evaluated in order.
        k: approaching parameter per constraint row (s).
        gains: the adaptive weights W per row (see :class:`AdaptiveSwitchingGain`).
        u_plus: switching gain u⁺.
        predictive: enable predictive activation (only meaningful when G·q̇ is σ̇, i.e. kinematic
            constraints; not for the force level, whose σ̇ comes from the sensor).
    """

    def __init__(
        self,
        name: str,
        constraints: list[Constraint],
        k: np.ndarray,
        gains: AdaptiveSwitchingGain,
        u_plus: float,
        predictive: bool = False,
    ) -> None:
        self.name = name
        self.constraints = constraints
        self.names = tuple(n for c in constraints for n in c.names)
        self.k = np.asarray(k, dtype=float)
        self.gains = gains
        self.u_plus = u_plus
        self.predictive = predictive
        self._horizon = np.zeros(len(self.names))  # Tₛ + K, set on the first tick (Tₛ comes with it)
        if self.k.shape != (len(self.names),) or gains.gain.shape != (len(self.names),):
            raise ValueError(f"level {name}: K and W need one entry per constraint {self.names}")
        self.reset()

    def reset(self) -> None:
        self.gains.reset()
        m = len(self.names)
        self.sigma = np.zeros(m)
        self.phi = np.full(m, -1.0)
        self.active = np.zeros(m, dtype=bool)
        self.predicted = np.zeros(m, dtype=bool)
        self._no_rows = np.zeros(m, dtype=bool)
        self._G: np.ndarray | None = None
        self._rate_prev = np.zeros(m)
        self._drift = np.zeros(m)
        self._rate_sent: np.ndarray | None = None  # G·q̇_c as of the tick that sent it

    def rows(self, ctx: TickContext) -> tuple[np.ndarray, np.ndarray]:
        if len(self.constraints) == 1:
            sigma, sigma_dot, G = self.constraints[0].evaluate(ctx)
        else:
            parts = [c.evaluate(ctx) for c in self.constraints]
            sigma = np.concatenate([p[0] for p in parts])
            sigma_dot = np.concatenate([p[1] for p in parts])
            G = np.vstack([p[2] for p in parts])
        phi = modified_constraint(sigma, sigma_dot, self.k)
        w = self.gains.update(phi)
        active = phi >= 0.0  # pos(0) = 1
        self.sigma, self.phi, self.active, self._G = sigma, phi, active, G
        if self.predictive:
            self._horizon = ctx.ts + self.k
            # φ̂ before this tick's acceleration: σ + (Tₛ + K)·G·q̇_c,prev (see predicted_rows).
            self._rate_prev = G @ ctx.dq_cmd_prev
            self._drift = sigma + self._horizon * self._rate_prev
            self.predicted = self._no_rows
        if float(phi.max()) < 0.0:
            return G[:0], sigma[:0]
        b = -(w[active] * self.u_plus)
        if self.predictive:
            # A row in force never lets σ̇ stay above what sliding can hold (W·u⁺), nor above the
            # approach that brings φ̂ back to 0 within the tick (see the class doc), counting the
            # change of G·q̇_c that the last tick's motion made without any q̈ (the posture's drift).
            k = self.k[active]
            target = np.minimum(-sigma[active] / self._horizon[active], w[active] * self.u_plus)
            drift = 0.0 if self._rate_sent is None else (self._rate_prev - self._rate_sent)[active]
            b = np.minimum(b, k * (target - drift - self._rate_prev[active]) / ctx.ts)
        return (self.k[active, None] * G[active]), b

    def sent(self, dq_cmd: np.ndarray | None) -> None:
        """Note the command this tick sent (rad/s), or None when the level did not run this tick:
        the next tick's rows count how far G·q̇_c moved without q̈ since (predictive levels only)."""
        if self.predictive:
            self._rate_sent = None if dq_cmd is None or self._G is None else self._G @ dq_cmd

    def predicted_rows(self, ctx: TickContext, qdd: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
        """Rows to add after a solve and the limits gave ``qdd`` (see the class docstring), or None."""
        if not self.predictive or self._G is None:
            return None
        G, k, ts, horizon = self._G, self.k, ctx.ts, self._horizon
        phi_next = self._drift + (ts * horizon) * (G @ qdd)
        if float(phi_next.max()) <= BARRIER_SLACK:  # the barrier leaves rows at φ̂ = 0 exactly: not a switch-on
            return None
        new = (phi_next > BARRIER_SLACK) & ~self.active & ~self.predicted
        if not new.any():
            return None
        self.predicted = self.predicted | new
        target = np.minimum(-self.sigma[new] / horizon[new], self.gains.gain[new] * self.u_plus)
        return k[new, None] * G[new], k[new] * (target - self._rate_prev[new]) / ts

class SpeedReductionLevel(Level):
    """Level 3, eq. (42): J·q̈ = −K₃ᵥ·ṗ − sign(ṗ)·u₃⁺, with ṗ = J·q̇ from the measured q̇; with a
    centring gain K₃,c (not in the paper) the angle rows of ``centred`` (axis index → reference, rad)
    also get −K₃,c·wrap(θ − θ_ref), and with an angle damping K₃,ω (not in the paper) −K₃,ω·ω."""

    name = "speed"

    def __init__(self, k_v: float, u_plus: float, centring_gain: float = 0.0,
                 centred: dict[int, float] | None = None, angle_damping: float = 0.0) -> None:
        self.k_v = k_v
        self.u_plus = u_plus
        self.centring_gain = centring_gain
        self.angle_damping = angle_damping
        self.centred = dict(centred or {})

    def rows(self, ctx: TickContext) -> tuple[np.ndarray, np.ndarray]:
        b = -self.k_v * ctx.p_dot - self.u_plus * np.sign(ctx.p_dot)
        for axis, ref in self.centred.items():
            b[3 + axis] -= self.centring_gain * wrap_angle(float(ctx.kin.rpy[axis]) - ref) + self.angle_damping * ctx.p_dot[3 + axis]
        return ctx.kin.J, b


class HomePostureLevel(Level):
    """Level 4, eq. (43): q̈ = −K₄ᵥ·q̇ + K₄ₚ·(q₀ − q)."""

    name = "home"

    def __init__(self, q0: np.ndarray, k_v: float, k_p: float) -> None:
        self.q0 = np.asarray(q0, dtype=float)
        self.k_v = k_v
        self.k_p = k_p

    def rows(self, ctx: TickContext) -> tuple[None, np.ndarray]:
        return IDENTITY, -self.k_v * ctx.dq + self.k_p * (self.q0 - ctx.kin.q)
