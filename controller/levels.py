"""The priority levels: each builds the rows (A, b) of its acceleration equality A·q̈_c = b.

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

from controller.orientation import wrap_angle
from controller.priority import IDENTITY
from controller.robot_model import KinematicState
from controller.smc import AdaptiveSwitchingGain, chattering_bound


@dataclass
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

    def evaluate(self, ctx: TickContext) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        q = ctx.kin.q
        sigma = np.concatenate((q - self.upper, self.lower - q))
        sigma_dot = np.concatenate((ctx.dq, -ctx.dq))
        return sigma, sigma_dot, self.gradient


class OrientationBounds(Constraint):
    """|wrap(θ − θ_ref)| − θ_max ≤ 0 for a subset of roll, pitch, yaw: eqs. (25)–(27), rows of (29).

    The angle error is wrapped to (−π, π], so a reference of 180° works across the ±180° seam.
    """

    def __init__(self, axes: tuple[int, ...], ref: np.ndarray, max_dev: np.ndarray) -> None:
        self.axes = axes
        self.names = tuple(("roll", "pitch", "yaw")[a] for a in axes)
        self.ref = np.asarray(ref, dtype=float)[list(axes)]
        self.max_dev = np.asarray(max_dev, dtype=float)[list(axes)]
        self._rows = [3 + a for a in axes]

    def errors(self, rpy: np.ndarray) -> np.ndarray:
        """Wrapped errors θ − θ_ref of the constrained axes (rad)."""
        return np.array([wrap_angle(rpy[a] - r) for a, r in zip(self.axes, self.ref)])

    def evaluate(self, ctx: TickContext) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        e = self.errors(ctx.kin.rpy)
        s = np.where(e >= 0.0, 1.0, -1.0)  # sign(); e = 0 is far inside the region, either sign works
        G = s[:, None] * ctx.kin.J[self._rows]
        return np.abs(e) - self.max_dev, s * ctx.p_dot[self._rows], G


class LinearForceThreshold(Constraint):
    """‖F_lin‖ − F_l,0 ≤ 0, eq. (33).

    With F = K_s·(p_hand − p_tool) in the tool frame, Ḟ = −K_s·J_n,lin·q̇ + (hand motion), so
    ∂σ̇/∂q̇ = −K_s·F̄ᵀ·J_n,lin: the tool accelerates *along* the operator's push. K_s is folded into W̄₂.
    """

    names = ("force",)

    def __init__(self, threshold: float) -> None:
        self.threshold = threshold

    def evaluate(self, ctx: TickContext) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        f = ctx.wrench[:3]
        mag = math.sqrt(float(f @ f))
        if mag > 0.0:
            unit = f / mag
            rate = float(unit @ ctx.wrench_rate[:3])
        else:
            unit = np.zeros(3)
            rate = 0.0
        G = -(unit @ ctx.kin.Jn[:3])
        return np.array([mag - self.threshold]), np.array([rate]), G.reshape(1, -1)


class YawTorqueThreshold(Constraint):
    """|T_z| − F_γ,0 ≤ 0, eq. (35), with the same sign derivation as the force threshold."""

    names = ("torque",)

    def __init__(self, threshold: float) -> None:
        self.threshold = threshold

    def evaluate(self, ctx: TickContext) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        tz = float(ctx.wrench[5])
        s = 1.0 if tz >= 0.0 else -1.0
        G = -s * ctx.kin.Jn[5]
        return np.array([abs(tz) - self.threshold]), np.array([s * float(ctx.wrench_rate[5])]), G.reshape(1, -1)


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
        self._sigma_dot = np.zeros(m)
        self._G: np.ndarray | None = None

    def rows(self, ctx: TickContext) -> tuple[np.ndarray, np.ndarray]:
        if len(self.constraints) == 1:
            sigma, sigma_dot, G = self.constraints[0].evaluate(ctx)
        else:
            parts = [c.evaluate(ctx) for c in self.constraints]
            sigma = np.concatenate([p[0] for p in parts])
            sigma_dot = np.concatenate([p[1] for p in parts])
            G = np.vstack([p[2] for p in parts])
        phi = sigma + self.k * sigma_dot
        w = self.gains.update(phi)
        active = phi >= 0.0  # pos(0) = 1
        self.sigma, self.phi, self.active = sigma, phi, active
        self._sigma_dot, self._G = sigma_dot, G
        self.predicted = np.zeros(len(self.names), dtype=bool)
        if not active.any():
            return G[:0], sigma[:0]
        return (self.k[active, None] * G[active]), -(w[active] * self.u_plus)

    def predicted_rows(self, ctx: TickContext, qdd: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
        """Rows to add after a solve gave ``qdd`` (see the class docstring), or None if none."""
        if not self.predictive or self._G is None:
            return None
        free = ~(self.active | self.predicted)
        if not free.any():
            return None
        G, k, ts = self._G, self.k, ctx.ts
        horizon = ts + k
        rate_prev = G @ ctx.dq_cmd_prev
        phi_next = self.sigma + horizon * (rate_prev + ts * (G @ qdd))
        new = free & (phi_next > 0.0)
        if not new.any():
            return None
        self.predicted |= new
        target = np.minimum(-self.sigma[new] / horizon[new], self.gains.gain[new] * self.u_plus)
        return k[new, None] * G[new], k[new] * (target - rate_prev[new]) / ts

    @property
    def active_names(self) -> list[str]:
        return [n for n, a in zip(self.names, self.active) if a]

    def chattering_bound(self, ts: float) -> np.ndarray:
        """Eq. (20) with the current weights, per constraint (units of φ)."""
        return chattering_bound(ts, self.u_plus, self.gains.gain)


class SpeedReductionLevel(Level):
    """Level 3, eq. (42): J·q̈ = −K₃ᵥ·ṗ − sign(ṗ)·u₃⁺, with ṗ = J·q̇ from the measured q̇."""

    name = "speed"

    def __init__(self, k_v: float, u_plus: float) -> None:
        self.k_v = k_v
        self.u_plus = u_plus

    def rows(self, ctx: TickContext) -> tuple[np.ndarray, np.ndarray]:
        return ctx.kin.J, -self.k_v * ctx.p_dot - self.u_plus * np.sign(ctx.p_dot)


class HomePostureLevel(Level):
    """Level 4, eq. (43): q̈ = −K₄ᵥ·q̇ + K₄ₚ·(q₀ − q)."""

    name = "home"

    def __init__(self, q0: np.ndarray, k_v: float, k_p: float) -> None:
        self.q0 = np.asarray(q0, dtype=float)
        self.k_v = k_v
        self.k_p = k_p

    def rows(self, ctx: TickContext) -> tuple[None, np.ndarray]:
        return IDENTITY, -self.k_v * ctx.dq + self.k_p * (self.q0 - ctx.kin.q)
