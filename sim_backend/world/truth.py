"""A run's ground truth: the true state of the tool at one instant.

The emulator publishes one :class:`TraceSample` per sample on ``…/emulator/truth`` (JSON, with more
keys beside it), the lockstep loop appends one per sample to its trace; the experiments summarize a
list of them (:mod:`sim_backend.experiments.results`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any


@dataclass(frozen=True)
class TraceSample:
    """The true state at one instant (emulator time)."""

    t: float
    """Scenario time (s)."""
    position: tuple[float, float, float]
    """Tool frame origin (m, base frame)."""
    rpy: tuple[float, float, float]
    """Tool roll, pitch, yaw (rad)."""
    tool_speed: float
    """Tool origin speed (m/s)."""
    grasped: bool
    phase: str
    q: tuple[float, ...] | None = None
    """Joint positions (rad), where known."""

    def to_dict(self) -> dict[str, Any]:
        return {"t": self.t, "position": list(self.position), "rpy": list(self.rpy), "tool_speed": self.tool_speed,
                "grasped": self.grasped, "phase": self.phase, "q": None if self.q is None else list(self.q)}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> "TraceSample":
        q = d.get("q")
        return cls(float(d["t"]), tuple(d["position"]), tuple(d["rpy"]), float(d["tool_speed"]), bool(d["grasped"]),
                   str(d["phase"]), None if q is None else tuple(q))
