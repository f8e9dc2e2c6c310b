"""Random plants for physics tests: YAML text in the docs/config.md schema, seeded.

``plant_yaml(seed, ...)`` writes a vehicle and ``n`` links with random DH rows, masses, CG/CB
offsets, inertias (SPD, triangle inequality), 6x6 symmetric PSD added mass and damping on every
body, random mount and tool poses and an optional current. ``random_plant(seed, ...)`` parses
it with the real config parser and returns ``cfg.plant``.

The config rejects ``gravity <= 0`` and ``water_density <= 0`` (sensible for users); the physics
tests need exactly zero, so ``random_plant`` substitutes those two numbers in the parsed
(frozen) environment with ``dataclasses.replace`` after parsing.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import yaml

from uvmsd.config import parse_config

RHO = 1025.0


def _rotation(rng: np.random.Generator) -> np.ndarray:
    Q, R = np.linalg.qr(rng.normal(size=(3, 3)))
    return Q * np.sign(np.diag(R))


def _inertia(rng: np.random.Generator, mass: float, size: float) -> list[list[float]]:
    # principal moments from second moments a, b, c > 0 of a mass distribution: the triangle
    # inequality I1 + I2 >= I3 holds by construction; then rotate to random principal axes
    a, b, c = mass * size**2 * rng.uniform(0.05, 1.0, 3)
    R = _rotation(rng)
    I = R @ np.diag([b + c, a + c, a + b]) @ R.T
    return (0.5 * (I + I.T)).tolist()


def _added_mass(rng: np.random.Generator, scale: float) -> list[list[float]]:
    L = rng.normal(size=(6, 6)) * np.sqrt(scale / 6.0)
    A = L @ L.T  # symmetric PSD, generic (full rank)
    return (0.5 * (A + A.T)).tolist()


def _body(rng, mass, size, *, hydrodynamics, damping, neutral, scale) -> dict:
    # every random number is drawn whatever the knobs, so that the knobs change one thing only
    cg, cb, swell = rng.uniform(-size, size, 3), rng.uniform(-size, size, 3), rng.uniform(0.8, 1.2)
    added = _added_mass(rng, scale * mass)
    d_lin, d_quad = rng.uniform(0.1, 1.0, (2, 6)) * scale * mass
    body = {
        "mass": float(mass),
        "center_of_gravity": cg.tolist(),
        "inertia": _inertia(rng, mass, size),
    }
    # neutral: CG on the CB and weight == buoyancy
    body["volume"] = float(mass / RHO) if neutral else float(mass / RHO * swell)
    body["center_of_buoyancy"] = (cg if neutral else cb).tolist()
    if hydrodynamics:
        body["added_mass"] = added
    if hydrodynamics and damping:
        body["linear_damping"] = d_lin.tolist()
        body["quadratic_damping"] = d_quad.tolist()
    return body


def _pose(rng: np.random.Generator, reach: float) -> dict:
    xyz, rpy = rng.uniform(-reach, reach, 3), rng.uniform(-1.5, 1.5, 3)
    return {"xyz": xyz.tolist(), "rpy": rpy.tolist()}


def plant_yaml(
    seed: int,
    n: int | None = None,
    *,
    hydrodynamics: bool = True,
    damping: bool = True,
    current: bool = False,
    neutral: bool = False,
) -> str:
    """YAML text of a random plant (vehicle + ``n`` links, ``n`` random in 4..8 when None).

    ``hydrodynamics=False`` leaves out added mass and damping (the config's zero defaults),
    ``damping=False`` the damping only (the same plant otherwise: the same seed draws the same
    numbers whatever the knobs);
    ``neutral`` puts every CG on its CB with ``mass == rho V``; ``current`` adds a random
    inertial current of up to ~0.5 m/s.
    """
    rng = np.random.default_rng(seed)
    n = int(rng.integers(4, 9)) if n is None else n
    kw = {"hydrodynamics": hydrodynamics, "damping": damping, "neutral": neutral}
    links = []
    for i in range(n):
        link = _body(rng, rng.uniform(0.5, 3.0), 0.1, scale=0.5, **kw)
        link["name"] = f"link{i + 1}"
        link["dh"] = {
            "a": float(rng.uniform(-0.3, 0.3)),
            "alpha": float(rng.uniform(-np.pi, np.pi)),
            "d": float(rng.uniform(-0.3, 0.3)),
            "theta_offset": float(rng.uniform(-np.pi, np.pi)),
        }
        links.append(link)
    doc = {
        "name": f"random{seed}",
        "environment": {
            "gravity": 9.81,
            "water_density": RHO,
            "current": (rng.uniform(-0.3, 0.3, 3) * current).tolist(),
        },
        "vehicle": _body(rng, rng.uniform(50.0, 150.0), 0.3, scale=0.6, **kw),
        "manipulator": {
            "mount": _pose(rng, 0.4),
            "links": links,
            "end_effector": _pose(rng, 0.2),
        },
    }
    return yaml.safe_dump(doc, sort_keys=False)


def random_plant(
    seed: int,
    n: int | None = None,
    *,
    gravity: float | None = None,
    water_density: float | None = None,
    **knobs,
):
    """``parse_config(plant_yaml(seed, n, **knobs)).plant``, optionally with ``gravity`` or
    ``water_density`` replaced (0 allowed: see the module docstring)."""
    plant = parse_config(plant_yaml(seed, n, **knobs), "random.yaml").plant
    env = plant.environment
    if gravity is not None:
        env = dataclasses.replace(env, gravity=float(gravity))
    if water_density is not None:
        env = dataclasses.replace(env, water_density=float(water_density))
    return dataclasses.replace(plant, environment=env)
