"""The estimators of ``cotrans identify``: pure functions of recorded samples (numpy only).

* a joint's velocity loop: gain and phase of a sine by least squares, the −3 dB bandwidth where the
  gain (the joint's velocity over the command: a velocity loop's is 1 at rest) first falls below 1/√2, and the delay from the
  phase left over once a first-order lag of that bandwidth is taken out;
* the sensor: per-axis noise (the standard deviation about a straight line) and drift (the line's slope);
* the tool's load: mass, centre of mass and the sensor's bias by linear least squares over several
  still postures, F = m·g_s + b_F and T = c × (m·g_s) + b_T with g_s gravity in the sensor's frame
  (what ROS's ``ft_calib`` solves), optionally with a bias that drifts linearly in time.

Units: s, Hz, rad, rad/s, N, N·m, kg, m; the wrench [Fx Fy Fz Tx Ty Tz] in the tool frame.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


class EstimationError(ValueError):
    """The samples cannot give the figure asked for (too few, or degenerate); the message says what is missing."""


HALF_POWER = 1.0 / math.sqrt(2.0)
"""The −3 dB gain."""


@dataclass(frozen=True)
class SineFit:
    """One frequency's response: y ≈ amplitude·sin(2πf·t + phase) + offset + trend·t."""

    amplitude: float
    phase_rad: float
    offset: float
    residual_rms: float
    amplitude_sd: float
    """Standard error of the amplitude (same unit), from the residual."""


def fit_sine(t: np.ndarray, y: np.ndarray, frequency_hz: float) -> SineFit:
    """Least-squares sine of ``frequency_hz`` through samples ``y`` taken at times ``t`` (s, any spacing),
    with an offset and a linear trend (a velocity loop's slow creep) taken out."""
    t, y = np.asarray(t, float), np.asarray(y, float)
    if len(t) < 8 or len(t) != len(y):
        raise EstimationError(f"a sine fit needs at least 8 samples with their times, got {len(t)} and {len(y)}")
    arg = 2.0 * math.pi * frequency_hz * t
    basis = np.column_stack([np.sin(arg), np.cos(arg), np.ones_like(t), t - t.mean()])
    coef, *_ = np.linalg.lstsq(basis, y, rcond=None)
    resid = y - basis @ coef
    dof = max(1, len(t) - 4)
    rms = float(math.sqrt(float(resid @ resid) / dof))
    a, b = float(coef[0]), float(coef[1])
    return SineFit(math.hypot(a, b), math.atan2(b, a), float(coef[2]), rms, rms * math.sqrt(2.0 / len(t)))


def crossing_hz(frequencies_hz: np.ndarray, gain: np.ndarray, level: float = HALF_POWER) -> float:
    """The first frequency where ``gain`` falls below ``level``, log-interpolated between the sweep's
    points; NaN if it never does."""
    f, g = np.asarray(frequencies_hz, float), np.asarray(gain, float)
    for i in range(1, len(f)):
        if g[i] < level <= g[i - 1]:
            a = (g[i - 1] - level) / (g[i - 1] - g[i])
            return float(math.exp(math.log(f[i - 1]) + a * (math.log(f[i]) - math.log(f[i - 1]))))
    return math.nan


@dataclass(frozen=True)
class LoopFit:
    """A joint's velocity loop from a sine sweep."""

    bandwidth_hz: float
    """−3 dB frequency (Hz); when the gain never fell that low, the sweep's top frequency (see ``above_sweep``)."""
    above_sweep: bool
    """The gain stayed above −3 dB over the whole sweep: the bandwidth is at least ``bandwidth_hz``."""
    delay_s: float
    """Pure delay (s), command sent → joint state: the phase beyond a first-order lag of the bandwidth,
    over the frequencies below it (NaN when none)."""
    low_frequency_gain: float
    """Gain at the lowest frequency (a velocity loop's is ≈ 1; friction on a small motion lowers it)."""
    peak_gain: float
    """Largest gain (a resonance or overshoot shows > 1)."""
    bandwidth_sd_hz: float
    """Standard error of the bandwidth (Hz) from the gains' errors at the crossing (0 above the sweep)."""


def fit_loop(frequencies_hz: np.ndarray, gain: np.ndarray, phase_rad: np.ndarray,
             gain_sd: np.ndarray | None = None) -> LoopFit:
    """Bandwidth and delay from each frequency's gain (output amplitude over the input's) and phase
    (output minus input, rad). Frequencies ascending."""
    f = np.asarray(frequencies_hz, float)
    g = np.asarray(gain, float)
    if len(f) < 3 or np.any(np.diff(f) <= 0) or len(g) != len(f):
        raise EstimationError(f"a loop fit needs at least 3 ascending frequencies with a gain each, got {f.tolist()}")
    if not g[0] > 0.1:
        raise EstimationError(f"the joint hardly followed the sweep's lowest frequency (gain {g[0]:.3f}): is the "
                              "robot enabled, and the command reaching it?")
    rel = g
    bw = crossing_hz(f, rel)
    above = not math.isfinite(bw)
    if above:
        bw = float(f[-1])
    sd = 0.0
    if gain_sd is not None and not above:
        i = int(np.nonzero(rel < HALF_POWER)[0][0])
        slope = (math.log(rel[i - 1]) - math.log(rel[i])) / (math.log(f[i]) - math.log(f[i - 1]))
        rel_sd = float(np.asarray(gain_sd, float)[i])
        sd = bw * rel_sd / (HALF_POWER * max(slope, 1e-3))
    phase = np.unwrap(np.asarray(phase_rad, float))
    below = f <= bw
    lag = phase[below] + np.arctan(f[below] / bw)
    delays = -lag / (2.0 * math.pi * f[below])
    delay = float(np.median(delays)) if len(delays) else math.nan
    return LoopFit(float(bw), above, delay, float(g[0]), float(rel.max()), float(sd))


@dataclass(frozen=True)
class NoiseFit:
    """A still record of the wrench, per axis [Fx Fy Fz Tx Ty Tz]."""

    mean: tuple[float, ...]
    noise: tuple[float, ...]
    """Standard deviation about the fitted line (N, N·m): the noise floor of what was recorded."""
    drift_per_10min: tuple[float, ...]
    """The line's slope times 600 s (N, N·m per 10 min): the drift over the record, extrapolated."""
    drift_sd_per_10min: tuple[float, ...]
    """Standard error of that slope, times 600 s."""
    white_noise: tuple[float, ...]
    """The noise's flat part (N, N·m): its spectral density over the record's upper band (from a tenth of the
    Nyquist frequency up), over the whole band; what the sensor adds, without the arm's slow sway."""
    duration_s: float
    samples: int


def fit_noise(t: np.ndarray, wrench: np.ndarray) -> NoiseFit:
    """Noise and drift of each axis from samples ``wrench`` (n × 6) at times ``t`` (s) of a still sensor."""
    t, w = np.asarray(t, float), np.asarray(wrench, float)
    if w.ndim != 2 or w.shape[1] != 6 or len(t) != len(w) or len(t) < 20:
        raise EstimationError(f"a noise record needs at least 20 wrenches of 6 axes with their times, got {w.shape}")
    span = float(t[-1] - t[0])
    if not span > 0:
        raise EstimationError("the noise record's samples all have the same time")
    tc = t - t.mean()
    basis = np.column_stack([np.ones_like(tc), tc])
    coef, *_ = np.linalg.lstsq(basis, w, rcond=None)
    resid = w - basis @ coef
    sd = np.sqrt((resid * resid).sum(axis=0) / (len(t) - 2))
    slope_sd = sd / math.sqrt(float(tc @ tc))
    spectrum = np.abs(np.fft.rfft(resid, axis=0)) ** 2 / len(t)
    upper = spectrum[max(1, len(spectrum) // 10):]
    white = np.sqrt(upper.mean(axis=0))
    return NoiseFit(tuple(float(x) for x in coef[0]), tuple(float(x) for x in sd),
                    tuple(float(600.0 * x) for x in coef[1]), tuple(float(600.0 * x) for x in slope_sd),
                    tuple(float(x) for x in white), span, len(t))


@dataclass(frozen=True)
class LoadFit:
    """The tool's load and the sensor's bias from still postures."""

    mass_kg: float
    com_m: tuple[float, float, float]
    """Centre of mass in the tool frame (m)."""
    bias: tuple[float, ...]
    """The sensor's bias [Fx Fy Fz Tx Ty Tz] (N, N·m), at the first posture's time when it drifts."""
    bias_rate: tuple[float, ...]
    """Its drift (N/s, N·m/s) when fitted, else zeros."""
    mass_sd_kg: float
    com_sd_m: tuple[float, float, float]
    residual_rms: tuple[float, float]
    """RMS of the force and torque residuals (N, N·m)."""
    postures: int


def fit_load(gravity: np.ndarray, wrench: np.ndarray, t: np.ndarray | None = None) -> LoadFit:
    """Least squares over ``n`` postures: ``gravity`` (n × 3) is gravity's acceleration in the tool frame
    (m/s², Rᵀ·(0, 0, −9.81) for orientation R), ``wrench`` (n × 6) the mean still wrench there. With
    ``t`` (s, each posture's time) the bias may drift linearly (6 more unknowns; needs ≥ 4 postures).

    Unknowns: m, m·c (3), b_F (3), b_T (3) [, their rates]; F = m·g + b_F, T = (m·c) × g + b_T.
    """
    g, w = np.asarray(gravity, float), np.asarray(wrench, float)
    n = len(g)
    drift = t is not None
    if g.shape != (n, 3) or w.shape != (n, 6):
        raise EstimationError(f"a load fit needs n × 3 gravity vectors and n × 6 wrenches, got {g.shape}, {w.shape}")
    if n < (4 if drift else 3):
        raise EstimationError(f"a load fit needs at least {4 if drift else 3} postures, got {n}")
    tc = np.zeros(n) if t is None else np.asarray(t, float) - float(np.asarray(t, float)[0])
    cols = 16 if drift else 10
    a = np.zeros((6 * n, cols))
    for i in range(n):
        gx, gy, gz = g[i]
        r = 6 * i
        a[r:r + 3, 0] = g[i]
        a[r:r + 3, 4:7] = np.eye(3)
        # (m·c) × g = −[g]× (m·c)
        a[r + 3:r + 6, 1:4] = -np.array([[0.0, -gz, gy], [gz, 0.0, -gx], [-gy, gx, 0.0]])
        a[r + 3:r + 6, 7:10] = np.eye(3)
        if drift:
            a[r:r + 6, 10:16] = np.eye(6) * tc[i]
    y = w.reshape(-1)
    # force and torque rows weighed alike by their scale (N against N·m over ~0.1 m)
    scale = np.tile(np.array([1.0, 1.0, 1.0, 10.0, 10.0, 10.0]), n)
    aw, yw = a * scale[:, None], y * scale
    if np.linalg.matrix_rank(aw) < cols:
        raise EstimationError("the postures do not tell the load from the bias: tilt the tool in at least two "
                              "directions (gravity must take three independent directions in the tool frame)")
    coef, *_ = np.linalg.lstsq(aw, yw, rcond=None)
    resid = y - a @ coef
    rf = resid.reshape(n, 6)
    dof = max(1, 6 * n - cols)
    sigma2 = float(((resid * scale) ** 2).sum()) / dof
    cov = sigma2 * np.linalg.inv(aw.T @ aw)
    m = float(coef[0])
    if not abs(m) > 1e-9:
        raise EstimationError("the fitted mass is zero: nothing hangs on the sensor, or it does not read")
    mc = coef[1:4]
    com = mc / m
    # d(c) = d(mc)/m − c·dm/m
    jac = np.zeros((3, cols))
    jac[:, 1:4] = np.eye(3) / m
    jac[:, 0] = -com / m
    com_cov = jac @ cov @ jac.T
    return LoadFit(m, tuple(float(x) for x in com), tuple(float(x) for x in coef[4:10]),
                   tuple(float(x) for x in coef[10:16]) if drift else (0.0,) * 6,
                   float(math.sqrt(cov[0, 0])), tuple(float(math.sqrt(max(0.0, com_cov[k, k]))) for k in range(3)),
                   (float(np.sqrt((rf[:, :3] ** 2).mean())), float(np.sqrt((rf[:, 3:] ** 2).mean()))), n)


def gravity_in_tool(rotation: np.ndarray, g_m_s2: float = 9.81) -> np.ndarray:
    """Gravity's acceleration in the tool frame (m/s²) for the tool's orientation ``rotation`` (base ← tool)."""
    return np.asarray(rotation, float).T @ np.array([0.0, 0.0, -g_m_s2])
