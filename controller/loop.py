"""The controller process: the core at Tₛ on a monotonic schedule, fed and heard over Zenoh.

A thin shell around :class:`controller.core.CooperativeController` (the core itself never imports
Zenoh). Subscribes ``…/robot/joint_states`` and ``…/ft/wrench`` as latest values (arrival time
recorded on receipt), runs the tick on a drift-free schedule (late and missed ticks counted),
puts ``…/cmd/joint_velocity`` (JointState CDR with names and velocity) and ``…/controller/status``
(JSON), and holds the liveliness token ``…/alive/controller``.

Start-up: wait until both inputs are fresh, bias the sensor through ``…/ft/bias`` if configured,
then tick — the core pre-positions into the allowed region before the SMC engages. Shutdown: a few
zero commands, then the token is released.
"""

from __future__ import annotations

import json
import logging
import struct
import threading
import time
from collections import deque
from dataclasses import dataclass, field

import numpy as np
import zenoh

from bridge.cdr import JointStateCdr, Stamp, WrenchStamped
from bridge.zenoh_io import CDR, JSON, Keys, ZenohConfig, open_session
from controller.config import ControllerConfig, load_config
from controller.core import CooperativeController, Phase, TickInputs
from controller.errors import ConfigError, ControllerError
from controller.robot_model import ARM_JOINTS

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class LoopConfig:
    """``cotrans controller`` settings (the control law itself comes from ``profile``)."""

    robot_name: str = "sawyer"
    """The <robot> of the key space."""
    profile: str = ""
    """Controller profile TOML (empty: the paper's §8.2 profile)."""
    bias_on_start: bool = True
    """Ask the bridge to bias the sensor before engaging (nobody should touch the handle then)."""
    bias_after_preposition: bool = True
    """Ask again when pre-positioning ends: the tool hangs differently, so its weight reads differently."""
    input_timeout_s: float = 10.0
    """Give up start-up when the inputs are not fresh within this time."""
    status_rate_hz: float = 10.0
    """How often …/controller/status is put."""
    ts_s: float = 0.0
    """Control period override (s); 0 keeps the profile's Tₛ."""
    zenoh: ZenohConfig = field(default_factory=lambda: ZenohConfig(listen=(), connect=("tcp/127.0.0.1:7447",)))

    def validate(self) -> None:
        if not self.input_timeout_s > 0:
            raise ConfigError("input_timeout_s", f"must be positive, got {self.input_timeout_s}")
        if not self.status_rate_hz > 0:
            raise ConfigError("status_rate_hz", f"must be positive, got {self.status_rate_hz}")
        try:
            self.zenoh.validate()
        except ConfigError as exc:
            raise ConfigError(f"zenoh.{exc.field}", exc.problem) from None


class _Latest:
    """The newest payload of a key and its monotonic arrival time, written from Zenoh's thread."""

    def __init__(self) -> None:
        self.lock = threading.Lock()
        self.payload: bytes | None = None
        self.t_ns = 0
        self.count = 0

    def put(self, payload: bytes) -> None:
        with self.lock:
            self.payload, self.t_ns = payload, time.monotonic_ns()
            self.count += 1

    def get(self) -> tuple[bytes | None, int]:
        with self.lock:
            return self.payload, self.t_ns


class ControllerLoop:
    """Run with :meth:`run` until ``stop`` is set (a threading.Event)."""

    def __init__(self, cfg: LoopConfig, controller_config: ControllerConfig | None = None) -> None:
        self.cfg = cfg
        if controller_config is None:
            overrides = {"ts_s": cfg.ts_s} if cfg.ts_s > 0 else None
            controller_config = load_config(cfg.profile or None, overrides)
        self.core = CooperativeController(controller_config)
        self.keys = Keys(cfg.robot_name)
        self.ticks = self.late = self.missed = self.bad_inputs = 0
        self.jitter_us: deque[float] = deque(maxlen=5000)
        """Lateness of the most recent ticks (µs): the status reports their p99, so a long run shows drift."""
        self.active_ticks = {"level1": 0, "level2": 0}
        """Ticks with a row of level 1 / level 2 active (reported in status, for the demo's fractions)."""
        self.guard_ticks: dict[str, int] = {}
        """Ticks each guard constraint was active (status reports them as seconds)."""
        self._session = None

    def _inputs(self, joints: _Latest, wrench: _Latest, now_ns: int) -> TickInputs | None:
        jp, jt = joints.get()
        wp, wt = wrench.get()
        if jp is None or wp is None:
            return None
        try:
            js = JointStateCdr.decode(jp)
            ws = WrenchStamped.decode(wp)
            index = {n: i for i, n in enumerate(js.name)}
            q = np.array([js.position[index[n]] for n in ARM_JOINTS])
            dq = np.array([js.velocity[index[n]] for n in ARM_JOINTS])
        except (ValueError, KeyError, IndexError):
            self.bad_inputs += 1
            return None
        return TickInputs(q, dq, np.array([*ws.force, *ws.torque]), now_ns, jt, wt)

    def run(self, stop: threading.Event) -> None:
        cfg, keys, ts = self.cfg, self.keys, self.core.ts
        session = self._session = open_session(cfg.zenoh)
        joints, wrench = _Latest(), _Latest()
        subs = [
            session.declare_subscriber(keys.joint_states, lambda s: joints.put(bytes(s.payload.to_bytes()))),
            session.declare_subscriber(keys.wrench, lambda s: wrench.put(bytes(s.payload.to_bytes()))),
        ]
        cmd_pub = session.declare_publisher(keys.cmd, encoding=CDR.with_schema(JointStateCdr.TYPE), express=True)
        status_pub = session.declare_publisher(keys.controller_status, encoding=JSON)
        token = session.liveliness().declare_token(keys.alive("controller"))
        try:
            self._wait_for_inputs(joints, wrench, stop)
            if cfg.bias_on_start and not stop.is_set():
                for _attempt in range(3):
                    replies = list(session.get(keys.ft_bias, timeout=1.0))
                    if replies or stop.is_set():
                        break
                if not replies:
                    log.warning("controller: nobody answered %s; running without a fresh bias", keys.ft_bias)
                time.sleep(0.1)
            self._loop(joints, wrench, cmd_pub, status_pub, stop, ts)
        finally:
            zero = JointStateCdr(Stamp.from_ns(time.time_ns()), "", list(ARM_JOINTS), [], [0.0] * 7, []).encode()
            for _ in range(3):
                cmd_pub.put(zero)
            token.undeclare()
            for s in subs:
                s.undeclare()
            session.close()

    def _request_bias(self) -> None:
        """Ask the bridge for a bias without blocking the loop (the reply comes on Zenoh's thread)."""
        def on_reply(reply) -> None:
            log.info("controller: sensor biased again after pre-positioning")

        self._session.get(self.keys.ft_bias, zenoh.handlers.Callback(on_reply), timeout=2.0)

    def _wait_for_inputs(self, joints: _Latest, wrench: _Latest, stop: threading.Event) -> None:
        deadline = time.monotonic() + self.cfg.input_timeout_s
        while not stop.is_set():
            now = time.monotonic_ns()
            fresh = all(x.payload is not None and now - x.t_ns < 200_000_000 for x in (joints, wrench))
            if fresh:
                return
            if time.monotonic() > deadline:
                raise ControllerError(
                    f"no fresh joint states and wrench on {self.keys.prefix} within {self.cfg.input_timeout_s:.0f} s; "
                    "is the bridge running and reachable?"
                )
            time.sleep(0.01)

    def _loop(self, joints, wrench, cmd_pub, status_pub, stop: threading.Event, ts: float) -> None:
        period_ns = int(ts * 1e9)
        next_ns = time.monotonic_ns() + period_ns
        status_every = max(1, int(round(1.0 / (self.cfg.status_rate_hz * ts))))
        while not stop.is_set():
            delay = (next_ns - time.monotonic_ns()) * 1e-9
            if delay > 0:
                stop.wait(delay)
            now = time.monotonic_ns()
            lateness = now - next_ns
            if lateness > period_ns:  # whole periods lost: skip them, keep the grid
                skipped = lateness // period_ns
                self.missed += skipped
                next_ns += skipped * period_ns
            elif lateness > period_ns // 10:
                self.late += 1
            self.jitter_us.append(max(0, lateness) * 1e-3)
            next_ns += period_ns
            inputs = self._inputs(joints, wrench, now)
            if inputs is None:
                continue
            before = self.core.phase
            dq, status = self.core.tick(inputs)
            self.ticks += 1
            for level in self.active_ticks:
                self.active_ticks[level] += bool(status.active_in(level))
            for name in status.active_in("guard"):
                self.guard_ticks[name] = self.guard_ticks.get(name, 0) + 1
            if before is Phase.PREPOSITIONING and status.phase is Phase.ENGAGED and self.cfg.bias_after_preposition:
                self._request_bias()
            msg = JointStateCdr(Stamp.from_ns(time.time_ns()), "", list(ARM_JOINTS), [], dq.tolist(), [])
            cmd_pub.put(msg.encode(), attachment=struct.pack("<q", time.monotonic_ns()))
            if self.ticks % status_every == 0:
                doc = status.to_dict()
                jit = np.asarray(self.jitter_us)
                doc["loop"] = {"ticks": self.ticks, "late": self.late, "missed": self.missed,
                               "active_ticks": dict(self.active_ticks),
                               "guard_active_s": {k: n * ts for k, n in self.guard_ticks.items()},
                               "bad_inputs": self.bad_inputs, "jitter_p99_us": float(np.percentile(jit, 99)) if jit.size else None}
                doc["wall"] = time.time()
                status_pub.put(json.dumps(doc))
