"""Zenoh sessions and the cotrans key space (DESIGN.md).

Defaults are the safe ones: peer mode, multicast scouting off, listening on loopback only. A json5
file replaces the defaults; ``mode``/``listen``/``connect`` override on top.
"""

from __future__ import annotations

import json
from dataclasses import dataclass

import zenoh

LOOPBACK_LISTEN = "tcp/127.0.0.1:0"
"""What a peer or router listens on when nothing else is named."""

CDR = zenoh.Encoding.APPLICATION_CDR
JSON = zenoh.Encoding.APPLICATION_JSON


@dataclass(frozen=True)
class ZenohConfig:
    """Zenoh settings of one process."""

    mode: str = "peer"
    """peer, client or router."""
    listen: tuple[str, ...] = ("tcp/127.0.0.1:0",)
    """Endpoints to listen on; loopback by default. Empty, with no json5 file that names some, is
    loopback too (zenoh's own default, tcp/[::], would bind every interface)."""
    connect: tuple[str, ...] = ()
    """Endpoints to connect to (the bridge's listen endpoint, or a router)."""
    config_file: str = ""
    """A zenoh json5 file used as the base configuration (empty: built-in defaults)."""

    def validate(self) -> None:
        from controller.errors import ConfigError

        if self.mode not in ("peer", "client", "router"):
            raise ConfigError("mode", f"must be peer, client or router, got {self.mode!r}")


def open_session(cfg: ZenohConfig) -> zenoh.Session:
    """Open a session with ``cfg`` (multicast scouting off unless the json5 file says otherwise)."""
    c = zenoh.Config.from_file(cfg.config_file) if cfg.config_file else zenoh.Config()
    c.insert_json5("mode", json.dumps(cfg.mode))
    if not cfg.config_file:
        c.insert_json5("scouting/multicast/enabled", "false")
    if cfg.mode != "client":  # a client never listens
        listen = list(cfg.listen)
        if not listen and (not cfg.config_file or c.get_json("listen/endpoints").lstrip().startswith("{")):
            listen = [LOOPBACK_LISTEN]  # nothing named (a mode-keyed dict is zenoh's wildcard default)
        if listen:
            c.insert_json5("listen/endpoints", json.dumps(listen))
    if cfg.connect:
        c.insert_json5("connect/endpoints", json.dumps(list(cfg.connect)))
    return zenoh.open(c)


class Keys:
    """The DESIGN key space under ``cotrans/<robot>``."""

    def __init__(self, robot: str = "sawyer") -> None:
        p = f"cotrans/{robot}"
        self.prefix = p
        self.wrench = f"{p}/ft/wrench"
        self.ft_status = f"{p}/ft/status"
        self.ft_bias = f"{p}/ft/bias"
        self.joint_states = f"{p}/robot/joint_states"
        self.robot_state = f"{p}/robot/state"
        self.cmd = f"{p}/cmd/joint_velocity"
        self.controller_status = f"{p}/controller/status"
        self.health = f"{p}/bridge/health"
        self.emulator_truth = f"{p}/emulator/truth"
        self.emulator_faults = f"{p}/emulator/faults"
        self.all = f"{p}/**"

    def alive(self, role: str) -> str:
        return f"{self.prefix}/alive/{role}"
