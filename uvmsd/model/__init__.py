"""The UVMS model of the paper (Eqs. 1-45) on Pinocchio."""

from .build import UvmsModel, build_model
from .dynamics import (
    ModelData,
    configuration,
    dynamics,
    eta_of,
    evaluate,
    factorize,
    forward_dynamics,
    solve_M,
)

__all__ = [
    "ModelData",
    "UvmsModel",
    "build_model",
    "configuration",
    "dynamics",
    "eta_of",
    "evaluate",
    "factorize",
    "forward_dynamics",
    "solve_M",
]
