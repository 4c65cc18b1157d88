"""The safety layer's words and its clamp for a command stream.

The controller's own safety layer is part of its law (:mod:`controller.law.limits`: the limits,
the engaged tick's ordered admission, the stop ramp; :mod:`controller.law.tick`: the input checks
and the latched stops). This module holds what others need of it:

* :class:`StopReason`: a protective stop in words, as the controller reports it;
* :class:`CommandClamp`: the same limits on a stream of velocity commands, for the bridge's last
  clamp before the robot (velocity, acceleration over the time since the last send, braking room
  before the position limits, tool speed), and the same stop ramp. It runs the law's compiled
  :func:`controller.law.limits.clamp` and :func:`controller.law.limits.ramp_down`;
* :class:`ToolJacobian`: the tool's linear Jacobian the tool-speed clamp needs, by the law's
  compiled kinematics (1 µs where Pinocchio's path takes 20).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from contract.limits import SafetyLimits
from controller.law.kinematics import linear_jacobian
from controller.law.limits import A_MAX, V_MAX, clamp, limits_array, ramp_down
from controller.law.model import pack_chain
from controller.law.records import MODEL, NQ, WORK
from controller.robot_model import SawyerModel


@dataclass(frozen=True)
class StopReason:
    """Why a protective stop happened: a short code for programs and a sentence for people."""

    code: str
    detail: str

    def __str__(self) -> str:
        return f"{self.code}: {self.detail}"


class CommandClamp:
    """The safety layer's limits on a stream of joint velocity commands.

    Args:
        limits: the safety limits (``speed_ratio`` scales the joints' limits; ``tool_speed_max_mps``).
        velocity_limit: the joints' velocity limits (rad/s), shape (7,).
        acceleration_limit: the joints' acceleration limits (rad/s²), shape (7,).
        lower, upper: the joints' position limits (rad), shape (7,).
        ts: the time between commands the acceleration clamp assumes (s); see :meth:`set_period`.
    """

    def __init__(self, limits: SafetyLimits, velocity_limit: np.ndarray, acceleration_limit: np.ndarray,
                 lower: np.ndarray, upper: np.ndarray, ts: float) -> None:
        ratio = limits.speed_ratio
        self._lim = limits_array(np.asarray(velocity_limit, dtype=float) * ratio,
                                 np.asarray(acceleration_limit, dtype=float) * ratio,
                                 np.asarray(lower, dtype=float), np.asarray(upper, dtype=float))
        self.tool_speed_max = float(limits.tool_speed_max_mps)
        self.ts = ts
        self._scratch = np.zeros((5, NQ))
        # compile now (or load Numba's cache), not on the first command to the robot
        self.limit(np.zeros(NQ), np.zeros(NQ), (self._lim[2] + self._lim[3]) / 2.0, np.zeros((3, NQ)))
        self.stop_step(np.zeros(NQ))

    @property
    def v_max(self) -> np.ndarray:
        """The velocity limits a command keeps (rad/s, the speed ratio applied)."""
        return self._lim[V_MAX].copy()

    @property
    def a_max(self) -> np.ndarray:
        """The acceleration limits a command keeps (rad/s², the speed ratio applied)."""
        return self._lim[A_MAX].copy()

    def set_period(self, ts: float) -> None:
        """Change the time between commands (s) the acceleration clamp assumes; for a caller whose
        commands are not periodic (the bridge forwards each one as it arrives)."""
        self.ts = ts

    def limit(self, dq_prev: np.ndarray, dq_wanted: np.ndarray, q: np.ndarray, J_lin: np.ndarray) -> np.ndarray:
        """The command to send (rad/s): ``dq_wanted`` as far as the limits allow after ``dq_prev``
        (rad/s, sent one period ago), at joint positions ``q`` (rad), with the tool's linear
        Jacobian ``J_lin`` (3, 7) at q. A non-finite wish gets the stop ramp from ``dq_prev``."""
        prev = np.ascontiguousarray(dq_prev, dtype=float)
        qdd = (np.asarray(dq_wanted, dtype=float) - prev) / self.ts
        out = np.empty(NQ)
        x, lo, hi, up, down = self._scratch
        clamp(self._lim, float(self.ts), self.tool_speed_max, np.ascontiguousarray(J_lin, dtype=float), prev, qdd,
              np.ascontiguousarray(q, dtype=float), out, x, lo, hi, up, down)
        return out

    def stop_step(self, dq_prev: np.ndarray) -> np.ndarray:
        """One tick of a protective stop: toward zero along the current direction, within the limits."""
        out = np.empty(NQ)
        ramp_down(self._lim, float(self.ts), np.ascontiguousarray(dq_prev, dtype=float), out)
        return out


class ToolJacobian:
    """The tool's linear Jacobian (3 × 7, m/rad, base frame) at joint positions q (rad), for
    :meth:`CommandClamp.limit`: the law's compiled kinematics on ``model``'s chain and tool frame."""

    def __init__(self, model: SawyerModel) -> None:
        self._M = np.zeros(1, dtype=MODEL)
        pack_chain(self._M[0], model)
        self._work = np.zeros(1, dtype=WORK)
        self(np.zeros(NQ))  # compile now (or load Numba's cache), not on the first command

    def __call__(self, q: np.ndarray) -> np.ndarray:
        """A new (3, 7) array: the Jacobian at ``q``."""
        out = np.empty((3, NQ))
        linear_jacobian(self._M, self._work, np.ascontiguousarray(q, dtype=float), out)
        return out

