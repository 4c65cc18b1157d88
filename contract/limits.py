"""The safety limits that the controller and the bridge both enforce: one definition, at the bottom.

The controller's ``[safety]`` (:class:`controller.config.SafetyConfig`) and the bridge's
``[watchdog]`` (:class:`bridge.site_config.WatchdogConfig`) both extend :class:`SafetyLimits`, so the
two cannot drift apart.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

from contract.errors import ConfigError


@dataclass(frozen=True)
class SafetyLimits:
    """The limits the controller's safety layer and the bridge's watchdogs both enforce."""

    speed_ratio: float = 0.5
    """Fraction of the URDF joint velocity and acceleration limits the command may use, in (0, 1]."""
    tool_speed_max_mps: float = 0.25
    """Cap on the tool's linear speed (m/s); 0.25 is ISO 10218-1's hand-guiding limit."""
    force_limit_n: float = 40.0
    """Protective stop when the linear force magnitude exceeds this (N)."""
    joint_state_timeout_s: float = 0.1
    """Protective stop when the joint states are older than this (s)."""
    wrench_timeout_s: float = 0.1
    """Protective stop when the wrench is older than this (s)."""

    def validate(self) -> None:
        if not 0.0 < self.speed_ratio <= 1.0:
            raise ConfigError("speed_ratio", f"must be in (0, 1], got {self.speed_ratio}")
        for name in ("tool_speed_max_mps", "force_limit_n", "joint_state_timeout_s", "wrench_timeout_s"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise ConfigError(name, f"must be a positive finite number, got {value}")

    def limits(self) -> SafetyLimits:
        """These limits alone (to build the other side's configuration from)."""
        return SafetyLimits(**{f.name: getattr(self, f.name) for f in dataclasses.fields(SafetyLimits)})
