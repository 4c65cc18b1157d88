"""The tool's own load on the sensor: its weight and inertia taken out of the wrench (controller.tool_load),
and level 2's force rows reading a shaken load as the standing force it is."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from contract.errors import ConfigError
from controller.config import load_config
from controller.core import CooperativeController, Phase, TickInputs
from tests.support.oracle.numpy_controller import NumpyController
from controller.robot_model import SawyerModel
from controller.tool_load import ToolLoad
from sim_backend.world.physics import SawyerWorld, load_plant
from sim_backend.experiments.robustness import matrix, run_cell

TS = 0.02


def _shaken_tool(seconds: float = 4.0) -> tuple[np.ndarray, np.ndarray]:
    """The realistic plant with a 0.6 kg payload, no hand, its joints driven at 0.7 Hz so the tool
    turns and accelerates. Returns (biased sensor force, the same compensated as the controller does it,
    from the joint states it receives at each 20 ms tick), both (ticks, 3) in N."""
    cfg = load_plant("realistic")
    cfg = replace(cfg, tool=replace(cfg.tool, payload=True, payload_mass_kg=0.6))
    world = SawyerWorld(cfg)
    mass, com = cfg.tool.load()
    load = ToolLoad(SawyerModel(), mass, com, accel_filter_hz=load_config().tool.load_accel_filter_hz)
    bias = world.wrench.copy()
    load.sensor_biased(world.q)
    raw, compensated = [], []
    try:
        for k in range(int(seconds / TS)):
            t = k * TS
            cmd = np.zeros(7)
            cmd[[1, 3, 5]] = 0.5 * math.sin(2 * math.pi * 0.7 * t), 0.4 * math.sin(2 * math.pi * 0.7 * t), \
                0.8 * math.cos(2 * math.pi * 0.7 * t)
            world.set_command(cmd)
            for _ in range(int(round(TS / world.dt))):
                world.step()
            reading = world.wrench - bias
            stamp = int(round(world.joint_states_time_s * 1e9))
            raw.append(reading[:3])
            compensated.append(load.operator_wrench(world.q, world.dq, reading, stamp)[:3])
    finally:
        world.close()
    return np.array(raw), np.array(compensated)


def test_the_tool_s_weight_and_inertia_come_out_of_the_wrench_on_the_realistic_plant() -> None:
    raw, compensated = _shaken_tool()
    rms_raw = float(np.sqrt(np.mean(raw[25:] ** 2)))
    rms_left = float(np.sqrt(np.mean(compensated[25:] ** 2)))
    # measured: 0.98 N RMS (2.6 N peak) raw, 0.23 N RMS (0.44 N peak) left; what is left is the
    # 2 Hz filter's lag on the acceleration, the sensor's own noise and the plate's rotational inertia
    assert rms_raw > 0.8  # the load does show: the posture and its acceleration move 0.75 kg about
    assert rms_left < 0.3 * rms_raw, (rms_raw, rms_left)
    assert np.abs(compensated[25:]).max() < 0.6  # well under level 2's threshold F_l,0 = 2 N


def test_without_a_mass_the_wrench_passes_through_untouched() -> None:
    load = ToolLoad(SawyerModel(), 0.0, (0.0, 0.0, 0.0))
    wrench = np.arange(6.0)
    assert load.operator_wrench(np.zeros(7), np.ones(7), wrench, 1) is wrench


def test_a_tool_load_that_is_no_mass_is_refused_by_name() -> None:
    with pytest.raises(ConfigError, match="tool.load_mass_kg"):
        load_config(overrides={"tool.load_mass_kg": -0.2})
    with pytest.raises(ConfigError, match="tool.load_com_m"):
        load_config(overrides={"tool.load_com_m": [0.0, math.nan, 0.0]})


@pytest.mark.parametrize("oracle", [False, True], ids=["law", "numpy oracle"])
def test_a_wrench_that_reverses_every_tick_does_not_read_as_a_growing_force(oracle: bool) -> None:
    """1.5 N along tool x, its sign flipped every tick: ‖F‖ stands below F_l,0 = 2 N. The paper's
    Ḟ·F/‖F‖ of the differenced F read 2‖F‖/Tₛ = 150 N/s here, φ = −0.5 + 0.05·150 > 0, and the force
    row pushed the tool along the shaking."""
    ctl = NumpyController() if oracle else CooperativeController()
    q = np.radians(ctl.config.level4.q0_deg)
    for k in range(40):
        wrench = np.array([1.5 if k % 2 else -1.5, 0.0, 0.0, 0.0, 0.0, 0.0])
        now = k * 20_000_000
        _, status = ctl.tick(TickInputs(q.copy(), np.zeros(7), wrench, now, now, now))
        assert status.phase is Phase.ENGAGED
        if k > 2:
            assert status.active_in("level2") == [], k


@pytest.mark.slow  # a scenario run on PyBullet
def test_a_heavy_payload_comes_to_rest_after_the_release_on_the_realistic_plant() -> None:
    """The robustness cell: before, the force row and the 0.75 kg load shook each other at 25 Hz after
    the hand let go, and the tool walked 0.45 m (at rest only after 5.4 s)."""
    cell = next(c for c in matrix() if c.name == "payload 0.6 kg · experiment1")
    result = run_cell(cell)
    assert not result.error, result.error
    assert result.stops == []
    assert result.rest_s is not None and result.rest_s < 1.0, result.rest_s
