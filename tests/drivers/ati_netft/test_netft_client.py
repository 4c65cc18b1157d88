"""The asyncio RDT client against the emulated Net F/T and against crafted streams, on loopback.

Every test here runs in both receive modes (the ``receive_mode`` fixture): with the receive thread and
with the event loop's reader. What only the thread mode has is in test_netft_receive_thread.py.
"""

from __future__ import annotations

import asyncio
import gc
import time

import numpy as np
import pytest

from drivers.ati_netft import rdt
from drivers.ati_netft.calibration import Calibration
from contract.errors import ConfigError
from drivers.ati_netft.client import NetFTClient, ReceiveSettings, StreamSettings
from drivers.ati_netft.errors import NetFTConfigError, NetFTError, NetFTTimeout
from drivers.ati_netft.status import Severity, severity
from sim_backend.devices.netft import EmulatedNetFT, NetFTEmulatorConfig, constant
from tests.support.waiting import until

CAL = Calibration(1_000_000, 1_000_000)
WRENCH = (1.0, -2.0, 3.0, 0.1, -0.2, 0.3)


class FakeSensor(asyncio.DatagramProtocol):
    """A scripted sensor: records the requests and sends the datagrams a test crafts. It answers each
    START with one record numbered ``first_sequence`` (1, as the box does)."""

    def __init__(self) -> None:
        self.first_sequence = 1
        self.requests: list[rdt.Request] = []
        self.client: tuple | None = None
        self.transport: asyncio.DatagramTransport | None = None

    def connection_made(self, transport) -> None:
        self.transport = transport

    def datagram_received(self, data: bytes, addr: tuple) -> None:
        self.requests.append(rdt.decode_request(data))
        self.client = addr
        if self.requests[-1].command in rdt.STREAMING_COMMANDS:
            self.send(rdt.encode_record(self.first_sequence, 0, 0, (0,) * 6))  # answer START like the box

    def send(self, data: bytes) -> None:
        self.transport.sendto(data, self.client)

    def records(self, *seqs: int) -> None:
        for s in seqs:
            self.send(rdt.encode_record(s, s, 0, (1, 2, 3, 4, 5, 6)))


@pytest.fixture(autouse=True, params=[True, False], ids=["thread", "event_loop"])
def receive_mode(request: pytest.FixtureRequest, monkeypatch: pytest.MonkeyPatch) -> bool:
    """The client's default ``reception`` (its ``receive_thread``), patched for the test: each test reads
    as it did and proves its behaviour in both modes."""
    monkeypatch.setitem(NetFTClient.__init__.__kwdefaults__, "reception", ReceiveSettings(receive_thread=request.param))
    return request.param


def scripted_client(port: int, **kw) -> NetFTClient:
    """A client for a FakeSensor, which only sends what the test crafts: no stale restarts."""
    return NetFTClient("127.0.0.1", port, calibration=CAL,
                       stream=StreamSettings(auto_restart=False, stale_timeout_s=10.0), **kw)


async def fake_sensor(first_sequence: int = 1) -> tuple[FakeSensor, int]:
    loop = asyncio.get_running_loop()
    transport, proto = await loop.create_datagram_endpoint(FakeSensor, local_addr=("127.0.0.1", 0))
    proto.first_sequence = first_sequence
    return proto, transport.get_extra_info("sockname")[1]


@pytest.mark.parametrize(("rate", "buffered", "per"), [(1000, False, 1), (7000, False, 1), (7000, True, 10)])
def test_streams_from_the_emulator_without_loss(rate: int, buffered: bool, per: int) -> None:
    # The suite's own heap (every earlier test's objects, and Numba's compiler state on a fresh clone)
    # is frozen out of the collector, as the daemon freezes its start-up heap: otherwise one full
    # collection of it stalls this loop, which the emulator shares, for ≈ 0.35 s (seen on a clean
    # clone), past the client's 250 ms stale timeout.
    gc.collect()
    gc.freeze()
    try:
        _stream_from_the_emulator(rate, buffered, per)
    finally:
        gc.unfreeze()


def _stream_from_the_emulator(rate: int, buffered: bool, per: int) -> None:
    async def run() -> None:
        cfg = NetFTEmulatorConfig(port=0, http_port=None, rate_hz=rate, records_per_datagram=per)
        async with EmulatedNetFT(cfg, constant(WRENCH)) as box:
            got = []
            async with NetFTClient("127.0.0.1", box.port, calibration=CAL, stream=StreamSettings(buffered=buffered),
                                   on_sample=got.append) as ft:
                await asyncio.sleep(3.0)
                stats = ft.stats
                box.pause(1.0)  # quiesce, then compare what was sent with what arrived
                await asyncio.sleep(0.05)
                good, sent = stats.good, box.records_sent
            assert good == sent  # every record the box sent arrived and was accepted
            assert good >= 0.8 * 3.0 * rate  # and the box kept its rate (both share this loop)
            assert (stats.lost, stats.out_of_order, stats.duplicate, stats.bad_datagrams) == (0, 0, 0, 0)
            assert got[-1].wrench == pytest.approx(WRENCH, abs=1e-6)
            seq = np.array([s.rdt_sequence for s in got])
            # compared as arrays: pytest's diff of two 20 000-item lists takes minutes to print
            breaks = np.flatnonzero(np.diff(seq) != 1)
            assert seq[0] == 1 and breaks.size == 0, f"sequence breaks after records {breaks[:5].tolist()} of {seq.size}"
            if buffered:
                assert box.datagrams_sent * per == box.records_sent

    asyncio.run(run())


def test_gaps_duplicates_and_reordering_are_counted_and_only_fresh_records_delivered() -> None:
    async def run() -> None:
        sensor, port = await fake_sensor()
        got = []
        async with scripted_client(port, on_sample=got.append) as ft:
            sensor.records(2, 3, 5, 5, 4, 6)  # 1 came with the START
            await until(lambda: ft.stats.good >= 5)
            await asyncio.sleep(0.05)
            assert [s.rdt_sequence for s in got] == [1, 2, 3, 5, 6]
            assert (ft.stats.lost, ft.stats.duplicate, ft.stats.out_of_order) == (1, 1, 1)

    asyncio.run(run())


def test_sequence_wrap_from_2_32_minus_2_is_not_a_loss() -> None:
    async def run() -> None:
        sensor, port = await fake_sensor(first_sequence=0xFFFFFFFD)  # as if the stream had run that long
        async with scripted_client(port) as ft:
            sensor.records(0xFFFFFFFE, 0xFFFFFFFF, 0, 1, 2)
            await until(lambda: ft.stats.good >= 6)
            assert (ft.stats.lost, ft.stats.out_of_order, ft.stats.sequence_restarts) == (0, 0, 0)
            assert ft.latest.rdt_sequence == 2

    asyncio.run(run())


def test_wrap_with_a_gap_counts_exactly_the_missing_records() -> None:
    async def run() -> None:
        sensor, port = await fake_sensor(first_sequence=0xFFFFFFFD)  # as if the stream had run that long
        async with scripted_client(port) as ft:
            sensor.records(0xFFFFFFFE, 2)
            await until(lambda: ft.stats.good >= 3)
            assert ft.stats.lost == 3  # 0xFFFFFFFF, 0 and 1
            assert ft.stats.out_of_order == 0

    asyncio.run(run())


def test_a_new_start_and_a_box_side_restart_reset_the_sequence_tracking() -> None:
    async def run() -> None:
        sensor, port = await fake_sensor()
        restarting = StreamSettings(stale_timeout_s=0.5)  # the watchdog's restart, once the box falls silent
        async with NetFTClient("127.0.0.1", port, calibration=CAL, stream=restarting) as ft:
            sensor.records(*range(2, 101))
            await until(lambda: ft.stats.good >= 100)
            await until(lambda: ft.stats.restarts == 1 and ft.stats.good == 101, 3.0,
                        "our own restart: START again, the box answers from 1")
            sensor.records(2, 3)
            await until(lambda: ft.stats.good >= 103)
            sensor.records(1, 2)  # the box restarted its stream by itself
            await until(lambda: ft.stats.good >= 105)
            assert (ft.stats.out_of_order, ft.stats.lost, ft.stats.sequence_restarts) == (0, 0, 1)

    asyncio.run(run())


def test_one_corrupted_sequence_number_does_not_make_every_later_record_look_old() -> None:
    async def run() -> None:
        sensor, port = await fake_sensor()
        got = []
        async with scripted_client(port, on_sample=got.append) as ft:
            sensor.records(2, 3, 3 | 1 << 25, 4, 5)  # a flipped bit 25 in record 4's predecessor
            sensor.records(6, 7 | 1 << 30, 8)  # and one far backwards once the tracking followed it
            await until(lambda: ft.stats.good >= 9)
            await asyncio.sleep(0.05)
            assert [s.rdt_sequence & 0xFFFF for s in got] == [1, 2, 3, 3, 4, 5, 6, 7, 8]
            assert (ft.stats.out_of_order, ft.stats.lost, ft.stats.sequence_restarts) == (0, 0, 4)

    asyncio.run(run())


def test_bad_datagrams_are_counted_and_never_stop_the_client() -> None:
    async def run() -> None:
        sensor, port = await fake_sensor()
        async with scripted_client(port) as ft:
            good = rdt.encode_record(2, 0, 0, (0,) * 6)
            for bad in (good[:35], good + b"\x00", b"garbage!", good * 41, b"\xff" * 100):
                sensor.send(bad)
            sensor.records(3)
            await until(lambda: ft.stats.good >= 2 and ft.stats.bad_datagrams >= 5)
            assert ft.stats.bad_datagrams == 5 and ft.latest.rdt_sequence == 3
            assert "multiple of 36" in ft.stats.last_error or "at most 40" in ft.stats.last_error

    asyncio.run(run())


def test_start_is_retried_then_refused_with_a_clear_error() -> None:
    async def run() -> None:
        loop = asyncio.get_running_loop()
        silent, _ = await loop.create_datagram_endpoint(asyncio.DatagramProtocol, local_addr=("127.0.0.1", 0))
        port = silent.get_extra_info("sockname")[1]
        client = NetFTClient("127.0.0.1", port, calibration=CAL,
                             stream=StreamSettings(start_retries=3, start_timeout_s=0.05))
        with pytest.raises(NetFTTimeout, match="after 3 START"):
            await client.start()
        silent.close()

    asyncio.run(run())


def test_stale_link_is_detected_and_restarted_and_the_outage_counted_with_its_length() -> None:
    async def run() -> None:
        async with EmulatedNetFT(NetFTEmulatorConfig(port=0, http_port=None, rate_hz=1000)) as box:
            async with NetFTClient("127.0.0.1", box.port, calibration=CAL, stream=StreamSettings(stale_timeout_s=0.1)) as ft:
                await until(lambda: ft.stats.good > 50)
                box.pause(0.5)
                await until(lambda: ft.stale, 2.0)
                await until(lambda: not ft.stale and ft.stats.restarts >= 1, 3.0)
                assert ft.stats.takeovers == 0  # it took several STARTs: the link was down, not stolen
                assert ft.stats.outages == 1 and 0.45 <= ft.stats.outage_s <= 1.5
                good = ft.stats.good
                await until(lambda: ft.stats.good > good + 50)

    asyncio.run(run())


def test_a_second_client_taking_the_stream_is_reported() -> None:
    async def run() -> None:
        async with EmulatedNetFT(NetFTEmulatorConfig(port=0, http_port=None, rate_hz=1000)) as box:
            async with NetFTClient("127.0.0.1", box.port, calibration=CAL, stream=StreamSettings(stale_timeout_s=0.1)) as first:
                await until(lambda: first.stats.good > 20)
                thief = NetFTClient("127.0.0.1", box.port, calibration=CAL, stream=StreamSettings(auto_restart=False))
                await thief.start()
                await until(lambda: first.stats.takeovers >= 1, 3.0)
                await thief.stop()
                assert box.takeovers >= 2  # the thief took it, then the first client took it back

    asyncio.run(run())


def test_hardware_bias_and_software_tare_zero_the_reading() -> None:
    async def run() -> None:
        async with EmulatedNetFT(NetFTEmulatorConfig(port=0, http_port=None), constant(WRENCH)) as box:
            async with NetFTClient("127.0.0.1", box.port, calibration=CAL) as ft:
                offset = await ft.tare(50)
                assert offset == pytest.approx(WRENCH, abs=1e-6)
                await until(lambda: max(abs(x) for x in ft.latest.wrench) < 1e-6)
                await ft.bias()  # now the box zeroes itself, and the software tare is cleared
                await until(lambda: box.bias_counts != [0] * 6)
                await asyncio.sleep(0.05)
                assert ft.latest.wrench == pytest.approx((0.0,) * 6, abs=1e-6)

    asyncio.run(run())


def test_latched_monitor_condition_is_counted_and_cleared_on_request() -> None:
    async def run() -> None:
        async with EmulatedNetFT(NetFTEmulatorConfig(port=0, http_port=None)) as box:
            async with NetFTClient("127.0.0.1", box.port, calibration=CAL) as ft:
                box.trip_monitor_condition()
                await until(lambda: ft.latest.status == 0x80010000)
                assert severity(ft.latest.status) is Severity.WARNING and ft.stats.error_status > 0
                await ft.reset_latch()
                await until(lambda: ft.latest.status == 0)

    asyncio.run(run())


def test_a_start_cancelled_before_the_first_record_still_stops_the_box() -> None:
    """START has reached the box, its first record is a second away (1 Hz), and the task starting the
    client is cancelled: the box is told to stop, not left streaming to a closed socket."""
    async def run() -> None:
        async with EmulatedNetFT(NetFTEmulatorConfig(port=0, http_port=None, rate_hz=1)) as box:
            ft = NetFTClient("127.0.0.1", box.port, calibration=CAL)
            starting = asyncio.create_task(ft.start())
            await until(lambda: box.streaming, 2.0)
            starting.cancel()
            with pytest.raises(asyncio.CancelledError):
                await starting
            await until(lambda: not box.streaming, 0.5)  # before the first record could have come
            assert box.records_sent == 0

    asyncio.run(run())


def test_stop_is_sent_on_shutdown_and_on_cancellation() -> None:
    async def run() -> None:
        async with EmulatedNetFT(NetFTEmulatorConfig(port=0, http_port=None)) as box:
            async with NetFTClient("127.0.0.1", box.port, calibration=CAL):
                await until(lambda: box.records_sent > 10)
            await until(lambda: not box.streaming, 1.0)

            async def consumer() -> None:
                async with NetFTClient("127.0.0.1", box.port, calibration=CAL) as ft:
                    async for _ in ft.samples():
                        pass

            task = asyncio.create_task(consumer())
            await until(lambda: box.streaming)
            task.cancel()
            with pytest.raises(asyncio.CancelledError):
                await task
            await until(lambda: not box.streaming, 1.0)

    asyncio.run(run())


def test_async_iterator_yields_every_sample_in_order() -> None:
    async def run() -> None:
        async with EmulatedNetFT(NetFTEmulatorConfig(port=0, http_port=None, rate_hz=2000)) as box:
            async with NetFTClient("127.0.0.1", box.port, calibration=CAL) as ft:
                seqs = []
                async for s in ft.samples():
                    seqs.append(s.rdt_sequence)
                    if len(seqs) == 500:
                        break
                assert seqs == list(range(seqs[0], seqs[0] + 500))

    asyncio.run(run())


def test_emulator_honours_a_finite_sample_count_and_survives_garbage() -> None:
    async def run() -> None:
        async with EmulatedNetFT(NetFTEmulatorConfig(port=0, http_port=None, rate_hz=2000)) as box:
            sensor_addr = ("127.0.0.1", box.port)
            loop = asyncio.get_running_loop()
            received: list[bytes] = []

            class Sink(asyncio.DatagramProtocol):
                def datagram_received(self, data, addr):
                    received.append(data)

            transport, _ = await loop.create_datagram_endpoint(Sink, remote_addr=sensor_addr)
            transport.sendto(b"nonsense")
            transport.sendto(rdt.encode_request(rdt.Command.START_REALTIME, 25))
            await until(lambda: len(received) >= 25)
            await asyncio.sleep(0.05)
            assert [rdt.decode_record(d).rdt_sequence for d in received] == list(range(1, 26))
            assert box.bad_requests == 1 and not box.streaming
            transport.close()

    asyncio.run(run())


def test_a_box_set_to_lbf_and_lbf_in_reads_back_in_newtons_through_its_own_calibration() -> None:
    from drivers.ati_netft.calibration import fetch_calibration

    async def run() -> None:
        cfg = NetFTEmulatorConfig(port=0, http_port=0, force_unit="lbf", torque_unit="lbf-in",
                                  counts_per_force=1000, counts_per_torque=1000)
        async with EmulatedNetFT(cfg, constant(WRENCH)) as box:
            cal = await asyncio.to_thread(fetch_calibration, "127.0.0.1", box.http_port)
            async with NetFTClient("127.0.0.1", box.port, calibration=cal) as ft:
                await until(lambda: ft.stats.good > 5)
                # 1/1000 lbf and 1/1000 lbf·in per count: the rounding of counts bounds the error.
                assert ft.latest.wrench == pytest.approx(WRENCH, abs=5e-3)

    asyncio.run(run())


def test_scripted_wrench_source_interpolates_and_holds_its_ends() -> None:
    from sim_backend.devices.netft import scripted

    src = scripted([(0.0, [0.0] * 6), (1.0, [10.0, 0, 0, 0, 0, 1.0])])
    assert src(-1.0)[0] == 0.0 and src(0.5)[0] == pytest.approx(5.0) and src(0.5)[5] == pytest.approx(0.5)
    assert src(3.0)[0] == 10.0
    with pytest.raises(ValueError, match="at least one"):
        scripted([])


def test_a_failing_callback_is_counted_and_does_not_cost_records() -> None:
    async def run() -> None:
        def broken(sample) -> None:
            raise RuntimeError("consumer bug")

        async with EmulatedNetFT(NetFTEmulatorConfig(port=0, http_port=None)) as box:
            async with NetFTClient("127.0.0.1", box.port, calibration=CAL, on_sample=broken) as ft:
                await until(lambda: ft.stats.good > 20)
                assert ft.stats.callback_errors == ft.stats.good and ft.stats.lost == 0

    asyncio.run(run())


def test_a_backlog_longer_than_one_wakeup_reads_is_delivered_whole_and_in_order() -> None:
    from drivers.ati_netft.receive import MAX_READS_PER_WAKEUP

    async def run() -> None:
        sensor, port = await fake_sensor()
        got = []
        async with scripted_client(port, on_sample=got.append) as ft:
            n = 3 * MAX_READS_PER_WAKEUP + 5
            sensor.records(*range(2, n + 2))  # sent before the client's loop gets a turn: queued in its socket
            await until(lambda: ft.stats.good >= n + 1)
            await asyncio.sleep(0.05)
            assert [s.rdt_sequence for s in got] == list(range(1, n + 2))
            assert (ft.stats.lost, ft.stats.duplicate, ft.stats.out_of_order, ft.stats.bad_datagrams) == (0, 0, 0, 0)

    asyncio.run(run())


def test_a_datagram_longer_than_the_box_sends_is_counted_with_its_real_length() -> None:
    async def run() -> None:
        sensor, port = await fake_sensor()
        async with scripted_client(port) as ft:
            record = rdt.encode_record(2, 0, 0, (0,) * 6)
            sensor.send(record * 100)  # 3600 bytes, a multiple of 36
            await until(lambda: ft.stats.bad_datagrams >= 1)
            assert "at most 40 records, got 100" in ft.stats.last_error
            sensor.send(b"\x00" * 5000)
            await until(lambda: ft.stats.bad_datagrams >= 2)
            assert "got 5000 bytes" in ft.stats.last_error
            sensor.records(2)
            await until(lambda: ft.stats.good >= 2)
            assert ft.latest.rdt_sequence == 2

    asyncio.run(run())


def test_a_refused_port_is_reported_as_a_socket_error_and_start_still_times_out() -> None:
    import socket

    async def run() -> None:
        probe = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
        probe.close()  # nothing listens there now: loopback answers START with ICMP port unreachable
        client = NetFTClient("127.0.0.1", port, calibration=CAL,
                             stream=StreamSettings(start_retries=3, start_timeout_s=0.05))
        with pytest.raises(NetFTTimeout, match="after 3 START"):
            await client.start()
        assert client.stats.last_error.startswith("socket error:")
        assert client.stats.starts == 3

    asyncio.run(run())


def test_a_drained_socket_delivers_every_record_with_its_kernel_arrival_time_then_the_batch(receive_mode: bool) -> None:
    """With ``reception.drain_period_s`` the client reads on a timer, not per datagram; each sample still
    carries when it arrived (the kernel's stamp), not when the drain read it."""
    async def run() -> None:
        sensor, port = await fake_sensor()
        got: list[tuple[int, int]] = []
        batches: list[int] = []
        sent_ns: dict[int, int] = {}
        ft = scripted_client(port, reception=ReceiveSettings(receive_thread=receive_mode, drain_period_s=0.05),
                             on_sample=lambda s: got.append((s.rdt_sequence, s.t_ns)),
                             on_batch=lambda: batches.append(len(got)))
        async with ft:
            await until(lambda: got, 2.0, "the first record")
            for seq in range(2, 8):
                sent_ns[seq] = time.monotonic_ns()
                sensor.records(seq)
                await asyncio.sleep(0.012)
            await until(lambda: len(got) == 7, 2.0, "all records")
        assert [s for s, _ in got] == list(range(1, 8)) and ft.stats.lost == 0
        for seq, t_ns in got[1:]:  # the kernel's stamp: within 2 ms of the send, never the drain's time
            assert 0 <= t_ns - sent_ns[seq] < 2_000_000, (seq, (t_ns - sent_ns[seq]) * 1e-6)
        # 6 records sent 12 ms apart over 72 ms: they arrive in 2 or 3 drains, each followed by its batch call
        assert 2 <= len(batches) <= 4 and batches[-1] == 7 and batches == sorted(batches)

    asyncio.run(run())


@pytest.mark.parametrize(("settings", "field"), [
    (dict(reception=ReceiveSettings(drain_period_s=0.5)), "reception.drain_period_s"),
    (dict(reception=ReceiveSettings(drain_period_s=-0.001)), "reception.drain_period_s"),
    (dict(reception=ReceiveSettings(queue_size=0)), "reception.queue_size"),
    (dict(stream=StreamSettings(start_retries=0)), "stream.start_retries"),
    (dict(stream=StreamSettings(start_timeout_s=0.0)), "stream.start_timeout_s"),
    (dict(stream=StreamSettings(stale_timeout_s=float("nan"))), "stream.stale_timeout_s"),
], ids=["drain_too_long", "drain_negative", "empty_queue", "no_start", "no_start_wait", "nan_stale"])
def test_a_setting_out_of_range_is_refused_naming_its_field(settings: dict, field: str) -> None:
    with pytest.raises(NetFTConfigError) as caught:
        NetFTClient("127.0.0.1", 49152, calibration=CAL, **settings)
    assert caught.value.field == field and field in str(caught.value)
    assert isinstance(caught.value, NetFTError) and isinstance(caught.value, ConfigError)
