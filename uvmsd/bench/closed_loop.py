"""`uvmsd bench closed-loop`: every scenario x controller in lock-step with the simulated ODIN,
a vehicle-prediction comparison on `wave`, and an active-damping gain sweep on `arm-swing`.

Writes a markdown table (optionally into docs/closed-loop.md between the ``closed-loop``
markers) and PNG plots (tool error, vehicle drift, joint torques) when matplotlib is installed.
"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Any

import numpy as np

from ..closedloop import Trace
from ..closedloop import run as run_scenario
from ..control import CONTROLLERS
from ..scenario import load_scenario, scenario_names

NAME = "closed-loop"
HELP = "every scenario x controller in lock-step with the simulated ODIN; table and plots"
BEGIN, END = "<!-- closed-loop:begin -->", "<!-- closed-loop:end -->"
SWEEP_K_d = (0.0, 1.0, 3.0, 10.0, 30.0)
SWEEP_U_SLOW_LIMIT = 50.0  # rad/s^2: high enough that the sweep measures K_d, not the limit
PREDICTIONS = ("hold", "constant_velocity", "model")


def _note(text: str, progress: bool) -> None:
    if progress:
        print(text, file=sys.stderr, flush=True)


def run(cfg: Any, results: Path, duration: float | None = None, progress: bool = True) -> dict:
    """All runs; returns ``{"runs": [...], "predictions": [...], "sweep": [...]}``."""
    results.mkdir(parents=True, exist_ok=True)
    out: dict[str, list[dict]] = {"runs": [], "predictions": [], "sweep": []}
    for name in scenario_names():
        scenario = load_scenario(name)
        traces: dict[str, Trace] = {}
        for controller in CONTROLLERS:
            _note(f"{name} / {controller}", progress)
            summary, traces[controller] = run_scenario(cfg, scenario, controller, duration)
            out["runs"].append(summary)
        _plot(results / f"{name}.png", name, traces)
    wave = load_scenario("wave")
    for mode in PREDICTIONS:
        _note(f"wave / two_time_scale / {mode}", progress)
        summary, _ = run_scenario(
            cfg, wave, "two_time_scale", duration, settings_changes={"vehicle_prediction": mode}
        )
        out["predictions"].append(summary)
    swing = load_scenario("arm-swing")
    for K_d in SWEEP_K_d:
        _note(f"arm-swing / two_time_scale / K_d {K_d}", progress)
        summary, _ = run_scenario(
            cfg, swing, "two_time_scale", duration,
            settings_changes={"K_d": (K_d,) * 6, "u_slow_limit": SWEEP_U_SLOW_LIMIT,
                              "u_slow_gate_on": 0.0, "u_slow_gate_off": 0.0},
        )
        summary["K_d"] = K_d
        out["sweep"].append(summary)
    return out


def _mm(x: float) -> str:
    return f"{1000.0 * x:.1f}"


def markdown(result: dict) -> str:
    """The results section: the main table, the prediction comparison and the gain sweep."""
    lines = [
        "| scenario | controller | tool RMS (mm) | tool max (mm) | orient. RMS (mrad) | "
        "vehicle drift RMS (mm) | vehicle speed RMS (mm/s) | max torque (N m) | "
        "torque sat. | u_slow sat. | RT factor |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in result["runs"]:
        lines.append(
            f"| {r['scenario']} | {r['controller']} | {_mm(r['ee_rms_error_m'])} | "
            f"{_mm(r['ee_max_error_m'])} | {_mm(r['ee_rms_orientation_error_rad'])} | "
            f"{_mm(r['vehicle_drift_rms_m'])} | {_mm(r['vehicle_velocity_rms'])} | "
            f"{r['max_joint_torque_nm']:.1f} | {r['saturation_fraction']:.3f} | "
            f"{r['u_slow_saturation_fraction']:.3f} | {r['real_time_factor']:.1f} |"
        )
    lines += [
        "",
        "Vehicle state between MAVLink-rate messages (`wave`, `two_time_scale`):",
        "",
        "| prediction | tool RMS (mm) | tool max (mm) | orient. RMS (mrad) |",
        "|---|---|---|---|",
    ]
    for r in result["predictions"]:
        lines.append(
            f"| {r['vehicle_prediction']} | {_mm(r['ee_rms_error_m'])} | "
            f"{_mm(r['ee_max_error_m'])} | {_mm(r['ee_rms_orientation_error_rad'])} |"
        )
    lines += [
        "",
        "Active damping gain sweep (`arm-swing`, `two_time_scale`, `K_d` of Eq. 65 on the "
        "configured `damp_dofs`, authority gate forced open, `u_slow_limit` 50 rad/s^2; "
        "`K_d = 0` keeps the rest of Eq. 64):",
        "",
        "| K_d (1/s) | vehicle speed RMS (mm/s) | vehicle drift RMS (mm) | tool RMS (mm) | "
        "u_slow sat. |",
        "|---|---|---|---|---|",
    ]
    for r in result["sweep"]:
        lines.append(
            f"| {r['K_d']:g} | {_mm(r['vehicle_velocity_rms'])} | "
            f"{_mm(r['vehicle_drift_rms_m'])} | {_mm(r['ee_rms_error_m'])} | "
            f"{r['u_slow_saturation_fraction']:.3f} |"
        )
    return "\n".join(lines)


def write_readme(readme: Path, table: str) -> None:
    """Replace the text between the closed-loop markers of ``readme`` with ``table``."""
    text = readme.read_text()
    start, end = text.index(BEGIN) + len(BEGIN), text.index(END)
    readme.write_text(text[:start] + "\n" + table + "\n" + text[end:])


def _plot(path: Path, name: str, traces: dict[str, Trace]) -> None:
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:  # plots are optional (the `plots` extra)
        return
    fig, axes = plt.subplots(3, 1, figsize=(9, 9), sharex=True)
    for controller, trace in traces.items():
        a = trace.arrays()
        axes[0].plot(a["t"], 1000.0 * a["ee_error"], label=controller)
        axes[1].plot(a["t"], 1000.0 * np.linalg.norm(a["vehicle_offset"][:, :3], axis=1))
        axes[2].plot(a["t"], np.max(np.abs(a["tau_m"]), axis=1))
    axes[0].set_ylabel("tool error (mm)")
    axes[1].set_ylabel("vehicle drift (mm)")
    axes[2].set_ylabel("max |joint torque| (N m)")
    axes[2].set_xlabel("time (s)")
    axes[0].legend()
    axes[0].set_title(f"{name}: closed loop on the simulated ODIN")
    for ax in axes:
        ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def add_arguments(parser: Any) -> None:
    parser.add_argument("--results", default="results", help="folder for the PNG plots")
    parser.add_argument("--duration", type=float, help="seconds per run (default: scenario's)")
    parser.add_argument("--readme", help="write the table between the closed-loop markers of "
                        "this file (docs/closed-loop.md)")


def main(args: Any, cfg: Any) -> int:
    """Run everything; print the table (or JSON) and optionally update docs/closed-loop.md."""
    import json

    result = run(cfg, Path(args.results), args.duration, progress=not args.json)
    table = markdown(result)
    print(json.dumps(result) if args.json else table)
    if args.readme:
        write_readme(Path(args.readme), table)
    return 0
