"""Real-time set-up, step by step; each step is optional and reports what the OS said.

- :func:`lock_memory` (process): ``mlockall(MCL_CURRENT | MCL_FUTURE)`` through ctypes, so no
  page fault stalls the loop (needs ``LimitMEMLOCK`` / CAP_IPC_LOCK).
- :func:`thread_setup` (call it ON the control thread): SCHED_FIFO for this thread only
  (``sched_setscheduler(0)`` acts on the calling thread; threads started later by it would
  inherit it, so it starts none), CPU affinity, timer slack.
- :func:`raise_priority` (call it on the main thread before any other starts): nice
  ``DAEMON_NICE`` for the calling thread and every thread and process it starts later (the
  drivers' receive threads, the telemetry publisher): a joint state that waits for a CPU behind
  other work on a loaded computer reaches the control thread stale.
- :func:`helper_threads` (before the control thread starts): SCHED_FIFO, below the control
  thread, for the process's other threads, which take the GIL the control thread needs.
- :func:`freeze_gc` (process, after start-up): ``gc.freeze()`` moves every object built so far
  out of the collector's reach and ``gc.disable()`` stops the cyclic collector, whose pauses are
  milliseconds; the tick creates no reference cycles, so reference counting frees everything.

A step that fails is reported (``ok = False`` with the reason), never fatal: the loop still runs,
only with worse timing.
"""

from __future__ import annotations

import contextlib
import ctypes
import ctypes.util
import gc
import os
import sys
import threading
from dataclasses import dataclass

MCL_CURRENT, MCL_FUTURE = 1, 2
DAEMON_NICE = -10  # CFS weight 9,548 against 1,024 for a process at the default nice 0
PR_SET_TIMERSLACK = 29


@dataclass(frozen=True)
class StepReport:
    """What one set-up step did: ``ok`` False when the OS refused (``detail`` says why)."""

    step: str
    ok: bool
    detail: str

    def as_dict(self) -> dict:
        return {"step": self.step, "ok": self.ok, "detail": self.detail}


def _libc() -> ctypes.CDLL:
    return ctypes.CDLL(ctypes.util.find_library("c") or None, use_errno=True)


def lock_memory() -> StepReport:
    """``mlockall(MCL_CURRENT | MCL_FUTURE)`` (not real-time; once, at start-up)."""
    if not sys.platform.startswith("linux"):
        return StepReport("mlockall", False, f"not supported on {sys.platform}")
    try:
        libc = _libc()
        if libc.mlockall(MCL_CURRENT | MCL_FUTURE) != 0:
            err = ctypes.get_errno()
            return StepReport("mlockall", False, f"{os.strerror(err)} (raise LimitMEMLOCK)")
    except (OSError, AttributeError) as e:
        return StepReport("mlockall", False, str(e))
    return StepReport("mlockall", True, "current and future pages locked")


def unlock_memory() -> None:
    """``munlockall()`` (tests and in-process runs that return to a caller)."""
    with contextlib.suppress(OSError, AttributeError):
        _libc().munlockall()


def thread_setup(priority: int, cpus: tuple[int, ...], timer_slack_ns: int) -> list[StepReport]:
    """SCHED_FIFO ``priority`` (0 = skip), affinity ``cpus`` (empty = skip) and the timer slack
    (0 = skip) of the CALLING thread (not real-time; once, on the control thread)."""
    out = []
    if priority > 0:
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
            out.append(StepReport("sched_fifo", True, f"SCHED_FIFO priority {priority}"))
        except (OSError, AttributeError) as e:
            why = getattr(e, "strerror", None) or str(e)
            out.append(StepReport("sched_fifo", False, f"{why} (raise LimitRTPRIO)"))
    if cpus:
        try:
            os.sched_setaffinity(0, set(cpus))
            out.append(StepReport("affinity", True, f"CPUs {sorted(cpus)}"))
        except (OSError, AttributeError) as e:
            out.append(StepReport("affinity", False, getattr(e, "strerror", None) or str(e)))
    if timer_slack_ns > 0 and sys.platform.startswith("linux"):
        try:
            if _libc().prctl(PR_SET_TIMERSLACK, ctypes.c_ulong(timer_slack_ns), 0, 0, 0) != 0:
                raise OSError(ctypes.get_errno(), os.strerror(ctypes.get_errno()))
            out.append(StepReport("timer_slack", True, f"{timer_slack_ns} ns"))
        except (OSError, AttributeError) as e:
            out.append(StepReport("timer_slack", False, getattr(e, "strerror", None) or str(e)))
    return out


def helper_threads(priority: int) -> StepReport:
    """SCHED_FIFO ``priority`` for every Python thread of the process now (the main thread, the
    drivers' receive and link threads) and so for the threads they start later (not
    real-time; once, before the control thread starts). A thread holding the GIL is then
    never preempted by another process's work while the control thread waits for the GIL:
    the GIL has no priority inheritance (seen with ``perf sched``: the supervisor, preempted
    by the telemetry process it had just woken, held the control thread 775 us past its
    deadline). :func:`normal_threads` undoes it."""
    if priority <= 0:
        return StepReport("helper_fifo", True, "off (loop.realtime.helper_priority 0)")
    ids = _thread_ids()
    try:
        for tid in ids:
            os.sched_setscheduler(tid, os.SCHED_FIFO, os.sched_param(priority))
    except (OSError, AttributeError) as e:
        normal_threads()
        why = getattr(e, "strerror", None) or str(e)
        return StepReport("helper_fifo", False, f"{why} (raise LimitRTPRIO)")
    return StepReport("helper_fifo", True, f"SCHED_FIFO priority {priority} for {len(ids)} "
                      "threads")


def normal_threads() -> None:
    """SCHED_OTHER again for every Python thread of the process (in-process runs that return
    to a caller)."""
    for tid in _thread_ids():
        with contextlib.suppress(OSError, AttributeError):
            os.sched_setscheduler(tid, os.SCHED_OTHER, os.sched_param(0))


def _thread_ids() -> list[int]:
    return [t.native_id for t in threading.enumerate() if t.native_id is not None]


def raise_priority(nice: int = DAEMON_NICE) -> StepReport:
    """Nice ``nice`` for the calling thread and the threads and processes it starts later,
    where it is lower than now (not real-time; once, before they start). :func:`set_nice`
    undoes it for in-process runs."""
    try:
        before = os.getpriority(os.PRIO_PROCESS, 0)
        os.setpriority(os.PRIO_PROCESS, 0, min(nice, before))
    except OSError as e:
        return StepReport("nice", False, f"{e.strerror or e} (raise LimitNICE)")
    return StepReport("nice", True, f"nice {min(nice, before)} (was {before})")


def get_nice() -> int:
    """The calling thread's nice value."""
    return os.getpriority(os.PRIO_PROCESS, 0)


def set_nice(nice: int) -> None:
    """Back to nice ``nice`` for the calling thread (in-process runs that return to a caller)."""
    with contextlib.suppress(OSError):
        os.setpriority(os.PRIO_PROCESS, 0, nice)


def normal_policy() -> None:
    """Back to SCHED_OTHER for the calling thread (tests and benchmarks that reuse a thread)."""
    with contextlib.suppress(OSError, AttributeError):
        os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))


def freeze_gc() -> StepReport:
    """``gc.freeze()`` then ``gc.disable()`` (not real-time; after start-up)."""
    gc.collect()
    gc.freeze()
    gc.disable()
    return StepReport("gc_freeze", True, f"{gc.get_freeze_count()} objects frozen, gc off")


def thaw_gc() -> None:
    """Undo :func:`freeze_gc` (in-process runs that return to a caller)."""
    gc.unfreeze()
    gc.enable()
