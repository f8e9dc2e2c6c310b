"""Controllers of the paper (Eqs. 46-66) and the baselines; pure array code, no I/O.

``make_controller(name, model, settings)`` builds one of:

- ``two_time_scale``: partial feedback linearization (Eqs. 52-56), ``u = u_slow + u_fast``
  (Eq. 59) with the tool task (Eqs. 61-62) and active vehicle damping (Eqs. 64-65), gated by
  Eq. 57's margin on the matrix that carries ``u_slow`` to the vehicle;
- ``no_damping``: the same with ``u_slow = 0``;
- ``fixed_base``: operational-space computed torque of the arm alone, vehicle ignored.

All share the interface of :class:`~uvmsd.control.base.Controller` (``reset``,
``update_slow``, ``update_fast``); the two-time-scale laws are compiled whole, ``fixed_base``
orchestrates the compiled pieces in Python. :class:`VehicleEstimator` holds or predicts the
vehicle state between vehicle messages; :class:`~uvmsd.control.step.ControlStep` is one tick.
"""

from __future__ import annotations

from uvmsd.model import UvmsModel

from .base import Controller
from .estimator import VehicleEstimator
from .fixed_base import FixedBaseController
from .settings import DOF_NAMES, ControlSettings
from .two_time_scale import TwoTimeScaleController
from .types import ControlOutput, StateEstimate, ToolReference

CONTROLLERS = ("two_time_scale", "no_damping", "fixed_base")


AnyController = Controller | TwoTimeScaleController


def make_controller(name: str, model: UvmsModel, settings: ControlSettings) -> AnyController:
    """The controller called ``name`` (one of :data:`CONTROLLERS`) for ``model``.

    Raises ``ValueError`` for an unknown name or settings that do not fit the model (not
    real-time; call at start-up).
    """
    if name == "two_time_scale":
        return TwoTimeScaleController(model, settings)
    if name == "no_damping":
        return TwoTimeScaleController(model, settings, damping=False)
    if name == "fixed_base":
        return FixedBaseController(model, settings)
    raise ValueError(f"controller: expected one of {', '.join(CONTROLLERS)}, found {name!r}")


__all__ = [
    "CONTROLLERS",
    "AnyController",
    "DOF_NAMES",
    "ControlOutput",
    "ControlSettings",
    "Controller",
    "FixedBaseController",
    "StateEstimate",
    "ToolReference",
    "TwoTimeScaleController",
    "VehicleEstimator",
    "make_controller",
]
