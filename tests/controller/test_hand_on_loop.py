"""The controller process with a hand-on signal named (issue 25 §3), in process and without Zenoh:
the cuff's payload reaches each tick, and the push is followed only while it says on; with no cuff state
at all the loop warns, once, naming the signal and the fix."""

from __future__ import annotations

import json
import logging
import threading
import time

import numpy as np

from contract.cdr import JointStateCdr, JointStateReader, Stamp, WrenchStamped
from contract.robot import ARM_JOINTS
from contract.zenoh_io import cuff_payload
from controller.config import load_config
from controller.inputs import LatestPayload
from controller.loop import CUFF_SILENCE_S, ControllerLoop, LoopConfig, StatusPublisher

HOME = [float(x) for x in np.radians(load_config().level4.q0_deg)]  # level 4's home: no pre-positioning


class _Sink:
    def __init__(self) -> None:
        self.puts: list[bytes] = []

    def put(self, payload: bytes, attachment: bytes | None = None) -> None:
        self.puts.append(payload)


def _run(loop: ControllerLoop, seconds: float, squeeze: bool | None, status: _Sink | None = None) -> list[np.ndarray]:
    """Tick ``loop`` on a 100 Hz joint-state stream at rest with a 6 N push, the cuff's state put every
    0.2 s (none if ``squeeze`` is None); the commands it put (rad/s). The status documents go to ``status``."""
    joints, wrench, cmd = LatestPayload(), LatestPayload(), _Sink()
    stop = threading.Event()

    def feed() -> None:
        t0, k = time.monotonic(), 0
        while not stop.is_set() and time.monotonic() - t0 < seconds:
            k += 1
            time.sleep(max(0.0, t0 + k * 0.01 - time.monotonic()))
            wrench.put(WrenchStamped(Stamp.from_ns(time.time_ns()), "tool", [6.0, 0.0, 0.0], [0.0] * 3).encode())
            joints.put(JointStateCdr(Stamp.from_ns(time.time_ns()), "base", list(ARM_JOINTS), HOME, [0.0] * 7,
                                     []).encode())
            if squeeze is not None and k % 20 == 1:
                loop.hand_on.put(cuff_payload({"right_cuff": squeeze}).encode(), time.monotonic_ns())

    feeder = threading.Thread(target=feed)
    feeder.start()
    runner = threading.Thread(target=loop.run_ticks,
                              args=(joints, wrench, cmd, StatusPublisher(status or _Sink(), inline=True), stop))
    runner.start()
    feeder.join(timeout=seconds + 10)
    stop.set()
    with joints.lock:
        joints.arrived.notify_all()
    runner.join(timeout=10)
    reader = JointStateReader(ARM_JOINTS, with_position=False)
    return [np.array(reader.read_stamped(p)[2]) for p in cmd.puts]


def _loop() -> ControllerLoop:
    config = load_config(overrides={"level1.u_plus": 0.05, "operator.hand_on_signal": "right_cuff"})
    return ControllerLoop(LoopConfig(ts_s=0.02), config)


def test_with_the_cuff_squeezed_the_push_is_followed_and_released_it_is_not() -> None:
    on = _run(_loop(), 1.5, True)
    off = _run(_loop(), 1.5, False)
    none = _run(_loop(), 1.5, None)
    assert len(on) > 30 and len(off) > 30 and len(none) > 30
    assert max(float(np.max(np.abs(c))) for c in on[10:]) > 0.01
    assert max(float(np.max(np.abs(c))) for c in off[10:]) < 1e-3
    assert max(float(np.max(np.abs(c))) for c in none[10:]) < 1e-3  # no cuff state at all: as released


def test_without_a_signal_named_the_loop_reads_no_cuff() -> None:
    assert ControllerLoop(LoopConfig(ts_s=0.02), load_config()).hand_on is None
    assert json.loads(cuff_payload({"right_cuff": None}))["signals"]["right_cuff"] is None


def test_no_cuff_state_at_all_is_warned_of_once_naming_the_signal_and_the_fix(caplog) -> None:
    caplog.set_level(logging.WARNING, logger="controller.loop")
    loop, status = _loop(), _Sink()
    _run(loop, CUFF_SILENCE_S + 0.8, None, status)
    warned = [r.getMessage() for r in caplog.records if "hand_on_signal" in r.getMessage()]
    assert len(warned) == 1, warned
    for words in ("'right_cuff'", "robot/cuff", "robot.cuff = true", "site.toml", "operator.hand_on_signal empty"):
        assert words in warned[0]
    last = json.loads(status.puts[-1])
    assert last["cuff"]["signal"] == "right_cuff" and last["cuff"]["states"] == 0
    assert last["cuff"]["warning"] == loop.cuff_warning and "robot.cuff = true" in last["cuff"]["warning"]
    first = json.loads(status.puts[0])
    assert first["cuff"]["warning"] is None  # not before CUFF_SILENCE_S of inputs


def test_a_cuff_that_reports_released_is_not_warned_of(caplog) -> None:
    caplog.set_level(logging.WARNING, logger="controller.loop")
    loop, status = _loop(), _Sink()
    _run(loop, CUFF_SILENCE_S + 0.8, False, status)
    assert not [r for r in caplog.records if "hand_on_signal" in r.getMessage()]
    last = json.loads(status.puts[-1])
    assert loop.cuff_warning is None and last["cuff"]["states"] > 5 and last["cuff"]["warning"] is None
