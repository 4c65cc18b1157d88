"""What only the client's receive-thread mode has, on loopback: the callbacks on the receive thread,
no per-record hand-off to the event loop, a bounded stop, errors counted on the thread.

The behaviours both modes share (no loss at 1 and 7 kHz, stale restarts, takeovers, bias and tare,
``samples()``, bad datagrams, the drain) run in both modes in test_netft_client.py.
"""

from __future__ import annotations

import asyncio
import gc
import socket
import threading

import numpy as np
import pytest

from drivers.ati_netft import rdt
from drivers.ati_netft.calibration import Calibration
from drivers.ati_netft.client import NetFTClient, ReceiveSettings, StreamSettings
from drivers.ati_netft.errors import NetFTTimeout
from drivers.ati_netft.receive_thread import JOIN_TIMEOUT_S
from sim_backend.devices.netft import EmulatedNetFT, NetFTEmulatorConfig, constant
from tests.drivers.ati_netft.test_netft_client import WRENCH, fake_sensor
from tests.support.waiting import until

CAL = Calibration(1_000_000, 1_000_000)


def thread_client(port: int, *, drain_period_s: float = 0.0, on_sample=None, on_batch=None, **stream) -> NetFTClient:
    """A client in receive-thread mode, ``stream`` its :class:`StreamSettings` fields."""
    return NetFTClient("127.0.0.1", port, calibration=CAL, stream=StreamSettings(**stream),
                       reception=ReceiveSettings(receive_thread=True, drain_period_s=drain_period_s),
                       on_sample=on_sample, on_batch=on_batch)


def count_threadsafe_calls(loop: asyncio.AbstractEventLoop) -> dict[int, int]:
    """Counts ``loop.call_soon_threadsafe`` calls per calling thread (``threading.get_ident()``)."""
    calls: dict[int, int] = {}
    original = loop.call_soon_threadsafe

    def counting(callback, *args, **kw):
        ident = threading.get_ident()
        calls[ident] = calls.get(ident, 0) + 1
        return original(callback, *args, **kw)

    loop.call_soon_threadsafe = counting  # type: ignore[method-assign]
    return calls


@pytest.mark.parametrize("rate", [1000, 7000])
def test_the_thread_receives_every_record_in_order_and_counts_them(rate: int) -> None:
    gc.collect()
    gc.freeze()  # as in test_netft_client: a full collection of the suite's heap would stall the emulator
    try:
        async def run() -> None:
            cfg = NetFTEmulatorConfig(port=0, http_port=None, rate_hz=rate)
            async with EmulatedNetFT(cfg, constant(WRENCH)) as box:
                seqs: list[int] = []
                async with thread_client(box.port, on_sample=lambda s: seqs.append(s.rdt_sequence)) as ft:
                    await asyncio.sleep(2.0)
                    box.pause(1.0)  # quiesce, then compare what was sent with what arrived
                    await asyncio.sleep(0.05)
                    good, sent = ft.stats.good, box.records_sent
                stats = ft.stats
                assert good == sent and good >= 0.8 * 2.0 * rate
                assert (stats.lost, stats.out_of_order, stats.duplicate, stats.bad_datagrams) == (0, 0, 0, 0)
                seq = np.array(seqs)
                breaks = np.flatnonzero(np.diff(seq) != 1)
                assert seq[0] == 1 and breaks.size == 0, f"breaks after records {breaks[:5].tolist()} of {seq.size}"
                assert ft.latest.wrench == pytest.approx(WRENCH, abs=1e-6)

        asyncio.run(run())
    finally:
        gc.unfreeze()


def test_on_sample_and_on_batch_run_on_the_receive_thread_not_the_event_loop() -> None:
    async def run() -> None:
        loop_thread = threading.get_ident()
        async with EmulatedNetFT(NetFTEmulatorConfig(port=0, http_port=None)) as box:
            seen: set[int] = set()
            async with thread_client(box.port, on_sample=lambda s: seen.add(threading.get_ident())) as ft:
                await until(lambda: ft.stats.good > 20, 3.0, "20 records")
                assert seen == {ft.receive_thread_ident} and loop_thread not in seen
            batches: set[int] = set()
            drained = thread_client(box.port, drain_period_s=0.005, on_sample=lambda s: seen.add(threading.get_ident()),
                                    on_batch=lambda: batches.add(threading.get_ident()))
            seen.clear()
            async with drained:
                await until(lambda: drained.stats.good > 20 and batches, 3.0, "20 drained records")
                assert seen == batches == {drained.receive_thread_ident}
                assert loop_thread not in seen

    asyncio.run(run())


def test_without_an_iterator_nothing_is_handed_to_the_event_loop_and_with_one_it_is_coalesced() -> None:
    async def run() -> None:
        calls = count_threadsafe_calls(asyncio.get_running_loop())
        async with EmulatedNetFT(NetFTEmulatorConfig(port=0, http_port=None, rate_hz=2000)) as box:
            # A long stale timeout: no restart (whose first record is one call) inside the window.
            async with thread_client(box.port, on_sample=lambda s: None, stale_timeout_s=5.0) as ft:
                rx = ft.receive_thread_ident
                after_start = calls.get(rx, 0)
                assert 1 <= after_start <= ft.stats.starts  # the first record after a START: one call
                good = ft.stats.good
                await asyncio.sleep(0.5)
                assert ft.stats.good > good + 500
                assert calls.get(rx, 0) == after_start  # ~1000 records, and not one call for them
                good = ft.stats.good
                seqs = []
                async for s in ft.samples():
                    seqs.append(s.rdt_sequence)
                    if len(seqs) == 1000:
                        break
                assert seqs == list(range(seqs[0], seqs[0] + 1000))
                # with an iterator the samples do cross: one call a burst, at most one a record
                assert 1 <= calls[rx] - after_start <= ft.stats.good - good

    asyncio.run(run())


def test_tare_collects_on_the_thread_and_completes_on_the_loop() -> None:
    async def run() -> None:
        async with EmulatedNetFT(NetFTEmulatorConfig(port=0, http_port=None), constant(WRENCH)) as box:
            async with thread_client(box.port) as ft:
                offset = await asyncio.wait_for(ft.tare(200), 5.0)
                assert offset == pytest.approx(WRENCH, abs=1e-6)
                await until(lambda: max(abs(x) for x in ft.latest.wrench) < 1e-6, 2.0, "a tared reading")
                with pytest.raises(NetFTTimeout, match="tare needed 100000 samples"):
                    await ft.tare(100_000, timeout_s=0.1)  # the tap goes with the timeout; the stream goes on
                assert ft.tares_collecting == 0
                good = ft.stats.good
                await until(lambda: ft.stats.good > good + 20, 2.0, "records after the failed tare")

    asyncio.run(run())


def test_stop_ends_the_thread_and_sends_stop_while_streaming_and_while_idle() -> None:
    async def run() -> None:
        async with EmulatedNetFT(NetFTEmulatorConfig(port=0, http_port=None, rate_hz=7000)) as box:
            ft = thread_client(box.port)
            await ft.start()
            thread = ft.receiver
            await until(lambda: ft.stats.good > 100, 3.0, "records")
            await asyncio.wait_for(ft.stop(), JOIN_TIMEOUT_S + 1.0)
            assert not thread.running  # stop() waits for it up to JOIN_TIMEOUT_S
            await until(lambda: not box.streaming, 1.0, "the box to get the STOP")
            await ft.stop()  # twice is fine

        sensor, port = await fake_sensor()  # it answers the START with one record, then is silent
        idle = thread_client(port, auto_restart=False, stale_timeout_s=10.0)
        await idle.start()
        thread = idle.receiver
        await asyncio.sleep(0.05)  # the thread is blocked in recv now
        await asyncio.wait_for(idle.stop(), JOIN_TIMEOUT_S + 1.0)
        assert not thread.running
        await until(lambda: [r.command for r in sensor.requests[-2:]] == [rdt.Command.STOP] * 2, 1.0, "two STOPs")

    asyncio.run(run())


def test_cancelling_the_task_that_iterates_ends_the_thread_and_sends_stop() -> None:
    async def run() -> None:
        async with EmulatedNetFT(NetFTEmulatorConfig(port=0, http_port=None)) as box:
            client = thread_client(box.port)

            async def consumer() -> None:
                async with client as ft:
                    async for _ in ft.samples():
                        pass

            task = asyncio.create_task(consumer())
            await until(lambda: client.stats.good > 20, 3.0, "records")
            thread = client.receiver
            task.cancel()
            with pytest.raises(asyncio.CancelledError):
                await asyncio.wait_for(task, JOIN_TIMEOUT_S + 1.0)
            assert not thread.running
            await until(lambda: not box.streaming, 1.0, "the box to get the STOP")

    asyncio.run(run())


def test_garbage_wrong_lengths_and_multi_record_datagrams_are_handled_on_the_thread() -> None:
    async def run() -> None:
        sensor, port = await fake_sensor()
        got: list[int] = []
        async with thread_client(port, auto_restart=False, stale_timeout_s=10.0,
                                 on_sample=lambda s: got.append(s.rdt_sequence)) as ft:
            good = rdt.encode_record(2, 0, 0, (0,) * 6)
            # An empty datagram too: the thread must not take it for the shutdown that ends it.
            # (asyncio's transport drops empty sends, so it goes through a dup of the sensor's socket.)
            with socket.fromfd(sensor.transport.get_extra_info("socket").fileno(), socket.AF_INET,
                               socket.SOCK_DGRAM) as raw:
                raw.sendto(b"", sensor.client)
            for bad in (good[:35], good + b"\x00", b"garbage!", good * 41, b"\xff" * 5000):
                sensor.send(bad)
            sensor.send(rdt.encode_record(2, 0, 0, (0,) * 6) + rdt.encode_record(3, 0, 0, (0,) * 6))
            sensor.records(4)
            await until(lambda: ft.stats.good >= 4 and ft.stats.bad_datagrams >= 6, 3.0, "the records and the bad ones")
            assert ft.stats.bad_datagrams == 6 and got == [1, 2, 3, 4]
            assert ft.receiver.running

    asyncio.run(run())


def test_a_refused_port_is_a_counted_socket_error_on_the_thread_and_start_still_times_out() -> None:
    async def run() -> None:
        probe = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
        probe.close()  # nothing listens there: loopback answers each START with ICMP port unreachable
        client = thread_client(port, start_retries=3, start_timeout_s=0.05)
        with pytest.raises(NetFTTimeout, match="after 3 START"):
            await client.start()
        assert client.stats.last_error.startswith("socket error:")
        assert client.receiver.join(JOIN_TIMEOUT_S)  # a failed start leaves no thread behind

    asyncio.run(run())


def test_a_failing_callback_on_the_thread_is_counted_and_the_thread_goes_on() -> None:
    async def run() -> None:
        def broken(sample) -> None:
            raise RuntimeError("consumer bug")

        async with EmulatedNetFT(NetFTEmulatorConfig(port=0, http_port=None)) as box:
            async with thread_client(box.port, on_sample=broken) as ft:
                await until(lambda: ft.stats.good > 50, 3.0, "records")
                assert ft.receiver.running and ft.stats.lost == 0
                assert "consumer bug" in ft.stats.last_error
        assert ft.stats.callback_errors == ft.stats.good  # read once stopped: the thread is done

    asyncio.run(run())
