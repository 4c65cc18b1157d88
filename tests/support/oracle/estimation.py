"""Test oracle (the numpy statement of :mod:`controller.law.estimation`): the joint velocity the law
takes, estimated from the joint-state samples.

Two steps, each switched by the profile:

1. **From the positions** (``ControllerConfig.velocity_source = "position"``): each sample's positions
   are differenced against the previous sample's over their header stamps, because the robot's own
   differentiated velocity carries noise that level 3 chases. The reported velocity stands in for the
   first sample, after a gap over :data:`MAX_SAMPLE_GAP_NS`, and where the stamps give no interval; a
   sample within :data:`MIN_SAMPLE_GAP_NS` of the last (a sender's burst after a stall) keeps the last
   velocity, and the next difference spans the longer interval.
2. **Low-passed around the command** (``velocity_filter_hz``): q̇ = the last command plus the
   low-passed deviation of the measured velocity from it, so the command's own steps pass at once
   and only the plant's deviation is smoothed.

Non-finite samples pass unchanged (the law's input checks stop on them) and enter neither step's
memory. Units: rad, rad/s, ns.
"""

from __future__ import annotations

import math

import numpy as np

from controller.config import ControllerConfig
from controller.errors import InputError

MAX_SAMPLE_GAP_NS = 100_000_000
"""Positions further apart than this (0.1 s: ten missed samples at 100 Hz) are not differenced."""

MIN_SAMPLE_GAP_NS = 4_000_000
"""A sample closer than this to the last differenced one keeps the last velocity (see the module doc)."""


class VelocityEstimate:
    """q̇ for the law from the joint-state samples, per ``config.velocity_source`` and
    ``config.velocity_filter_hz``; state: the last differenced sample and the filter's deviation.

    Args:
        config: the controller's profile (its period, velocity source and filter cut-off).
    """

    def __init__(self, config: ControllerConfig) -> None:
        self.from_positions = config.velocity_source == "position"
        fv = config.velocity_filter_hz
        self.alpha = 1.0 if fv == 0.0 else 1.0 - math.exp(-2.0 * math.pi * fv * config.ts_s)
        """The filter's step per tick (1: no filter)."""
        self.reset()

    def reset(self) -> None:
        """Forget the last sample and the filter's state."""
        self.last_sample: tuple[np.ndarray, int, np.ndarray] | None = None
        """(q in rad, its stamp in ns, its velocity in rad/s) of the last differenced sample."""
        self.deviation: np.ndarray | None = None
        """The low-passed deviation of the measured velocity from the command (rad/s)."""
        self.deviation_sample: tuple[int, np.ndarray] | None = None
        """The sample the deviation last took in: its stamp (ns) and q (rad)."""

    def velocity(self, q: np.ndarray, dq: np.ndarray, sample_ns: int, sent: np.ndarray) -> np.ndarray:
        """This tick's q̇ (rad/s) from the sample (q, the reported dq, its stamp) and the last command
        ``sent`` (rad/s); updates the state."""
        if self.from_positions:
            dq = self.differenced(q, dq, sample_ns)
        if self.alpha != 1.0:
            dq = self.filtered(dq, sent, q, sample_ns)
        return dq

    def differenced(self, q: np.ndarray, dq: np.ndarray, sample_ns: int) -> np.ndarray:
        """The joint velocity (rad/s) from this position sample and the last one, over their stamps; the
        reported ``dq`` where the stamps give no interval."""
        if not (np.isfinite(q).all() and np.isfinite(dq).all()):
            self.last_sample = None
            return dq  # for the input checks to report
        last = self.last_sample
        velocity = dq
        if last is not None:
            gap = sample_ns - last[1]
            if (gap == 0 and np.array_equal(q, last[0])) or 0 < gap < MIN_SAMPLE_GAP_NS:
                return last[2]  # the sample the last tick used, or one of a burst
            if MIN_SAMPLE_GAP_NS <= gap <= MAX_SAMPLE_GAP_NS:
                velocity = (q - last[0]) / (gap * 1e-9)
        self.last_sample = (q.copy(), sample_ns, velocity)
        return velocity

    def filtered(self, dq: np.ndarray, sent: np.ndarray, q: np.ndarray, sample_ns: int) -> np.ndarray:
        """The last command ``sent`` plus the low-passed deviation of ``dq`` from it (rad/s), taken in
        only from a sample (q, stamped ``sample_ns``) not taken in before; a non-finite ``dq`` as it
        is, without entering the filter."""
        if not np.isfinite(dq).all():
            return dq
        last = self.deviation_sample
        if self.deviation is not None and last is not None and last[0] == sample_ns and np.array_equal(last[1], q):
            return sent + self.deviation  # no new sample: the deviation holds
        self.deviation, self.deviation_sample = self._deviation(dq, sent), (sample_ns, q.copy())
        return sent + self.deviation

    def _deviation(self, dq: np.ndarray, sent: np.ndarray) -> np.ndarray:
        deviation = dq - sent
        if self.deviation is None:
            return deviation  # the first reading is taken as it is
        return self.deviation + self.alpha * (deviation - self.deviation)


def estimate(inputs, n: int, velocity: VelocityEstimate, tool_load, sent: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """A tick's step 0: (q̇ for the law in rad/s, the operator's wrench in the tool frame) from the
    inputs (a ``controller.core.TickInputs``), the estimator's state, the tool-load compensation
    (``controller.tool_load.ToolLoad``) and the last command ``sent`` (rad/s).

    Raises:
        InputError: q, dq or the wrench has the wrong shape.
    """
    q, dq, wrench = inputs.q, inputs.dq, inputs.wrench
    if q.shape != (n,) or dq.shape != (n,) or wrench.shape != (6,):
        raise InputError(f"tick needs q and dq of shape ({n},) and a wrench of shape (6,), "
                         f"got {q.shape}, {dq.shape}, {wrench.shape}")
    sample_ns = inputs.joint_stamp_ns if inputs.joint_sample_ns is None else inputs.joint_sample_ns
    if velocity.from_positions:
        dq = velocity.differenced(q, dq, sample_ns)
    if tool_load.enabled:  # on the velocity of the samples, before the filter around the command
        wrench = tool_load.operator_wrench(q, dq, wrench, sample_ns)
    if velocity.alpha != 1.0:
        dq = velocity.filtered(dq, sent, q, sample_ns)
    return dq, wrench
