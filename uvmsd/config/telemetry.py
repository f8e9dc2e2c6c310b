"""The `telemetry` section of the config."""

from __future__ import annotations

from uvmsd.config.engine import Section, param, section


@section
class TelemetryConfig(Section):
    """Telemetry (zenoh) and recording (MCAP)."""

    enabled: bool = param(True)
