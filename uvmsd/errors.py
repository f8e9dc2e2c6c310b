"""One error tree for the whole daemon (STYLE.md habit 7)."""

from __future__ import annotations


class UvmsError(Exception):
    """Base of every error uvmsd raises on purpose."""


class ConfigError(UvmsError):
    """A configuration file is invalid; ``problems`` holds every problem found, one line each."""

    def __init__(self, problems: list[str]):
        self.problems = list(problems)
        super().__init__("\n".join(self.problems))


class ModelError(UvmsError):
    """The plant cannot be modelled (e.g. an impossible kinematic chain or a singular inertia)."""


class DriverError(UvmsError):
    """A hardware driver (MAVLink, CAN) failed."""


class DriverTimeout(DriverError):
    """A hardware driver did not answer in time."""


class ProcessError(UvmsError, RuntimeError):
    """A helper process (a benchmark's daemon, sim-server, CAN hub or bus simulator) did not
    start, answer or stop as expected."""
