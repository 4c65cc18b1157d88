"""The one-side sliding mode's chattering band, eq. (20) of the paper (§3).

The law itself is compiled under :mod:`controller.law`; the paper's other pieces in numpy live with the
test oracle (``tests/support/oracle/smc.py``).
"""

from __future__ import annotations

import numpy as np


def chattering_bound(ts: float, u_plus: float, w: np.ndarray) -> np.ndarray:
    """Upper bound of the chattering band of φ, eq. (20): Δφ = Ts·u⁺·diag(W), in the units of φ."""
    return ts * u_plus * np.asarray(w, dtype=float)
