"""The model's named frames (``UvmsModel.link_frames``, ``tool_frame``): DH frame i+1 of the
arm, as the paper's chain of standard DH transforms from the mount, checked with numpy at
random joint angles. The live view draws the links at these frames."""

from __future__ import annotations

import math

import numpy as np
import pinocchio as pin

from uvmsd.cli import DEFAULT_CONFIG
from uvmsd.config import load_config
from uvmsd.model import build_model, configuration


def dh(q: float, link) -> np.ndarray:
    """``Rz(q + theta_offset) Tz(d) Tx(a) Rx(alpha)`` (homogeneous, numpy)."""
    th, a, al, d = q + link.dh.theta_offset, link.dh.a, link.dh.alpha, link.dh.d
    ct, st, ca, sa = math.cos(th), math.sin(th), math.cos(al), math.sin(al)
    return np.array([[ct, -st * ca, st * sa, a * ct], [st, ct * ca, -ct * sa, a * st],
                     [0.0, sa, ca, d], [0.0, 0.0, 0.0, 1.0]])


def test_link_frames_are_the_dh_chain_from_the_mount():
    plant = load_config(DEFAULT_CONFIG).plant
    model = build_model(plant)
    links = plant.manipulator.links
    assert len(model.link_frames) == model.n == len(links)
    data = model.rigid.createData()
    rng = np.random.default_rng(7)
    for _ in range(5):
        q = rng.uniform(-2.5, 2.5, model.n)
        pin.framesForwardKinematics(model.rigid, data, configuration(np.zeros(6), q))
        T = np.asarray(plant.manipulator.mount.homogeneous)
        for i, link in enumerate(links):
            T = T @ dh(q[i], link)
            frame = model.link_frames[i]
            assert model.rigid.frames[frame].name == link.name + "_dh"
            np.testing.assert_allclose(data.oMf[frame].homogeneous, T, atol=1e-12)
        tool = T @ np.asarray(plant.manipulator.end_effector.homogeneous)
        np.testing.assert_allclose(data.oMf[model.tool_frame].homogeneous, tool, atol=1e-12)
