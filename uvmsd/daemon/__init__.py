"""The daemon (`uvmsd run`): a real-time multirate loop with modes, watchdogs and safety.

- :mod:`.tick`: :class:`DaemonTick`, modes, watchdogs, reference and torque safety around the
  control tick :class:`~uvmsd.control.step.ControlStep` (no clock, no thread: testable in
  lock-step);
- :mod:`.executive`: :class:`Executive`, the control thread running the one loop of every run
  (:class:`~uvmsd.control_loop.ControlLoop`) on absolute deadlines;
- :mod:`.daemon`: :class:`Daemon`, set-up, supervisor, signals, sd_notify, summary;
- :mod:`.modes`, :mod:`.safety`, :mod:`.rt`, :mod:`.notify`, :mod:`.mission`,
  :mod:`.link`.
"""

from __future__ import annotations

from .daemon import Daemon, RunOptions, make_backend
from .executive import Executive
from .mission import Mission, load_mission, mission_names
from .modes import TRANSITIONS, Flag, Mode, ModeMachine
from .notify import Notifier
from .tick import DaemonTick

__all__ = [
    "TRANSITIONS",
    "Daemon",
    "DaemonTick",
    "Executive",
    "Flag",
    "Mission",
    "Mode",
    "ModeMachine",
    "Notifier",
    "RunOptions",
    "load_mission",
    "make_backend",
    "mission_names",
]
