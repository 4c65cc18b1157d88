"""Bounded waits for tests: poll a condition, fail naming what was awaited when time runs out."""

from __future__ import annotations

import asyncio
import time
from typing import Callable


async def until(predicate: Callable[[], object], timeout_s: float = 10.0, what: str = "the condition") -> float:
    """Inside an event loop: wait until ``predicate()`` holds (polled every 5 ms); returns the wait (s)."""
    t0 = time.monotonic()
    while not predicate():
        if time.monotonic() - t0 > timeout_s:
            raise AssertionError(f"timed out after {timeout_s:g} s waiting for {what}")
        await asyncio.sleep(0.005)
    return time.monotonic() - t0


def wait_for(predicate: Callable[[], object], timeout_s: float = 10.0, what: str = "the condition") -> None:
    """Outside an event loop: the same, polled every 20 ms."""
    deadline = time.monotonic() + timeout_s
    while not predicate():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout_s:g} s waiting for {what}")
        time.sleep(0.02)
