"""The loop's prepare step: the backend's work before a tick runs ahead of the last spin (the
simulated plant integrates there), and changes nothing of what the tick reads."""

from __future__ import annotations

import time

import numpy as np

from sim.backend import SimBackend, SimOptions
from sim.disturbance import WaveSpec
from uvmsd.backend import Command
from uvmsd.control_loop import ControlLoop, LockStep, RealTime
from uvmsd.timing import TimingStats, wait_until


def test_wait_until_prepares_before_the_spin_and_a_late_prepare_makes_a_late_wake():
    calls = []
    deadline = time.monotonic_ns() + 3_000_000
    woke = wait_until(deadline, 1_000_000, before=lambda t: calls.append((t, time.monotonic_ns())))
    assert woke >= deadline and len(calls) == 1
    t, when = calls[0]
    assert t == deadline * 1e-9 and when < deadline  # called with the deadline, ahead of it

    deadline = time.monotonic_ns() + 1_000_000
    woke = wait_until(deadline, 500_000, before=lambda t: time.sleep(2e-3))
    assert woke >= deadline + 1_000_000  # the wake-up error shows a prepare that ran long


def _sim(model) -> SimBackend:
    wave = WaveSpec(0.3, 4.0, (1.0, 0.0, 0.0))
    return SimBackend(model, SimOptions(plant_rate_hz=1000.0, seed=3, wave=wave))


def test_a_prepared_read_is_the_read_alone(model):
    """The plant advanced by ``prepare(t)`` and then read at ``t`` (or a little later, as the
    real-time loop does) gives the measurements of the read alone, to the bit."""
    dt = 2e-3
    rng = np.random.default_rng(0)
    a, b = _sim(model), _sim(model)
    with a, b:
        for i in range(400):
            t = i * dt
            b.prepare(t)
            ma, mb = a.read(t, dt), b.read(t + 1e-7, dt)
            for x, y in ((ma.joints.q, mb.joints.q), (ma.joints.qdot, mb.joints.qdot),
                         (ma.vehicle.eta, mb.vehicle.eta), (ma.vehicle.nu, mb.vehicle.nu)):
                np.testing.assert_array_equal(x, y)
            np.testing.assert_equal(  # nan until the first vehicle message
                (ma.vehicle.attitude_stamp, ma.vehicle.position_stamp),
                (mb.vehicle.attitude_stamp, mb.vehicle.position_stamp))
            tau = rng.uniform(-2.0, 2.0, model.n)
            a.write(t, dt, Command(tau))
            b.write(t, dt, Command(tau))
        np.testing.assert_array_equal(a.plant.qpin, b.plant.qpin)


class _Recorder:
    """A tick that notes the time of each tick; the backend's calls are noted by the spy."""

    finished = False

    def __init__(self, n: int, log: list):
        self.n, self.log = n, log

    def tick(self, i, t, meas):
        self.log.append(("tick", t))
        return Command(np.zeros(self.n))

    def safe_command(self):
        return Command(np.zeros(self.n))


def _spy(backend: SimBackend, log: list) -> SimBackend:
    prepare, read = backend.prepare, backend.read
    backend.prepare = lambda t: (log.append(("prepare", t)), prepare(t))[1]
    backend.read = lambda t, dt: (log.append(("read", t)), read(t, dt))[1]
    return backend


def test_the_loop_prepares_each_tick_before_reading_it(model):
    for clock in (LockStep(500.0, 20), RealTime(500.0, spin_us=300.0)):
        log: list = []
        backend = _spy(_sim(model), log)
        tick = _Recorder(model.n, log)
        loop = ControlLoop(backend, tick, clock, TimingStats(1))
        if isinstance(clock, RealTime):
            loop.record = lambda i, wake, compute, loop=loop: loop.stop() if i == 19 else None
        with backend:
            loop.run()
        kinds = [k for k, _ in log]
        assert kinds == ["prepare", "read", "tick"] * 20
        for k in range(20):
            (_, tp), (_, tr), (_, tt) = log[3 * k: 3 * k + 3]
            assert tr == tt and 0.0 <= tr - tp < 1e-3  # the read at the wake, just after
