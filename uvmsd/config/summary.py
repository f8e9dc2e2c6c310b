"""One-look numbers of a plant: degrees of freedom, masses and trim."""

from __future__ import annotations

from typing import Any

from uvmsd.config.schema import Config


def summary(cfg: Config) -> dict[str, Any]:
    """Plant totals.

    ``weight_in_water_n = g (m_dry - rho V)`` in N, positive = the system sinks;
    ``residual = (m_dry - rho V) / m_dry`` (fraction of the dry mass).
    """
    plant = cfg.plant
    bodies = (plant.vehicle, *plant.manipulator.links)
    rho, g = plant.environment.water_density, plant.environment.gravity
    dry = sum(b.mass for b in bodies)
    volume = sum(b.volume for b in bodies)
    n = len(plant.manipulator.links)
    return {
        "name": plant.name,
        "dof": 6 + n,
        "n_joints": n,
        "dry_mass_kg": dry,
        "volume_m3": volume,
        "buoyancy_mass_kg": rho * volume,
        "weight_in_water_n": g * (dry - rho * volume),
        "residual": (dry - rho * volume) / dry,
    }


def format_summary(cfg: Config) -> str:
    """One line, e.g. ``odin: 6+6 DOF, dry mass 108.95 kg, weight in water +0.00 N (...)``."""
    s = summary(cfg)
    return (
        f"{s['name']}: 6+{s['n_joints']} DOF, dry mass {s['dry_mass_kg']:.2f} kg, "
        f"weight in water {s['weight_in_water_n']:+.2f} N (residual {100 * s['residual']:+.1f} %)"
    )
