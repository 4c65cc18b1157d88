"""The bridge daemon's configuration (``site.toml``): typed dataclasses, every field documented."""

from __future__ import annotations

from dataclasses import dataclass, field

from bridge.zenoh_io import ZenohConfig
from controller.errors import ConfigError


@dataclass(frozen=True)
class SensorConfig:
    """The ATI Net F/T."""

    host: str = "192.168.1.1"
    """The sensor's IP address."""
    rdt_port: int = 49152
    """Its RDT UDP port."""
    http_port: int = 80
    """Its web server, for /netftapi2.xml."""
    buffered: bool = False
    """Buffered RDT streaming (several records per datagram) instead of real-time."""
    counts_per_force: float = 0.0
    """Override cfgcpf when the box has no HTTP; 0 = read it from the box (never guessed)."""
    counts_per_torque: float = 0.0
    """Override cfgcpt; 0 = read it from the box."""
    force_unit: str = "N"
    """Units of the override."""
    torque_unit: str = "Nm"
    """Units of the override."""
    publish_rate_hz: float = 1000.0
    """At most this many wrench samples per second go to Zenoh (the newest wins); 0 = every sample."""
    frame_id: str = "tool"
    """frame_id of the published WrenchStamped."""

    def validate(self) -> None:
        if self.publish_rate_hz < 0:
            raise ConfigError("publish_rate_hz", f"must be ≥ 0, got {self.publish_rate_hz}")
        if (self.counts_per_force > 0) != (self.counts_per_torque > 0):
            raise ConfigError("counts_per_force", "set both counts_per_force and counts_per_torque, or neither")


@dataclass(frozen=True)
class RobotConfig:
    """The Sawyer."""

    master_uri: str = "http://sawyer.local:11311"
    """The robot's ROS master."""
    advertise_host: str = "127.0.0.1"
    """This machine's IP as the robot must reach it (ROS_IP)."""
    prefer_udp: bool = True
    """Joint states over UDPROS when the robot grants it."""
    command_timeout_s: float = 0.2
    """The robot's own command timeout (latched on the robot): it holds position when commands stop."""
    joint_state_rate_hz: int = 100
    """/robot/joint_state_publish_rate to ask for."""
    enable_on_start: bool = True
    """Enable the arm when the daemon starts (resetting a software stop first)."""

    def validate(self) -> None:
        if not 0 < self.command_timeout_s <= 1.0:
            raise ConfigError("command_timeout_s", f"must be in (0, 1] s (the robot clamps it), got {self.command_timeout_s}")


@dataclass(frozen=True)
class WatchdogConfig:
    """The bridge's watchdogs and command limits."""

    command_timeout_s: float = 0.1
    """A command older than this is stale: ramp to zero, then stop sending (the robot holds)."""
    wrench_timeout_s: float = 0.1
    """Protective stop when the wrench is older than this."""
    joint_state_timeout_s: float = 0.1
    """Protective stop when the joint states are older than this."""
    require_controller_alive: bool = True
    """Protective stop when the controller's liveliness token is gone."""
    force_limit_n: float = 40.0
    """Protective stop when |F| exceeds this (N)."""
    speed_ratio: float = 0.5
    """Velocity and acceleration clamps: URDF limits × this."""
    tool_speed_max_mps: float = 0.25
    """Cap on the tool's linear speed (m/s) for every forwarded command."""
    period_s: float = 0.005
    """How often commands are forwarded and watchdogs evaluated (s)."""

    def validate(self) -> None:
        for name in ("command_timeout_s", "wrench_timeout_s", "joint_state_timeout_s", "force_limit_n",
                     "tool_speed_max_mps", "period_s"):
            if not getattr(self, name) > 0:
                raise ConfigError(name, f"must be positive, got {getattr(self, name)}")
        if not 0 < self.speed_ratio <= 1:
            raise ConfigError("speed_ratio", f"must be in (0, 1], got {self.speed_ratio}")


@dataclass(frozen=True)
class SiteConfig:
    """Everything ``cotrans daemon`` needs."""

    robot_name: str = "sawyer"
    """The <robot> of the key space cotrans/<robot>/…"""
    sensor: SensorConfig = field(default_factory=SensorConfig)
    robot: RobotConfig = field(default_factory=RobotConfig)
    watchdog: WatchdogConfig = field(default_factory=WatchdogConfig)
    zenoh: ZenohConfig = field(default_factory=lambda: ZenohConfig(listen=("tcp/127.0.0.1:7447",)))

    def validate(self) -> None:
        for name in ("sensor", "robot", "watchdog", "zenoh"):
            try:
                getattr(self, name).validate()
            except ConfigError as exc:
                raise ConfigError(f"{name}.{exc.field}", exc.problem) from None
