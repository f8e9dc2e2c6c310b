"""The simulated ODIN plant: Pinocchio configuration + ``mu``, integrated at >= 1 kHz.

Dynamics: the full model of :mod:`uvmsd.model` (Eq. 25, ``M(q) mu_dot + h(eta, q, mu) = tau``
with buoyancy, added mass, damping and the ocean current, docs/conventions.md), the same
assembly as the controller's (:func:`uvmsd.model.forward_dynamics`: :func:`uvmsd.model.dynamics`
without the controller-only parts of :func:`uvmsd.model.evaluate`, then Pinocchio's tree-sparse
Cholesky of ``M``). The tests check it against the independent reference model.
Joint friction (:mod:`sim.actuators`) enters linearly implicitly: its slope ``K`` is added to
``M`` as ``dt K`` (backward Euler in the friction) so that a stiff Coulomb smoothing stays
stable at the plant rate.

Integrator (the choice). Measured on ODIN + Bravo 7 without gravity, damping, current or
inputs, 60 s at 1 kHz, worst relative error of the kinetic energy ``1/2 mu^T M mu`` sampled
every 0.5 s; cost per step = best of batches on the 2-core build machine while other jobs ran
(the dynamics alone were ~31 us then):

=========  ============  ==========================  =========================  ==============
method     evals/step    drift, brisk state (*)      drift, wrist at ~10 rad/s  us/step
=========  ============  ==========================  =========================  ==============
verlet     1             1.8e-6                      1.7e-4                     42 (49 w/ fric.)
rk4        4             8.4e-12                     (not needed)               151
=========  ============  ==========================  =========================  ==============

(us/step of the Python implementation then; the compiled ``verlet`` gives the same trajectory
to 1e-16 and costs 11-15 us per step with friction, `uvmsd bench tick`, docs/compiled-core.md.)

(*) |nu| ~ 0.2 m/s and 0.3 rad/s, |qdot| ~ 0.5 rad/s (the test's state). Plain velocity
Verlet with the end-of-step acceleration evaluated at ``mu_{k+1/2} + dt/2 a_k`` drifted 6e-4
on the harder state; the linear extrapolation below cut that by ~4x, and made the drift on
the brisk state negligible. Semi-implicit Euler was not kept (first order).

``verlet`` (default) runs in the compiled core (``cpp/plant.cpp``, state and working memory
there; ``qpin`` and ``mu`` are views of it): velocity Verlet in the quasi-velocities on the
manifold, one dynamics evaluation per step, reusing the previous steps' accelerations: the
end-of-step acceleration is evaluated at ``mu_{k+1}`` predicted with ``a`` extrapolated
linearly (second order):

    mu_{k+1/2} = mu_k + dt/2 a_k
    q_{k+1}    = q_k (+) dt mu_{k+1/2}                  (pin.integrate: exp on SE(3) x R^n)
    a_{k+1}    = M(q_{k+1})^-1 (tau_k - h(q_{k+1}, mu_{k+1/2} + dt/2 (2 a_k - a_{k-1})))
    mu_{k+1}   = mu_{k+1/2} + dt/2 a_{k+1}

When the input changes between steps, ``a_k`` is corrected with ``M(q_k)^-1 (tau_k -
tau_{k-1})`` (the factorization of the last evaluation), so each step's impulse is exactly
``tau_k dt`` and the input is not delayed by half a step. ``rk4`` (classical RK4 with the stages
taken on the manifold by ``pin.integrate``) is the reference for the energy test and for
accuracy checks; it is four times as expensive.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np
import pinocchio as pin

from uvmsd.model import (
    ModelData,
    UvmsModel,
    _core,
    configuration,
    eta_of,
    evaluate,
    forward_dynamics,
)

from .actuators import JointFriction

Integrator = Literal["verlet", "rk4"]


@dataclass
class TrueState:
    """The plant's true state at time ``t`` (s), for metrics: ``eta`` (NED, Euler ZYX; m, rad),
    ``nu`` (body-fixed; m/s, rad/s), ``q`` (rad), ``qdot`` (rad/s), tool point ``p_e`` (NED, m)
    and orientation ``R_e`` (NED <- tool), kinetic energy ``1/2 mu^T M mu`` (J)."""

    t: float
    eta: np.ndarray
    nu: np.ndarray
    q: np.ndarray
    qdot: np.ndarray
    p_e: np.ndarray
    R_e: np.ndarray
    kinetic_energy: float


class Plant:
    """The ODIN plant state (``qpin``, ``mu``) and its integrator at a fixed step ``dt``.

    Inputs of :meth:`step`, held over the step: joint torques after the actuators ``tau_m``
    (n, N m), the thruster wrench ``tau_v`` and an external disturbance ``tau_ext`` (6 each,
    body axes at the body origin, N and N m). Joint friction (optional) acts on ``qdot``.
    """

    def __init__(
        self,
        model: UvmsModel,
        dt: float = 1e-3,
        integrator: Integrator = "verlet",
        friction: JointFriction | None = None,
    ):
        if integrator not in ("verlet", "rk4"):
            raise ValueError(f"integrator must be 'verlet' or 'rk4', found {integrator!r}")
        if not dt > 0:
            raise ValueError(f"dt must be > 0, found {dt!r}")
        self.model = model
        self.dt = float(dt)
        self.integrator = integrator
        self.friction = friction
        n = model.n
        f = friction
        self.core = _core.Plant(
            model.core,
            self.dt,
            np.zeros(n) if f is None else np.broadcast_to(f.viscous, n).astype(float),
            np.zeros(n) if f is None else np.broadcast_to(f.coulomb, n).astype(float),
            1.0 if f is None else float(f.smoothing_velocity),
            f is not None,
        )
        self._dyn = ModelData(model)  # rk4's and accelerations()'s
        self._data = ModelData(model)  # for the metrics only (tool pose, energy)
        self.t = 0.0
        self.qpin = configuration(np.zeros(6), np.zeros(n))
        self._tau = np.zeros(model.nv)
        self._zero6, self._zero_n = np.zeros(6), np.zeros(n)

    @property
    def qpin(self) -> np.ndarray:
        """Pinocchio configuration ``[x y z qx qy qz qw q]`` (a view of the core's state)."""
        return self.core.q

    @qpin.setter
    def qpin(self, value: np.ndarray) -> None:
        self.core.q[:] = value
        self.core.reset()

    @property
    def mu(self) -> np.ndarray:
        """``mu = [nu; qdot]`` (a view of the core's state)."""
        return self.core.mu

    @mu.setter
    def mu(self, value: np.ndarray) -> None:
        self.core.mu[:] = value
        self.core.reset()

    # ------------------------------------------------------------------ state

    def reset(
        self,
        eta: np.ndarray,
        q: np.ndarray,
        nu: np.ndarray | None = None,
        qdot: np.ndarray | None = None,
        t: float = 0.0,
    ) -> None:
        """Set the state: ``eta`` (NED, Euler ZYX), ``q`` (rad), optional ``nu``, ``qdot``."""
        n = self.model.n
        self.qpin = configuration(np.asarray(eta, float), np.asarray(q, float).reshape(n))
        mu = np.zeros(self.model.nv)
        if nu is not None:
            mu[:6] = nu
        if qdot is not None:
            mu[6:] = qdot
        self.mu = mu
        self.t = float(t)

    @property
    def eta(self) -> np.ndarray:
        """``[x, y, z, roll, pitch, yaw]`` (NED, Euler ZYX; m, rad)."""
        return eta_of(self.qpin)

    @property
    def nu(self) -> np.ndarray:
        """Body-fixed ``[u, v, w, p, q, r]`` (m/s, rad/s), a copy."""
        return self.mu[:6].copy()

    @property
    def q(self) -> np.ndarray:
        """Joint positions (rad), a copy."""
        return self.qpin[7:].copy()

    @property
    def qdot(self) -> np.ndarray:
        """Joint velocities (rad/s), a copy."""
        return self.mu[6:].copy()

    @property
    def R(self) -> np.ndarray:
        """Vehicle attitude ``R`` (NED <- body)."""
        x, y, z, w = self.qpin[3:7]
        return pin.Quaternion(w, x, y, z).toRotationMatrix()

    def truth(self) -> TrueState:
        """The true state with the tool pose and the kinetic energy (not real-time)."""
        data = evaluate(self.model, self._data, self.qpin, self.mu)
        energy = 0.5 * float(self.mu @ data.M @ self.mu)
        return TrueState(
            self.t, self.eta, self.nu, self.q, self.qdot, data.p_e.copy(), data.R_e.copy(), energy
        )

    def kinetic_energy(self) -> float:
        """``1/2 mu^T M(q) mu`` (J), rigid and added mass, from :func:`uvmsd.model.evaluate`."""
        M = evaluate(self.model, self._data, self.qpin, self.mu).M
        return 0.5 * float(self.mu @ M @ self.mu)

    # ------------------------------------------------------------------ integration

    def step(
        self,
        tau_m: np.ndarray | None = None,
        tau_v: np.ndarray | None = None,
        tau_ext: np.ndarray | None = None,
    ) -> None:
        """Advance by ``dt`` with the inputs held over the step (real-time; ``None`` = zero).
        Non-finite inputs leave the state as it was (``verlet``)."""
        if self.integrator == "verlet":
            zero6, zero_n = self._zero6, self._zero_n
            self.core.step(
                zero_n if tau_m is None else tau_m,
                zero6 if tau_v is None else tau_v,
                zero6 if tau_ext is None else tau_ext,
            )
        else:
            tau = self._tau
            tau[:] = 0.0
            if tau_m is not None:
                tau[6:] = tau_m
            if tau_v is not None:
                tau[:6] += tau_v
            if tau_ext is not None:
                tau[:6] += tau_ext
            self._rk4(tau)
        self.t += self.dt

    def accelerations(
        self, qpin: np.ndarray, mu: np.ndarray, tau: np.ndarray, K: np.ndarray | None = None
    ) -> np.ndarray:
        """``mu_dot = (M + diag(0, K))^-1 (tau - h)`` of the full model at ``qpin``, ``mu``
        (:func:`uvmsd.model.forward_dynamics`; ``K`` the implicit joint diagonal). Real-time."""
        return forward_dynamics(self.model, self._dyn, qpin, mu, tau, K)

    def _rk4(self, tau: np.ndarray) -> None:
        """Classical RK4 with the stages on the manifold (the reference; friction explicit)."""
        dt, rigid = self.dt, self.model.rigid
        q0, mu0 = self.qpin.copy(), self.mu.copy()

        def f(q: np.ndarray, mu: np.ndarray) -> np.ndarray:
            force = tau.copy()
            if self.friction is not None:
                force[6:] -= self.friction.torque(mu[6:])[0]
            return self.accelerations(q, mu, force)

        k1 = f(q0, mu0)
        mu2 = mu0 + 0.5 * dt * k1
        k2 = f(pin.integrate(rigid, q0, 0.5 * dt * mu0), mu2)
        mu3 = mu0 + 0.5 * dt * k2
        k3 = f(pin.integrate(rigid, q0, 0.5 * dt * mu2), mu3)
        mu4 = mu0 + dt * k3
        k4 = f(pin.integrate(rigid, q0, dt * mu3), mu4)
        self.qpin = pin.integrate(rigid, q0, dt / 6.0 * (mu0 + 2.0 * mu2 + 2.0 * mu3 + mu4))
        self.mu = mu0 + dt / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
