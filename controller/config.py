"""Controller configuration: typed dataclasses loaded from TOML.

A *profile* is a TOML file whose tables mirror the dataclasses below (``[level1]``, ``[safety]`` …).
The default profile, ``controller/profiles/paper.toml``, is the parameter set of the paper's §8.2.
Load a profile with :func:`load_config`; override any field by its dotted name, e.g.
``load_config(overrides={"level1.max_dev_deg": [2, 2, 2]})`` or, from the CLI,
``--set level1.max_dev_deg=[2,2,2]``. Unknown fields, wrong types and out-of-range values are
refused with a :class:`~contract.errors.ConfigError` that names the field.

Units: SI and radians inside the controller; angles at this surface are in degrees and the field
names say so (``_deg``, ``_deg_s``).
"""

from __future__ import annotations

import dataclasses
import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Mapping

from contract.errors import ConfigError
from contract.limits import SafetyLimits
from contract.settings import load_toml

PROFILES_DIR: Path = Path(__file__).resolve().parent / "profiles"
PAPER_PROFILE: Path = PROFILES_DIR / "paper.toml"
AXES: tuple[str, ...] = ("roll", "pitch", "yaw")
VELOCITY_SOURCES: tuple[str, ...] = ("position", "reported")


@dataclass(frozen=True)
class ToolConfig:
    """Where the tool frame is: right_hand → sensor → tool."""

    sensor_xyz_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    """Sensor frame origin in the right_hand frame (m)."""
    sensor_rpy_deg: tuple[float, float, float] = (0.0, 0.0, 0.0)
    """Sensor frame orientation in the right_hand frame, roll-pitch-yaw (deg)."""
    tool_xyz_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    """Tool frame origin in the sensor frame (m); the pose is controlled and the wrench expressed here."""
    tool_rpy_deg: tuple[float, float, float] = (0.0, 0.0, 0.0)
    """Tool frame orientation in the sensor frame, roll-pitch-yaw (deg)."""
    load_mass_kg: float = 0.0
    """Mass the sensor carries (tool plate and payload, kg), for the tool-load compensation of
    :mod:`controller.tool_load`: its weight and inertia are taken out of the wrench, so neither
    drives level 2. 0 = no compensation (the paper's controller). Weigh the tool or take it from CAD."""
    load_com_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    """That mass's centre of mass in the tool frame (m)."""
    load_accel_filter_hz: float = 2.0
    """Cutoff of the first-order low-pass on the load's estimated acceleration (Hz), for the inertial
    part of the compensation; 0 = gravity only."""

    def validate(self) -> None:
        _non_negative("load_mass_kg", self.load_mass_kg)
        _non_negative("load_accel_filter_hz", self.load_accel_filter_hz)
        if not all(math.isfinite(v) for v in self.load_com_m):
            raise ConfigError("load_com_m", f"must be finite, got {self.load_com_m}")


@dataclass(frozen=True)
class GuardConfig:
    """Level 0, above the paper's level 1: one-side SMC on the robot's own limits — joint limits,
    reach (the stretched, singular posture), the tool's radius around the shoulder, and fences."""

    enabled: bool = True
    """Include the guard level."""
    margin_deg: float = 5.0
    """Keep-out margin inside each URDF joint limit (deg)."""
    k: float = 0.1
    """Approaching parameter K of φ = σ + K·σ̇ (s), for every guard constraint; a joint-limit row
    uses at least its joint's v_max/a_max (the safety layer's limits), the time that joint needs to
    brake from full speed, so the row takes over early enough to stop within the acceleration
    limit (j6: 0.38 s; at K = 0.1 a wrist spun by the operator's yaw torque reached its margin at
    1 rad/s and the guard's brake took the tool to 0.5 m/s)."""
    w: float = 1.0
    """Switching-gain weight of the joint-limit rows (rad)."""
    u_plus: float = 0.2
    """Switching gain u⁺; an active row decelerates at w·u⁺/K in its own units (rad/s² for joints)."""
    predictive: bool = True
    """Predictive activation (see controller.law.one_side): a row about to cross its bound
    within one tick is held on it, a row in force returns at the rate that reaches its bound within
    the tick, and the operator's push is held back by the barrier of ``safety.approach_time_s``."""
    reach: bool = True
    """Include the reach constraint: the smallest singular value of [J_v; L·J_ω] stays above a floor
    (a backstop near singular postures the radius does not cover, e.g. of the wrist)."""
    min_singular_value: float = 0.05
    """Floor of that singular value (m/rad). Sawyer's neutral pose has 0.11; straightening the elbow
    (right_j3 → 0) takes it to ≈ 0.02, where roll and pitch are lost."""
    singular_length_m: float = 0.3
    """L: the length that scales the angular rows, so one number covers translation and rotation (m)."""
    w_reach: float = 0.1
    """Switching-gain weight of the reach row (m/rad)."""
    max_radius_m: float = 0.78
    """Largest distance of the tool frame origin from the shoulder (right_j1's origin), m; 0 = none.
    The elbow straightens at ≈ 0.81 m with the default tool."""
    fence_planes: tuple[tuple[float, float, float, float], ...] = ()
    """Planes (nx, ny, nz, d) in the base frame: the tool origin stays where n·p ≥ d (n is normalised).
    A table top at height h with 5 cm clearance is (0, 0, 1, h + 0.05)."""
    fence_box_m: tuple[float, ...] = ()
    """A box (x_min, y_min, z_min, x_max, y_max, z_max) in the base frame the tool origin stays inside
    (m); empty = none."""
    w_workspace: float = 0.25
    """Switching-gain weight of the radius and fence rows (m): they decelerate at w·u⁺/K (m/s²)."""

    def validate(self) -> None:
        _positive("margin_deg", self.margin_deg)
        _positive("k", self.k)
        _positive("w", self.w)
        _positive("u_plus", self.u_plus)
        _positive("min_singular_value", self.min_singular_value)
        _positive("singular_length_m", self.singular_length_m)
        _positive("w_reach", self.w_reach)
        _non_negative("max_radius_m", self.max_radius_m)
        _positive("w_workspace", self.w_workspace)
        for i, plane in enumerate(self.fence_planes):
            if not math.isfinite(sum(plane)) or math.hypot(*plane[:3]) < 1e-9:
                raise ConfigError(f"fence_planes[{i}]", f"needs a finite, non-zero normal (nx, ny, nz, d), got {plane}")
        if self.fence_box_m:
            b = self.fence_box_m
            if len(b) != 6 or not all(math.isfinite(x) for x in b) or any(b[i] >= b[i + 3] for i in range(3)):
                raise ConfigError("fence_box_m", f"must be (x_min, y_min, z_min, x_max, y_max, z_max) with min < max, got {b}")

    def fences(self) -> list[tuple[tuple[float, float, float], float, str]]:
        """Every fence as (unit normal, offset, name): the planes, then the box's six faces."""
        out = []
        for i, (nx, ny, nz, d) in enumerate(self.fence_planes):
            norm = math.sqrt(nx * nx + ny * ny + nz * nz)
            out.append(((nx / norm, ny / norm, nz / norm), d / norm, f"plane{i}"))
        if self.fence_box_m:
            lo, hi = self.fence_box_m[:3], self.fence_box_m[3:]
            for axis, name in enumerate("xyz"):
                n = [0.0, 0.0, 0.0]
                n[axis] = 1.0
                out.append((tuple(n), lo[axis], f"box_{name}_min"))
                n = [0.0, 0.0, 0.0]
                n[axis] = -1.0
                out.append((tuple(n), -hi[axis], f"box_{name}_max"))
        return out


@dataclass(frozen=True)
class Level1Config:
    """Level 1: orientation bounds (25)–(27) through the one-side SMC (30)."""

    axes: tuple[str, ...] = ("roll", "pitch")
    """Constrained orientation angles, any subset of roll, pitch, yaw."""
    ref_deg: tuple[float, float, float] = (180.0, 0.0, 0.0)
    """Reference roll, pitch, yaw α_ref, β_ref, γ_ref (deg); entries of unconstrained axes are unused."""
    max_dev_deg: tuple[float, float, float] = (1.0, 1.0, 1.0)
    """Allowed absolute deviation α_max, β_max, γ_max (deg)."""
    k: tuple[float, float, float] = (0.05, 0.05, 0.05)
    """Approaching parameters K₁ per axis (s)."""
    w: tuple[float, float, float] = (1.0, 1.0, 1.0)
    """Initial switching-gain weights W₁ per axis."""
    mu: tuple[float, float, float] = (0.0, 0.0, 0.0)
    """ASG adaptation speed μ₁ per axis (1/s); 0 keeps W₁ fixed (the paper's choice)."""
    w_floor: tuple[float, float, float] = (0.1, 0.1, 0.1)
    """Positive lower bound of the adapted W₁."""
    u_plus: float = 0.005
    """Switching gain u₁⁺ (rad/s² · s = rad/s, the units of K·σ̈)."""
    asg_window: int = 1
    """Relaxed commutation: ticks allowed to cross the boundary before W grows (§3.7); 1 = eq. (21)."""
    predictive: bool = True
    """Predictive activation (not in the paper, see controller.law.one_side): rows that the
    lower levels would push across the boundary within one tick are taken by level 1 first, a row in
    force returns at the rate that reaches the bound within the tick, and the operator's push is
    held back by the barrier of ``safety.approach_time_s``. False gives the paper's level 1."""

    def validate(self) -> None:
        if not self.axes:
            return
        for a in self.axes:
            if a not in AXES:
                raise ConfigError("axes", f"unknown axis {a!r}; use any of {list(AXES)}")
        if len(set(self.axes)) != len(self.axes):
            raise ConfigError("axes", f"repeated axis in {list(self.axes)}")
        _each(_positive, "max_dev_deg", self.max_dev_deg)
        _validate_one_side_gains(self)


@dataclass(frozen=True)
class Level2Config:
    """Level 2: force guidance (33) and yaw-torque guidance (35) through the one-side SMC (38)."""

    f_l0_n: float = 2.0
    """Threshold F_l,0 of the linear force magnitude (N)."""
    f_gamma0_nm: float = 0.2
    """Threshold F_γ,0 of the torque about the tool z axis (N·m)."""
    guide_yaw: bool = True
    """Include the yaw-torque constraint (35); only possible when level 1 does not constrain yaw."""
    k: tuple[float, float] = (0.05, 0.05)
    """Approaching parameters K₂ for (force, torque) (s)."""
    w: tuple[float, float] = (5.0, 4.0)
    """Initial weights W̄₂ = W₂/K_s for (force, torque); the stiffness is folded in, eq. (40)."""
    mu: tuple[float, float] = (0.04, 0.02)
    """ASG adaptation speed μ₂ for (force, torque) (1/s)."""
    w_floor: tuple[float, float] = (0.5, 0.4)
    """Positive lower bound of the adapted W̄₂."""
    u_plus: float = 0.05
    """Switching gain u₂⁺."""
    asg_window: int = 1
    """Relaxed commutation window (ticks), see level 1."""
    min_free_fraction: float = 0.3
    """Level 2 acts only where the levels above leave its rows at least this free (the norm of a row
    projected into their null space over its own norm); a push that the guard mostly blocks is
    ignored instead of being amplified into motion sideways, so the operator feels a wall. Not in
    the paper; 1e-3 (the solver's own tolerance) gives the paper's behaviour."""

    def validate(self) -> None:
        if not 0.0 < self.min_free_fraction < 1.0:
            raise ConfigError("min_free_fraction", f"must be in (0, 1), got {self.min_free_fraction}")
        _positive("f_l0_n", self.f_l0_n)
        _positive("f_gamma0_nm", self.f_gamma0_nm)
        _validate_one_side_gains(self)


@dataclass(frozen=True)
class Level3Config:
    """Level 3: tool speed reduction (42), J·q̈ = −K₃ᵥ·ṗ − sign(ṗ)·u₃⁺."""

    k_v: float = 5.0
    """Velocity gain K₃,ᵥ (1/s)."""
    u_plus: float = 1.0
    """Switching gain u₃⁺ of the conventional SMC term (m/s², rad/s²)."""
    centring_gain: float = 0.0
    """K₃,c (1/s²): adds −K₃,c·wrap(θ − θ_ref) to level 3's rows of level 1's constrained angles, so
    that below the one-sided bound (which lets the angles drift anywhere inside it) the speed
    reduction also pulls them back to their reference, as a spring under K₃,ᵥ's damper: with
    K₃,c = K₃,ᵥ²/4 the angle returns critically damped in ≈ 2/K₃,ᵥ s. It acts in the directions the
    levels above leave free, so it never works against the bound or the push. Not in the paper:
    0 keeps its law (42) exactly."""
    angle_damping: float = 0.0
    """K₃,ω (1/s): adds −K₃,ω·ω to level 3's rows of level 1's constrained angles (ω: the tool's
    measured angular velocity about that axis, the base frame's as in ṗ), a damper on those angles on
    top of K₃ᵥ, which damps every direction of ṗ alike. While level 2 accelerates the tool, the
    joints' servos lag it each by its own amount, and the tool turns about level 1's axes although
    the commanded motion does not; K₃ᵥ = 5 s⁻¹ lets such a turn run 0.6 s (roll 0.8° at experiment
    1's corners), and a stiffer K₃ᵥ brakes the push too. With K₃,c: the angle returns as a spring
    K₃,c under the damper K₃ᵥ + K₃,ω. It acts in the directions the levels above leave free, as the
    centring term does. Not in the paper: 0 keeps its law (42) exactly."""
    min_free_fraction: float = 0.03
    """Level 3 gets only the directions the levels above leave at least this free (a singular value
    of its projected rows over the norm of its own rows). Not in the paper, whose behaviour is the
    solver's 1e-3: when the guard takes a row, directions barely left free were inverted into
    accelerations of 10³ rad/s² that the limits then scaled the whole lower block down for."""

    def validate(self) -> None:
        _positive("k_v", self.k_v)
        _non_negative("u_plus", self.u_plus)
        _non_negative("centring_gain", self.centring_gain)
        _non_negative("angle_damping", self.angle_damping)
        if not 0.0 < self.min_free_fraction < 1.0:
            raise ConfigError("min_free_fraction", f"must be in (0, 1), got {self.min_free_fraction}")


@dataclass(frozen=True)
class Level4Config:
    """Level 4: home posture (43), q̈ = −K₄ᵥ·q̇ + K₄ₚ·(q₀ − q)."""

    k_v: float = 3.0
    """Velocity gain K₄,ᵥ (1/s)."""
    k_p: float = 1.0
    """Position gain K₄,ₚ (1/s²); the paper's pseudo-code line 16 misprints it as K₄,ᵥ."""
    q0_deg: tuple[float, ...] = (0.17, -67.15, -0.12, 124.73, 0.12, 32.32, 190.22)
    """Home configuration q₀ (deg), right_j0 … right_j6."""
    pull_with_push: bool = False
    """Scale the pull home by the operator's push: by min(1, max(‖F_lin‖/F_l,0, |T_z|/F_γ,0)) of
    the wrench level 2 sees, so that it pulls in full while a hand guides the tool and not at all
    while nobody holds it; the damping, −K₄,ᵥ·q̇, stays whole. With the arm left far from q₀ (a
    fast twist turns right_j6 to its guard margin), the paper's pull went on moving the joints at
    0.05–0.1 rad/s for seconds after the release, in what level 3 leaves: the yaw direction it
    drops while the guard holds j6, and its null space, which the elastic, lagging arm does not
    keep exactly. The resting tool crept at 5–15 mm/s (docs/robustness.md). Not in the paper:
    False is its level 4."""

    def validate(self) -> None:
        _non_negative("k_v", self.k_v)
        _non_negative("k_p", self.k_p)
        if len(self.q0_deg) != 7:
            raise ConfigError("q0_deg", f"needs 7 joint angles, got {len(self.q0_deg)}")


@dataclass(frozen=True)
class SafetyConfig(SafetyLimits):
    """The safety layer, always on and outside the paper; its first five fields are
    :class:`SafetyLimits`, which the bridge enforces too."""

    violation_time_s: float = 0.5
    """Protective stop when a level-1 or guard constraint stays beyond its bound by more than the
    excess below for this long (s): the stack can no longer hold it, so carrying on is blind."""
    level1_excess_deg: float = 2.0
    """How far past its level-1 bound an angle may be before that clock runs (deg)."""
    guard_excess_deg: float = 2.0
    """… a joint past its guard margin (deg)."""
    guard_excess_m: float = 0.03
    """… the tool past its radius or a fence (m)."""
    guard_excess_reach: float = 0.03
    """… the smallest singular value below its floor (m/rad)."""
    approach_time_s: float = 0.2
    """The operator's push may bring a row of the guard or of level 1 towards its bound no faster
    than distance / τ, τ the longer of this (s) and the row's Tₛ + K: σ̇ ≤ −σ/τ, a barrier
    condition, so the tool slows down as it nears a wall, a joint limit or the orientation bound,
    and arrives where the one-side SMC can hold it. For levels with predictive activation (their
    ``predictive``); not in the paper, whose experiments stay well inside the workspace."""

    push_return_s: float = 0.0
    """Once the barrier (``approach_time_s``) has held the operator's push back, the push comes back
    to full no faster than from 0 to 1 in this time (s); it is held back at once, whatever this is.
    0 = at once, as the barrier alone does. Not in the paper. Why: the barrier scales the whole push,
    and when the row it held comes into force the push is projected past that row instead, so its
    part along the wall passed whole from one tick to the next (a hand pulling 35 N into the
    workspace's edge threw the tool sideways at 0.21 m/s within two ticks; docs/robustness.md)."""
    reserve_fraction: float = 0.1
    """Share of the joint velocity limits and of the tool speed cap, in [0, 1), that only the guard
    and level 1 may use: the operator's push and the speed reduction stay within the rest, so a
    correction of the load's orientation always finds room, even with the tool at its speed cap."""

    def validate(self) -> None:
        _positive("violation_time_s", self.violation_time_s)
        _positive("approach_time_s", self.approach_time_s)
        if not (math.isfinite(self.push_return_s) and self.push_return_s >= 0.0):
            raise ConfigError("push_return_s", f"must be 0 (at once) or a time > 0 in s, got {self.push_return_s}")
        if not 0.0 <= self.reserve_fraction < 1.0:
            raise ConfigError("reserve_fraction", f"must be in [0, 1), got {self.reserve_fraction}")
        _positive("level1_excess_deg", self.level1_excess_deg)
        _positive("guard_excess_deg", self.guard_excess_deg)
        _positive("guard_excess_m", self.guard_excess_m)
        _positive("guard_excess_reach", self.guard_excess_reach)
        super().validate()


@dataclass(frozen=True)
class PrepositionConfig:
    """The smooth move into the allowed region before the SMC engages (§3.4, §8.2 vii)."""

    enabled: bool = True
    """Pre-position when a tick finds the tool outside the level-1 bounds; if false, refuse to engage."""
    gain: float = 1.5
    """Proportional gain on the orientation error (1/s)."""
    max_rate_deg_s: float = 20.0
    """Cap on each RPY rate during the move (deg/s)."""
    max_accel_deg_s2: float = 40.0
    """Cap on the change of each RPY rate (deg/s²): gives the move its smooth start and end."""
    position_gain: float = 2.0
    """Gain holding the tool position where the move started (1/s)."""
    done_fraction: float = 0.5
    """Engage once every constrained error is below this fraction of its bound, and slow."""
    timeout_s: float = 30.0
    """Protective stop when the move has not finished within this time (s)."""
    integral_gain: float = 0.0
    """K_i (1/s²): adds K_i·∫e_rpy dt to the move's RPY rates, so that a joint velocity loop that
    does not give what it is told (a velocity bias, a stiction band) cannot hold the tool short of
    its goal, which the proportional law alone does by rate / ``gain``. Integrates only while the
    proportional rate is below ``max_rate_deg_s`` (not while the move is far off) and the tool
    turns toward its goal at less than half of it (the move stalls), and saturates at
    ``integral_max_deg_s``. Not in the paper: 0 is its proportional move; K_i =
    ``gain``²/4 places the error's two poles together."""
    integral_max_deg_s: float = 5.0
    """Cap on the integral's part of each RPY rate (deg/s): the largest velocity-loop error the move
    makes up for, and so the most it can overshoot by when the loop is well."""

    def validate(self) -> None:
        _non_negative("integral_gain", self.integral_gain)
        _positive("integral_max_deg_s", self.integral_max_deg_s)
        _positive("gain", self.gain)
        _positive("max_rate_deg_s", self.max_rate_deg_s)
        _positive("max_accel_deg_s2", self.max_accel_deg_s2)
        _non_negative("position_gain", self.position_gain)
        if not 0.0 < self.done_fraction < 1.0:
            raise ConfigError("done_fraction", f"must be in (0, 1), got {self.done_fraction}")
        _positive("timeout_s", self.timeout_s)


HAND_ON_SIGNALS: tuple[str, ...] = ("right_cuff", "right_button_lower", "right_button_upper")
"""The signals of Sawyer's wrist cuff (the IO device ``robot/cuff``) that may stand for "a hand is on"."""


@dataclass(frozen=True)
class OperatorConfig:
    """What tells the controller that a hand is on the tool, besides the wrench."""

    hand_on_signal: str = ""
    """One of the cuff's signals (:data:`HAND_ON_SIGNALS`: ``right_cuff``, the squeeze, or a button) as
    the operator's "hand on", like the enabling device hand-guiding standards ask for: while it says
    off the push is not followed (the wrench reaches the law as zero, so the tool comes to rest where
    it is), and only then may the sensor be re-biased (``[rebias]``). The bridge forwards it
    (``…/robot/cuff``); a tick without a fresh one counts as "off". Empty = not used (the paper's
    controller, and a cell without a cuff): the push is followed whenever it passes F_l,0."""
    signal_timeout_s: float = 0.5
    """A cuff state older than this (s) is none: "hand off" for the push, and no licence for a
    re-bias (the robot publishes the cuff's state at 5 Hz and on a change; the bridge forwards each
    on ``…/robot/cuff`` when the site's ``robot.cuff`` is on)."""

    def validate(self) -> None:
        if self.hand_on_signal and self.hand_on_signal not in HAND_ON_SIGNALS:
            raise ConfigError("hand_on_signal", f"must be empty (no signal) or one of {list(HAND_ON_SIGNALS)}, "
                              f"got {self.hand_on_signal!r}")
        _positive("signal_timeout_s", self.signal_timeout_s)


@dataclass(frozen=True)
class RebiasConfig:
    """The controller's own re-bias of the sensor while nobody holds the handle
    (:mod:`controller.rebias`). The box is biased at start and after pre-positioning; between grasps
    its bias drifts (the Gamma by tenths of a newton in minutes, reference §3.3), and level 2 cannot
    tell a drift past F_l,0 from a hand. Not in the paper: off there."""

    enabled: bool = False
    """Re-bias when a window finds the hand off (below); False = the wrench as the box gives it."""
    window_s: float = 1.0
    """The window over which the tool must rest and the wrench be steady (s); it is also the hold
    time: one re-bias per window at most."""
    rest_joint_speed_rad_s: float = 0.01
    """At rest: every joint slower than this through the whole window (rad/s; 0.01 rad/s is a few
    mm/s at the tool)."""
    noise_n: tuple[float, float, float] = (0.0125, 0.0125, 0.025)
    """The sensor's white noise, 1σ per force axis (N, tool frame): the Gamma's resolution
    (reference §3), or ``cotrans identify``'s measured floor."""
    noise_nm: tuple[float, float, float] = (0.00075, 0.00075, 0.00075)
    """… per torque axis (N·m)."""
    spread_factor: float = 2.0
    """Without a hand-on signal saying off (which makes the test moot), steady: each axis's standard
    deviation over the window at most this many times its noise. A
    hand at rest on the handle trembles at ≈ 0.03 N RMS per axis, more as it pushes (reference §4),
    above twice the Gamma's 0.0125 N."""
    max_step_n: float = 0.5
    """Without a hand-on signal, one re-bias may move the offset by at most this much force (N); a
    window farther from the offset is a hand or a load the model lacks, and is left alone. Keep it
    well under ``level2.f_l0_n``."""
    max_step_nm: float = 0.05
    """… and this much torque (N·m); keep it under ``level2.f_gamma0_nm``."""
    max_offset_n: float = 6.0
    """Without a hand-on signal, the offset may grow to at most this much force in all since the box's
    last bias (N); past it the controller stops re-biasing and says so in its status: bias the sensor
    with no hand on it (the ``ft/bias`` query, which the controller asks at start and after
    pre-positioning)."""
    max_offset_nm: float = 0.5
    """… and this much torque (N·m)."""

    def validate(self) -> None:
        _positive("window_s", self.window_s)
        _positive("rest_joint_speed_rad_s", self.rest_joint_speed_rad_s)
        _each(_positive, "noise_n", self.noise_n)
        _each(_positive, "noise_nm", self.noise_nm)
        if not (math.isfinite(self.spread_factor) and self.spread_factor >= 1.0):
            raise ConfigError("spread_factor", f"must be ≥ 1 (a multiple of the noise), got {self.spread_factor}")
        for name in ("max_step_n", "max_step_nm", "max_offset_n", "max_offset_nm"):
            _positive(name, getattr(self, name))
        if self.max_step_n > self.max_offset_n or self.max_step_nm > self.max_offset_nm:
            raise ConfigError("max_step_n", "one re-bias cannot move the offset farther than the whole offset may go: "
                              "keep max_step_n ≤ max_offset_n and max_step_nm ≤ max_offset_nm")


@dataclass(frozen=True)
class ControllerConfig:
    """Everything the controller core needs; the paper's §8.2 values are the defaults."""

    ts_s: float = 0.02
    """Control period Tₛ (s)."""
    rank_tolerance: float = 1e-3
    """Truncation of the priority solver, relative to each level's ‖A‖_F; same for inverse and projector."""
    wrench_filter_hz: float = 10.0
    """Cut-off of a first-order low-pass on the wrench before Ḟ is taken (Hz); 0 = use it as received
    (the Net F/T already filters, 73 Hz in the paper). §8.1's first step sets this as high as keeps
    the noise out, and below f_SM = 25 Hz but above the kinematic bandwidth f_KC ≈ f_SM/4."""
    velocity_filter_hz: float = 5.0
    """The joint velocity q̇ the levels use (σ̇, the speed reduction, the home posture): the last
    command plus the measured velocity's deviation from it, low-passed at this cut-off (Hz); 0 =
    the measured velocity as it comes. An encoder's differentiated velocity carries noise that the
    one-side SMC and u₃⁺·sign(ṗ) turn into motion; the command has none, and what the robot does
    differently (lag, the hand bending the elastic joints) still comes through below the cut-off,
    which stays under the kinematic bandwidth f_KC (§8.1, about f_SM/4)."""
    velocity_source: str = "position"
    """Where that measured velocity comes from. ``position`` (not in the paper): the difference of
    successive joint-position samples over their header stamps, a mean over the sample interval; an
    encoder's positions are fine (Sawyer: ≈ 12 µrad) where its differentiated velocity is noisy, and
    on the realistic plant that noise, chased by level 3, moved the resting tool (``docs/robustness.md``
    has the travel with either source). ``reported``: the velocity field the robot sends, as the paper uses it.
    A sample without a usable stamp (the same stamp with new positions, a gap over 0.1 s, the first
    one) falls back to the reported velocity; one within 4 ms of the last keeps the last velocity."""
    tool: ToolConfig = field(default_factory=ToolConfig)
    guard: GuardConfig = field(default_factory=GuardConfig)
    level1: Level1Config = field(default_factory=Level1Config)
    level2: Level2Config = field(default_factory=Level2Config)
    level3: Level3Config = field(default_factory=Level3Config)
    level4: Level4Config = field(default_factory=Level4Config)
    safety: SafetyConfig = field(default_factory=SafetyConfig)
    preposition: PrepositionConfig = field(default_factory=PrepositionConfig)
    operator: OperatorConfig = field(default_factory=OperatorConfig)
    rebias: RebiasConfig = field(default_factory=RebiasConfig)

    def validate(self) -> None:
        """The top-level fields and the sections' relations; each section validates itself first
        (:func:`contract.settings.validate_settings`, which :func:`load_config` runs)."""
        _positive("ts_s", self.ts_s)
        if not 0.0 < self.rank_tolerance < 1.0:
            raise ConfigError("rank_tolerance", f"must be in (0, 1), got {self.rank_tolerance}")
        _non_negative("wrench_filter_hz", self.wrench_filter_hz)
        _non_negative("velocity_filter_hz", self.velocity_filter_hz)
        if self.velocity_source not in VELOCITY_SOURCES:
            raise ConfigError("velocity_source", f"must be one of {VELOCITY_SOURCES}, got {self.velocity_source!r}")
        if "yaw" in self.level1.axes and self.level2.guide_yaw:
            raise ConfigError(
                "level2.guide_yaw",
                "level1.axes constrains yaw, so the operator cannot also guide it; set guide_yaw = false",
            )
        if self.rebias.enabled and (self.rebias.max_step_n >= self.level2.f_l0_n
                                    or self.rebias.max_step_nm >= self.level2.f_gamma0_nm):
            raise ConfigError("rebias.max_step_n", "one re-bias must move the offset by less than level 2's thresholds "
                              f"(F_l,0 {self.level2.f_l0_n} N, F_γ,0 {self.level2.f_gamma0_nm} N·m), or a hand "
                              "resting below them could be taken for bias; lower rebias.max_step_n / max_step_nm")


def _positive(name: str, value: float) -> None:
    if not (math.isfinite(value) and value > 0.0):
        raise ConfigError(name, f"must be a positive finite number, got {value}")


def _non_negative(name: str, value: float) -> None:
    if not (math.isfinite(value) and value >= 0.0):
        raise ConfigError(name, f"must be a finite number ≥ 0, got {value}")


def _each(check: Callable[[str, float], None], name: str, values: tuple[float, ...]) -> None:
    for i, v in enumerate(values):
        check(f"{name}[{i}]", v)


def _validate_one_side_gains(section: Level1Config | Level2Config) -> None:
    """The fields levels 1 and 2 share: K, W, μ, the W floor, u⁺ and the ASG window."""
    _each(_positive, "k", section.k)
    _each(_positive, "w", section.w)
    _each(_non_negative, "mu", section.mu)
    _each(_positive, "w_floor", section.w_floor)
    _positive("u_plus", section.u_plus)
    _at_least_one("asg_window", section.asg_window)


def _at_least_one(name: str, value: int) -> None:
    if value < 1:
        raise ConfigError(name, f"must be ≥ 1, got {value}")


# --- loading -------------------------------------------------------------------------------------


def load_config(
    path: Path | str | None = None, overrides: Mapping[str, Any] | None = None
) -> ControllerConfig:
    """Load a controller profile (default: the paper's §8.2 set), apply overrides and validate."""
    return load_toml(ControllerConfig, path, overrides)


def default_config() -> ControllerConfig:
    """The paper profile."""
    return load_config(PAPER_PROFILE)


def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, (tuple, list)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    return repr(v)


def profile_as_toml(config: Any) -> str:
    """Render a ControllerConfig as TOML (top-level fields first, then one table per section)."""
    top, sections = [], []
    for f in dataclasses.fields(config):
        value = getattr(config, f.name)
        if dataclasses.is_dataclass(value):
            body = "\n".join(f"{g.name} = {_toml_value(getattr(value, g.name))}" for g in dataclasses.fields(value))
            sections.append(f"[{f.name}]\n{body}")
        else:
            top.append(f"{f.name} = {_toml_value(value)}")
    return "\n".join(top) + "\n\n" + "\n\n".join(sections) + "\n"
