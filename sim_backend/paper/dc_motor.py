"""The paper's §6 simulation: a DC motor under one-side and conventional sliding mode control.

Model, eqs. (44)–(45), with ω the rotor speed (rad/s), i the armature current (A), u the voltage (V):

    ω̇ = (K_t·i − b·ω)/J,        i̇ = (−R·i + u − K_e·ω)/L.

Speed tracking with e = ω_ref − ω and the constraint (46), σ = |e| − e_max ≤ 0, φ = σ + K_m·σ̇:

* one-side SMC, eq. (49): u = sign(e)·pos(φ)·u⁺ — acts only when the error is about to leave the band;
* conventional SMC, eq. (50): u = sign(φ_c)·u⁺ on the equality e = 0, φ_c = e + K_m·ė;
* switching gain fixed (FSG) or adapted by the ASG law (21) with a positive floor: the control law's
  own statement of it, :func:`controller.law.adaptive_gain.adapt_gain`, on a one-row loop.

The controller runs at Tₛ = 1 ms with a zero-order hold; the plant is integrated with RK4 at Tₛ/10.
As in the paper's MATLAB study, the controller knows the model, so σ̇ uses ω̇ from (44) at the sampled
state ("full command of the conditions", §6) rather than a noisy numerical derivative.
Errors, σ and φ are reported in deg/s, the paper's unit for this example.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from controller.law.adaptive_gain import adapt_gain

DEG = math.pi / 180.0


@dataclass(frozen=True)
class MotorParams:
    """§6.1 motor parameters: J (kg·m²), b (N·m·s), K_e (V·s), K_t (N·m/A), R (Ω), L (H)."""

    J: float = 0.1
    b: float = 0.1
    Ke: float = 0.01
    Kt: float = 0.01
    R: float = 1.0
    L: float = 0.5

    def derivative(self, omega: float, current: float, u: float) -> tuple[float, float]:
        """(ω̇, i̇) of eqs. (44)–(45)."""
        return (self.Kt * current - self.b * omega) / self.J, (-self.R * current + u - self.Ke * omega) / self.L


@dataclass(frozen=True)
class Reference:
    """ω_ref(t) = offset + amplitude·sin(2π·f·t + phase), in deg/s (the paper writes 1.33π for 2π·f)."""

    offset_deg_s: float
    amplitude_deg_s: float
    omega_rad_s: float = 1.33 * math.pi
    phase_rad: float = 0.0

    def __call__(self, t: float) -> tuple[float, float]:
        """(ω_ref, ω̇_ref) at time t, in rad/s and rad/s²."""
        arg = self.omega_rad_s * t + self.phase_rad
        return (
            (self.offset_deg_s + self.amplitude_deg_s * math.sin(arg)) * DEG,
            self.amplitude_deg_s * self.omega_rad_s * math.cos(arg) * DEG,
        )


REFERENCE_6_1 = Reference(25.0, 25.0, phase_rad=-math.pi / 2.0)
"""§6.1: ω_ref = 25 + 25·sin(1.33π·t − π/2) deg/s."""
REFERENCE_6_3 = Reference(5.0, 25.0)
"""§6.3: ω_ref = 5 + 25·sin(1.33π·t) deg/s."""


@dataclass(frozen=True)
class Case:
    """One simulated controller.

    Attributes:
        name: key in the results (``fsg_high`` …).
        law: ``"one_side"`` (49) or ``"conventional"`` (50).
        u_plus: (initial) switching gain (V).
        mu: ASG adaptation speed (V/s); 0 = fixed gain.
        reference: the speed reference.
        label: legend text.
    """

    name: str
    law: str
    u_plus: float
    mu: float
    reference: Reference
    label: str


PAPER_CASES: tuple[Case, ...] = (
    Case("fsg_high", "one_side", 200.0, 0.0, REFERENCE_6_1, "FSG high (u⁺ = 200)"),
    Case("fsg_low", "one_side", 45.0, 0.0, REFERENCE_6_1, "FSG low (u⁺ = 45)"),
    Case("asg", "one_side", 45.0, 3000.0, REFERENCE_6_1, "ASG (u⁺(0) = 45, μ = 3000)"),
    Case("conventional", "conventional", 250.0, 0.0, REFERENCE_6_3, "conventional SMC (u⁺ = 250)"),
    Case("one_side", "one_side", 250.0, 0.0, REFERENCE_6_3, "one-side SMC (u⁺ = 250)"),
)
"""The five cases of §6.2 (Figs. 4–5) and §6.3 (Fig. 6)."""


@dataclass
class Trace:
    """Per-tick samples of one run (errors, σ, φ in deg/s; u in V; gain in V)."""

    case: Case
    t: np.ndarray
    omega_ref: np.ndarray
    omega: np.ndarray
    error: np.ndarray
    sigma: np.ndarray
    phi: np.ndarray
    active: np.ndarray
    u: np.ndarray
    gain: np.ndarray


def simulate(
    case: Case,
    duration_s: float = 6.0,
    ts: float = 1e-3,
    substeps: int = 10,
    k_m: float = 0.1,
    e_max_deg_s: float = 2.0,
    gain_floor: float = 1.0,
    motor: MotorParams = MotorParams(),
) -> Trace:
    """Run one case from rest (ω = 0, i = 0) under the §6.1 conditions."""
    n = int(round(duration_s / ts))
    e_max = e_max_deg_s * DEG
    if not gain_floor > 0.0:
        raise ValueError("the switching-gain floor must be positive")
    gain, run, step = max(case.u_plus, gain_floor), 0, ts * case.mu
    omega, current = 0.0, 0.0
    h = ts / substeps
    out = {k: np.empty(n) for k in ("t", "omega_ref", "omega", "error", "sigma", "phi", "active", "u", "gain")}
    for k in range(n):
        t = k * ts
        w_ref, w_ref_dot = case.reference(t)
        omega_dot = motor.derivative(omega, current, 0.0)[0]
        e = w_ref - omega
        e_dot = w_ref_dot - omega_dot
        s = 1.0 if e >= 0.0 else -1.0
        sigma = abs(e) - e_max
        phi = sigma + k_m * s * e_dot
        if case.mu != 0.0:
            gain, run = adapt_gain(phi, gain, run, 1, gain_floor, step)
        if case.law == "one_side":
            active = 1.0 if phi >= 0.0 else 0.0  # pos(φ); pos(0) = 1
            u = s * active * gain
        elif case.law == "conventional":
            phi_c = e + k_m * e_dot
            active = 1.0
            u = (1.0 if phi_c >= 0.0 else -1.0) * gain
            phi = phi_c
            sigma = e
        else:
            raise ValueError(f"unknown law {case.law!r}; use 'one_side' or 'conventional'")
        for _ in range(substeps):  # RK4 with u held
            k1 = motor.derivative(omega, current, u)
            k2 = motor.derivative(omega + 0.5 * h * k1[0], current + 0.5 * h * k1[1], u)
            k3 = motor.derivative(omega + 0.5 * h * k2[0], current + 0.5 * h * k2[1], u)
            k4 = motor.derivative(omega + h * k3[0], current + h * k3[1], u)
            omega += h / 6.0 * (k1[0] + 2 * k2[0] + 2 * k3[0] + k4[0])
            current += h / 6.0 * (k1[1] + 2 * k2[1] + 2 * k3[1] + k4[1])
        for key, value in (
            ("t", t), ("omega_ref", w_ref / DEG), ("omega", (w_ref - e) / DEG), ("error", e / DEG),
            ("sigma", sigma / DEG), ("phi", phi / DEG), ("active", active), ("u", u), ("gain", gain),
        ):
            out[key][k] = value
    return Trace(case=case, **out)


def lg_magnitude(case: Case, k_m: float = 0.1, motor: MotorParams = MotorParams()) -> float:
    """|L_gφ| = K_m·K_t/(J·L): how fast one volt moves φ (rad/s² per V); eq. (47) up to J."""
    return k_m * motor.Kt / (motor.J * motor.L)


def ts_of(trace: Trace) -> float:
    """The sample time of a trace (s)."""
    return float(trace.t[1] - trace.t[0])


def metrics(trace: Trace, e_max_deg_s: float = 2.0, skip_s: float = 0.5, k_m: float = 0.1) -> dict[str, float]:
    """The reproduction table's row for one run, after the first ``skip_s`` seconds.

    Keys: ``max_abs_error`` (deg/s), ``frac_outside`` (fraction of ticks with |e| > e_max),
    ``mean_gain`` and ``max_gain`` (V), ``rms_control`` (V), ``chattering_band`` (deg/s: the median
    jump of φ at the ticks where φ crosses 0, i.e. the width of the band it chatters in; the median
    ignores the few jumps where sign(e) flips at e = 0, the non-differentiable point of §5.3),
    ``chattering_bound`` (deg/s: eq. (20), Tₛ·|L_gφ|·u⁺ with the mean gain), ``frac_active``
    (fraction of ticks with a non-zero control), and ``switch_rate_hz`` (sign changes of u per s).
    """
    sel = trace.t >= skip_s
    e, u, phi = trace.error[sel], trace.u[sel], trace.phi[sel]
    duration = float(trace.t[sel][-1] - trace.t[sel][0]) if sel.sum() > 1 else 1.0
    signs = np.sign(u)
    nonzero = signs[signs != 0.0]
    switches = int(np.count_nonzero(np.diff(nonzero))) if nonzero.size > 1 else 0
    side = phi >= 0.0
    crossing = side[1:] != side[:-1]
    jumps = np.abs(np.diff(phi))[crossing]
    band = float(np.median(jumps)) if jumps.size else 0.0
    mean_gain = float(trace.gain[sel].mean())
    return {
        "max_abs_error": float(np.abs(e).max()),
        "frac_outside": float(np.mean(np.abs(e) > e_max_deg_s)),
        "mean_gain": mean_gain,
        "max_gain": float(trace.gain[sel].max()),
        "rms_control": float(np.sqrt(np.mean(u * u))),
        "chattering_band": band,
        "chattering_bound": ts_of(trace) * lg_magnitude(trace.case, k_m) * mean_gain / DEG,
        "frac_active": float(np.mean(u != 0.0)),
        "switch_rate_hz": switches / duration,
    }


def run_paper_cases(duration_s: float = 6.0) -> tuple[dict[str, Trace], dict[str, dict[str, float]]]:
    """Simulate the five paper cases; returns (traces, metrics) keyed by case name."""
    traces = {c.name: simulate(c, duration_s=duration_s) for c in PAPER_CASES}
    return traces, {name: metrics(tr) for name, tr in traces.items()}
