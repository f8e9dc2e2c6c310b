"""The telemetry link as the daemon sees it: the real one (:mod:`uvmsd.telemetry`, a publisher
process fed through a shared-memory ring) when importable and enabled, else :class:`NullLink`
with the same interface, doing nothing."""

from __future__ import annotations

from typing import Any


class NullLink:
    """A disabled telemetry link; ``note`` says why it is off."""

    active = False
    dropped = 0

    def __init__(self, note: str):
        self.note = note

    def claim(self) -> None:
        return None

    def commit(self) -> None:
        pass

    def event(self, kind: str, **fields: Any) -> None:
        pass

    def status(self, d: dict) -> None:
        pass

    def timing(self, d: dict) -> None:
        pass

    def poll_command(self) -> None:
        return None

    def close(self, timeout: float = 2.0) -> None:
        pass


def open_link(cfg: Any, n: int, record_dir: str | None = None, enabled: bool | None = None):
    """The telemetry link for ``cfg`` (``enabled`` overrides ``cfg.telemetry.enabled``);
    returns ``(link, note)`` where ``note`` says what it is (not real-time)."""
    on = cfg.telemetry.enabled if enabled is None else enabled
    if not on:
        return NullLink("telemetry off"), "telemetry off"
    try:
        from ..telemetry import TelemetryLink
    except ImportError as e:
        note = f"telemetry unavailable (uvmsd.telemetry: {e})"
        return NullLink(note), note
    link = TelemetryLink.start(cfg, n, record_dir=record_dir)
    if not getattr(link, "active", True):
        return link, "telemetry disabled by the link"
    return link, "telemetry on" + (f", recording to {record_dir}" if record_dir else "")
