"""One control tick, shared by the lock-step closed loop (`uvmsd sim`) and the daemon.

``ControlStep`` owns what a tick needs (the controller, the vehicle estimator, the model's
working data) and runs the fast-tick sequence of docs/daemon.md: estimate the vehicle
(held or predicted between vehicle messages) -> evaluate the model once at the estimate ->
the slow task when due (``u_slow``, ``tau_v`` held between slow ticks, Eqs. 59-66) -> the fast
task -> the command. It knows nothing of clocks, threads or modes: the caller passes the time,
the measurements and the reference sampled at that time. With the compiled two-time-scale law
and a fresh vehicle state a tick is one call into the compiled core (``cpp/step.cpp``).
"""

from __future__ import annotations

import math

import numpy as np

from ..backend import Measurements
from ..model import ModelData, UvmsModel, _core, configuration, evaluate
from . import make_controller
from .estimator import VehicleEstimator, estimate
from .joint_hold import JointHoldLaw, JointOutput
from .linalg import finite, wrap_angle
from .settings import ControlSettings
from .two_time_scale import TwoTimeScaleController
from .types import ControlOutput, StateEstimate, ToolReference

__all__ = ["ControlStep", "finite"]
_NONE = np.zeros(0)


class ControlStep:
    """Estimator + model evaluation + controller for one fast tick (real-time after ``__init__``).

    ``__call__(t, meas, ref, slow)`` runs one tick and returns the controller's output (torques
    within ``model.tau_max``, or the controller's safe output with ``fault`` set). The first call
    resets the controller at the first estimate. ``degraded=True`` treats the vehicle as static
    (``nu = 0``, ``eta`` frozen at the last estimate before degrading) and turns the slow task off
    (``u_slow = 0``, vehicle wrench zero): the daemon's answer to a stale vehicle state.

    After a call, ``estimate`` is the tick's state estimate and ``data`` the model evaluated at it.
    """

    def __init__(self, model: UvmsModel, settings: ControlSettings):
        self.model = model
        self.settings = settings
        self.law = make_controller(settings.controller, model, settings)
        self.estimator = VehicleEstimator.from_settings(settings)
        self.data = ModelData(model)
        self.qpin = np.zeros(model.nq)
        self.mu = np.zeros(model.nv)
        self._estimate: StateEstimate | None = None
        # (q, qdot, joint_age) of a one-call tick whose estimate is not built yet
        self._lazy: tuple[np.ndarray, np.ndarray, float] | None = None
        compiled = isinstance(self.law, TwoTimeScaleController)
        # the tick's state in the core: started, the last q_ddot and tau_v (Eq. 51's inputs)
        self.core = _core.Step(model.core, self.data.core, self.estimator.core,
                               self.law.core if compiled else None)
        # one call per tick: the compiled law, no Python part in its slow tick
        self._fused = compiled and not settings.reaction_feedforward
        self._with_nu_dot = self.estimator.mode == "model"
        self._stale = [False, False]  # position, attitude held at the last tick
        self._eta_held = np.zeros(6)
        self.rejoin_step = np.zeros(2)  # m, rad: how far a part jumped as it became fresh

    @property
    def estimate(self) -> StateEstimate | None:
        """The last tick's state estimate (after a one-call tick built on first access)."""
        if self._lazy is not None:
            q, qdot, joint_age = self._lazy
            self._estimate = estimate(self.estimator.core, q, qdot, joint_age, self._with_nu_dot)
            self._lazy = None
        return self._estimate

    @estimate.setter
    def estimate(self, est: StateEstimate | None) -> None:
        self._estimate, self._lazy = est, None

    def vehicle(self) -> tuple[np.ndarray, np.ndarray] | None:
        """The last tick's vehicle estimate ``(eta, nu)`` without building ``estimate`` (a
        one-call tick's is the estimator's: no part of it was held); None before the first."""
        if self._lazy is not None:
            return self.estimator.eta, self.estimator.nu
        if self._estimate is None:
            return None
        return self._estimate.eta, self._estimate.nu

    @property
    def started(self) -> bool:
        """The controller was reset at the first estimate of this run."""
        return self.core.started

    @started.setter
    def started(self, value: bool) -> None:
        self.core.started = value

    def restart(self) -> None:
        """Reset the controller at the next tick (not real-time critical): after a fault or
        when the reference jumps, the integral and the held slow terms start afresh."""
        self.started = False

    def state(self, t: float, meas: Measurements, joint_age: float = 0.0,
              stale_position: bool = False, stale_attitude: bool = False) -> StateEstimate:
        """The tick's state estimate from ``meas`` (real-time). A stale part of the vehicle
        state is held where it was last fresh and its velocity taken as zero: an old position
        does not throw away a fresh attitude (ArduSub without a position source sends none)."""
        joints, v = meas.joints, meas.vehicle
        self.core.estimate(t, v.eta, v.nu, v.attitude_stamp, v.position_stamp, joints.q,
                           joints.qdot)
        est = estimate(self.estimator.core, joints.q, joints.qdot, joint_age, self._with_nu_dot)
        self.rejoin_step[:] = 0.0
        for k, stale in enumerate((stale_position, stale_attitude)):
            part = _PARTS[k]
            if stale:
                if not self._stale[k]:
                    self._eta_held[part] = est.eta[part]
                est.eta[part] = self._eta_held[part]
                est.nu[part] = 0.0
                est.nu_dot = None
            elif self._stale[k]:  # fresh again: the held value is replaced in one step
                d = est.eta[part] - self._eta_held[part]
                if k == 1:
                    d = wrap_angle(d)
                self.rejoin_step[k] = math.sqrt(float(d @ d))
            self._stale[k] = stale
        return est

    def evaluate(self, est: StateEstimate) -> ModelData:
        """Evaluate the model at ``est`` into ``self.data`` (real-time)."""
        configuration(est.eta, est.q, out=self.qpin)
        self.mu[:6] = est.nu
        self.mu[6:] = est.qdot
        return evaluate(self.model, self.data, self.qpin, self.mu)

    def control(self, t: float, est: StateEstimate, ref: ToolReference, slow: bool,
                degraded: bool = False) -> ControlOutput:
        """Slow task (when ``slow``) and fast task at the evaluated ``self.data`` (real-time)."""
        law = self.law
        if not self.started:
            law.reset(est, ref)
            self.started = True
        if degraded:
            law.u_slow[:] = 0.0
            if law.tau_v is not None:
                law.tau_v[:] = 0.0
        elif slow:
            law.update_slow(t, est, self.data)
        out = law.update_fast(t, est, ref, self.data)
        self.core.record(out.u, _NONE if out.tau_v is None else out.tau_v)
        return out

    def joint_control(self, est: StateEstimate, law: JointHoldLaw, q_d: np.ndarray,
                      qdot_d: np.ndarray, qddot_d: np.ndarray) -> JointOutput:
        """The joint-space law at the evaluated ``self.data`` (real-time); the tool-space
        controller restarts when it takes over again."""
        out = law.update(est, self.data, q_d, qdot_d, qddot_d)
        self.core.record(out.u, _NONE)
        self.started = False
        return out

    @property
    def fusable(self) -> bool:
        """A tick with a fresh vehicle state can be one compiled call (:meth:`fused`): the
        compiled two-time-scale law without the reaction feed-forward, and no part of the
        vehicle state held at the last tick (its rejoin is decided in :meth:`state`)."""
        return self._fused and not (self._stale[0] or self._stale[1])

    def fused(self, t: float, meas: Measurements, ref: ToolReference, slow: bool,
              joint_age: float = 0.0) -> ControlOutput:
        """One tick in one compiled call (``fusable``, the vehicle state fresh): estimate,
        evaluate, slow and fast task (``cpp/step.cpp``); ``estimate`` is built on access."""
        joints, v = meas.joints, meas.vehicle
        self.rejoin_step[:] = 0.0
        self.core.tick(t, v.eta, v.nu, v.attitude_stamp, v.position_stamp, joints.q, joints.qdot,
                       ref.p, ref.R, ref.v, ref.w, ref.a, ref.alpha, slow)
        self._lazy = (joints.q, joints.qdot, joint_age)
        return self.law.output()

    def __call__(self, t: float, meas: Measurements, ref: ToolReference,
                 slow: bool) -> ControlOutput:
        """One tick on a fresh vehicle state (lock-step runs and benches): estimate, evaluate,
        control (real-time; never raises for bad inputs). The daemon's tick, which also meets
        stale states and joint ages, composes :meth:`state`, :meth:`evaluate`, :meth:`control`
        and :meth:`fused` itself."""
        if self.fusable:
            return self.fused(t, meas, ref, slow)
        est = self.estimate = self.state(t, meas)
        self.evaluate(est)
        return self.control(t, est, ref, slow)


_PARTS = (slice(0, 3), slice(3, 6))  # position, attitude of eta (and their rates in nu)
