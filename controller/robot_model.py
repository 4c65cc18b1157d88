"""Sawyer kinematics with Pinocchio: tool pose, the RPY Jacobian J and the tool-frame Jacobian J_n.

The one robot description of the project is ``contract/assets/sawyer.urdf`` (:mod:`contract.robot`;
also used by the emulator's physics). The tool frame is ``right_hand`` composed with the sensor offset and then the
tool offset, both rigid transforms given in the frame before them.

Frames and units: positions in m in the Sawyer ``base`` frame; angles in rad; joint order
``right_j0 … right_j6``.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import pinocchio as pin

from contract.robot import ACCELERATION_LIMITS, ARM_JOINTS, SAWYER_URDF
from controller.errors import ModelError
from controller.orientation import cross3, matrix_from_rpy, rpy_from_matrix, rpy_rate_matrix_inverse

if TYPE_CHECKING:
    from controller.config import ControllerConfig


@dataclass(frozen=True)
class Offset:
    """A rigid offset: translation (m) then rotation R = Rz·Ry·Rx of the given roll, pitch, yaw (rad)."""

    xyz: tuple[float, float, float] = (0.0, 0.0, 0.0)
    rpy: tuple[float, float, float] = (0.0, 0.0, 0.0)

    def se3(self) -> pin.SE3:
        return pin.SE3(matrix_from_rpy(*self.rpy), np.asarray(self.xyz, dtype=float))


@dataclass(slots=True)
class KinematicState:
    """Kinematic quantities of one configuration, all in the base frame unless stated.

    Attributes:
        q: joint positions (rad), shape (7,).
        position: tool frame origin (m), shape (3,).
        rotation: tool frame orientation, shape (3, 3).
        rpy: (roll α, pitch β, yaw γ) of the tool frame (rad), shape (3,).
        J: Jacobian of p = [x y z α β γ]: ṗ = J·q̇, shape (6, 7); linear rows in m/rad, angular rows
            are RPY rates per joint rate.
        Jn: geometric Jacobian in the tool frame: [v; ω] of the tool expressed in tool axes, shape (6, 7).
    """

    q: np.ndarray
    position: np.ndarray
    rotation: np.ndarray
    rpy: np.ndarray
    J: np.ndarray
    Jn: np.ndarray


class SawyerModel:
    """Kinematic model of the Sawyer arm with a configurable tool frame.

    Args:
        urdf: path of the URDF; defaults to the project's Sawyer description.
        sensor_offset: right_hand → sensor frame.
        tool_offset: sensor frame → tool frame (where the wrench is expressed and the pose controlled).
    """

    def __init__(
        self,
        urdf: Path | str = SAWYER_URDF,
        sensor_offset: Offset = Offset(),
        tool_offset: Offset = Offset(),
    ) -> None:
        path = Path(urdf)
        if not path.is_file():
            raise ModelError(f"robot description not found: {path}")
        try:
            self.model = pin.buildModelFromUrdf(str(path))
        except (RuntimeError, ValueError) as exc:
            raise ModelError(f"cannot parse robot description {path}: {exc}") from exc
        names = [self.model.names[i] for i in range(1, self.model.njoints)]
        if tuple(names) != ARM_JOINTS:
            raise ModelError(f"{path} must have exactly the joints {ARM_JOINTS} in order, found {names}")
        if not self.model.existFrame("right_hand", pin.FrameType.BODY):
            raise ModelError(f"{path} has no 'right_hand' link")
        hand = self.model.getFrameId("right_hand", pin.FrameType.BODY)
        hand_frame = self.model.frames[hand]
        placement = hand_frame.placement * sensor_offset.se3() * tool_offset.se3()
        self.tool_frame_id = self.model.addFrame(
            pin.Frame("cotrans_tool", hand_frame.parentJoint, hand, placement, pin.FrameType.OP_FRAME)
        )
        self.data = self.model.createData()
        self.lower = self.model.lowerPositionLimit.copy()
        self.upper = self.model.upperPositionLimit.copy()
        self.velocity_limit = self.model.velocityLimit.copy()
        self.acceleration_limit = np.asarray(ACCELERATION_LIMITS, dtype=float)
        self.nq = self.model.nq

    def kinematics(self, q: np.ndarray) -> KinematicState:
        """Forward kinematics and both Jacobians at ``q`` (rad); the state keeps a reference to ``q``."""
        model, data, fid = self.model, self.data, self.tool_frame_id
        pin.computeJointJacobians(model, data, q)
        pin.updateFramePlacements(model, data)
        oMf = data.oMf[fid]
        R = oMf.rotation.copy()
        roll, pitch, yaw = rpy_from_matrix(R)
        J_world = pin.getFrameJacobian(model, data, fid, pin.LOCAL_WORLD_ALIGNED)
        Jn = pin.getFrameJacobian(model, data, fid, pin.LOCAL)
        J = J_world  # a fresh array from Pinocchio: its angular rows become RPY-rate rows in place
        J[3:] = rpy_rate_matrix_inverse(pitch, yaw) @ J_world[3:]
        return KinematicState(
            q=q,
            position=oMf.translation.copy(),
            rotation=R,
            rpy=np.array((roll, pitch, yaw)),
            J=J,
            Jn=Jn,
        )

    def joint_origin(self, name: str, q: np.ndarray) -> np.ndarray:
        """Origin of joint ``name`` (m, base frame) at ``q``."""
        pin.forwardKinematics(self.model, self.data, q)
        return self.data.oMi[self.model.getJointId(name)].translation.copy()

    def point_velocity(self, q: np.ndarray, dq: np.ndarray, point: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(tool rotation, velocity in m/s of ``point``) at ``q`` (rad), ``dq`` (rad/s); ``point`` is
        fixed in the tool frame (m, tool axes), the velocity is in the base frame."""
        fid = self.tool_frame_id
        pin.forwardKinematics(self.model, self.data, q, dq)
        rotation = pin.updateFramePlacement(self.model, self.data, fid).rotation.copy()  # a view into data otherwise
        twist = pin.getFrameVelocity(self.model, self.data, fid, pin.LOCAL_WORLD_ALIGNED).vector
        return rotation, twist[:3] + cross3(twist[3:], rotation @ point)

    def tool_pose(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Tool position (m) and rotation matrix in the base frame, without Jacobians."""
        pin.framesForwardKinematics(self.model, self.data, q)
        oMf = self.data.oMf[self.tool_frame_id]
        return oMf.translation.copy(), oMf.rotation.copy()


def build_model(config: ControllerConfig) -> SawyerModel:
    """The Sawyer model with the profile's sensor and tool offsets (``config.tool``: right_hand →
    sensor and sensor → tool, positions in m, roll, pitch, yaw in degrees).

    The controller's face and the live view both build their model here; it needs Pinocchio, not the
    compiled law, so a tool that only draws the arm imports no Numba.
    """
    t = config.tool

    def offset(xyz: tuple[float, float, float], rpy_deg: tuple[float, float, float]) -> Offset:
        return Offset(tuple(xyz), tuple(float(np.radians(a)) for a in rpy_deg))

    return SawyerModel(sensor_offset=offset(t.sensor_xyz_m, t.sensor_rpy_deg),
                       tool_offset=offset(t.tool_xyz_m, t.tool_rpy_deg))
