"""Strict typed YAML configuration (docs/config.md).

``load_config(path)`` reads a file into a frozen :class:`Config`; every problem in the file is
reported at once in a :class:`~uvmsd.errors.ConfigError`, one line each:
``FILE:LINE: key.path: expected <form>, found <what>``.
"""

from __future__ import annotations

import dataclasses
import os

from uvmsd.config.engine import Issue, Section, array, param, parse_yaml, read_text, section
from uvmsd.config.schema import (
    DH,
    BackendConfig,
    Body,
    CanBus,
    CanConfig,
    CanJoint,
    Config,
    Environment,
    JointLimits,
    Link,
    LoopConfig,
    Manipulator,
    MavlinkConfig,
    Plant,
    Pose,
    TelemetryConfig,
    Thruster,
    Vehicle,
)
from uvmsd.config.summary import format_summary, summary
from uvmsd.errors import ConfigError

__all__ = [
    "DH",
    "BackendConfig",
    "Body",
    "CanBus",
    "CanConfig",
    "CanJoint",
    "Config",
    "ConfigError",
    "Environment",
    "Issue",
    "JointLimits",
    "Link",
    "LoopConfig",
    "Manipulator",
    "MavlinkConfig",
    "Plant",
    "Pose",
    "Section",
    "TelemetryConfig",
    "Thruster",
    "Vehicle",
    "array",
    "format_summary",
    "load_config",
    "param",
    "parse_config",
    "parse_yaml",
    "section",
    "summary",
]


def parse_config(text: str, filename: str) -> Config:
    """Parse YAML ``text`` into a Config; ``filename`` names it in problems and ``source``."""
    return dataclasses.replace(parse_yaml(Config, text, filename), source=filename)


def load_config(path: str | os.PathLike[str]) -> Config:
    """Read and parse a config file; raise ConfigError listing every problem."""
    filename = os.fspath(path)
    return parse_config(read_text(filename), filename)
