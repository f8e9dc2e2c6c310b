"""The simulated ODIN vehicle with its arm: plant, backend, HIL server and CAN hub."""

from .backend import SimBackend, SimOptions, passive_equilibrium
from .plant import Plant, TrueState

__all__ = ["Plant", "SimBackend", "SimOptions", "TrueState", "passive_equilibrium"]
