"""The simulated hardware's share of the CPU.

The sim-server (plant, MIT nodes, autopilot), the CAN hub and the fault rig's buses stand for
hardware, which a busy computer never slows down: MIT nodes drop to zero torque 0.1 s after
their last command, and a plant process that is preempted steps late and then skips, so the
daemon under test sees an arm whose time runs unevenly. Over the HIL loopback that alone made
the tool hold go into a growing ~3 Hz oscillation within seconds (docs/motion.md): the same
controller in lock-step is stable with joint states 8 ticks old and torques 8 ticks late. So
each of these processes asks at start, before it starts any thread (threads inherit it), for
SCHED_FIFO at ``priority`` (below the daemon's control thread, 80 by default: the daemon under
test keeps the first claim on a core), where the OS allows it (root, or ``CAP_SYS_NICE`` /
``RLIMIT_RTPRIO``), else for nice ``HARDWARE_NICE``. Each sleeps every period, and Linux's RT
throttling keeps 5 % of each second for everything else.
"""

from __future__ import annotations

import os

HARDWARE_NICE = -10  # the CFS weight of 9,548 against 1,024 for a process at the default 0
PLANT_PRIORITY = 70  # SCHED_FIFO: the sim-server (plant and nodes)
BUS_PRIORITY = 60  # SCHED_FIFO: the CAN hub and the fault rig's buses


def as_hardware(priority: int) -> str:
    """Run this thread (and the threads it starts later) as simulated hardware: SCHED_FIFO at
    ``priority``, else nice ``HARDWARE_NICE``; what it got ("" where neither is allowed)."""
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
        return f"SCHED_FIFO {priority}"
    except (OSError, AttributeError):
        pass
    try:
        os.setpriority(os.PRIO_PROCESS, 0, min(HARDWARE_NICE, os.getpriority(
            os.PRIO_PROCESS, 0)))
    except OSError:
        return ""
    return f"nice {HARDWARE_NICE}"
