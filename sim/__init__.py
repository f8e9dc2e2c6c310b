"""The simulated ODIN vehicle with its arm: plant, backend, HIL server and CAN hub."""

from .backend import SimBackend, SimOptions, passive_equilibrium
from .plant import Plant, PlantDynamics, TrueState

__all__ = ["Plant", "PlantDynamics", "SimBackend", "SimOptions", "TrueState", "passive_equilibrium"]
