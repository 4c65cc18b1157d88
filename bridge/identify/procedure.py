"""The steps of ``cotrans identify``, against any :class:`Cell` (the bridge over Zenoh, or a world in lockstep).

Each step says what it will move and by how much (:meth:`Step.plan`), is confirmed by the caller, and
runs on the cell's :meth:`Cell.run`, which sends the commands, records what comes back and stops the
robot (a zero command) on a stale input or a stop of the bridge, raising :class:`CellStopped`.

* ``bandwidth``: each joint alone, a sine of its velocity at each frequency of a sweep (about a
  quarter of a degree of motion at the lowest, less above), the others held at zero; gain and phase
  of the joint's reported velocity against the command sent give its −3 dB bandwidth and delay;
* ``sensor``: a still record, every joint commanded to zero; the wrench's noise floor and drift per axis;
* ``load``: the wrist tilted and turned through a few postures (joints right_j5 and right_j6, tens of
  degrees), the still wrench averaged at each; mass, centre of mass and bias by least squares.

Units: s, Hz, rad, rad/s, N, N·m; joints right_j0 … right_j6.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass
from typing import Protocol

import numpy as np

from bridge.identify import estimators as est
from contract.robot import ACCELERATION_LIMITS, ARM_JOINTS

STEPS: tuple[str, ...] = ("bandwidth", "sensor", "load")
"""The steps, in the order they run."""


class CellStopped(RuntimeError):
    """The cell stopped a step (a stale input, the bridge's stop, the operator): the robot was sent a
    zero command. The message says why and what to do."""


@dataclass
class Record:
    """What came back during one :meth:`Cell.run`, on the cell's clock (s)."""

    joint_t: np.ndarray
    q: np.ndarray
    """n × 7 (rad)."""
    dq: np.ndarray
    """n × 7 (rad/s), as the robot reports it."""
    wrench_t: np.ndarray
    wrench: np.ndarray
    """m × 6 (N, N·m)."""
    command_t: np.ndarray
    command: np.ndarray
    """k × 7 (rad/s): what was sent, when."""


CommandLaw = Callable[[float, "np.ndarray | None"], np.ndarray]
"""The command (rad/s, 7) at time t (s, from the run's start) given the latest joint positions (rad, or None)."""


class Cell(Protocol):
    """What a step needs of the cell."""

    lower: np.ndarray
    """Joint lower limits (rad)."""
    upper: np.ndarray
    """Joint upper limits (rad)."""
    velocity_limit: np.ndarray
    """Joint velocity limits the command may use (rad/s)."""

    def run(self, law: CommandLaw, duration_s: float) -> Record:
        """Command ``law`` for ``duration_s`` and record; raises :class:`CellStopped`."""
        ...

    def tool_rotation(self, q: np.ndarray) -> np.ndarray:
        """The tool frame's orientation in the base frame at joint positions ``q`` (3 × 3)."""
        ...


@dataclass(frozen=True)
class IdentifyOptions:
    """What the steps move and for how long."""

    joints: tuple[int, ...] = tuple(range(7))
    """Joints whose loop is measured (indices 0–6)."""
    frequencies_hz: tuple[float, ...] = (2.0, 3.0, 4.5, 6.0, 8.0, 10.0, 13.0, 17.0, 22.0, 28.0, 35.0, 45.0)
    """The sweep (Hz): up to 45 Hz, below the joint states' Nyquist frequency at 100 Hz."""
    amplitude_rad_s: float = 0.05
    """Velocity amplitude of the sine (rad/s), lowered where the acceleration limit asks."""
    accel_fraction: float = 0.4
    """Share of the joint's acceleration limit (contract.robot) the sine may use: the bridge clamps at half."""
    periods: int = 8
    min_fit_s: float = 0.8
    settle_s: float = 0.3
    noise_s: float = 20.0
    """Length of the still record (s)."""
    tilt_deg: float = 45.0
    """Tilt of the wrist (right_j5) for the load's postures (deg)."""
    turn_deg: float = 90.0
    """Turn of the last joint (right_j6) for the load's postures (deg)."""
    move_speed_rad_s: float = 0.6
    """Peak joint speed of the load's moves (rad/s)."""
    hold_s: float = 1.5
    """Wait after each move before the wrench is averaged (s): the elastic arm's swing dies out."""
    average_s: float = 1.0
    """How long the still wrench is averaged at each posture (s)."""
    limit_margin_rad: float = 0.17
    """A posture must stay this far inside each joint's limits (rad, ≈ 10°)."""


def sine_amplitude(o: IdentifyOptions, joint: int, f: float) -> float:
    """The sweep's velocity amplitude (rad/s) at ``f`` Hz: ``amplitude_rad_s``, or less where its
    acceleration A·2πf would pass ``accel_fraction`` of the joint's limit."""
    return min(o.amplitude_rad_s, o.accel_fraction * ACCELERATION_LIMITS[joint] / (2.0 * math.pi * f))


def bandwidth_plan(o: IdentifyOptions) -> str:
    moves = max(sine_amplitude(o, j, o.frequencies_hz[0]) / (2 * math.pi * o.frequencies_hz[0]) for j in o.joints)
    secs = sum(_sine_durations(o, f)[0] + 0.1 for f in o.frequencies_hz) * len(o.joints)
    return (f"bandwidth: joints {', '.join(ARM_JOINTS[j] for j in o.joints)} one at a time, a velocity sine of "
            f"{o.amplitude_rad_s:g} rad/s at most, {o.frequencies_hz[0]:g}–{o.frequencies_hz[-1]:g} Hz; each joint "
            f"moves ±{math.degrees(moves):.2f}° at most about where it is, the others are held; ≈ {secs:.0f} s")


def _sine_durations(o: IdentifyOptions, f: float) -> tuple[float, float]:
    """(total, fit window) of one frequency (s); both whole periods."""
    period = 1.0 / f
    settle = math.ceil(o.settle_s / period) * period
    fit = max(o.periods, math.ceil(o.min_fit_s / period)) * period
    return settle + fit, fit


def measure_bandwidth(cell: Cell, o: IdentifyOptions, joint: int,
                      progress: Callable[[str], None] = lambda s: None) -> tuple[est.LoopFit, dict]:
    """Sweep one joint; its fit and the raw gains and phases."""
    gains, gain_sd, phases, amps = [], [], [], []
    for i, f in enumerate(o.frequencies_hz):
        amp = sine_amplitude(o, joint, f) * (1.0 if i % 2 == 0 else -1.0)  # alternate: no creep of the angle
        total, fit = _sine_durations(o, f)
        w = 2.0 * math.pi * f

        def law(t: float, q: np.ndarray | None, amp: float = amp, w: float = w, total: float = total) -> np.ndarray:
            cmd = np.zeros(7)
            if t < total:
                cmd[joint] = amp * math.sin(w * t)
            return cmd

        rec = cell.run(law, total + 0.1)
        t0 = rec.command_t[0] if len(rec.command_t) else 0.0
        sel = (rec.joint_t >= t0 + total - fit) & (rec.joint_t <= t0 + total)
        csel = (rec.command_t >= t0 + total - fit) & (rec.command_t <= t0 + total)
        out = est.fit_sine(rec.joint_t[sel] - t0, rec.dq[sel, joint], f)
        sent = est.fit_sine(rec.command_t[csel] - t0, rec.command[csel, joint], f)
        # the command is held between sends: its fundamental is sinc(f·T) of the samples', T/2 late
        period = float(np.median(np.diff(rec.command_t))) if len(rec.command_t) > 2 else 0.0
        hold = np.sinc(f * period)
        gains.append(out.amplitude / (sent.amplitude * hold))
        gain_sd.append(out.amplitude_sd / (sent.amplitude * hold))
        phases.append(out.phase_rad - sent.phase_rad + math.pi * f * period)
        amps.append(abs(amp))
        progress(f"{ARM_JOINTS[joint]} {f:5.1f} Hz: gain {gains[-1]:.3f}, phase {math.degrees(phases[-1]):7.1f}°")
    fitted = est.fit_loop(np.array(o.frequencies_hz), np.array(gains), np.array(phases), np.array(gain_sd))
    raw = {"frequencies_hz": list(o.frequencies_hz), "gain": [float(g) for g in gains],
           "gain_sd": [float(g) for g in gain_sd],
           "phase_deg": [float(math.degrees(p)) for p in np.unwrap(phases)], "amplitude_rad_s": amps}
    return fitted, raw


def aggregate_bandwidth(fits: Sequence[est.LoopFit]) -> float:
    """The robot controller's bandwidth f_RC (Hz) from its joints': their upper quartile (a joint above
    the sweep counts at the sweep's top). The paper's f_RC is the bandwidth the manufacturer designed
    the controller for; a joint's own loop measures below it where its friction lowers the gain of the
    sweep's small motion or its spring and rotor add a lag (the wrist's most), and the median of seven
    joints is pulled down by those: on the emulator's 15 Hz servo the joints measured 5–29 Hz, their
    median 11 Hz, the upper quartile 14 Hz."""
    return float(np.percentile([f.bandwidth_hz for f in fits], 75))


def sensor_plan(o: IdentifyOptions) -> str:
    return f"sensor: nothing moves; every joint is commanded to zero for {o.noise_s:g} s; keep off the tool"


def measure_sensor(cell: Cell, o: IdentifyOptions) -> est.NoiseFit:
    rec = cell.run(lambda t, q: np.zeros(7), o.noise_s)
    return est.fit_noise(rec.wrench_t, rec.wrench)


def load_postures(q0: np.ndarray, cell: Cell, o: IdentifyOptions) -> list[np.ndarray]:
    """The load step's postures from ``q0``: level, tilted (right_j5 ± tilt) and turned (right_j6 by turn),
    each sign chosen to stay ``limit_margin_rad`` inside the limits; then back to ``q0``. Raises
    :class:`CellStopped` when no sign fits."""
    tilt, turn = math.radians(o.tilt_deg), math.radians(o.turn_deg)

    def signed(j: int, base: float, delta: float) -> float:
        for s in (1.0, -1.0):
            v = base + s * delta
            if cell.lower[j] + o.limit_margin_rad <= v <= cell.upper[j] - o.limit_margin_rad:
                return v
        raise CellStopped(f"{ARM_JOINTS[j]} at {math.degrees(base):.0f}° has no room for ±{math.degrees(delta):.0f}° "
                          "inside its limits: move the arm nearer the middle of that joint's range and run again")

    a5, b5 = signed(5, q0[5], tilt), None
    b5 = 2 * q0[5] - a5 if cell.lower[5] + o.limit_margin_rad <= 2 * q0[5] - a5 <= cell.upper[5] - o.limit_margin_rad \
        else q0[5]
    t6 = signed(6, q0[6], turn)
    pairs = [(q0[5], q0[6]), (a5, q0[6]), (a5, t6), (b5, t6), (b5, q0[6]), (q0[5], q0[6])]
    out = []
    for j5, j6 in pairs:
        q = np.array(q0, float)
        q[5], q[6] = j5, j6
        out.append(q)
    return out


def load_plan(o: IdentifyOptions) -> str:
    return (f"load: the wrist tilts (right_j5 ±{o.tilt_deg:g}°) and turns (right_j6 {o.turn_deg:g}°) through 6 "
            f"postures at ≤ {o.move_speed_rad_s:g} rad/s and comes back; the other joints hold. Nothing may touch "
            "the tool, and the tool must be clear of everything over that turn")


def move_law(q_from: np.ndarray, q_to: np.ndarray, duration_s: float, gain: float = 4.0) -> CommandLaw:
    """A minimum-jerk move from ``q_from`` to ``q_to`` in ``duration_s`` (rad, s), with a proportional
    correction on the measured angle (``gain`` 1/s), then a hold at ``q_to``."""
    d = np.asarray(q_to, float) - np.asarray(q_from, float)

    def law(t: float, q: np.ndarray | None) -> np.ndarray:
        s = min(max(t / duration_s, 0.0), 1.0)
        pos = q_from + d * (10 * s**3 - 15 * s**4 + 6 * s**5)
        vel = d * (30 * s**2 - 60 * s**3 + 30 * s**4) / duration_s
        return vel if q is None else vel + gain * (pos - q)

    return law


def measure_load(cell: Cell, o: IdentifyOptions, q0: np.ndarray,
                 progress: Callable[[str], None] = lambda s: None) -> tuple[est.LoadFit, list[dict]]:
    """Visit :func:`load_postures`; the load fit (with a drifting bias) and each posture's record."""
    postures = load_postures(q0, cell, o)
    q_now = np.array(q0, float)
    grav, wrenches, times, rows = [], [], [], []
    clock = 0.0
    for i, target in enumerate(postures):
        span = float(np.max(np.abs(target - q_now)))
        duration = max(0.5, 1.875 * span / o.move_speed_rad_s)  # a minimum-jerk move peaks at 1.875 × the mean
        rec = cell.run(move_law(q_now, target, duration), duration + o.hold_s + o.average_s)
        t_end = rec.wrench_t[-1]
        sel = rec.wrench_t >= t_end - o.average_s
        jsel = rec.joint_t >= t_end - o.average_s
        q_mean = rec.q[jsel].mean(axis=0)
        w_mean = rec.wrench[sel].mean(axis=0)
        clock += duration + o.hold_s + o.average_s
        g = est.gravity_in_tool(cell.tool_rotation(q_mean))
        grav.append(g)
        wrenches.append(w_mean)
        times.append(clock)
        rows.append({"q_rad": [float(x) for x in q_mean], "gravity_tool_m_s2": [float(x) for x in g],
                     "wrench": [float(x) for x in w_mean], "t_s": clock})
        progress(f"posture {i + 1}/{len(postures)}: j5 {math.degrees(q_mean[5]):7.1f}°, j6 {math.degrees(q_mean[6]):7.1f}°, "
                 f"F [{w_mean[0]:6.2f} {w_mean[1]:6.2f} {w_mean[2]:6.2f}] N")
        q_now = target
    fit = est.fit_load(np.array(grav), np.array(wrenches), np.array(times))
    return fit, rows


def run_identify(cell: Cell, o: IdentifyOptions, only: Sequence[str] = STEPS,
                 confirm: Callable[[str], bool] = lambda plan: True,
                 progress: Callable[[str], None] = lambda s: None) -> dict:
    """Run the steps of ``only`` in order, each after ``confirm(plan)`` (a step refused is skipped);
    returns the results as JSON-ready dicts under ``velocity_loop``, ``sensor`` and ``load``.
    Raises :class:`CellStopped` (the robot was sent a zero command)."""
    unknown = [s for s in only if s not in STEPS]
    if unknown:
        raise ValueError(f"unknown step {unknown[0]!r}: choose from {', '.join(STEPS)}")
    out: dict = {}
    if "bandwidth" in only and confirm(bandwidth_plan(o)):
        fits, joints, unfit = [], {}, {}
        for j in o.joints:
            try:
                fit, raw = measure_bandwidth(cell, o, j, progress)
            except est.EstimationError as exc:  # e.g. a joint held by its static friction at the sweep's small motion
                unfit[ARM_JOINTS[j]] = str(exc)
                progress(f"{ARM_JOINTS[j]}: not measured ({exc})")
                continue
            fits.append(fit)
            joints[ARM_JOINTS[j]] = {**asdict(fit), **raw}
            progress(f"{ARM_JOINTS[j]}: {'≥ ' if fit.above_sweep else ''}{fit.bandwidth_hz:.1f} Hz "
                     f"± {fit.bandwidth_sd_hz:.1f}, delay {1e3 * fit.delay_s:.1f} ms")
        if 2 * len(fits) < len(o.joints):
            raise est.EstimationError(
                f"only {len(fits)} of {len(o.joints)} joints followed the sweep ({'; '.join(unfit.values())}): is "
                "the robot enabled and the command reaching it? A joint its friction holds can be left out with --joints")
        out["velocity_loop"] = {"f_rc_hz": aggregate_bandwidth(fits), "joints": joints, "not_measured": unfit,
                                "method": "velocity sine sweep per joint through the bridge; gain of the reported "
                                          "velocity over the command, -3 dB by log interpolation; f_rc = the upper "
                                          "quartile over the joints that followed (not_measured: the others, and why)"}
    if "sensor" in only and confirm(sensor_plan(o)):
        progress(f"recording the still wrench for {o.noise_s:g} s")
        out["sensor"] = {**asdict(measure_sensor(cell, o)),
                         "method": "still record, every joint commanded to zero; noise = sd about a fitted line, "
                                   "white_noise = its flat spectral part, drift = the line's slope"}
    if "load" in only and confirm(load_plan(o)):
        q0 = cell.run(lambda t, q: np.zeros(7), 0.3).q[-1]
        fit, rows = measure_load(cell, o, q0, progress)
        out["load"] = {**asdict(fit), "postures_recorded": rows,
                       "method": "mean still wrench at 6 wrist postures; least squares F = m g + b_F, "
                                 "T = c x (m g) + b_T with a linearly drifting bias (ft_calib's model)"}
    return out
