"""A live view of every cotrans key: the cell's state in words, rates, latest values, active constraints,
stops, links."""

from __future__ import annotations

import json
import threading
import time

import zenoh

from contract.cdr import JointStateCdr, WrenchStamped


class Monitor:
    """Count and keep the latest sample of each key under ``key_expr``."""

    def __init__(self, session: zenoh.Session, key_expr: str) -> None:
        self._lock = threading.Lock()
        self.counts: dict[str, int] = {}
        self.latest: dict[str, object] = {}
        self._window: dict[str, int] = {}
        self._t0 = time.monotonic()
        self._sub = session.declare_subscriber(key_expr, self._on_sample)

    def _on_sample(self, sample: zenoh.Sample) -> None:
        key, enc = str(sample.key_expr), str(sample.encoding)
        data = bytes(sample.payload.to_bytes())
        try:
            if enc.startswith("application/json"):
                value: object = json.loads(data)
            elif enc.endswith(WrenchStamped.TYPE):
                w = WrenchStamped.decode(data)
                value = {"force": list(w.force), "torque": list(w.torque)}
            elif enc.endswith(JointStateCdr.TYPE):
                j = JointStateCdr.decode(data)
                value = {"position": j.position, "velocity": j.velocity}
            else:
                value = {"bytes": len(data)}
        except ValueError as exc:
            value = {"undecodable": str(exc)}
        with self._lock:
            self.counts[key] = self.counts.get(key, 0) + 1
            self._window[key] = self._window.get(key, 0) + 1
            self.latest[key] = value

    def snapshot(self) -> dict:
        """Per key: samples per second since the last snapshot, total count and the latest value."""
        with self._lock:
            now = time.monotonic()
            dt = max(now - self._t0, 1e-9)
            out = {k: {"rate_hz": self._window.get(k, 0) / dt, "count": c, "latest": self.latest.get(k)}
                   for k, c in self.counts.items()}
            self._window.clear()
            self._t0 = now
        return out

    def close(self) -> None:
        self._sub.undeclare()


def cell_state(snapshot: dict) -> str:
    """One line on the whole cell: stopped (and by whom, why, and what to do), engaged, or idle,
    from the latches in the bridge's health and the controller's status (:mod:`contract.stops`)."""
    latches = []
    for key in sorted(snapshot):
        latest = snapshot[key]["latest"]
        if isinstance(latest, dict) and isinstance(latest.get("latch"), dict):
            role = "bridge" if key.endswith("/bridge/health") else "controller"
            latches.append((role, latest["latch"], latest.get("waiting")))
    if not latches:
        return "cell: no bridge health or controller status seen yet"
    stopped = [(role, latch["stop"]) for role, latch, _ in latches if latch.get("stop")]
    if stopped:
        parts = [f"{role} latched {stop['code']} ({stop['detail']}); it clears when {stop['clears']}; "
                 f"next: {stop['next_step']}" for role, stop in stopped]
        return "cell: STOPPED — " + " | ".join(parts)
    states = ", ".join(f"{role} {latch['state']}" + (f" (waiting: {waiting})" if waiting else "")
                       for role, latch, waiting in latches)
    return f"cell: {states}"


def render(snapshot: dict) -> str:
    """A terminal view of a snapshot: the cell's state in words, then one line per key."""
    lines = [cell_state(snapshot)]
    for key in sorted(snapshot):
        s = snapshot[key]
        latest = s["latest"]
        if isinstance(latest, dict) and "force" in latest:
            brief = "F " + " ".join(f"{x:+.2f}" for x in latest["force"])
        elif isinstance(latest, dict) and "position" in latest:
            brief = "q " + " ".join(f"{x:+.3f}" for x in latest["position"])
        elif isinstance(latest, dict) and "phase" in latest:
            brief = f"{latest['phase']} active {latest.get('active')} stop {latest.get('stop')}"
        elif isinstance(latest, dict) and "state" in latest:
            brief = f"{latest['state']} stop {latest.get('stop')}"
        else:
            brief = json.dumps(latest)[:90]
        lines.append(f"{key:<40} {s['rate_hz']:7.1f} Hz  {brief}")
    return "\n".join(lines)
