"""A plant's own controller profile, made as a user of that robot would make it: ``cotrans identify``'s
steps on the plant in lockstep (:mod:`sim_backend.experiments.identify_cell`), then ``cotrans tune``
(:func:`controller.tune.tune`) on what they measured, then the scenario's task on that profile
(:func:`sim_backend.experiments.demo.scenario_config` with ``profile``).

Nothing is cached: every call identifies the plant afresh, on a world of its own whose noise is drawn
from another seed than the run's (identify ran at another time than the task). Units: s, Hz, N, kg, m.
"""

from __future__ import annotations

import tempfile
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from bridge.identify.procedure import IdentifyOptions, run_identify
from controller.config import ControllerConfig, load_config
from controller.robot_model import build_model
from controller.tune import CELL_PROFILE, Figures, tune
from sim_backend.experiments.demo import scenario_config
from sim_backend.experiments.identify_cell import WorldCell
from sim_backend.world.physics import SawyerWorld, WorldConfig, world_config_for
from sim_backend.world.scenario import Scenario

IDENTIFY_SEED_OFFSET = 1000
"""The identify world's seed is the run's plus this: its noise is another draw of the same plant's."""


@dataclass(frozen=True)
class TunedProfile:
    """What identify measured on a plant and the profile tune made of it."""

    identified: dict[str, Any]
    """:func:`bridge.identify.procedure.run_identify`'s results (``velocity_loop``, ``sensor``, ``load``)."""
    config: ControllerConfig
    """The tuned profile (no task on it yet)."""
    toml: str
    """The tuned profile as ``cotrans tune`` writes it, the reasoning in its comments."""

    def summary(self) -> dict[str, Any]:
        """The figures and the choices in a few numbers, for a report row."""
        loop, sensor, load = (self.identified.get(k, {}) for k in ("velocity_loop", "sensor", "load"))
        c = self.config
        return {"f_rc_hz": round(float(loop["f_rc_hz"]), 2) if loop else None,
                "noise": [round(float(x), 5) for x in sensor.get("noise", [])],
                "white_noise": [round(float(x), 5) for x in sensor.get("white_noise", [])],
                "drift_per_10min": [round(float(x), 4) for x in sensor.get("drift_per_10min", [])],
                "mass_kg": round(float(load["mass_kg"]), 4) if load else None,
                "com_m": [round(float(x), 4) for x in load["com_m"]] if load else None,
                "ts_s": c.ts_s, "level1_k_s": c.level1.k[0], "level1_u_plus": c.level1.u_plus,
                "level2_f_l0_n": c.level2.f_l0_n}


def identify_plant(world: WorldConfig, options: IdentifyOptions = IdentifyOptions(),
                   base: Path = CELL_PROFILE) -> dict[str, Any]:
    """Every step of ``cotrans identify`` on a fresh world of ``world`` (seed moved by
    :data:`IDENTIFY_SEED_OFFSET`), its tool frame from the ``base`` profile's kinematics."""
    cell = WorldCell(SawyerWorld(replace(world, seed=world.seed + IDENTIFY_SEED_OFFSET)),
                     build_model(load_config(base)))
    try:
        return run_identify(cell, options)
    finally:
        cell.world.close()


def tuned_profile(world: WorldConfig, options: IdentifyOptions = IdentifyOptions(),
                  base: Path = CELL_PROFILE) -> TunedProfile:
    """Identify ``world`` and tune from it on the ``base`` profile."""
    identified = identify_plant(world, options, base)
    config, text = tune(Figures.from_identified(identified), load_config(base))
    return TunedProfile(identified, config, text)


def tuned_scenario_config(scenario: Scenario, world: WorldConfig, options: IdentifyOptions = IdentifyOptions(),
                          base: Path = CELL_PROFILE) -> tuple[ControllerConfig, TunedProfile]:
    """The scenario's task on the profile identify and tune make of ``world`` carrying the scenario's
    payload (the tool the user would identify with), and that profile."""
    profile = tuned_profile(world_config_for(scenario, world), options, base)
    with tempfile.TemporaryDirectory(prefix="cotrans-tuned-") as tmp:
        path = Path(tmp) / "tuned.toml"
        path.write_text(profile.toml, encoding="utf-8")
        return scenario_config(scenario, profile=path), profile
