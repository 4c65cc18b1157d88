"""The person's hand on the tool's handle, as the emulator models it.

:class:`OperatorConfig` is how the hand is built; :class:`Hand` is what it does at each physics step: the
scenario sets where the person wants the tool (the hand's *intent*: a position and a wrist turn, or, in
a ``push``, the force and yaw torque they apply), and :meth:`Hand.pull` turns that into the force and the
torque about the tool z axis that the hand applies to the handle.

The default hand (``model = "physiological"``) is a person's as physiology has it, per translational
axis and about the tool z axis:

* an **endpoint mass** (arm and hand, 1.5 kg; about the tool axis an inertia) rides on the handle through
  the grip's soft tissue (a stiff spring-damper);
* the **muscles' intrinsic impedance** (stiffness and damping) pulls that mass towards the person's
  equilibrium point at once, with no nerve in the way (Antritter et al. 2014);
* **stretch reflexes** add a share of the stiffness and damping, on the same stretch, a short- (25 ms)
  and a long-latency (60 ms) path through the muscle's activation low-pass, so they act mainly at low
  frequency (Kearney, Stein & Parameswaran 1997; Mirbagheri et al. 2000);
* **voluntary correction**: the person sees the tool (200 ms late) and moves their equilibrium point by a
  small share of the error between where the tool is and where they want it, smoothed; it acts on the
  intent, not as a late copy of the spring;
* physiological **tremor** (6–12 Hz) whose force grows with the force exerted, and a grip stiffness that
  **wanders** as the person braces and relaxes.

``model = "delayed_impedance"`` is the emulator's hand before (a spring-damper of which a share sees the
handle late), kept so that old numbers can be reproduced. :data:`HAND_PROFILES` names the hands
(:meth:`OperatorConfig.profile`, :func:`profile_overrides`); :meth:`OperatorConfig.ideal` is an exact
spring-damper for tests that need exact forces. :mod:`sim_backend.world.hand_impedance` gives each hand's
driving-point impedance analytically. Each field cites its source; ``docs/plant.md`` has them too.
Labels as in the reference (``/work/shared/reference/sawyer-plant-and-human.md`` §4): [U] from the cited
paper, not re-checked; [R] read; [E] an estimate, with its reasoning.

Units: SI (m, s, kg, N, N·m, rad); positions and forces in the Sawyer ``base`` frame.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from contract.errors import ConfigError
from contract.settings import validate_settings
from sim_backend.world import hand_kernel

TREMOR_COMPONENTS = 16
"""Sinusoids per axis in the tremor's band-limited noise (Rice's sum-of-sines synthesis)."""
SEED_SALT = 0x48414E44
"""Mixed with the world's seed, so the hand's random stream is its own (not the sensor's or the joints')."""
_NORMAL_BLOCK = 4096
"""Standard normals drawn at a time for the stiffness walk (one per physics step)."""
HAND_MODELS = ("physiological", "delayed_impedance")
"""What :attr:`OperatorConfig.model` may be."""
REFLEX_LOWPASS_DAMPING = 0.7
"""Damping ratio of the reflex path's second-order low-pass (the muscle's activation dynamics) [E]: the
parallel-cascade models of joint stiffness put a second-order low-pass after the reflex delay (Kearney,
Stein & Parameswaran 1997) [U]; 0.7 is a well-damped choice, no figure for the arm was checked."""


@dataclass(frozen=True)
class OperatorConfig:
    """The person's hand on the handle (``[operator]``). Defaults: the physiological hand.

    The fields under *delayed_impedance* act only in that model; those under *physiological* only in it.
    """

    model: str = "physiological"
    """``physiological`` (intrinsic impedance at once, reflexes, voluntary correction, endpoint mass) or
    ``delayed_impedance`` (the emulator's hand before: a spring-damper, ``delayed_fraction`` of it seen
    ``reaction_delay_s`` late)."""
    stiffness_n_m: float = 300.0
    """The arm's static endpoint stiffness, intrinsic and reflex together (N/m): 200–1000 N/m in posture,
    a few hundred at rest (Mussa-Ivaldi, Hogan & Bizzi 1985) [U]; raised by co-contraction (Burdet et al.
    2001) [U]. With ``stiffness_variation`` it wanders around this value."""
    damping_n_s_m: float = 15.0
    """The arm's endpoint damping, intrinsic and reflex together (N·s/m): B = 0.05 s × K (Selen, Franklin &
    Wolpert 2009) [R], inside the 0.04–0.05 s × K of the reference; it wanders with the stiffness."""
    max_force_n: float = 35.0
    """The hand never pulls harder than this (N): a person lets the handle slip rather than tear it
    (reference §4 [E]: guiding forces of 5–30 N). A ``push`` applies its force as scripted."""
    torsion_nm_rad: float = 2.0
    """The wrist's static torsional stiffness about the tool z axis (N·m/rad) [E]; split like the linear
    one into intrinsic and reflex, and varies like it."""
    torsion_damping_nm_s_rad: float = 0.1
    """The wrist's torsional damping (N·m·s/rad): 0.05 s × the torsional stiffness, as the linear one."""
    max_torque_nm: float = 1.0
    """The wrist never twists harder than this (N·m)."""
    # --- physiological ---------------------------------------------------------------------------------
    hand_mass_kg: float = 1.5
    """Endpoint mass of arm and hand that moves with the handle (kg): 1–2 kg (Tsuji et al. 1995; Dolan,
    Friedman & Nagurka 1993) [U]. 0 = none: the arm acts on the handle directly (the grip fields unused)."""
    grip_stiffness_n_m: float = 2.0e4
    """The grip's soft tissue between the hand mass and the handle (N/m) [E]: far stiffer than the arm, so
    that the hand mass moves with the handle as one body in the band of guiding (its resonance on 1.5 kg
    is 18 Hz, above the figure's 15 Hz); palm-to-wrist vibration transmissibility is unity up to 150 Hz
    (Boileau et al. 1992, cited in the Biomedical Engineering and Design Handbook §11.2) [S]. No figure
    for a grip on a tray was found."""
    grip_damping_n_s_m: float = 100.0
    """The grip tissue's damping (N·s/m) [E]: a damping ratio of ≈ 0.3 on 1.5 kg and 2·10⁴ N/m. Grip
    stiffness and damping grow with grip force (Hasser & Cutkosky 2002, a pinch on a knob) [U]."""
    hand_inertia_kg_m2: float = 2.0e-3
    """The hand's inertia about the tool z axis that turns with the handle (kg·m²) [E]: a hand of ≈ 0.45
    kg with a radius of gyration of ≈ 6–7 cm about the grip. 0 = none."""
    grip_torsion_nm_rad: float = 25.0
    """The grip tissue's torsional stiffness about the tool z axis (N·m/rad) [E]: its resonance on the
    hand's inertia at ≈ 18 Hz, as the linear one."""
    grip_torsion_damping_nm_s_rad: float = 0.14
    """The grip tissue's torsional damping (N·m·s/rad) [E]: a damping ratio of ≈ 0.3."""
    reflex_share: float = 0.2
    """The share of the stiffness and damping that comes through stretch reflexes (0–1); the rest is
    intrinsic and acts at once. The reflex share of joint stiffness ranges 1–55 % across people
    (Mirbagheri et al. 2000) [R]; 20 % is a typical person [E]."""
    short_latency_s: float = 0.025
    """Latency of the short-latency (spinal) stretch reflex (s): 20–30 ms (reference §4) [U]."""
    long_latency_s: float = 0.06
    """Latency of the long-latency (transcortical) reflex (s): 50–100 ms (reference §4) [U]; its gain
    is set by the task (Shemmell, Krutky & Perreault 2010) [U]."""
    long_latency_share: float = 0.5
    """The long-latency path's share of the reflex (0–1) [E]: the two comparable."""
    reflex_lowpass_hz: float = 3.0
    """Corner of the reflex path's second-order low-pass (Hz; 0 = none), the muscle's activation
    dynamics: the reflex contribution is significant at low frequency, below 10 Hz (Kearney, Stein &
    Parameswaran 1997) [U], reflexive feedback acting mainly at low frequency (SAE 2008-01-1888) [R];
    3 Hz [E]."""
    voluntary_delay_s: float = 0.2
    """How late the person sees the tool for voluntary correction (s): ≥ 150 ms, about 200 ms on visual
    feedback (Sci Rep 2019) [R]; 150–250 ms."""
    voluntary_gain: float = 0.05
    """The share of the seen error (intent − tool) by which the person moves their equilibrium point
    (0 = none) [E]: the default person corrects gently. At high gain a 200 ms loop nears 180° of lag at
    1/(2τ) ≈ 2.5 Hz and can oscillate (crossover model, McRuer) [U]; on an admittance-controlled robot,
    which integrates force into motion, the loop reaches 180° already near 1/(4τ) ≈ 1.25 Hz (the
    ``chasing`` hand of :data:`HAND_PROFILES` oscillates at ≈ 1.1 Hz in experiment1)."""
    voluntary_lowpass_hz: float = 1.0
    """Corner of the first-order smoothing of the voluntary correction (Hz; 0 = none) [E]: voluntary
    motion lies below ≈ 2 Hz (98.9 % of its power, Riviere, Rader & Khosla 1997) [R]."""
    tremor_force_fraction: float = 0.005
    """Tremor that grows with the force exerted: this fraction of the hand's force (its norm) is added to
    ``tremor_force_n`` as RMS per axis [E]. Force tremor grows linearly with the force exerted (Sutton &
    Sykes 1967) [U]; isometric force fluctuates by ≈ 1 % of the force at moderate levels, most of it below
    the tremor band, so half of that in the band is an estimate."""
    # --- delayed_impedance ----------------------------------------------------------------------------
    reaction_delay_s: float = 0.1
    """(*delayed_impedance*) How late the hand sees the handle (s): ``delayed_fraction`` of the
    spring-damper and the grip act on the handle's state this long ago. 0 = no delay."""
    delayed_fraction: float = 0.5
    """(*delayed_impedance*) The share of the spring-damper and the grip that sees the handle late (0–1);
    the rest acts at once. Half and half was an estimate."""
    # --- both ----------------------------------------------------------------------------------------------
    tremor_force_n: float = 0.03
    """Physiological tremor at rest as a force on the handle, RMS per base axis (N). Reference §4 [E]:
    0.05 mm × 500 N/m ≈ 0.03 N RMS (the displacement from Riviere, Rader & Khosla 1997: 49 µm RMS holding
    still). Applied in every mode, also during a ``push``. 0 = no tremor at rest."""
    tremor_band_hz: tuple[float, float] = (6.0, 12.0)
    """The tremor's band (Hz): a peak at 6–12 Hz, largely mechanical resonance (Lakie et al. 2015) [R]."""
    stiffness_variation: float = 0.5
    """How far the arm's stiffness (and, in proportion, its damping and torsion) wanders from nominal, as
    a fraction: it stays within nominal × (1 ± this); 0.5 gives 150–450 N/m around 300 N/m, inside a few
    hundred N/m at rest up to ≈ 10³ N/m braced (Perreault et al. 2001/2002, §4). Must be below 1.
    0 = constant stiffness. (The grip's tissue does not wander.)"""
    stiffness_time_s: float = 2.0
    """Correlation time of that wander (s): a person braces and relaxes over seconds [E]; stiffness and
    viscosity change slowly (Lacquaniti, Licata & Soechting 1982) [U]. Smoothed over a quarter of this."""

    def validate(self) -> None:
        """Check every field (the loader names them from the table: ``operator.…`` in a WorldConfig).

        Raises:
            ConfigError: naming the field.
        """
        if self.model not in HAND_MODELS:
            raise ConfigError("model", f"must be one of {list(HAND_MODELS)}, got {self.model!r}")
        for name in ("stiffness_n_m", "damping_n_s_m", "max_force_n", "torsion_nm_rad", "torsion_damping_nm_s_rad",
                     "max_torque_nm", "hand_mass_kg", "grip_stiffness_n_m", "grip_damping_n_s_m", "hand_inertia_kg_m2",
                     "grip_torsion_nm_rad", "grip_torsion_damping_nm_s_rad", "short_latency_s", "long_latency_s",
                     "reflex_lowpass_hz", "voluntary_delay_s", "voluntary_gain", "voluntary_lowpass_hz",
                     "tremor_force_fraction", "reaction_delay_s", "tremor_force_n", "stiffness_variation"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise ConfigError(name, f"must be a finite number ≥ 0, got {value!r}")
        for name in ("delayed_fraction", "reflex_share", "long_latency_share"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ConfigError(name, f"must be between 0 and 1, got {getattr(self, name)!r}")
        if self.stiffness_variation >= 1.0:
            raise ConfigError("stiffness_variation", "must be below 1 (the stiffness would reach zero), "
                              f"got {self.stiffness_variation!r}")
        if not (math.isfinite(self.stiffness_time_s) and self.stiffness_time_s > 0):
            raise ConfigError("stiffness_time_s", f"must be a positive number, got {self.stiffness_time_s!r}")
        lo, hi = self.tremor_band_hz
        if not (0 < lo < hi and math.isfinite(hi)):
            raise ConfigError("tremor_band_hz", "must be two frequencies 0 < low < high (Hz), "
                              f"got {self.tremor_band_hz!r}")
        for mass, grip in (("hand_mass_kg", "grip_stiffness_n_m"), ("hand_inertia_kg_m2", "grip_torsion_nm_rad")):
            if getattr(self, mass) > 0 and not getattr(self, grip) > 0:
                raise ConfigError(grip, f"must be positive when {mass} is (the mass needs a grip)")

    @classmethod
    def ideal(cls, **fields: Any) -> "OperatorConfig":
        """The exact spring-damper (no mass, reflex, voluntary correction, delay or tremor, constant
        stiffness), with ``fields`` set on top."""
        return replace(cls(), **{"hand_mass_kg": 0.0, "hand_inertia_kg_m2": 0.0, "reflex_share": 0.0,
                                 "voluntary_gain": 0.0, "reaction_delay_s": 0.0, "tremor_force_n": 0.0,
                                 "tremor_force_fraction": 0.0, "stiffness_variation": 0.0, **fields})

    @classmethod
    def profile(cls, name: str) -> "OperatorConfig":
        """The named hand of :data:`HAND_PROFILES`.

        Raises:
            ConfigError: no such profile.
        """
        if name not in HAND_PROFILES:
            raise ConfigError("operator", f"no hand profile {name!r}; there are {sorted(HAND_PROFILES)}")
        return replace(cls(), **HAND_PROFILES[name])

    @property
    def is_ideal(self) -> bool:
        """An exact spring-damper: no mass, delay, reflex, voluntary correction or tremor, constant stiffness."""
        quiet = self.tremor_force_n == 0 and self.stiffness_variation == 0
        if self.model == "delayed_impedance":
            return quiet and self.reaction_delay_s == 0
        return (quiet and self.tremor_force_fraction == 0 and self.hand_mass_kg == 0 and self.hand_inertia_kg_m2 == 0
                and self.reflex_share == 0 and self.voluntary_gain == 0)


HAND_PROFILES: dict[str, dict[str, Any]] = {
    "physiological": {},
    "delayed_impedance": {"model": "delayed_impedance", "reaction_delay_s": 0.1, "delayed_fraction": 0.5,
                          "tremor_band_hz": (8.0, 12.0)},
    "stiff_grip": {"stiffness_n_m": 1500.0, "damping_n_s_m": 75.0, "torsion_nm_rad": 10.0,
                   "torsion_damping_nm_s_rad": 0.5, "reflex_share": 0.0},
    "chasing": {"voluntary_gain": 1.0, "voluntary_lowpass_hz": 0.0, "voluntary_delay_s": 0.2},
}
"""The named hands, as fields on top of the default (physiological) one:

* ``physiological``: the default;
* ``delayed_impedance``: the emulator's hand before issue 24, exactly (300 N/m, 15 N·s/m, half of it seen
  100 ms late, tremor 8–12 Hz at 0.03 N): net damping below zero from 0 to ≈ 5 Hz;
* ``stiff_grip``: a co-contracted person, 1500 N/m and 75 N·s/m (B = 0.05 s × K) acting at once, no reflex
  share; torsion × 5 likewise. Co-contraction raises stiffness to ≈ 10³ N/m and above (Burdet et al. 2001;
  Perreault et al. 2001/2002) [U]; a stiff grip with robot lag is the usual driver of human-in-the-loop
  instability (Ferraguti et al. 2019) [R];
* ``chasing``: a person who chases the glass: the whole seen error is corrected 200 ms late, unsmoothed
  (crossover model) [E]. Its net damping is below zero under 1/(2τ) = 2.5 Hz; with the robot's
  admittance it oscillates near 1/(4τ) (≈ 1.1 Hz measured in experiment1).
"""


def profile_overrides(name: str, prefix: str = "operator.") -> dict[str, Any]:
    """The named hand as dotted overrides for :func:`contract.settings.load_toml` (``{"operator.model": …}``),
    e.g. ``load_plant("realistic", profile_overrides("chasing"))``; every field that differs from the default.
    """
    op, base = OperatorConfig.profile(name), OperatorConfig()
    return {prefix + f.name: getattr(op, f.name) for f in dataclasses.fields(op)
            if getattr(op, f.name) != getattr(base, f.name)}


def channel_parameters(op: OperatorConfig) -> dict[str, np.ndarray]:
    """The physiological model's parameters per channel (x, y, z in the base frame, then the turn about the
    tool z axis): ``stiffness`` and ``damping`` (static, intrinsic + reflex), ``mass`` (0 = none), ``grip_k``
    and ``grip_b`` (N/m, N·s/m, kg; N·m/rad, N·m·s/rad, kg·m² for the turn)."""
    def four(linear: float, torsion: float) -> np.ndarray:
        return np.array([linear, linear, linear, torsion], dtype=float)

    return {"stiffness": four(op.stiffness_n_m, op.torsion_nm_rad),
            "damping": four(op.damping_n_s_m, op.torsion_damping_nm_s_rad),
            "mass": four(op.hand_mass_kg, op.hand_inertia_kg_m2),
            "grip_k": four(op.grip_stiffness_n_m, op.grip_torsion_nm_rad),
            "grip_b": four(op.grip_damping_n_s_m, op.grip_torsion_damping_nm_s_rad)}


class Hand:
    """What the hand does this step (set by the scenario through :meth:`follow`, or directly).

    ``seed`` is the world's seed (:attr:`sim_backend.world.physics.WorldConfig.seed`) and ``dt_s`` its physics
    step (s): :meth:`pull` must be called once per physics step, since it keeps the history of the handle
    for the delays, integrates the hand's mass and advances the tremor and the stiffness wander by
    ``dt_s`` each call.
    """

    def __init__(self, seed: int = 0, dt_s: float = 1e-3) -> None:
        if not (math.isfinite(dt_s) and dt_s > 0):
            raise ConfigError("dt_s", f"the hand's physics step must be positive (s), got {dt_s!r}")
        self.dt_s = dt_s
        self.seed = seed
        self.grasped = False
        """Holding the handle."""
        self.target = np.zeros(3)
        """Where the person wants the tool (m, base frame): the intent. The delayed-impedance hand's
        spring pulls the handle towards it; the physiological hand's equilibrium point starts from it."""
        self.velocity = np.zeros(3)
        """The intent's velocity (m/s, base frame)."""
        self.turn_rad = 0.0
        """Wrist turn the person wants since the grasp, about the tool z axis (rad)."""
        self.turn_rate = 0.0
        """Its rate (rad/s)."""
        self.grasp_rotation: np.ndarray | None = None
        """The tool's orientation when the hand took the handle: the grip's zero twist (set by :meth:`pull`)."""
        self.push_force: np.ndarray | None = None
        """In a ``push``: the force the person applies whatever the handle does (N, base frame); None
        when the hand follows its intent."""
        self.push_torque_nm = 0.0
        """In a ``push``: the torque about the tool z axis (N·m)."""
        self.steps = 0
        """Calls of :meth:`pull` so far (physics steps)."""
        self.stiffness_factor = 1.0
        """This step's stiffness over nominal (1 ± ``stiffness_variation``)."""
        self.tremor = np.zeros(3)
        """This step's tremor force (N, base frame)."""
        self.hand_state = np.zeros((2, 4))
        """The physiological hand's mass point: position and velocity per channel (x, y, z in m and m/s,
        base frame; the turn about the tool z axis in rad and rad/s, from the grasp)."""
        self.correction = np.zeros(4)
        """The voluntary correction of the equilibrium point per channel (m, rad)."""
        self._rng = np.random.default_rng((seed, SEED_SALT))
        self._op: OperatorConfig | None = None
        self._normals = np.empty(0)
        self._normal_i = 0
        self._walk = 0.0
        self._walk_a = 0.0
        self._walk_b = 0.0
        self._smooth = 0.0
        self._smooth_a = 0.0
        self._walk_gain = 1.0
        self._omega = np.zeros((3, 0))
        self._phase = np.zeros((3, 0))
        self._amp = 0.0
        self._sines = np.zeros(3)
        self._delay_steps = 0
        self._hist: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray] | None = None
        self._fresh = True
        self._chan_matrix = np.zeros((5, 4))
        self._scalars = np.zeros(hand_kernel.N_SCALARS)
        self._rings: tuple[np.ndarray, np.ndarray, np.ndarray] = (np.zeros((1, 4)), np.zeros((1, 4)), np.zeros((1, 8)))
        self._ring_index = np.zeros(3, dtype=np.int64)
        self._lp = np.zeros((2, 4))

    # --- what the scenario says ------------------------------------------------------------------

    def follow(self, command) -> None:
        """Take the intent (position, velocity, wrist turn) and any push from a
        :class:`sim_backend.world.scenario.HandCommand`."""
        self.grasped, self.target, self.velocity = command.grasped, command.target, command.velocity
        self.turn_rad, self.turn_rate = command.turn_rad, command.turn_rate
        push = getattr(command, "push_force", None)
        if self.push_force is not None and push is None:
            self.grasp_rotation = None  # the push is over: the grip's zero twist is where the tool is now
        self.push_force = push
        self.push_torque_nm = float(getattr(command, "push_torque_nm", 0.0))

    # --- one physics step ------------------------------------------------------------------------

    def _configure(self, op: OperatorConfig) -> None:
        """Set up the processes for ``op`` (on the first call, or if the config changes)."""
        validate_settings(op)
        self._op = op
        self._delay_steps = int(round(op.reaction_delay_s / self.dt_s))
        self._hist = None
        self._fresh = True
        chan = channel_parameters(op)
        self._chan_matrix = np.array([chan[name] for name in ("stiffness", "damping", "mass", "grip_k", "grip_b")])
        self._scalars = hand_kernel.scalars_for(self.dt_s, op, 1.0, REFLEX_LOWPASS_DAMPING)
        if op.model == "physiological":
            self._warm_kernel()
        # An Ornstein–Uhlenbeck walk (correlation time τ, unit variance) smoothed by a first-order lag of τ/4,
        # so the stiffness has no millisecond jitter; the smoothed walk has variance τ/(τ + τ/4), undone by
        # _walk_gain so that tanh sees unit variance.
        tau = op.stiffness_time_s
        self._walk_a = math.exp(-self.dt_s / tau)
        self._walk_b = math.sqrt(1.0 - self._walk_a**2)
        self._smooth_a = 1.0 - math.exp(-self.dt_s / (tau / 4.0))
        self._walk_gain = math.sqrt(1.25)
        self._walk = float(self._rng.standard_normal())  # start near the walk's stationary distribution
        self._smooth = self._walk / self._walk_gain
        lo, hi = op.tremor_band_hz
        if self._trembles(op) and hi >= 0.5 / self.dt_s:
            raise ConfigError("tremor_band_hz", f"{op.tremor_band_hz!r} reaches the Nyquist frequency "
                              f"of the {1 / self.dt_s:g} Hz physics step")
        self._omega = 2.0 * math.pi * self._rng.uniform(lo, hi, (3, TREMOR_COMPONENTS))
        self._phase = self._rng.uniform(0.0, 2.0 * math.pi, (3, TREMOR_COMPONENTS))
        self._amp = op.tremor_force_n * math.sqrt(2.0 / TREMOR_COMPONENTS)  # RMS of Σ a·sin = a·√(n/2)

    @staticmethod
    def _trembles(op: OperatorConfig) -> bool:
        return op.tremor_force_n > 0 or (op.model == "physiological" and op.tremor_force_fraction > 0)

    def _advance(self, op: OperatorConfig) -> None:
        """Move the stiffness wander and the tremor on by one step."""
        t = self.steps * self.dt_s
        self.steps += 1
        if op.stiffness_variation > 0:
            if self._normal_i >= self._normals.size:
                self._normals, self._normal_i = self._rng.standard_normal(_NORMAL_BLOCK), 0
            self._walk = self._walk_a * self._walk + self._walk_b * self._normals[self._normal_i]
            self._normal_i += 1
            self._smooth += self._smooth_a * (self._walk - self._smooth)
            self.stiffness_factor = 1.0 + op.stiffness_variation * math.tanh(self._walk_gain * self._smooth)
        if self._trembles(op):
            self._sines = np.sin(self._omega * t + self._phase).sum(axis=1)
            self.tremor = self._amp * self._sines

    def _tremor_for(self, op: OperatorConfig, force_norm: float) -> np.ndarray:
        """This step's tremor for a hand exerting ``force_norm`` (N): the rest level plus the share that
        grows with the force (the physiological hand; the delayed-impedance hand's is the rest level)."""
        if op.model == "physiological" and op.tremor_force_fraction > 0:
            rms = op.tremor_force_n + op.tremor_force_fraction * force_norm
            self.tremor = (rms * math.sqrt(2.0 / TREMOR_COMPONENTS)) * self._sines
        return self.tremor

    def _seen(self, position: np.ndarray, velocity: np.ndarray, rotation: np.ndarray,
              angular_velocity: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Record this step's handle state; the one ``reaction_delay_s`` ago (the oldest until the history fills)."""
        n = self._delay_steps
        if n == 0:
            return position, velocity, rotation, angular_velocity
        if self._hist is None:
            self._hist = (np.repeat(position[None], n + 1, 0), np.repeat(velocity[None], n + 1, 0),
                          np.repeat(rotation[None], n + 1, 0), np.repeat(angular_velocity[None], n + 1, 0))
        # A ring buffer of n + 1 states at the physics rate: this call's goes into slot i, and slot i + 1
        # holds the one of n calls ago (views, read before that slot is written again next call).
        i = self.steps % (n + 1)
        j = (i + 1) % (n + 1)
        p, v, r, w = self._hist
        p[i], v[i], r[i], w[i] = position, velocity, rotation, angular_velocity
        return p[j], v[j], r[j], w[j]

    def _twist(self, rotation: np.ndarray) -> float:
        """The hand's wrist turn against the tool's about the tool z axis (rad), for a tool at ``rotation``."""
        c, s = math.cos(self.turn_rad), math.sin(self.turn_rad)
        rel = rotation.T @ self.grasp_rotation @ np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
        return math.atan2(rel[1, 0], rel[0, 0])

    def pull(self, op: OperatorConfig, handle_position: np.ndarray, handle_velocity: np.ndarray,
             rotation: np.ndarray, angular_velocity: np.ndarray) -> tuple[np.ndarray, float] | None:
        """What the hand applies to the handle: (force in N, base frame; torque about the tool z axis in
        N·m); None when not holding it.

        Following the intent: the physiological hand (:meth:`_physiological`) or the delayed
        spring-damper (:meth:`_delayed_impedance`), the force capped at ``max_force_n`` and the torque at
        ``max_torque_nm``; in a push: the scripted force and torque. The tremor is added to either.
        Arguments are the handle's true state now (m, m/s, tool rotation in the base frame, rad/s).
        """
        if op is not self._op:
            self._configure(op)
        self._advance(op)
        if op.model == "delayed_impedance":
            return self._delayed_impedance(op, handle_position, handle_velocity, rotation, angular_velocity)
        if not self.grasped:
            self.grasp_rotation = None
            return None
        if self.grasp_rotation is None:
            self.grasp_rotation = rotation.copy()  # the grip closes on the handle as it is
            self._fresh = True
        if self.push_force is not None:
            force = np.array(self.push_force, dtype=float)
            if self._trembles(op):
                force = force + self._tremor_for(op, float(np.linalg.norm(force)))
            self._fresh = True  # the grip's own dynamics start afresh after the push
            return force, self.push_torque_nm
        twist = self._twist(rotation)
        x = np.array([*handle_position, self.turn_rad - twist])
        v = np.array([*handle_velocity, float(angular_velocity @ rotation[:, 2])])
        intent = np.array([*self.target, self.turn_rad])
        intent_rate = np.array([*self.velocity, self.turn_rate])
        out = self._physiological(op, x, v, intent, intent_rate)
        force = out[:3]
        if self._trembles(op):
            force = force + self._tremor_for(op, float(np.linalg.norm(force)))
        return force, float(out[3])

    # --- the physiological hand -------------------------------------------------------------------

    def _warm_kernel(self) -> None:
        """Run the compiled step once on scratch state, now, while nobody holds the handle: loading it
        from Numba's cache (or compiling it) takes 0.1–0.3 s, which on the emulator's first grasp stalled
        the physics, the RDT stream and the joint states together, and the controller, engaged by then,
        latched stale-input stops."""
        zeros4 = np.zeros(4)
        ring = np.zeros((2, 4))
        hand_kernel.physiological_step(self._scalars.copy(), self._chan_matrix, zeros4, zeros4, zeros4, zeros4,
                                       np.zeros((2, 4)), np.zeros(4), np.zeros((2, 4)), ring.copy(), ring.copy(),
                                       np.zeros((2, 8)), np.zeros(3, dtype=np.int64), np.empty(4))

    def _start(self, op: OperatorConfig, x: np.ndarray, v: np.ndarray, intent: np.ndarray) -> None:
        """The grip closes: the hand mass where the handle is, nothing stretched, nothing corrected yet."""
        self._fresh = False
        self.hand_state = np.array([x, v], dtype=float)
        self.correction = np.zeros(4)
        self._lp = np.zeros((2, 4))
        n1, n2, nv = (int(round(t / self.dt_s)) for t in (op.short_latency_s, op.long_latency_s, op.voluntary_delay_s))
        self._rings = (np.zeros((n1 + 1, 4)), np.zeros((n2 + 1, 4)),
                       np.repeat(np.concatenate([intent - x, -v])[None], nv + 1, 0))
        self._ring_index = np.zeros(3, dtype=np.int64)

    def _physiological(self, op: OperatorConfig, x: np.ndarray, v: np.ndarray, intent: np.ndarray,
                       intent_rate: np.ndarray) -> np.ndarray:
        """One step of the physiological hand on the four channels (x, y, z, turn): the force (N) and the
        torque (N·m) on the handle, capped (:func:`sim_backend.world.hand_kernel.physiological_step`).
        ``x``, ``v``: the handle's coordinates and rates now; ``intent``, ``intent_rate``: where the person
        wants it (m, rad; m/s, rad/s)."""
        if self._fresh:
            self._start(op, x, v, intent)
        self._scalars[hand_kernel.P_FACTOR] = self.stiffness_factor
        out = np.empty(4)
        short, long_, seen = self._rings
        hand_kernel.physiological_step(self._scalars, self._chan_matrix, x, v, intent, intent_rate, self.hand_state,
                                       self.correction, self._lp, short, long_, seen, self._ring_index, out)
        return out

    # --- the delayed-impedance hand (before issue 24) --------------------------------------------------

    def _delayed_impedance(self, op: OperatorConfig, handle_position: np.ndarray, handle_velocity: np.ndarray,
                           rotation: np.ndarray, angular_velocity: np.ndarray) -> tuple[np.ndarray, float] | None:
        """The spring-damper on the handle as the hand sees it (``delayed_fraction`` of it
        ``reaction_delay_s`` late, the rest at once) and the torsional grip, both at this step's stiffness,
        towards the intent; exactly the emulator's hand before issue 24."""
        p, v, rot, w = self._seen(handle_position, handle_velocity, rotation, angular_velocity)
        if self._delay_steps and op.delayed_fraction < 1.0:  # the part that acts at once sees the handle as it is
            a = op.delayed_fraction
            p = a * p + (1.0 - a) * handle_position
            v = a * v + (1.0 - a) * handle_velocity
            w = a * w + (1.0 - a) * angular_velocity
            rot_now = rotation
        else:
            rot_now = None
        if not self.grasped:
            self.grasp_rotation = None
            return None
        if self.grasp_rotation is None:
            self.grasp_rotation = rotation.copy()  # the grip closes on the handle as it is
        if self.push_force is not None:
            force = np.array(self.push_force, dtype=float)
            if op.tremor_force_n > 0:
                force = force + self.tremor
            return force, self.push_torque_nm
        k = self.stiffness_factor
        if k == 1.0:
            force = op.stiffness_n_m * (self.target - p) + op.damping_n_s_m * (self.velocity - v)
        else:
            force = (op.stiffness_n_m * k) * (self.target - p) + (op.damping_n_s_m * k) * (self.velocity - v)
        norm = float(np.linalg.norm(force))
        if norm > op.max_force_n:
            force *= op.max_force_n / norm
        if op.tremor_force_n > 0:
            force = force + self.tremor
        twist = self._twist(rot)
        spin = float(w @ rot[:, 2])
        if rot_now is not None:
            a = op.delayed_fraction
            twist = a * twist + (1.0 - a) * self._twist(rot_now)
            spin = a * spin + (1.0 - a) * float(angular_velocity @ rot_now[:, 2])
        if k == 1.0:
            tz = op.torsion_nm_rad * twist + op.torsion_damping_nm_s_rad * (self.turn_rate - spin)
        else:
            tz = (op.torsion_nm_rad * k) * twist + (op.torsion_damping_nm_s_rad * k) * (self.turn_rate - spin)
        return force, max(-op.max_torque_nm, min(op.max_torque_nm, tz))
