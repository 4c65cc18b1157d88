"""A literal implementation of the paper's pseudo-code (§7), kept as a reference.

It follows lines 1–26 one by one: constraint vectors with zero rows for the inactive constraints,
``np.linalg.pinv`` for every pseudoinverse (lines 17–23) and the projectors built as
N ← N·(I − X⁺X). Two deliberate differences from the printed text, both errata the project fixes
everywhere: line 16 uses K₄,ₚ (eq. 43) instead of K₄,ᵥ, and the level-2 matrix carries the sign
derived from F = K_s·(p_hand − p_tool) (see ``tests/support/oracle/levels.py``).
The oracle's safety layer (``tests/support/oracle/safety.py``) filters the command. There is no joint-limit guard and no predictive
activation: compare it with a :class:`~controller.core.CooperativeController` configured with
``guard.enabled = false`` and ``level1.predictive = false``.

Its uses are the benchmark's baseline and an independent cross-check of the law; it is not
meant to drive a robot (the projector's truncation is NumPy's, relative to each product's own
largest singular value).
"""

from __future__ import annotations

import math

import numpy as np

from controller.config import AXES, ControllerConfig
from controller.orientation import wrap_angle
from controller.robot_model import SawyerModel
from tests.support.oracle.safety import SafetyLayer


class PseudoCodeController:
    """The paper's algorithm as printed (with the two errata fixed), one tick per call."""

    def __init__(self, config: ControllerConfig, model: SawyerModel) -> None:
        self.c = config
        self.model = model
        self.ts = config.ts_s
        n = model.nq
        self.n = n
        l1, l2 = config.level1, config.level2
        self.ax = [AXES.index(a) for a in l1.axes]
        self.ref = np.radians(l1.ref_deg)
        self.max_dev = np.radians(l1.max_dev_deg)
        self.K1 = np.diag(l1.k)
        self.K2 = np.diag(l2.k)
        self.q0 = np.radians(config.level4.q0_deg)
        self.rcond = config.rank_tolerance
        self.safety = SafetyLayer(
            config.safety, model.velocity_limit, model.acceleration_limit, model.lower, model.upper, self.ts
        )
        self.dq_c_prev = np.zeros(n)
        self.phi1_prev = np.full(3, -1.0)
        self.phi2_prev = np.full(2, -1.0)
        self.W1 = np.array(l1.w, dtype=float)
        self.W2 = np.array(l2.w, dtype=float)
        self.F_prev: np.ndarray | None = None

    @staticmethod
    def _pos(x: np.ndarray) -> np.ndarray:
        return (x >= 0.0).astype(float)

    def _f_asg(self, phi: np.ndarray, phi_prev: np.ndarray) -> np.ndarray:
        return np.where((phi_prev >= 0) & (phi >= 0), 1.0, np.where(phi_prev >= 0, -1.0, 0.0))

    def tick(self, q: np.ndarray, dq: np.ndarray, F: np.ndarray) -> np.ndarray:
        c, ts, n = self.c, self.ts, self.n
        self.safety.check_inputs(q, dq, F, 0.0, 0.0)
        kin = self.model.kinematics(q)  # line 2, and J, J_n
        J, Jn = kin.J, kin.Jn
        p_dot = J @ dq  # line 3
        F_dot = np.zeros(6) if self.F_prev is None else (F - self.F_prev) / ts  # line 4
        # line 5: φ₁ (unconstrained axes get a large negative value, i.e. never active)
        phi1 = np.full(3, -1.0)
        H1 = np.zeros((3, 6))
        for a in self.ax:
            e = wrap_angle(kin.rpy[a] - self.ref[a])
            s = 1.0 if e >= 0 else -1.0
            phi1[a] = abs(e) - self.max_dev[a] + c.level1.k[a] * s * p_dot[3 + a]
            H1[a, 3 + a] = s
        # line 6: φ₂
        f = F[:3]
        Fl = math.sqrt(float(f @ f))
        fbar = f / Fl if Fl > 0 else np.zeros(3)
        phi2 = np.full(2, -1.0)
        phi2[0] = Fl - c.level2.f_l0_n + c.level2.k[0] * (float(fbar @ F_dot[:3]))
        sg = 1.0 if F[5] >= 0 else -1.0
        if c.level2.guide_yaw:
            phi2[1] = abs(F[5]) - c.level2.f_gamma0_nm + c.level2.k[1] * sg * F_dot[5]
        H2 = np.zeros((2, 6))
        H2[0, :3] = fbar
        H2[1, 5] = sg
        # lines 7–8: ASG
        self.W1 = np.maximum(c.level1.w_floor, self.W1 + ts * np.asarray(c.level1.mu) * self._f_asg(phi1, self.phi1_prev))
        self.W2 = np.maximum(c.level2.w_floor, self.W2 + ts * np.asarray(c.level2.mu) * self._f_asg(phi2, self.phi2_prev))
        # lines 9–16
        A1 = np.diag(self._pos(phi1)) @ self.K1 @ H1 @ J
        b1 = -np.diag(self.W1) @ self._pos(phi1) * c.level1.u_plus
        A2 = -(np.diag(self._pos(phi2)) @ self.K2 @ H2 @ Jn)
        b2 = -np.diag(self.W2) @ self._pos(phi2) * c.level2.u_plus
        A3 = J
        b3 = -c.level3.k_v * p_dot - np.sign(p_dot) * c.level3.u_plus
        A4 = np.eye(n)
        b4 = -c.level4.k_v * dq + c.level4.k_p * (self.q0 - q)
        # lines 17–23
        pinv = lambda X: np.linalg.pinv(X, rcond=self.rcond)  # noqa: E731
        I = np.eye(n)
        qdd1 = pinv(A1) @ b1
        N1 = I - pinv(A1) @ A1
        qdd2 = qdd1 + pinv(A2 @ N1) @ (b2 - A2 @ qdd1)
        N2 = N1 @ (I - pinv(A2 @ N1) @ (A2 @ N1))
        qdd3 = qdd2 + pinv(A3 @ N2) @ (b3 - A3 @ qdd2)
        N3 = N2 @ (I - pinv(A3 @ N2) @ (A3 @ N2))
        qdd4 = qdd3 + pinv(A4 @ N3) @ (b4 - A4 @ qdd3)
        # line 24 (+ the safety layer), line 26
        contributions = [qdd1, qdd2 - qdd1, qdd3 - qdd2, qdd4 - qdd3]
        dq_c = self.safety.filter(self.dq_c_prev, contributions, q, J[:3], qdd4, protected=1, keep=N1)
        self.dq_c_prev, self.phi1_prev, self.phi2_prev, self.F_prev = dq_c, phi1, phi2, F.copy()
        return dq_c
