"""The ride: how smoothly the tool carries a load while a hand holds the handle, from ground truth.

The paper put "a shot glass with liquid ... on the flat object in order to show the smoothness of the
proposed method" (§8.3). The angles of level 1 say the glass stays upright; these figures say whether
its content stays in. :func:`ride` measures, over the samples in which a hand holds the handle:

* the tool's linear acceleration (m/s², base frame), RMS and 99th percentile of its magnitude, by
  central differences of the true position, twice (the trace's samples, 50 Hz): 90 % gain at the
  glass's slosh mode (4.5 Hz), none at the trace's Nyquist frequency, 25 Hz, which is also the
  sliding mode's own chattering frequency f_SM = 1/(2Tₛ) (its switching is the law's, not the ride's,
  and a second difference there would count it in full);
* the height's oscillation: the tool's z minus its 1 s centred moving mean, peak to peak (m);
* the whirl share: the share of the tool velocity's power between 1.2 and 6 Hz (a person's guiding
  motion has nearly all of its power below 1–2 Hz: Flash & Hogan 1985; Riviere, Rader & Khosla 1997,
  98.9 % below 2 Hz);
* the shot glass's spill margin (:class:`Glass`, the model in ``docs/ride.md``): the liquid's surface
  tilt, level with the apparent gravity (the tool's tilt and its acceleration), and the rise it makes
  at the glass's wall against the freeboard; beside it, informative, the same rise through the
  liquid's first slosh mode (``slosh_rise_max_m``), which a lightly damped glass amplifies near 4.5 Hz.

The thresholds a run must hold (:data:`WHIRL_SHARE_LIMIT`, a spill margin above 0) are the physics'
and are written down in ``docs/ride.md``.

Units: SI (m, s, m/s², Hz); positions in the Sawyer ``base`` frame, z up.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from contract.errors import ConfigError
from controller.orientation import matrix_from_rpy

if TYPE_CHECKING:
    from sim_backend.world.truth import TraceSample

G = 9.81
"""Gravity (m/s²)."""
WHIRL_BAND_HZ = (1.2, 6.0)
"""The band of the whirl (Hz): above a person's guiding motion (≤ 1–2 Hz) and below tremor (6–12 Hz);
the hand-robot whirl of a delayed loop sits at 2–3 Hz."""
WHIRL_SHARE_LIMIT = 0.15
"""A robustness cell's largest whirl share. A person's own guiding puts ≈ 1 % of the velocity's power
above 2 Hz (Riviere et al. 1997: 98.9 % below 2 Hz); the ideal plant and hand measure 0.01–0.02 here.
0.15 admits a loop that rings a little after a step, not one that whirls."""
HEIGHT_WINDOW_S = 1.0
"""The moving mean the height's oscillation is taken around (s): slower changes are the person's."""
MIN_SEGMENT_S = 2.0
"""Grasped stretches shorter than this are left out of the spectrum (too short to resolve 1.2 Hz)."""


@dataclass(frozen=True)
class Glass:
    """A shot glass standing on the tool's plate, its axis along the plate's normal (up when level).

    Liquid model (``docs/ride.md``): quasi-static, the free surface is a plane normal to the apparent
    gravity a − g (a the tool's acceleration, g = (0, 0, −9.81) m/s²); its tilt ψ from the glass's
    axis raises it at the wall by r·tan ψ, and the glass spills when that passes the freeboard. For a
    level plate this is the rule a/g > 2·freeboard/diameter (≈ 2.2 m/s² for 5 mm in 45 mm).
    Informative beside it: the surface's tilt θ through the first antisymmetric slosh mode, a damped
    oscillator θ̈ + 2ζω·θ̇ + ω²·(θ − ψ) = 0, which equals ψ at steady acceleration and amplifies
    motion near the mode by up to 1/(2ζ).
    """

    diameter_m: float = 0.045
    """Inner diameter (m): a shot glass, radius 2–2.25 cm (reference §4 [E])."""
    depth_m: float = 0.035
    """Liquid depth (m): filled 3–4 cm (reference §4 [E])."""
    freeboard_m: float = 0.005
    """Rim above the liquid at rest (m): filled to 5 mm below the rim (issue 24's glass)."""
    damping_ratio: float = 0.01
    """ζ of the first slosh mode (the informative slosh figure only). Viscous boundary-layer damping in
    an upright cylinder, ζ ≈ 0.83·√(ν / √(g·r³)) (Abramson, NASA SP-106, 1966, ch. 4), is 0.008 for
    water (ν = 1e-6 m²/s) in r = 22.5 mm; a pinned contact line adds to it (Henderson & Miles 1994,
    JFM 275), by how much in a shot glass we found no figure for. This is why the verdict is the
    quasi-static rise's, which needs no ζ."""

    @property
    def mode_hz(self) -> float:
        """The first antisymmetric slosh mode of an upright cylinder (Hz):
        ω² = (g·ξ/r)·tanh(ξ·h/r), ξ = 1.8412 the first root of J₁' (Abramson 1966; Ibrahim, Liquid
        Sloshing Dynamics, 2005). 4.5 Hz for the default glass, as reference §4 gives (4.5–4.8 Hz)."""
        r = self.diameter_m / 2
        xi = 1.8412
        return math.sqrt(G * xi / r * math.tanh(xi * self.depth_m / r)) / (2 * math.pi)

    @property
    def quasi_static_limit_mps2(self) -> float:
        """The steady horizontal acceleration at which the level glass spills (m/s²): g·2·freeboard/diameter."""
        return G * 2 * self.freeboard_m / self.diameter_m

    def validate(self) -> None:
        """Check every figure is a positive finite number.

        Raises:
            ConfigError: naming the field, relative to the glass (``"freeboard_m"``); the loader's
                :func:`contract.settings.validate_settings` puts it under the parent's table.
        """
        for name in ("diameter_m", "depth_m", "freeboard_m", "damping_ratio"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ConfigError(name, f"must be a positive finite number, got {value!r}")


@dataclass(frozen=True)
class Ride:
    """A run's ride while a hand holds the handle; :meth:`as_dict` gives the ``cotrans demo --json`` keys."""

    acc_rms_mps2: float
    """RMS of the tool's linear acceleration magnitude (m/s²)."""
    acc_p99_mps2: float
    """Its 99th percentile (m/s²)."""
    height_pp_m: float
    """Peak to peak of the tool's height around its 1 s moving mean (m)."""
    whirl_share: float
    """Share of the tool velocity's power in :data:`WHIRL_BAND_HZ` (0–1)."""
    surface_rise_max_m: float
    """Largest quasi-static rise of the liquid at the glass's wall (m)."""
    spill_margin: float
    """1 − largest rise / freeboard: 1 = the surface stayed flat, 0 = it reached the rim, < 0 = it spilled."""
    slosh_rise_max_m: float
    """Largest rise through the first slosh mode (m): informative (see :attr:`Glass.damping_ratio`)."""
    held_s: float
    """Time with a hand on the handle that the figures cover (s)."""

    @property
    def spills(self) -> bool:
        return self.spill_margin < 0.0

    def as_dict(self) -> dict[str, Any]:
        d = {k: (None if isinstance(v, float) and math.isnan(v) else v) for k, v in asdict(self).items()}
        d["spills"] = self.spills
        return d


def _segments(mask: np.ndarray) -> list[tuple[int, int]]:
    """[start, stop) index ranges of the runs of True in ``mask``."""
    edges = np.flatnonzero(np.diff(np.concatenate([[0], mask.astype(np.int8), [0]])))
    return list(zip(edges[::2].tolist(), edges[1::2].tolist()))


def accelerations(t: np.ndarray, pos: np.ndarray) -> np.ndarray:
    """The acceleration (N×3, m/s²) of ``pos`` (N×3, m) sampled at ``t`` (N, s): central differences
    of central differences (second order on uneven spacing, exact for a parabola away from the ends)."""
    return np.gradient(np.gradient(pos, t, axis=0), t, axis=0)


def _stretch_spectra(t: np.ndarray, pos: np.ndarray,
                     segments: list[tuple[int, int]]) -> list[tuple[np.ndarray, np.ndarray, float, float]]:
    """Per held stretch of at least :data:`MIN_SEGMENT_S`: (frequencies in Hz, the Hann-windowed
    velocity's power summed over the three axes, the sample step in s, the window's Σw²), the
    positions first put on an even grid for the FFT."""
    out = []
    for a, b in segments:
        if b - a < 4 or t[b - 1] - t[a] < MIN_SEGMENT_S:
            continue
        ts, ps = t[a:b], pos[a:b]
        dt = float(np.median(np.diff(ts)))
        grid = np.arange(ts[0], ts[-1], dt)
        p = np.stack([np.interp(grid, ts, ps[:, i]) for i in range(3)], axis=1)
        v = np.diff(p, axis=0) / dt
        w = np.hanning(len(v))
        power = (np.abs(np.fft.rfft(v * w[:, None], axis=0)) ** 2).sum(axis=1)
        out.append((np.fft.rfftfreq(len(v), dt), power, dt, float((w ** 2).sum())))
    return out


def whirl_share(t: np.ndarray, pos: np.ndarray, segments: list[tuple[int, int]],
                band_hz: tuple[float, float] = WHIRL_BAND_HZ) -> float:
    """Share of the velocity's power (all three axes, DC included: the slow motion is the person's) in
    ``band_hz``, over the given stretches. NaN when none is long enough."""
    inside = total = 0.0
    for f, power, _, _ in _stretch_spectra(t, pos, segments):
        inside += float(power[(f >= band_hz[0]) & (f <= band_hz[1])].sum())
        total += float(power.sum())
    return inside / total if total > 0 else math.nan


def velocity_spectrum(t: np.ndarray, pos: np.ndarray, segments: list[tuple[int, int]],
                      resolution_hz: float = 0.1) -> tuple[np.ndarray, np.ndarray]:
    """(frequencies in Hz, power spectral density of the velocity vector in (m/s)²/Hz) averaged over the
    stretches, weighted by their length, on a common grid of ``resolution_hz`` (for the figure)."""
    f_out = np.arange(0.0, 25.0 + resolution_hz / 2, resolution_hz)
    acc = np.zeros_like(f_out)
    weight = 0.0
    for f, power, dt, w2 in _stretch_spectra(t, pos, segments):
        n = 2 * (len(f) - 1)
        acc += np.interp(f_out, f, power * dt / w2, right=0.0) * n
        weight += n
    return f_out, acc / weight if weight else acc


def height_oscillation(t: np.ndarray, z: np.ndarray, segments: list[tuple[int, int]],
                       window_s: float = HEIGHT_WINDOW_S) -> float:
    """Peak to peak of ``z`` (m) around its centred ``window_s`` moving mean, within each stretch
    (the edges, where the window would reach outside the stretch, left out); the largest over stretches."""
    worst = 0.0
    for a, b in segments:
        ts, zs = t[a:b], z[a:b]
        if len(ts) < 3 or ts[-1] - ts[0] < window_s:
            continue
        c = np.concatenate([[0.0], np.cumsum(zs)])
        half = window_s / 2 + 1e-9  # so that round-off in the stamps does not make the window lopsided
        lo = np.searchsorted(ts, ts - half)
        hi = np.searchsorted(ts, ts + half, side="right")
        mean = (c[hi] - c[lo]) / (hi - lo)
        keep = (ts - ts[0] >= window_s / 2) & (ts[-1] - ts >= window_s / 2)
        if keep.any():
            d = zs[keep] - mean[keep]
            worst = max(worst, float(d.max() - d.min()))
    return worst


def _slosh_step(glass: Glass, h: float) -> tuple[np.ndarray, np.ndarray]:
    """Exact zero-order-hold discretisation (Φ, Γ) of the slosh oscillator over a step ``h`` (s):
    state [θ, θ̇], input ψ."""
    w = 2 * math.pi * glass.mode_hz
    z = glass.damping_ratio
    a = np.array([[0.0, 1.0], [-w * w, -2 * z * w]])
    lam, vec = np.linalg.eig(a)
    phi = (vec @ np.diag(np.exp(lam * h)) @ np.linalg.inv(vec)).real
    gamma = np.linalg.solve(a, (phi - np.eye(2)) @ np.array([0.0, w * w]))
    return phi, gamma


def apparent_tilt(rot: np.ndarray, acc: np.ndarray) -> np.ndarray:
    """The apparent gravity's tilt from the glass's axis (N×2, rad, about the plate's x and y), for a
    glass on a plate whose orientation is ``rot`` (N×3×3, the tool's rotation; the plate's normal, the
    glass's axis, is the tool's −z: at Sawyer's reference roll 180° the tool z points down) under tool
    acceleration ``acc`` (N×3, m/s²)."""
    up_app = acc - np.array([0.0, 0.0, -G])                          # a − g: the apparent "up"
    axis = -rot[:, :, 2]
    along = np.maximum(np.einsum("ij,ij->i", up_app, axis), 1e-6)
    return np.arctan(np.stack([np.einsum("ij,ij->i", up_app, rot[:, :, 0]),
                               np.einsum("ij,ij->i", up_app, rot[:, :, 1])], axis=1) / along[:, None])


def surface_rise(rot: np.ndarray, acc: np.ndarray, glass: Glass = Glass()) -> np.ndarray:
    """The quasi-static rise of the liquid at the wall (N, m): r·tan of the apparent gravity's tilt."""
    psi = apparent_tilt(rot, acc)
    return glass.diameter_m / 2 * np.tan(np.minimum(np.linalg.norm(psi, axis=1), 1.5))


def slosh_rise(t: np.ndarray, rot: np.ndarray, acc: np.ndarray, glass: Glass = Glass(),
               substeps: int = 10) -> np.ndarray:
    """The rise at the wall (N, m) through the first slosh mode (:class:`Glass`), driven by the
    apparent gravity's tilt, linear between samples. The oscillator starts level with the first sample."""
    psi = apparent_tilt(rot, acc)
    theta = np.zeros((len(t), 2))
    state = np.stack([psi[0], np.zeros(2)])                          # rows: θ, θ̇; columns: the two axes
    steps: dict[float, tuple[np.ndarray, np.ndarray]] = {}
    theta[0] = state[0]
    for k in range(1, len(t)):
        h = float(t[k] - t[k - 1]) / substeps
        key = round(h, 9)
        if key not in steps:
            steps[key] = _slosh_step(glass, h)
        phi, gamma = steps[key]
        for j in range(substeps):  # ψ linear between samples, held over each substep at its midpoint
            u = psi[k - 1] + (psi[k] - psi[k - 1]) * ((j + 0.5) / substeps)
            state = phi @ state + gamma[:, None] * u[None, :]
        theta[k] = state[0]
    return glass.diameter_m / 2 * np.tan(np.minimum(np.linalg.norm(theta, axis=1), 1.5))


@dataclass
class RideSeries:
    """A run's time series for the ride figure, one entry per trace sample."""

    t: np.ndarray
    acc: np.ndarray
    """Tool acceleration (N×3, m/s²)."""
    rise: np.ndarray
    """Quasi-static liquid rise at the wall (N, m)."""
    slosh: np.ndarray
    """The rise through the first slosh mode (N, m)."""
    held: np.ndarray
    """A hand on the handle (N, bool)."""
    spectrum: tuple[np.ndarray, np.ndarray]
    """(Hz, (m/s)²/Hz) of the tool velocity while held."""


def ride_series(trace: list[TraceSample], glass: Glass = Glass()) -> RideSeries:
    """The series :func:`ride` summarises and :func:`write_ride_figure` draws."""
    trace = increasing(trace)
    if len(trace) < 3:
        raise ValueError("the ride needs at least three trace samples")
    t = np.array([s.t for s in trace])
    pos = np.array([s.position for s in trace])
    rpy = np.array([s.rpy for s in trace])
    grasped = np.array([s.grasped for s in trace])
    acc = accelerations(t, pos)
    rot = np.array([matrix_from_rpy(*angles) for angles in rpy])
    return RideSeries(t, acc, surface_rise(rot, acc, glass), slosh_rise(t, rot, acc, glass), grasped,
                      velocity_spectrum(t, pos, _segments(grasped)))


def increasing(trace: list[TraceSample]) -> list[TraceSample]:
    """The samples whose time is later than every one before (a sample the full stack's truth
    delivered twice, or late, would make a zero or negative step)."""
    out: list[TraceSample] = []
    for sample in trace:
        if not out or sample.t > out[-1].t:
            out.append(sample)
    return out


def ride(trace: list[TraceSample], glass: Glass = Glass()) -> Ride:
    """The ride over the samples in which a hand holds the handle (NaN figures when it never does).

    The rise counts only while held (a released tool's stop is the rest criterion's); the slosh mode
    runs over the whole trace, from rest at the first sample. A tilted plate shows as a rise too: the
    surface stays level with the apparent gravity, not with the rim."""
    trace = increasing(trace)
    s = ride_series(trace, glass)
    t = np.array([x.t for x in trace])
    pos = np.array([x.position for x in trace])
    grasped = np.array([x.grasped for x in trace])
    segments = _segments(grasped)
    held_s = float(sum(t[b - 1] - t[a] for a, b in segments))
    if not s.held.any():
        nan = math.nan
        return Ride(nan, nan, nan, nan, nan, nan, nan, held_s)
    mag = np.linalg.norm(s.acc[s.held], axis=1)
    rise_max = float(s.rise[s.held].max())
    return Ride(acc_rms_mps2=float(np.sqrt(np.mean(mag ** 2))), acc_p99_mps2=float(np.percentile(mag, 99)),
                height_pp_m=height_oscillation(t, pos[:, 2], segments),
                whirl_share=whirl_share(t, pos, segments),
                surface_rise_max_m=rise_max, spill_margin=1.0 - rise_max / glass.freeboard_m,
                slosh_rise_max_m=float(s.slosh[s.held].max()), held_s=held_s)


def write_ride_figure(trace: list[TraceSample], path: Path, title: str, glass: Glass = Glass()) -> Path:
    """The ride as a figure beside the paper's Figs. 9–14: the tool velocity's spectrum with the whirl
    band, the horizontal acceleration over time against the glass's quasi-static spill limit, and the
    liquid's rise at the wall against the freeboard."""
    from bridge.figure_file import save_figure  # first: it picks matplotlib's Agg backend

    import matplotlib.pyplot as plt

    s = ride_series(trace, glass)
    r = ride(trace, glass)
    fig, (ax1, ax2, ax3) = plt.subplots(3, 1, figsize=(8, 8))
    f, psd = s.spectrum
    ax1.semilogy(f[1:], np.maximum(psd[1:], 1e-12), lw=1)
    ax1.axvspan(*WHIRL_BAND_HZ, color="tab:red", alpha=0.12, label=f"whirl band ({WHIRL_BAND_HZ[0]:g}–{WHIRL_BAND_HZ[1]:g} Hz)")
    ax1.axvline(glass.mode_hz, color="tab:blue", ls=":", lw=1, label=f"slosh mode {glass.mode_hz:.1f} Hz")
    ax1.set_xlim(0, 15)
    ax1.set_xlabel("frequency (Hz)")
    ax1.set_ylabel("tool velocity PSD ((m/s)²/Hz)")
    ax1.set_title(f"{title}: whirl share {r.whirl_share:.3f} (limit {WHIRL_SHARE_LIMIT:g})", fontsize=9)
    ax1.legend(fontsize=7)
    horizontal = np.linalg.norm(s.acc[:, :2], axis=1)
    ax2.plot(s.t, np.where(s.held, horizontal, np.nan), lw=0.8, label="horizontal, hand on")
    ax2.plot(s.t, np.where(s.held, np.nan, horizontal), lw=0.8, color="0.6", label="hand off")
    ax2.axhline(glass.quasi_static_limit_mps2, color="tab:red", ls="--", lw=1,
                label=f"spill limit at steady acceleration {glass.quasi_static_limit_mps2:.2f} m/s²")
    ax2.set_ylabel("tool acceleration (m/s²)")
    ax2.set_title(f"RMS {r.acc_rms_mps2:.2f} m/s², p99 {r.acc_p99_mps2:.2f} m/s² (magnitude, hand on)", fontsize=9)
    ax2.legend(fontsize=7)
    ax3.plot(s.t, s.slosh * 1e3, lw=0.6, color="0.6", label=f"through the slosh mode (ζ {glass.damping_ratio:g}, informative)")
    ax3.plot(s.t, s.rise * 1e3, lw=0.8, label="quasi-static (the verdict)")
    ax3.axhline(glass.freeboard_m * 1e3, color="tab:red", ls="--", lw=1, label="freeboard (the rim)")
    ax3.set_xlabel("time (s)")
    ax3.set_ylabel("liquid rise at the wall (mm)")
    ax3.set_title(f"a {glass.diameter_m * 1e3:g} mm shot glass filled to {glass.freeboard_m * 1e3:g} mm below its "
                  f"rim: spill margin {r.spill_margin:.2f}" + (" — SPILLS" if r.spills else ""), fontsize=9)
    ax3.legend(fontsize=7)
    return save_figure(fig, path, None, dpi=110)
