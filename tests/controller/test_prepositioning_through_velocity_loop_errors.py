"""Pre-positioning is a position move: with ``preposition.integral_gain`` it reaches its goal through a
joint velocity loop that adds a bias or swallows a stiction band, where the paper's proportional move
stops short and times out (closed loop on the kinematic plant, the errors applied as the emulator's
velocity loop applies them)."""

from __future__ import annotations

import numpy as np
import pytest

from contract.robot import NEUTRAL_POSE
from controller.config import load_config
from controller.core import CooperativeController, Phase, TickInputs
from sim_backend.world.kinematic import KinematicPlant

EXPERIMENT2 = {"level1.axes": ["roll", "pitch", "yaw"], "level1.ref_deg": [210.0, 0.0, 0.0],
               "level2.guide_yaw": False}
BIAS = np.array([0.02 if i % 2 == 0 else -0.02 for i in range(7)])  # rad/s, alternating as the matrix's row


def velocity_loop(cmd: np.ndarray, bias: np.ndarray, stiction: float) -> np.ndarray:
    """What the joints do with ``cmd`` (rad/s): the bias added, then the stiction band taken off."""
    target = cmd + bias
    return np.sign(target) * np.maximum(np.abs(target) - stiction, 0.0)


def preposition(integral_gain: float, bias: np.ndarray, stiction: float, seconds: float = 20.0) -> list[Phase]:
    cfg = load_config(overrides={**EXPERIMENT2, "preposition.integral_gain": integral_gain,
                                 "preposition.timeout_s": seconds})
    ctl = CooperativeController(cfg)
    plant = KinematicPlant(q=np.array(NEUTRAL_POSE, dtype=float))
    phases = []
    for _ in range(int((seconds + 1.0) / ctl.ts)):
        dq, status = ctl.tick(TickInputs(plant.q.copy(), plant.dq.copy(), np.zeros(6), 0, 0, 0))
        phases.append(status.phase)
        if status.phase is not Phase.PREPOSITIONING:
            break
        plant.step(velocity_loop(dq, bias, stiction), ctl.ts)
    return phases


@pytest.mark.parametrize("bias, stiction", [(BIAS, 0.0), (-BIAS, 0.0), (np.zeros(7), 0.02)],
                         ids=["bias +-20 mrad/s", "bias -+20 mrad/s", "stiction 20 mrad/s"])
def test_the_integral_brings_the_move_to_its_goal_where_the_proportional_move_times_out(bias, stiction) -> None:
    with_integral = preposition(0.5625, bias, stiction)
    assert with_integral[-1] is Phase.ENGAGED, "the move with the integral did not finish"
    assert Phase.STOPPED not in with_integral
    proportional = preposition(0.0, bias, stiction)
    assert proportional[-1] is Phase.STOPPED, "the proportional move reached the goal: the case proves nothing"


def test_the_integral_leaves_a_move_on_an_exact_velocity_loop_within_its_time() -> None:
    exact = preposition(0.0, np.zeros(7), 0.0)
    with_integral = preposition(0.5625, np.zeros(7), 0.0)
    assert exact[-1] is Phase.ENGAGED and with_integral[-1] is Phase.ENGAGED
    assert len(with_integral) <= 1.5 * len(exact)


def test_a_negative_integral_gain_is_refused_with_its_name() -> None:
    from contract.errors import ConfigError

    with pytest.raises(ConfigError, match="integral_gain"):
        load_config(overrides={"preposition.integral_gain": -1.0})
