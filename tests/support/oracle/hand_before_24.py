"""Test oracle: the emulator's hand before issue 24 (``sim_backend/world/hand.py`` at commit 9d8757f, unchanged
but for this line), against which the ``delayed_impedance`` profile is checked bit for bit.

The person's hand on the tool's handle, as the emulator modelled it.

:class:`OperatorConfig` is how the hand is built (grip stiffness and how it varies, damping, how hard
it can pull, how late it reacts, how much it trembles); :class:`Hand` is what it does at each physics
step: the scenario sets where the hand is and how far the wrist has turned (or, in a ``push``, the
force and yaw torque it applies), and :meth:`Hand.pull` turns that into the force and the torque about
the tool z axis that the hand applies to the handle.

The default hand is a person's: it sees the handle late (reaction delay), trembles a little
(physiological tremor, 8–12 Hz) and braces and relaxes (grip stiffness that wanders slowly). Each
field cites its source; ``docs/plant.md`` has them beside the plant's.
:meth:`OperatorConfig.ideal` is the hand the emulator had before (an exact spring-damper: no delay, no
tremor, constant stiffness), for tests that need exact forces.

Units: SI (m, s, N, N·m, rad); positions and forces in the Sawyer ``base`` frame.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

TREMOR_COMPONENTS = 16
"""Sinusoids per axis in the tremor's band-limited noise (Rice's sum-of-sines synthesis)."""
SEED_SALT = 0x48414E44
"""Mixed with the world's seed, so the hand's random stream is its own (not the sensor's or the joints')."""
_NORMAL_BLOCK = 4096
"""Standard normals drawn at a time for the stiffness walk (one per physics step)."""


class HandConfigError(ValueError):
    """An :class:`OperatorConfig` that cannot be used; the message names the field."""


@dataclass(frozen=True)
class OperatorConfig:
    """The person's hand on the handle.

    Set ``reaction_delay_s``, ``tremor_force_n`` and ``stiffness_variation`` to zero (or use
    :meth:`ideal`) for an exact spring-damper.
    """

    stiffness_n_m: float = 300.0
    """Nominal spring between hand and handle (N/m): "a few hundred N/m at rest" (Mussa-Ivaldi, Hogan &
    Bizzi 1985; reference §4). With ``stiffness_variation`` it wanders around this value."""
    damping_n_s_m: float = 15.0
    """Nominal damper between hand and handle (N·s/m): B = 0.05 s × K (Selen, Franklin & Wolpert 2009;
    reference §4); it varies with the stiffness, so that ratio holds."""
    max_force_n: float = 35.0
    """The hand never pulls harder than this (N): a person lets the handle slip rather than tear it.
    (Reference §4 [E]: guiding forces of 5–30 N.) A ``push`` applies its force as scripted."""
    torsion_nm_rad: float = 2.0
    """Nominal torsional stiffness of the grip about the tool z axis (N·m/rad); varies like the linear one."""
    torsion_damping_nm_s_rad: float = 0.1
    """Nominal torsional damping of the grip (N·m·s/rad); varies like the linear one."""
    max_torque_nm: float = 1.0
    """The wrist never twists harder than this (N·m)."""
    reaction_delay_s: float = 0.1
    """How late the hand sees the handle (s): the spring-damper and the grip act on the handle's position,
    velocity and orientation this long ago. Reference §4: ≈ 200 ms on visual feedback (Sci Rep 2019),
    [E] 50–100 ms for a reflexive force response and 120–200 ms for a voluntary one. The hand's spring
    stands for the arm's reflex-mediated impedance as the handle moves under it, so the default is the
    top of the reflexive range, 100 ms (the matrix's hand rows cover 200 ms). 0 = no delay."""
    delayed_fraction: float = 0.5
    """The share of the spring-damper and the grip that is the hand's delayed feedback, between 0 and 1
    (the rest acts at once). A hand on a handle is partly the muscles' own viscoelasticity, which needs
    no nerve to act, and partly stretch reflexes and voluntary correction, which come
    ``reaction_delay_s`` late; the reflexive part of human arm stiffness is comparable to the intrinsic
    part (Perreault et al. 2001/2002, reference §4) but no public figure for a guiding grip was found, so
    half and half is an estimate. 1 = all of it sees the delayed handle."""
    tremor_force_n: float = 0.03
    """Physiological tremor as a force on the handle, RMS per base axis (N). Reference §4 [E]: 0.05 mm ×
    500 N/m ≈ 0.03 N RMS (the displacement from Riviere, Rader & Khosla 1997: 49 µm RMS holding still).
    Applied in every mode, also during a ``push``. 0 = no tremor."""
    tremor_band_hz: tuple[float, float] = (8.0, 12.0)
    """The tremor's band (Hz): its power lies between these (Lakie et al. 2015: a peak at 6–12 Hz, 8.1 Hz
    mean in simulated microsurgery; reference §4)."""
    stiffness_variation: float = 0.5
    """How far the grip's stiffness (and, in proportion, its damping and torsion) wanders from nominal,
    as a fraction: it stays within nominal × (1 ± this). 0.5 gives 150–450 N/m around 300 N/m, inside
    the reference's few hundred N/m at rest up to ≈ 10³ N/m braced (Perreault et al. 2001/2002, §4; the
    [E] sweep is 100–1500 N/m). Must be below 1. 0 = constant stiffness."""
    stiffness_time_s: float = 2.0
    """Correlation time of that wander (s): a person braces and relaxes over seconds (an estimate; §4
    gives 98.9 % of voluntary motion power below 2 Hz). The wander is smoothed over a quarter of this,
    so it has no fast jitter."""

    def __post_init__(self) -> None:
        for name in ("stiffness_n_m", "damping_n_s_m", "max_force_n", "torsion_nm_rad", "torsion_damping_nm_s_rad",
                     "max_torque_nm", "reaction_delay_s", "tremor_force_n", "stiffness_variation"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise HandConfigError(f"operator.{name} must be a finite number ≥ 0, got {value!r}")
        if not 0.0 <= self.delayed_fraction <= 1.0:
            raise HandConfigError(f"operator.delayed_fraction must be between 0 and 1, got {self.delayed_fraction!r}")
        if self.stiffness_variation >= 1.0:
            raise HandConfigError(f"operator.stiffness_variation must be below 1 (the stiffness would reach zero), "
                                  f"got {self.stiffness_variation!r}")
        if not (math.isfinite(self.stiffness_time_s) and self.stiffness_time_s > 0):
            raise HandConfigError(f"operator.stiffness_time_s must be a positive number, got {self.stiffness_time_s!r}")
        lo, hi = self.tremor_band_hz
        if not (0 < lo < hi and math.isfinite(hi)):
            raise HandConfigError(f"operator.tremor_band_hz must be two frequencies 0 < low < high (Hz), "
                                  f"got {self.tremor_band_hz!r}")

    @classmethod
    def ideal(cls, **fields: float) -> "OperatorConfig":
        """The exact spring-damper (no delay, no tremor, constant stiffness), with ``fields`` set on top."""
        return replace(cls(), **{"reaction_delay_s": 0.0, "tremor_force_n": 0.0, "stiffness_variation": 0.0, **fields})

    @property
    def is_ideal(self) -> bool:
        """No delay, no tremor, constant stiffness."""
        return self.reaction_delay_s == 0 and self.tremor_force_n == 0 and self.stiffness_variation == 0


class Hand:
    """What the hand does this step (set by the scenario through :meth:`follow`, or directly).

    ``seed`` is the world's seed (:attr:`sim_backend.world.physics.WorldConfig.seed`) and ``dt_s`` its physics
    step (s): :meth:`pull` must be called once per physics step, since it keeps the history of the handle
    for the reaction delay and advances the tremor and the stiffness wander by ``dt_s`` each call.
    """

    def __init__(self, seed: int = 0, dt_s: float = 1e-3) -> None:
        if not (math.isfinite(dt_s) and dt_s > 0):
            raise HandConfigError(f"the hand's physics step dt_s must be positive (s), got {dt_s!r}")
        self.dt_s = dt_s
        self.seed = seed
        self.grasped = False
        """Holding the handle."""
        self.target = np.zeros(3)
        """Where the hand is (m, base frame); the spring pulls the handle towards it."""
        self.velocity = np.zeros(3)
        """Hand velocity (m/s, base frame), for the damper."""
        self.turn_rad = 0.0
        """Wrist turn since the grasp about the tool z axis (rad); a torsional spring acts on the
        difference between it and the tool's own turn."""
        self.turn_rate = 0.0
        """Its rate (rad/s)."""
        self.grasp_rotation: np.ndarray | None = None
        """The tool's orientation when the hand took the handle: the grip's zero twist (set by :meth:`pull`)."""
        self.push_force: np.ndarray | None = None
        """In a ``push``: the force the person applies whatever the handle does (N, base frame); None
        when the hand follows a target through its spring."""
        self.push_torque_nm = 0.0
        """In a ``push``: the torque about the tool z axis (N·m)."""
        self.steps = 0
        """Calls of :meth:`pull` so far (physics steps)."""
        self.stiffness_factor = 1.0
        """This step's stiffness over nominal (1 ± ``stiffness_variation``)."""
        self.tremor = np.zeros(3)
        """This step's tremor force (N, base frame)."""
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
        self._delay_steps = 0
        self._hist: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray] | None = None

    # --- what the scenario says ------------------------------------------------------------------

    def follow(self, command) -> None:
        """Take position, velocity, wrist turn and any push from a :class:`sim_backend.world.scenario.HandCommand`."""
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
        self._op = op
        self._delay_steps = int(round(op.reaction_delay_s / self.dt_s))
        self._hist = None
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
        if op.tremor_force_n > 0 and hi >= 0.5 / self.dt_s:
            raise HandConfigError(f"operator.tremor_band_hz {op.tremor_band_hz!r} reaches the Nyquist frequency "
                                  f"of the {1 / self.dt_s:g} Hz physics step")
        self._omega = 2.0 * math.pi * self._rng.uniform(lo, hi, (3, TREMOR_COMPONENTS))
        self._phase = self._rng.uniform(0.0, 2.0 * math.pi, (3, TREMOR_COMPONENTS))
        self._amp = op.tremor_force_n * math.sqrt(2.0 / TREMOR_COMPONENTS)  # RMS of Σ a·sin = a·√(n/2)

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
        if op.tremor_force_n > 0:
            self.tremor = self._amp * np.sin(self._omega * t + self._phase).sum(axis=1)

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

        Following a target: the spring-damper on the handle as the hand sees it (``delayed_fraction`` of
        it ``reaction_delay_s`` late, the rest at once), capped at ``max_force_n``, and the torsional grip, capped at ``max_torque_nm``, both at this
        step's stiffness; in a push: the scripted force and torque. The tremor is added to either.
        Arguments are the handle's true state now (m, m/s, tool rotation in the base frame, rad/s).
        """
        if op is not self._op:
            self._configure(op)
        self._advance(op)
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
