"""A kinematic closed loop without physics: integrated joints and a virtual operator.

The plant follows the joint velocity command through a first-order lag (the robot's own velocity
loop, about 30 Hz on Sawyer per the paper's §8.2) and integrates the joint positions at 1 kHz. The
operator holds the tool's handle through a spring: F = K_s·(p_hand − p_tool) and
T_z = K_θ·(γ_hand − γ_tool), expressed in the tool frame, i.e. the wrench the operator applies to the
tool. This is enough to close the controller's loop in tests without PyBullet.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from controller.core import CooperativeController, TickInputs
from controller.robot_model import SawyerModel

if TYPE_CHECKING:
    from sim_backend.world.physics import WorldConfig


@dataclass
class KinematicPlant:
    """Joint velocity tracking with a first-order lag and exact integration of positions.

    Attributes:
        q: joint positions (rad).
        dq: joint velocities (rad/s).
        bandwidth_hz: velocity-loop bandwidth; ``math.inf`` tracks the command exactly.
        substep_s: integration step (s).
    """

    q: np.ndarray
    dq: np.ndarray = field(default_factory=lambda: np.zeros(7))
    bandwidth_hz: float = 30.0
    substep_s: float = 1e-3

    def step(self, dq_cmd: np.ndarray, duration_s: float) -> None:
        """Hold ``dq_cmd`` for ``duration_s`` seconds."""
        steps = max(1, int(round(duration_s / self.substep_s)))
        h = duration_s / steps
        a = 1.0 if math.isinf(self.bandwidth_hz) else 1.0 - math.exp(-2.0 * math.pi * self.bandwidth_hz * h)
        for _ in range(steps):
            self.dq = self.dq + a * (dq_cmd - self.dq)
            self.q = self.q + h * self.dq


@dataclass
class SpringOperator:
    """A hand joined to the tool by a linear and a torsional spring (no damping in the hand).

    Attributes:
        stiffness_n_m: K_s of the linear spring (N/m).
        stiffness_nm_rad: K_θ of the torsional spring about the tool z axis (N·m/rad).
        hand: hand position in the base frame (m); ``None`` when released.
        hand_rotation: hand orientation in the base frame; the torsional spring acts on the rotation
            between it and the tool about the tool z axis.
    """

    stiffness_n_m: float = 300.0
    stiffness_nm_rad: float = 5.0
    hand: np.ndarray | None = None
    hand_rotation: np.ndarray = field(default_factory=lambda: np.eye(3))

    def grasp(self, tool_position: np.ndarray, tool_rotation: np.ndarray) -> None:
        """Take the handle where the tool is: both springs start relaxed."""
        self.hand = tool_position.copy()
        self.hand_rotation = tool_rotation.copy()

    def release(self) -> None:
        self.hand = None

    def wrench(self, tool_position: np.ndarray, tool_rotation: np.ndarray) -> np.ndarray:
        """[Fx Fy Fz Tx Ty Tz] on the tool in the tool frame (N, N·m); only T_z of the torques."""
        if self.hand is None:
            return np.zeros(6)
        f_base = self.stiffness_n_m * (self.hand - tool_position)
        out = np.zeros(6)
        out[:3] = tool_rotation.T @ f_base
        rel = tool_rotation.T @ self.hand_rotation
        out[5] = self.stiffness_nm_rad * math.atan2(rel[1, 0], rel[0, 0])
        return out


def run_push_release(
    controller: CooperativeController,
    q0: np.ndarray,
    push_direction_tool: np.ndarray,
    hand_speed_mps: float = 0.1,
    push_s: float = 3.0,
    after_s: float = 3.0,
    bandwidth_hz: float = 30.0,
    operator: SpringOperator | None = None,
) -> dict[str, np.ndarray]:
    """Close the loop: the hand moves along a tool-frame direction (fixed at grasp), then lets go.

    Args:
        controller: a :class:`controller.core.CooperativeController`.
        q0: start configuration (rad).
        push_direction_tool: direction of the hand's motion in the tool frame at grasp (unit vector).
        hand_speed_mps: hand speed during the push (m/s).
        push_s: push duration (s); the hand then releases the handle.
        after_s: time simulated after the release (s).
        bandwidth_hz: the plant's velocity-loop bandwidth.
        operator: the spring operator (default stiffness when omitted).

    Returns:
        Time series per tick: ``t`` (s), the controller's inputs ``q`` (rad), ``dq`` (rad/s) and
        ``force`` (tool-frame wrench, N and N·m), ``position`` (m), ``rpy`` (rad), ``tool_speed`` (m/s),
        ``dq_cmd`` (rad/s), ``phase`` (str), ``grasped`` (bool).
    """
    model: SawyerModel = controller.model
    ts = controller.ts
    plant = KinematicPlant(q=np.array(q0, dtype=float), bandwidth_hz=bandwidth_hz)
    op = operator if operator is not None else SpringOperator()
    p, R = model.tool_pose(plant.q)
    op.grasp(p, R)
    direction_base = R @ (np.asarray(push_direction_tool, dtype=float) / np.linalg.norm(push_direction_tool))
    start = op.hand.copy()
    keys = ("t", "q", "dq", "position", "rpy", "tool_speed", "force", "dq_cmd", "phase", "grasped")
    log: dict[str, list] = {k: [] for k in keys}
    n_ticks = int(round((push_s + after_s) / ts))
    now_ns = 0
    for k in range(n_ticks):
        t = k * ts
        if t < push_s:
            op.hand = start + direction_base * hand_speed_mps * t
        elif op.hand is not None:
            op.release()
        kin = model.kinematics(plant.q)
        wrench = op.wrench(kin.position, kin.rotation)
        q, dq = plant.q.copy(), plant.dq.copy()
        dq_cmd, status = controller.tick(TickInputs(q, dq, wrench, now_ns, now_ns, now_ns))
        plant.step(dq_cmd, ts)
        now_ns += int(ts * 1e9)
        v = kin.J[:3] @ plant.dq
        log["t"].append(t)
        log["q"].append(q)
        log["dq"].append(dq)
        log["position"].append(kin.position)
        log["rpy"].append(kin.rpy)
        log["tool_speed"].append(math.sqrt(float(v @ v)))
        log["force"].append(wrench)
        log["dq_cmd"].append(dq_cmd)
        log["phase"].append(status.phase.value)
        log["grasped"].append(op.hand is not None)
    return {k: np.array(v) for k, v in log.items()}


class KinematicWorld:
    """The kinematic plant and a hand with the interface of :class:`sim_backend.world.physics.SawyerWorld`,
    so scenarios run in lockstep without physics (``run_lockstep(..., physics="kinematic")``).

    No gravity, no inertia: the sensor reads exactly what the hand applies (the spring-damper and the
    torsional grip of the world's :class:`~sim_backend.world.hand.OperatorConfig`), in the tool frame.
    """

    def __init__(self, config: "WorldConfig | None" = None, model: SawyerModel | None = None) -> None:
        from sim_backend.world.hand import Hand
        from sim_backend.world.physics import WorldConfig

        self.config = cfg = config or WorldConfig()
        self.dt = 1.0 / cfg.physics_hz
        self.time_s = 0.0
        self.model = model or SawyerModel()
        self.plant = KinematicPlant(q=np.array(cfg.start_q, dtype=float), bandwidth_hz=cfg.velocity_loop.bandwidth_hz,
                                    substep_s=self.dt)
        self.v_max = self.model.velocity_limit
        self.hand = Hand(seed=cfg.seed, dt_s=self.dt)
        self.command = np.zeros(7)
        self.wrench = np.zeros(6)
        self.operator_wrench = self.wrench
        self._update()

    def close(self) -> None:
        """Nothing to release (the interface of the physics world)."""

    @property
    def q(self) -> np.ndarray:
        return self.plant.q

    @property
    def dq(self) -> np.ndarray:
        return self.plant.dq

    q_true = q_measured = q
    """Exact joints: what the physics world reports as its samples, readings and ground truth."""
    dq_true = dq_measured = dq

    @property
    def joint_states_time_s(self) -> float:
        """When :attr:`q` was sampled (s): now, every step is a sample."""
        return self.time_s

    def set_command(self, dq_cmd: np.ndarray) -> None:
        from sim_backend.world.physics import clip_command

        self.command = clip_command(dq_cmd, self.v_max)

    def _update(self) -> None:
        kin = self.model.kinematics(self.plant.q)
        self.position = self.handle_position = kin.position
        self.rotation = kin.rotation
        self.rpy = kin.rpy
        v = kin.Jn @ self.plant.dq  # [v; ω] in tool axes
        self.handle_velocity = kin.rotation @ v[:3]
        self.angular_velocity = kin.rotation @ v[3:]
        self.tool_speed = float(np.linalg.norm(v[:3]))

    def step(self) -> None:
        self.plant.step(self.command, self.dt)
        self.time_s += self.dt
        self._update()
        pull = self.hand.pull(self.config.operator, self.handle_position, self.handle_velocity, self.rotation,
                              self.angular_velocity)
        if pull is None:
            self.wrench = np.zeros(6)
        else:
            force, tz = pull
            self.wrench = np.concatenate([self.rotation.T @ force, [0.0, 0.0, tz]])
        self.operator_wrench = self.wrench
