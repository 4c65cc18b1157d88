"""Zenoh sessions and the cotrans key space (``docs/architecture.md``).

Defaults are the safe ones: peer mode, multicast scouting off, listening on loopback only. A json5
file replaces the defaults (multicast scouting stays off unless the file sets it); ``mode``/``listen``
/``connect`` override on top.
"""

from __future__ import annotations

import json
import re
from dataclasses import dataclass
from pathlib import Path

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
        from contract.errors import ConfigError

        if self.mode not in ("peer", "client", "router"):
            raise ConfigError("mode", f"must be peer, client or router, got {self.mode!r}")


def _names_multicast(json5_text: str) -> bool:
    """Whether a json5 configuration sets multicast scouting itself: its text, comments removed,
    has a ``multicast`` key. (Zenoh reports the effective value only, so a file that leaves it out
    cannot be told from one that turns it on.)"""
    text = re.sub(r"/\*.*?\*/", "", json5_text, flags=re.S)
    text = re.sub(r"(?m)(^|[^:])//.*$", r"\1", text)  # a line comment, not the // of a URL
    return re.search(r"""["']?multicast["']?\s*:""", text) is not None


def open_session(cfg: ZenohConfig) -> zenoh.Session:
    """Open a session with :func:`session_config` of ``cfg``."""
    return zenoh.open(session_config(cfg))


def session_config(cfg: ZenohConfig) -> zenoh.Config:
    """The zenoh configuration for ``cfg``. Multicast scouting is off unless a json5 file turns it on:
    a file that does not mention it gets it off too (zenoh's own default is on, which reaches every
    host on the network)."""
    c = zenoh.Config.from_file(cfg.config_file) if cfg.config_file else zenoh.Config()
    c.insert_json5("mode", json.dumps(cfg.mode))
    if not cfg.config_file or not _names_multicast(Path(cfg.config_file).read_text(encoding="utf-8")):
        c.insert_json5("scouting/multicast/enabled", "false")
    if cfg.mode != "client":  # a client never listens
        listen = list(cfg.listen)
        if not listen and (not cfg.config_file or c.get_json("listen/endpoints").lstrip().startswith("{")):
            listen = [LOOPBACK_LISTEN]  # nothing named (a mode-keyed dict is zenoh's wildcard default)
        if listen:
            c.insert_json5("listen/endpoints", json.dumps(listen))
    if cfg.connect:
        c.insert_json5("connect/endpoints", json.dumps(list(cfg.connect)))
    return c


def cuff_payload(signals: dict[str, bool | None]) -> str:
    """``…/robot/cuff``'s payload: JSON ``{"device": "robot/cuff", "signals": {name: true | false | null}}``,
    each of the cuff's signals pressed (true), not (false) or not reported (null)."""
    return json.dumps({"device": "robot/cuff", "signals": {k: (None if v is None else bool(v)) for k, v in signals.items()}})


def cuff_signal_of(payload: bytes | str, name: str) -> bool | None:
    """The signal ``name`` from a ``…/robot/cuff`` payload: True, False, or None when it is not
    there, not reported, or the payload is not the cuff's JSON."""
    try:
        doc = json.loads(payload)
        value = doc["signals"][name]
    except (ValueError, KeyError, TypeError):
        return None
    return value if isinstance(value, bool) else None


class Keys:
    """The key space under ``cotrans/<robot>`` (``docs/architecture.md`` lists what each key carries)."""

    def __init__(self, robot: str = "sawyer") -> None:
        p = f"cotrans/{robot}"
        self.prefix = p
        self.wrench = f"{p}/ft/wrench"
        self.ft_status = f"{p}/ft/status"
        self.ft_bias = f"{p}/ft/bias"
        self.joint_states = f"{p}/robot/joint_states"
        self.robot_state = f"{p}/robot/state"
        self.robot_cuff = f"{p}/robot/cuff"
        self.cmd = f"{p}/cmd/joint_velocity"
        self.controller_status = f"{p}/controller/status"
        self.health = f"{p}/bridge/health"
        self.bridge_reset = f"{p}/bridge/reset"
        self.controller_reset = f"{p}/controller/reset"
        self.emulator_truth = f"{p}/emulator/truth"
        self.emulator_faults = f"{p}/emulator/faults"
        self.all = f"{p}/**"

    def alive(self, role: str) -> str:
        return f"{self.prefix}/alive/{role}"
