"""
The compiled core of uvmsd: the UVMS model (Eqs. 25, 36-47, 53) and the plant's integrator on Pinocchio.
"""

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
    """Only M, h, g and the CB Jacobians (Eq. 25)."""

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
