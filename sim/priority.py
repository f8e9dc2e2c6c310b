"""The simulated hardware's share of the CPU.

The sim-server (plant, MIT nodes, autopilot), the CAN hub and the fault rig's buses stand for
hardware, which a busy computer never slows down: MIT nodes drop to zero torque 0.1 s after
their last command, so a starved node process lets the simulated arm fall limp, a fault of the
machine and not of the daemon under test. Each of these processes raises its own priority at
start where the OS allows it (root, or ``CAP_SYS_NICE``/``RLIMIT_NICE``), before it starts any
thread, so that every thread inherits it (Linux keeps a nice value per thread).
"""

from __future__ import annotations

import os

HARDWARE_NICE = -10  # the CFS weight of 9,548 against 1,024 for a process at the default 0


def as_hardware() -> bool:
    """Raise this thread's priority (and that of the threads it starts later) to
    ``HARDWARE_NICE``; False, changing nothing, where that is not allowed."""
    try:
        os.setpriority(os.PRIO_PROCESS, 0, min(HARDWARE_NICE, os.getpriority(
            os.PRIO_PROCESS, 0)))
    except OSError:
        return False
    return True
