"""The adaptive switching gain, eq. (21), one row and one tick: the law's one statement of it.

g(k) = max(floor, g(k−1) + Tₛ·μ·f): f = +1 while the row stays violated (φ ≥ 0, pos(0) = 1) for
more than ``window`` ticks (§3.7's relaxed commutation; window 1 is exactly (21)), f = −1 at the
tick it crosses back, else 0. The arm's one-side levels (:mod:`controller.law.one_side`) adapt each
row's weight W with it, and the paper's §6 DC-motor study (:mod:`sim_backend.paper.dc_motor`) its
scalar u⁺.
"""

from __future__ import annotations

from controller.law.jit import jit


@jit
def adapt_gain(phi, gain, run, window, floor, step):
    """One tick of eq. (21) for one row.

    Args:
        phi: the row's φ this tick (its units).
        gain: its gain before this tick (W, or u⁺ in V for a scalar loop).
        run: the ticks it has been violated in a row before this one.
        window: n ≥ 1 of the relaxed commutation (ticks).
        floor: the gain's lower bound, > 0.
        step: Tₛ·μ, the change of one tick (gain units).

    Returns:
        (gain, run) after this tick.
    """
    if phi >= 0.0:
        f = 1.0 if run >= window else 0.0
        run += 1
    else:
        f = -1.0 if run > 0 else 0.0
        run = 0
    if f != 0.0:
        gain = max(floor, gain + step * f)
    return gain, run
