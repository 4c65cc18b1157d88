"""The law's model record from a configuration, its data record, and the data's resets.

:func:`build_law_model` turns a :class:`controller.config.ControllerConfig` and the arm's kinematic
model into the constants of :data:`controller.law.records.MODEL`, together with what names them
(the stack's levels, each one-side level's rows and their units). :func:`new_data` makes the data
record a fresh controller starts from; :func:`reset_data` and :func:`reset_stop` are the two ways
back (all history, or only a latched stop).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from contract.errors import ConfigError
from contract.settings import validate_settings
from controller.config import AXES, ControllerConfig
from controller.law.limits import limits_array
from controller.law.records import (
    DATA, GUARD, HOME, LEVEL1, LEVEL2, MAX_FENCES, MAX_LEVELS, MAX_ROWS, MODEL, NOT_STARTED, NQ, ONE_SIDE,
    SPEED, new_record,
)
from controller.robot_model import SawyerModel

HOME_GAIN = 0.5
"""Gain (1/s) of the pre-positioning move's pull toward the home posture: slow on purpose."""

REACH_SKIP_ABOVE = 1.5
"""The reach row's gradient is computed only while s_min is under this many times its floor; above
it the row cannot bind within a tick and reports σ̇ = 0."""

_AXES = {"JointModelRX": (1.0, 0.0, 0.0), "JointModelRY": (0.0, 1.0, 0.0), "JointModelRZ": (0.0, 0.0, 1.0)}


@dataclass(frozen=True)
class OneSideNames:
    """What names a one-side level's rows: its name, slot, row names and units, and u⁺."""

    name: str
    slot: int
    rows: tuple[str, ...]
    units: tuple[str, ...]
    """Each row's unit: "rad" (angles), "m" (distances), "m/rad" (the reach's singular value), "N"
    or "N·m" (level 2)."""
    u_plus: float


@dataclass(frozen=True)
class LawModel:
    """The law's constants: the :data:`MODEL` record (one-element array) and its names.

    Attributes:
        record: the MODEL record.
        levels: the stack's level names, highest first ("guard", "level1", "level2", "speed", "home").
        one_side: the one-side levels, highest first.
        ts: the control period Tₛ (s).
    """

    record: np.ndarray
    levels: tuple[str, ...]
    one_side: tuple[OneSideNames, ...]
    ts: float

    def names(self, level: str) -> OneSideNames:
        for lv in self.one_side:
            if lv.name == level:
                return lv
        raise KeyError(f"no one-side level {level!r}; have {[lv.name for lv in self.one_side]}")


def build_law_model(config: ControllerConfig, model: SawyerModel) -> LawModel:
    """The law's model record for ``config`` on the arm ``model`` (the chain with the tool frame).

    Raises:
        ConfigError: the configuration asks for more than the law's fixed sizes take, or the chain
            is not a serial chain of seven revolute joints about x, y or z with the tool on the last.
    """
    validate_settings(config)
    M = new_record(MODEL)
    p = M[0]
    pack_chain(p, model)
    ts = config.ts_s
    p["ts"], p["rank_tol"] = ts, config.rank_tolerance
    fc = config.wrench_filter_hz
    p["filter_alpha"] = 1.0 if fc == 0.0 else 1.0 - math.exp(-2.0 * math.pi * fc * ts)
    fv = config.velocity_filter_hz
    p["from_positions"] = config.velocity_source == "position"
    p["velocity_alpha"] = 1.0 if fv == 0.0 else 1.0 - math.exp(-2.0 * math.pi * fv * ts)
    one_side: list[OneSideNames] = []
    levels: list[str] = []

    def add(kind: int, name: str, tolerance: float | None, slot: int = 0) -> None:
        i = len(levels)
        p["kind"][i], p["slot"][i] = kind, slot
        p["tol"][i] = config.rank_tolerance if tolerance is None else tolerance
        levels.append(name)

    g = config.guard
    if g.enabled:
        names, units = _pack_guard(p, config, model)
        one_side.append(OneSideNames("guard", GUARD, names, units, g.u_plus))
        add(ONE_SIDE, "guard", None, GUARD)
    l1 = config.level1
    if l1.axes:
        idx = [AXES.index(a) for a in l1.axes]
        na = len(idx)
        p["l1_axes"][:na] = idx
        p["l1_ref"][:na] = np.radians(np.asarray(l1.ref_deg, dtype=float))[idx]
        p["l1_dev"][:na] = np.radians(np.asarray(l1.max_dev_deg, dtype=float))[idx]
        _pack_one_side(p, LEVEL1, np.asarray(l1.k)[idx], np.asarray(l1.w)[idx], np.asarray(l1.mu)[idx],
                       np.asarray(l1.w_floor)[idx], l1.asg_window, l1.u_plus, l1.predictive, ts)
        one_side.append(OneSideNames("level1", LEVEL1, tuple(AXES[i] for i in idx), ("rad",) * na, l1.u_plus))
        add(ONE_SIDE, "level1", None, LEVEL1)
    p["protected"] = len(levels)
    l2 = config.level2
    rows = [0, 1] if l2.guide_yaw else [0]
    p["f_threshold"], p["t_threshold"], p["guide_yaw"] = l2.f_l0_n, l2.f_gamma0_nm, l2.guide_yaw
    _pack_one_side(p, LEVEL2, np.asarray(l2.k)[rows], np.asarray(l2.w)[rows], np.asarray(l2.mu)[rows],
                   np.asarray(l2.w_floor)[rows], l2.asg_window, l2.u_plus, False, ts)
    one_side.append(OneSideNames("level2", LEVEL2, ("force", "torque")[: len(rows)], ("N", "N·m")[: len(rows)],
                                 l2.u_plus))
    add(ONE_SIDE, "level2", l2.min_free_fraction, LEVEL2)
    p["k3_v"], p["u3_plus"], p["k3_c"] = config.level3.k_v, config.level3.u_plus, config.level3.centring_gain
    add(SPEED, "speed", config.level3.min_free_fraction)
    p["q0"] = np.radians(np.asarray(config.level4.q0_deg, dtype=float))
    p["k4_v"], p["k4_p"] = config.level4.k_v, config.level4.k_p
    add(HOME, "home", None)
    p["n_levels"] = len(levels)
    assert len(levels) <= MAX_LEVELS
    _pack_safety(p, config, model, one_side)
    _pack_preposition(p, config)
    return LawModel(M, tuple(levels), tuple(one_side), ts)


def pack_chain(p: np.void, model: SawyerModel) -> None:
    """The kinematic chain of ``model`` (joint placements, axes, the tool frame) into the model record ``p``."""
    m = model.model
    if model.nq != NQ:
        raise ConfigError("tool", f"the control law is specialised to {NQ} joints; the model has {model.nq}")
    for i in range(1, m.njoints):
        if m.parents[i] != i - 1:
            raise ConfigError("tool", "the control law needs a serial chain")
        if m.joints[i].shortname() not in _AXES:
            raise ConfigError("tool", f"joint {m.names[i]} is a {m.joints[i].shortname()}; the law takes revolute "
                                      "joints about x, y or z")
    frame = m.frames[model.tool_frame_id]
    if frame.parentJoint != m.njoints - 1:
        raise ConfigError("tool", "the tool frame must hang on the last joint")
    for k in range(NQ):
        placement = m.jointPlacements[k + 1]
        p["chain_R"][k], p["chain_p"][k] = placement.rotation, placement.translation
        p["axis"][k] = _AXES[m.joints[k + 1].shortname()]
    p["tool_R"], p["tool_p"] = frame.placement.rotation, frame.placement.translation


def _pack_one_side(p: np.void, slot: int, k: np.ndarray, w: np.ndarray, mu: np.ndarray, floor: np.ndarray,
                   window: int, u_plus: float, predictive: bool, ts: float) -> None:
    """A one-side level's gains: K, the switching gain's start max(W, floor), μ·Tₛ and floor (eq. (21))."""
    m = k.shape[0]
    floor = np.broadcast_to(np.asarray(floor, dtype=float), (m,))
    mu = np.broadcast_to(np.asarray(mu, dtype=float), (m,))
    p["present"][slot], p["m"][slot] = True, m
    p["k"][slot, :m] = k
    p["w0"][slot, :m] = np.maximum(np.asarray(w, dtype=float), floor)
    p["mu_ts"][slot, :m], p["w_floor"][slot, :m] = ts * mu, floor
    p["window"][slot], p["u_plus"][slot] = window, u_plus
    p["predictive"][slot], p["adaptive"][slot] = predictive, bool(np.any(mu != 0.0))


def _pack_guard(p: np.void, config: ControllerConfig, model: SawyerModel) -> tuple[tuple[str, ...], tuple[str, ...]]:
    """The guard's rows: joint limits (with the margin), reach, radius, fences, in that order; W
    fixed (μ = 0); K at least each joint's braking time v_max/a_max on its limit rows."""
    g = config.guard
    margin = math.radians(g.margin_deg)
    p["jl_upper"], p["jl_lower"] = model.upper - margin, model.lower + margin
    names = [f"j{i}_upper" for i in range(NQ)] + [f"j{i}_lower" for i in range(NQ)]
    units = ["rad"] * (2 * NQ)
    weights = [g.w] * (2 * NQ)
    if g.reach:
        p["reach"], p["reach_floor"], p["reach_length"] = True, g.min_singular_value, g.singular_length_m
        p["reach_skip"] = REACH_SKIP_ABOVE
        names.append("reach"), units.append("m/rad"), weights.append(g.w_reach)
    if g.max_radius_m > 0.0:
        p["radius"], p["max_radius"] = True, g.max_radius_m
        p["shoulder0"] = model.joint_origin("right_j1", np.zeros(NQ))
        names.append("radius"), units.append("m"), weights.append(g.w_workspace)
    fences = g.fences()
    if len(fences) > MAX_FENCES:
        raise ConfigError("guard.fence_planes", f"the guard takes at most {MAX_FENCES} fences (planes and box faces "
                                                f"together), got {len(fences)}")
    nf = len(fences)
    p["n_fences"] = nf
    for f, (normal, offset, name) in enumerate(fences):
        p["fence_n"][f], p["fence_d"][f] = normal, offset
        names.append(name), units.append("m"), weights.append(g.w_workspace)
    m = len(names)
    assert m <= MAX_ROWS
    k = np.full(m, g.k)
    braking = model.velocity_limit / model.acceleration_limit  # the speed ratio cancels out
    k[: 2 * NQ] = np.maximum(g.k, np.concatenate((braking, braking)))
    w = np.asarray(weights, dtype=float)
    _pack_one_side(p, GUARD, k, w, np.zeros(m), w, 1, g.u_plus, g.predictive, config.ts_s)
    return tuple(names), tuple(units)


def _pack_safety(p: np.void, config: ControllerConfig, model: SawyerModel, one_side: list[OneSideNames]) -> None:
    """The safety layer's limits, the input checks and the violation watches of the guard and level 1
    (each row's allowance by its unit, from ``one_side``)."""
    sc = config.safety
    p["limits"] = limits_array(model.velocity_limit * sc.speed_ratio, model.acceleration_limit * sc.speed_ratio,
                               model.lower, model.upper)
    p["tool_speed_max"], p["force_limit"] = sc.tool_speed_max_mps, sc.force_limit_n
    p["approach_time"], p["reserve"] = sc.approach_time_s, sc.reserve_fraction
    p["joint_timeout"], p["wrench_timeout"] = sc.joint_state_timeout_s, sc.wrench_timeout_s
    p["hold_s"] = sc.violation_time_s
    guard = {"rad": math.radians(sc.guard_excess_deg), "m/rad": sc.guard_excess_reach, "m": sc.guard_excess_m}
    for lv in one_side:
        if lv.slot == GUARD:
            allowance = [guard[u] for u in lv.units]
        elif lv.slot == LEVEL1:
            allowance = [math.radians(sc.level1_excess_deg)] * len(lv.units)
        else:
            continue
        p["watch"][lv.slot] = True
        p["allowance"][lv.slot, : len(allowance)] = allowance


def _pack_preposition(p: np.void, config: ControllerConfig) -> None:
    pc, l1 = config.preposition, config.level1
    p["pp_enabled"] = pc.enabled
    for a in l1.axes:
        p["pp_axis"][AXES.index(a)] = True
    p["pp_ref"] = np.radians(np.asarray(l1.ref_deg, dtype=float))
    p["pp_dev"] = np.radians(np.asarray(l1.max_dev_deg, dtype=float))
    p["pp_gain"], p["pp_position_gain"] = pc.gain, pc.position_gain
    p["pp_rate_max"] = math.radians(pc.max_rate_deg_s)
    p["pp_step_max"] = math.radians(pc.max_accel_deg_s2) * config.ts_s
    p["pp_done_fraction"], p["pp_timeout"] = pc.done_fraction, pc.timeout_s
    p["pp_home_gain"] = HOME_GAIN


def new_data(law: LawModel) -> np.ndarray:
    """The data record of a controller that has run no tick (:func:`reset_data` of a zeroed one)."""
    D = new_record(DATA)
    reset_data(law, D)
    return D


def reset_data(law: LawModel, D: np.ndarray) -> None:
    """Forget all history: zero command, no wrench or velocity history, the switching gains back to
    their start, no stop latched (the count of stops is kept), the phase not started."""
    stops = int(D[0]["stop_count"])
    D[...] = np.zeros(1, dtype=DATA)
    d, p = D[0], law.record[0]
    d["stop_count"] = stops
    d["phase"] = NOT_STARTED
    d["gain"] = p["w0"]
    d["phi"] = -1.0


def reset_stop(D: np.ndarray) -> None:
    """Clear a latched stop and the violation clocks; the next tick decides again between
    pre-positioning and engaging, with no wrench history and the velocity filter restarted."""
    d = D[0]
    d["stopped"], d["stop_code"] = False, 0
    d["since"] = 0.0
    d["phase"] = NOT_STARTED
    d["has_wrench_prev"] = False
    d["has_deviation"] = False
