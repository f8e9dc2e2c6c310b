"""The controller interface and what the controllers with Python orchestration share (the
fixed-base baseline): the held vehicle P controller (Eq. 48), the posture task, soft joint
limits, torque saturation and the safe output, on the compiled core's laws
(:mod:`uvmsd.control.laws`). The two-time-scale law is compiled whole
(:class:`~uvmsd.control.two_time_scale.TwoTimeScaleController`, the same interface).

The loop calls, on the control thread (all real-time):

- ``reset(estimate, reference)`` once before the first tick (captures ``q_0``, ``eta_d``...);
- ``update_slow(t, estimate, data)`` every slow tick (default 50 Hz): computes and holds
  ``tau_v`` and ``u_slow`` (the baseline has no ``u_slow``: zero);
- ``update_fast(t, estimate, reference, data) -> ControlOutput`` every fast tick (500 Hz).

``data`` is the loop's one ``evaluate`` of the tick, at the estimated state. Neither update
raises: a non-finite input or result, or any numerical failure, gives the safe output (zero
joint torque, zero vehicle wrench when the vehicle controller is on) with ``fault`` set, and
is counted.
"""

from __future__ import annotations

import math
from typing import ClassVar

import numpy as np

from uvmsd.model import ModelData, UvmsModel, _core

from .laws import TaskIntegral, limits, vehicle_wrench
from .linalg import finite
from .settings import ControlSettings
from .types import ControlOutput, StateEstimate, ToolReference


def as6(values: tuple[float, ...]) -> np.ndarray:
    """A read-only 6-vector of gains."""
    a = np.array(values, dtype=float)
    a.setflags(write=False)
    return a


def safe_output(n: int, passive: bool) -> ControlOutput:
    """Zero joint torque (and zero vehicle wrench unless passive), flagged as a fault."""
    return ControlOutput(tau_m=np.zeros(n), tau_v=None if passive else np.zeros(6),
                         u_fast=np.zeros(n), u_slow=np.zeros(n), u=np.zeros(n), fault=True)


class Controller:
    """Base of the controllers with Python orchestration; subclasses implement ``_reset``,
    ``_slow`` and ``_fast``.

    Counters (since ``reset``): ``ticks`` (fast ticks), ``saturation_count`` (ticks with a
    torque clipped to ``model.tau_max``), ``joint_limit_count`` (ticks where the soft joint
    limits changed ``u``), ``u_slow_saturation_count`` (slow ticks with ``u_slow`` at its
    norm limit), ``fault_count`` (safe outputs); ``last_fault`` says why the last one happened.
    """

    name: ClassVar[str] = ""

    def __init__(self, model: UvmsModel, settings: ControlSettings):
        self.model = model
        self.settings = settings
        n = model.n
        self.K_P = as6(settings.K_P)
        self.K_D = as6(settings.K_D)
        self.integral = TaskIntegral(as6(settings.K_I), settings.integral_limit)
        self._t_fast = math.nan
        self.K_v = as6(settings.K_v)
        self.K_vd = as6(settings.K_vd)
        self.K_p = as6(settings.K_p)
        self.task_rows = 6 if settings.task == "pose" else 3
        if settings.q_0 is not None and len(settings.q_0) != n:
            raise ValueError(f"q_0: expected {n} values (one per joint), found {len(settings.q_0)}")
        self.q_0 = np.zeros(n)
        self.eta_d = np.array(settings.eta_d, dtype=float)
        self.tau_v: np.ndarray | None = None if settings.passive else np.zeros(6)
        # no slow joint task here: u_slow stays zero and its flags False (the daemon reads them)
        self.u_slow = np.zeros(n)
        self.u_slow_saturated = False
        self.u_slow_active = False
        self._limits = limits(model, settings)
        self._finisher = _core.Finish(n)
        self._zero_n = np.zeros(n)
        self._reset_counters()

    def _reset_counters(self) -> None:
        self.ticks = 0
        self.saturation_count = 0
        self.joint_limit_count = 0
        self.u_slow_saturation_count = 0
        self.fault_count = 0
        self.last_fault = ""

    # ------------------------------------------------------------------ interface

    def reset(self, estimate: StateEstimate, reference: ToolReference) -> None:
        """Start a run at ``estimate`` (not real-time critical): the posture ``q_0`` (unless
        configured), ``eta_d`` (when ``eta_d_source`` is ``reset``), held terms and counters."""
        s = self.settings
        self.q_0[:] = estimate.q if s.q_0 is None else s.q_0
        if s.eta_d_source == "reset":
            self.eta_d[:] = estimate.eta
        self.integral.reset()
        self._t_fast = math.nan
        self.tau_v = None if s.passive else self._vehicle_wrench(estimate, None)
        self._reset_counters()
        self._reset(estimate)

    def update_slow(self, t: float, estimate: StateEstimate, data: ModelData) -> None:
        """Slow tick (real-time): compute and hold ``tau_v`` (Eq. 48) and the slow terms.

        On a non-finite result the held terms are zeroed and the fault counted."""
        try:  # no numpy warning to silence: Eq. 48 and the inverse are compiled
            if not self.settings.passive:
                self.tau_v = self._vehicle_wrench(estimate, data)
            self._slow(estimate, data)
            if self.tau_v is not None and not finite(self.tau_v):
                self._hold_safe("non-finite slow terms")
        except Exception as e:  # real-time path: a status, never a raise
            self._hold_safe(f"update_slow: {type(e).__name__}: {e}")

    def update_fast(
        self, t: float, estimate: StateEstimate, reference: ToolReference, data: ModelData
    ) -> ControlOutput:
        """Fast tick (real-time): the joint torques; never raises (see module doc)."""
        self.ticks += 1
        self.dt = 0.0 if math.isnan(self._t_fast) else min(max(t - self._t_fast, 0.0), 0.1)
        self._t_fast = t
        try:
            with np.errstate(all="ignore"):
                if not finite(estimate.eta, estimate.nu, estimate.q, estimate.qdot):
                    return self._safe_output("non-finite state estimate")
                out = self._fast(estimate, reference, data)
        except Exception as e:  # real-time path: a status, never a raise
            return self._safe_output(f"update_fast: {type(e).__name__}: {e}")
        return out

    # ------------------------------------------------------------------ for subclasses

    def _reset(self, estimate: StateEstimate) -> None:
        """Subclass part of ``reset``."""

    def _slow(self, estimate: StateEstimate, data: ModelData) -> None:
        """Subclass part of ``update_slow``."""

    def _fast(
        self, estimate: StateEstimate, reference: ToolReference, data: ModelData
    ) -> ControlOutput:
        raise NotImplementedError

    def _posture(self, estimate: StateEstimate) -> np.ndarray:
        """Posture acceleration ``-K (q - q_0) - D qdot`` for the task null space, zero when the
        task uses every joint."""
        if self.task_rows >= self.model.n:
            return self._zero_n
        s = self.settings
        return -s.posture_K * (estimate.q - self.q_0) - s.posture_D * estimate.qdot

    def _finish(
        self, u_fast: np.ndarray, estimate: StateEstimate, M: np.ndarray, b: np.ndarray
    ) -> ControlOutput:
        """Soft joint limits on ``u = u_fast``, torque ``tau = M u + b`` + friction, the torque
        limit and the output (compiled ``Finish``); ``u`` in the output is the ``q_ddot`` the
        model predicts for the torque sent."""
        f = self._finisher
        if not f(self._limits, u_fast, estimate.q, estimate.qdot, M, b):
            return self._safe_output("non-finite torque")
        saturated, limited = f.torque_saturated, f.joint_limited
        self.saturation_count += saturated
        self.joint_limit_count += limited
        return ControlOutput(
            tau_m=f.tau_m.copy(),
            tau_v=None if self.tau_v is None else self.tau_v.copy(),
            u_fast=u_fast,
            u_slow=self.u_slow.copy(),
            saturated=saturated or limited,
            u=f.u.copy(),
            torque_saturated=saturated,
            joint_limited=limited,
        )

    def _vehicle_wrench(self, estimate: StateEstimate, data: ModelData | None) -> np.ndarray:
        """Eq. 48 (with the damping ``K_vd``, or Eq. 66's ``K_p`` and ``M11`` of ``data``) at
        the estimate. Zero when only the reaction feed-forward is on."""
        if not self.settings.vehicle_feedback:
            return np.zeros(6)
        return vehicle_wrench(estimate.eta, self.eta_d, estimate.nu, self.K_v, self.K_vd,
                              self.K_p, None if data is None else data.M11)

    def _hold_safe(self, why: str) -> None:
        if self.tau_v is not None:
            self.tau_v = np.zeros(6)
        self.fault_count += 1
        self.last_fault = why

    def _safe_output(self, why: str) -> ControlOutput:
        self.fault_count += 1
        self.last_fault = why
        return safe_output(self.model.n, self.settings.passive)
