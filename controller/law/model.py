"""The law's model record from a configuration, its state and work records, and the state's resets.

:func:`build_law_model` turns a :class:`controller.config.ControllerConfig` and the arm's kinematic
model into the constants of :data:`controller.law.records.MODEL`, together with what names them
(the stack's levels, each one-side level's rows and their units). :func:`new_state` makes the state
record a fresh controller starts from (and :func:`new_work` its work record); :func:`reset_state`
and :func:`reset_stop` are the two ways back (all history, or only a latched stop).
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
    GUARD, HOME, LEVEL1, LEVEL2, MAX_FENCES, MAX_LEVELS, MAX_ROWS, MODEL, NOT_STARTED, NQ, ONE_SIDE, SPEED,
    STATE, WORK, new_record,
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
    record = new_record(MODEL)
    rec = record[0]
    pack_chain(rec, model)
    ts = config.ts_s
    rec["ts"], rec["rank_tol"] = ts, config.rank_tolerance
    fc = config.wrench_filter_hz
    rec["filter_alpha"] = 1.0 if fc == 0.0 else 1.0 - math.exp(-2.0 * math.pi * fc * ts)
    fv = config.velocity_filter_hz
    rec["from_positions"] = config.velocity_source == "position"
    rec["velocity_alpha"] = 1.0 if fv == 0.0 else 1.0 - math.exp(-2.0 * math.pi * fv * ts)
    one_side: list[OneSideNames] = []
    levels: list[str] = []

    def add(kind: int, name: str, tolerance: float | None, slot: int = 0) -> None:
        i = len(levels)
        rec["kind"][i], rec["slot"][i] = kind, slot
        rec["tol"][i] = config.rank_tolerance if tolerance is None else tolerance
        levels.append(name)

    g = config.guard
    if g.enabled:
        names, units = _pack_guard(rec, config, model)
        one_side.append(OneSideNames("guard", GUARD, names, units, g.u_plus))
        add(ONE_SIDE, "guard", None, GUARD)
    l1 = config.level1
    if l1.axes:
        idx = [AXES.index(a) for a in l1.axes]
        na = len(idx)
        rec["l1_axes"][:na] = idx
        rec["l1_ref"][:na] = np.radians(np.asarray(l1.ref_deg, dtype=float))[idx]
        rec["l1_dev"][:na] = np.radians(np.asarray(l1.max_dev_deg, dtype=float))[idx]
        _pack_one_side(rec, LEVEL1, np.asarray(l1.k)[idx], np.asarray(l1.w)[idx], np.asarray(l1.mu)[idx],
                       np.asarray(l1.w_floor)[idx], l1.asg_window, l1.u_plus, l1.predictive, ts)
        one_side.append(OneSideNames("level1", LEVEL1, tuple(AXES[i] for i in idx), ("rad",) * na, l1.u_plus))
        add(ONE_SIDE, "level1", None, LEVEL1)
    rec["protected"] = len(levels)
    l2 = config.level2
    rows = [0, 1] if l2.guide_yaw else [0]
    rec["f_threshold"], rec["t_threshold"], rec["guide_yaw"] = l2.f_l0_n, l2.f_gamma0_nm, l2.guide_yaw
    _pack_one_side(rec, LEVEL2, np.asarray(l2.k)[rows], np.asarray(l2.w)[rows], np.asarray(l2.mu)[rows],
                   np.asarray(l2.w_floor)[rows], l2.asg_window, l2.u_plus, False, ts)
    one_side.append(OneSideNames("level2", LEVEL2, ("force", "torque")[: len(rows)], ("N", "N·m")[: len(rows)],
                                 l2.u_plus))
    add(ONE_SIDE, "level2", l2.min_free_fraction, LEVEL2)
    rec["k3_v"], rec["u3_plus"], rec["k3_c"] = config.level3.k_v, config.level3.u_plus, config.level3.centring_gain
    rec["k3_w"] = config.level3.angle_damping
    add(SPEED, "speed", config.level3.min_free_fraction)
    rec["q0"] = np.radians(np.asarray(config.level4.q0_deg, dtype=float))
    rec["k4_v"], rec["k4_p"] = config.level4.k_v, config.level4.k_p
    rec["k4_gate"] = config.level4.pull_with_push
    add(HOME, "home", None)
    rec["n_levels"] = len(levels)
    assert len(levels) <= MAX_LEVELS
    _pack_safety(rec, config, model, one_side)
    _pack_preposition(rec, config)
    return LawModel(record, tuple(levels), tuple(one_side), ts)


def pack_chain(rec: np.void, model: SawyerModel) -> None:
    """The kinematic chain of ``model`` (joint placements, axes, the tool frame) into the model record ``rec``."""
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
        rec["chain_R"][k], rec["chain_p"][k] = placement.rotation, placement.translation
        rec["axis"][k] = _AXES[m.joints[k + 1].shortname()]
    rec["tool_R"], rec["tool_p"] = frame.placement.rotation, frame.placement.translation


def _pack_one_side(rec: np.void, slot: int, k: np.ndarray, w: np.ndarray, mu: np.ndarray, floor: np.ndarray,
                   window: int, u_plus: float, predictive: bool, ts: float) -> None:
    """A one-side level's gains: K, the switching gain's start max(W, floor), μ·Tₛ and floor (eq. (21))."""
    m = k.shape[0]
    floor = np.broadcast_to(np.asarray(floor, dtype=float), (m,))
    mu = np.broadcast_to(np.asarray(mu, dtype=float), (m,))
    rec["present"][slot], rec["m"][slot] = True, m
    rec["k"][slot, :m] = k
    rec["w0"][slot, :m] = np.maximum(np.asarray(w, dtype=float), floor)
    rec["mu_ts"][slot, :m], rec["w_floor"][slot, :m] = ts * mu, floor
    rec["window"][slot], rec["u_plus"][slot] = window, u_plus
    rec["predictive"][slot], rec["adaptive"][slot] = predictive, bool(np.any(mu != 0.0))


def _pack_guard(rec: np.void, config: ControllerConfig, model: SawyerModel) -> tuple[tuple[str, ...], tuple[str, ...]]:
    """The guard's rows: joint limits (with the margin), reach, radius, fences, in that order; W
    fixed (μ = 0); K at least each joint's braking time v_max/a_max on its limit rows."""
    g = config.guard
    margin = math.radians(g.margin_deg)
    rec["jl_upper"], rec["jl_lower"] = model.upper - margin, model.lower + margin
    names = [f"j{i}_upper" for i in range(NQ)] + [f"j{i}_lower" for i in range(NQ)]
    units = ["rad"] * (2 * NQ)
    weights = [g.w] * (2 * NQ)
    if g.reach:
        rec["reach"], rec["reach_floor"], rec["reach_length"] = True, g.min_singular_value, g.singular_length_m
        rec["reach_skip"] = REACH_SKIP_ABOVE
        names.append("reach"), units.append("m/rad"), weights.append(g.w_reach)
    if g.max_radius_m > 0.0:
        rec["radius"], rec["max_radius"] = True, g.max_radius_m
        rec["shoulder0"] = model.joint_origin("right_j1", np.zeros(NQ))
        names.append("radius"), units.append("m"), weights.append(g.w_workspace)
    fences = g.fences()
    if len(fences) > MAX_FENCES:
        raise ConfigError("guard.fence_planes", f"the guard takes at most {MAX_FENCES} fences (planes and box faces "
                                                f"together), got {len(fences)}")
    nf = len(fences)
    rec["n_fences"] = nf
    for f, (normal, offset, name) in enumerate(fences):
        rec["fence_n"][f], rec["fence_d"][f] = normal, offset
        names.append(name), units.append("m"), weights.append(g.w_workspace)
    m = len(names)
    assert m <= MAX_ROWS
    k = np.full(m, g.k)
    braking = model.velocity_limit / model.acceleration_limit  # the speed ratio cancels out
    k[: 2 * NQ] = np.maximum(g.k, np.concatenate((braking, braking)))
    w = np.asarray(weights, dtype=float)
    _pack_one_side(rec, GUARD, k, w, np.zeros(m), w, 1, g.u_plus, g.predictive, config.ts_s)
    return tuple(names), tuple(units)


def _pack_safety(rec: np.void, config: ControllerConfig, model: SawyerModel, one_side: list[OneSideNames]) -> None:
    """The safety layer's limits, the input checks and the violation watches of the guard and level 1
    (each row's allowance by its unit, from ``one_side``)."""
    sc = config.safety
    rec["limits"] = limits_array(model.velocity_limit * sc.speed_ratio, model.acceleration_limit * sc.speed_ratio,
                               model.lower, model.upper)
    rec["tool_speed_max"], rec["force_limit"] = sc.tool_speed_max_mps, sc.force_limit_n
    rec["approach_time"], rec["reserve"] = sc.approach_time_s, sc.reserve_fraction
    rec["push_return_step"] = 1.0 if sc.push_return_s == 0.0 else min(1.0, config.ts_s / sc.push_return_s)
    rec["joint_timeout"], rec["wrench_timeout"] = sc.joint_state_timeout_s, sc.wrench_timeout_s
    rec["hold_s"] = sc.violation_time_s
    guard = {"rad": math.radians(sc.guard_excess_deg), "m/rad": sc.guard_excess_reach, "m": sc.guard_excess_m}
    for lv in one_side:
        if lv.slot == GUARD:
            allowance = [guard[u] for u in lv.units]
        elif lv.slot == LEVEL1:
            allowance = [math.radians(sc.level1_excess_deg)] * len(lv.units)
        else:
            continue
        rec["watch"][lv.slot] = True
        rec["allowance"][lv.slot, : len(allowance)] = allowance


def _pack_preposition(rec: np.void, config: ControllerConfig) -> None:
    pc, l1 = config.preposition, config.level1
    rec["pp_enabled"] = pc.enabled
    for a in l1.axes:
        rec["pp_axis"][AXES.index(a)] = True
    rec["pp_ref"] = np.radians(np.asarray(l1.ref_deg, dtype=float))
    rec["pp_dev"] = np.radians(np.asarray(l1.max_dev_deg, dtype=float))
    rec["pp_gain"], rec["pp_position_gain"] = pc.gain, pc.position_gain
    rec["pp_rate_max"] = math.radians(pc.max_rate_deg_s)
    rec["pp_step_max"] = math.radians(pc.max_accel_deg_s2) * config.ts_s
    rec["pp_done_fraction"], rec["pp_timeout"] = pc.done_fraction, pc.timeout_s
    rec["pp_home_gain"] = HOME_GAIN
    rec["pp_integral_gain"], rec["pp_integral_max"] = pc.integral_gain, math.radians(pc.integral_max_deg_s)


def new_state(law: LawModel) -> np.ndarray:
    """The state record of a controller that has run no tick (:func:`reset_state` of a zeroed one)."""
    state = new_record(STATE)
    reset_state(law, state)
    return state


def new_work() -> np.ndarray:
    """A work record (zeroed: a tick writes what it reads of it first)."""
    return new_record(WORK)


def reset_state(law: LawModel, state_rec: np.ndarray, work_rec: np.ndarray | None = None) -> None:
    """Forget all history: zero command, no wrench or velocity history, the switching gains back to
    their start, no stop latched (the count of stops is kept), the phase not started; the work
    record, if given, zeroed too."""
    stops = int(state_rec[0]["stop_count"])
    state_rec[...] = np.zeros(1, dtype=STATE)
    if work_rec is not None:
        work_rec[...] = np.zeros(1, dtype=WORK)
    state, model = state_rec[0], law.record[0]
    state["stop_count"] = stops
    state["phase"] = NOT_STARTED
    state["gain"] = model["w0"]
    state["phi"] = -1.0
    state["push_scale"] = 1.0


def reset_stop(state_rec: np.ndarray) -> None:
    """Clear a latched stop and the violation clocks; the next tick decides again between
    pre-positioning and engaging, with no wrench history and the velocity filter restarted."""
    state = state_rec[0]
    state["stopped"], state["stop_code"] = False, 0
    state["since"] = 0.0
    state["phase"] = NOT_STARTED
    state["has_wrench_prev"] = False
    state["has_deviation"] = False
