"""The joint velocity the law takes, estimated from the joint-state samples (the tick's step 0).

Two steps, each switched by the profile:

1. **From the positions** (``ControllerConfig.velocity_source = "position"``, :func:`differenced`):
   each sample's positions are differenced against the previous sample's over their header stamps,
   because the robot's own differentiated velocity carries noise that level 3 chases. The reported
   velocity stands in for the first sample, after a gap over :data:`MAX_SAMPLE_GAP_NS`, and where
   the stamps give no interval; a sample within :data:`MIN_SAMPLE_GAP_NS` of the last (a sender's
   burst after a stall) keeps the last velocity, and the next difference spans the longer interval.
2. **Low-passed around the command** (``velocity_filter_hz``, :func:`filtered`): q̇ = the last
   command plus the low-passed deviation of the measured velocity from it, so the command's own
   steps pass at once and only the plant's deviation is smoothed. A tick without a new sample (one
   lost or late) keeps the deviation as it was: the old sample against the new command would read
   the command's own change as the robot lagging it, and the levels would correct a lag that is
   not there, once more each tick until a sample comes.

Non-finite samples pass unchanged (the input checks stop on them) and enter neither step's memory.
The estimate goes to ``work.v_est``, its memory is in the state record. Units: rad, rad/s, ns.
"""

from __future__ import annotations

import math

from controller.law.jit import jit
from controller.law.records import NQ

MAX_SAMPLE_GAP_NS = 100_000_000
"""Positions further apart than this (0.1 s: ten missed samples at 100 Hz) are not differenced."""

MIN_SAMPLE_GAP_NS = 4_000_000
"""A sample closer than this to the last differenced one keeps the last velocity (see the module doc)."""


@jit
def differenced(state, work, q, dq, sample_ns):
    """The joint velocity from this position sample (q, stamped ``sample_ns``) and the last one into
    ``work.v_est``; the reported ``dq`` where the stamps give no interval."""
    finite = True
    for i in range(NQ):
        finite = finite and math.isfinite(q[i]) and math.isfinite(dq[i])
    if not finite:
        state.has_last = False
        for i in range(NQ):
            work.v_est[i] = dq[i]  # for the input checks to report
        return
    if state.has_last:
        gap = sample_ns - state.last_ns
        same = gap == 0
        for i in range(NQ):
            same = same and q[i] == state.last_q[i]
        if same or 0 < gap < MIN_SAMPLE_GAP_NS:  # the sample the last tick used, or one of a burst
            for i in range(NQ):
                work.v_est[i] = state.last_v[i]
            return
        between = MIN_SAMPLE_GAP_NS <= gap <= MAX_SAMPLE_GAP_NS
        for i in range(NQ):
            work.v_est[i] = (q[i] - state.last_q[i]) / (gap * 1e-9) if between else dq[i]
    else:
        for i in range(NQ):
            work.v_est[i] = dq[i]
    for i in range(NQ):
        state.last_q[i] = q[i]
        state.last_v[i] = work.v_est[i]
    state.last_ns = sample_ns
    state.has_last = True


@jit
def filtered(model, state, work, q, sample_ns):
    """``work.v_est`` ← the last command plus the low-passed deviation of ``work.v_est`` from it, the
    deviation taken in only from a sample (q, stamped ``sample_ns``) it has not taken in before (the
    same stamp with the same positions is the same sample); a non-finite estimate stays as it is,
    without entering the filter."""
    for i in range(NQ):
        if not math.isfinite(work.v_est[i]):
            return
    seen = state.has_deviation and sample_ns == state.deviation_ns
    for i in range(NQ):
        seen = seen and q[i] == state.deviation_q[i]
    if seen:  # no new sample: the deviation holds
        for i in range(NQ):
            work.v_est[i] = state.dq_cmd[i] + state.deviation[i]
        return
    for i in range(NQ):
        deviation = work.v_est[i] - state.dq_cmd[i]
        if state.has_deviation:  # the first reading is taken as it is
            deviation = state.deviation[i] + model.velocity_alpha * (deviation - state.deviation[i])
        state.deviation[i] = deviation
        work.v_est[i] = state.dq_cmd[i] + deviation
    state.has_deviation = True
    state.deviation_ns = sample_ns
    for i in range(NQ):
        state.deviation_q[i] = q[i]


@jit
def estimate(model, state, work, q, dq, sample_ns, difference, filter_):
    """Step 0 into ``work.v_est``: ``dq`` (rad/s), differenced from the positions q (stamped
    ``sample_ns``) first when ``difference`` and the profile asks for it, then filtered when
    ``filter_`` and the profile asks for it."""
    if difference and model.from_positions:
        differenced(state, work, q, dq, sample_ns)
    else:
        for i in range(NQ):
            work.v_est[i] = dq[i]
    if filter_ and model.velocity_alpha != 1.0:
        filtered(model, state, work, q, sample_ns)


@jit
def velocity_estimate(model_rec, state_rec, work_rec, q, dq, sample_ns, difference, filter_):
    """:func:`estimate` over the records (one-element arrays), for a caller that needs a step of it
    apart from the tick (the tool-load compensation takes the differenced velocity before the
    filter); the estimate is left in ``work_rec.v_est``."""
    estimate(model_rec[0], state_rec[0], work_rec[0], q, dq, sample_ns, difference, filter_)
