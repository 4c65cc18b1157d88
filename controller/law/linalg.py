"""Small dense linear algebra for the law, on preallocated arrays: cross products, the symmetric
eigenproblem (cyclic Jacobi, optionally warm-started), Gram matrices and the closed-form 2 × 2 case.

The sizes are 2–7 rows over the arm's seven joints, where Jacobi is accurate and cheap and LAPACK's
call overhead would dominate.
"""

from __future__ import annotations

import math

from controller.law.jit import jit
from controller.law.records import NQ


@jit
def cross(ax, ay, az, bx, by, bz):
    return ay * bz - az * by, az * bx - ax * bz, ax * by - ay * bx


@jit
def sym_eig(A, m, U, lam):
    """Eigen-decomposition of the symmetric m × m block of A (cyclic Jacobi): ascending eigenvalues
    in ``lam[:m]``, eigenvectors in the columns of ``U[:m, :m]``. A's block is destroyed.
   """
    for i in range(m):
        for j in range(m):
            U[i, j] = 1.0 if i == j else 0.0
    jacobi(A, m, U, lam)


@jit
def sym_eig_warm(A, m, U, lam, W, warm):
    """:func:`sym_eig` started from the previous tick's eigenvectors W (when ``warm``): the matrix
    moves little between ticks, so Wᵀ·A·W is nearly diagonal and Jacobi needs one or two sweeps
    instead of five. W is updated with the new eigenvectors."""
    if not warm:
        sym_eig(A, m, U, lam)
    else:
        for i in range(m):  # U ← A·W, then A ← Wᵀ·(A·W)
            for j in range(m):
                acc = 0.0
                for k in range(m):
                    acc += A[i, k] * W[k, j]
                U[i, j] = acc
        for i in range(m):
            for j in range(i, m):
                acc = 0.0
                for k in range(m):
                    acc += W[k, i] * U[k, j]
                A[i, j] = acc
                A[j, i] = acc
        for i in range(m):
            for j in range(m):
                U[i, j] = W[i, j]
        jacobi(A, m, U, lam)
    for i in range(m):
        for j in range(m):
            W[i, j] = U[i, j]


@jit
def jacobi(A, m, U, lam):
    """Cyclic Jacobi rotations until A's block is diagonal, accumulated into U (U ← U·R each
    rotation); then the eigenvalues sorted ascending into ``lam``, U's columns along."""
    for _sweep in range(50):
        off = 0.0
        scale = 0.0
        for i in range(m):
            scale += A[i, i] * A[i, i]
            for j in range(i + 1, m):
                off += A[i, j] * A[i, j]
        if off <= 1e-32 * scale or off == 0.0:
            break
        for pp in range(m - 1):
            for qq in range(pp + 1, m):
                apq = A[pp, qq]
                app, aqq = A[pp, pp], A[qq, qq]
                if abs(apq) <= 1e-18 * math.sqrt(abs(app * aqq)):
                    A[pp, qq] = A[qq, pp] = 0.0  # below round-off of the diagonal
                    continue
                theta = (aqq - app) / (2.0 * apq)
                t = (1.0 if theta >= 0.0 else -1.0) / (abs(theta) + math.sqrt(theta * theta + 1.0))
                c = 1.0 / math.sqrt(t * t + 1.0)
                sn = t * c
                # the rotation zeroes A[p, q]; only rows and columns p and q change
                A[pp, pp] = app - t * apq
                A[qq, qq] = aqq + t * apq
                A[pp, qq] = A[qq, pp] = 0.0
                for r in range(m):
                    if r != pp and r != qq:
                        mrp, mrq = A[r, pp], A[r, qq]
                        A[r, pp] = A[pp, r] = c * mrp - sn * mrq
                        A[r, qq] = A[qq, r] = sn * mrp + c * mrq
                    urp, urq = U[r, pp], U[r, qq]
                    U[r, pp] = c * urp - sn * urq
                    U[r, qq] = sn * urp + c * urq
    for i in range(m):
        lam[i] = A[i, i]
    for i in range(1, m):  # insertion sort, ascending, columns of U along
        j = i
        while j > 0 and lam[j - 1] > lam[j]:
            lam[j - 1], lam[j] = lam[j], lam[j - 1]
            for r in range(m):
                U[r, j - 1], U[r, j] = U[r, j], U[r, j - 1]
            j -= 1


@jit
def gram(B, m, out):
    """out[:m, :m] ← B·Bᵀ for the first m rows of B (NQ columns)."""
    for i in range(m):
        for k in range(i, m):
            acc = 0.0
            for j in range(NQ):
                acc += B[i, j] * B[k, j]
            out[i, k] = acc
            out[k, i] = acc


@jit
def eig_2x2(B, U, lam):
    """Eigenpairs of B·Bᵀ for a two-row B in closed form."""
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


