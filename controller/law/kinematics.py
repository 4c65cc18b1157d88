"""Forward kinematics of the serial chain and its Jacobians (paper §2: p = l(q), ṗ = J·q̇).

The pose p = [x y z α β γ] uses roll-pitch-yaw about fixed axes (``docs/architecture.md``); J maps
q̇ to ṗ (its angular rows are the RPY rates, E⁻¹·J_ω), J_n is the Jacobian in the tool frame (for
level 2's wrench, which the sensor measures in that frame), and J_w the world-aligned one.
"""

from __future__ import annotations

import math

from controller.law.jit import jit
from controller.law.linalg import cross
from controller.law.records import NQ


@jit
def kinematics(model, work, q):
    """Tool pose, RPY, J, J_n and the world Jacobian at q (the same as
    ``controller.robot_model.SawyerModel.kinematics``, which uses Pinocchio). Returns False at pitch = ±90°, where the RPY rates are undefined (J's rate rows are then 0; the
    pose, J's linear rows, J_n and J_w are still right)."""
    R = work.R
    pos = work.position
    for i in range(3):
        pos[i] = 0.0
        for j in range(3):
            R[i, j] = 1.0 if i == j else 0.0
    for k in range(NQ):
        # frame of joint k before its rotation: parent · placement
        cR, cp = model.chain_R[k], model.chain_p[k]
        px = pos[0] + R[0, 0] * cp[0] + R[0, 1] * cp[1] + R[0, 2] * cp[2]
        py = pos[1] + R[1, 0] * cp[0] + R[1, 1] * cp[1] + R[1, 2] * cp[2]
        pz = pos[2] + R[2, 0] * cp[0] + R[2, 1] * cp[1] + R[2, 2] * cp[2]
        pos[0], pos[1], pos[2] = px, py, pz
        # R ← R·cR·Rot(axis, q_k), with Rot from Rodrigues' formula
        ax, ay, az = model.axis[k, 0], model.axis[k, 1], model.axis[k, 2]
        cq, sq = math.cos(q[k]), math.sin(q[k])
        vq = 1.0 - cq
        r00, r01, r02 = cq + ax * ax * vq, ax * ay * vq - az * sq, ax * az * vq + ay * sq
        r10, r11, r12 = ay * ax * vq + az * sq, cq + ay * ay * vq, ay * az * vq - ax * sq
        r20, r21, r22 = az * ax * vq - ay * sq, az * ay * vq + ax * sq, cq + az * az * vq
        for i in range(3):
            m0 = R[i, 0] * cR[0, 0] + R[i, 1] * cR[1, 0] + R[i, 2] * cR[2, 0]
            m1 = R[i, 0] * cR[0, 1] + R[i, 1] * cR[1, 1] + R[i, 2] * cR[2, 1]
            m2 = R[i, 0] * cR[0, 2] + R[i, 1] * cR[1, 2] + R[i, 2] * cR[2, 2]
            work.joint_z[k, i] = m0 * ax + m1 * ay + m2 * az
            R[i, 0] = m0 * r00 + m1 * r10 + m2 * r20
            R[i, 1] = m0 * r01 + m1 * r11 + m2 * r21
            R[i, 2] = m0 * r02 + m1 * r12 + m2 * r22
        work.joint_p[k, 0], work.joint_p[k, 1], work.joint_p[k, 2] = px, py, pz
    tp, tR = model.tool_p, model.tool_R
    px = pos[0] + R[0, 0] * tp[0] + R[0, 1] * tp[1] + R[0, 2] * tp[2]
    py = pos[1] + R[1, 0] * tp[0] + R[1, 1] * tp[1] + R[1, 2] * tp[2]
    pz = pos[2] + R[2, 0] * tp[0] + R[2, 1] * tp[1] + R[2, 2] * tp[2]
    pos[0], pos[1], pos[2] = px, py, pz
    for i in range(3):
        m0 = R[i, 0] * tR[0, 0] + R[i, 1] * tR[1, 0] + R[i, 2] * tR[2, 0]
        m1 = R[i, 0] * tR[0, 1] + R[i, 1] * tR[1, 1] + R[i, 2] * tR[2, 1]
        m2 = R[i, 0] * tR[0, 2] + R[i, 1] * tR[1, 2] + R[i, 2] * tR[2, 2]
        R[i, 0], R[i, 1], R[i, 2] = m0, m1, m2
    # RPY (as orientation.rpy_from_matrix) and E⁻¹ (orientation.rpy_rate_matrix_inverse)
    pitch = math.asin(max(-1.0, min(1.0, -R[2, 0])))
    roll = math.atan2(R[2, 1], R[2, 2])
    yaw = math.atan2(R[1, 0], R[0, 0])
    work.rpy[0], work.rpy[1], work.rpy[2] = roll, pitch, yaw
    cb = math.cos(pitch)
    ok = abs(cb) >= 1e-9
    sb, cg, sg = math.sin(pitch), math.cos(yaw), math.sin(yaw)
    for k in range(NQ):
        zx, zy, zz = work.joint_z[k, 0], work.joint_z[k, 1], work.joint_z[k, 2]
        vx, vy, vz = cross(zx, zy, zz, px - work.joint_p[k, 0], py - work.joint_p[k, 1], pz - work.joint_p[k, 2])
        work.Jw[0, k], work.Jw[1, k], work.Jw[2, k] = vx, vy, vz
        work.Jw[3, k], work.Jw[4, k], work.Jw[5, k] = zx, zy, zz
        for i in range(3):
            work.Jn[i, k] = R[0, i] * vx + R[1, i] * vy + R[2, i] * vz
            work.Jn[3 + i, k] = R[0, i] * zx + R[1, i] * zy + R[2, i] * zz
        work.J[0, k], work.J[1, k], work.J[2, k] = vx, vy, vz
        if ok:
            work.J[3, k] = (cg * zx + sg * zy) / cb
            work.J[4, k] = -sg * zx + cg * zy
            work.J[5, k] = (cg * sb * zx + sg * sb * zy) / cb + zz
        else:
            work.J[3, k] = work.J[4, k] = work.J[5, k] = 0.0
    return ok


@jit
def linear_jacobian(model_rec, work_rec, q, out):
    """The tool's linear Jacobian at q into ``out`` (3 × 7, m/rad, base frame): the bridge's clamp
    needs it per joint state, and this is the chain of the model record with the work record as
    scratch (one-element arrays)."""
    model, work = model_rec[0], work_rec[0]
    kinematics(model, work, q)
    for i in range(3):
        for k in range(NQ):
            out[i, k] = work.J[i, k]

