"""One-side sliding mode control building blocks (paper §3).

For inequality constraints φᵢ(x) ≤ 0 the one-side SMC applies the control equality (10)

    v2m(pos(φ))·L_gφ·u = −W·pos(φ)·u⁺,

which acts only on the constraints that are violated (pos(φ) = 1) and leaves every other row, and
the degree of freedom it would use, to lower-priority tasks. The constraint functions are the
modified ones of (19), φ = σ + K·σ̇, which approach the original boundary σ = 0 with the first-order
pole −1/K.

These are the paper's pieces in numpy, one per equation, as the test oracle states the law with
them. The law's own eq. (21) is :func:`controller.law.adaptive_gain.adapt_gain`, compiled, which the
arm's levels and the §6 DC-motor study run; ``tests/controller/test_smc.py`` checks the two agree bit
for bit. Eq. (20) is :func:`controller.smc.chattering_bound`.
"""

from __future__ import annotations

import numpy as np


def pos(x: np.ndarray) -> np.ndarray:
    """The positive function: 1 where x ≥ 0, else 0. pos(0) = 1 (paper footnote 1), so a state exactly
    on the boundary counts as violated and the constraint is guaranteed."""
    return (np.asarray(x) >= 0.0).astype(float)


def modified_constraint(sigma: np.ndarray, sigma_dot: np.ndarray, k: np.ndarray) -> np.ndarray:
    """φ = σ + K·σ̇, eq. (19); ``k`` is the approaching parameter per constraint (s)."""
    return sigma + k * sigma_dot


class AdaptiveSwitchingGain:
    """Adaptive switching gains, eqs. (21), (31), (41), one per constraint.

    g(k) = max(floor, g(k−1) + Ts·μ·f), where f is the ASG direction. With ``window`` n > 1 the
    commutation is relaxed as §3.7 suggests: the gain only grows once a constraint has stayed violated
    for n + 1 consecutive ticks (it failed to cross the boundary within n ticks), and it shrinks at
    every tick where a violated constraint crosses back. n = 1 is exactly (21).

    Args:
        initial: starting gains (W diagonal, or u⁺ for a scalar loop), shape (m,).
        mu: adaptation speed per constraint (gain units per second); 0 disables adaptation.
        floor: lower bound per constraint, > 0, so the constraint can always be recovered.
        ts: sample time (s).
        window: n ≥ 1 of the relaxed commutation.
    """

    def __init__(
        self,
        initial: np.ndarray,
        mu: np.ndarray,
        floor: np.ndarray,
        ts: float,
        window: int = 1,
    ) -> None:
        self.initial = np.array(initial, dtype=float)
        self.mu = np.broadcast_to(np.asarray(mu, dtype=float), self.initial.shape).copy()
        self.floor = np.broadcast_to(np.asarray(floor, dtype=float), self.initial.shape).copy()
        if np.any(self.floor <= 0.0):
            raise ValueError("the switching-gain floor must be positive")
        if window < 1:
            raise ValueError(f"the relaxed-commutation window must be ≥ 1 tick, got {window}")
        self.ts = ts
        self.window = window
        self.adaptive = bool(np.any(self.mu != 0.0))
        self.reset()

    def reset(self) -> None:
        """Back to the initial gains, with no history."""
        self.gain = np.maximum(self.initial, self.floor)
        self.violated_run = [0] * self.initial.shape[0]
        self._floor = self.floor.tolist()
        self._step = (self.ts * self.mu).tolist()

    def update(self, phi: np.ndarray) -> np.ndarray:
        """Adapt with the constraint values of this tick and return the gains to use now."""
        if not self.adaptive:
            return self.gain
        # A handful of constraints per level: plain Python is cheaper than numpy here.
        gain, run = self.gain.tolist(), self.violated_run
        for i, value in enumerate(phi.tolist()):
            if value >= 0.0:
                f = 1.0 if run[i] >= self.window else 0.0
                run[i] += 1
            else:
                f = -1.0 if run[i] > 0 else 0.0
                run[i] = 0
            if f != 0.0:
                gain[i] = max(self._floor[i], gain[i] + self._step[i] * f)
        self.gain = np.array(gain)
        return self.gain
