"""The controller loop's shell, in process and without Zenoh: the schedule (controller/schedule.py),
the input cache (controller/inputs.py), the latency stamps, the status thread, the ticks on joint
states, and the timing settings of ``LoopConfig``.

No timing is asserted here beyond ordering (a wake-up is never before its deadline); the figures
live in benchmarks/pipeline_latency.py."""

from __future__ import annotations

import json
import os
import shutil
import struct
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

from contract.cdr import JointStateCdr, JointStateReader, Stamp, WrenchReader, WrenchStamped
from contract.errors import ConfigError
from contract.latency import LatencyHistogram, percentile_us, window
from contract.realtime import enter_realtime, leave_realtime
from contract.robot import ARM_JOINTS
from contract.settings import load_toml
from controller.inputs import InputCache, LatestPayload
from controller.core import Phase
from controller.loop import ControllerLoop, LoopConfig, StatusPublisher
from controller.schedule import TimerSchedule, wait_until


def joint_payload(q: list[float], names: list[str] | None = None) -> bytes:
    names = list(ARM_JOINTS) if names is None else names
    return JointStateCdr(Stamp.from_ns(time.time_ns()), "base", names, q, [0.0] * len(q), [0.0] * len(q)).encode()


def wrench_payload(f: list[float]) -> bytes:
    return WrenchStamped(Stamp.from_ns(time.time_ns()), "tool", f[:3], f[3:]).encode()


def test_a_wake_up_is_never_before_its_deadline_and_a_stop_cuts_the_wait_short() -> None:
    stop = threading.Event()
    for spin_ns in (0, 200_000, 2_000_000):  # sleep only; sleep then spin; spin only
        deadline = time.monotonic_ns() + 1_500_000
        assert wait_until(deadline, spin_ns, stop) >= deadline
    past = time.monotonic_ns() - 1_000_000
    assert wait_until(past, 200_000, stop) >= past  # already late: back at once, no sleep
    stop.set()
    t0 = time.monotonic()
    wait_until(time.monotonic_ns() + 10_000_000_000, 10_000_000_000, stop)  # a 10 s spin
    assert time.monotonic() - t0 < 5.0


def test_on_the_timer_ticks_keep_their_grid_and_the_warm_up_runs_within_warm_s_before_a_deadline() -> None:
    period_ns, spin_ns, warm_ns = 5_000_000, 200_000, 1_000_000
    primed: list[int] = []
    schedule = TimerSchedule(period_ns, spin_ns, warm_ns, primed.append)
    stop = threading.Event()
    deadlines, missed = [], []
    for _ in range(20):
        start = schedule.wait(stop)
        assert start is not None and schedule.lateness_ns >= 0
        deadlines.append(start - schedule.lateness_ns)
        missed.append(schedule.missed)
    steps = [(d - deadlines[0]) // period_ns for d in deadlines]
    assert all((d - deadlines[0]) % period_ns == 0 for d in deadlines)  # a late tick never shifts the grid
    # A tick a whole period late counts the periods it lost, and the next tick comes after them: each
    # tick's step is its index plus what the ticks before it skipped.
    assert all(steps[i] == i + missed[i - 1] for i in range(1, 20))
    assert primed and all(any(spin_ns < d - p <= warm_ns for d in deadlines) for p in primed)
    stop.set()
    assert schedule.wait(stop) is None


class _CountingJointReader(JointStateReader):
    """The arm's joint-state reader, counting its decodes."""

    def __init__(self) -> None:
        super().__init__(ARM_JOINTS)
        self.decodes = 0

    def read_stamped(self, data: bytes) -> tuple[int, tuple[float, ...], tuple[float, ...]]:
        self.decodes += 1
        return super().read_stamped(data)


class _CountingWrenchReader(WrenchReader):
    """The wrench reader, counting its decodes."""

    def __init__(self) -> None:
        super().__init__()
        self.decodes = 0

    def read(self, data: bytes) -> tuple[float, float, float, float, float, float]:
        self.decodes += 1
        return super().read(data)


def test_inputs_are_decoded_once_per_payload_and_the_cache_hands_out_copies() -> None:
    joint_reader, wrench_reader = _CountingJointReader(), _CountingWrenchReader()
    cache = InputCache(joint_reader, wrench_reader)
    joints, wrench = LatestPayload(), LatestPayload()
    q = [0.1 * i for i in range(7)]
    joints.put(joint_payload(q))
    wrench.put(wrench_payload([1, 2, 3, 0.1, 0.2, 0.3]))
    a = cache.read(joints, wrench, time.monotonic_ns())
    b = cache.read(joints, wrench, time.monotonic_ns())
    assert joint_reader.decodes == 1 and wrench_reader.decodes == 1  # nothing decoded again
    assert np.allclose(a.q, q) and np.allclose(b.q, q) and np.allclose(b.wrench, [1, 2, 3, 0.1, 0.2, 0.3])
    a.q[:] = 99.0  # a consumer writing into its inputs must not reach the cache
    assert np.allclose(cache.read(joints, wrench, time.monotonic_ns()).q, q)
    joints.put(joint_payload([0.5] * 7))  # a new payload is decoded
    assert np.allclose(cache.read(joints, wrench, time.monotonic_ns()).q, 0.5)
    assert joint_reader.decodes == 2 and wrench_reader.decodes == 1


def test_the_inputs_carry_the_joint_states_header_stamp_for_the_velocity_from_positions() -> None:
    cache = InputCache()
    joints, wrench = LatestPayload(), LatestPayload()
    stamp_ns = 1_765_000_000_250_000_000  # the robot's clock, not ours
    joints.put(JointStateCdr(Stamp.from_ns(stamp_ns), "base", list(ARM_JOINTS), [0.0] * 7, [0.0] * 7, []).encode())
    wrench.put(wrench_payload([0.0] * 6))
    inputs = cache.read(joints, wrench, time.monotonic_ns())
    assert inputs.joint_sample_ns == stamp_ns and inputs.joint_stamp_ns != stamp_ns


def test_a_bad_payload_is_counted_at_every_tick_it_is_all_there_is() -> None:
    cache = InputCache()
    joints, wrench = LatestPayload(), LatestPayload()
    joints.put(joint_payload([0.0] * 6, names=list(ARM_JOINTS[:6])))  # right_j6 missing
    wrench.put(wrench_payload([0.0] * 6))
    for _ in range(3):
        assert cache.read(joints, wrench, time.monotonic_ns()) is None
    assert cache.bad == 3
    wrench.put(b"\x00\x01")  # a truncated wrench, after a good joint state
    joints.put(joint_payload([0.0] * 7))
    assert cache.read(joints, wrench, time.monotonic_ns()) is None
    assert cache.bad == 4
    assert cache.read(joints, wrench, time.monotonic_ns(), count_bad=False) is None  # a warm-up's read
    assert cache.bad == 4


class _FakeSample:
    def __init__(self, payload: bytes, attachment: bytes | None) -> None:
        self.payload = _Bytes(payload)
        self.attachment = None if attachment is None else _Bytes(attachment)


class _Bytes:
    def __init__(self, b: bytes) -> None:
        self._b = b

    def to_bytes(self) -> bytes:
        return self._b


def test_the_wrench_latency_is_taken_from_the_attachment_and_a_missing_or_odd_one_is_ignored() -> None:
    hist = LatencyHistogram()
    latest = LatestPayload(hist)
    latest.on_sample(_FakeSample(b"w1", struct.pack("<q", time.monotonic_ns() - 150_000)))
    latest.on_sample(_FakeSample(b"w2", None))
    latest.on_sample(_FakeSample(b"w3", b"\x01\x02"))
    assert latest.payload == b"w3" and latest.count == 3
    assert hist.n == 1
    assert percentile_us(window(hist.snapshot()), 50) >= 150


def test_histograms_subtract_into_exact_windows_and_percentiles_round_up_to_the_bin() -> None:
    h = LatencyHistogram(bin_us=2, max_us=1000)
    for us in (1, 3, 3, 5):
        h.add_ns(us * 1000)
    first = h.snapshot()
    for us in (100, 100, 100, 5000, -7):  # 5000 µs overflows into the last bin; negative counts as 0
        h.add_ns(us * 1000)
    w = window(h.snapshot(), first)
    assert w == {0: 1, 100: 3, 1000: 1}
    assert percentile_us(w, 50) == 102.0
    assert percentile_us(w, 99) == 1002.0
    assert percentile_us({}, 99) is None
    assert json.loads(json.dumps(h.snapshot()))["n"] == 9


def test_the_status_thread_puts_the_newest_status_with_its_histograms_and_ends_on_close() -> None:
    put: list[dict] = []
    done = threading.Event()

    class Pub:
        def put(self, text: str) -> None:
            put.append(json.loads(text))
            done.set()

    status = StatusPublisher(Pub())
    h = LatencyHistogram()
    h.add_ns(42_000)
    status.submit({"phase": "engaged", "loop": {"ticks": 7}}, [1.0, 2.0, 300.0], {"lateness_hist": h})
    assert done.wait(5.0)
    status.close()
    assert not status.publishing_thread_alive
    doc = put[-1]
    assert doc["loop"]["ticks"] == 7 and doc["loop"]["lateness_hist"]["counts"] == {"42": 1}
    assert doc["loop"]["jitter_p99_us"] == pytest.approx(np.percentile([1.0, 2.0, 300.0], 99))


def test_the_timing_settings_are_validated_with_the_field_named() -> None:
    cfg = load_toml(LoopConfig, None, {"spin_s": 0.0001, "rt_priority": 10, "io_rt_priority": 5,
                                        "cpu_affinity": [0], "gil_switch_interval_s": 0.0005, "gc_freeze": False})
    assert cfg.cpu_affinity == (0,) and cfg.rt_priority == 10
    for name, bad in (("spin_s", -1e-6), ("spin_s", 0.5), ("rt_priority", 100), ("io_rt_priority", -1),
                      ("cpu_affinity", [-1]), ("gil_switch_interval_s", 1e-7)):
        with pytest.raises(ConfigError) as err:
            load_toml(LoopConfig, None, {name: bad})
        assert err.value.field == name


def test_real_time_scheduling_is_best_effort_and_left_again() -> None:
    result: list[str] = []

    def body() -> None:  # in a thread of its own: policy and affinity are per thread on Linux
        result.append(enter_realtime(0))
        cpus = sorted(os.sched_getaffinity(0))
        result.append(enter_realtime(1, cpus[:1]))
        leave_realtime()
        result.append(str(os.sched_getscheduler(0)))

    t = threading.Thread(target=body)
    t.start()
    t.join(10)
    assert result[0] == "normal scheduler (this thread)"
    assert "SCHED_FIFO 1" in result[1]  # done, or "refused (…)" without the privilege: never raised
    assert result[2] == str(os.SCHED_OTHER)


def _permitted_in_child(*wrap: str) -> list[str]:
    code = ("from contract.realtime import enter_realtime, realtime_permitted; "
            "print(realtime_permitted(50)); print(enter_realtime(50))")
    out = subprocess.run([*wrap, sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    return out.stdout.split("\n")[:2]


@pytest.mark.skipif(shutil.which("setpriv") is None or os.geteuid() != 0, reason="needs root and setpriv")
def test_whether_real_time_is_permitted_is_told_without_trying_and_matches_what_trying_finds() -> None:
    assert _permitted_in_child() == ["True", "SCHED_FIFO 50 (this thread)"]
    # Without CAP_SYS_NICE, as root in a container that took it away (RLIMIT_RTPRIO is 0 here; raising
    # it needs CAP_SYS_RESOURCE, which this machine's root lacks, so that path is not tried).
    told, tried = _permitted_in_child("setpriv", "--bounding-set", "-sys_nice", "--inh-caps", "-sys_nice")
    assert told == "False" and "refused" in tried


class _Recorder:
    """Stands in for the command publisher: keeps each payload and when it was put (monotonic ns)."""

    def __init__(self) -> None:
        self.puts: list[tuple[int, bytes]] = []

    def put(self, payload: bytes, attachment: bytes | None = None) -> None:
        self.puts.append((time.monotonic_ns(), payload))


def _feed(joints: LatestPayload, wrench: LatestPayload, rate_hz: float, seconds: float, fed: list[tuple[int, int]],
          stop: threading.Event) -> None:
    """Joint states at ``rate_hz`` stamped on the wall clock, as a robot publishes them; ``fed`` gets
    (stamp ns, arrival ns) of each."""
    period = 1.0 / rate_hz
    t0 = time.monotonic()
    k = 0
    while not stop.is_set() and time.monotonic() - t0 < seconds:
        k += 1
        wake = t0 + k * period
        time.sleep(max(0.0, wake - time.monotonic()))
        stamp = time.time_ns()
        wrench.put(wrench_payload([0.0] * 6))
        payload = JointStateCdr(Stamp.from_ns(stamp), "base", list(ARM_JOINTS), [0.0, -1.18, 0.0, 2.18, 0.0, 0.57, 3.3],
                                [0.0] * 7, []).encode()
        joints.put(payload)
        fed.append((stamp, joints.t_ns))


def test_on_joint_states_each_tick_computes_on_the_sample_one_period_after_the_last_and_its_command_says_so() -> None:
    loop = ControllerLoop(LoopConfig(ts_s=0.02))
    joints, wrench, cmd = LatestPayload(), LatestPayload(), _Recorder()
    stop = threading.Event()
    fed: list[tuple[int, int]] = []
    feeder = threading.Thread(target=_feed, args=(joints, wrench, 100.0, 2.0, fed, stop))
    feeder.start()
    status = StatusPublisher(_Recorder(), inline=True)
    runner = threading.Thread(target=loop.run_ticks, args=(joints, wrench, cmd, status, stop))
    runner.start()
    feeder.join(timeout=10)
    stop.set()
    with joints.lock:
        joints.arrived.notify_all()
    runner.join(timeout=10)
    assert not runner.is_alive()
    arrival = dict(fed)
    reader = JointStateReader(ARM_JOINTS, with_position=False)
    stamps = [reader.read_stamped(p)[0] for _, p in cmd.puts]
    assert len(cmd.puts) >= 60  # 2 s at 50 Hz, less the start (the law's first ticks and compile)
    on_sample = [s for s in stamps if s in arrival]
    assert len(on_sample) >= 0.9 * len(stamps)  # the command carries its sample's stamp
    for (put_ns, _), s in zip(cmd.puts, stamps):
        if s in arrival:
            assert put_ns >= arrival[s]  # computed on a sample that had come
    gaps = np.diff(on_sample) / 1e6
    assert np.median(gaps) == pytest.approx(20.0, abs=1.0)  # every second sample of a 100 Hz stream
    assert loop.schedule.sample_timeouts <= 3


def _run_into_silence(feed_s: float, run_s: float) -> tuple[ControllerLoop, _Recorder]:
    """A loop ticking on joint states for ``run_s`` s, of which only the first ``feed_s`` s came (then
    silence); the loop, and the commands it put."""
    loop = ControllerLoop(LoopConfig(ts_s=0.02))
    joints, wrench, cmd = LatestPayload(), LatestPayload(), _Recorder()
    stop = threading.Event()
    _feed(joints, wrench, 100.0, feed_s, [], stop)
    status = StatusPublisher(_Recorder(), inline=True)
    runner = threading.Thread(target=loop.run_ticks, args=(joints, wrench, cmd, status, stop))
    runner.start()
    time.sleep(run_s)
    stop.set()
    runner.join(timeout=10)
    return loop, cmd


def test_on_joint_states_the_loop_still_ticks_at_its_period_when_they_stop_coming() -> None:
    loop, _ = _run_into_silence(0.1, 1.0)  # a few, then silence
    assert loop.schedule.sample_timeouts >= 20  # ≈ 50 in 1 s, fewer on a loaded machine
    assert loop.counts.ticks >= loop.schedule.sample_timeouts  # each timed-out tick still ran (the law sees stale inputs)


def test_once_stopped_the_loop_puts_the_ramp_s_zero_and_then_no_command_so_the_robot_s_timeout_holds_the_arm() -> None:
    loop, cmd = _run_into_silence(0.3, 1.5)  # a stale_joint_state stop 0.2 s after the last sample
    assert loop.core.phase is Phase.STOPPED and loop.core.stop_reason.code == "stale_joint_state"
    reader = JointStateReader(ARM_JOINTS, with_position=False)
    velocities = [reader.read_stamped(p)[2] for _, p in cmd.puts]
    assert velocities and not any(velocities[-1])  # the last command put is a zero
    assert loop.withheld >= 20  # ≈ 1.3 s of ticks after the stop, fewer on a loaded machine
    assert len(cmd.puts) + loop.withheld == loop.counts.ticks  # every other tick put its command
