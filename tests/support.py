"""Small helpers shared by the tests (not a test module)."""

from __future__ import annotations

import struct
import time
from collections.abc import Callable
from pathlib import Path


def wait_for(cond: Callable[[], object], timeout: float = 5.0, poll: float = 0.005) -> bool:
    """Poll ``cond`` until it is true or ``timeout`` (s) passes; its last value as a bool."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if cond():
            return True
        time.sleep(poll)
    return bool(cond())


def tlog_records(path: Path | str) -> list[tuple[float, bytes]]:
    """(time s, raw packet) records of a tlog: 8-byte big-endian microseconds + one packet."""
    buf = Path(path).read_bytes()
    out, i = [], 0
    while i + 10 < len(buf):
        magic = buf[i + 8]
        if magic == 0xFD:
            size = 12 + buf[i + 9] + (13 if buf[i + 10] & 1 else 0)
        elif magic == 0xFE:
            size = 8 + buf[i + 9]
        else:
            i += 1
            continue
        out.append((struct.unpack(">Q", buf[i:i + 8])[0] * 1e-6, buf[i + 8:i + 8 + size]))
        i += 8 + size
    return out
