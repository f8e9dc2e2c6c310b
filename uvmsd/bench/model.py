"""`uvmsd bench model`: one full model evaluation against bare Pinocchio, and DOF scaling.

The full evaluation is what the controller needs each fast tick: ``M``, ``h``, ``J_e``,
``J_e_dot mu``, the partition and ``M*``, ``h*`` (:func:`uvmsd.model.evaluate`). The baseline is
Pinocchio alone on the same tree: ``computeAllTerms`` + ``computeJointJacobiansTimeVariation`` +
the tool frame Jacobian and its time derivative, timed in alternating rounds with it.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np
import pinocchio as pin

from ..model import ModelData, UvmsModel, build_model, configuration, evaluate
from .timing import interleaved, stats

NAME = "model"
HELP = "one full model evaluation vs bare Pinocchio, and the cost against the DOF"

_LWA = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED


def _random_state(model: UvmsModel, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    eta = np.concatenate([rng.uniform(-1, 1, 3), rng.uniform(-0.3, 0.3, 3)])
    q = rng.uniform(model.q_min, model.q_max) * 0.5
    return configuration(eta, q), rng.normal(0.0, 0.3, model.nv)


def measure(model: UvmsModel, calls: int, seed: int = 0) -> dict[str, Any]:
    """Median/p99 of :func:`evaluate` and of the bare-Pinocchio baseline, in microseconds."""
    data = ModelData(model)
    qpin, mu = _random_state(model, np.random.default_rng(seed))
    rigid, pd, tool = model.rigid, model.rigid.createData(), model.tool_frame

    def full() -> None:
        evaluate(model, data, qpin, mu)

    def bare() -> None:
        pin.computeAllTerms(rigid, pd, qpin, mu)
        pin.computeJointJacobiansTimeVariation(rigid, pd, qpin, mu)
        pin.getFrameJacobian(rigid, pd, tool, _LWA)
        pin.getFrameJacobianTimeVariation(rigid, pd, tool, _LWA)

    samples = interleaved({"full": full, "bare": bare}, calls)
    s_full, s_bare = stats(samples["full"]), stats(samples["bare"])
    return {
        "dof": model.nv,
        **s_full,
        "baseline_median_us": s_bare["median_us"],
        "baseline_p99_us": s_bare["p99_us"],
        "ratio": round(s_full["median_us"] / s_bare["median_us"], 2),
    }


def synthetic_plant(plant: Any, links: int) -> Any:
    """The plant with its arm's links repeated (or cut) to ``links`` links, for scaling."""
    base = plant.manipulator.links
    chain = tuple(
        dataclasses.replace(base[i % len(base)], name=f"joint{i + 1}") for i in range(links)
    )
    return dataclasses.replace(
        plant, manipulator=dataclasses.replace(plant.manipulator, links=chain)
    )


def run(plant: Any, calls: int = 20000, scaling: tuple[int, ...] = (4, 6, 8, 12)) -> dict:
    """The benchmark: the plant itself, then synthetic arms of ``scaling`` links."""
    result = measure(build_model(plant), calls)
    result["scaling"] = [
        {"links": n, **measure(build_model(synthetic_plant(plant, n)), max(calls // 4, 1000))}
        for n in scaling
    ]
    return result


def markdown(result: dict) -> str:
    """The README table of a result."""
    lines = [
        "| arm links | DOF | evaluate median (µs) | p99 (µs) | bare Pinocchio (µs) | ratio |",
        "|---|---|---|---|---|---|",
    ]
    for row in result["scaling"]:
        lines.append(
            f"| {row['links']} | {row['dof']} | {row['median_us']} | {row['p99_us']} | "
            f"{row['baseline_median_us']} | {row['ratio']} |"
        )
    return "\n".join(lines)


def add_arguments(parser: Any) -> None:
    parser.add_argument("--calls", type=int, default=20000, help="timed calls")


def main(args: Any, cfg: Any) -> int:
    """Print the figures (a table, or JSON)."""
    import json

    result = run(cfg.plant, calls=args.calls)
    if args.json:
        print(json.dumps(result))
        return 0
    print(
        f"full evaluation, {result['dof']} DOF: median {result['median_us']} µs, p99 "
        f"{result['p99_us']} µs; bare Pinocchio median {result['baseline_median_us']} µs; "
        f"ratio {result['ratio']}"
    )
    print(markdown(result))
    return 0
