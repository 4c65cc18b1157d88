"""Scenarios played in lockstep for tests, and the check that constrained angles stayed in bounds."""

from __future__ import annotations

from typing import Any

from controller.config import load_config
from sim_backend.experiments.lockstep import run_lockstep
from sim_backend.experiments.results import summarize
from sim_backend.world.physics import load_plant
from sim_backend.world.scenario import load_scenario
from sim_backend.world.truth import TraceSample


def play(name: str, physics: str = "pybullet", profile: str = "realistic",
         **overrides: Any) -> tuple[dict, list[TraceSample]]:
    """Run a shipped scenario headless with its controller overrides plus ``overrides``, on the
    kinematic or the PyBullet ``physics``, the latter with the plant ``profile``; (results, trace)."""
    sc = load_scenario(name)
    result = run_lockstep(sc, load_config(None, {**sc.controller, **overrides}), world=load_plant(profile),
                          max_s=sc.scripted_duration() + 60, physics=physics)
    assert result.settle_timeouts == 0, "the robot never came to rest before the grasp"
    return summarize(result.trace, result.facts), result.trace


def within_bounds(summary: dict, slack_deg: float = 0.0) -> None:
    """Every constrained angle stayed within its bound plus the chattering band (plus ``slack_deg``)."""
    for angle, dev in summary["max_dev_deg"].items():
        limit = summary["bound_deg"][angle] + summary["band_deg"][angle] + slack_deg
        assert dev <= limit, f"{angle} deviated {dev:.3f}° > bound + band {limit:.3f}°"
