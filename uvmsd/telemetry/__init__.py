"""Telemetry and recording, off the control process's GIL (docs/telemetry.md, docs/protocols.md).

The control thread writes one fixed-size record per fast tick into a shared-memory ring
(:meth:`TelemetryLink.claim` / :meth:`TelemetryLink.commit`) and passes events, status and
timing through a bounded queue with ``put_nowait``; a separate publisher process (multiprocessing
``spawn``) does all JSON encoding, zenoh publishing and MCAP packing. Commands from the shore come
back through a second queue (:meth:`TelemetryLink.poll_command`). Whatever does not fit is
dropped and counted, never waited for.

Example (the daemon's fast tick)::

    link = TelemetryLink.start(cfg, n)
    rec = link.claim()
    if rec is not None:
        rec["t"] = t; rec["q"] = q; ...  # every field
        link.commit()
    cmd = link.poll_command()
    link.close()
"""

from __future__ import annotations

import contextlib
import multiprocessing
import os
import queue
import sys
import time
import weakref
from collections.abc import Iterator
from typing import Any

import numpy as np

from ..errors import UvmsError
from .encode import state_dtype
from .ring import (
    COMMANDS,
    CONSUMED,
    HEAD,
    PUBLISHED,
    QUEUE_DROPPED,
    RECORDED,
    REJECTED,
    STOP,
    Ring,
)

__all__ = ["TelemetryError", "TelemetryLink", "state_dtype"]

START_TIMEOUT_S = 30.0


class TelemetryError(UvmsError):
    """The telemetry publisher could not start (zenoh endpoint in use, unwritable MCAP dir...)."""


@contextlib.contextmanager
def _main_hidden() -> Iterator[None]:
    """Start a spawned child without re-running the caller's ``__main__``.

    ``spawn`` re-imports the parent's main module in the child (so a script without an
    ``if __name__ == "__main__"`` guard would start a second daemon); the publisher needs
    nothing from it, so hide its path and spec while the child is prepared.
    """
    main = sys.modules.get("__main__")
    if main is None:
        yield
        return
    saved = {k: main.__dict__[k] for k in ("__file__", "__spec__") if k in main.__dict__}
    main.__dict__.pop("__file__", None)
    main.__spec__ = None
    try:
        yield
    finally:
        main.__dict__.pop("__spec__", None)
        main.__dict__.update(saved)


def _cleanup(process: Any, ring: Ring | None) -> None:
    """Last-resort teardown (garbage collection or interpreter exit without close())."""
    if process is not None and process.is_alive():
        process.terminate()
        process.join(1.0)
    if ring is not None and ring.counters is not None:
        ring.close(unlink=True)


class TelemetryLink:
    """The control process's end of telemetry; build with :meth:`start`. See the module doc.

    ``claim``/``commit`` are the real-time path (single producer: one thread only). ``event``,
    ``status``, ``timing`` and ``poll_command`` are non-blocking and may be called from any
    thread. ``close`` is safe twice.
    """

    def __init__(
        self,
        n: int,
        ring: Ring | None = None,
        up: Any = None,
        down: Any = None,
        process: Any = None,
    ):
        self.n = n
        self.dtype = state_dtype(n)
        self._ring = ring
        self._up, self._down, self._process = up, down, process
        self._queue_dropped = 0
        self._commands_taken = 0
        self._closed = ring is None
        self._dropped_at_close = 0
        self._rejected_at_close = 0
        self._finalizer = weakref.finalize(self, _cleanup, process, ring)

    @classmethod
    def start(
        cls, cfg: Any, n: int, record_dir: str | os.PathLike[str] | None = None
    ) -> TelemetryLink:
        """Start the publisher process for ``cfg`` (a ``uvmsd.config.Config``) and ``n`` joints.

        ``record_dir`` overrides ``cfg.telemetry.mcap.dir``. With ``cfg.telemetry.enabled`` false
        the link is disabled: no process, ``claim`` returns None, the rest does nothing.
        Blocks until the zenoh session is open (about a second); raises TelemetryError when
        the publisher fails to start.
        """
        tcfg = cfg.telemetry
        if not tcfg.enabled:
            return cls(n)
        ctx = multiprocessing.get_context("spawn")
        ring = Ring.create(state_dtype(n), tcfg.ring_size)
        up, down = ctx.Queue(tcfg.queue_size), ctx.Queue(tcfg.queue_size)
        receive, send = ctx.Pipe(duplex=False)
        from .publisher import run, stop_signals_blocked

        process = ctx.Process(
            target=run,
            name=f"uvmsd-telemetry-{cfg.name}",
            args=(
                cfg,
                n,
                ring.shm.name,
                tcfg.ring_size,
                up,
                down,
                send,
                None if record_dir is None else os.fspath(record_dir),
            ),
            daemon=True,
        )
        try:
            with _main_hidden(), stop_signals_blocked():
                process.start()
        except BaseException:
            _cleanup(None, ring)
            raise
        send.close()
        reply = None
        deadline = time.monotonic() + START_TIMEOUT_S
        while reply is None and time.monotonic() < deadline:
            if receive.poll(0.05):
                try:
                    reply = receive.recv()
                except EOFError:
                    reply = "the publisher process exited during start-up"
            elif not process.is_alive():
                reply = f"the publisher process exited during start-up ({process.exitcode})"
        receive.close()
        if reply != "ok":
            _cleanup(process, ring)
            raise TelemetryError(f"telemetry did not start: {reply or 'timed out'}")
        return cls(n, ring, up, down, process)

    # ------------------------------------------------------------ real-time path

    def claim(self) -> np.ndarray | None:
        """REAL-TIME. A writable record (0-d view of ``state_dtype(n)``) or None.

        None when the ring is full (counted in :attr:`dropped`) or the link is disabled. The
        record holds stale values from an older tick: write every field, then :meth:`commit`.
        """
        ring = self._ring
        return None if ring is None else ring.claim()

    def commit(self) -> None:
        """REAL-TIME. Publish the claimed record; no-op when nothing is claimed."""
        ring = self._ring
        if ring is not None:
            ring.commit()

    @property
    def dropped(self) -> int:
        """Records dropped because the ring was full (the publisher fell behind)."""
        ring = self._ring
        return self._dropped_at_close if ring is None else ring.dropped

    @property
    def rejected_commands(self) -> int:
        """Shore commands (zenoh or Foxglove) the publisher's gate rejected since start."""
        ring = self._ring
        if ring is None or ring.counters is None:
            return self._rejected_at_close
        return int(ring.counters[REJECTED])

    @property
    def queue_dropped(self) -> int:
        """Events, status and timing updates dropped because the queue was full."""
        return self._queue_dropped

    # ------------------------------------------------------------ any thread, non-blocking

    def _put(self, item: tuple) -> None:
        if self._closed:
            return
        try:
            self._up.put_nowait(item)
        except (queue.Full, ValueError, OSError):  # full, or closed under our feet
            self._queue_dropped += 1
            ring = self._ring
            if ring is not None and ring.counters is not None:
                ring.counters[QUEUE_DROPPED] = self._queue_dropped

    def event(self, kind: str, **fields: Any) -> None:
        """Non-blocking. Publish event ``kind`` with JSON-able ``fields`` on ``events`` and MCAP."""
        self._put(("event", time.time(), kind, fields))

    def status(self, d: dict[str, Any]) -> None:
        """Non-blocking. The daemon's latest status (published on change and periodically)."""
        self._put(("status", time.time(), d))

    def timing(self, d: dict[str, Any]) -> None:
        """Non-blocking. The loop's latest timing figures (published every timing period)."""
        self._put(("timing", time.time(), d))

    def poll_command(self) -> dict[str, Any] | None:
        """Non-blocking. The next validated shore command, or None.

        ``{"kind": "target", "p": [3] (NED, m), "R": [[3x3]] (NED <- tool), "duration": s}`` or
        ``{"kind": "mode", "mode": "hold" | "track" | "stop"}``, each with the ``"id"`` the
        sender gave (or None). Costs one shared-memory read when there is none.
        """
        ring = self._ring
        if ring is None or self._closed or int(ring.counters[COMMANDS]) <= self._commands_taken:
            return None
        try:
            command = self._down.get_nowait()
        except queue.Empty:  # announced but still in the pipe: next time
            return None
        self._commands_taken += 1
        return command

    def stats(self) -> dict[str, int]:
        """Counters: records committed, consumed by the publisher, zenoh messages published,
        MCAP messages written, records and queue items dropped, commands rejected by the
        publisher's gate (all since start)."""
        ring = self._ring
        if ring is None or ring.counters is None:
            return {
                "committed": 0,
                "consumed": 0,
                "published": 0,
                "recorded": 0,
                "dropped": self.dropped,
                "queue_dropped": self._queue_dropped,
                "rejected": self.rejected_commands,
            }
        c = ring.counters
        return {
            "committed": int(c[HEAD]),
            "consumed": int(c[CONSUMED]),
            "published": int(c[PUBLISHED]),
            "recorded": int(c[RECORDED]),
            "dropped": self.dropped,
            "queue_dropped": self._queue_dropped,
            "rejected": int(c[REJECTED]),
        }

    @property
    def active(self) -> bool:
        """Whether a publisher process was started and the link is not closed."""
        return not self._closed

    @property
    def pid(self) -> int | None:
        """The publisher process's id (None when disabled)."""
        return None if self._process is None else self._process.pid

    # ------------------------------------------------------------ lifecycle

    def close(self, timeout: float = 2.0) -> None:
        """Flush everything to zenoh and MCAP and stop the publisher; safe twice.

        Waits up to ``timeout`` s for the publisher to finish its file, then terminates it.
        """
        if self._closed:
            return
        self._closed = True
        process = self._process
        if process.is_alive():
            self._up.close()
            self._up.join_thread()  # our queued items reach the pipe before the stop
        else:
            self._up.cancel_join_thread()
            self._up.close()
        self._ring.counters[STOP] = 1  # a flag in shared memory: safe with a killed child
        process.join(timeout)
        if process.is_alive():
            process.terminate()
            process.join(1.0)
        self._down.cancel_join_thread()
        self._down.close()
        self._dropped_at_close = self._ring.dropped if self._ring is not None else 0
        self._rejected_at_close = int(self._ring.counters[REJECTED])
        self._ring = None
        self._finalizer()  # unlinks the shared memory

    def __enter__(self) -> TelemetryLink:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
