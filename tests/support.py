"""Small helpers shared by the tests (not a test module)."""

from __future__ import annotations

import time
from collections.abc import Callable

from sim.mavproxy import tlog_records

__all__ = ["tlog_records", "wait_for"]


def wait_for(cond: Callable[[], object], timeout: float = 5.0, poll: float = 0.005) -> bool:
    """Poll ``cond`` until it is true or ``timeout`` (s) passes; its last value as a bool."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if cond():
            return True
        time.sleep(poll)
    return bool(cond())
