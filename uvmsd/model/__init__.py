"""The UVMS model of the paper (Eqs. 1-45) on Pinocchio."""

from .build import UvmsModel, build_model
from .dynamics import ModelData, configuration, eta_of, evaluate, forward_dynamics

__all__ = [
    "ModelData",
    "UvmsModel",
    "build_model",
    "configuration",
    "eta_of",
    "evaluate",
    "forward_dynamics",
]
