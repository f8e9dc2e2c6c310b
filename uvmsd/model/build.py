"""Build the immutable UVMS model from a plant description (docs/conventions.md, docs/config.md).

The rigid multibody system goes to Pinocchio: a free-flyer root whose velocity is the body-fixed
``nu`` (Pinocchio's free-flyer velocity is the body twist in body axes) and one revolute joint per
distal DH row. Hydrodynamics is kept beside it as stacked per-body arrays (added mass, damping at
each centre of buoyancy) that :mod:`uvmsd.model.dynamics` applies through body Jacobians.
Buoyancy is a second Pinocchio model of the same tree whose bodies carry mass ``-rho V`` at their
centres of buoyancy, so that its generalized gravity is the buoyancy term of ``g`` (Eq. 39).

The per-tick numerics run in the compiled core (:mod:`uvmsd.model._core`, ``cpp/``), which gets
the same tree as arrays (joint placements, inertias, the tool and CB frames): it rebuilds the
Pinocchio models in C++ from Pinocchio's headers, so nothing binary is shared with ``pin``.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
import pinocchio as pin

from ..errors import ModelError
from . import _core
from .kinematics import dh_tail, rot_z

_HYDRO_EPS = 0.0  # a body is "hydrodynamic" when any added-mass or damping entry is non-zero


@dataclass(frozen=True, eq=False)
class UvmsModel:
    """The fixed part of the model; build with :func:`build_model`, share between threads.

    Attributes name the frames: ``link_frames[i]`` is DH frame i+1, ``tool_frame`` the tool
    point; ``hydro_frames`` the centre-of-buoyancy frame of each hydrodynamic body (``-1`` for
    the vehicle, whose body Jacobian is constant).
    """

    plant: Any
    n: int
    rigid: pin.Model
    buoyancy: pin.Model
    tool_frame: int
    link_frames: tuple[int, ...]
    hydro_frames: tuple[int, ...]
    hydro_added_mass: np.ndarray  # (N, 6, 6) at each CB, body axes
    hydro_linear_damping: np.ndarray  # (6N,) stacked per body
    hydro_quadratic_damping: np.ndarray  # (6N,)
    q_min: np.ndarray
    q_max: np.ndarray
    qdot_max: np.ndarray
    tau_max: np.ndarray
    core: _core.Model  # the compiled model (same tree, hydrodynamics and current)

    @property
    def nv(self) -> int:
        """Number of quasi-velocities ``6 + n``."""
        return 6 + self.n

    @property
    def nq(self) -> int:
        """Size of Pinocchio's configuration ``[x y z qx qy qz qw q_1..q_n]``."""
        return 7 + self.n



def _se3(T: np.ndarray) -> pin.SE3:
    return pin.SE3(np.array(T[:3, :3]), np.array(T[:3, 3]))


def _rigid_inertia(body: Any) -> pin.Inertia:
    return pin.Inertia(float(body.mass), body.center_of_gravity, body.inertia)  # float arrays


def _buoyant_point(rho: float) -> Callable[[Any], pin.Inertia]:
    def inertia(body: Any) -> pin.Inertia:
        return pin.Inertia(-rho * float(body.volume), body.center_of_buoyancy, np.zeros((3, 3)))

    return inertia


def _add_frame(model: pin.Model, name: str, joint: int, placement: pin.SE3) -> int:
    # append_inertia=False: a frame must not add (zero) inertia to its joint
    return model.addFrame(pin.Frame(name, joint, 0, placement, pin.FrameType.OP_FRAME), False)


def _tree(plant: Any, inertia_of: Callable[[Any], pin.Inertia]) -> pin.Model:
    """The kinematic tree with one body per joint; ``inertia_of(body)`` in the body's frame."""
    env, vehicle, arm = plant.environment, plant.vehicle, plant.manipulator
    model = pin.Model()
    model.gravity = pin.Motion(np.array([0.0, 0.0, float(env.gravity), 0.0, 0.0, 0.0]))
    parent = model.addJoint(0, pin.JointModelFreeFlyer(), pin.SE3.Identity(), "vehicle")
    # one body per joint: set the inertia instead of appendBodyToJoint, whose merge of inertias
    # divides by max(total mass, eps) and so breaks the negative buoyancy masses
    model.inertias[parent] = inertia_of(vehicle)
    _add_frame(model, "vehicle", parent, pin.SE3.Identity())
    previous_tail = arm.mount.homogeneous
    for link in arm.links:
        placement = previous_tail @ rot_z(float(link.dh.theta_offset))
        joint = model.addJoint(parent, pin.JointModelRZ(), _se3(placement), link.name)
        tail = dh_tail(float(link.dh.a), float(link.dh.alpha), float(link.dh.d))
        model.inertias[joint] = inertia_of(link).se3Action(_se3(tail))
        _add_frame(model, link.name + "_dh", joint, _se3(tail))
        parent, previous_tail = joint, tail
    tool = previous_tail @ arm.end_effector.homogeneous
    _add_frame(model, "tool", parent, _se3(tool))
    return model


def _is_hydrodynamic(body: Any) -> bool:
    return bool(
        np.any(np.abs(body.added_mass) > _HYDRO_EPS)
        or np.any(np.abs(body.linear_damping) > _HYDRO_EPS)
        or np.any(np.abs(body.quadratic_damping) > _HYDRO_EPS)
    )


def build_model(plant: Any) -> UvmsModel:
    """Build the model of a plant (``uvmsd.config.Plant``: environment, vehicle, manipulator)."""
    links = tuple(plant.manipulator.links)
    if not links:
        raise ModelError("the manipulator needs at least one link")
    rho = float(plant.environment.water_density)
    rigid = _tree(plant, _rigid_inertia)
    buoyancy = _tree(plant, _buoyant_point(rho))
    n = len(links)

    link_frames = tuple(rigid.getFrameId(link.name + "_dh") for link in links)
    hydro_frames: list[int] = []
    added, lin, quad = [], [], []
    bodies = [(plant.vehicle, None), *zip(links, link_frames, strict=True)]
    for body, dh_frame in bodies:
        if not _is_hydrodynamic(body):
            continue
        if dh_frame is None:  # the vehicle: its CB terms ride on the free-flyer
            hydro_frames.append(-1)
        else:
            f = rigid.frames[dh_frame]
            cb = f.placement * pin.SE3(np.eye(3), body.center_of_buoyancy)
            name = rigid.names[f.parentJoint] + "_cb"
            hydro_frames.append(_add_frame(rigid, name, f.parentJoint, cb))
        added.append(body.added_mass)  # float arrays (the config's)
        lin.append(body.linear_damping)
        quad.append(body.quadratic_damping)
    N = len(hydro_frames)
    added_arr = np.array(added).reshape(N, 6, 6)
    lin_arr, quad_arr = np.array(lin).reshape(N, 6), np.array(quad).reshape(N, 6)
    tool_frame = rigid.getFrameId("tool")
    core = _compiled(plant, rigid, buoyancy, tool_frame, hydro_frames, added_arr, lin_arr, quad_arr)

    def limits(attr: str) -> np.ndarray:
        return np.array([float(getattr(link.joint, attr)) for link in links])

    return UvmsModel(
        plant=plant,
        n=n,
        rigid=rigid,
        buoyancy=buoyancy,
        tool_frame=tool_frame,
        link_frames=link_frames,
        hydro_frames=tuple(hydro_frames),
        hydro_added_mass=added_arr,
        hydro_linear_damping=lin_arr.reshape(6 * N),
        hydro_quadratic_damping=quad_arr.reshape(6 * N),
        q_min=limits("min"),
        q_max=limits("max"),
        qdot_max=limits("max_velocity"),
        tau_max=limits("max_torque"),
        core=core,
    )


def _inertias(model: pin.Model) -> np.ndarray:
    """``(njoints - 1, 13)``: mass, centre, 3x3 inertia about the centre, in each joint frame."""
    rows = []
    for inertia in list(model.inertias)[1:]:
        rows.append([inertia.mass, *inertia.lever, *np.asarray(inertia.inertia).ravel()])
    return np.array(rows, float)


def _compiled(
    plant: Any,
    rigid: pin.Model,
    buoyancy: pin.Model,
    tool_frame: int,
    hydro_frames: list[int],
    added_mass: np.ndarray,
    linear_damping: np.ndarray,
    quadratic_damping: np.ndarray,
) -> _core.Model:
    """The compiled model of the same tree; the vehicle's CB frame (``-1`` in
    ``hydro_frames``) is the free-flyer joint with the CB offset."""
    joints, placements = [], []
    for frame in hydro_frames:
        if frame < 0:
            cb = np.asarray(plant.vehicle.center_of_buoyancy, float)
            joints.append(1)
            placements.append(pin.SE3(np.eye(3), cb).homogeneous)
        else:
            joints.append(rigid.frames[frame].parentJoint)
            placements.append(rigid.frames[frame].placement.homogeneous)
    tool = rigid.frames[tool_frame]
    return _core.Model(
        gravity=float(plant.environment.gravity),
        placements=np.array([X.homogeneous for X in list(rigid.jointPlacements)[1:]]),
        rigid_inertias=_inertias(rigid),
        buoyancy_inertias=_inertias(buoyancy),
        tool_joint=int(tool.parentJoint),
        tool_placement=np.array(tool.placement.homogeneous),
        hydro_joints=np.array(joints, np.int32),
        hydro_placements=np.array(placements, float).reshape(-1, 4, 4),
        added_mass=np.ascontiguousarray(added_mass),
        linear_damping=np.ascontiguousarray(linear_damping),
        quadratic_damping=np.ascontiguousarray(quadratic_damping),
        current=np.array(plant.environment.current, float).reshape(3),
    )
