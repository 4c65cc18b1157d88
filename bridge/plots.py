"""Figures like the paper's Figs. 9–14 from a ``cotrans record`` MCAP file.

Reads ``…/controller/status`` (φ, σ, W, active constraints, angles, tool speed, per-level q̈),
``…/cmd/joint_velocity``, ``…/robot/joint_states`` (the trajectory, through forward kinematics) and
``…/ft/wrench`` (force and torque magnitudes). Thresholds and bounds come from the controller profile.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from mcap.reader import make_reader  # noqa: E402

from bridge.figure_file import save_figure  # noqa: E402
from contract.cdr import JointStateCdr, WrenchStamped  # noqa: E402
from contract.zenoh_io import Keys  # noqa: E402
from controller.config import ControllerConfig, load_config  # noqa: E402
from controller.robot_model import SawyerModel  # noqa: E402


def load_run(path: Path | str, robot: str = "sawyer") -> dict:
    """Time series (s from the first message) of everything the figures need."""
    keys = Keys(robot)
    status, cmds, joints, wrench = [], [], [], []
    with open(path, "rb") as f:
        for _schema, channel, message in make_reader(f).iter_messages():
            t = message.log_time * 1e-9
            if channel.topic == keys.controller_status:
                status.append((t, json.loads(message.data)))
            elif channel.topic == keys.cmd:
                cmds.append((t, JointStateCdr.decode(message.data).velocity))
            elif channel.topic == keys.joint_states:
                joints.append((t, JointStateCdr.decode(message.data).position))
            elif channel.topic == keys.wrench:
                w = WrenchStamped.decode(message.data)
                wrench.append((t, w.force, w.torque))
    times = [x[0] for x in status + cmds + joints + wrench]
    if not times:
        raise ValueError(f"{path} has no cotrans messages for robot {robot!r}")
    t0 = min(times)
    return {"t0": t0, "status": [(t - t0, s) for t, s in status], "cmd": [(t - t0, v) for t, v in cmds],
            "joints": [(t - t0, q) for t, q in joints], "wrench": [(t - t0, f, m) for t, f, m in wrench]}


def _series(status: list, level: str, field: str) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    t = np.array([s[0] for s in status if level in s[1].get(field, {})])
    names = sorted({n for _, s in status for n in s.get(field, {}).get(level, {})})
    out = {n: np.array([s[field][level].get(n, np.nan) for _, s in status if level in s.get(field, {})]) for n in names}
    return t, out


def write_figures(run: dict, out: Path, cfg: ControllerConfig) -> list[Path]:
    out.mkdir(parents=True, exist_ok=True)
    st = run["status"]
    paths = []
    # Fig. 9: constraint functions and activation, levels 1 and 2.
    fig, axes = plt.subplots(2, 2, figsize=(12, 7), sharex=True)
    for row, level in enumerate(("level1", "level2")):
        t, phi = _series(st, level, "phi")
        _, sigma = _series(st, level, "sigma")
        for name in phi:
            axes[row, 0].plot(t, phi[name], lw=0.8, label=f"φ {name}")
            axes[row, 0].plot(t, sigma[name], lw=0.6, ls="--", label=f"σ {name}")
            axes[row, 1].step(t, (phi[name] >= 0).astype(float) + 0.05 * list(phi).index(name), where="post", label=name)
        axes[row, 0].axhline(0, color="k", lw=0.6)
        axes[row, 0].set_ylabel(level)
        axes[row, 0].legend(fontsize=7)
        axes[row, 1].set_ylabel("active")
        axes[row, 1].legend(fontsize=7)
    axes[1, 0].set_xlabel("time (s)")
    axes[1, 1].set_xlabel("time (s)")
    paths.append(save_figure(fig, out / "fig9_constraints.png", "Constraint functions and activation (cf. paper Fig. 9)"))
    # Fig. 10: angles with bounds and references.
    fig, axes = plt.subplots(2, 1, figsize=(10, 6), sharex=True)
    t = np.array([s[0] for s in st])
    rpy = np.array([s[1].get("rpy_deg", [np.nan] * 3) for s in st]) if st else np.zeros((0, 3))
    for i, name in enumerate(("roll", "pitch", "yaw")):
        if not len(rpy):
            break
        ref = cfg.level1.ref_deg[i]
        if name in cfg.level1.axes:  # constrained: the wrapped deviation from the reference, with its bound
            axes[0].plot(t, (rpy[:, i] - ref + 180.0) % 360.0 - 180.0, lw=0.9, label=f"{name} − {ref:g}°")
        else:
            axes[1].plot(t, rpy[:, i], lw=0.9, label=name)
    dev = max((cfg.level1.max_dev_deg[("roll", "pitch", "yaw").index(a)] for a in cfg.level1.axes), default=None)
    if dev is not None:
        for b in (-dev, dev):
            axes[0].axhline(b, color="k", lw=0.7)
        axes[0].axhline(0.0, color="k", lw=0.6, ls="--")
    axes[0].set_ylabel("deviation (deg)")
    axes[1].set_ylabel("free angles (deg)")
    for ax in axes:
        ax.legend(fontsize=8)
    axes[1].set_xlabel("time (s)")
    paths.append(save_figure(fig, out / "fig10_angles.png", "Tool angles, bounds and references (cf. paper Fig. 10)"))
    # Fig. 11: switching gains and force/torque magnitudes with thresholds.
    fig, axes = plt.subplots(2, 1, figsize=(10, 6), sharex=True)
    tw, W = _series(st, "level2", "W")
    for name, values in W.items():
        axes[0].plot(tw, values * cfg.level2.u_plus, label=f"u⁺·W̄ {name}")
    axes[0].legend(fontsize=8)
    wr = run["wrench"]
    if wr:
        tf = np.array([x[0] for x in wr])
        axes[1].plot(tf, [math.hypot(*x[1]) for x in wr], lw=0.7, label="|F| (N)")
        axes[1].plot(tf, [abs(x[2][2]) for x in wr], lw=0.7, label="|T_z| (N·m)")
    axes[1].axhline(cfg.level2.f_l0_n, color="k", ls="--", lw=0.7)
    axes[1].axhline(cfg.level2.f_gamma0_nm, color="gray", ls="--", lw=0.7)
    axes[1].legend(fontsize=8)
    axes[1].set_xlabel("time (s)")
    paths.append(save_figure(fig, out / "fig11_gains.png", "Switching gains and force/torque (cf. paper Fig. 11)"))
    # Fig. 12: tool speeds and force magnitude.
    fig, axes = plt.subplots(2, 1, figsize=(10, 6), sharex=True)
    axes[0].plot(t, [s[1].get("tool_speed_mps", np.nan) for s in st], lw=0.8)
    axes[0].set_ylabel("tool speed (m/s)")
    axes[0].axhline(cfg.safety.tool_speed_max_mps, color="r", lw=0.6, ls=":")
    if wr:
        axes[1].plot(tf, [math.hypot(*x[1]) for x in wr], lw=0.7)
    axes[1].axhline(cfg.level2.f_l0_n, color="k", ls="--", lw=0.7)
    axes[1].set_ylabel("|F| (N)")
    axes[1].set_xlabel("time (s)")
    paths.append(save_figure(fig, out / "fig12_speeds.png", "Tool speed and force magnitude (cf. paper Fig. 12)"))
    # Fig. 13: trajectory, 3D and top view.
    model = SawyerModel()
    xyz = np.array([model.tool_pose(np.asarray(q))[0] for _, q in run["joints"][::5]]) if run["joints"] else np.zeros((0, 3))
    fig = plt.figure(figsize=(11, 5))
    ax3 = fig.add_subplot(1, 2, 1, projection="3d")
    ax2 = fig.add_subplot(1, 2, 2)
    if len(xyz):
        ax3.plot(xyz[:, 0], xyz[:, 1], xyz[:, 2])
        ax2.plot(xyz[:, 0], xyz[:, 1])
        for ax, pts in ((ax2, xyz[:, :2]),):
            ax.plot(*pts[0], "go")
            ax.plot(*pts[-1], "ms")
    ax2.set_xlabel("x (m)")
    ax2.set_ylabel("y (m)")
    ax2.axis("equal")
    paths.append(save_figure(fig, out / "fig13_trajectory.png", "Tool trajectory (cf. paper Fig. 13)"))
    # Fig. 14: per-level joint accelerations and commanded velocities.
    levels = ["level1", "level2", "speed", "home"]
    fig, axes = plt.subplots(len(levels) + 1, 1, figsize=(10, 11), sharex=True)
    for ax, level in zip(axes, levels):
        series = [(s[0], s[1]["qdd_levels"][level]) for s in st if level in s[1].get("qdd_levels", {})]
        if series:
            ax.plot([x[0] for x in series], [x[1] for x in series], lw=0.6)
        ax.set_ylabel(f"q̈ {level}")
    if run["cmd"]:
        axes[-1].plot([x[0] for x in run["cmd"]], [x[1] for x in run["cmd"]], lw=0.6)
    axes[-1].set_ylabel("q̇_c (rad/s)")
    axes[-1].set_xlabel("time (s)")
    paths.append(save_figure(fig, out / "fig14_commands.png", "Per-level accelerations and commands (cf. paper Fig. 14)"))
    return paths


def plot_file(path: Path | str, out: Path | str, profile: str | None = None, robot: str = "sawyer") -> list[Path]:
    return write_figures(load_run(path, robot), Path(out), load_config(profile))
