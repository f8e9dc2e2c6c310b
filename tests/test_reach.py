"""The reachability check of tool targets (uvmsd/control/reach.py): damped least squares from
the present posture inside the joint limits less a margin, checked step by step against the
rule written out here with Pinocchio's own kinematics, and its verdicts at the limits."""

from __future__ import annotations

import math
import re

import numpy as np
import pinocchio as pin
import pytest

from uvmsd.cli import DEFAULT_CONFIG
from uvmsd.config import load_config
from uvmsd.control import reach as reach_module
from uvmsd.control.linalg import orientation_error
from uvmsd.control.reach import Reach
from uvmsd.model import ModelData, build_model, configuration, evaluate

Q_NOMINAL = np.array([0.1, 1.8, 1.0, 1.3, 1.3, -1.0])
ETA = np.array([0.5, -0.2, 1.0, 0.05, -0.04, 0.3])
MARGIN = 0.05  # rad
_FORWARD = pin.framesForwardKinematics  # Pinocchio's own, also while a test records Reach's


@pytest.fixture(scope="module")
def model():
    return build_model(load_config(DEFAULT_CONFIG).plant)


def _pose(model, q, eta=ETA):
    """The tool pose from the model's own evaluation (not Reach's kinematics)."""
    data = evaluate(model, ModelData(model), configuration(eta, q), np.zeros(model.nv))
    return data.p_e.copy(), data.R_e.copy()


def _error(model, qpin, p, R):
    rigid = model.rigid
    data = rigid.createData()
    _FORWARD(rigid, data, qpin)
    oMf = data.oMf[model.tool_frame]
    return np.r_[p - oMf.translation, orientation_error(R, oMf.rotation)], data


@pytest.fixture
def visited(monkeypatch):
    """The configurations Reach evaluates, in order (one per iteration)."""
    seen: list[np.ndarray] = []

    def record(rigid, data, qpin):
        seen.append(np.array(qpin))
        return _FORWARD(rigid, data, qpin)

    monkeypatch.setattr(reach_module.pin, "framesForwardKinematics", record)
    return seen


def test_tool_pose_is_the_models(model):
    reach = Reach(model)
    for q in (Q_NOMINAL, Q_NOMINAL + 0.3):
        p, R = reach.tool_pose(ETA, q)
        p_e, R_e = _pose(model, q)
        np.testing.assert_allclose(p, p_e, atol=1e-12)
        np.testing.assert_allclose(R, R_e, atol=1e-12)


@pytest.mark.parametrize("target", ["near", "far", "beyond_the_limits"])
def test_every_iteration_is_the_clipped_damped_least_squares_step(model, visited, target):
    """``q_{k+1} = clip(q_k + clip(J^T (J J^T + lam^2 I)^-1 e, +-max_step), lo, hi)`` with the
    arm columns of the tool Jacobian (local-world-aligned), from ``q_0`` clipped into the
    limits less the margin; a solution is within the tolerances and the limits, a refusal
    names the error left at the last iteration; the search stops after 5 iterations that did
    not improve the best error norm by 1 %."""
    reach = Reach(model)
    lo, hi = model.q_min + MARGIN, model.q_max - MARGIN
    q0 = Q_NOMINAL.copy()
    if target == "near":
        p, R = _pose(model, Q_NOMINAL + np.array([0.2, -0.15, 0.1, 0.3, -0.2, 0.25]))
    elif target == "far":  # 3 m away: every step at max_step, then stalled
        p, R = _pose(model, Q_NOMINAL)
        p = p + np.array([3.0, 0.0, 0.0])
    else:  # joint 2 past its upper limit: the search presses against it
        q_t = Q_NOMINAL.copy()
        q_t[1] = model.q_max[1] + 0.3
        p, R = _pose(model, q_t)
        q0[1] = hi[1] - 0.01
    q, why = reach.solve(ETA, q0, p, R, MARGIN)
    assert len(visited) >= 2
    np.testing.assert_array_equal(visited[0][7:], np.clip(q0, lo, hi))
    clipped = limited = 0
    norms = []
    for k, qpin in enumerate(visited):
        e, data = _error(model, qpin, p, R)
        norms.append(math.sqrt(e @ e))
        if k + 1 == len(visited):
            break
        J = pin.computeFrameJacobian(model.rigid, data, qpin, model.tool_frame,
                                     pin.ReferenceFrame.LOCAL_WORLD_ALIGNED)[:, 6:]
        dq = J.T @ np.linalg.solve(J @ J.T + reach.lam**2 * np.eye(6), e)
        step = np.clip(dq, -reach.max_step, reach.max_step)
        want = np.clip(qpin[7:] + step, lo, hi)
        np.testing.assert_allclose(visited[k + 1][7:], want, atol=1e-12)
        clipped += int((step != dq).any())
        limited += int((want != qpin[7:] + step).any())
    e_last = _error(model, visited[-1], p, R)[0]
    if target == "near":
        assert why == "" and q is not None
        assert np.linalg.norm(e_last[:3]) < reach.tol_m
        assert np.linalg.norm(e_last[3:]) < reach.tol_rad
        assert np.all(q >= lo) and np.all(q <= hi)
        return
    assert q is None
    m = re.search(r"margin 0\.05 rad\): (\d+) mm / (\d+\.\d\d) rad short", why)
    assert m, why
    assert int(m.group(1)) == round(1e3 * np.linalg.norm(e_last[:3]))
    assert float(m.group(2)) == pytest.approx(np.linalg.norm(e_last[3:]), abs=0.005)
    # the stall rule: the last 1 % improvement of the best norm came 5 iterations before the end
    best, last = math.inf, 0
    for k, n in enumerate(norms):
        if n < 0.99 * best:
            best, last = n, k
    assert len(norms) == last + 6 < reach.iterations, (len(norms), last)
    assert clipped > 0 if target == "far" else limited > 0  # the clips were exercised


@pytest.mark.parametrize("side", ["lower", "upper"])
def test_a_target_inside_the_margin_band_is_refused_and_one_inside_the_limits_found(model, side):
    """A pose reached only with a joint between its limit and the margin is refused; moved
    back past the margin, the same joint finds it (and the start is clipped into the limits
    first: a start outside them that would already be at the target is no solution)."""
    reach = Reach(model)
    j = 4  # the wrist: no other joint makes up for it here
    q_t = Q_NOMINAL.copy()
    edge = model.q_min[j] if side == "lower" else model.q_max[j]
    inward = 1.0 if side == "lower" else -1.0
    q_t[j] = edge + inward * 0.5 * MARGIN
    p, R = _pose(model, q_t)
    q, why = reach.solve(ETA, Q_NOMINAL, p, R, MARGIN)
    assert q is None and "not reachable" in why
    q, why = reach.solve(ETA, q_t, p, R, MARGIN)  # starting AT the target, outside lo..hi
    assert q is None and "not reachable" in why
    q_t[j] = edge + inward * 2.0 * MARGIN
    p, R = _pose(model, q_t)
    q, why = reach.solve(ETA, Q_NOMINAL, p, R, MARGIN)
    assert why == "" and q is not None
    assert model.q_min[j] + MARGIN <= q[j] <= model.q_max[j] - MARGIN
