"""Seeded external disturbances on the vehicle: a periodic wave wrench and band-limited noise.

Both are wrenches ``[F; M]`` at the body origin in inertial (NED) axes, functions of time only
(so they do not depend on the plant step); the backend rotates them into body axes. The ocean
current is not here: it is part of the plant (``environment.current``, docs/conventions.md).

Wave: ``F(t) = F_0 cos(2 pi t / T) d`` along the unit ``d``. Its impulse over every period is
zero, and a passive vehicle of effective mass ``m`` (rigid + added) starting at rest at
``t = 0`` oscillates as ``x(t) = F_0 / (m w^2) (1 - cos w t)`` without drifting (``w = 2 pi /
T``, damping neglected), so ``F_0 = A m w^2`` moves it by about ``+-A`` about ``A d``.

Random: per axis a sum of K sinusoids with frequencies drawn uniformly in ``[f_lo, f_hi]`` and
random phases, amplitudes ``rms sqrt(2 / K)`` so the wrench has the given RMS; band-limited,
zero mean, smooth, reproducible from the seed.

The wrench is evaluated in the compiled core (``cpp/sim.cpp``, ``_core.Disturbance``), at every
plant step by the backend's ``_core.advance``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from uvmsd.model import _core


@dataclass(frozen=True)
class WaveSpec:
    """Periodic wave force: displacement amplitude (m) of the passive vehicle, period (s),
    direction (NED, normalized), or an explicit force amplitude (N) instead."""

    amplitude_m: float = 0.1
    period_s: float = 6.0
    direction: tuple[float, float, float] = (1.0, 0.0, 0.0)
    force_n: float | None = None


@dataclass(frozen=True)
class RandomSpec:
    """Band-limited random wrench: RMS per force axis (N) and moment axis (N m), band (Hz)."""

    rms_force_n: tuple[float, float, float] = (2.0, 2.0, 1.0)
    rms_moment_nm: tuple[float, float, float] = (0.0, 0.0, 0.0)
    band_hz: tuple[float, float] = (0.05, 0.5)
    components: int = 16


def wave_force_amplitude(amplitude_m: float, mass_kg: float, period_s: float) -> float:
    """``F_0 = A m (2 pi / T)^2`` (N): the force that moves a free mass ``m`` by ``+-A``."""
    w = 2.0 * math.pi / period_s
    return amplitude_m * mass_kg * w * w


class Disturbance:
    """The sum of an optional wave and an optional random wrench; ``wrench(t)`` (NED, N, N m).

    ``mass_kg`` is the vehicle's effective mass along the wave (for ``WaveSpec.amplitude_m``).
    """

    def __init__(
        self,
        wave: WaveSpec | None,
        random: RandomSpec | None,
        mass_kg: float,
        rng: np.random.Generator,
    ):
        self.wave = wave
        self.random = random
        self.wave_force_n = 0.0
        direction = np.zeros(3)
        if wave is not None:
            d = np.asarray(wave.direction, float)
            direction = d / np.linalg.norm(d)
            self.wave_force_n = (
                float(wave.force_n)
                if wave.force_n is not None
                else wave_force_amplitude(wave.amplitude_m, mass_kg, wave.period_s)
            )
        omega = phase = amp = np.zeros((6, 0))
        if random is not None:
            K = int(random.components)
            lo, hi = random.band_hz
            omega = 2.0 * math.pi * rng.uniform(lo, hi, (6, K))
            phase = rng.uniform(0.0, 2.0 * math.pi, (6, K))
            rms = np.r_[random.rms_force_n, random.rms_moment_nm].astype(float)
            amp = np.repeat((rms * math.sqrt(2.0 / K))[:, None], K, axis=1)
        period = 0.0 if wave is None else float(wave.period_s)
        self.core = _core.Disturbance(self.wave_force_n, period, direction, omega, phase, amp)

    @property
    def active(self) -> bool:
        """True when any disturbance is configured."""
        return self.core.active

    def wrench(self, t: float) -> np.ndarray:
        """Disturbance wrench at time ``t`` (s): ``[F; M]`` at the body origin, NED axes."""
        return self.core.wrench(float(t))
