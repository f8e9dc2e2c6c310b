"""
The compiled core of uvmsd: the UVMS model (Eqs. 25, 36-47, 53) and the plant's integrator on Pinocchio.
"""

from collections.abc import Sequence
from typing import Annotated

import numpy
from numpy.typing import NDArray


class Model:
    """The immutable model (a chain: free-flyer + n RZ joints)."""

    def __init__(self, gravity: float, placements: Annotated[NDArray[numpy.float64], dict(order='C', device='cpu', writable=False)], rigid_inertias: Annotated[NDArray[numpy.float64], dict(order='C', device='cpu', writable=False)], buoyancy_inertias: Annotated[NDArray[numpy.float64], dict(order='C', device='cpu', writable=False)], tool_joint: int, tool_placement: Annotated[NDArray[numpy.float64], dict(order='C', device='cpu', writable=False)], hydro_joints: Annotated[NDArray[numpy.int32], dict(order='C', device='cpu', writable=False)], hydro_placements: Annotated[NDArray[numpy.float64], dict(order='C', device='cpu', writable=False)], added_mass: Annotated[NDArray[numpy.float64], dict(order='C', device='cpu', writable=False)], linear_damping: Annotated[NDArray[numpy.float64], dict(order='C', device='cpu', writable=False)], quadratic_damping: Annotated[NDArray[numpy.float64], dict(order='C', device='cpu', writable=False)], current: Annotated[NDArray[numpy.float64], dict(order='C', device='cpu', writable=False)]) -> None:
        """
        Build from the joint placements (n+1, 4, 4), rigid and buoyancy inertias (n+1, 13: mass, centre, 3x3 about the centre), the tool frame (joint, 4x4), the hydrodynamic bodies (joints (N,), CB placements (N, 4, 4), M_A (N, 6, 6), damping (N, 6) x2) and the current (3, NED).
        """

    @property
    def n(self) -> int: ...

    @property
    def nv(self) -> int: ...

    @property
    def nq(self) -> int: ...

class Data:
    """Working memory of one thread; its arrays are the results."""

    def __init__(self, model: Model) -> None: ...

    @property
    def Mh(self) -> NDArray[numpy.float64]:
        """[M | h] ((6+n) x (7+n))."""

    @property
    def g(self) -> NDArray[numpy.float64]: ...

    @property
    def J_e(self) -> NDArray[numpy.float64]: ...

    @property
    def Jdot_mu_e(self) -> NDArray[numpy.float64]: ...

    @property
    def p_e(self) -> NDArray[numpy.float64]: ...

    @property
    def R_e(self) -> NDArray[numpy.float64]: ...

    @property
    def p_B(self) -> NDArray[numpy.float64]: ...

    @property
    def R_B(self) -> NDArray[numpy.float64]: ...

    @property
    def M11_inv(self) -> NDArray[numpy.float64]:
        """M11^-1 [M12 | h1] (6 x (n+1))."""

    @property
    def star(self) -> NDArray[numpy.float64]:
        """[M* | h*] (n x (n+1), Eq. 53)."""

    @property
    def J_hydro(self) -> NDArray[numpy.float64]: ...

    @property
    def W_hydro(self) -> NDArray[numpy.float64]:
        """
        Per-body hydrodynamic reaction wrenches at the CBs (N x 6, body axes, mu_dot = 0).
        """

    @property
    def mu_c(self) -> NDArray[numpy.float64]: ...

    @property
    def q(self) -> NDArray[numpy.float64]: ...

    @property
    def ok(self) -> bool: ...

    @property
    def factored(self) -> bool: ...

def evaluate(model: Model, data: Data, q: Annotated[NDArray[numpy.float64], dict(order='C', device='cpu', writable=False)], mu: Annotated[NDArray[numpy.float64], dict(order='C', device='cpu', writable=False)]) -> bool:
    """
    M, h, g, the partition, the tool kinematics and Eq. 53 into data; False (outputs NaN) on non-finite input or results.
    """

def dynamics(model: Model, data: Data, q: Annotated[NDArray[numpy.float64], dict(order='C', device='cpu', writable=False)], mu: Annotated[NDArray[numpy.float64], dict(order='C', device='cpu', writable=False)]) -> bool:
    """Only M, h and g (Eq. 25): no tool terms, Eq. 53 or CB Jacobians."""

def hydro_jacobians(model: Model, data: Data) -> None:
    """
    The CB frames' LOCAL Jacobians at the last evaluation into data.J_hydro (NaN after a failed one).
    """

def factorize(model: Model, data: Data, K: Annotated[NDArray[numpy.float64], dict(order='C', device='cpu', writable=False)]) -> bool:
    """Factor M + diag(0, K) of the last evaluation (K: n entries, or none)."""

def solve(model: Model, data: Data, rhs: Annotated[NDArray[numpy.float64], dict(order='C', device='cpu', writable=False)], out: Annotated[NDArray[numpy.float64], dict(shape=(None,), order='C', device='cpu')]) -> bool:
    """out = (M + diag(0, K))^-1 rhs with the last factorization."""

def forward_dynamics(model: Model, data: Data, q: Annotated[NDArray[numpy.float64], dict(order='C', device='cpu', writable=False)], mu: Annotated[NDArray[numpy.float64], dict(order='C', device='cpu', writable=False)], tau: Annotated[NDArray[numpy.float64], dict(order='C', device='cpu', writable=False)], K: Annotated[NDArray[numpy.float64], dict(order='C', device='cpu', writable=False)], out: Annotated[NDArray[numpy.float64], dict(shape=(None,), order='C', device='cpu')]) -> bool:
    """out = mu_dot = (M + diag(0, K))^-1 (tau - h) (Eq. 25 solved)."""

def integrate(model: Model, q: Annotated[NDArray[numpy.float64], dict(order='C', device='cpu', writable=False)], v: Annotated[NDArray[numpy.float64], dict(order='C', device='cpu', writable=False)], out: Annotated[NDArray[numpy.float64], dict(shape=(None,), order='C', device='cpu')]) -> bool:
    """out = q (+) v: exp on SE(3) x R^n."""

class Plant:
    """The plant state and its velocity-Verlet step."""

    def __init__(self, model: Model, dt: float, viscous: Annotated[NDArray[numpy.float64], dict(order='C', device='cpu', writable=False)], coulomb: Annotated[NDArray[numpy.float64], dict(order='C', device='cpu', writable=False)], smoothing_velocity: float, friction: bool) -> None: ...

    @property
    def q(self) -> NDArray[numpy.float64]:
        """Pinocchio configuration [x y z qx qy qz qw q] (a view)."""

    @property
    def mu(self) -> NDArray[numpy.float64]:
        """mu = [nu; qdot] (a view)."""

    @property
    def data(self) -> Data: ...

    def step(self, tau_m: Annotated[NDArray[numpy.float64], dict(order='C', device='cpu', writable=False)], tau_v: Annotated[NDArray[numpy.float64], dict(order='C', device='cpu', writable=False)], tau_ext: Annotated[NDArray[numpy.float64], dict(order='C', device='cpu', writable=False)]) -> bool:
        """
        Advance by dt with the joint torques tau_m (n), the vehicle wrench tau_v and the external wrench tau_ext (6 each) held; False on non-finite or missized input (state kept) or non-finite dynamics.
        """

    def reset(self) -> None:
        """Forget the accelerations after the state was set."""

class Limits:
    """Joint limits, soft-limit shaping, friction feed-forward."""

    def __init__(self) -> None: ...

    @property
    def q_min(self) -> Annotated[NDArray[numpy.float64], dict(shape=(None,), order='C')]: ...

    @q_min.setter
    def q_min(self, arg: Annotated[NDArray[numpy.float64], dict(shape=(None,), order='C')], /) -> None: ...

    @property
    def q_max(self) -> Annotated[NDArray[numpy.float64], dict(shape=(None,), order='C')]: ...

    @q_max.setter
    def q_max(self, arg: Annotated[NDArray[numpy.float64], dict(shape=(None,), order='C')], /) -> None: ...

    @property
    def qdot_max(self) -> Annotated[NDArray[numpy.float64], dict(shape=(None,), order='C')]: ...

    @qdot_max.setter
    def qdot_max(self, arg: Annotated[NDArray[numpy.float64], dict(shape=(None,), order='C')], /) -> None: ...

    @property
    def tau_max(self) -> Annotated[NDArray[numpy.float64], dict(shape=(None,), order='C')]: ...

    @tau_max.setter
    def tau_max(self, arg: Annotated[NDArray[numpy.float64], dict(shape=(None,), order='C')], /) -> None: ...

    @property
    def margin(self) -> float: ...

    @margin.setter
    def margin(self, arg: float, /) -> None: ...

    @property
    def time(self) -> float: ...

    @time.setter
    def time(self, arg: float, /) -> None: ...

    @property
    def friction_viscous(self) -> float: ...

    @friction_viscous.setter
    def friction_viscous(self, arg: float, /) -> None: ...

    @property
    def friction_coulomb(self) -> float: ...

    @friction_coulomb.setter
    def friction_coulomb(self, arg: float, /) -> None: ...

    @property
    def friction_velocity(self) -> float: ...

    @friction_velocity.setter
    def friction_velocity(self, arg: float, /) -> None: ...

    @property
    def friction_lookahead(self) -> float: ...

    @friction_lookahead.setter
    def friction_lookahead(self, arg: float, /) -> None: ...

class LawSettings:
    """The two-time-scale law's settings (from ControlSettings)."""

    def __init__(self) -> None: ...

    @property
    def K_P(self) -> Annotated[NDArray[numpy.float64], dict(shape=(6), order='C')]: ...

    @K_P.setter
    def K_P(self, arg: Annotated[NDArray[numpy.float64], dict(shape=(6), order='C')], /) -> None: ...

    @property
    def K_D(self) -> Annotated[NDArray[numpy.float64], dict(shape=(6), order='C')]: ...

    @K_D.setter
    def K_D(self, arg: Annotated[NDArray[numpy.float64], dict(shape=(6), order='C')], /) -> None: ...

    @property
    def K_I(self) -> Annotated[NDArray[numpy.float64], dict(shape=(6), order='C')]: ...

    @K_I.setter
    def K_I(self, arg: Annotated[NDArray[numpy.float64], dict(shape=(6), order='C')], /) -> None: ...

    @property
    def K_d(self) -> Annotated[NDArray[numpy.float64], dict(shape=(6), order='C')]: ...

    @K_d.setter
    def K_d(self, arg: Annotated[NDArray[numpy.float64], dict(shape=(6), order='C')], /) -> None: ...

    @property
    def K_v(self) -> Annotated[NDArray[numpy.float64], dict(shape=(6), order='C')]: ...

    @K_v.setter
    def K_v(self, arg: Annotated[NDArray[numpy.float64], dict(shape=(6), order='C')], /) -> None: ...

    @property
    def K_p(self) -> Annotated[NDArray[numpy.float64], dict(shape=(6), order='C')]: ...

    @K_p.setter
    def K_p(self, arg: Annotated[NDArray[numpy.float64], dict(shape=(6), order='C')], /) -> None: ...

    @property
    def K_vd(self) -> Annotated[NDArray[numpy.float64], dict(shape=(6), order='C')]: ...

    @K_vd.setter
    def K_vd(self, arg: Annotated[NDArray[numpy.float64], dict(shape=(6), order='C')], /) -> None: ...

    @property
    def integral_limit(self) -> float: ...

    @integral_limit.setter
    def integral_limit(self, arg: float, /) -> None: ...

    @property
    def task_rows(self) -> int: ...

    @task_rows.setter
    def task_rows(self, arg: int, /) -> None: ...

    @property
    def free_floating(self) -> bool: ...

    @free_floating.setter
    def free_floating(self, arg: bool, /) -> None: ...

    @property
    def damping(self) -> bool: ...

    @damping.setter
    def damping(self, arg: bool, /) -> None: ...

    @property
    def passive(self) -> bool: ...

    @passive.setter
    def passive(self, arg: bool, /) -> None: ...

    @property
    def vehicle_feedback(self) -> bool: ...

    @vehicle_feedback.setter
    def vehicle_feedback(self, arg: bool, /) -> None: ...

    @property
    def eta_d_from_reset(self) -> bool: ...

    @eta_d_from_reset.setter
    def eta_d_from_reset(self, arg: bool, /) -> None: ...

    @property
    def dofs(self) -> Annotated[NDArray[numpy.int32], dict(shape=(None,), order='C')]: ...

    @dofs.setter
    def dofs(self, arg: Annotated[NDArray[numpy.int32], dict(shape=(None,), order='C')], /) -> None: ...

    @property
    def gate_on(self) -> float: ...

    @gate_on.setter
    def gate_on(self, arg: float, /) -> None: ...

    @property
    def gate_off(self) -> float: ...

    @gate_off.setter
    def gate_off(self, arg: float, /) -> None: ...

    @property
    def coupling_threshold(self) -> float: ...

    @coupling_threshold.setter
    def coupling_threshold(self, arg: float, /) -> None: ...

    @property
    def u_slow_limit(self) -> float: ...

    @u_slow_limit.setter
    def u_slow_limit(self, arg: float, /) -> None: ...

    @property
    def u_slow_static(self) -> bool: ...

    @u_slow_static.setter
    def u_slow_static(self, arg: bool, /) -> None: ...

    @property
    def u_slow_drag(self) -> bool: ...

    @u_slow_drag.setter
    def u_slow_drag(self, arg: bool, /) -> None: ...

    @property
    def posture_K(self) -> float: ...

    @posture_K.setter
    def posture_K(self, arg: float, /) -> None: ...

    @property
    def posture_D(self) -> float: ...

    @posture_D.setter
    def posture_D(self, arg: float, /) -> None: ...

    @property
    def inverse_damping(self) -> float: ...

    @inverse_damping.setter
    def inverse_damping(self, arg: float, /) -> None: ...

    @property
    def singular_threshold(self) -> float: ...

    @singular_threshold.setter
    def singular_threshold(self, arg: float, /) -> None: ...

    @property
    def reaction_feedforward(self) -> bool: ...

    @reaction_feedforward.setter
    def reaction_feedforward(self, arg: bool, /) -> None: ...

    @property
    def reaction_lead(self) -> float: ...

    @reaction_lead.setter
    def reaction_lead(self, arg: float, /) -> None: ...

    @property
    def reaction_delay(self) -> float: ...

    @reaction_delay.setter
    def reaction_delay(self, arg: float, /) -> None: ...

    @property
    def reaction_filter(self) -> float: ...

    @reaction_filter.setter
    def reaction_filter(self, arg: float, /) -> None: ...

    @property
    def wrench_lag(self) -> float: ...

    @wrench_lag.setter
    def wrench_lag(self, arg: float, /) -> None: ...

    @property
    def max_prediction(self) -> float: ...

    @max_prediction.setter
    def max_prediction(self, arg: float, /) -> None: ...

    @property
    def has_q_0(self) -> bool: ...

    @has_q_0.setter
    def has_q_0(self, arg: bool, /) -> None: ...

    @property
    def q_0(self) -> Annotated[NDArray[numpy.float64], dict(shape=(None,), order='C')]: ...

    @q_0.setter
    def q_0(self, arg: Annotated[NDArray[numpy.float64], dict(shape=(None,), order='C')], /) -> None: ...

    @property
    def eta_d(self) -> Annotated[NDArray[numpy.float64], dict(shape=(None,), order='C')]: ...

    @eta_d.setter
    def eta_d(self, arg: Annotated[NDArray[numpy.float64], dict(shape=(None,), order='C')], /) -> None: ...

    @property
    def limits(self) -> Limits: ...

    @limits.setter
    def limits(self, arg: Limits, /) -> None: ...

class TwoTimeScale:
    """
    The two-time-scale law (Eqs. 48, 52-66); its held terms and the last output are numpy views.
    """

    def __init__(self, model: Model, settings: LawSettings) -> None: ...

    def reset(self, eta: Annotated[NDArray[numpy.float64], dict(order='C', device='cpu', writable=False)], nu: Annotated[NDArray[numpy.float64], dict(order='C', device='cpu', writable=False)], q: Annotated[NDArray[numpy.float64], dict(order='C', device='cpu', writable=False)], qdot: Annotated[NDArray[numpy.float64], dict(order='C', device='cpu', writable=False)]) -> None:
        """
        Start a run at the estimate: q_0, eta_d, the held terms and the counters.
        """

    def slow(self, t: float, eta: Annotated[NDArray[numpy.float64], dict(order='C', device='cpu', writable=False)], nu: Annotated[NDArray[numpy.float64], dict(order='C', device='cpu', writable=False)], q: Annotated[NDArray[numpy.float64], dict(order='C', device='cpu', writable=False)], qdot: Annotated[NDArray[numpy.float64], dict(order='C', device='cpu', writable=False)], vehicle_age: float, data: Data) -> None:
        """
        Slow tick: tau_v (Eq. 48/66), the gate (Eq. 57) and u_slow (Eqs. 64-65), held.
        """

    def fast(self, t: float, eta: Annotated[NDArray[numpy.float64], dict(order='C', device='cpu', writable=False)], nu: Annotated[NDArray[numpy.float64], dict(order='C', device='cpu', writable=False)], q: Annotated[NDArray[numpy.float64], dict(order='C', device='cpu', writable=False)], qdot: Annotated[NDArray[numpy.float64], dict(order='C', device='cpu', writable=False)], nu_dot: Annotated[NDArray[numpy.float64], dict(order='C', device='cpu', writable=False)], p: Annotated[NDArray[numpy.float64], dict(order='C', device='cpu', writable=False)], R: Annotated[NDArray[numpy.float64], dict(order='C', device='cpu', writable=False)], v: Annotated[NDArray[numpy.float64], dict(order='C', device='cpu', writable=False)], w: Annotated[NDArray[numpy.float64], dict(order='C', device='cpu', writable=False)], a: Annotated[NDArray[numpy.float64], dict(order='C', device='cpu', writable=False)], alpha: Annotated[NDArray[numpy.float64], dict(order='C', device='cpu', writable=False)], data: Data) -> bool:
        """
        Fast tick (Eqs. 52-62, limits, clamp) into the output views; False: the safe output (nu_dot: 6 entries, or none for Eq. 51's prediction).
        """

    @property
    def q_0(self) -> NDArray[numpy.float64]: ...

    @property
    def eta_d(self) -> NDArray[numpy.float64]: ...

    @property
    def tau_v(self) -> NDArray[numpy.float64]:
        """The held vehicle wrench (Eq. 48; writable)."""

    @property
    def u_slow(self) -> NDArray[numpy.float64]:
        """The held u_slow (Eqs. 64-65; writable)."""

    @property
    def static_change(self) -> NDArray[numpy.float64]:
        """
        The arm's static wrench change the reaction feed-forward adds to h1' (writable).
        """

    @property
    def e_int(self) -> NDArray[numpy.float64]: ...

    @property
    def out_tau_m(self) -> NDArray[numpy.float64]: ...

    @property
    def out_tau_v(self) -> NDArray[numpy.float64]: ...

    @property
    def out_u_fast(self) -> NDArray[numpy.float64]: ...

    @property
    def out_u_slow(self) -> NDArray[numpy.float64]: ...

    @property
    def out_u(self) -> NDArray[numpy.float64]: ...

    @property
    def out_flags(self) -> tuple:
        """
        (saturated, u_slow_saturated, torque_saturated, joint_limited, fault, u_slow_active).
        """

    @property
    def dt(self) -> float: ...

    @property
    def ticks(self) -> int: ...

    @property
    def saturation_count(self) -> int: ...

    @property
    def joint_limit_count(self) -> int: ...

    @property
    def u_slow_saturation_count(self) -> int: ...

    @property
    def fault_count(self) -> int: ...

    @property
    def last_fault(self) -> int:
        """
        0 none, 1 non-finite state, 2 non-finite torque, 3 non-finite slow terms.
        """

    @property
    def u_slow_saturated(self) -> bool: ...

    @property
    def u_slow_active(self) -> bool: ...

    @property
    def vehicle_fresh(self) -> bool: ...

    @property
    def coupling(self) -> tuple:
        """
        Eq. 57 on the authority matrix: (computed, rank, required, sigma_min, sigma_max).
        """

    @property
    def controllable(self) -> bool: ...

    @property
    def gate_active(self) -> bool: ...

    @property
    def gate_events(self) -> int: ...

    @property
    def gate_changed(self) -> bool: ...

    @property
    def task_sigma_min(self) -> float: ...

class DampedInverse:
    """
    A# = A^T (A A^T + lambda^2 I)^-1 (Eqs. 10, 58): lambda^2 chosen by update from A's smallest singular value, or fixed.
    """

    def __init__(self, rows: int, cols: int, threshold: float, damping: float, floor: float = 1e-12, svd_form: bool = False) -> None: ...

    def update(self, A: Annotated[NDArray[numpy.float64], dict(order='C', device='cpu', writable=False)]) -> float:
        """
        Choose lambda^2 from A's smallest singular value (returned; NaN when missized).
        """

    def apply(self, A: Annotated[NDArray[numpy.float64], dict(order='C', device='cpu', writable=False)], out: Annotated[NDArray[numpy.float64], dict(order='C', device='cpu')]) -> bool:
        """out (cols x rows) = A# with the last damping."""

    def apply_svd(self, out: Annotated[NDArray[numpy.float64], dict(order='C', device='cpu')]) -> bool:
        """
        out = V diag(s / (s^2 + lambda^2)) U^T of the last update (svd_form only).
        """

    def fix(self, lam2: float) -> None:
        """A constant damping lambda^2 (Eq. 10)."""

    @property
    def lam2(self) -> float: ...

    @property
    def s_min(self) -> float: ...

class Finish:
    """Soft joint limits, tau = M u + b + friction, the clamp to tau_max."""

    def __init__(self, n: int) -> None: ...

    def __call__(self, limits: Limits, u: Annotated[NDArray[numpy.float64], dict(order='C', device='cpu', writable=False)], q: Annotated[NDArray[numpy.float64], dict(order='C', device='cpu', writable=False)], qdot: Annotated[NDArray[numpy.float64], dict(order='C', device='cpu', writable=False)], M: Annotated[NDArray[numpy.float64], dict(order='C', device='cpu', writable=False)], b: Annotated[NDArray[numpy.float64], dict(order='C', device='cpu', writable=False)]) -> bool:
        """
        Into tau_m, u and the flags; False: non-finite torque (outputs zero, fault).
        """

    @property
    def tau_m(self) -> NDArray[numpy.float64]: ...

    @property
    def u(self) -> NDArray[numpy.float64]: ...

    @property
    def torque_saturated(self) -> bool: ...

    @property
    def joint_limited(self) -> bool: ...

def tool_acceleration_ref(p_d: Annotated[NDArray[numpy.float64], dict(order='C', device='cpu', writable=False)], R_d: Annotated[NDArray[numpy.float64], dict(order='C', device='cpu', writable=False)], v_d: Annotated[NDArray[numpy.float64], dict(order='C', device='cpu', writable=False)], w_d: Annotated[NDArray[numpy.float64], dict(order='C', device='cpu', writable=False)], a_d: Annotated[NDArray[numpy.float64], dict(order='C', device='cpu', writable=False)], alpha_d: Annotated[NDArray[numpy.float64], dict(order='C', device='cpu', writable=False)], p: Annotated[NDArray[numpy.float64], dict(order='C', device='cpu', writable=False)], R: Annotated[NDArray[numpy.float64], dict(order='C', device='cpu', writable=False)], twist: Annotated[NDArray[numpy.float64], dict(order='C', device='cpu', writable=False)], K_P: Annotated[NDArray[numpy.float64], dict(order='C', device='cpu', writable=False)], K_D: Annotated[NDArray[numpy.float64], dict(order='C', device='cpu', writable=False)], integral: TaskIntegral | None, dt: float, out: Annotated[NDArray[numpy.float64], dict(order='C', device='cpu')]) -> bool:
    """Eq. 62 (with the integral advanced by dt, when given) into out."""

def vehicle_wrench(eta: Annotated[NDArray[numpy.float64], dict(order='C', device='cpu', writable=False)], eta_d: Annotated[NDArray[numpy.float64], dict(order='C', device='cpu', writable=False)], nu: Annotated[NDArray[numpy.float64], dict(order='C', device='cpu', writable=False)], K_v: Annotated[NDArray[numpy.float64], dict(order='C', device='cpu', writable=False)], K_vd: Annotated[NDArray[numpy.float64], dict(order='C', device='cpu', writable=False)], K_p: Annotated[NDArray[numpy.float64], dict(order='C', device='cpu', writable=False)], M11: Annotated[NDArray[numpy.float64], dict(order='C', device='cpu', writable=False)], out: Annotated[NDArray[numpy.float64], dict(order='C', device='cpu')]) -> bool:
    """
    Eq. 48 with the damping K_vd and Eq. 66's K_p (M11: 6x6, or empty: zero) into out.
    """

class TaskIntegral:
    """K_I int e dt added to Eq. 62, bounded by limit per row."""

    def __init__(self, K_I: Annotated[NDArray[numpy.float64], dict(order='C', device='cpu', writable=False)], limit: float) -> None: ...

    def reset(self) -> None:
        """Forget the error."""

    def update(self, e: Annotated[NDArray[numpy.float64], dict(order='C', device='cpu', writable=False)], dt: float) -> tuple[float, float, float, float, float, float]:
        """Accumulate e over dt (s); K_I e_int within the limit."""

    @property
    def e_int(self) -> NDArray[numpy.float64]: ...

    @property
    def limit(self) -> float: ...

def clamp_torque(tau: Annotated[NDArray[numpy.float64], dict(order='C', device='cpu', writable=False)], tau_max: Annotated[NDArray[numpy.float64], dict(order='C', device='cpu', writable=False)], out: Annotated[NDArray[numpy.float64], dict(order='C', device='cpu')]) -> bool:
    """
    out = clip(tau, -tau_max, tau_max), non-finite entries 0 (missized: all 0); True when tau was entirely finite.
    """

def finite(a: Annotated[NDArray[numpy.float64], dict(order='C', device='cpu', writable=False)]) -> bool:
    """True when every entry of a is finite."""

def sigma_min(A: Annotated[NDArray[numpy.float64], dict(shape=(None, None), device='cpu', writable=False)]) -> float:
    """The smallest singular value of A (min(rows, cols) in 1..6, else NaN)."""

def so3_exp(phi: Sequence[float], out: Annotated[NDArray[numpy.float64], dict(order='C', device='cpu')]) -> bool:
    """The rotation matrix exp([phi]x) (SO(3) exp, Rodrigues) into out (3x3)."""

def angular_rates(phi: Sequence[float], dphi: Sequence[float], ddphi: Sequence[float]) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
    """
    The angular velocity and acceleration (w, alpha) of R(t) = exp([phi(t)]x) R_0, NED axes.
    """

def tool_rotation(x: Sequence[float], dx: Sequence[float], ddx: Sequence[float], R0: Annotated[NDArray[numpy.float64], dict(order='C', device='cpu', writable=False)], R: Annotated[NDArray[numpy.float64], dict(order='C', device='cpu')], w: Annotated[NDArray[numpy.float64], dict(order='C', device='cpu')], alpha: Annotated[NDArray[numpy.float64], dict(order='C', device='cpu')]) -> bool:
    """
    A tool move's rotation from ruckig's state (DOF 3-5: phi and its rates): R = exp([phi]x) R0, w and alpha into the outputs; False when missized.
    """

def so3_log(R: Annotated[NDArray[numpy.float64], dict(order='C', device='cpu', writable=False)]) -> tuple[float, float, float]:
    """The rotation vector theta * axis of R (SO(3) log, theta in [0, pi])."""

class Estimator:
    """The vehicle estimator (hold / constant_velocity / model)."""

    def __init__(self, mode: int, blend: float, max_prediction: float) -> None: ...

    def reset(self) -> None: ...

    def update(self, t: float, eta: Annotated[NDArray[numpy.float64], dict(order='C', device='cpu', writable=False)], nu: Annotated[NDArray[numpy.float64], dict(order='C', device='cpu', writable=False)], attitude_stamp: float, position_stamp: float, data: Data | None, q_ddot: Annotated[NDArray[numpy.float64], dict(order='C', device='cpu', writable=False)], tau_v: Annotated[NDArray[numpy.float64], dict(order='C', device='cpu', writable=False)]) -> None:
        """
        Advance to t and fold in the messages; data/q_ddot (n)/tau_v (6, or empty) for the model mode.
        """

    @property
    def eta(self) -> NDArray[numpy.float64]: ...

    @property
    def nu(self) -> NDArray[numpy.float64]: ...

    @property
    def nu_dot(self) -> NDArray[numpy.float64]: ...

    @property
    def t(self) -> float: ...

    @property
    def attitude_stamp(self) -> float: ...

    @property
    def position_stamp(self) -> float: ...

    @property
    def attitude_age(self) -> float: ...

    @property
    def position_age(self) -> float: ...

    @property
    def rejected(self) -> int: ...

class Step:
    """One control tick: estimate, evaluate, slow and fast task."""

    def __init__(self, model: Model, data: Data, estimator: Estimator, law: TwoTimeScale | None) -> None: ...

    def estimate(self, t: float, eta: Annotated[NDArray[numpy.float64], dict(order='C', device='cpu', writable=False)], nu: Annotated[NDArray[numpy.float64], dict(order='C', device='cpu', writable=False)], attitude_stamp: float, position_stamp: float, q: Annotated[NDArray[numpy.float64], dict(order='C', device='cpu', writable=False)], qdot: Annotated[NDArray[numpy.float64], dict(order='C', device='cpu', writable=False)]) -> None:
        """The tick's estimate into est_eta, est_nu, est_nu_dot, vehicle_age."""

    def record(self, u: Annotated[NDArray[numpy.float64], dict(order='C', device='cpu', writable=False)], tau_v: Annotated[NDArray[numpy.float64], dict(order='C', device='cpu', writable=False)]) -> None:
        """
        The q_ddot and vehicle wrench (6, or empty) this tick commanded (Eq. 51's inputs).
        """

    def tick(self, t: float, eta: Annotated[NDArray[numpy.float64], dict(order='C', device='cpu', writable=False)], nu: Annotated[NDArray[numpy.float64], dict(order='C', device='cpu', writable=False)], attitude_stamp: float, position_stamp: float, q: Annotated[NDArray[numpy.float64], dict(order='C', device='cpu', writable=False)], qdot: Annotated[NDArray[numpy.float64], dict(order='C', device='cpu', writable=False)], p: Annotated[NDArray[numpy.float64], dict(order='C', device='cpu', writable=False)], R: Annotated[NDArray[numpy.float64], dict(order='C', device='cpu', writable=False)], v: Annotated[NDArray[numpy.float64], dict(order='C', device='cpu', writable=False)], w: Annotated[NDArray[numpy.float64], dict(order='C', device='cpu', writable=False)], a: Annotated[NDArray[numpy.float64], dict(order='C', device='cpu', writable=False)], alpha: Annotated[NDArray[numpy.float64], dict(order='C', device='cpu', writable=False)], slow: bool) -> bool:
        """The whole tick into the law's output views; False: the safe output."""

    @property
    def est_eta(self) -> NDArray[numpy.float64]: ...

    @property
    def est_nu(self) -> NDArray[numpy.float64]: ...

    @property
    def est_nu_dot(self) -> NDArray[numpy.float64]: ...

    @property
    def vehicle_age(self) -> float: ...

    @property
    def started(self) -> bool: ...

    @started.setter
    def started(self, arg: bool, /) -> None: ...

class ThrusterLags:
    """The thrusters' first-order lags and wrench."""

    def __init__(self, B: Annotated[NDArray[numpy.float64], dict(order='C', device='cpu', writable=False)], B_pinv: Annotated[NDArray[numpy.float64], dict(order='C', device='cpu', writable=False)], max_thrust: Annotated[NDArray[numpy.float64], dict(order='C', device='cpu', writable=False)], gain: Annotated[NDArray[numpy.float64], dict(order='C', device='cpu', writable=False)]) -> None:
        """
        B (6 x m, per N of thrust), its allocation matrix (m x 6), the thrust limits (N) and the per-step lag gains (m each).
        """

    def allocate(self, tau_v: Annotated[NDArray[numpy.float64], dict(order='C', device='cpu', writable=False)]) -> bool:
        """
        Command the thrusts that give the body wrench tau_v (6), scaled into the limits; True when scaled; non-finite or missized: zero thrust.
        """

    @property
    def thrust(self) -> NDArray[numpy.float64]:
        """Actual thrusts (N), a view."""

    @property
    def command(self) -> NDArray[numpy.float64]:
        """Commanded thrusts (N), a view."""

    @property
    def wrench(self) -> NDArray[numpy.float64]:
        """B T (N, N m, body axes), a view."""

    @property
    def idle(self) -> bool:
        """Nothing to do until the next command."""

    @idle.setter
    def idle(self, arg: bool, /) -> None: ...

    def step(self) -> None:
        """Advance the lags by one plant step (the wrench is updated)."""

class Disturbance:
    """The wave and random wrench (NED)."""

    def __init__(self, wave_force: float, wave_period: float, direction: Annotated[NDArray[numpy.float64], dict(order='C', device='cpu', writable=False)], omega: Annotated[NDArray[numpy.float64], dict(order='C', device='cpu', writable=False)], phase: Annotated[NDArray[numpy.float64], dict(order='C', device='cpu', writable=False)], amplitude: Annotated[NDArray[numpy.float64], dict(order='C', device='cpu', writable=False)]) -> None:
        """
        F_0 (N), T (s; 0: no wave), d (NED unit); the random part's w, phi, a (6 x K each).
        """

    @property
    def active(self) -> bool: ...

    def wrench(self, t: float) -> Annotated[NDArray[numpy.float64], dict(shape=(6), order='C')]:
        """[F; M] at time t (s): N, N m, NED axes at the body origin."""

class Encoders:
    """The joint encoders: quantized q, filtered qdot."""

    def __init__(self, n: int, counts_per_rev: int, omega_c: float) -> None: ...

    @property
    def q(self) -> NDArray[numpy.float64]: ...

    @property
    def qdot(self) -> NDArray[numpy.float64]: ...

    @property
    def t(self) -> float: ...

    def reset(self, q: Annotated[NDArray[numpy.float64], dict(order='C', device='cpu', writable=False)], t: float) -> None:
        """
        Start at q (rad) and time t (s) with zero velocity (missized q: ignored).
        """

    def sample(self, q: Annotated[NDArray[numpy.float64], dict(order='C', device='cpu', writable=False)], t: float) -> None:
        """One sample of the true q (rad) at time t (s) (missized q: ignored)."""

def advance(plant: Plant, thrusters: ThrusterLags | None, disturbance: Disturbance, t: float, t_end: float, t_sample: float, tau_m: Annotated[NDArray[numpy.float64], dict(order='C', device='cpu', writable=False)]) -> float:
    """
    Step the plant from t while t + dt/2 <= t_end, stopping after the step that reaches t_sample; the time reached (t when tau_m is missized).
    """
