"""The robot's description as every package needs it, without Pinocchio: the joints' names and order,
named poses and limits that the URDF does not carry, and where the URDF is (Pinocchio's model of it
is :class:`controller.robot_model.SawyerModel`)."""

from __future__ import annotations

from pathlib import Path

SAWYER_URDF: Path = Path(__file__).resolve().parent / "assets" / "sawyer.urdf"
"""Path of the project's Sawyer URDF (``contract/assets``)."""

ARM_JOINTS: tuple[str, ...] = tuple(f"right_j{i}" for i in range(7))
"""Arm joint names in command order."""

NEUTRAL_POSE: tuple[float, ...] = (0.0, -1.18, 0.0, 2.18, 0.0, 0.57, 3.3161)
"""Sawyer's named ``neutral`` pose (rad), from sawyer_description ``named_poses.yaml``."""

ACCELERATION_LIMITS: tuple[float, ...] = (10.0, 8.0, 10.0, 10.0, 12.0, 12.0, 12.0)
"""Joint acceleration limits (rad/s²): sawyer_gazebo ``acceleration_limits.yaml`` (URDFs carry none)."""
