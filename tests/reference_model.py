"""An independent reference implementation of the UVMS model of docs/conventions.md (test-only).

Plain numpy, written for reading, not speed; it shares no code with ``uvmsd.model`` and does
not use Pinocchio. Conventions (the contract):

- NED inertial frame, gravity ``+z``; vehicle pose from ``eta``: ``R = Rz(yaw) Ry(pitch) Rx(roll)``.
- Twists ``[linear; angular]`` in the axes of the frame they belong to (body twists),
  wrenches ``[force; moment]``. ``X(T)`` maps the twist of a frame a to that of a frame b whose
  pose in a is ``T``: ``v_b = [R^T (v_a + w_a x p); R^T w_a]``; its transpose maps a wrench at
  b (b axes) to the same wrench at a (a axes).
- Arm: standard DH, ``T_{i-1,i} = Rz(q_i + theta_offset) Tz(d) Tx(a) Rx(alpha)``; DH frame 0 is
  at ``mount`` in the body frame; link i's quantities are given in DH frame i; joint i turns
  about ``z_{i-1}``; the tool frame is at ``end_effector`` in frame n.
- Each body: rigid inertia at its CG (mass, inertia about the CG, body axes); weight ``m g``
  down (+z) at the CG; buoyancy ``rho g V`` up at the CB; at the CB, with the twist relative to
  the water ``v_r = v - [R^T v_c; 0]`` (uniform inertial current ``v_c``): added-mass wrench
  ``M_A a_r + v_r x* (M_A v_r)`` with ``a_r = dv_r/dt = a + [w x R^T v_c; 0]`` and damping
  ``(D_lin + D_quad |v_r|) v_r`` (elementwise).

Equations of motion: ``M(q) mu_dot + h = tau`` with ``tau = rnea(mu, mu_dot)`` from a recursive
Newton-Euler pass; ``M = sum_i J_i^T Mbb_i J_i`` from body Jacobians built column by column.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

E6 = np.array([0.0, 0.0, 0.0, 0.0, 0.0, 1.0])  # unit rotation about z, as a twist


# ------------------------------------------------------------------ small geometry


def skew(a: np.ndarray) -> np.ndarray:
    return np.array([[0.0, -a[2], a[1]], [a[2], 0.0, -a[0]], [-a[1], a[0], 0.0]])


def rot_x(t: float) -> np.ndarray:
    c, s = np.cos(t), np.sin(t)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def rot_y(t: float) -> np.ndarray:
    c, s = np.cos(t), np.sin(t)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def rot_z(t: float) -> np.ndarray:
    c, s = np.cos(t), np.sin(t)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def rpy_rotation(roll: float, pitch: float, yaw: float) -> np.ndarray:
    return rot_z(yaw) @ rot_y(pitch) @ rot_x(roll)


def homogeneous(R: np.ndarray, p: np.ndarray) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = p
    return T


def dh(theta: float, d: float, a: float, alpha: float) -> np.ndarray:
    """``Rz(theta) Tz(d) Tx(a) Rx(alpha)`` as a product of the four elementary transforms."""
    Rz = homogeneous(rot_z(theta), np.zeros(3))
    Tz = homogeneous(np.eye(3), np.array([0.0, 0.0, d]))
    Tx = homogeneous(np.eye(3), np.array([a, 0.0, 0.0]))
    Rx = homogeneous(rot_x(alpha), np.zeros(3))
    return Rz @ Tz @ Tx @ Rx


def X(T: np.ndarray) -> np.ndarray:
    """Twist transform into a frame whose pose in the current frame is ``T``."""
    R, p = T[:3, :3], T[:3, 3]
    out = np.zeros((6, 6))
    out[:3, :3] = R.T
    out[:3, 3:] = -R.T @ skew(p)
    out[3:, 3:] = R.T
    return out


def X_point(p: np.ndarray) -> np.ndarray:
    """Twist transform to a point ``p`` of the same body, same axes."""
    return X(homogeneous(np.eye(3), p))


def cross_motion(v: np.ndarray, m: np.ndarray) -> np.ndarray:
    """``v x m`` for twists: ``[w x m_lin + v_lin x m_ang; w x m_ang]``."""
    return np.concatenate([np.cross(v[3:], m[:3]) + np.cross(v[:3], m[3:]), np.cross(v[3:], m[3:])])


def cross_force(v: np.ndarray, f: np.ndarray) -> np.ndarray:
    """``v x* f`` for a wrench: ``[w x f_lin; w x f_ang + v_lin x f_lin]``."""
    return np.concatenate([np.cross(v[3:], f[:3]), np.cross(v[3:], f[3:]) + np.cross(v[:3], f[:3])])


def so3_log(R: np.ndarray) -> np.ndarray:
    """Rotation vector of ``R`` (angle < pi)."""
    c = np.clip(0.5 * (np.trace(R) - 1.0), -1.0, 1.0)
    angle = np.arccos(c)
    w = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    if angle < 1e-9:
        return 0.5 * w
    return angle / (2.0 * np.sin(angle)) * w


# ------------------------------------------------------------------ the plant


@dataclass
class RefBody:
    mass: float
    cg: np.ndarray
    inertia: np.ndarray  # about the CG, body axes
    volume: float
    cb: np.ndarray
    added_mass: np.ndarray  # 6x6 at the CB, body axes
    linear_damping: np.ndarray
    quadratic_damping: np.ndarray

    @classmethod
    def of(cls, body) -> RefBody:
        a = lambda x: np.array(x, dtype=float)  # noqa: E731
        return cls(
            float(body.mass),
            a(body.center_of_gravity),
            a(body.inertia).reshape(3, 3),
            float(body.volume),
            a(body.center_of_buoyancy),
            a(body.added_mass).reshape(6, 6),
            a(body.linear_damping),
            a(body.quadratic_damping),
        )

    def rigid_inertia_at_origin(self) -> np.ndarray:
        """6x6 inertia at the body frame origin: blockdiag(m I, I_c) at the CG, moved there."""
        at_cg = np.zeros((6, 6))
        at_cg[:3, :3] = self.mass * np.eye(3)
        at_cg[3:, 3:] = self.inertia
        Xc = X_point(self.cg)
        return Xc.T @ at_cg @ Xc

    def added_mass_at_origin(self) -> np.ndarray:
        Xb = X_point(self.cb)
        return Xb.T @ self.added_mass @ Xb


class Reference:
    """The reference model of one plant (``uvmsd.config.Plant``-shaped object)."""

    def __init__(self, plant):
        env, arm = plant.environment, plant.manipulator
        self.gravity = float(env.gravity)
        self.rho = float(env.water_density)
        self.current = np.array(env.current, dtype=float)
        self.bodies = [RefBody.of(plant.vehicle)] + [RefBody.of(link) for link in arm.links]
        self.dh_rows = [
            (float(k.dh.theta_offset), float(k.dh.d), float(k.dh.a), float(k.dh.alpha))
            for k in arm.links
        ]
        self.n = len(self.dh_rows)
        self.nv = 6 + self.n
        self.mount = self._pose(arm.mount)
        self.end_effector = self._pose(arm.end_effector)

    @staticmethod
    def _pose(pose) -> np.ndarray:
        return homogeneous(rpy_rotation(*np.asarray(pose.rpy, float)), np.asarray(pose.xyz, float))

    # -------------------------------------------------------------- kinematics

    def vehicle_pose(self, eta: np.ndarray) -> np.ndarray:
        return homogeneous(rpy_rotation(eta[3], eta[4], eta[5]), np.asarray(eta[:3], float))

    def joint_transforms(self, q: np.ndarray) -> list[np.ndarray]:
        """``T_{i-1,i}(q_i)`` for i = 1..n."""
        return [dh(qi + th, d, a, al) for qi, (th, d, a, al) in zip(q, self.dh_rows, strict=True)]

    def frames_in_body(self, q: np.ndarray) -> list[np.ndarray]:
        """Poses in the vehicle frame of DH frames 0..n, then the tool frame (n + 2 entries)."""
        out = [self.mount]
        for A in self.joint_transforms(q):
            out.append(out[-1] @ A)
        out.append(out[-1] @ self.end_effector)
        return out

    def body_jacobian(self, q: np.ndarray, k: int) -> np.ndarray:
        """Local body Jacobian (6 x nv) of frame k of ``frames_in_body`` (k = 0: DH frame 0, ..,
        n + 1: tool), column by column: the vehicle's twist moved to frame k, and joint j's
        unit twist about ``z_{j-1}`` moved to frame k for the joints j <= k."""
        F = self.frames_in_body(q)
        J = np.zeros((6, self.nv))
        J[:, :6] = X(F[k])
        for j in range(1, min(k, self.n) + 1):  # joint j moves frames j..n and the tool
            J[:, 5 + j] = X(np.linalg.inv(F[j - 1]) @ F[k]) @ E6
        return J

    def link_jacobians(self, q: np.ndarray) -> list[np.ndarray]:
        """Body Jacobians of all bodies: vehicle (identity on nu) then links 1..n."""
        Jv = np.zeros((6, self.nv))
        Jv[:, :6] = np.eye(6)
        return [Jv] + [self.body_jacobian(q, i) for i in range(1, self.n + 1)]

    def tool(self, eta: np.ndarray, q: np.ndarray):
        """``p_e`` (NED), ``R_e`` (NED <- tool) and ``J_e`` (mu -> [inertial velocity of the
        tool point; inertial angular velocity])."""
        T = self.vehicle_pose(eta) @ self.frames_in_body(q)[-1]
        R = T[:3, :3]
        J_local = self.body_jacobian(q, self.n + 1)
        J = np.vstack([R @ J_local[:3], R @ J_local[3:]])
        return T[:3, 3].copy(), R.copy(), J

    # -------------------------------------------------------------- dynamics

    def mass_matrix(self, q: np.ndarray) -> np.ndarray:
        """``M = sum_i J_i^T (M_RB,i + M_A,i) J_i``, both inertias at the body frame origin."""
        M = np.zeros((self.nv, self.nv))
        for body, J in zip(self.bodies, self.link_jacobians(q), strict=True):
            M += J.T @ (body.rigid_inertia_at_origin() + body.added_mass_at_origin()) @ J
        return M

    def body_wrench(
        self,
        body: RefBody,
        R: np.ndarray,
        v: np.ndarray,
        a: np.ndarray,
        *,
        gravity: bool = True,
        water_motion: bool = True,
    ) -> np.ndarray:
        """The wrench (at the body frame origin, body axes) that must act on the body from its
        joint to give it twist ``v`` and acceleration ``a`` against weight, buoyancy and water.

        ``gravity`` switches weight and buoyancy, ``water_motion`` the current (off: still
        water whatever the plant says).
        """
        w = np.zeros(6)
        # rigid body: Newton-Euler at the CG, body axes
        Xc = X_point(body.cg)
        I_cg = np.zeros((6, 6))
        I_cg[:3, :3] = body.mass * np.eye(3)
        I_cg[3:, 3:] = body.inertia
        vc, ac = Xc @ v, Xc @ a
        w += Xc.T @ (I_cg @ ac + cross_force(vc, I_cg @ vc))
        # water at the CB, relative to the (uniform) current
        vc_body = R.T @ self.current if water_motion else np.zeros(3)
        Xb = X_point(body.cb)
        v_r = Xb @ v - np.concatenate([vc_body, np.zeros(3)])
        a_r = Xb @ a + np.concatenate([np.cross(v[3:], vc_body), np.zeros(3)])
        p = body.added_mass @ v_r
        added = body.added_mass @ a_r + cross_force(v_r, p)
        damping = (body.linear_damping + body.quadratic_damping * np.abs(v_r)) * v_r
        w += Xb.T @ (added + damping)
        # weight at the CG and buoyancy at the CB act on the body: the joint supplies minus them
        if gravity:
            down = R.T @ np.array([0.0, 0.0, self.gravity])
            f_weight = body.mass * down
            f_buoyancy = -self.rho * body.volume * down
            moment = np.cross(body.cg, f_weight) + np.cross(body.cb, f_buoyancy)
            w -= np.concatenate([f_weight + f_buoyancy, moment])
        return w

    def _forward(self, eta, q, mu, mu_dot, **switches):
        """Forward pass: per body its pose in its parent, twist, acceleration and wrench."""
        R = self.vehicle_pose(eta)[:3, :3]
        v, a = np.array(mu[:6], float), np.array(mu_dot[:6], float)
        out = [(np.eye(4), v, a, self.body_wrench(self.bodies[0], R, v, a, **switches))]
        A = self.joint_transforms(q)
        for i in range(1, self.n + 1):
            T_parent = self.mount @ A[0] if i == 1 else A[i - 1]  # frame i in its parent body
            s = X(A[i - 1]) @ E6  # joint i's axis z_{i-1}, in frame i (constant in frame i)
            qd, qdd = mu[5 + i], mu_dot[5 + i]
            Xp = X(T_parent)
            v = Xp @ v + s * qd
            a = Xp @ a + s * qdd + cross_motion(v, s * qd)
            R = R @ T_parent[:3, :3]
            out.append((T_parent, v, a, self.body_wrench(self.bodies[i], R, v, a, **switches)))
        return out, A

    def rnea(self, eta, q, mu, mu_dot, **switches) -> np.ndarray:
        """``tau = M mu_dot + h`` by recursive Newton-Euler (``switches``: see body_wrench)."""
        bodies, A = self._forward(eta, q, mu, mu_dot, **switches)
        tau = np.zeros(self.nv)
        f = np.zeros(6)
        for i in range(self.n, 0, -1):
            T_parent, _, _, w = bodies[i]
            f = w + f  # wrench through joint i, at frame i
            tau[5 + i] = (X(A[i - 1]) @ E6) @ f
            f = X(T_parent).T @ f  # the same wrench at the parent's frame
        tau[:6] = bodies[0][3] + f
        return tau

    def h(self, eta, q, mu) -> np.ndarray:
        return self.rnea(eta, q, mu, np.zeros(self.nv))

    def g(self, eta, q) -> np.ndarray:
        """Weight and buoyancy only (no motion, still water)."""
        zero = np.zeros(self.nv)
        return self.rnea(eta, q, zero, zero, water_motion=False)

    def sigma_m(self, eta, q, mu, mu_dot) -> np.ndarray:
        """Base wrench (body axes, at the body origin) of a Newton-Euler pass of the arm alone
        driven by the vehicle's motion: what the vehicle applies to the arm (Eqs. 41-42)."""
        bodies, _ = self._forward(eta, q, mu, mu_dot)
        F = self.frames_in_body(q)
        return sum(X(F[i]).T @ bodies[i][3] for i in range(1, self.n + 1))

    def vehicle_terms(self, eta, q, mu, mu_dot) -> np.ndarray:
        """The vehicle body's own wrench ``M_v nu_dot + C_v nu + D_v nu + g_v`` (Eq. 43)."""
        bodies, _ = self._forward(eta, q, mu, mu_dot)
        return bodies[0][3]
