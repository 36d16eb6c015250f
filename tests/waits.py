"""Waiting in tests: poll a condition until a deadline instead of sleeping a guessed time."""

from __future__ import annotations

import time
from typing import Callable, TypeVar

T = TypeVar("T")


def wait_until(condition: Callable[[], T], timeout_s: float = 10.0, what: str = "the condition",
               poll_s: float = 0.005) -> T:
    """Return ``condition()``'s first truthy value; AssertionError naming ``what`` after ``timeout_s``."""
    deadline = time.monotonic() + timeout_s
    while True:
        value = condition()
        if value:
            return value
        if time.monotonic() >= deadline:
            raise AssertionError(f"{what} not reached within {timeout_s} s")
        time.sleep(poll_s)


def wait_sim_time(server, seconds: float, timeout_s: float = 10.0) -> None:
    """Wait until ``server`` (a running SimServer) advanced its flights by ``seconds`` of sim time."""
    target_s = server.sim_time_s + seconds
    wait_until(lambda: server.sim_time_s >= target_s, timeout_s, f"sim time {target_s:.2f} s")
