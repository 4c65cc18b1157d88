"""Test oracle (the numpy statement of :mod:`controller.law.preposition`).

Smooth pre-positioning into the allowed region before the SMC engages (paper §3.4, §8.2 vii).

The one-side SMC assumes the state starts inside the allowed region; started 90° away (experiment 2)
its level-1 gains would be far too aggressive. This move turns the tool toward the level-1
references with a rate- and acceleration-limited proportional law on the wrapped RPY errors, holds
the tool position where the move began, and steers the redundancy toward the home posture:

    ṗ_d = [k_p·(p_start − p);  clip(k·e_rpy, ±ω_max) rate-limited by ±a_max·Tₛ]
    q̇ = J⁺·ṗ_d + N_J·k_home·(q₀ − q)

Axes that level 1 leaves free keep the angle they had when the move began. The move is done when
every constrained error is below ``done_fraction`` of its bound and the RPY rates are slow.
"""

from __future__ import annotations

import math

import numpy as np

from controller.config import PrepositionConfig
from controller.orientation import wrap_angle
from tests.support.oracle.priority import IDENTITY, PrioritySolver
from controller.robot_model import KinematicState


HOME_GAIN = 0.5
"""Gain (1/s) of the null-space pull toward the home posture during the move: slow on purpose."""


class Prepositioner:
    """Velocity-level move of the tool orientation into the level-1 bounds.

    Args:
        config: gains and limits of the move.
        axes: indices (0 roll, 1 pitch, 2 yaw) that level 1 constrains.
        ref: reference roll, pitch, yaw (rad), shape (3,).
        max_dev: allowed deviations (rad), shape (3,).
        q0: home posture for the redundancy (rad).
        solver: the priority solver (shared truncation).
        ts: control period (s).
    """

    def __init__(
        self,
        config: PrepositionConfig,
        axes: tuple[int, ...],
        ref: np.ndarray,
        max_dev: np.ndarray,
        q0: np.ndarray,
        solver: PrioritySolver,
        ts: float,
    ) -> None:
        self.config = config
        self.axes = axes
        self.ref = np.asarray(ref, dtype=float)
        self.max_dev = np.asarray(max_dev, dtype=float)
        self.q0 = np.asarray(q0, dtype=float)
        self.solver = solver
        self.ts = ts
        self.rate_max = math.radians(config.max_rate_deg_s)
        self.step_max = math.radians(config.max_accel_deg_s2) * ts
        self.elapsed_s = 0.0
        self.start_position: np.ndarray | None = None
        self.target = self.ref.copy()
        self.rate = np.zeros(3)

    def needed(self, rpy: np.ndarray) -> bool:
        """True when some constrained angle is outside its bound."""
        return any(abs(wrap_angle(rpy[a] - self.ref[a])) >= self.max_dev[a] for a in self.axes)

    def begin(self, kin: KinematicState) -> None:
        """Start a move from the current pose."""
        self.start_position = kin.position.copy()
        self.target = kin.rpy.copy()
        for a in self.axes:
            self.target[a] = self.ref[a]
        self.rate = np.zeros(3)
        self.elapsed_s = 0.0

    def errors(self, rpy: np.ndarray) -> np.ndarray:
        """Wrapped target − current angle for roll, pitch, yaw (rad)."""
        return np.array([wrap_angle(self.target[i] - rpy[i]) for i in range(3)])

    def done(self, rpy: np.ndarray) -> bool:
        e = self.errors(rpy)
        inside = all(abs(e[a]) <= self.config.done_fraction * self.max_dev[a] for a in self.axes)
        # Slow: no faster than the proportional law allows at the edge of the done region.
        slow_rate = self.config.gain * self.config.done_fraction * float(np.max(self.max_dev)) + 1e-9
        return inside and float(np.max(np.abs(self.rate))) <= slow_rate

    def step(self, kin: KinematicState) -> np.ndarray:
        """Joint velocity (rad/s) for this tick of the move."""
        if self.start_position is None:
            self.begin(kin)
        self.elapsed_s += self.ts
        e = self.errors(kin.rpy)
        wish = np.clip(self.config.gain * e, -self.rate_max, self.rate_max)
        self.rate = self.rate + np.clip(wish - self.rate, -self.step_max, self.step_max)
        p_dot = np.concatenate((self.config.position_gain * (self.start_position - kin.position), self.rate))
        posture = HOME_GAIN * (self.q0 - kin.q)
        # The same priority solver, here on velocity-level tasks: J·q̇ = ṗ_d, then I·q̇ = posture.
        return self.solver.solve([(kin.J, p_dot), (IDENTITY, posture)]).qdd

    @property
    def timed_out(self) -> bool:
        return self.elapsed_s > self.config.timeout_s
