"""With ``level4.pull_with_push`` the home posture pulls only as far as a hand pushes: a resting arm left
far from q₀ (after a fast twist) stays where it is, while a push at or above F_l,0 gets the paper's
level 4 whole (closed loop on the kinematic plant and single ticks)."""

from __future__ import annotations

import numpy as np

from controller.config import load_config
from controller.core import CooperativeController, Phase, TickInputs
from sim_backend.world.kinematic import KinematicPlant

FAST_TWIST = {"level1.axes": ["roll", "pitch"], "level1.ref_deg": [180.0, 0.0, 0.0], "level1.u_plus": 0.05,
              "level3.u_plus": 0.01, "level3.centring_gain": 6.25}
AFTER_TWIST_DEG = [8.9, -46.2, -20.8, 130.4, 62.4, 16.1, 264.0]
"""Where a fast twist leaves the arm (deg): right_j6 near its guard margin, the other joints far from home."""


def controller(pull_with_push: bool) -> CooperativeController:
    return CooperativeController(load_config(overrides={**FAST_TWIST, "level4.pull_with_push": pull_with_push}))


def joint_travel_at_rest(pull_with_push: bool, seconds: float = 3.0) -> np.ndarray:
    """How far each joint moves (rad) in ``seconds`` with nobody on the tool."""
    ctl = controller(pull_with_push)
    q_start = np.radians(AFTER_TWIST_DEG)
    plant = KinematicPlant(q=q_start.copy())
    for _ in range(int(seconds / ctl.ts)):
        dq, status = ctl.tick(TickInputs(plant.q.copy(), plant.dq.copy(), np.zeros(6), 0, 0, 0))
        assert status.phase is Phase.ENGAGED, status.stop
        plant.step(dq, ctl.ts)
    return np.abs(plant.q - q_start)


def test_with_nobody_on_the_tool_the_home_posture_does_not_pull() -> None:
    assert joint_travel_at_rest(True).max() < np.radians(0.05)


def test_the_paper_s_level_4_pulls_the_same_resting_arm_home() -> None:
    assert joint_travel_at_rest(False).max() > np.radians(1.0), "no pull to switch off: the case proves nothing"


def test_a_push_at_f_l0_gets_the_paper_s_level_4_whole() -> None:
    q = np.radians(AFTER_TWIST_DEG)
    f_l0 = load_config(overrides=FAST_TWIST).level2.f_l0_n
    for wrench in (np.array([f_l0, 0, 0, 0, 0, 0]), np.array([0, 3.0, 4.0, 0, 0, 0])):
        gated, paper = controller(True), controller(False)  # the first tick takes the wrench unfiltered
        a, _ = gated.tick(TickInputs(q, np.zeros(7), wrench, 0, 0, 0))
        b, _ = paper.tick(TickInputs(q, np.zeros(7), wrench, 0, 0, 0))
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-12)


def test_half_of_f_l0_gets_half_of_the_pull() -> None:
    q = np.radians(AFTER_TWIST_DEG)
    half = np.array([0.5 * load_config(overrides=FAST_TWIST).level2.f_l0_n, 0, 0, 0, 0, 0])
    _, gated = controller(True).tick(TickInputs(q, np.zeros(7), half, 0, 0, 0))
    _, paper = controller(False).tick(TickInputs(q, np.zeros(7), half, 0, 0, 0))
    np.testing.assert_allclose(gated.qdd_levels["home"], 0.5 * paper.qdd_levels["home"], rtol=1e-9, atol=1e-12)
