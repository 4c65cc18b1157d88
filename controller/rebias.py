"""The sensor's bias between grasps: the controller's own re-bias while nobody holds the handle.

The box is biased at start and after pre-positioning (the ``ft/bias`` query). Between grasps its bias
drifts (a random walk: the Gamma by tenths of a newton in ten minutes), and level 2 cannot tell a
drift past F_l,0 from a hand. With the tool's load taken out (:mod:`controller.tool_load`), the wrench
with no hand on the tool is the drift plus the sensor's noise. :class:`BiasTracker` finds such
windows and takes their mean as its offset, which it subtracts from every wrench before the law.

A window (``rebias.window_s``, whole and consecutive) finds the hand off when

1. the tool rests: every joint slower than ``rest_joint_speed_rad_s`` through the window;
2. the wrench is steady: each axis's standard deviation at most ``spread_factor`` × the sensor's noise;
3. with a hand-on signal named (``operator.hand_on_signal``): it said "off" through the window;
   without one: the window's mean is within ``max_step_n`` / ``max_step_nm`` of the offset, and the
   new offset within ``max_offset_n`` / ``max_offset_nm`` of the box's own bias.

Why a light, steady grasp at rest is not taken for bias (without a hand-on signal):

* a hand trembles: 0.03 N RMS per axis at rest and more as it pushes (reference §4), over twice the
  Gamma's 0.0125 N, so test 2 refuses it;
* should a hand ever pass test 2, test 3 keeps what it can take away under ``max_step_n``, which the
  profile keeps under F_l,0 (:class:`controller.config.ControllerConfig` refuses otherwise): a force
  farther from the offset is refused whole, not clipped, and a force the offset has taken is not
  taken again (the next window's mean is the offset itself). The person still feels every push above
  F_l,0 + ``max_step_n``, and on letting go the tool reads at most ``max_step_n`` the other way, under
  F_l,0, so it does not move by itself; the next hand-off window takes that back;
* a force that creeps up while the tool rests would be taken step by step; ``max_offset_n`` caps the
  sum, and past it the tracker says so (``refused``) and stops re-biasing until the box is biased again.

With a hand-on signal (the cuff, like an enabling device) saying "off" through the window, tests 1
and 3's first half are all: the signal says no hand is there, so the offset may go wherever the
window's mean is, however far, and a drift that walks within the window (the × 30 cells' 9 N per
10 min walks 0.37 N per axis in a second) is taken as it stands rather than refused as unsteady.

Units: N, N·m, rad/s, s; the tool frame, as the wrench.
"""

from __future__ import annotations

import math

import numpy as np

from controller.config import RebiasConfig


class BiasTracker:
    """The offset the box's bias has drifted by since its last bias, found in hand-off windows.

    Args:
        config: the ``[rebias]`` settings.
        ts_s: the control period (s): a window is ``round(window_s / ts_s)`` ticks.
    """

    def __init__(self, config: RebiasConfig, ts_s: float) -> None:
        self.config = config
        self.enabled = bool(config.enabled)
        self._n = max(2, int(round(config.window_s / ts_s)))
        self._window = np.zeros((self._n, 6))
        self._limit = np.concatenate([np.asarray(config.noise_n, dtype=float),
                                      np.asarray(config.noise_nm, dtype=float)]) * config.spread_factor
        self.offset = np.zeros(6)
        """The offset taken out of the wrench (N, N·m, tool frame)."""
        self.count = 0
        """Re-biases since the tracker was built."""
        self.refused = ""
        """Why the last full window was not taken (empty when it was, or before the first)."""
        self._filled = 0
        self._all_off = False  # the signal said "off" through the window so far

    def sensor_biased(self) -> None:
        """The box was just biased: its bias is the true one again, so the offset is zero."""
        self.offset = np.zeros(6)  # a new array: a status may hold the old one
        self._filled = 0
        self.refused = ""

    def operator_wrench(self, wrench: np.ndarray, dq: np.ndarray, hand_on: bool | None) -> np.ndarray:
        """The wrench with the offset taken out (N, N·m), after adding this tick to the window.

        Args:
            wrench: the wrench with the tool's load taken out (tool frame, N and N·m).
            dq: the joint velocities of this tick (rad/s).
            hand_on: the hand-on signal (True: a hand is on; False: off; None: no signal named, or
                none fresh: the bounds of "without a signal" apply).
        """
        if not self.enabled:
            return wrench
        w = np.asarray(wrench, dtype=float)
        moving = not (float(np.max(np.abs(dq))) <= self.config.rest_joint_speed_rad_s)  # NaN counts as moving
        if moving or hand_on or not math.isfinite(float(w.sum())):
            self._filled = 0  # the window must be whole and consecutive
        else:
            self._all_off = (self._all_off or self._filled == 0) and hand_on is False
            self._window[self._filled] = w
            self._filled += 1
            if self._filled == self._n:
                self._filled = 0
                self._consider(self._all_off)
        return w - self.offset

    def _consider(self, signal_says_off: bool) -> None:
        """Take the full window's mean as the offset if the tests of the module's docstring pass."""
        c = self.config
        spread = self._window.std(axis=0)
        if not signal_says_off and np.any(spread > self._limit):
            worst = int(np.argmax(spread / self._limit))
            self.refused = (f"not steady: axis {'xyz'[worst % 3]} {'force' if worst < 3 else 'torque'} spread "
                            f"{spread[worst]:.3g} > {self._limit[worst]:.3g}")
            return
        mean = self._window.mean(axis=0)
        if not signal_says_off:
            step = mean - self.offset
            step_f, step_t = float(np.linalg.norm(step[:3])), float(np.linalg.norm(step[3:]))
            if step_f > c.max_step_n or step_t > c.max_step_nm:
                self.refused = (f"too far from the offset for a drift: {step_f:.3g} N, {step_t:.3g} N·m "
                                f"(at most {c.max_step_n:g} N, {c.max_step_nm:g} N·m)")
                return
            off_f, off_t = float(np.linalg.norm(mean[:3])), float(np.linalg.norm(mean[3:]))
            if off_f > c.max_offset_n or off_t > c.max_offset_nm:
                self.refused = (f"the offset would pass its cap ({off_f:.3g} N, {off_t:.3g} N·m; at most "
                                f"{c.max_offset_n:g} N, {c.max_offset_nm:g} N·m): bias the sensor with no hand on it")
                return
        self.offset = mean
        self.count += 1
        self.refused = ""

    def as_dict(self) -> dict[str, object]:
        """The status's ``rebias`` table: enabled, count, the offset (N, N·m) and why the last window was refused."""
        return {"enabled": self.enabled, "count": self.count, "offset": [float(x) for x in self.offset],
                "refused": self.refused}
