"""`uvmsd model`: the model terms of a list of states as JSON (docs/cli.md contract)."""

from __future__ import annotations

from typing import Any

import numpy as np

from .errors import UvmsError
from .model import ModelData, UvmsModel, configuration, evaluate, terms

_STATE_KEYS = {"eta": 6, "nu": 6}


def _vector(obj: dict[str, Any], key: str, size: int, where: str) -> np.ndarray:
    if key not in obj:
        raise UvmsError(f"{where}: missing key {key!r} (expected {size} numbers)")
    try:
        value = np.asarray(obj[key], dtype=float)
    except (TypeError, ValueError) as exc:
        raise UvmsError(f"{where}.{key}: expected {size} numbers, found {obj[key]!r}") from exc
    if value.shape != (size,) or not np.all(np.isfinite(value)):
        raise UvmsError(f"{where}.{key}: expected {size} finite numbers, found {obj[key]!r}")
    return value


def model_terms(model: UvmsModel, data: ModelData, state: dict[str, Any], where: str) -> dict:
    """Evaluate one state ``{"eta", "nu", "q", "qdot"}`` and return its terms as lists."""
    if not isinstance(state, dict):
        raise UvmsError(f"{where}: expected an object with eta, nu, q, qdot")
    unknown = set(state) - {"eta", "nu", "q", "qdot"}
    if unknown:
        raise UvmsError(f"{where}: unknown keys {sorted(unknown)} (expected eta, nu, q, qdot)")
    sizes = dict(_STATE_KEYS, q=model.n, qdot=model.n)
    eta, nu, q, qdot = (_vector(state, k, sizes[k], where) for k in ("eta", "nu", "q", "qdot"))
    qpin = configuration(eta, q)
    mu = np.concatenate([nu, qdot])
    evaluate(model, data, qpin, mu)
    margin = terms.coupling_margin(data.M12)
    out = {
        "M": data.M,
        "h": data.h,
        "g": data.g,
        "J": data.J_e,
        "Jdot_mu": data.Jdot_mu_e,
        "p_e": data.p_e,
        "R_e": data.R_e,
        "M11": data.M11,
        "M12": data.M12,
        "M22": data.M22,
        "h1": data.h1,
        "h2": data.h2,
        "M_v": terms.M_v(model),
        "C": terms.coriolis_matrix(model, data, qpin, mu),
        "D": terms.damping_matrix(model, data, mu),
        "M_star": data.M_star,
        "h_star": data.h_star,
        "sigma_m": terms.sigma_m(model, data, qpin, mu, np.zeros(model.nv)),
        "coupling_rank": margin.rank,
        "coupling_sigma_min": margin.sigma_min,
    }
    return {k: (v.tolist() if isinstance(v, np.ndarray) else v) for k, v in out.items()}


def model_output(model: UvmsModel, states: Any) -> Any:
    """One object for one state, a list for a list (the `uvmsd model` contract)."""
    data = ModelData(model)
    if isinstance(states, list):
        return [model_terms(model, data, s, f"state[{i}]") for i, s in enumerate(states)]
    return model_terms(model, data, states, "state")
