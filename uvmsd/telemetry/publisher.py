"""The telemetry publisher process: drains the ring and queues, publishes on zenoh and to the
Foxglove live view, records MCAP.

One thread does everything every ``POLL_S``: read the new fast-tick records, write each to MCAP
(``/state``) and the decimated ones (``state_rate_hz``) to zenoh (``state``) and the live view
(``/state``, ``/tf``), the link poses at ``frames_hz`` to MCAP (``/tf``), the scene every
``SCENE_PERIOD_S`` (``/scene``); forward events, status (on change and every
``status_period_s``) and timing (every ``timing_period_s``); answer the ``status`` and
``config`` queries; validate commands from zenoh and Foxglove through one gate. Every message
is encoded once and the same bytes go to every sink. zenoh and the Foxglove server deliver
samples, queries and client messages into bounded queues that this thread polls, so no callback
touches the MCAP writer. No event or command record is longer than ``max_event_bytes``.
"""

from __future__ import annotations

import contextlib
import logging
import multiprocessing
import os
import queue
import signal
import time
from collections.abc import Iterator
from typing import Any

import numpy as np
import zenoh

from ..config import Config
from ..model import build_model
from .commands import CommandGate, CommandRejected, echo
from .encode import capped, dumps, state_dicts, state_dtype
from .recorder import Recorder
from .ring import (
    COMMANDS,
    CONSUMED,
    DROPPED,
    PUBLISHED,
    QUEUE_DROPPED,
    RECORDED,
    REJECTED,
    STOP,
    TAIL,
    Ring,
)
from .scene import RobotScene, Trail
from .session import keys, open_session

log = logging.getLogger(__name__)

POLL_S = 0.01  # s between drains
NICE = 10  # scheduling niceness added to the publisher process
READ_LIMIT = 256  # records per read at most
STEP_S = 0.05  # s of record draining per step at most: commands and status are never starved
SCENE_PERIOD_S = 0.2  # the scene carries the tool target and paths
EVENT_KEEP = ("name", "stamp", "kind", "source")  # never cut from an event
RECORD_KEEP = ("stamp", "key", "via", "accepted")  # never cut from a command record
STATUS_MIN_S = 0.1  # s between status publications on change
REANCHOR_NS = 5_000_000_000  # re-map loop time onto the wall clock past this drift
MONOTONIC_LAG_NS = 60_000_000_000  # a loop time this far behind CLOCK_MONOTONIC is of that clock


def log_offset_ns(t: float, now_ns: int) -> int:
    """Wall-clock ns minus loop-time ns, for MCAP log times. The daemon's loop time is this
    machine's CLOCK_MONOTONIC: then the offset is the clocks' own, exact however late the
    record ``t`` (s) is drained (a publisher starved at start-up would otherwise shift every
    log time by its lag). Another loop clock: its time ``t`` is taken as now (``now_ns``)."""
    mono_ns = time.monotonic_ns()
    if 0 <= mono_ns - int(t * 1e9) <= MONOTONIC_LAG_NS:
        return time.time_ns() - mono_ns
    return now_ns - int(t * 1e9)


class _Decimator:
    """Passes times at most every ``1/rate_hz`` on average (a steady phase; resets on jumps)."""

    def __init__(self, rate_hz: float):
        self.period = 1.0 / rate_hz
        self.next = -np.inf
        self.last = -np.inf

    def __call__(self, t: float) -> bool:
        """Whether the sample at time ``t`` (s) passes."""
        passed = t < self.last or t >= self.next
        if passed:
            steady = self.last <= t < self.next + self.period
            self.next = self.next + self.period if steady else t + self.period
        self.last = t
        return passed


class Publisher:
    """The process's state; :func:`run` drives it. See the module docstring."""

    def __init__(
        self,
        cfg: Config,
        n: int,
        ring: Ring,
        up: Any,
        down: Any,
        record_dir: str | None,
    ):
        self.cfg, self.tcfg, self.n = cfg, cfg.telemetry, n
        self.ring, self.up, self.down = ring, up, down
        self.keys = keys(cfg.name)
        self.gate = CommandGate(self.tcfg.commands)
        self.session: zenoh.Session | None = None
        self.publishers: dict[str, zenoh.Publisher] = {}
        self.declared: list[Any] = []
        self.queryables: list[Any] = []
        self.subscribers: dict[str, Any] = {}
        mcap = self.tcfg.mcap
        self.recorder: Recorder | None = None
        if mcap.enabled:
            directory = record_dir if record_dir is not None else mcap.dir
            self.recorder = Recorder(mcap, directory, cfg.name)
        self.scene = RobotScene(build_model(cfg.plant))
        self.tool_path, self.target_path = Trail(), Trail()
        self.target: np.ndarray | None = None
        self.live: Any = None  # the Foxglove server (uvmsd.telemetry.live.LiveView)
        self.live_note: dict[str, Any] = {"enabled": self.tcfg.foxglove.enabled}
        self.rejected = 0
        self.cut_short = False
        self.state_gate = _Decimator(self.tcfg.state_rate_hz)
        self.frames_gate = _Decimator(mcap.frames_hz)
        self.offset_ns: int | None = None
        self.vehicle_xyz: np.ndarray | None = None
        self.latest_status: dict[str, Any] = {}
        self.latest_status_data = b"{}"
        self.latest_timing: dict[str, Any] = {}
        self.status_dirty = True
        self.status_payload = b"{}"
        self.config_payload = dumps(cfg)
        now = time.monotonic()
        self.next_status = self.next_timing = now
        self.last_status = -np.inf
        self.next_scene = 0.0
        self.window = {"start": now, "records": 0, "published": 0, "recorded": 0}
        self.rates = {"records_per_s": 0.0, "messages_per_s": 0.0, "mcap_messages_per_s": 0.0}
        self.published = 0

    # ------------------------------------------------------------ set-up and tear-down

    def open(self) -> None:
        """Open the zenoh session, declare everything, start the first MCAP file."""
        self.session = s = open_session(self.tcfg.zenoh)
        enc = zenoh.Encoding.APPLICATION_JSON
        for topic in ("state", "timing", "status", "events"):
            self.publishers[topic] = s.declare_publisher(self.keys[topic], encoding=enc)
        self.declared.append(s.liveliness().declare_token(self.keys["alive"]))
        for topic in ("status", "config"):
            self.queryables.append((topic, s.declare_queryable(self.keys[topic])))
        if self.tcfg.commands.enabled:
            for kind in ("target", "mode"):
                self.subscribers[kind] = s.declare_subscriber(
                    self.keys[f"cmd/{kind}"], zenoh.handlers.RingChannel(16)
                )
        if self.recorder is not None:
            self._open_file()
        if self.tcfg.foxglove.enabled:
            self._open_live()

    def _open_live(self) -> None:
        """Start the Foxglove server; one that cannot start leaves zenoh and MCAP running and
        says why (event ``live_view_unavailable``, the status's ``foxglove.error``)."""
        from .live import LiveView

        f = self.tcfg.foxglove
        try:
            self.live = LiveView.start(f, self.cfg.name, self.tcfg.commands.enabled)
        except Exception as exc:  # the SDK raises RuntimeError on a taken port
            reason = f"{type(exc).__name__}: {exc}".splitlines()[0]
            self.live_note = {"enabled": True, "error": reason}
            log.warning("foxglove server on %s:%s did not start: %s", f.host, f.port, reason)
            self._event("live_view_unavailable", reason=reason)
            return
        self.live_note = {"enabled": True, "url": self.live.url}
        self._event("live_view_started", url=self.live.url)

    def _open_file(self) -> None:
        assert self.recorder is not None
        path = self.recorder.open()
        self.next_scene = 0.0
        self._event("recording_started", path=str(path))

    def close(self) -> None:
        """Final drain of everything, then finish the MCAP file and close the session."""
        self.step(final=True)
        self._event("telemetry_stopped", dropped=self._dropped())
        if self.recorder is not None:
            self.recorder.close()
        if self.live is not None:
            self.live.close()
        for _, q in self.queryables:
            q.undeclare()
        for sub in self.subscribers.values():
            sub.undeclare()
        for token in self.declared:
            token.undeclare()
        for pub in self.publishers.values():
            pub.undeclare()
        if self.session is not None:
            self.session.close()

    # ------------------------------------------------------------ the loop body

    def step(self, final: bool = False) -> None:
        """One drain: records, the control side's messages, commands, queries, periodic topics."""
        now_ns = time.time_ns()
        lag = 0 if final else 1
        until = time.monotonic() + STEP_S
        while self.ring.pending(lag) and (final or time.monotonic() < until):
            self._records(now_ns, lag)
        self.cut_short = self.ring.pending(lag) > 0 and time.monotonic() >= until
        self._messages(final)
        for kind, sub in self.subscribers.items():
            while (sample := sub.try_recv()) is not None:
                self._command(kind, str(sample.key_expr), sample.payload.to_bytes(), "zenoh")
        if self.live is not None:
            self._live_commands()
        for topic, q in self.queryables:
            while (query := q.try_recv()) is not None:
                self._reply(topic, query)
        self._periodic(time.monotonic())

    def behind(self) -> bool:
        """Whether the last step left records for lack of time (the next should not wait)."""
        return self.cut_short

    def _records(self, now_ns: int, lag: int) -> None:
        seq, block = self.ring.read(lag, READ_LIMIT)
        if not len(block):
            return
        t = block["t"]
        last_t = float(t[-1])
        if np.isfinite(last_t) and (
            self.offset_ns is None or abs(int(last_t * 1e9) + self.offset_ns - now_ns) > REANCHOR_NS
        ):
            self.offset_ns = log_offset_ns(last_t, now_ns)
        offset = self.offset_ns if self.offset_ns is not None else now_ns
        rows = state_dicts(seq, block)
        rec, live = self.recorder, self.live
        state_pub = self.publishers["state"]
        for i, row in enumerate(rows):
            ti = float(t[i])
            finite = bool(np.isfinite(ti))
            log_ns = int(ti * 1e9) + offset if finite else now_ns
            data = dumps(row)
            if rec is not None:
                rec.write_raw("/state", log_ns, data, now_ns)
            state_due = finite and self.state_gate(ti)
            if state_due:
                state_pub.put(data)
                self.published += 1
                if live is not None:
                    live.log("/state", data, log_ns)
            frames_due = rec is not None and finite and self.frames_gate(ti)
            live_tf = live is not None and state_due
            if frames_due or live_tf:
                eta, q = block["eta"][i], block["q"][i]
                if np.isfinite(eta).all() and np.isfinite(q).all():
                    tf = dumps(self.scene.transforms(log_ns, eta, q))  # one encoding, both sinks
                    if frames_due:
                        rec.write_raw("/tf", log_ns, tf, now_ns)
                    if live_tf:
                        live.log("/tf", tf, log_ns)
        last = block[-1]
        if np.isfinite(last["eta"][:3]).all():
            self.vehicle_xyz = last["eta"][:3].copy()
        t_last = float(last["t"])
        if np.isfinite(t_last):
            self.tool_path.add(t_last, last["p_e"])
            self.target_path.add(t_last, last["p_d"])
            self.target = last["p_d"].copy()
        self.ring.release(len(block))
        self.window["records"] += len(block)

    def _messages(self, final: bool) -> None:
        """Drain the control side's queue: events now, status and timing as latest values."""
        while True:
            try:
                item = self.up.get(timeout=0.05) if final else self.up.get_nowait()
            except queue.Empty:
                return
            except (EOFError, OSError):  # the control process is gone
                return
            what, stamp = item[0], item[1]
            if what == "event":
                self._event(item[2], source="daemon", stamp=stamp, **item[3])
            elif what == "status":
                data = dumps(item[2])
                if data != self.latest_status_data:
                    self.latest_status, self.latest_status_data = item[2], data
                    self.status_dirty = True
            elif what == "timing":
                self.latest_timing = item[2]

    def _event(
        self, kind: str, source: str = "telemetry", stamp: float | None = None, **fields: Any
    ) -> None:
        stamp = time.time() if stamp is None else stamp
        payload = {**fields, "name": self.cfg.name, "stamp": stamp, "kind": kind, "source": source}
        data = capped(payload, self.tcfg.max_event_bytes, keep=EVENT_KEEP)
        ns = int(stamp * 1e9)
        if self.recorder is not None and self.recorder.path is not None:
            self.recorder.write_raw("/events", ns, data)
        if "events" in self.publishers:
            self.publishers["events"].put(data)
            self.published += 1
        if self.live is not None:
            self.live.log("/events", data, ns)

    def _dropped(self) -> int:
        return int(self.ring.counters[DROPPED])

    def _status(self) -> dict[str, Any]:
        rec = self.recorder
        return {
            "name": self.cfg.name,
            "stamp": time.time(),
            "daemon": self.latest_status,
            "commands_enabled": self.tcfg.commands.enabled,
            "recording": str(rec.path) if rec is not None and rec.path is not None else None,
            "dropped": self._dropped(),
            "queue_dropped": int(self.ring.counters[QUEUE_DROPPED]),
            "rejected_commands": self.rejected,
            "foxglove": self.live_note,
        }

    def _periodic(self, now: float) -> None:
        rec = self.recorder
        w = self.window
        if now - w["start"] >= 1.0:
            span = now - w["start"]
            recorded = rec.messages if rec is not None else 0
            self.rates = {
                "records_per_s": round(w["records"] / span, 1),
                "messages_per_s": round((self.published - w["published"]) / span, 1),
                "mcap_messages_per_s": round((recorded - w["recorded"]) / span, 1),
            }
            self.window = {
                "start": now,
                "records": 0,
                "published": self.published,
                "recorded": recorded,
            }
        changed = self.status_dirty and now - self.last_status >= STATUS_MIN_S
        if changed or now >= self.next_status:
            status = self._status()
            self.status_payload = data = dumps(status)
            self.publishers["status"].put(data)
            self.published += 1
            ns = time.time_ns()
            if rec is not None:
                rec.write_raw("/status", ns, data)
            if self.live is not None:
                self.live.log("/status", data, ns)
            self.status_dirty = False
            self.last_status = now
            self.next_status = now + self.tcfg.status_period_s
        if now >= self.next_timing:
            timing = {
                "name": self.cfg.name,
                "stamp": time.time(),
                "loop": self.latest_timing,
                "telemetry": {
                    **self.rates,
                    "ring_fill": self.ring.pending(0),
                    "dropped": self._dropped(),
                    "queue_dropped": int(self.ring.counters[QUEUE_DROPPED]),
                },
            }
            data = dumps(timing)
            self.publishers["timing"].put(data)
            self.published += 1
            ns = time.time_ns()
            if rec is not None:
                rec.write_raw("/timing", ns, data)
            if self.live is not None:
                self.live.log("/timing", data, ns)
            self.next_timing = now + self.tcfg.timing_period_s
        if (rec is not None or self.live is not None) and now >= self.next_scene:
            ns = time.time_ns()
            scene = dumps(self.scene.scene(ns, self.target, self.tool_path, self.target_path))
            if rec is not None:
                rec.write_raw("/scene", ns, scene)
            if self.live is not None:
                self.live.log("/scene", scene, ns)
            self.next_scene = now + SCENE_PERIOD_S
        if rec is not None:
            rec.tick()
            if rec.due():
                self._open_file()
        c = self.ring.counters
        c[CONSUMED] = int(c[TAIL])
        c[PUBLISHED] = self.published
        c[RECORDED] = rec.messages if rec is not None else 0
        c[REJECTED] = self.rejected

    # ------------------------------------------------------------ requests from zenoh

    def _reply(self, topic: str, query: zenoh.Query) -> None:
        """Answer under the queryable's own key: a wildcard get (``uvms/<name>/*``) receives
        every queryable's reply, told apart by key (the query's key would merge them)."""
        data = self.status_payload if topic == "status" else self.config_payload
        with contextlib.suppress(zenoh.ZError):
            query.reply(self.keys[topic], data, encoding=zenoh.Encoding.APPLICATION_JSON)
        query.drop()

    def _live_commands(self) -> None:
        """Client commands from the Foxglove server, through the gate; a full queue's losses
        are rejections too (counted, one event)."""
        from .live import COMMAND_TOPICS

        for topic, payload in self.live.commands():
            self._command(COMMAND_TOPICS[topic], topic, payload, "foxglove")
        lost = self.live.overflowed()
        if lost:
            self.rejected += lost
            self._event(
                "command_rejected",
                via="foxglove",
                id=None,
                reason=f"busy: {lost} client command(s) dropped on a full queue",
                command=None,
            )

    def _command(self, kind: str, key: str, payload: bytes, via: str) -> None:
        """Validate one command (``kind`` target or mode) received on ``key`` over ``via``
        (zenoh or foxglove), hand it to the daemon, and say so: an event ``command_accepted``
        or ``command_rejected`` with ``id``, a one-line ``reason`` and the ``command`` as JSON
        (cut to the cap), and a ``/commands`` record."""
        stamp = time.time()
        cap = self.tcfg.max_event_bytes
        try:
            command, command_id = self.gate.check(kind, payload, self.vehicle_xyz, time.monotonic())
            try:
                self.down.put_nowait(command)
            except queue.Full:
                raise CommandRejected(
                    "busy: the daemon has not taken earlier commands", command_id
                ) from None
            self.ring.counters[COMMANDS] = int(self.ring.counters[COMMANDS]) + 1
            reason, accepted, shown = "valid: handed to the daemon", True, command
        except CommandRejected as exc:
            command_id, reason, accepted = exc.command_id, exc.reason, False
            shown = echo(payload, cap)
            self.rejected += 1
        kind_name = "command_accepted" if accepted else "command_rejected"
        self._event(kind_name, key=key, via=via, id=command_id, reason=reason, command=shown)
        if self.recorder is not None:
            record = {
                "stamp": stamp,
                "key": key,
                "via": via,
                "accepted": accepted,
                "id": command_id,
                "reason": None if accepted else reason,
                "payload": payload[:cap].decode("utf-8", "replace"),
            }
            data = capped(record, cap, keep=RECORD_KEEP)
            self.recorder.write_raw("/commands", int(stamp * 1e9), data)


STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)


@contextlib.contextmanager
def stop_signals_blocked() -> Iterator[None]:
    """Block SIGINT and SIGTERM in the calling thread while a child is started: the child
    inherits the mask, so a stop sent to the whole process group (Ctrl-C, systemd's
    ``KillMode=control-group``) before :func:`ignore_stop_signals` runs in it stays pending
    instead of killing it. A signal for this process is delivered when the block ends (the
    same guard as CPython's resource tracker, bpo-33613)."""
    old = signal.pthread_sigmask(signal.SIG_BLOCK, STOP_SIGNALS)
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, old)


def ignore_stop_signals() -> None:
    """In the publisher: ignore SIGINT and SIGTERM (discarding any pending since the start),
    then unblock them. The daemon stops the publisher through the ring's STOP flag once its
    stop ramp is recorded; a publisher whose parent is gone stops by itself."""
    for s in STOP_SIGNALS:
        signal.signal(s, signal.SIG_IGN)
    signal.pthread_sigmask(signal.SIG_UNBLOCK, STOP_SIGNALS)


def run(
    cfg: Config,
    n: int,
    shm_name: str,
    capacity: int,
    up: Any,
    down: Any,
    handshake: Any,
    record_dir: str | None,
) -> None:
    """Entry point of the publisher process (``multiprocessing`` target)."""
    ignore_stop_signals()
    with contextlib.suppress(OSError):
        os.nice(NICE)  # below the control loop: telemetry waits, control does not
    ring = Ring.attach(shm_name, state_dtype(n), capacity)
    parent = multiprocessing.parent_process()
    try:
        publisher = Publisher(cfg, n, ring, up, down, record_dir)
        publisher.open()
    except Exception as exc:  # reported to TelemetryLink.start, which raises it
        handshake.send(f"{type(exc).__name__}: {exc}")
        handshake.close()
        ring.close()
        return
    handshake.send("ok")
    handshake.close()
    last_error = ""
    try:
        while not ring.counters[STOP] and (parent is None or parent.is_alive()):
            try:
                publisher.step()
            except Exception as exc:  # keep publishing: one bad message must not end telemetry
                if str(exc) != last_error:
                    log.exception("telemetry step failed")
                    last_error = str(exc)
            if not publisher.behind():
                time.sleep(POLL_S)
    finally:
        publisher.close()
        down.cancel_join_thread()  # undelivered commands are moot once we stop
        down.close()
        ring.close()
