"""Roll-pitch-yaw helpers.

Convention (``docs/architecture.md``): R = Rz(γ)·Ry(β)·Rx(α), angles in rad. The RPY rates relate to the angular
velocity ω expressed in the base frame by ω = E(α, β, γ)·[α̇ β̇ γ̇]ᵀ with

    E = [[cγ·cβ, −sγ, 0],
         [sγ·cβ,  cγ, 0],
         [  −sβ,   0, 1]]

E is singular at β = ±90°; the controller never operates there (pitch is constrained near 0).
"""

from __future__ import annotations

import math

import numpy as np

TWO_PI = 2.0 * math.pi


def cross3(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """a × b for 3-vectors; ``np.cross`` costs ~20 µs a call, more than a kinematics update."""
    a0, a1, a2 = a
    b0, b1, b2 = b
    return np.array((a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0))


def wrap_angle(a: float) -> float:
    """Wrap an angle (rad) to the interval (−π, π]."""
    w = math.fmod(a + math.pi, TWO_PI)
    if w <= 0.0:
        w += TWO_PI
    return w - math.pi


def rpy_from_matrix(R: np.ndarray) -> tuple[float, float, float]:
    """Roll, pitch, yaw (rad) of a rotation matrix, R = Rz(yaw)·Ry(pitch)·Rx(roll).

    Pitch is in [−π/2, π/2]; roll and yaw are in (−π, π].
    """
    r20 = R[2, 0]
    pitch = math.asin(max(-1.0, min(1.0, -r20)))
    roll = math.atan2(R[2, 1], R[2, 2])
    yaw = math.atan2(R[1, 0], R[0, 0])
    return roll, pitch, yaw


def matrix_from_rpy(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """Rotation matrix Rz(yaw)·Ry(pitch)·Rx(roll) for angles in rad."""
    ca, sa = math.cos(roll), math.sin(roll)
    cb, sb = math.cos(pitch), math.sin(pitch)
    cg, sg = math.cos(yaw), math.sin(yaw)
    return np.array(
        [
            [cg * cb, cg * sb * sa - sg * ca, cg * sb * ca + sg * sa],
            [sg * cb, sg * sb * sa + cg * ca, sg * sb * ca - cg * sa],
            [-sb, cb * sa, cb * ca],
        ]
    )


def rpy_rate_matrix_inverse(pitch: float, yaw: float) -> np.ndarray:
    """E⁻¹ such that [α̇ β̇ γ̇]ᵀ = E⁻¹·ω, ω the angular velocity in the base frame (rad/s).

    Raises:
        ValueError: at the representation singularity |pitch| = 90°, where the rates are undefined.
    """
    cb = math.cos(pitch)
    if abs(cb) < 1e-9:
        raise ValueError("RPY rates are undefined at pitch = ±90°: the tool points along a singular axis")
    sb = math.sin(pitch)
    cg, sg = math.cos(yaw), math.sin(yaw)
    return np.array(
        [
            [cg / cb, sg / cb, 0.0],
            [-sg, cg, 0.0],
            [cg * sb / cb, sg * sb / cb, 1.0],
        ]
    )
