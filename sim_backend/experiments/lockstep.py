"""Headless lockstep runs: PyBullet world, scenario and controller in one process on a simulated clock.

No sockets and no waiting: each control period the controller reads the world's joints and the
sensor (bias removed, as the bridge does after its bias request), and its command is held for the
period's physics steps. This runs scenarios many times faster than real time, for quick experiments
and parameter studies; the full stack (``cotrans demo``) is what proves the protocols.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np

from controller.config import ControllerConfig
from controller.core import CooperativeController, Phase, TickInputs
from controller.counters import ActivityCounts
from sim_backend.experiments.results import LevelCounts, RunFacts, constrained_angles
from sim_backend.world.physics import SawyerWorld, WorldConfig, is_moving, world_config_for
from sim_backend.world.scenario import Scenario, ScenarioRunner
from sim_backend.world.truth import TraceSample

@dataclass
class LockstepResult:
    trace: list[TraceSample]
    facts: RunFacts
    sim_s: float
    """Simulated time (s)."""
    wall_s: float
    """Wall-clock time the run took (s)."""
    settle_timeouts: int

    @property
    def real_time_factor(self) -> float:
        return self.sim_s / self.wall_s if self.wall_s > 0 else math.inf


def run_lockstep(scenario: Scenario, config: ControllerConfig, world: WorldConfig | None = None,
                 max_s: float = 600.0, after_done_s: float = 0.0, physics: str = "pybullet",
                 record_inputs: list[TickInputs] | None = None) -> LockstepResult:
    """Play ``scenario`` with an in-process controller; stop when it is done (plus ``after_done_s``)
    or after ``max_s`` simulated seconds. ``world`` is the plant profile's world (``None``: the
    defaults), the scenario's payload, start and disturbances put on it; ``physics`` is the engine that
    moves it, ``pybullet`` (the emulator's physics) or
    ``kinematic`` (:class:`sim_backend.world.kinematic.KinematicWorld`: no dynamics, an exact sensor).
    ``record_inputs``, if given, receives every tick's inputs (to replay them into other controllers)."""
    if physics == "pybullet":
        w = SawyerWorld(world_config_for(scenario, world))
    elif physics == "kinematic":
        from sim_backend.world.kinematic import KinematicWorld

        w = KinematicWorld(world_config_for(scenario, world))
    else:
        raise ValueError(f"physics must be 'pybullet' or 'kinematic', got {physics!r}")
    runner = ScenarioRunner(scenario)
    ctrl = CooperativeController(config)
    steps_per_tick = max(1, int(round(config.ts_s / w.dt)))
    counts = ActivityCounts()  # the levels while the hand holds on, as the controller process counts them
    stops: list[str] = []
    trace: list[TraceSample] = []
    bias = w.wrench.copy()  # the controller biases the sensor before engaging; nobody holds the handle yet
    cuff = bool(config.operator.hand_on_signal)
    ctrl.sensor_biased(w.q)
    last_phase: Phase | None = None
    done_at: float | None = None
    wall0 = time.perf_counter()
    compute: list[float] = []
    v_allowed = ctrl.velocity_limit
    max_ratio = 0.0
    try:
        while w.time_s < max_s:
            now_ns = int(round(w.time_s * 1e9))
            sample_ns = int(round(w.joint_states_time_s * 1e9))
            inputs = TickInputs(w.q.copy(), w.dq.copy(), w.wrench - bias, now_ns, now_ns, now_ns, sample_ns,
                                runner.grasped if cuff else None)  # the emulated cuff's squeeze is the grasp
            if record_inputs is not None:
                record_inputs.append(inputs)
            dq_cmd, status = ctrl.tick(inputs)
            compute.append(status.compute_us)
            if last_phase is Phase.PREPOSITIONING and status.phase is Phase.ENGAGED:
                bias = w.wrench.copy()  # the load hangs differently after pre-positioning: bias again
                ctrl.sensor_biased(w.q)
            if status.stop is not None and (not stops or status.stop_count > len(stops)):
                stops.append(status.stop.code)
            last_phase = status.phase
            counts.count(status, in_window=runner.grasped)
            max_ratio = max(max_ratio, float(np.max(np.abs(dq_cmd) / v_allowed)))
            w.set_command(dq_cmd)
            commanded = status.phase is Phase.ENGAGED
            for _ in range(steps_per_tick):
                hand = runner.update(w.time_s, w.handle_position, is_moving(w), commanded)
                w.hand.follow(hand)
                w.step()
            trace.append(TraceSample(w.time_s, tuple(w.position), tuple(w.rpy), w.tool_speed, runner.grasped,
                                     "done" if runner.done else scenario.steps[runner.index].phase, tuple(w.q_true)))
            if runner.done:
                done_at = w.time_s if done_at is None else done_at
                if w.time_s - done_at >= after_done_s:
                    break
        wall = time.perf_counter() - wall0
        band = _band_deg(ctrl, config)
        c = np.asarray(compute)
        facts = RunFacts(constrained=constrained_angles(config), band_deg=band,
                         counts=LevelCounts(counts.ticks, counts.level1, counts.level2), safety_stops=stops,
                         missed_ticks=0,
                         loop={"tick_median_us": float(np.median(c)), "tick_p99_us": float(np.percentile(c, 99))},
                         guard_active_s=counts.guard_active_s(config.ts_s), max_command_ratio=max_ratio,
                         rebias=ctrl.rebias.as_dict() if ctrl.rebias.enabled else None)
        return LockstepResult(trace, facts, w.time_s, wall, runner.settle_timeouts)
    finally:
        w.close()


def _band_deg(ctrl: CooperativeController, config: ControllerConfig) -> dict[str, float]:
    """Eq. (20)'s chattering band of level 1 per constrained axis, in degrees, at the final gains."""
    from controller.smc import chattering_bound

    if "level1" not in ctrl.law.levels:
        return {}
    lv = ctrl.level_state("level1")
    band = chattering_bound(ctrl.ts, lv.u_plus, lv.weights)
    return {n: math.degrees(float(b)) for n, b in zip(lv.names, band)}
