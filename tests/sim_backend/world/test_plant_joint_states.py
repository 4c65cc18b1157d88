"""Joint states as the robot reports them: quantised noisy encoders, a differentiated velocity with its
noise, sampled at the joint_states rate; ground truth kept apart."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from sim_backend.world.hand import OperatorConfig
from sim_backend.world.physics import SawyerWorld, WorldConfig


@pytest.fixture
def world(sawyer_world) -> SawyerWorld:
    return sawyer_world(replace(WorldConfig(), operator=OperatorConfig.ideal()))


def test_encoder_positions_are_whole_counts_and_differ_from_the_truth(world) -> None:
    res = 2.0 * math.pi / world.config.joint_states.encoder_counts_per_rev
    for _ in range(20):
        world.step()
        counts = world.q_measured / res
        assert np.allclose(counts, np.round(counts), atol=1e-6)
    assert 0 < np.max(np.abs(world.q_measured - world.q_true)) < 5 * res


def test_the_controller_sees_samples_held_at_the_joint_states_rate(world) -> None:
    every = int(round(1.0 / (world.config.joint_states.publish_hz * world.dt)))
    changes, stamps = 0, set()
    last = world.q.copy()
    for _ in range(10 * every):
        world.step()
        stamps.add(round(world.joint_states_time_s, 6))
        if not np.array_equal(world.q, last):
            changes += 1
            last = world.q.copy()
    assert len(stamps) == 11  # the one at t = 0, then one per 10 ms at 100 Hz
    assert changes <= 10
    assert all(round(s * 1e3) % 10 == 0 for s in stamps)


def test_the_velocity_at_rest_is_differentiated_encoder_noise_of_a_few_mrad_per_s(world) -> None:
    v = []
    for _ in range(2000):
        world.step()
        v.append(world.dq_measured.copy())
    sigma = np.std(np.asarray(v), axis=0)
    assert np.all(sigma > 0.5e-3) and np.all(sigma < 8e-3)
    assert np.max(np.abs(world.dq_true)) < 0.02


def test_the_measured_velocity_follows_a_motion_with_the_filters_lag(world) -> None:
    cmd = np.zeros(7)
    cmd[2] = 0.2
    world.set_command(cmd)
    for _ in range(300):
        world.step()
    assert world.dq_measured[2] == pytest.approx(world.dq_true[2], abs=0.02)
    assert world.dq_measured[2] == pytest.approx(0.2, rel=0.1)
