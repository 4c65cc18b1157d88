"""The controller process's inputs: the newest payload of each stream, and its decode into a tick's inputs.

:class:`LatestPayload` keeps what Zenoh's callback thread delivers (one per key: the joint states,
the wrench) with its arrival time; :class:`InputCache` turns the two newest payloads into
:class:`controller.core.TickInputs` on the loop thread, decoding each payload once. Neither imports
Zenoh: a sample is anything with ``payload.to_bytes()`` and ``attachment``.
"""

from __future__ import annotations

import struct
import threading
import time
from collections import deque
from typing import Any

import numpy as np

from contract.cdr import JointStateReader, WrenchReader
from contract.latency import LatencyHistogram, origin_ns
from contract.robot import ARM_JOINTS
from contract.zenoh_io import cuff_signal_of
from controller.core import TickInputs


class LatestPayload:
    """The newest payload of a key and its monotonic arrival time, written from Zenoh's thread.

    With ``latency`` the sample's 8-byte attachment (its origin's ``monotonic_ns``) is read too and
    origin → arrival counted there (same host: the bridge stamps the RDT datagram's arrival)."""

    def __init__(self, latency: LatencyHistogram | None = None) -> None:
        self.lock = threading.Lock()
        self.arrived = threading.Condition(self.lock)
        """Notified at every payload (the loop waits on it for the sample that starts a tick)."""
        self.payload: bytes | None = None
        self.t_ns = 0
        """The payload's arrival (monotonic ns)."""
        self.stamp_ns = 0
        """The payload's header stamp (ns, the sender's wall clock; 0 if it has none that reads)."""
        self.spacing_ns: deque[int] = deque(maxlen=9)
        """The last few stamp-to-stamp spacings (ns): the stream's period, by their median."""
        self.count = 0
        self.latency = latency
        self.origin_ns = 0
        """The latest payload's origin (its 8-byte attachment: the sender's monotonic ns), 0 if none."""

    def put(self, payload: bytes, t_ns: int | None = None) -> None:
        """Keep ``payload``, arrived at ``t_ns`` (monotonic ns; now if None), and wake the waiters."""
        # A CDR header's stamp sits right after the 4-byte encapsulation: int32 s, uint32 ns.
        stamp = 0
        if len(payload) >= 12:
            sec, nanosec = struct.unpack_from("<iI", payload, 4)
            stamp = sec * 1_000_000_000 + nanosec
        with self.lock:
            if stamp > self.stamp_ns > 0:
                self.spacing_ns.append(stamp - self.stamp_ns)
            self.payload, self.t_ns = payload, time.monotonic_ns() if t_ns is None else t_ns
            self.stamp_ns = stamp
            self.count += 1
            self.arrived.notify_all()

    def spacing(self) -> int:
        """The stream's period (ns) from its stamps, 0 until two have come."""
        with self.lock:
            gaps = sorted(self.spacing_ns)
        return gaps[len(gaps) // 2] if gaps else 0

    def wait_stamped(self, at_least_ns: int, deadline_ns: int, stop: threading.Event) -> bool:
        """Wait until a payload stamped ``at_least_ns`` or later is here, or ``deadline_ns`` (monotonic)
        passes, or ``stop`` is set; True when the payload is there."""
        with self.lock:
            while self.stamp_ns < at_least_ns and not stop.is_set():
                remaining = deadline_ns - time.monotonic_ns()
                if remaining <= 0:
                    return False
                self.arrived.wait(min(remaining * 1e-9, 0.05))
            return self.stamp_ns >= at_least_ns

    def on_sample(self, sample: Any) -> None:
        """The Zenoh callback (a ``zenoh.Sample``): keep the payload; with a histogram, count the latency."""
        now = time.monotonic_ns()
        self.put(bytes(sample.payload.to_bytes()), now)
        if self.latency is not None:
            att = sample.attachment
            if att is not None:
                origin = origin_ns(att.to_bytes())
                if origin is not None:
                    self.origin_ns = origin
                    self.latency.add_ns(now - origin)

    def get(self) -> tuple[bytes | None, int]:
        """(the newest payload or None, its arrival in monotonic ns)."""
        with self.lock:
            return self.payload, self.t_ns


class HandOnSignal:
    """The operator's hand-on signal (``operator.hand_on_signal``) from ``…/robot/cuff``, written
    from Zenoh's thread: the named signal of the newest payload and its arrival."""

    def __init__(self, name: str, timeout_s: float) -> None:
        self.name = name
        self.timeout_ns = int(timeout_s * 1e9)
        self._latest: tuple[bool | None, int] = (None, 0)  # (value, arrival ns): one store, read whole
        self.count = 0
        """Cuff states received (the status's ``cuff.states``; none at all means the bridge forwards none)."""

    def on_sample(self, sample: Any) -> None:
        """The Zenoh callback: keep the signal's value (None if the payload lacks it) and its arrival."""
        self.put(bytes(sample.payload.to_bytes()), time.monotonic_ns())

    def put(self, payload: bytes, t_ns: int) -> None:
        """Keep the signal of ``payload`` (``…/robot/cuff``'s JSON), arrived at ``t_ns`` (monotonic ns)."""
        self._latest = (cuff_signal_of(payload, self.name), t_ns)
        self.count += 1

    def value(self, now_ns: int) -> bool | None:
        """The signal at ``now_ns`` (monotonic ns): True or False, or None when none has come within
        the timeout (the core takes that as "off" for the push, and as no licence for a re-bias)."""
        value, t_ns = self._latest
        return value if t_ns and now_ns - t_ns <= self.timeout_ns else None


class InputCache:
    """A tick's inputs from the newest joint state and wrench, each payload decoded once.

    The joint states come at 100 Hz and the loop runs at up to 1 kHz, so most ticks reuse a decode.
    ``joint_reader`` and ``wrench_reader`` default to the arm's layout (``contract.cdr``)."""

    def __init__(self, joint_reader: JointStateReader | None = None, wrench_reader: WrenchReader | None = None) -> None:
        self._joint_reader = JointStateReader(ARM_JOINTS) if joint_reader is None else joint_reader
        self._wrench_reader = WrenchReader() if wrench_reader is None else wrench_reader
        self._decoded: tuple[object, object, object, object] | None = None
        """(joint payload, wrench payload, their decoded arrays, or None if they did not decode)."""
        self.bad = 0
        """Reads that had only a payload that does not decode to go on (the status's ``bad_inputs``)."""

    def read(self, joints: LatestPayload, wrench: LatestPayload, now_ns: int, count_bad: bool = True) -> TickInputs | None:
        """The inputs of a tick at ``now_ns`` (monotonic ns) from the newest payloads; None when there
        are none yet or they do not decode, counted in :attr:`bad` if ``count_bad`` (at every such
        read, not once per payload: each is a tick without inputs)."""
        jp, jt = joints.get()
        wp, wt = wrench.get()
        if jp is None or wp is None:
            return None
        cached = self._decoded
        if cached is not None and cached[0] is jp:
            joint_arrays = cached[2]
        else:
            try:
                stamp_ns, position, velocity = self._joint_reader.read_stamped(jp)
                joint_arrays = (np.array(position), np.array(velocity), stamp_ns)
            except (ValueError, KeyError, IndexError):
                joint_arrays = None
        if cached is not None and cached[1] is wp:
            w = cached[3]
        else:
            try:
                w = np.array(self._wrench_reader.read(wp))
            except (ValueError, KeyError, IndexError):
                w = None
        self._decoded = (jp, wp, joint_arrays, w)
        if joint_arrays is None or w is None:
            self.bad += count_bad
            return None
        q, dq, sample_ns = joint_arrays
        # Copies: the core may keep or modify its inputs; the cache must stay what was decoded.
        return TickInputs(q.copy(), dq.copy(), w.copy(), now_ns, jt, wt, sample_ns)
