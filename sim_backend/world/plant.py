"""Sawyer's joints as Intera's velocity mode runs them: a velocity loop that closes on torque, series
elastic actuators, gravity compensation from an imperfect model, friction, and encoders.

Per joint, in link-side units (rad, rad/s, N·m): the motor angle θ is the gear's output angle (the
rotor angle over the gear ratio) and the motor inertia J_m the rotor's reflected through the gear.
Every physics step (1 kHz, Intera's motor loop) :func:`servo_step` computes, from the encoder's q̂
and v̂ (see :class:`JointStatesConfig`):

* velocity loop (Intera's ``VelocityController7DOF`` on the robot PC):
  ``e = v_ref − v̂``, ``τ_d = K_v·e + K_i·∫e dt + g̃(q̂)``, clamped to ±τ_max; g̃ is the gravity
  torque of a model whose masses are off by :attr:`GravityModelConfig.mass_error`, refreshed at
  :attr:`GravityModelConfig.rate_hz`;
* torque loop (the joint board, on the spring's deflection):
  ``τ_s = K·(θ − q) + D·(θ̇ − q̇)``, ``τ_m = τ_d + α·(τ_d − τ_s) − B_t·(θ̇ − q̇)``, clamped to ±τ_max;
* motor: ``J_m·θ̈ = τ_m − τ_s − τ_f(θ̇)`` with Coulomb, viscous and static friction, integrated
  semi-implicitly (the spring and the friction implicit in the new θ̇, so stiff springs and sticking
  are stable at 1 kHz);
* link: PyBullet integrates ``M(q)·q̈ + c + g = τ_s + Jᵀ·F_hand`` with the spring torque applied
  in TORQUE_CONTROL (:class:`sim_backend.world.physics.SawyerWorld`).

The velocity loop's gains come from its bandwidth target: for a PI loop on an inertia M,
``T(s) = (K_v·s + K_i) / (M·s² + K_v·s + K_i)``; with ``K_v = 2ζ·ω_n·M``, ``K_i = ω_n²·M`` its
−3 dB frequency is ``ω_n·√x`` with ``x = 1 + 2ζ² + √((1 + 2ζ²)² + 1)``, so ``ω_n`` follows from the
target and ζ. M is the diagonal of the joint-space inertia (CRBA, Pinocchio) of the nominal arm at
Sawyer's neutral pose plus what the motor adds through the torque loop, ``J_m / (1 + α)``. The
torque loop's damping ``B_t`` gives its error dynamics (natural frequency ``√((1 + α)·K / J_m)``)
the damping ratio :attr:`ElasticityConfig.torque_damping_ratio`.

``docs/plant.md`` justifies every default; [E] there marks an estimate.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numba
import numpy as np
import pinocchio as pin

from contract.errors import ConfigError
from contract.robot import NEUTRAL_POSE, SAWYER_URDF

NJ = 7
"""Arm joints."""

SERVO_MODELS = ("torque", "lag")
"""``torque``: the velocity loop on torque with series elasticity (the realistic plant); ``lag``: a
first-order lag in front of PyBullet's velocity motors (the ideal plant)."""


def _seven(name: str, values: tuple[float, ...], allow_zero: bool = False) -> None:
    if len(values) != NJ:
        raise ConfigError(name, f"needs {NJ} entries (one per joint), got {len(values)}")
    for i, v in enumerate(values):
        if not (v >= 0.0 if allow_zero else v > 0.0) or not math.isfinite(v):
            raise ConfigError(f"{name}[{i}]", f"must be {'≥ 0' if allow_zero else 'positive'}, got {v}")


@dataclass(frozen=True)
class VelocityLoopConfig:
    """The robot's joint velocity loop, and the velocity-level disturbances a scenario's
    ``[disturbances]`` table sets (``noise_rad_s``, ``bias_rad_s``, ``stiction_rad_s``, ``bandwidth_hz``),
    which act on either servo model."""

    model: str = "torque"
    """``torque`` (Intera's velocity loop closing on torque through series-elastic joints) or ``lag``
    (the ideal plant: a first-order lag, then PyBullet's velocity motors hold the lagged reference)."""
    bandwidth_hz: float = 30.0
    """Bandwidth target of the loop (Hz), the paper's f_RC ≈ 30 Hz (§8.2 ii). ``torque``: the PI gains
    are derived from it (−3 dB of the PI loop on the joint's inertia); ``lag``: the lag's corner."""
    damping_ratio: float = 2.0
    """ζ of the PI velocity loop on the joint inertia (``torque`` only). 2 puts the PI's zero a decade
    below the bandwidth: the response is nearly first order (as the paper models f_RC) and the
    integral still takes out the gravity model's error within ≈ 0.1 s."""
    torque_scale: float = 1.0
    """Motor torque available as a multiple of the URDF effort limit. ``torque``: 1, the limits as
    published; ``lag`` (ideal plant): 3, so the velocity motors never limit the tracking."""
    stiction_rad_s: float = 0.0
    """Commands below this magnitude do not move a joint, larger ones lose this much (rad/s): a
    deadband on the velocity reference."""
    bias_rad_s: tuple[float, ...] = (0.0,) * NJ
    """A constant error added to each joint's velocity reference (rad/s), as a miscalibrated loop has."""
    noise_rad_s: float = 0.0
    """Standard deviation of white noise added to each joint's velocity reference per physics step (rad/s)."""
    robot_path_delay_s: float = 0.002
    """How long a command takes inside the robot, from the joint-command listener that stores it to the
    joint boards that execute it (s): Rethink's "Arm Control Systems" timing list gives ≈ 1 ms from the
    Joint Control Listener to the Motor Controller (its 1 kHz real-time loop picks the latest stored
    command up) and ≈ 1 ms more to the Joint Control Boards, 2 ms in all (docs/plant.md §1). The ROS
    publish before the listener (≈ 1.6 ms in the same list) is not here: in the full stack it is the
    sender's real cost on the sockets. A property of the robot, so a lockstep run (which sets the command
    on the world directly) and the emulated robot node get the same path. 0 in the ideal plant."""
    command_delay_s: float = 0.0
    """Extra delay on top of the robot's own path (s): the network, a busy moment on the cell PC. Each
    command reaches the joints' loops ``command_delay_s + robot_path_delay_s`` after it is given. 0 in
    both plants (the full stack's transport brings its own); the robustness matrix tries 10–40 ms."""

    def validate(self) -> None:
        if self.model not in SERVO_MODELS:
            raise ConfigError("model", f"must be one of {list(SERVO_MODELS)}, got {self.model!r}")
        if not self.bandwidth_hz > 0:
            raise ConfigError("bandwidth_hz", f"must be positive, got {self.bandwidth_hz}")
        if self.model == "torque" and not math.isfinite(self.bandwidth_hz):
            raise ConfigError("bandwidth_hz", "must be finite for the torque model")
        if not self.damping_ratio > 0:
            raise ConfigError("damping_ratio", f"must be positive, got {self.damping_ratio}")
        if not self.torque_scale > 0:
            raise ConfigError("torque_scale", f"must be positive, got {self.torque_scale}")
        if len(self.bias_rad_s) != NJ:
            raise ConfigError("bias_rad_s", f"needs {NJ} entries, got {len(self.bias_rad_s)}")
        for name in ("stiction_rad_s", "noise_rad_s"):
            if not getattr(self, name) >= 0:
                raise ConfigError(name, f"must be ≥ 0, got {getattr(self, name)}")
        if not 0.0 <= self.command_delay_s <= 1.0:
            raise ConfigError("command_delay_s", f"must be 0–1 s, got {self.command_delay_s}")
        if not 0.0 <= self.robot_path_delay_s <= 0.1:
            raise ConfigError("robot_path_delay_s", f"must be 0–0.1 s, got {self.robot_path_delay_s}")


@dataclass(frozen=True)
class GravityModelConfig:
    """The gravity compensation Intera adds to the velocity loop's torque (``torque`` model only)."""

    mass_error: float = -0.03
    """Relative error of the model's link masses (and inertias) against the simulated arm's: −0.03 is
    a model 3 % light, so the compensation falls a little short, as Rethink's own simulator "just
    barely" fails to hold the arm (sawyer_simulator PR #35) [E]."""
    rate_hz: float = 100.0
    """How often the model's torques are recomputed (Hz); Rethink's simulator runs KDL at 100 Hz."""
    includes_tool: bool = False
    """Include the tool plate and payload in the model (a configured payload); by default the robot
    knows only its own arm."""

    def validate(self) -> None:
        if not -0.9 < self.mass_error < 10.0:
            raise ConfigError("mass_error", f"must be in (−0.9, 10), got {self.mass_error}")
        if not self.rate_hz > 0:
            raise ConfigError("rate_hz", f"must be positive, got {self.rate_hz}")


@dataclass(frozen=True)
class ElasticityConfig:
    """The series-elastic actuator of each joint: a spring-damper between motor and link, and the
    joint board's torque loop on the spring's deflection (``torque`` model only)."""

    stiffness_nm_rad: tuple[float, ...] = (1200.0, 1200.0, 600.0, 600.0, 135.0, 135.0, 135.0)
    """Spring stiffness K per joint (N·m/rad): the middle of the ranges estimated from 3–6° of
    deflection at full torque (80, 40, 9 N·m) [E]."""
    damping_ratio: float = 0.1
    """Damping of the spring itself as a ratio of critical for motor and link on it:
    ``D = 2ζ·√(K·J_m·M/(J_m + M))`` (N·m·s/rad) [E]."""
    rotor_inertia_kg_m2: tuple[float, ...] = (0.4, 0.4, 0.15, 0.15, 0.03, 0.03, 0.03)
    """Motor rotor inertia reflected through the gear, J_m = J_rotor·N² (kg·m²) [E]."""
    torque_gain: float = 20.0
    """α: proportional gain of the torque loop on the spring torque's error (dimensionless). The
    loop's error dynamics have the natural frequency √((1 + α)·K/J_m), 40–49 Hz at the defaults, so
    a softer spring makes a slower torque loop. Above ≈ 30 the wrist (J_m ≫ link inertia) rings at
    8–10 Hz with the velocity loop (measured: gain 9 at α = 50)."""
    torque_damping_ratio: float = 0.7
    """Damping ratio of the torque loop's error dynamics (sets B_t)."""

    def validate(self) -> None:
        _seven("stiffness_nm_rad", self.stiffness_nm_rad)
        _seven("rotor_inertia_kg_m2", self.rotor_inertia_kg_m2)
        if not self.damping_ratio >= 0:
            raise ConfigError("damping_ratio", f"must be ≥ 0, got {self.damping_ratio}")
        if not self.torque_gain >= 0:
            raise ConfigError("torque_gain", f"must be ≥ 0, got {self.torque_gain}")
        if not self.torque_damping_ratio >= 0:
            raise ConfigError("torque_damping_ratio", f"must be ≥ 0, got {self.torque_damping_ratio}")


@dataclass(frozen=True)
class FrictionConfig:
    """Friction of each motor and gear, acting on θ̇ before the spring (``torque`` model only); the
    torque loop takes most of it out of what the link feels, as it does on an SEA."""

    coulomb_nm: tuple[float, ...] = (1.6, 1.6, 0.8, 0.8, 0.18, 0.18, 0.18)
    """Sliding (Coulomb) friction per joint (N·m): 2 % of the effort limit [E]."""
    static_nm: tuple[float, ...] = (2.0, 2.0, 1.0, 1.0, 0.225, 0.225, 0.225)
    """Breakaway (static) friction per joint (N·m), 1.25 × Coulomb [E]; a motor at rest stays at rest
    until the net torque on it exceeds this."""
    viscous_nm_s_rad: tuple[float, ...] = (2.0, 2.0, 1.0, 1.0, 0.2, 0.2, 0.2)
    """Viscous friction per joint (N·m·s/rad): 2.5 % of the effort limit at 1 rad/s [E]."""

    def validate(self) -> None:
        _seven("coulomb_nm", self.coulomb_nm, allow_zero=True)
        _seven("static_nm", self.static_nm, allow_zero=True)
        _seven("viscous_nm_s_rad", self.viscous_nm_s_rad, allow_zero=True)
        for i, (fc, fs) in enumerate(zip(self.coulomb_nm, self.static_nm)):
            if fs < fc:
                raise ConfigError(f"static_nm[{i}]", f"must be ≥ coulomb_nm ({fc}), got {fs}")


@dataclass(frozen=True)
class JointStatesConfig:
    """The joint positions and velocities the robot reports (and its velocity loop uses)."""

    measured: bool = True
    """Report encoder readings; false reports the simulator's exact q and q̇ (the ideal plant)."""
    publish_hz: float = 100.0
    """Rate of the samples the controller sees in lockstep (Hz): ``/robot/joint_states`` defaults to
    100 Hz. The emulator's Sawyer node samples at its own ``/robot/joint_state_publish_rate``."""
    encoder_counts_per_rev: int = 524_288
    """Position resolution, counts per joint revolution: 2¹⁹ (12 µrad) [E]; 0 = not quantised."""
    position_noise_rad: float = 3e-6
    """White noise on each position reading before quantisation (rad) [E]: dithers the last count."""
    velocity_filter_hz: float = 400.0
    """The velocity is the backward difference of the quantised position at 1 kHz, low-passed at
    this first-order corner (Hz) [E]; 0 = unfiltered. The velocity loop closes on it: at 100 Hz
    the filter's lag (17° at the loop's 30 Hz) let the series-elastic joints ring once the arm
    moved, and experiment 1 in lockstep ran away (roll 179°, a force-limit stop); at 400 Hz it held
    (2.6° / 1.8° with the controller of the same day)."""

    def validate(self) -> None:
        if not self.publish_hz > 0:
            raise ConfigError("publish_hz", f"must be positive, got {self.publish_hz}")
        if self.encoder_counts_per_rev < 0:
            raise ConfigError("encoder_counts_per_rev", f"must be ≥ 0, got {self.encoder_counts_per_rev}")
        if not self.position_noise_rad >= 0:
            raise ConfigError("position_noise_rad", f"must be ≥ 0, got {self.position_noise_rad}")
        if not self.velocity_filter_hz >= 0:
            raise ConfigError("velocity_filter_hz", f"must be ≥ 0, got {self.velocity_filter_hz}")


@dataclass(frozen=True)
class ServoParts:
    """The parts of the ``torque`` servo model (grouped for :class:`SeriesElasticServo`)."""

    loop: VelocityLoopConfig = field(default_factory=VelocityLoopConfig)
    gravity: GravityModelConfig = field(default_factory=GravityModelConfig)
    elasticity: ElasticityConfig = field(default_factory=ElasticityConfig)
    friction: FrictionConfig = field(default_factory=FrictionConfig)


def bandwidth_factor(zeta: float) -> float:
    """ω₋₃dB / ω_n of ``(2ζω_n·s + ω_n²) / (s² + 2ζω_n·s + ω_n²)``, the PI loop on an inertia."""
    a = 1.0 + 2.0 * zeta * zeta
    return math.sqrt(a + math.sqrt(a * a + 1.0))


def nominal_inertia_diagonal(q: tuple[float, ...] = NEUTRAL_POSE) -> np.ndarray:
    """Diagonal of the joint-space inertia of the nominal arm (the project's URDF, no tool) at ``q``
    (kg·m²), by Pinocchio's CRBA: what the manufacturer tunes its loops on."""
    model = pin.buildModelFromUrdf(str(SAWYER_URDF))
    data = model.createData()
    return np.diag(pin.crba(model, data, np.asarray(q, dtype=float))).copy()


def velocity_gains(loop: VelocityLoopConfig, elasticity: ElasticityConfig,
                   inertia: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(K_v in N·m·s/rad, K_i in N·m/rad) per joint for the loop's bandwidth target."""
    m = nominal_inertia_diagonal() if inertia is None else np.asarray(inertia, dtype=float)
    m_eff = m + np.asarray(elasticity.rotor_inertia_kg_m2) / (1.0 + elasticity.torque_gain)
    wn = 2.0 * math.pi * loop.bandwidth_hz / bandwidth_factor(loop.damping_ratio)
    return 2.0 * loop.damping_ratio * wn * m_eff, wn * wn * m_eff


HOLD_LOOP_SEPARATION = 4.0
"""The command timeout's position hold runs a P loop on the encoder angle in front of the velocity
loop, with a bandwidth this many times below the velocity loop's (the usual cascade separation of
3–5). 4 has a reason besides: around a first-order velocity loop of bandwidth ω_b, the position loop
``v_ref = K_p·(q_hold − q̂)`` with ``K_p = ω_b/4`` is exactly critically damped
(``s² + ω_b·s + ω_b²/4``). Around the ``torque`` model's PI velocity loop the integral then acts on
the position error, so a steady external torque leaves no steady angle error (within the torque limits)."""


def hold_gain(loop: VelocityLoopConfig, dt: float) -> float:
    """K_p of the timeout's position hold (rad/s per rad of angle error, i.e. 1/s): 2π·``bandwidth_hz``
    / :data:`HOLD_LOOP_SEPARATION`. An infinite bandwidth (the ``lag`` model with no lag) takes a
    quarter of the physics rate instead, which settles a step's error geometrically in a few steps."""
    if math.isfinite(loop.bandwidth_hz):
        return 2.0 * math.pi * loop.bandwidth_hz / HOLD_LOOP_SEPARATION
    return 0.25 / dt


class GravityModel:
    """Intera's gravity torques: Pinocchio's generalized gravity of the arm with its masses scaled.

    Args:
        config: the model's error and whether it carries the tool.
        tool_inertias: (mass kg, centre of mass in the right_hand frame m, 3×3 inertia about it kg·m²)
            of the tool's parts, added to the last link when ``config.includes_tool``.
        gravity_m_s2: gravity along −z of the base.
    """

    def __init__(self, config: GravityModelConfig,
                 tool_inertias: list[tuple[float, np.ndarray, np.ndarray]] = (),
                 gravity_m_s2: float = 9.81) -> None:
        self.model = model = pin.buildModelFromUrdf(str(SAWYER_URDF))
        model.gravity.linear = np.array([0.0, 0.0, -gravity_m_s2])
        scale = 1.0 + config.mass_error
        for i in range(1, model.njoints):
            inertia = model.inertias[i]
            model.inertias[i] = pin.Inertia(inertia.mass * scale, inertia.lever, inertia.inertia * scale)
        if config.includes_tool:
            hand = model.frames[model.getFrameId("right_hand")]
            for mass, com, rot_inertia in tool_inertias:
                part = hand.placement.act(pin.Inertia(mass * scale, np.asarray(com, float), np.asarray(rot_inertia) * scale))
                model.inertias[hand.parentJoint] = model.inertias[hand.parentJoint] + part
        self.data = model.createData()

    def torques(self, q: np.ndarray) -> np.ndarray:
        """g̃(q): the joint torques (N·m) that hold the modelled arm against gravity at ``q`` (rad)."""
        return pin.computeGeneralizedGravity(self.model, self.data, np.asarray(q, dtype=float)).copy()


_jit = numba.njit(cache=True, nogil=True, fastmath=False, error_model="numpy")

# rows of the servo's parameter array
P_KV, P_KI, P_ILIM, P_K, P_D, P_JM, P_BT, P_TMAX, P_FC, P_FS, P_FV = range(11)
# rows of its state array: motor angle, motor velocity, integral of the velocity error, τ_d, τ_s
S_THETA, S_OMEGA, S_INT, S_TAUD, S_TAUS = range(5)


@_jit
def servo_step(dt: float, alpha: float, q: np.ndarray, dq: np.ndarray, q_meas: np.ndarray, v_meas: np.ndarray,
               v_ref: np.ndarray, g_model: np.ndarray, p: np.ndarray, s: np.ndarray, tau_link: np.ndarray) -> None:
    """One 1 kHz step of the velocity loop, torque loop and motor of every joint (see the module's
    docstring); writes the spring torque on each link (N·m) into ``tau_link``.

    ``q``, ``dq``: the link's true state (the spring acts on it); ``q_meas``, ``v_meas``: the encoder's,
    which the loops use; ``p``: parameters (rows P_*), ``s``: state (rows S_*), per joint."""
    for j in range(q.shape[0]):
        kv, ki, ilim = p[P_KV, j], p[P_KI, j], p[P_ILIM, j]
        k, d, jm, bt, tmax = p[P_K, j], p[P_D, j], p[P_JM, j], p[P_BT, j], p[P_TMAX, j]
        fc, fs, fv = p[P_FC, j], p[P_FS, j], p[P_FV, j]
        e = v_ref[j] - v_meas[j]
        integ = s[S_INT, j] + e * dt
        if ki > 0.0:  # anti-windup: the integral torque never exceeds the motor's
            lim = ilim / ki
            integ = min(max(integ, -lim), lim)
        s[S_INT, j] = integ
        tau_d = kv * e + ki * integ + g_model[j]
        tau_d = min(max(tau_d, -tmax), tmax)
        theta, omega = s[S_THETA, j], s[S_OMEGA, j]
        # the board measures the deflection now (link from the encoder); explicit in θ̇
        tau_s_meas = k * (theta - q_meas[j]) + d * (omega - v_meas[j])
        tau_m = tau_d + alpha * (tau_d - tau_s_meas) - bt * (omega - v_meas[j])
        tau_m = min(max(tau_m, -tmax), tmax)
        # J(ω' − ω)/dt = τ_m − K(θ + dt·ω' − q) − D(ω' − q̇) − F_v·ω' − f_c, spring implicit in ω'
        b = jm * omega / dt + tau_m - k * (theta - q[j]) + d * dq[j]
        a = jm / dt + dt * k + d + fv
        limit = fs if omega == 0.0 else fc
        if abs(b) <= limit:
            omega_new = 0.0  # sticks: friction takes up to `limit`
        else:
            omega_new = (b - math.copysign(fc, b)) / a
        theta += dt * omega_new
        s[S_THETA, j], s[S_OMEGA, j], s[S_TAUD, j] = theta, omega_new, tau_d
        tau = k * (theta - q[j]) + d * (omega_new - dq[j])
        s[S_TAUS, j] = tau
        tau_link[j] = tau


@_jit
def encoder_step(q: np.ndarray, noise: np.ndarray, resolution: float, beta: float, dt: float,
                 q_meas: np.ndarray, v_meas: np.ndarray) -> None:
    """Encoder readings of ``q`` (rad) with white ``noise`` (rad), quantised to ``resolution`` (rad; 0:
    none), into ``q_meas``; the backward difference of successive readings, low-passed with the
    factor ``beta`` (1: none), into ``v_meas`` (rad/s). Both arrays carry the previous step's values."""
    for j in range(q.shape[0]):
        x = q[j] + noise[j]
        if resolution > 0.0:
            x = math.floor(x / resolution + 0.5) * resolution
        raw = (x - q_meas[j]) / dt
        v_meas[j] += beta * (raw - v_meas[j])
        q_meas[j] = x


class SeriesElasticServo:
    """The ``torque`` servo model's arrays and gains; :meth:`step` is one physics step.

    Args:
        parts: its configuration.
        effort_nm: URDF effort limits (N·m), scaled by ``parts.loop.torque_scale``.
        link_inertia: diagonal of the simulated arm's joint-space inertia at the start (kg·m²), for
            the spring's damping (D uses the motor and link on the spring).
        dt: physics step (s).
    """

    def __init__(self, parts: ServoParts, effort_nm: np.ndarray, link_inertia: np.ndarray, dt: float) -> None:
        el, fr = parts.elasticity, parts.friction
        self.parts, self.dt, self.alpha = parts, dt, float(el.torque_gain)
        kv, ki = velocity_gains(parts.loop, el)
        k = np.asarray(el.stiffness_nm_rad, dtype=float)
        jm = np.asarray(el.rotor_inertia_kg_m2, dtype=float)
        m = np.asarray(link_inertia, dtype=float)
        d = 2.0 * el.damping_ratio * np.sqrt(k * jm * m / (jm + m))
        bt = np.maximum(2.0 * el.torque_damping_ratio * np.sqrt((1.0 + self.alpha) * k * jm) - d, 0.0)
        tmax = np.asarray(effort_nm, dtype=float) * parts.loop.torque_scale
        self.p = np.zeros((11, NJ))
        for row, value in ((P_KV, kv), (P_KI, ki), (P_ILIM, tmax), (P_K, k), (P_D, d), (P_JM, jm), (P_BT, bt),
                           (P_TMAX, tmax), (P_FC, fr.coulomb_nm), (P_FS, fr.static_nm), (P_FV, fr.viscous_nm_s_rad)):
            self.p[row] = value
        self.s = np.zeros((5, NJ))
        self.tau_link = np.zeros(NJ)
        """Spring torque on each link this step (N·m)."""

    @property
    def velocity_gain(self) -> np.ndarray:
        """K_v per joint (N·m·s/rad)."""
        return self.p[P_KV]

    @property
    def integral_gain(self) -> np.ndarray:
        """K_i per joint (N·m/rad)."""
        return self.p[P_KI]

    @property
    def torque_demand(self) -> np.ndarray:
        """τ_d, the velocity loop's torque (with gravity compensation) this step (N·m)."""
        return self.s[S_TAUD]

    @property
    def deflection(self) -> np.ndarray:
        """Spring deflection θ − q at the last step (rad)."""
        return self._deflection

    def preload(self, q: np.ndarray, g_model: np.ndarray) -> None:
        """Start at rest at ``q`` (rad) with the springs wound to hold ``g_model`` (N·m)."""
        self.s[:] = 0.0
        self.s[S_THETA] = q + g_model / self.p[P_K]
        self._deflection = self.s[S_THETA] - q

    def step(self, q: np.ndarray, dq: np.ndarray, q_meas: np.ndarray, v_meas: np.ndarray, v_ref: np.ndarray,
             g_model: np.ndarray) -> np.ndarray:
        """Advance the motors by one step; returns the torque on each link (N·m)."""
        servo_step(self.dt, self.alpha, q, dq, q_meas, v_meas, v_ref, g_model, self.p, self.s, self.tau_link)
        self._deflection = self.s[S_THETA] - q
        return self.tau_link
