"""The `loop` section of the config."""

from __future__ import annotations

from collections.abc import Iterator

from uvmsd.config.engine import Issue, Section, param, section


@section
class LoopConfig(Section):
    """Multirate cyclic executive: fast manipulator task, slow vehicle task every k-th tick."""

    fast_rate_hz: float = param(500.0, ge=1, le=1000, unit="Hz")
    slow_rate_hz: float = param(50.0, gt=0, unit="Hz")

    @property
    def slow_every(self) -> int:
        """Fast ticks per slow tick, k = fast_rate_hz / slow_rate_hz."""
        return round(self.fast_rate_hz / self.slow_rate_hz)

    def validate(self) -> Iterator[Issue]:
        ratio = self.fast_rate_hz / self.slow_rate_hz
        if ratio < 1 - 1e-9 or abs(ratio - round(ratio)) > 1e-9 * ratio:
            yield Issue(
                ("slow_rate_hz",),
                f"fast_rate_hz ({self.fast_rate_hz:g}) divided by an integer >= 1",
                f"{self.slow_rate_hz:g} (ratio {ratio:.4g})",
            )
