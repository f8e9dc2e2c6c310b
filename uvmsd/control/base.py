"""The controller interface and what every controller shares: the held vehicle P controller
(Eq. 48), the posture task, soft joint limits, torque saturation and the safe output.

The loop calls, on the control thread (all real-time):

- ``reset(estimate, reference)`` once before the first tick (captures ``q_0``, ``eta_d``...);
- ``update_slow(t, estimate, data)`` every slow tick (default 50 Hz): computes and holds
  ``tau_v`` and ``u_slow``;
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

from uvmsd.model import ModelData, UvmsModel

from .laws import (
    TaskIntegral,
    joint_acceleration_bounds,
    posture_acceleration,
    vehicle_wrench,
    vehicle_wrench_eq66,
)
from .settings import ControlSettings
from .types import ControlOutput, StateEstimate, ToolReference


def _finite(*arrays: np.ndarray) -> bool:
    """True when every entry is finite (and no square overflows: |x| < ~1e154)."""
    return math.isfinite(sum(float(a @ a) for a in arrays))


def _as6(values: tuple[float, ...]) -> np.ndarray:
    a = np.array(values, dtype=float)
    a.setflags(write=False)
    return a


class Controller:
    """Base of the controllers; subclasses implement ``_reset``, ``_slow`` and ``_fast``.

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
        self.K_P = _as6(settings.K_P)
        self.K_D = _as6(settings.K_D)
        self.integral = TaskIntegral(_as6(settings.K_I), settings.integral_limit)
        self._t_fast = math.nan
        self.K_d = _as6(settings.K_d)
        self.K_v = _as6(settings.K_v)
        self.K_vd = _as6(settings.K_vd)
        self.K_p = _as6(settings.K_p)
        self.task_rows = 6 if settings.task == "pose" else 3
        if settings.q_0 is not None and len(settings.q_0) != n:
            raise ValueError(f"q_0: expected {n} values (one per joint), found {len(settings.q_0)}")
        self.q_0 = np.zeros(n)
        self.eta_d = np.array(settings.eta_d, dtype=float)
        self.tau_v: np.ndarray | None = None if settings.passive else np.zeros(6)
        self.u_slow = np.zeros(n)
        self.u_slow_saturated = False
        self.u_slow_active = False
        self._mu = np.zeros(6 + n)
        self._zero_n = np.zeros(n)
        self._zero6 = np.zeros(6)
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
        self.u_slow[:] = 0.0
        self.u_slow_saturated = False
        self.integral.reset()
        self._t_fast = math.nan
        self.tau_v = None if s.passive else self._vehicle_wrench(estimate, None)
        self._reset_counters()
        self._reset(estimate, reference)

    def update_slow(self, t: float, estimate: StateEstimate, data: ModelData) -> None:
        """Slow tick (real-time): compute and hold ``tau_v`` (Eq. 48) and the slow terms.

        On a non-finite result the held terms are zeroed and the fault counted."""
        try:
            with np.errstate(all="ignore"):
                if not self.settings.passive:
                    self.tau_v = self._vehicle_wrench(estimate, data)
                self._slow(t, estimate, data)
            held = self.u_slow if self.tau_v is None else np.concatenate((self.u_slow, self.tau_v))
            if not np.isfinite(held).all():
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
                if not _finite(estimate.eta, estimate.nu, estimate.q, estimate.qdot):
                    return self._safe_output("non-finite state estimate")
                out = self._fast(t, estimate, reference, data)
        except Exception as e:  # real-time path: a status, never a raise
            return self._safe_output(f"update_fast: {type(e).__name__}: {e}")
        return out

    # ------------------------------------------------------------------ for subclasses

    def _reset(self, estimate: StateEstimate, reference: ToolReference) -> None:
        """Subclass part of ``reset``."""

    def _slow(self, t: float, estimate: StateEstimate, data: ModelData) -> None:
        """Subclass part of ``update_slow``."""

    def _fast(
        self, t: float, estimate: StateEstimate, reference: ToolReference, data: ModelData
    ) -> ControlOutput:
        raise NotImplementedError

    def _mu_of(self, estimate: StateEstimate) -> np.ndarray:
        """``mu = [nu; qdot]`` in a reused buffer."""
        self._mu[:6] = estimate.nu
        self._mu[6:] = estimate.qdot
        return self._mu

    def _posture(self, estimate: StateEstimate) -> np.ndarray:
        """Posture acceleration for the task null space, zero when the task uses every joint."""
        if self.task_rows >= self.model.n:
            return self._zero_n
        s = self.settings
        return posture_acceleration(estimate.q, estimate.qdot, self.q_0, s.posture_K, s.posture_D)

    def _finish(
        self,
        u_fast: np.ndarray,
        u_slow: np.ndarray,
        estimate: StateEstimate,
        M: np.ndarray,
        b: np.ndarray,
    ) -> ControlOutput:
        """Soft joint limits on ``u = u_fast + u_slow``, torque ``tau = M u + b``, the torque
        limit and the output; ``u`` in the output is the ``q_ddot`` the model predicts for the
        torque sent (``M^-1 (tau - b)``, differs from ``u_fast + u_slow`` when limited)."""
        model, s = self.model, self.settings
        u = u_fast + u_slow
        lo, hi = joint_acceleration_bounds(
            estimate.q, estimate.qdot, model.q_min, model.q_max, model.qdot_max,
            s.joint_position_margin, s.joint_limit_time,
        )
        u_lim = np.minimum(np.maximum(u, lo), hi)
        limited = bool((u_lim != u).any())
        b = b + self._friction(estimate.qdot + s.friction_lookahead * u_lim)
        tau = M @ u_lim + b
        if not _finite(tau, u_fast):
            return self._safe_output("non-finite torque")
        tau_c = np.minimum(np.maximum(tau, -model.tau_max), model.tau_max)
        saturated = bool((tau_c != tau).any())
        if saturated:
            u_lim = np.linalg.solve(M, tau_c - b)
            self.saturation_count += 1
        if limited:
            self.joint_limit_count += 1
        tau_v = None if self.tau_v is None else self.tau_v.copy()
        return ControlOutput(
            tau_m=tau_c,
            tau_v=tau_v,
            u_fast=u_fast,
            u_slow=u_slow.copy(),
            saturated=saturated or limited,
            u_slow_saturated=self.u_slow_saturated,
            u=u_lim,
            torque_saturated=saturated,
            joint_limited=limited,
            u_slow_active=self.u_slow_active,
        )

    def _vehicle_wrench(self, estimate: StateEstimate, data: ModelData | None) -> np.ndarray:
        """Eq. 48 (with the optional damping ``K_vd``) at the estimate; with Eq. 66's ``K_p``
        the gain is ``M11 J_v^-1 K_p`` (``M11`` of ``data``; zero before the first slow tick).
        Zero when only the reaction feed-forward is on."""
        s = self.settings
        if not s.vehicle_feedback:
            return np.zeros(6)
        if not any(s.K_p):
            return vehicle_wrench(estimate.eta, self.eta_d, self.K_v, estimate.nu, self.K_vd)
        if data is None:
            return np.zeros(6)
        tau_v = vehicle_wrench_eq66(estimate.eta, self.eta_d, self.K_p, data.M11)
        return tau_v + vehicle_wrench(estimate.eta, self.eta_d, self._zero6, estimate.nu, self.K_vd)

    def _friction(self, qdot: np.ndarray) -> np.ndarray:
        """Joint friction feed-forward ``F_v qdot + F_c tanh(qdot / v_s)`` (N m) at the velocity
        the arm is about to have: computed torque cancels the model, and a wrist link of
        ~0.005 kg m^2 would otherwise need ~40 rad/s^2 of tracking error to break 0.2 N m of
        Coulomb friction (an extension of Eq. 54; zero coefficients switch it off)."""
        s = self.settings
        return s.friction_viscous * qdot + s.friction_coulomb * np.tanh(qdot / s.friction_velocity)

    def _hold_safe(self, why: str) -> None:
        self.u_slow[:] = 0.0
        if self.tau_v is not None:
            self.tau_v = np.zeros(6)
        self.fault_count += 1
        self.last_fault = why

    def _safe_output(self, why: str) -> ControlOutput:
        """Zero joint torque (and zero vehicle wrench unless passive), flagged as a fault."""
        self.fault_count += 1
        self.last_fault = why
        n = self.model.n
        return ControlOutput(
            tau_m=np.zeros(n),
            tau_v=None if self.settings.passive else np.zeros(6),
            u_fast=np.zeros(n),
            u_slow=np.zeros(n),
            u=np.zeros(n),
            fault=True,
        )
