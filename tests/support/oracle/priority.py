"""Test oracle (the numpy statement of :mod:`controller.law.stack`).

Task-priority redundancy resolution, eqs. (6)–(7) of the paper.

For levels i = 1…M with equalities Aᵢ·q̈ = bᵢ (highest priority first):

    q̈ᵢ = q̈ᵢ₋₁ + (Aᵢ·Nᵢ₋₁)⁺ (bᵢ − Aᵢ·q̈ᵢ₋₁),    Nᵢ = Nᵢ₋₁ − Vᵣ·Vᵣᵀ,    q̈₀ = 0, N₀ = I,

where Vᵣ spans the row space of Bᵢ = Aᵢ·Nᵢ₋₁ restricted to the singular values that survive the
truncation. The pseudoinverse and the projector come from the *same* factorisation and the *same*
truncation, so a direction is either fully given to a level or fully left to the next ones.
(Truncating the inverse but not the projector, as with NumPy's default ``rcond`` in the projector,
inverts round-off in rank-deficient levels: the projector ends up wrong by about 1e-2.)

Truncation: a singular value s of Bᵢ is kept when s > tol·‖Aᵢ‖_F. The reference is the norm of the
*unprojected* level, so a level whose rows all lie in the span of higher levels (Bᵢ ≈ 0 up to
round-off) gets rank 0 instead of an inverted round-off.

Factorisation: Bᵢ has few rows (≤ 7), so the singular values and left vectors come from the
symmetric eigenproblem of Bᵢ·Bᵢᵀ (cheaper than an SVD for these sizes), and a one-row level is
solved in closed form. A level whose matrix is the identity (the home-posture level) needs no
factorisation at all: (I·N)⁺ = N for an orthogonal projector N.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Sequence

import numpy as np

IDENTITY = None
"""Pass as a level's matrix to mean Aᵢ = I (n×n) without building it."""


@dataclass
class PrioritySolution:
    """Result of one solve.

    Attributes:
        qdd: the joint acceleration after all levels, shape (n,).
        contributions: per level, the increment (Aᵢ·Nᵢ₋₁)⁺(bᵢ − Aᵢ·q̈ᵢ₋₁), shape (n,) each.
        ranks: per level, the number of directions it was given.
        projectors: per level, the projector Nᵢ onto what is left after levels 1…i, shape (n, n).
    """

    qdd: np.ndarray
    contributions: list[np.ndarray] = field(default_factory=list)
    ranks: list[int] = field(default_factory=list)
    projectors: list[np.ndarray] = field(default_factory=list)

    @property
    def null_space(self) -> np.ndarray:
        """The projector after the last level, N_M."""
        return self.projectors[-1]


def truncated_pinv_and_rowspace(
    B: np.ndarray, threshold: float
) -> tuple[np.ndarray, np.ndarray]:
    """Pseudoinverse of B and the orthonormal basis Vᵣ of its retained row space.

    Singular values s ≤ ``threshold`` are treated as zero in both results. B has at least two rows.

    Returns:
        (B⁺ of shape (n, m), Vᵣ of shape (n, r)).
    """
    m, n = B.shape  # m ≥ 2: PrioritySolver.solve handles one-row levels in closed form itself
    if m == 2:
        lam, U = _eigh_2x2(B)
    else:
        lam, U = np.linalg.eigh(B @ B.T)  # ascending eigenvalues
    t2 = threshold * threshold
    if lam[0] > t2:  # full row rank: the common case
        s = np.sqrt(lam)
        Vr = (B.T @ U) / s
        return (Vr / s) @ U.T, Vr
    keep = lam > t2
    if not keep[-1]:
        return np.zeros((n, m)), np.zeros((n, 0))
    Ur = U[:, keep]
    s = np.sqrt(lam[keep])
    Vr = (B.T @ Ur) / s
    return (Vr / s) @ Ur.T, Vr


def _eigh_2x2(B: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Eigenvalues (ascending) and eigenvectors of B·Bᵀ for a two-row B, in closed form.

    Two-row levels are common (roll and pitch, force and torque) and LAPACK's call overhead dwarfs
    the arithmetic at this size.
    """
    r0, r1 = B[0], B[1]
    a, b, c = float(r0 @ r0), float(r0 @ r1), float(r1 @ r1)
    mean, half = 0.5 * (a + c), 0.5 * (a - c)
    radius = (half * half + b * b) ** 0.5
    lo, hi = mean - radius, mean + radius
    if radius == 0.0:  # a multiple of the identity: any basis
        return np.array([lo, hi]), np.eye(2)
    # Eigenvector of the larger eigenvalue: (b, hi − a) or (hi − c, b), whichever is better conditioned.
    if half >= 0.0:
        vx, vy = hi - c, b
    else:
        vx, vy = b, hi - a
    norm = (vx * vx + vy * vy) ** 0.5
    vx, vy = vx / norm, vy / norm
    return np.array([lo, hi]), np.array([[-vy, vx], [vx, vy]])


class PrioritySolver:
    """Strict-priority solver for a stack of acceleration equalities.

    Args:
        n: number of joints.
        tolerance: relative truncation tolerance (see module docstring); must be in (0, 1).
    """

    def __init__(self, n: int, tolerance: float) -> None:
        if not 0.0 < tolerance < 1.0:
            raise ValueError(f"truncation tolerance must be in (0, 1), got {tolerance}")
        self.n = n
        self.tolerance = tolerance
        self._eye = np.eye(n)

    def solve(self, levels: Sequence[tuple[np.ndarray | None, np.ndarray]],
              tolerances: Sequence[float | None] | None = None) -> PrioritySolution:
        """Solve the stack.

        Args:
            levels: (Aᵢ, bᵢ) from highest to lowest priority. Aᵢ has shape (mᵢ, n) and holds only the
                active rows (mᵢ may be 0: the level then uses no degree of freedom); ``IDENTITY`` means
                Aᵢ = I. bᵢ has shape (mᵢ,).
            tolerances: per level, a relative truncation tolerance replacing the solver's own (None
                keeps it). A larger one lets a level act only along directions the levels above
                leave mostly free, instead of amplifying what little is left of them.
        """
        n = self.n
        eye = self._eye
        qdd = np.zeros(n)
        N = eye
        fresh = True  # nothing solved yet: N = I and q̈ = 0, so skip the products with them
        contributions: list[np.ndarray] = []
        ranks: list[int] = []
        projectors: list[np.ndarray] = []
        for index, (A, b) in enumerate(levels):
            tol = self.tolerance
            if tolerances is not None and tolerances[index] is not None:
                tol = tolerances[index]
            if A is IDENTITY:
                delta = N @ (b - qdd)
                rank = n - sum(ranks)
                N = np.zeros((n, n))
            elif A.shape[0] == 0:  # no rows in force: no degree of freedom used, nothing changes
                contributions.append(np.zeros(n))
                ranks.append(0)
                projectors.append(N)
                continue
            else:
                B = A if N is eye else A @ N
                a = A.ravel()
                threshold = tol * float(a @ a) ** 0.5
                residual = b if fresh else b - A @ qdd
                if B.shape[0] == 1:  # closed form: B⁺ = Bᵀ/‖B‖², N ← N − BᵀB/‖B‖²
                    row = B[0]
                    s2 = float(row @ row)
                    if s2 > threshold * threshold:
                        delta = row * (float(residual[0]) / s2)
                        N = N - np.outer(row, row / s2)
                        rank = 1
                    else:
                        delta, rank = np.zeros(n), 0
                else:
                    Bp, Vr = truncated_pinv_and_rowspace(B, threshold)
                    delta = Bp @ residual
                    rank = Vr.shape[1]
                    if rank:
                        N = N - Vr @ Vr.T
            qdd = delta if fresh else qdd + delta
            fresh = False
            contributions.append(delta)
            ranks.append(rank)
            projectors.append(N)
        return PrioritySolution(qdd=qdd, contributions=contributions, ranks=ranks, projectors=projectors)
