"""Fault injection: each fault does what it says, at the rate it says, and is counted."""

from __future__ import annotations

import asyncio
import time

import pytest

from sim_backend.devices.faults import FaultPlan, FaultSpecError, FaultyLink, LinkFaults, describe, parse_spec


def run_link(faults: LinkFaults, n: int = 20_000, seed: int = 1, payload: bytes = b"0123456789abcdef",
             settle_s: float = 0.0) -> tuple[FaultyLink, list[bytes]]:
    """Offer n numbered messages through a link inside an event loop and collect what comes out."""
    out: list[bytes] = []

    async def main() -> FaultyLink:
        link = FaultyLink("test", faults, seed=seed)
        for i in range(n):
            link.send(i.to_bytes(4, "big") + payload, out.append)
        await asyncio.sleep(settle_s)
        return link

    return asyncio.run(main()), out


def test_a_perfect_link_delivers_everything_at_once_in_order() -> None:
    link, out = run_link(LinkFaults(), n=1000)
    assert [int.from_bytes(m[:4], "big") for m in out] == list(range(1000))
    assert link.counters.delivered == link.counters.offered == 1000


def test_independent_loss_drops_the_asked_fraction_and_counts_each_drop() -> None:
    link, out = run_link(LinkFaults(loss=0.1))
    c = link.counters
    assert 0.09 < c.lost / c.offered < 0.11
    assert len(out) == c.offered - c.lost == c.delivered


def test_bursty_loss_has_the_asked_rate_and_mean_burst_length() -> None:
    link, out = run_link(LinkFaults(burst_loss=0.2, burst_len=8.0), n=50_000)
    got = {int.from_bytes(m[:4], "big") for m in out}
    lost = [i for i in range(50_000) if i not in got]
    bursts = 1 + sum(1 for a, b in zip(lost, lost[1:]) if b != a + 1)
    assert 0.17 < len(lost) / 50_000 < 0.23
    assert 6.0 < len(lost) / bursts < 10.0  # independent loss at 20 % would give 1.25
    assert link.counters.lost_burst == len(lost)


def test_corruption_flips_bits_without_changing_length_and_truncation_shortens() -> None:
    link, out = run_link(LinkFaults(corrupt=0.05), n=4000)
    changed = sum(1 for i, m in enumerate(out) if m != i.to_bytes(4, "big") + b"0123456789abcdef")
    assert all(len(m) == 20 for m in out)
    assert changed == link.counters.corrupted > 100
    link, out = run_link(LinkFaults(truncate=0.05), n=4000)
    assert sum(1 for m in out if len(m) < 20) == link.counters.truncated > 100


def test_duplicates_are_delivered_twice_and_counted() -> None:
    link, out = run_link(LinkFaults(duplicate=0.05), n=4000)
    assert len(out) == 4000 + link.counters.duplicated
    assert 150 < link.counters.duplicated < 260


def test_reordering_swaps_a_message_with_the_next_one() -> None:
    link, out = run_link(LinkFaults(reorder=0.05), n=4000, settle_s=0.1)
    seq = [int.from_bytes(m[:4], "big") for m in out]
    assert sorted(seq) == list(range(4000))
    inversions = sum(1 for a, b in zip(seq, seq[1:]) if b < a)
    assert inversions == link.counters.reordered > 100


def test_latency_with_jitter_delays_every_message_and_keeps_order() -> None:
    async def main() -> tuple[list[float], list[int]]:
        loop = asyncio.get_running_loop()
        link = FaultyLink("test", LinkFaults(latency_ms=20, jitter_ms=5), seed=3)
        sent: dict[int, float] = {}
        delays, order = [], []

        def deliver(data: bytes) -> None:
            i = int.from_bytes(data, "big")
            delays.append(loop.time() - sent[i])
            order.append(i)

        for i in range(50):
            sent[i] = loop.time()
            link.send(i.to_bytes(4, "big"), deliver)
            await asyncio.sleep(0.002)
        await asyncio.sleep(0.1)
        assert link.counters.delayed == 50
        return delays, order

    delays, order = asyncio.run(main())
    assert order == list(range(50))
    assert min(delays) >= 0.0149 and sorted(delays)[25] < 0.040


def test_a_blackout_drops_everything_for_its_duration_then_heals() -> None:
    async def main() -> tuple[FaultyLink, list[bytes]]:
        out: list[bytes] = []
        link = FaultyLink("test", LinkFaults(blackout_s=0.1, blackout_at_s=0.05))
        for i in range(40):
            link.send(bytes([i]), out.append)
            await asyncio.sleep(0.005)
        return link, out

    link, out = asyncio.run(main())
    assert link.counters.blacked_out > 5
    assert len(out) + link.counters.blacked_out == 40
    assert out[0] == bytes([0]) and out[-1] == bytes([39])


def test_spec_sets_named_links_and_all_and_round_trips_through_describe() -> None:
    faults = parse_spec("rdt.loss=0.05, joint_command.latency_ms=20;joint_command.jitter_ms=5 all.duplicate=0.01")
    assert faults["rdt"].loss == 0.05 and faults["rdt_requests"].loss == 0.0
    assert faults["joint_command"].latency_ms == 20 and faults["joint_states"].duplicate == 0.01
    assert parse_spec(describe(faults)) == faults


@pytest.mark.parametrize("spec, words", [
    ("rdt.los=0.1", "unknown field 'los'"),
    ("camera.loss=0.1", "unknown link 'camera'"),
    ("rdt.loss=lots", "is not a number"),
    ("rdt.loss=1.5", "probability"),
    ("rdt.jitter_ms=5", "cannot exceed latency_ms"),
    ("loss=0.1", "link.field=value"),
])
def test_a_bad_spec_is_refused_naming_the_item(spec: str, words: str) -> None:
    with pytest.raises(FaultSpecError, match=words):
        parse_spec(spec)


def test_a_plan_applies_a_spec_on_top_and_only_to_the_links_it_names() -> None:
    plan = FaultPlan()
    plan.apply("rdt.loss=0.1")
    plan.apply("joint_states.latency_ms=5")
    current = plan.current()
    assert current["rdt"].loss == 0.1 and current["joint_states"].latency_ms == 5
    report = plan.report()
    assert report["spec"] == "rdt.loss=0.1,joint_states.latency_ms=5"
    assert set(report["links"]) == {"rdt", "rdt_requests", "joint_states", "joint_command"}
    plan.reset()
    assert plan.report()["spec"] == "none"


def test_dropping_a_links_latency_never_lets_new_messages_overtake_the_delayed_ones() -> None:
    async def run() -> list[int]:
        link = FaultyLink("rdt", LinkFaults(latency_ms=5, jitter_ms=1))
        out: list[int] = []

        def send(i: int) -> None:
            link.send(i.to_bytes(2, "little"), lambda d: out.append(int.from_bytes(d, "little")))

        for i in range(10):
            send(i)
        time.sleep(0.02)  # the loop is busy: the delayed ones fall due but have not gone out yet
        link.configure(LinkFaults())
        send(10)
        await asyncio.sleep(0.05)
        return out

    assert asyncio.run(run()) == list(range(11))
