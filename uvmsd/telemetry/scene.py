"""Foxglove 3D topics of the robot: ``foxglove.FrameTransforms`` and ``foxglove.SceneUpdate``.

Frames: ``ned`` (inertial NED), ``vehicle`` (body FRD, pose ``eta``), one frame per DH link frame
(named after the link) and ``tool``, each link frame and the tool given in ``vehicle``; ``map`` is
``ned`` turned z-up (x east, y north) so that Foxglove's default up axis shows the scene upright.
The shapes are frame-locked: the vehicle a sphere of its displaced volume, each link a cylinder
from the previous joint axis origin to its DH frame origin (a segment fixed in the link frame,
since joint i turns about the previous frame's z through its origin) plus a joint ball. In
``ned``: the tool target ``p_d`` (a ball), the tool's recent path ``p_e`` and the target's
recent path (line strips, :class:`Trail`). The live view and the MCAP record share these
encoders (one message, the same bytes to both).
Runs in the publisher process (Pinocchio forward kinematics), never on the control thread.
"""

from __future__ import annotations

import math
from collections import deque
from typing import Any

import numpy as np
import pinocchio as pin

from ..model import UvmsModel, configuration
from ..model.kinematics import quaternion_rpy

# map (x east, y north, z up) <- ned: a half turn about (1, 1, 0)/sqrt(2)
_MAP_NED = {"x": math.sqrt(0.5), "y": math.sqrt(0.5), "z": 0.0, "w": 0.0}
_EMPTY = ("arrows", "cubes", "lines", "triangles", "texts", "models")


def stamp(ns: int) -> dict[str, int]:
    """A Foxglove time ``{sec, nsec}`` from nanoseconds."""
    return {"sec": ns // 1_000_000_000, "nsec": ns % 1_000_000_000}


def _vec(p: np.ndarray) -> dict[str, float]:
    return {"x": float(p[0]), "y": float(p[1]), "z": float(p[2])}


def _quat(R: np.ndarray) -> dict[str, float]:
    q = pin.Quaternion(np.asarray(R, float))
    return {"x": q.x, "y": q.y, "z": q.z, "w": q.w}


def _strip(trail: Trail, color: dict[str, float], width: float) -> dict[str, Any]:
    """A ``foxglove.LinePrimitive`` line strip (type 0) through the points of ``trail``."""
    return {
        "type": 0,
        "pose": {
            "position": {"x": 0.0, "y": 0.0, "z": 0.0},
            "orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0},
        },
        "thickness": width,
        "scale_invariant": False,
        "points": [{"x": x, "y": y, "z": z} for x, y, z in trail.points],
        "color": color,
        "colors": [],
        "indices": [],
    }


def _color(r: float, g: float, b: float, a: float = 1.0) -> dict[str, float]:
    return {"r": r, "g": g, "b": b, "a": a}


class Trail:
    """Recent points of a moving point: one every ``spacing_s`` at most, the last ``age_s``."""

    def __init__(self, spacing_s: float = 0.1, age_s: float = 10.0):
        self.spacing_s = spacing_s
        self.points: deque[tuple[float, float, float]] = deque(maxlen=int(age_s / spacing_s))
        self._last = -math.inf

    def add(self, t: float, p: np.ndarray) -> None:
        """Offer point ``p`` (3, m) at time ``t`` (s); kept when ``spacing_s`` has passed (a
        jump back in time restarts the trail) and finite."""
        if t < self._last:
            self.points.clear()
            self._last = -math.inf
        if t - self._last >= self.spacing_s and np.isfinite(p).all():
            self.points.append((float(p[0]), float(p[1]), float(p[2])))
            self._last = t


class RobotScene:
    """Poses and shapes of the vehicle and arm of ``model`` (Pinocchio data owned here)."""

    def __init__(self, model: UvmsModel):
        self.model = model
        self.data = model.rigid.createData()
        links = model.plant.manipulator.links
        self.frame_names = [link.name for link in links]
        self._frames = list(model.link_frames)
        self._qpin = np.zeros(model.nq)
        self._zero6 = np.zeros(6)
        self._shapes = self._link_shapes()

    def _poses(self, q: np.ndarray) -> list[pin.SE3]:
        """vehicle <- link frame i (i = 0..n-1), then vehicle <- tool, at joint positions q."""
        configuration(self._zero6, q, self._qpin)
        pin.framesForwardKinematics(self.model.rigid, self.data, self._qpin)
        oMf = self.data.oMf
        return [oMf[f] for f in self._frames] + [oMf[self.model.tool_frame]]

    def transforms(self, ns: int, eta: np.ndarray, q: np.ndarray) -> dict[str, Any]:
        """The ``foxglove.FrameTransforms`` at time ``ns`` (ns) of pose ``eta`` and joints ``q``."""
        ts = stamp(ns)

        def tf(parent: str, child: str, p: Any, rot: dict[str, float]) -> dict[str, Any]:
            return {
                "timestamp": ts,
                "parent_frame_id": parent,
                "child_frame_id": child,
                "translation": p if isinstance(p, dict) else _vec(p),
                "rotation": rot,
            }

        qx, qy, qz, qw = quaternion_rpy(float(eta[3]), float(eta[4]), float(eta[5]))
        out = [
            tf("map", "ned", {"x": 0.0, "y": 0.0, "z": 0.0}, _MAP_NED),
            tf("ned", "vehicle", eta[:3], {"x": qx, "y": qy, "z": qz, "w": qw}),
        ]
        for name, M in zip([*self.frame_names, "tool"], self._poses(q), strict=True):
            out.append(tf("vehicle", name, M.translation, _quat(M.rotation)))
        return {"transforms": out}

    def _link_shapes(self) -> list[tuple[str, np.ndarray, float]]:
        """(frame, start point in that frame, radius) of each segment ending at its origin."""
        plant = self.model.plant
        links = plant.manipulator.links
        poses = self._poses(np.zeros(self.model.n))
        previous = np.asarray(plant.manipulator.mount.xyz, float)  # DH frame 0 origin in B
        out = []
        for i, M in enumerate(poses):
            start = M.actInv(previous)  # previous origin in this frame: constant in q
            if i < len(links):
                name, volume = links[i].name, float(links[i].volume)
            else:
                name, volume = "tool", 0.0
            length = float(np.linalg.norm(start))
            radius = math.sqrt(volume / (math.pi * length)) if length > 1e-6 and volume else 0.02
            out.append((name, start, min(max(radius, 0.015), 0.06)))
            previous = M.translation.copy()
        return out

    def scene(
        self,
        ns: int,
        target: np.ndarray | None = None,
        tool_path: Trail | None = None,
        target_path: Trail | None = None,
    ) -> dict[str, Any]:
        """The ``foxglove.SceneUpdate`` at time ``ns`` (ns): vehicle sphere, link shapes, and in
        ``ned`` the tool ``target`` (3, m; none when None or not finite) and the two paths."""
        ts, forever = stamp(ns), {"sec": 0, "nsec": 0}
        identity = {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}

        def entity(
            frame: str, spheres: list, cylinders: list, eid: str | None = None, lines: list = ()
        ) -> dict[str, Any]:
            e = {
                "timestamp": ts,
                "frame_id": frame,
                "id": eid or frame,
                "lifetime": forever,
                "frame_locked": True,
                "metadata": [],
                "spheres": spheres,
                "cylinders": cylinders,
            }
            e.update({key: [] for key in _EMPTY})
            e["lines"] = list(lines)
            return e

        def sphere(p: np.ndarray, d: float, color: dict) -> dict[str, Any]:
            return {
                "pose": {"position": _vec(p), "orientation": identity},
                "size": {"x": d, "y": d, "z": d},
                "color": color,
            }

        vehicle = self.model.plant.vehicle
        diameter = 2.0 * (3.0 * float(vehicle.volume) / (4.0 * math.pi)) ** (1.0 / 3.0)
        cb = np.asarray(vehicle.center_of_buoyancy, float)
        entities = [entity("vehicle", [sphere(cb, diameter, _color(1.0, 0.8, 0.1, 0.6))], [])]
        link_color, joint_color = _color(0.55, 0.6, 0.7), _color(0.2, 0.3, 0.45)
        for frame, start, radius in self._shapes:
            length = float(np.linalg.norm(start))
            cylinders = []
            if length > 1e-6:
                axis = pin.Quaternion.FromTwoVectors(np.array([0.0, 0.0, 1.0]), -start / length)
                cylinders.append(
                    {
                        "pose": {
                            "position": _vec(start / 2.0),
                            "orientation": {"x": axis.x, "y": axis.y, "z": axis.z, "w": axis.w},
                        },
                        "size": {"x": 2 * radius, "y": 2 * radius, "z": length},
                        "bottom_scale": 1.0,
                        "top_scale": 1.0,
                        "color": link_color,
                    }
                )
            ball = sphere(start, 2.4 * radius, joint_color)
            entities.append(entity(frame, [ball], cylinders))
        target_color = _color(0.1, 0.85, 0.3, 0.9)
        balls = []
        if target is not None and np.isfinite(target).all():
            balls = [sphere(np.asarray(target, float), 0.05, target_color)]
        lines = [
            _strip(trail, color, width)
            for trail, color, width in (
                (tool_path, _color(0.2, 0.6, 1.0), 0.01),
                (target_path, target_color, 0.005),
            )
            if trail is not None and len(trail.points) > 1
        ]
        entities.append(entity("ned", balls, [], eid="target", lines=lines))
        return {"deletions": [], "entities": entities}
