"""Tool-load compensation: the operator's wrench from the sensor's, without the tool's weight and inertia.

The sensor is biased once the tool hangs still (at start, and again after pre-positioning), so at that
posture it reads zero with the tool on it. Away from that posture, and whenever the tool accelerates,
the tool's own load shows in the reading: a plate and a glass of 0.25 kg that the arm shakes at 1 m/s²
read as 0.25 N, and a posture change moves the weight between the axes. Level 2 would follow that as if
a hand pushed, and on the series-elastic arm the push and the arm's swing feed each other.

The load is a rigid body of mass m with its centre of mass c (tool frame). What it puts on the sensor,
in the tool frame, about the tool origin, is

    F_load = m·Rᵀ·(g − a_c),    T_load = c × F_load,

with R the tool's orientation, g gravity and a_c the acceleration of the centre of mass (base frame).
The reading after a bias at posture R_b is F_hand + F_load − m·R_bᵀ·g, so the compensation subtracts
F_load − m·R_bᵀ·g. The centre of mass's acceleration is the backward difference of its velocity over
successive joint-state samples (the measured q̇ through the model's kinematics), low-passed at
``tool.load_accel_filter_hz`` (2 Hz): unfiltered, the differenced samples put ±0.3 N of noise on a
0.75 kg load, and a person's guiding motions are slower than that. The inertia of faster motion (the
elastic arm ringing at 25 Hz) stays in the wrench; level 2's σ̇ (controller.law.constraints.level2_rows)
is what keeps it from driving the push. Rotational inertia (I·ω̇) is left out: a plate turned at
1 rad/s² puts < 1 mN·m on the sensor.

Units: kg, m, s, N, N·m; base frame z up, gravity along −z.
"""

from __future__ import annotations

import math

import numpy as np

from controller.robot_model import SawyerModel

GRAVITY_M_S2: float = 9.81
"""Standard gravity (m/s²), along −z of the base."""


class ToolLoad:
    """Removes the tool's gravity and inertial load from the biased wrench.

    Args:
        model: the kinematic model (its tool frame is where the wrench is expressed).
        mass_kg: mass beyond the sensor (tool and payload), kg; 0 turns compensation off.
        com_m: that mass's centre of mass in the tool frame (m).
        accel_filter_hz: cut-off of the low-pass on the estimated acceleration (Hz); 0 = gravity only.
    """

    def __init__(self, model: SawyerModel, mass_kg: float, com_m: tuple[float, float, float],
                 accel_filter_hz: float = 0.0) -> None:
        if not (math.isfinite(mass_kg) and mass_kg >= 0.0):
            raise ValueError(f"tool load mass must be finite and ≥ 0 kg, got {mass_kg}")
        self.accel_filter_hz = float(accel_filter_hz)
        self.model = model
        self.mass = float(mass_kg)
        self.com = np.asarray(com_m, dtype=float)
        self._com = tuple(float(c) for c in com_m)
        # The per-tick arithmetic is on 3-vectors of Python floats: numpy's per-call cost on arrays this
        # small, cold between 50 Hz ticks, made the compensation ~140 µs a tick.
        self._biased_force: tuple[float, float, float] | None = None  # m·R_bᵀ·g, tool frame (N)
        self.reset()

    @property
    def enabled(self) -> bool:
        return self.mass > 0.0

    def reset(self) -> None:
        """Forget the velocity history (the bias posture stays: the sensor keeps its bias)."""
        self._v_prev: list[float] | None = None  # centre-of-mass velocity, base frame (m/s)
        self._stamp_prev: int | None = None
        self._accel = [0.0, 0.0, 0.0]  # last estimate of a_c, base frame (m/s²)

    def _load(self, rotation: list[list[float]], accel: list[float]) -> tuple[float, float, float]:
        """m·Rᵀ·(g − a) in the tool frame (N), from R's rows and a (base frame, m/s²)."""
        m = self.mass
        d0, d1, d2 = -accel[0], -accel[1], -GRAVITY_M_S2 - accel[2]
        r0, r1, r2 = rotation
        return (m * (r0[0] * d0 + r1[0] * d1 + r2[0] * d2), m * (r0[1] * d0 + r1[1] * d1 + r2[1] * d2),
                m * (r0[2] * d0 + r1[2] * d1 + r2[2] * d2))

    def sensor_biased(self, q: np.ndarray) -> None:
        """The sensor was zeroed with the tool hanging still at joint positions ``q`` (rad)."""
        if self.enabled:
            _, rotation = self.model.tool_pose(np.asarray(q, dtype=float))
            self._biased_force = self._load(rotation.tolist(), [0.0, 0.0, 0.0])

    def operator_wrench(self, q: np.ndarray, dq: np.ndarray, wrench: np.ndarray, joint_stamp_ns: int) -> np.ndarray:
        """The operator's wrench (tool frame, N and N·m about the tool origin) from the biased reading
        ``wrench`` at joint positions ``q`` (rad) and measured velocities ``dq`` (rad/s) sampled at
        ``joint_stamp_ns``. Before any :meth:`sensor_biased`, the first posture seen counts as the
        bias posture. Non-finite joint states pass the wrench through: they are the safety layer's
        to report."""
        if not self.enabled:
            return wrench
        rotation_m, v_com = self.model.point_velocity(q, dq, self.com)
        rotation, v = rotation_m.tolist(), v_com.tolist()
        if not math.isfinite(sum(v) + sum(rotation[0]) + sum(rotation[1]) + sum(rotation[2])):
            return wrench
        if self._biased_force is None:
            self._biased_force = self._load(rotation, [0.0, 0.0, 0.0])
        if joint_stamp_ns != self._stamp_prev:
            if self._stamp_prev is not None and self._v_prev is not None:
                dt = (joint_stamp_ns - self._stamp_prev) * 1e-9
                if dt > 0.0 and self.accel_filter_hz > 0.0:
                    alpha = 1.0 - math.exp(-2.0 * math.pi * self.accel_filter_hz * dt)
                    a = self._accel
                    self._accel = [a[i] + alpha * ((v[i] - self._v_prev[i]) / dt - a[i]) for i in range(3)]
            self._v_prev, self._stamp_prev = v, joint_stamp_ns
        f = self._load(rotation, self._accel)
        b = self._biased_force
        c0, c1, c2 = f[0] - b[0], f[1] - b[1], f[2] - b[2]
        x, y, z = self._com
        w = wrench.tolist()
        return np.array((w[0] - c0, w[1] - c1, w[2] - c2,
                         w[3] - (y * c2 - z * c1), w[4] - (z * c0 - x * c2), w[5] - (x * c1 - y * c0)))
