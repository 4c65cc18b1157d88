"""The compiled engaged tick (controller.kernel) against the numpy core it mirrors.

Inputs are recorded from closed-loop scenario runs, chosen so that every kind of row takes part:
level 2 pushing and level 1 holding (push_release), the radius and reach rows (pull_to_edge), a
joint-limit row with predictive activation (pull_to_joint_limit), a fence (push_down_on_table),
three constrained axes reached by pre-positioning (experiment2). Each recording is replayed into a
compiled controller and a numpy one; every tick's command and status must agree to round-off.
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
import textwrap
from functools import lru_cache

import numpy as np

from contract.robot import NEUTRAL_POSE
from controller.config import load_config
from controller.core import CooperativeController, Phase, TickInputs
from sim_backend.lockstep import run_lockstep
from sim_backend.scenario import load_scenario

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
COMMAND_TOL = 1e-9  # rad/s: round-off through the solver, far below any limit's scale


@lru_cache(maxsize=None)
def recorded(name: str, overrides: tuple = (), plant: str = "kinematic",
             max_s: float | None = None) -> tuple[dict, list[TickInputs]]:
    """(the scenario's controller overrides plus ``overrides``, every tick's inputs) of a lockstep run
    (to its end, or ``max_s`` simulated seconds)."""
    sc = load_scenario(name)
    settings = {**sc.controller, **dict(overrides)}
    inputs: list[TickInputs] = []
    run_lockstep(sc, load_config(None, settings), max_s=max_s or sc.scripted_duration() + 10, plant=plant,
                 record_inputs=inputs)
    return settings, inputs


def replay(settings: dict, inputs: list[TickInputs]) -> dict[str, int]:
    """Feed the same inputs to a compiled and a numpy controller; assert they agree at every tick.
    Returns how many ticks each kind of row was in force, so a test can show what it covered."""
    fast = CooperativeController(load_config(None, settings))
    slow = CooperativeController(load_config(None, settings), compiled=False)
    assert fast.kernel_unavailable is None and slow.kernel_unavailable == "compiled=False"
    seen: dict[str, int] = {}
    for i, x in enumerate(inputs):
        out_f, st_f = fast.tick(x)
        out_s, st_s = slow.tick(x)
        assert st_f.phase is st_s.phase, f"tick {i}: phase {st_f.phase} against numpy's {st_s.phase}"
        err = float(np.max(np.abs(out_f - out_s)))
        assert err < COMMAND_TOL, f"tick {i} ({st_f.phase.value}): commands differ by {err:.3g} rad/s"
        assert st_f.active == st_s.active, f"tick {i}: rows in force {st_f.active} against {st_s.active}"
        for a, b in zip(st_f.levels, st_s.levels):
            assert a.name == b.name and a.names == b.names
            np.testing.assert_allclose(a.phi, b.phi, rtol=0, atol=1e-9, err_msg=f"tick {i} {a.name} φ")
            np.testing.assert_allclose(a.weights, b.weights, rtol=0, atol=1e-12, err_msg=f"tick {i} {a.name} W")
        np.testing.assert_allclose(st_f.qdd, st_s.qdd, rtol=1e-9, atol=1e-7, err_msg=f"tick {i} q̈")
        assert st_f.qdd_levels.keys() == st_s.qdd_levels.keys()
        assert st_f.stop == st_s.stop and st_f.stop_count == st_s.stop_count
        assert abs(st_f.tool_speed_mps - st_s.tool_speed_mps) < 1e-9
        for row in st_f.active:
            seen[row] = seen.get(row, 0) + 1
    return seen


def test_a_push_and_release_on_the_physics_gives_the_numpy_core_s_commands_at_every_tick() -> None:
    seen = replay(*recorded("push_release", plant="pybullet"))
    assert seen.get("level2.force", 0) > 10


# With predictive activation the guard's barrier slows the push before the wall, so its rows
# hardly switch on; these tests switch it off for the guard to drive its rows into force.
NO_GUARD_BARRIER = (("guard.predictive", False),)


def test_the_reach_and_radius_rows_at_the_edge_of_the_workspace_agree_with_numpy() -> None:
    seen = replay(*recorded("pull_to_edge", NO_GUARD_BARRIER))
    assert seen.get("guard.radius", 0) > 100 and seen.get("level2.force", 0) > 100


def test_the_reach_row_s_analytic_gradient_agrees_with_numpy_once_it_is_near_its_floor() -> None:
    # Without the radius row the pull stretches the arm until the reach row takes over. The paper's
    # u1+ = 0.005 keeps level 1's rows in force for longer than the scenario's 0.05, which corrects
    # within a few ticks: this test is about the two paths agreeing while both levels act.
    seen = replay(*recorded("pull_to_edge", (("guard.max_radius_m", 0.0), ("level1.u_plus", 0.005),
                                             *NO_GUARD_BARRIER)))
    assert seen.get("guard.reach", 0) > 50
    assert seen.get("level1.roll", 0) > 50 and seen.get("level1.pitch", 0) > 50  # level 1 holds beneath it


def test_a_joint_limit_row_with_predictive_activation_agrees_with_numpy() -> None:
    seen = replay(*recorded("pull_to_joint_limit"))
    assert seen.get("guard.j6_upper", 0) > 100 and seen.get("level2.torque", 0) > 50


def test_a_fence_row_agrees_with_numpy() -> None:
    seen = replay(*recorded("push_down_on_table", NO_GUARD_BARRIER))
    assert seen.get("guard.plane0", 0) > 100


def _random_push_inputs(seed: int, seconds: float = 12.0) -> list[TickInputs]:
    """Every tick's inputs of a kinematic closed loop (30 Hz lag) driven by the numpy controller:
    0.15 rad from home, then constant pushes of N(0, 6) N per base axis, a new one every 2 s. The
    limits, the barrier and the guard's rows all bind here, at bounds the admission meets exactly."""
    from sim_backend.kinematic import KinematicPlant

    rng = np.random.default_rng(seed)
    ctl = CooperativeController(compiled=False)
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


def test_random_pushes_into_the_workspace_edges_agree_with_numpy_at_every_tick() -> None:
    seen: dict[str, int] = {}
    for seed in (0, 3, 4):  # seeds whose pushes bring level 1 in (seeds 1 and 2: under 10 ticks)
        for row, n in replay({}, _random_push_inputs(seed)).items():
            seen[row] = seen.get(row, 0) + n
    assert seen.get("level1.roll", 0) + seen.get("level1.pitch", 0) > 50
    assert sum(n for row, n in seen.items() if row.startswith("guard.")) > 20


def test_three_constrained_axes_after_pre_positioning_agree_with_numpy() -> None:
    settings, inputs = recorded("experiment2")
    fast = CooperativeController(load_config(None, settings))
    phases = [fast.tick(x)[1].phase for x in inputs[:400]]
    assert Phase.PREPOSITIONING in phases and Phase.ENGAGED in phases  # both paths, and the hand-over
    replay(settings, inputs)


def test_the_paper_profile_without_guard_or_prediction_and_with_a_wrench_filter_agrees_with_numpy() -> None:
    settings, inputs = recorded("push_release", plant="pybullet")
    replay({**settings, "guard.enabled": False, "level1.predictive": False, "wrench_filter_hz": 20.0,
            "level2.guide_yaw": False}, inputs)


def engaged_at_neutral(**overrides) -> tuple[CooperativeController, CooperativeController, TickInputs]:
    cfg = load_config(None, overrides) if overrides else None
    still = TickInputs(np.array(NEUTRAL_POSE), np.zeros(7), np.zeros(6), 0, 0, 0)
    pair = CooperativeController(cfg), CooperativeController(cfg, compiled=False)
    for ctl in pair:
        ctl.tick(still)  # the first tick decides the phase in numpy; engaged from here on
        assert ctl.phase is Phase.ENGAGED
    return pair[0], pair[1], still


def test_a_level1_row_held_past_its_allowance_stops_the_compiled_tick_with_numpy_s_reason() -> None:
    fast, slow, _ = engaged_at_neutral()
    tilted = np.array(NEUTRAL_POSE)
    tilted[5] += math.radians(4.0)  # the wrist tilts the tool 4° away: 3° past the 1° bound
    statuses = []
    for ctl in (fast, slow):
        for k in range(60):  # 1.2 s at 50 Hz; the watch holds 0.5 s
            out, st = ctl.tick(TickInputs(tilted, np.zeros(7), np.zeros(6), 0, 0, 0))
            if st.stop is not None:
                break
        statuses.append((k, st.stop, st.phase))
    assert statuses[0] == statuses[1]
    assert statuses[0][1].code == "orientation_lost" and statuses[0][1].detail.startswith("level1: roll")
    assert statuses[0][2] is Phase.STOPPED


def test_stale_or_non_finite_inputs_leave_the_kernel_and_stop_with_the_numpy_diagnostics() -> None:
    for bad in (
        TickInputs(np.array(NEUTRAL_POSE), np.zeros(7), np.zeros(6), 300_000_000, 0, 300_000_000),  # joints 300 ms old
        TickInputs(np.array(NEUTRAL_POSE), np.zeros(7), np.array([np.nan, 0, 0, 0, 0, 0]), 0, 0, 0),
        TickInputs(np.array(NEUTRAL_POSE), np.zeros(7), np.array([50.0, 0, 0, 0, 0, 0]), 0, 0, 0),
    ):
        fast, slow, _ = engaged_at_neutral()
        (out_f, st_f), (out_s, st_s) = fast.tick(bad), slow.tick(bad)
        assert st_f.stop is not None and st_f.stop == st_s.stop and np.array_equal(out_f, out_s)


def test_the_objects_show_the_kernel_s_state_when_read() -> None:
    settings, inputs = recorded("push_release")
    fast = CooperativeController(load_config(None, settings))
    slow = CooperativeController(load_config(None, settings), compiled=False)
    for x in inputs[:150]:
        fast.tick(x)
        slow.tick(x)
    for a, b in zip(fast.one_side, slow.one_side):
        np.testing.assert_allclose(a.gains.gain, b.gains.gain, atol=1e-12)
        assert a.gains.violated_run == b.gains.violated_run
        np.testing.assert_allclose(a.sigma, b.sigma, atol=1e-9)
    np.testing.assert_allclose(fast.dq_cmd, slow.dq_cmd, atol=COMMAND_TOL)
    # ... and a reset in the middle of a run is seen by the kernel too
    fast.reset()
    slow.reset()
    for x in inputs[150:]:
        assert np.max(np.abs(fast.tick(x)[0] - slow.tick(x)[0])) < COMMAND_TOL


def test_inputs_of_another_dtype_or_layout_are_converted_rather_than_compiled_mid_run() -> None:
    fast, slow, still = engaged_at_neutral()
    odd = TickInputs(np.array(NEUTRAL_POSE, dtype=np.float32), np.zeros(14)[::2], np.zeros(6, dtype=int), 0, 0, 0)
    out_f, _ = fast.tick(odd)
    out_s, _ = slow.tick(odd)
    assert np.max(np.abs(out_f - out_s)) < COMMAND_TOL


def test_a_configuration_the_kernel_cannot_hold_runs_in_numpy_and_says_why() -> None:
    planes = [[0.0, 0.0, 1.0, -2.0 - i] for i in range(20)]  # 14 + reach + radius + 20 rows > 32
    ctl = CooperativeController(load_config(None, {"guard.fence_planes": planes}))
    assert ctl.kernel_unavailable is not None and "rows" in ctl.kernel_unavailable
    out, st = ctl.tick(TickInputs(np.array(NEUTRAL_POSE), np.zeros(7), np.zeros(6), 0, 0, 0))
    out, st = ctl.tick(TickInputs(np.array(NEUTRAL_POSE), np.zeros(7), np.zeros(6), 0, 0, 0))
    assert st.phase is Phase.ENGAGED and np.isfinite(out).all()


def test_the_kernel_allocates_nothing_in_steady_state() -> None:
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


def test_the_engaged_kernel_is_the_path_engaged_ticks_take() -> None:
    fast, _, still = engaged_at_neutral()
    fast._S["out"][0] = 123.0  # a marker the kernel overwrites and the numpy path never touches
    out, _ = fast.tick(still)
    assert not np.any(out == 123.0) and np.array_equal(out, fast._S["out"][0])


def test_priming_the_tick_before_a_deadline_changes_nothing_it_returns() -> None:
    """The loop's warm-up (``prime``) runs the kernel on a scratch state: a controller primed before
    every tick, with the inputs of 1 ms earlier, sends exactly what an unprimed one sends."""
    from sim_backend.kinematic import KinematicPlant

    rng = np.random.default_rng(3)
    primed, plain = CooperativeController(), CooperativeController()
    assert primed.kernel_unavailable is None
    plant = KinematicPlant(q=np.radians(plain.config.level4.q0_deg) + rng.normal(0.0, 0.1, 7), bandwidth_hz=30.0)
    ts, force, engaged = plain.ts, np.zeros(3), 0
    for k in range(int(6.0 / ts)):
        if k % 50 == 0:
            force = rng.normal(0.0, 6.0, 3)
        kin = plain.model.kinematics(plant.q)
        wrench = np.concatenate([kin.rotation.T @ force, np.zeros(3)])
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
    assert engaged > 100  # after pre-positioning, in the kernel's phase, where prime does its work
