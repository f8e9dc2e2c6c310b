"""Vehicle kinematics: Euler ZYX attitude, the vehicle Jacobian ``J_v`` (Eq. 1), DH transforms.

Conventions (docs/conventions.md): NED inertial frame, FRD body frame,
``eta = [x, y, z, roll, pitch, yaw]`` with ``R = Rz(yaw) Ry(pitch) Rx(roll)`` (inertial <- body),
``nu = [u, v, w, p, q, r]`` body-fixed. Pinocchio's free-flyer stores ``[x y z qx qy qz qw]``.
"""

from __future__ import annotations

import math

import numpy as np


def rotation_rpy(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """``R = Rz(yaw) Ry(pitch) Rx(roll)``, inertial <- body (Fossen Eq. 2.18)."""
    cr, sr = math.cos(roll), math.sin(roll)
    cp, sp = math.cos(pitch), math.sin(pitch)
    cy, sy = math.cos(yaw), math.sin(yaw)
    return np.array(
        [
            [cy * cp, -sy * cr + cy * sp * sr, sy * sr + cy * cr * sp],
            [sy * cp, cy * cr + sr * sp * sy, -cy * sr + sp * sy * cr],
            [-sp, cp * sr, cp * cr],
        ]
    )


def quaternion_rpy(roll: float, pitch: float, yaw: float) -> tuple[float, float, float, float]:
    """Unit quaternion ``(x, y, z, w)`` of :func:`rotation_rpy` (ZYX order)."""
    cr, sr = math.cos(0.5 * roll), math.sin(0.5 * roll)
    cp, sp = math.cos(0.5 * pitch), math.sin(0.5 * pitch)
    cy, sy = math.cos(0.5 * yaw), math.sin(0.5 * yaw)
    return (
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
        cr * cp * cy + sr * sp * sy,
    )


def rpy_from_quaternion(x: float, y: float, z: float, w: float) -> np.ndarray:
    """``[roll, pitch, yaw]`` of a unit quaternion ``(x, y, z, w)`` (ZYX order)."""
    roll = math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    pitch = math.asin(max(-1.0, min(1.0, 2.0 * (w * y - z * x))))
    yaw = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return np.array([roll, pitch, yaw])


def euler_rate_matrix(roll: float, pitch: float) -> np.ndarray:
    """``T(eta_2)`` with ``eta_2_dot = T nu_2`` (Fossen Eq. 2.28); singular at pitch = +-pi/2."""
    cr, sr = math.cos(roll), math.sin(roll)
    cp, tp = math.cos(pitch), math.tan(pitch)
    return np.array([[1.0, sr * tp, cr * tp], [0.0, cr, -sr], [0.0, sr / cp, cr / cp]])


def J_v(eta: np.ndarray) -> np.ndarray:
    """Vehicle Jacobian of Eq. 1: ``eta_dot = J_v(eta) nu``, ``blockdiag(R, T)`` (6x6)."""
    J = np.zeros((6, 6))
    J[:3, :3] = rotation_rpy(eta[3], eta[4], eta[5])
    J[3:, 3:] = euler_rate_matrix(eta[3], eta[4])
    return J


def J_v_inv(eta: np.ndarray) -> np.ndarray:
    """``J_v(eta)^-1 = blockdiag(R^T, T^-1)`` (Eq. 1 inverted; used by Eqs. 48, 61, 64)."""
    cr, sr = math.cos(eta[3]), math.sin(eta[3])
    cp, sp = math.cos(eta[4]), math.sin(eta[4])
    J = np.zeros((6, 6))
    J[:3, :3] = rotation_rpy(eta[3], eta[4], eta[5]).T
    J[3:, 3:] = [[1.0, 0.0, -sp], [0.0, cr, sr * cp], [0.0, -sr, cr * cp]]
    return J


def J_v_dot(eta: np.ndarray, nu: np.ndarray) -> np.ndarray:
    """Time derivative of ``J_v(eta)`` along ``eta_dot = J_v nu`` (needed by Eqs. 60, 64).

    ``d/dt R = R S(nu_2)``; ``d/dt T = dT/droll * roll_dot + dT/dpitch * pitch_dot``.
    """
    roll, pitch = eta[3], eta[4]
    R = rotation_rpy(roll, pitch, eta[5])
    T = euler_rate_matrix(roll, pitch)
    roll_dot, pitch_dot, _ = T @ nu[3:]
    cr, sr = math.cos(roll), math.sin(roll)
    cp, tp = math.cos(pitch), math.tan(pitch)
    sec2 = 1.0 / (cp * cp)
    dT_droll = np.array([[0.0, cr * tp, -sr * tp], [0.0, -sr, -cr], [0.0, cr / cp, -sr / cp]])
    dT_dpitch = np.array(
        [[0.0, sr * sec2, cr * sec2], [0.0, 0.0, 0.0], [0.0, sr * tp / cp, cr * tp / cp]]
    )
    w = nu[3:]
    S = np.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]])
    Jd = np.zeros((6, 6))
    Jd[:3, :3] = R @ S
    Jd[3:, 3:] = dT_droll * roll_dot + dT_dpitch * pitch_dot
    return Jd


def dh_tail(a: float, alpha: float, d: float) -> np.ndarray:
    """``Tz(d) Tx(a) Rx(alpha)``: the part of a distal DH transform after the joint rotation.

    The whole transform is ``T_{i-1,i} = Rz(q_i + theta_offset) Tz(d) Tx(a) Rx(alpha)``.
    """
    ca, sa = math.cos(alpha), math.sin(alpha)
    return np.array([[1.0, 0.0, 0.0, a], [0.0, ca, -sa, 0.0], [0.0, sa, ca, d], [0, 0, 0, 1.0]])


def rot_z(theta: float) -> np.ndarray:
    """Homogeneous rotation about z."""
    c, s = math.cos(theta), math.sin(theta)
    return np.array([[c, -s, 0.0, 0.0], [s, c, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0], [0, 0, 0, 1.0]])
