"""The control law (controller.law, the one production implementation) against its numpy oracle.

Two kinds of input sequences are fed to :class:`controller.core.CooperativeController` and to the
oracle :class:`oracle.numpy_controller.NumpyController` alike, tick by tick:

* recorded from closed-loop scenario runs, chosen so that every kind of row takes part: level 2
  pushing and level 1 holding (push_release), the radius and reach rows (pull_to_edge), a
  joint-limit row with predictive activation (pull_to_joint_limit), a fence (push_down_on_table),
  three constrained axes reached by pre-positioning (experiment2);
* random: random configurations (inside and outside level 1's bounds, so pre-positioning runs),
  random profiles, piecewise-constant pushes with steps, one-tick spikes past the force limit,
  stale and non-finite inputs, the stops they latch, operator resets and full resets.

Every tick's phase, command and status must agree to round-off. A discontinuous law amplifies
round-off: where a row's φ sits at 0 to round-off, the two may switch it on different ticks, and
through the integrated command every tick after differs. The random test tells such a flip apart
from a real difference (see :func:`compare`): a difference is a flip only where the first tick
that parts has a row within round-off of its switching point; the flips are counted and bounded.
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
import textwrap
from dataclasses import dataclass
from functools import lru_cache

import numpy as np
import pytest

from contract.errors import ConfigError
from contract.robot import NEUTRAL_POSE
from controller.config import load_config
from controller.core import CooperativeController, Phase, TickInputs, TickStatus
from controller.law.model import new_state, new_work, reset_state
from controller.law.records import STATUS, new_record
from controller.law.tick import tick as law_tick
from tests.support.oracle.numpy_controller import NumpyController
from sim_backend.experiments.lockstep import run_lockstep
from sim_backend.world.kinematic import KinematicPlant
from sim_backend.world.scenario import load_scenario

REPO = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
COMMAND_TOL = 1e-9  # rad/s: round-off through the solver, far below any limit's scale
NOT_IN_THE_ORACLE = {"rebias.enabled": False, "operator.hand_on_signal": "", "preposition.integral_gain": 0.0,
                     "level4.pull_with_push": False}
"""The face's options the oracle does not mirror, at their paper values (off) in the recorded runs: the
re-bias and the hand-on signal (issue 25 §3) act on the wrench before the law, and
tests/controller/test_rebias.py and test_hand_on_loop.py check them by their properties; the
pre-positioning's integral and the pull home scaled by the push (issue 25 §4) are the law's, checked in
closed loop by test_prepositioning_through_velocity_loop_errors.py and
test_home_pull_leaves_a_resting_tool_alone.py."""


@lru_cache(maxsize=None)
def recorded(name: str, overrides: tuple = (), physics: str = "kinematic",
             max_s: float | None = None) -> tuple[dict, list[TickInputs]]:
    """(the scenario's controller overrides plus ``overrides``, every tick's inputs) of a lockstep run
    (to its end, or ``max_s`` simulated seconds)."""
    sc = load_scenario(name)
    settings = {**sc.controller, **NOT_IN_THE_ORACLE, **dict(overrides)}
    inputs: list[TickInputs] = []
    run_lockstep(sc, load_config(None, settings), max_s=max_s or sc.scripted_duration() + 10, physics=physics,
                 record_inputs=inputs)
    return settings, inputs


def mismatch(i: int, law: tuple[np.ndarray, TickStatus], oracle: tuple[np.ndarray, TickStatus]) -> str | None:
    """What differs between the law's and the oracle's tick ``i`` (command, phase, status), or None."""
    (out_l, st_l), (out_o, st_o) = law, oracle
    if st_l.phase is not st_o.phase:
        return f"tick {i}: phase {st_l.phase} against the oracle's {st_o.phase}"
    err = float(np.max(np.abs(out_l - out_o)))
    if not err < COMMAND_TOL:
        return f"tick {i} ({st_l.phase.value}): commands differ by {err:.3g} rad/s"
    if st_l.active != st_o.active:
        return f"tick {i}: rows in force {st_l.active} against {st_o.active}"
    for a, b in zip(st_l.levels, st_o.levels, strict=True):
        if a.name != b.name or a.names != b.names:
            return f"tick {i}: levels {a.name} {a.names} against {b.name} {b.names}"
        if not np.allclose(a.phi, b.phi, rtol=0, atol=1e-9):
            return f"tick {i}: {a.name} φ {a.phi} against {b.phi}"
        if not np.allclose(a.weights, b.weights, rtol=0, atol=1e-12):
            return f"tick {i}: {a.name} W {a.weights} against {b.weights}"
    if not np.allclose(st_l.qdd, st_o.qdd, rtol=1e-9, atol=1e-7):
        return f"tick {i}: q̈ {st_l.qdd} against {st_o.qdd}"
    if st_l.qdd_levels.keys() != st_o.qdd_levels.keys():
        return f"tick {i}: levels solved {list(st_l.qdd_levels)} against {list(st_o.qdd_levels)}"
    if st_l.stop != st_o.stop or st_l.stop_count != st_o.stop_count:
        return f"tick {i}: stop {st_l.stop} (#{st_l.stop_count}) against {st_o.stop} (#{st_o.stop_count})"
    if not abs(st_l.tool_speed_mps - st_o.tool_speed_mps) < 1e-9:
        return f"tick {i}: tool speed {st_l.tool_speed_mps} against {st_o.tool_speed_mps}"
    if not np.allclose(st_l.rpy, st_o.rpy, rtol=0, atol=1e-12):
        return f"tick {i}: rpy {st_l.rpy} against {st_o.rpy}"
    return None


def replay(settings: dict, inputs: list[TickInputs]) -> dict[str, int]:
    """Feed the same inputs to the law and the oracle; assert they agree at every tick. Returns how
    many ticks each kind of row was in force, so a test can show what it covered."""
    law = CooperativeController(load_config(None, settings))
    oracle = NumpyController(load_config(None, settings))
    seen: dict[str, int] = {}
    for i, x in enumerate(inputs):
        a, b = law.tick(x), oracle.tick(x)
        problem = mismatch(i, a, b)
        assert problem is None, problem
        for row in a[1].active:
            seen[row] = seen.get(row, 0) + 1
    return seen


def test_a_push_and_release_on_the_physics_gives_the_oracle_s_commands_at_every_tick() -> None:
    seen = replay(*recorded("push_release", physics="pybullet"))
    assert seen.get("level2.force", 0) > 10


def test_level_3s_angle_damping_on_the_physics_gives_the_oracle_s_commands_at_every_tick() -> None:
    # Off in every shipped file (docs/ride.md), so no other replay runs it: on here, at the values
    # the ride's measurements used, the law and the oracle must agree tick by tick.
    overrides = (("level3.angle_damping", 15.0), ("level3.centring_gain", 50.0))
    settings, inputs = recorded("push_release", overrides, physics="pybullet")
    assert settings["level3.angle_damping"] == 15.0
    seen = replay(settings, inputs)
    assert seen.get("level2.force", 0) > 10


# With predictive activation the guard's barrier slows the push before the wall, so its rows
# hardly switch on; these tests switch it off for the guard to drive its rows into force.
NO_GUARD_BARRIER = (("guard.predictive", False),)


@pytest.mark.slow  # a recorded lockstep run replayed through the law and the oracle
def test_the_reach_and_radius_rows_at_the_edge_of_the_workspace_agree_with_the_oracle() -> None:
    seen = replay(*recorded("pull_to_edge", NO_GUARD_BARRIER))
    assert seen.get("guard.radius", 0) > 100 and seen.get("level2.force", 0) > 100


@pytest.mark.slow  # a recorded lockstep run replayed through the law and the oracle
def test_the_reach_row_s_analytic_gradient_agrees_with_the_oracle_once_it_is_near_its_floor() -> None:
    # Without the radius row the pull stretches the arm until the reach row takes over. The paper's
    # u1+ = 0.005 keeps level 1's rows in force for longer than the scenario's 0.05, which corrects
    # within a few ticks: this test is about the two paths agreeing while both levels act (so the
    # paper's K2 and no centring term, which would keep pitch inside its bound).
    seen = replay(*recorded("pull_to_edge", (("guard.max_radius_m", 0.0), ("level1.u_plus", 0.005),
                                             ("level2.k", (0.05, 0.05)), ("level2.u_plus", 0.05),
                                             ("level3.centring_gain", 0.0),
                                             *NO_GUARD_BARRIER)))
    assert seen.get("guard.reach", 0) > 50
    assert seen.get("level1.roll", 0) > 50 and seen.get("level1.pitch", 0) > 50  # level 1 holds beneath it


@pytest.mark.slow  # a recorded lockstep run replayed through the law and the oracle
def test_a_joint_limit_row_with_predictive_activation_agrees_with_the_oracle() -> None:
    # The push let back at once, so the row holds the limit itself for longer (100 ticks with 0.3 s)
    seen = replay(*recorded("pull_to_joint_limit", (("safety.push_return_s", 0.0),)))
    assert seen.get("guard.j6_upper", 0) > 100 and seen.get("level2.torque", 0) > 50


@pytest.mark.slow  # a recorded lockstep run replayed through the law and the oracle
def test_a_push_the_barrier_held_back_and_lets_back_over_push_return_s_agrees_with_the_oracle() -> None:
    settings, inputs = recorded("pull_to_edge")
    assert settings["safety.push_return_s"] > 0.0  # the scenario's: the barrier's push comes back in steps
    seen = replay(settings, inputs)
    assert seen.get("guard.radius", 0) > 0 and seen.get("level2.force", 0) > 100


def test_a_fence_row_agrees_with_the_oracle() -> None:
    seen = replay(*recorded("push_down_on_table", NO_GUARD_BARRIER))
    assert seen.get("guard.plane0", 0) > 100


def _random_push_inputs(seed: int, seconds: float = 12.0) -> list[TickInputs]:
    """Every tick's inputs of a kinematic closed loop (30 Hz lag) driven by the oracle: 0.15 rad
    from home, then constant pushes of N(0, 6) N per base axis, a new one every 2 s. The limits,
    the barrier and the guard's rows all bind here, at bounds the admission meets exactly."""
    rng = np.random.default_rng(seed)
    ctl = NumpyController()
    plant = KinematicPlant(q=np.radians(ctl.config.level4.q0_deg) + rng.normal(0.0, 0.15, 7), bandwidth_hz=30.0)
    inputs, force = [], np.zeros(3)
    for k in range(int(seconds / ctl.ts)):
        if k % int(2.0 / ctl.ts) == 0:
            force = rng.normal(0.0, 6.0, 3)
        kin = ctl.model.kinematics(plant.q)
        now = int(round(k * ctl.ts * 1e9))
        inputs.append(TickInputs(plant.q.copy(), plant.dq.copy(), np.concatenate([kin.rotation.T @ force, np.zeros(3)]),
                                 now, now, now))
        dq_cmd, _ = ctl.tick(inputs[-1])
        plant.step(dq_cmd, ctl.ts)
    return inputs


@pytest.mark.slow  # three 12 s closed loops through the oracle, replayed into the law
def test_random_pushes_into_the_workspace_edges_agree_with_the_oracle_at_every_tick() -> None:
    seen: dict[str, int] = {}
    for seed in (0, 3, 4):  # seeds whose pushes bring level 1 in (seeds 1 and 2: under 10 ticks)
        for row, n in replay({}, _random_push_inputs(seed)).items():
            seen[row] = seen.get(row, 0) + n
    assert seen.get("level1.roll", 0) + seen.get("level1.pitch", 0) > 50
    assert sum(n for row, n in seen.items() if row.startswith("guard.")) > 20


@pytest.mark.slow  # a recorded lockstep run replayed through the law and the oracle
def test_three_constrained_axes_after_pre_positioning_agree_with_the_oracle() -> None:
    settings, inputs = recorded("experiment2")
    law = CooperativeController(load_config(None, settings))
    phases = [law.tick(x)[1].phase for x in inputs[:400]]
    assert Phase.PREPOSITIONING in phases and Phase.ENGAGED in phases  # the move, and the hand-over
    replay(settings, inputs)


def test_the_paper_profile_without_guard_or_prediction_and_with_a_wrench_filter_agrees_with_the_oracle() -> None:
    settings, inputs = recorded("push_release", physics="pybullet")
    replay({**settings, "guard.enabled": False, "level1.predictive": False, "wrench_filter_hz": 20.0,
            "level2.guide_yaw": False}, inputs)


# --- random input sequences, each tick from the same state ----------------------------------------

FLIP_PHI = 1e-9
"""A row whose φ is within this of 0 may switch on in one implementation and not the other."""


@dataclass
class RandomRun:
    ticks: int = 0
    flips: int = 0
    stops: dict[str, int] | None = None
    phases: dict[str, int] | None = None
    resets: int = 0
    refused: int = 0
    rows: dict[str, int] | None = None


def random_settings(rng: np.random.Generator) -> dict:
    """A random profile: the paper's, with the options that change the law's paths drawn at random."""
    three_axes = bool(rng.random() < 0.3)
    return {
        "guard.predictive": bool(rng.random() < 0.7),
        "level1.predictive": bool(rng.random() < 0.7),
        "level1.u_plus": float(rng.choice([0.005, 0.05])),
        "level1.axes": ["roll", "pitch", "yaw"] if three_axes else ["roll", "pitch"],
        "level2.guide_yaw": not three_axes and bool(rng.random() < 0.7),
        "wrench_filter_hz": float(rng.choice([0.0, 20.0])),
        "velocity_source": str(rng.choice(["position", "reported"])),
        "preposition.enabled": bool(rng.random() < 0.9),
        "guard.max_radius_m": float(rng.choice([0.0, 0.78])),
    }


def compare(i: int, law: tuple[np.ndarray, TickStatus], oracle: tuple[np.ndarray, TickStatus]) -> str | None:
    """None if the two ticks agree or part only by a flip (a row in force in one and not the other,
    at |φ| < FLIP_PHI in both: round-off on the switching point); else what differs."""
    problem = mismatch(i, law, oracle)
    if problem is None:
        return None
    (_, st_l), (_, st_o) = law, oracle
    differing = set(st_l.active) ^ set(st_o.active)
    if differing and st_l.phase is st_o.phase:
        near = all(abs(float(s.phi[s.names.index(row.split(".", 1)[1])])) < FLIP_PHI
                   for row in differing for s in (st_l.level(row.split(".", 1)[0]), st_o.level(row.split(".", 1)[0])))
        if near:
            return "flip"
    return problem


def run_random(seed: int, seconds: float = 5.0) -> RandomRun:
    """One random sequence: a random profile and start, pushes with steps, spikes past the force
    limit, stale and non-finite inputs, operator resets and full resets. A kinematic plant (30 Hz
    lag) follows the law's commands. Before every tick the oracle takes the law's state, so each
    tick is compared from the same state and any difference is that tick's own."""
    rng = np.random.default_rng(seed)
    cfg = load_config(None, random_settings(rng))
    law, oracle = CooperativeController(cfg), NumpyController(cfg)
    home = np.radians(cfg.level4.q0_deg)
    q0 = home + rng.normal(0.0, 0.2, 7)
    if rng.random() < 0.4:
        q0[5] += rng.choice([-1.0, 1.0]) * rng.uniform(0.1, 0.5)  # the wrist tilts the tool out of level 1's bounds
    lo, hi = law.model.lower + 0.2, law.model.upper - 0.2
    plant = KinematicPlant(q=np.clip(q0, lo, hi), bandwidth_hz=30.0)
    run = RandomRun(stops={}, phases={}, rows={})
    ts_ns = int(round(cfg.ts_s * 1e9))
    push, next_step, latched = np.zeros(6), 0, 0
    for k in range(int(seconds / cfg.ts_s)):
        if k >= next_step:  # a step in the push
            push = np.concatenate([rng.normal(0.0, 6.0, 3), rng.normal(0.0, 0.4, 3)])
            next_step = k + int(rng.integers(10, 100))
        R = law.model.tool_pose(plant.q)[1]
        wrench = np.concatenate([R.T @ push[:3], R.T @ push[3:]])
        now = k * ts_ns + int(rng.integers(0, 2_000_000))
        joint_at = wrench_at = now - int(rng.integers(0, 20_000_000))
        q, dq = plant.q.copy(), plant.dq.copy()
        roll = rng.random() * 3.0  # a bad input on 1.7 % of the ticks
        if roll < 0.01:
            wrench[:3] *= rng.uniform(45.0, 60.0) / max(np.linalg.norm(wrench[:3]), 1e-6)  # a spike past the limit
        elif roll < 0.02:
            joint_at = now - 150_000_000  # joint states 150 ms old
        elif roll < 0.03:
            wrench_at = now - 150_000_000
        elif roll < 0.035:
            wrench[int(rng.integers(0, 6))] = np.nan
        elif roll < 0.04:
            dq[int(rng.integers(0, 7))] = np.inf
        x = TickInputs(q, dq, wrench, now, joint_at, wrench_at, joint_at)
        oracle.take_state(law)
        a, b = law.tick(x), oracle.tick(x)
        verdict = compare(k, a, b)
        assert verdict in (None, "flip"), f"seed {seed}: {verdict}"
        run.flips += verdict == "flip"
        run.ticks += 1
        st = a[1]
        run.phases[st.phase.value] = run.phases.get(st.phase.value, 0) + 1
        for row in st.active:
            run.rows[row] = run.rows.get(row, 0) + 1
        if st.stop_count > latched:  # a stop latched this tick
            latched = st.stop_count
            run.stops[st.stop.code] = run.stops.get(st.stop.code, 0) + 1
        if st.stop is not None:
            if rng.random() < 0.25:  # an operator's reset, refused while its cause lasts
                clean = TickInputs(q, plant.dq.copy(), np.zeros(6), now, now, now, now)
                asked = clean if rng.random() < 0.7 else x
                refusal = law.reset_refusal(asked)
                assert refusal == oracle.reset_refusal(asked)
                if refusal is None:
                    law.reset_stop()
                    run.resets += 1
                else:
                    run.refused += 1
        elif rng.random() < 0.003:
            law.reset()
            run.resets += 1
        plant.step(a[0], cfg.ts_s)
    return run


@pytest.mark.slow  # 30 random sequences through the law and the oracle
def test_random_sequences_with_stops_and_resets_agree_with_the_oracle_tick_by_tick() -> None:
    runs = [run_random(seed) for seed in range(30)]
    ticks = sum(r.ticks for r in runs)
    flips = sum(r.flips for r in runs)
    stops: dict[str, int] = {}
    phases: dict[str, int] = {}
    rows: dict[str, int] = {}
    for r in runs:
        for d, into in ((r.stops, stops), (r.phases, phases), (r.rows, rows)):
            for key, n in d.items():
                into[key] = into.get(key, 0) + n
    print(f"{ticks} ticks, {flips} flips, stops {stops}, phases {phases}, resets {sum(r.resets for r in runs)}, "
          f"refused {sum(r.refused for r in runs)}")
    # what the sequences covered: every phase, the input stops, resets of both kinds, each level's rows
    assert {"prepositioning", "engaged", "stopped"} <= phases.keys()
    assert {"force_limit", "stale_joint_state", "stale_wrench", "non_finite_wrench", "non_finite_joint_state"} <= stops.keys()
    assert sum(r.resets for r in runs) > 10 and sum(r.refused for r in runs) > 0
    assert any(row.startswith("guard.") for row in rows) and any(row.startswith("level1.") for row in rows)
    assert flips <= ticks * 1e-3, f"{flips} flips in {ticks} ticks"


# --- stops, inputs, and what the law takes ---------------------------------------------------------

def engaged_at_neutral(**overrides) -> tuple[CooperativeController, NumpyController, TickInputs]:
    cfg = load_config(None, overrides) if overrides else None
    still = TickInputs(np.array(NEUTRAL_POSE), np.zeros(7), np.zeros(6), 0, 0, 0)
    pair = CooperativeController(cfg), NumpyController(cfg)
    for ctl in pair:
        ctl.tick(still)
        assert ctl.phase is Phase.ENGAGED
    return pair[0], pair[1], still


def test_a_level1_row_held_past_its_allowance_stops_with_the_oracle_s_reason() -> None:
    law, oracle, _ = engaged_at_neutral()
    tilted = np.array(NEUTRAL_POSE)
    tilted[5] += math.radians(4.0)  # the wrist tilts the tool 4° away: 3° past the 1° bound
    statuses = []
    for ctl in (law, oracle):
        for k in range(60):  # 1.2 s at 50 Hz; the watch holds 0.5 s
            out, st = ctl.tick(TickInputs(tilted, np.zeros(7), np.zeros(6), 0, 0, 0))
            if st.stop is not None:
                break
        statuses.append((k, st.stop, st.phase))
    assert statuses[0] == statuses[1]
    assert statuses[0][1].code == "orientation_lost" and statuses[0][1].detail.startswith("level1: roll")
    assert statuses[0][2] is Phase.STOPPED


def test_stale_or_non_finite_inputs_stop_with_the_oracle_s_diagnostics() -> None:
    for bad in (
        TickInputs(np.array(NEUTRAL_POSE), np.zeros(7), np.zeros(6), 300_000_000, 0, 300_000_000),  # joints 300 ms old
        TickInputs(np.array(NEUTRAL_POSE), np.zeros(7), np.array([np.nan, 0, 0, 0, 0, 0]), 0, 0, 0),
        TickInputs(np.array(NEUTRAL_POSE), np.zeros(7), np.array([50.0, 0, 0, 0, 0, 0]), 0, 0, 0),
    ):
        law, oracle, _ = engaged_at_neutral()
        (out_l, st_l), (out_o, st_o) = law.tick(bad), oracle.tick(bad)
        assert st_l.stop is not None and st_l.stop == st_o.stop and np.array_equal(out_l, out_o)


def test_a_start_outside_the_bounds_with_pre_positioning_disabled_stops_with_the_oracle_s_reason() -> None:
    tilted = np.array(NEUTRAL_POSE)
    tilted[5] += math.radians(10.0)
    cfg = load_config(None, {"preposition.enabled": False})
    x = TickInputs(tilted, np.zeros(7), np.zeros(6), 0, 0, 0)
    (out_l, st_l), (out_o, st_o) = CooperativeController(cfg).tick(x), NumpyController(cfg).tick(x)
    assert st_l.stop == st_o.stop and st_l.stop.code == "outside_allowed_region"
    assert st_l.phase is Phase.STOPPED and not out_l.any()


def test_every_phase_s_command_comes_from_the_law_s_data() -> None:
    """The command a tick returns is the law's output in its work record, whatever the phase: the
    face's command equals that of the compiled tick run on records of its own beside it, whose
    output a marker shows written anew every tick."""
    tilted = np.array(NEUTRAL_POSE)
    tilted[5] += math.radians(10.0)  # outside the bounds: pre-positioning first
    ctl = CooperativeController()
    state, work, status = new_state(ctl.law), new_work(), new_record(STATUS)
    reset_state(ctl.law, state, work)  # as the face's reset() leaves its own
    plant = KinematicPlant(q=tilted, bandwidth_hz=30.0)
    seen = set()
    for k in range(400):
        work["out"][0] = 123.0  # a marker every tick overwrites
        now = k * 20_000_000
        stale = 300_000_000 if k == 350 else 0
        q, dq = plant.q.copy(), plant.dq.copy()
        out, st = ctl.tick(TickInputs(q, dq, np.zeros(6), now, now - stale, now))
        law_tick(ctl.law.record, state, work, status, q, dq, np.zeros(6), stale * 1e-9, 0.0, now, True)
        assert not np.any(work["out"][0] == 123.0) and np.array_equal(out, work["out"][0])
        seen.add(st.phase)
        plant.step(out, ctl.ts)
    assert seen == {Phase.PREPOSITIONING, Phase.ENGAGED, Phase.STOPPED}


def test_inputs_of_another_dtype_or_layout_are_converted_rather_than_compiled_mid_run() -> None:
    law, oracle, still = engaged_at_neutral()
    odd = TickInputs(np.array(NEUTRAL_POSE, dtype=np.float32), np.zeros(14)[::2], np.zeros(6, dtype=int), 0, 0, 0)
    out_l, _ = law.tick(odd)
    out_o, _ = oracle.tick(odd)
    assert np.max(np.abs(out_l - out_o)) < COMMAND_TOL


def test_a_configuration_larger_than_the_law_takes_is_refused_with_what_to_change() -> None:
    planes = [[0.0, 0.0, 1.0, -2.0 - i] for i in range(20)]  # 14 + reach + radius + 20 rows > 32
    with pytest.raises(ConfigError, match="at most 16 fences"):
        CooperativeController(load_config(None, {"guard.fence_planes": planes}))


def test_the_law_allocates_nothing_in_steady_state() -> None:
    """Numba's runtime counts its allocations (NUMBA_NRT_STATS=1, set before Numba loads: hence a
    subprocess, running the benchmark's own measurement). Calling a compiled function wraps each
    array argument once; a do-nothing function with the same arguments costs exactly that, so any
    allocation inside the tick shows as excess."""
    script = textwrap.dedent("""
        import json, sys
        sys.path.insert(0, "benchmarks")
        from controller_step import allocations, record_inputs  # sets NUMBA_NRT_STATS first
        from controller.config import load_config
        print(json.dumps(allocations(load_config(), record_inputs(2.0))))
    """)
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([REPO, os.environ.get("PYTHONPATH", "")])}
    done = subprocess.run([sys.executable, "-c", script], env=env, cwd=REPO, capture_output=True, text=True,
                          timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]
    figures = json.loads(done.stdout.splitlines()[-1])
    assert figures["argument_wrappers_per_call"] > 0  # the counter works: argument wrapping shows
    assert figures["kernel_allocations_per_tick"] == 0


def test_priming_the_tick_before_a_deadline_changes_nothing_it_returns() -> None:
    """The loop's warm-up (``prime``) runs the law on a scratch copy of its data: a controller primed
    before every tick, with the inputs of 1 ms earlier, sends exactly what an unprimed one sends."""
    rng = np.random.default_rng(3)
    primed, plain = CooperativeController(), CooperativeController()
    plant = KinematicPlant(q=np.radians(plain.config.level4.q0_deg) + rng.normal(0.0, 0.1, 7), bandwidth_hz=30.0)
    ts, force, engaged = plain.ts, np.zeros(3), 0
    for k in range(int(6.0 / ts)):
        if k % 50 == 0:
            force = rng.normal(0.0, 6.0, 3)
        R = plain.model.tool_pose(plant.q)[1]
        wrench = np.concatenate([R.T @ force, np.zeros(3)])
        now = int(k * ts * 1e9)
        early = TickInputs(plant.q + 1e-4, plant.dq * 0.9, wrench * 1.1, now - 1_000_000, now - 1_000_000, now - 1_000_000)
        primed.prime(early)
        inputs = TickInputs(plant.q.copy(), plant.dq.copy(), wrench, now, now, now)
        a, sa = primed.tick(inputs)
        b, sb = plain.tick(TickInputs(plant.q.copy(), plant.dq.copy(), wrench.copy(), now, now, now))
        np.testing.assert_array_equal(a, b)
        assert sa.active == sb.active
        engaged += sb.phase is Phase.ENGAGED
        plant.step(b, ts)
    assert engaged > 100


def test_the_law_is_cached_under_a_digest_of_all_its_modules_and_the_stop_registry() -> None:
    """Numba keys a function's cache on its own file: a tick cached before a change to a limit in
    another module of the law ran the old limit (seen while this was written). Every function of the
    law is cached under one directory named after a digest of all the law's modules and of the stop
    registry (whose numbers the law freezes), so a change to any of them compiles the law afresh;
    and the process's own cache setting is left as it was for other compiled code."""
    import hashlib
    from pathlib import Path

    import numba

    import contract.stop_codes
    from controller.law import jit, limits
    from controller.law.tick import tick

    law_dir = Path(jit.__file__).resolve().parent
    sources = [*sorted(law_dir.glob("*.py")), Path(contract.stop_codes.__file__).resolve()]
    digest = hashlib.sha256(b"".join(p.read_bytes() for p in sources)).hexdigest()[:16]
    assert jit.cache_dir().endswith(f"law-{digest}")
    for fn in (tick, limits.clamp, limits.ball_scale):
        assert fn._cache._cache_path.startswith(jit.cache_dir())
    assert numba.config.CACHE_DIR == os.environ.get("NUMBA_CACHE_DIR", "")
