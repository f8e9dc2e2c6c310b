"""The daemon running for real: control thread, supervisor, sd_notify, signals, CLI, timing
helpers. Behaviour only: a slow machine makes worse figures, never a failure (the figures are
the loop benchmark's job)."""

from __future__ import annotations

import dataclasses
import json
import os
import queue
import signal
import socket
import subprocess
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from uvmsd.bench.procs import spawn_daemon
from uvmsd.cli import DEFAULT_CONFIG, main
from uvmsd.config import ConfigError
from uvmsd.daemon import Daemon, Executive, Notifier, RunOptions, rt
from uvmsd.timing import TimingStats, percentiles, wait_until

ROOT = Path(__file__).resolve().parents[1]
SUMMARY_KEYS = ("ticks", "overruns", "wake_p50_us", "wake_p99_us", "wake_max_us",
                "compute_p99_us", "faults", "ee_rms_error_m", "mode")


def _fast_cfg(cfg, **rt_changes):
    realtime = dataclasses.replace(cfg.loop.realtime, **rt_changes)
    return dataclasses.replace(cfg, loop=dataclasses.replace(cfg.loop, realtime=realtime))


def test_daemon_runs_a_mission_in_real_time_and_summarises(cfg):
    lines: list[str] = []
    # 3 s: the arm, unpowered until the inputs are ready, is caught by a joint move to the
    # mission's start posture first, then the mission flies
    realtime = dataclasses.replace(cfg.loop.realtime, helper_priority=5)  # the opt-in too
    cfg = dataclasses.replace(cfg, loop=dataclasses.replace(cfg.loop, realtime=realtime))
    d = Daemon(cfg, RunOptions(duration=3.0, mission="demo", telemetry=False, signals=False,
                               status=lines.append, log=lines.append))
    t0 = time.monotonic()
    s = d.run()
    wall = time.monotonic() - t0
    for key in SUMMARY_KEYS:
        assert key in s
    json.dumps(s, allow_nan=False)
    assert s["exit_code"] == 0 and s["error"] == "" and s["faults"] == 0
    assert s["mode"] == "TRACK" and s["final_mode"] == "STOPPING"
    assert s["stop_reason"] == "duration" and s["last_command_safe"]
    assert s["ticks"] > 50 and wall >= 3.0  # real time, not lock-step
    assert s["ee_rms_error_m"] < 0.05
    assert {r["step"] for r in s["realtime"]} >= {"mlockall", "gc_freeze", "helper_fifo"}
    assert any("TRACK" in line for line in lines)  # status line and mode events
    import gc

    assert gc.isenabled()  # thawed for the caller
    helper = next(r for r in s["realtime"] if r["step"] == "helper_fifo")
    assert not helper["ok"] or helper["detail"].startswith("SCHED_FIFO priority 5")
    assert os.sched_getscheduler(0) == os.SCHED_OTHER  # the helper policy given back


def test_the_first_status_goes_out_before_the_loop_starts(cfg, monkeypatch):
    """The telemetry queue starts its feeder thread on its first message (holding the GIL for
    milliseconds): that message is sent before the control thread starts, not while it ticks."""
    from uvmsd.daemon import daemon as daemon_module
    from uvmsd.daemon.link import NullLink

    seen: list[tuple[str, int]] = []

    class Link(NullLink):
        def status(self, d: dict) -> None:
            seen.append((d["mode"], d_.tick.ticks))

    monkeypatch.setattr(daemon_module, "open_link", lambda *a, **k: (Link("test"), "test"))
    d_ = Daemon(cfg, RunOptions(duration=0.2, telemetry=False, signals=False))
    d_.run()
    assert seen and seen[0] == ("STARTUP", 0)


def test_a_scenario_run_whose_move_is_aborted_ends_failed(cfg):
    """`uvmsd run --scenario` ends when its move is aborted (here by an abort bound of 0.1 mm,
    which the first ticks of tracking pass), exit code 1 with the reason, instead of holding
    the arm for ever."""
    motion = dataclasses.replace(cfg.loop.motion, abort_error=1e-4)
    tight = dataclasses.replace(cfg, loop=dataclasses.replace(cfg.loop, motion=motion))
    d = Daemon(tight, RunOptions(scenario="reach", telemetry=False, signals=False))
    t0 = time.monotonic()
    s = d.run()
    assert s["stop_reason"].startswith("move aborted: tool error"), s["stop_reason"]
    assert s["exit_code"] == 1 and s["error"] == "" and s["faults"] == 0
    assert time.monotonic() - t0 < 8.0  # well before the scenario's 8 s would have ended


def test_control_thread_error_still_writes_the_safe_action(cfg):
    """The abort path writes the configured safe action exactly: with ``damping``, ``-K qdot``
    (clipped) at the last measured ``qdot``, which the last reads before the failure set to
    known velocities so that it differs from zero torque."""
    assert cfg.loop.safe_action == "damping" and cfg.loop.safe_damping > 0
    d = Daemon(_fast_cfg(cfg, priority=0), RunOptions(duration=5.0, telemetry=False,
                                                      signals=False))
    backend, writes, calls = d.backend, [], [0]
    read, write = backend.read, backend.write
    qdot = np.array([0.3, -0.2, 0.1, -0.4, 0.5, -3000.0])  # the last one beyond the clip

    def failing_read(t, dt):
        calls[0] += 1
        if calls[0] > 40:
            raise RuntimeError("driver died")
        meas = read(t, dt)
        if calls[0] > 35:
            meas = dataclasses.replace(meas, joints=dataclasses.replace(meas.joints,
                                                                        qdot=qdot.copy()))
        return meas

    def spy_write(t, dt, cmd):
        writes.append(cmd.tau_m.copy())
        return write(t, dt, cmd)

    backend.read, backend.write = failing_read, spy_write
    s = d.run()
    assert s["exit_code"] == 1 and "driver died" in s["error"]
    tau_max = d.model.tau_max
    expected = np.clip(-d.tick.K_safe * qdot, -tau_max, tau_max)
    assert expected[5] == -tau_max[5] * np.sign(qdot[5])
    np.testing.assert_array_equal(writes[-1], expected)


def test_watchdog_is_fed_only_while_the_loop_ticks():
    class FakeExecutive:
        error = None

        class done:  # noqa: N801
            @staticmethod
            def is_set():
                return False

    ex = FakeExecutive()
    ex.last_tick_ns = time.monotonic_ns()
    assert Daemon.healthy(ex, 100_000_000)
    ex.last_tick_ns -= 200_000_000
    assert not Daemon.healthy(ex, 100_000_000)
    ex.last_tick_ns = time.monotonic_ns()
    ex.error = RuntimeError("x")
    assert not Daemon.healthy(ex, 100_000_000)


# ---------------------------------------------------------------- sd_notify


def _notify_socket(path: Path) -> socket.socket:
    s = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    s.bind(str(path))
    s.settimeout(0.0)
    return s


def _drain(s: socket.socket) -> list[str]:
    out = []
    while True:
        try:
            out.append(s.recv(4096).decode())
        except BlockingIOError:
            return out


def test_notifier_paths_abstract_namespace_and_watchdog_pid(tmp_path):
    assert not Notifier({}).enabled and Notifier({}).send(READY=1) is False
    s = _notify_socket(tmp_path / "n.sock")
    n = Notifier({"NOTIFY_SOCKET": str(tmp_path / "n.sock"), "WATCHDOG_USEC": "2000000"})
    assert n.watchdog_s == 2.0
    assert n.ready("HOLD") and n.watchdog() and n.stopping()
    assert _drain(s) == ["READY=1\nSTATUS=HOLD", "WATCHDOG=1", "STOPPING=1"]
    n.close()
    n.close()
    name = f"uvmsd-test-{os.getpid()}"
    a = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    a.bind("\0" + name)
    a.settimeout(0.0)
    assert Notifier({"NOTIFY_SOCKET": "@" + name}).status("x\ny")
    assert _drain(a) == ["STATUS=x y"]
    other = Notifier({"NOTIFY_SOCKET": "@" + name, "WATCHDOG_USEC": "100", "WATCHDOG_PID": "1"})
    assert other.watchdog_s == 0.0  # the watchdog is someone else's
    a.close()
    s.close()


def test_daemon_notifies_ready_watchdog_status_stopping(cfg, tmp_path):
    s = _notify_socket(tmp_path / "n.sock")
    s.settimeout(0.5)
    got: list[str] = []
    done = threading.Event()

    def receive():  # blocks in recv: like systemd, never busy; a slow start-up is waited for
        while True:
            try:
                got.append(s.recv(4096).decode())
            except TimeoutError:
                if done.is_set():  # the daemon has ended and nothing more came
                    return
            except OSError:
                return

    receiver = threading.Thread(target=receive)
    receiver.start()
    env = {"NOTIFY_SOCKET": str(tmp_path / "n.sock"), "WATCHDOG_USEC": "200000"}
    d = Daemon(_fast_cfg(cfg, priority=0), RunOptions(duration=0.8, telemetry=False,
                                                      signals=False, environ=env))
    d.run()
    done.set()
    receiver.join(10.0)
    s.close()
    ready = [i for i, m in enumerate(got) if m.startswith("READY=1")]
    assert ready, got
    assert got.count("WATCHDOG=1") >= 2  # every 0.1 s while healthy, after start-up
    assert any(m.startswith("STATUS=") and "HOLD" in m for m in got)
    assert got[-1].startswith("STOPPING=1")


def test_shore_commands_are_passed_on_far_more_often_than_the_status_line(cfg, monkeypatch):
    """The supervisor hands shore commands to the tick every SUPERVISOR_WAKE_S (20 ms), not at
    ``loop.status_rate_hz`` (here one status line per 4 s, which delayed commands by up to a
    status period): the polls of the link come tens of milliseconds apart, and a ``stop``
    offered at the third ends the run without waiting for a status line."""
    from uvmsd.daemon import daemon as daemon_module

    polls: list[float] = []
    real_open_link = daemon_module.open_link

    def open_link(*args, **kwargs):
        link, note = real_open_link(*args, **kwargs)

        def poll_command():
            polls.append(time.monotonic())
            return {"kind": "mode", "mode": "stop", "id": 1} if len(polls) == 3 else None

        link.poll_command = poll_command
        return link, note

    monkeypatch.setattr(daemon_module, "open_link", open_link)
    slow_status = dataclasses.replace(cfg, loop=dataclasses.replace(cfg.loop, status_rate_hz=0.25))
    s = Daemon(slow_status, RunOptions(duration=60.0, telemetry=False, signals=False)).run()
    assert s["exit_code"] == 0 and s["stop_reason"] == "stop command"
    gaps = np.diff(polls[:3])
    # measured 20-21 ms on an idle machine; 4 s (the status period) before the change
    assert len(polls) >= 3 and float(np.max(gaps)) < 1.0, gaps


# ---------------------------------------------------------------- signals (a real process)


def _spawn(*args):
    return spawn_daemon("--json", "--no-telemetry", *args, stdout=subprocess.PIPE,
                        stderr=subprocess.PIPE)


class _Log:
    """The daemon's stderr, read line by line on a thread (select on a buffered text pipe can
    miss a line already read ahead); ``wait`` for a line, ``text`` for all of it."""

    def __init__(self, proc):
        self.lines: queue.Queue[str] = queue.Queue()
        self.seen: list[str] = []
        self._reader = threading.Thread(target=self._read, args=(proc.stderr,), daemon=True)
        self._reader.start()

    def _read(self, stream) -> None:
        for line in stream:
            self.lines.put(line)

    def wait(self, text: str, timeout: float = 30.0) -> str:
        """The first new line that contains ``text`` (up to ``timeout`` s: generous for a
        loaded machine; fails the test otherwise)."""
        deadline = time.monotonic() + timeout
        while True:
            try:
                line = self.lines.get(timeout=max(deadline - time.monotonic(), 1e-3))
            except queue.Empty:
                raise AssertionError(f"no {text!r} in the daemon's log within {timeout:g} s: "
                                     f"{self.seen}") from None
            self.seen.append(line)
            if text in line:
                return line

    def text(self) -> str:
        """Everything the daemon logged (after it ended)."""
        self._reader.join(10.0)
        while not self.lines.empty():
            self.seen.append(self.lines.get())
        return "".join(self.seen)


def test_sigterm_stops_cleanly_with_exit_0():
    proc = _spawn("--mission", "demo")
    log = _Log(proc)
    log.wait("to=TRACK")  # the mission has started
    proc.send_signal(signal.SIGTERM)
    proc.wait(timeout=30)
    out, err = proc.stdout.read(), log.text()
    assert proc.returncode == 0, err
    s = json.loads(out)
    assert s["stop_reason"] == "SIGTERM" and s["final_mode"] == "STOPPING"
    assert s["mode"] == "TRACK" and s["last_command_safe"]
    assert s["stop_s"] <= 0.5 + 0.01  # hold + ramp within 0.5 s of loop time


def test_second_signal_aborts_at_once_with_the_safe_action():
    proc = _spawn()
    log = _Log(proc)
    proc.send_signal(signal.SIGINT)
    log.wait("to=STOPPING")  # the first one is handled (two pending would merge)
    proc.send_signal(signal.SIGINT)
    proc.wait(timeout=30)
    out, err = proc.stdout.read(), log.text()
    assert proc.returncode == 128 + signal.SIGINT, err
    s = json.loads(out)
    assert s["last_command_safe"] and s["stop_reason"] == "SIGINT"


# ---------------------------------------------------------------- CLI, timing, rt


def test_cli_run_json(capsys):
    assert main(["run", "--duration", "0.3", "--json", "--no-telemetry"]) == 0
    s = json.loads(capsys.readouterr().out)
    for key in SUMMARY_KEYS:
        assert key in s
    assert s["mode"] == "HOLD"


def test_cli_run_scenario_ends_with_it(capsys):
    assert main(["run", "--scenario", "reach", "--duration", "0.4", "--json",
                 "--no-telemetry"]) == 0
    s = json.loads(capsys.readouterr().out)
    assert s["scenario"] == "reach" and s["mode"] == "TRACK"


def test_wait_until_and_stats():
    deadline = time.monotonic_ns() + 2_000_000
    assert wait_until(deadline, 300_000) >= deadline
    stats = TimingStats(window=100)
    rng = np.random.default_rng(0)
    samples = rng.exponential(50.0, 5000)
    for x in samples:
        stats.record(x, 2 * x)
    run = stats.run_stats()
    assert abs(run["wake_p99_us"] - np.percentile(samples, 99)) <= 0.2
    assert run["wake_max_us"] == samples.max()
    assert abs(run["compute_p50_us"] - 2 * np.median(samples)) <= 0.2
    w = stats.window_stats()
    assert w["wake_max_us"] == samples[-100:].max()
    window = np.roll(stats.wake, -(stats.count % 100))  # the ring's order does not matter
    np.testing.assert_allclose([w["wake_p50_us"], w["wake_p99_us"]],
                               np.percentile(window, (50, 99)), rtol=1e-12)
    np.testing.assert_allclose([w["compute_p50_us"], w["compute_p99_us"]],
                               np.percentile(2 * samples[-100:], (50, 99)), rtol=1e-12)
    for n in (1, 2, 3):  # the first ticks of a run
        few = TimingStats(window=100)
        for x in samples[:n]:
            few.record(x, x)
        np.testing.assert_allclose(few.window_stats()["wake_p99_us"],
                                   np.percentile(samples[:n], 99), rtol=1e-12)
    assert percentiles(samples)["p50_us"] == pytest.approx(np.median(samples))
    stats.record(-3.0, 1e9)  # early or absurd values land in the end bins, never raise
    assert stats.run_stats()["compute_max_us"] == 1e9


def test_realtime_steps_report_instead_of_failing():
    for r in rt.thread_setup(1, (0,), 1):  # on this (test) thread; reverted below
        assert r.step in ("sched_fifo", "affinity", "timer_slack") and r.detail
    rt.normal_policy()
    os.sched_setaffinity(0, range(os.cpu_count() or 1))
    assert rt.thread_setup(0, (), 0) == []
    assert rt.thread_setup(1, (10_000,), 0)[-1].ok is False  # no such CPU: refused, reported
    rt.normal_policy()
    r = rt.lock_memory()
    assert r.step == "mlockall" and r.detail
    rt.unlock_memory()


def test_helper_threads_take_fifo_below_the_control_thread_and_give_it_back():
    """Every thread of the process (and so those they start later) SCHED_FIFO at the helper
    priority, then back to SCHED_OTHER; a refusal (no CAP_SYS_NICE) is reported and changes
    nothing."""
    release = threading.Event()
    helper = threading.Thread(target=release.wait, name="helper")
    helper.start()
    try:
        r = rt.helper_threads(3)
        assert r.step == "helper_fifo" and r.detail
        expected = os.SCHED_FIFO if r.ok else os.SCHED_OTHER
        assert os.sched_getscheduler(0) == expected
        assert os.sched_getscheduler(helper.native_id) == expected
        if r.ok:
            assert os.sched_getparam(helper.native_id).sched_priority == 3
            seen: list[int] = []
            later = threading.Thread(target=lambda: seen.append(os.sched_getscheduler(0)))
            later.start()  # started by a FIFO thread: inherits the policy
            later.join()
            assert seen == [os.SCHED_FIFO]
        rt.normal_threads()
        assert os.sched_getscheduler(0) == os.sched_getscheduler(helper.native_id) \
            == os.SCHED_OTHER
        assert rt.helper_threads(0).detail.startswith("off")
        assert os.sched_getscheduler(0) == os.SCHED_OTHER
    finally:
        release.set()
        helper.join()
        rt.normal_threads()


def test_the_helper_priority_must_be_below_the_control_thread_s(tmp_path):
    from uvmsd.config import parse_config

    text = DEFAULT_CONFIG.read_text().replace(
        "  slow_rate_hz: 50.0",
        "  slow_rate_hz: 50.0\n  realtime: {priority: 20, helper_priority: 20}", 1)
    with pytest.raises(ConfigError) as e:
        parse_config(text, "x.yaml")
    assert "loop.realtime.helper_priority" in str(e.value) and "below priority (20)" in str(
        e.value)


def test_executive_skips_whole_lost_periods(cfg):
    """A tick that blocks for 3.5 periods: one overrun, the lost deadlines skipped."""
    from uvmsd.daemon import DaemonTick, make_backend
    from uvmsd.model import build_model

    model = build_model(cfg.plant)
    backend = make_backend(cfg, model)
    backend.activate()
    tick = DaemonTick(model, cfg.control, cfg.loop, stop_after=0.3)
    real = tick.tick

    def slow_once(i, t, meas, _n=[0]):  # noqa: B006
        _n[0] += 1
        if _n[0] == 50:
            time.sleep(3.5 * tick.dt)
        return real(i, t, meas)

    tick.tick = slow_once
    realtime = dataclasses.replace(cfg.loop.realtime, priority=0)
    ex = Executive(backend, tick, cfg.loop.fast_rate_hz, realtime)
    ex.start()
    assert ex.join(10.0)
    assert ex.error is None
    assert ex.stats.overruns >= 1 and ex.stats.skipped >= 2
    backend.shutdown()
