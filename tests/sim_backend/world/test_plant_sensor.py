"""The Net F/T as it is: noise at the Gamma's resolution, a wandering bias, saturation with the status
word's bits, and RDT records evenly spaced in real-time mode (batched in buffered mode)."""

from __future__ import annotations

import asyncio
import socket
import time
from dataclasses import replace

import numpy as np
import pytest

from drivers.ati_netft import rdt
from drivers.ati_netft.status import NetFTStatus
from sim_backend.devices.netft import EmulatedNetFT, NetFTEmulatorConfig, constant
from sim_backend.world.hand import OperatorConfig
from sim_backend.world.physics import SawyerWorld, WorldConfig

SATURATED = int(NetFTStatus.SATURATION_OR_AD_ERROR | NetFTStatus.ERROR_SUMMARY)


def make(**sensor) -> SawyerWorld:
    cfg = replace(WorldConfig(), operator=OperatorConfig.ideal())
    return SawyerWorld(replace(cfg, sensor=replace(cfg.sensor, **sensor)))


def test_sensor_noise_is_the_gamma_resolution_per_axis() -> None:
    w = make(force_drift_n_10min=0.0, torque_drift_nm_10min=0.0, cutoff_hz=0.0)
    try:
        samples = []
        for _ in range(3000):
            w.step()
            samples.append(w.wrench - w.ft_sensor.filtered)  # what the electronics add to the load
        sigma = np.std(np.asarray(samples), axis=0)
        expected = np.array([*w.config.sensor.force_noise_n, *w.config.sensor.torque_noise_nm])
        assert sigma == pytest.approx(expected, rel=0.1)
    finally:
        w.close()


def test_the_bias_drift_is_a_random_walk_with_the_configured_ten_minute_spread() -> None:
    w = make(force_drift_n_10min=0.3, torque_drift_nm_10min=0.02)
    try:
        drift = []
        for _ in range(5000):
            w.step()
            drift.append(w.sensor_drift.copy())
        steps = np.diff(np.asarray(drift), axis=0)
        spread_10min = np.std(steps, axis=0) * np.sqrt(600.0 / w.dt)
        assert spread_10min == pytest.approx([0.3] * 3 + [0.02] * 3, rel=0.05)
        assert np.all(np.abs(np.mean(steps, axis=0)) < 0.1 * np.std(steps, axis=0))
    finally:
        w.close()


def test_a_load_past_the_calibrated_range_is_clipped_and_sets_the_saturation_bits() -> None:
    w = make(force_range_n=(3.0, 3.0, 3.0), force_drift_n_10min=0.0)
    try:
        for _ in range(50):
            w.step()
        assert w.sensor_status == 0
        w.hand.grasped = True
        w.hand.target = w.handle_position + np.array([0.0, 0.03, 0.0])  # 9 N at 300 N/m
        seen = 0
        for _ in range(200):
            w.step()
            seen |= w.sensor_status
            assert np.all(np.abs(w.wrench[:3]) < 3.0 + 0.2)
        assert seen == SATURATED
        w.hand.grasped = False
        for _ in range(200):
            w.step()
        assert w.sensor_status == 0
    finally:
        w.close()


def _receive(box: EmulatedNetFT, seconds: float) -> tuple[list[float], list[bytes]]:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    s.settimeout(1.0)
    s.sendto(rdt.encode_request(rdt.Command.START_REALTIME if box.config.records_per_datagram == 1
                                else rdt.Command.START_BUFFERED), ("127.0.0.1", box.port))
    times, data = [], []
    end = time.monotonic() + seconds
    try:
        while time.monotonic() < end:
            data.append(s.recv(2048))
            times.append(time.monotonic())
        s.sendto(rdt.encode_request(rdt.Command.STOP), ("127.0.0.1", box.port))
    finally:
        s.close()
    return times, data


def test_real_time_records_leave_evenly_spaced_and_carry_the_transducers_status() -> None:
    """At 2 kHz, the old millisecond loop sends two records back to back every millisecond; the paced
    sender one every 0.5 ms. Compared in the same run, as this shared machine's load moves both."""
    async def main(paced: bool):
        box = EmulatedNetFT(NetFTEmulatorConfig(port=0, http_port=None, rate_hz=2000, paced=paced),
                            constant((1, 2, 3, 0, 0, 0)), status_source=lambda: SATURATED)
        async with box:
            return await asyncio.to_thread(_receive, box, 1.0)

    bursts = {}
    for paced in (True, False):
        times, data = asyncio.run(main(paced))
        gaps = np.diff(times[50:])
        assert len(times) == pytest.approx(2000, rel=0.05)
        bursts[paced] = float(np.mean(gaps < 0.25 / 2000))
        if paced:
            assert np.median(gaps) == pytest.approx(1 / 2000, rel=0.2)
            assert {rdt.decode_record(d).status for d in data} == {SATURATED}
    assert bursts[False] > 0.3
    assert bursts[True] < 0.5 * bursts[False]


def test_buffered_mode_still_batches_records_per_datagram() -> None:
    async def main():
        box = EmulatedNetFT(NetFTEmulatorConfig(port=0, http_port=None, rate_hz=1000, records_per_datagram=10))
        async with box:
            return await asyncio.to_thread(_receive, box, 0.5)

    times, data = asyncio.run(main())
    assert {len(d) for d in data} == {10 * rdt.RECORD_SIZE}
    assert len(data) == pytest.approx(50, rel=0.2)
