"""`uvmsd bench damping-map`: when does active damping pay? The map of issue 12.

`arm-swing` (the arm's own motion pushes the vehicle) on ODIN and on synthetic plants made from
ODIN by scaling its vehicle (mass, inertia, displaced volume, added mass, drag) down until the
arm is 0.06 (ODIN + Bravo) to 0.6 of the system's translational inertia. On each plant:

- ``passive``: ``no_damping`` (the paper's fast law alone, vehicle passive);
- ``u_slow K_d``: ``two_time_scale`` with the authority gate forced open (the paper's Eq. 64
  on the translation, ``K_d`` of Eq. 65);
- ``Eq. 48``: the vehicle's thrusters with the P controller and its damping extension;
- ``reaction ff``: the thrusters with the arm's reaction wrench ``M12 u + h1'`` fed forward at
  the fast rate, the planned motion's reaction sent ahead by the thruster lag, with a weak
  Eq. 66 position loop; on ODIN also through a model of the hardware path (MANUAL_CONTROL at
  its rate, then the autopilot's lag), ``... (MAVLink)``.

Each row reports the vehicle speed reduction against ``passive`` and the tool error it costs,
with the Eq. 57 authority (m/rad) of ``u_slow`` on the plant at the start.
"""

from __future__ import annotations

import dataclasses
import json
import sys
from collections import deque
from pathlib import Path
from typing import Any

import numpy as np

from ..backend import Command
from ..closedloop import run as run_scenario
from ..model import ModelData, build_model, configuration, evaluate
from ..model.terms import coupling_margin
from ..scenario import load_scenario

NAME = "damping-map"
HELP = "arm-swing on ODIN and scaled-down vehicles: u_slow against thrusters (Eq. 48, reaction ff)"
RATIOS = (0.1, 0.2, 0.35, 0.6)  # arm / system translational inertia of the synthetic plants
K_DS = (1.0, 3.0, 10.0)  # Eq. 65 gains, 1/s
ALWAYS_ON = {"u_slow_gate_on": 0.0, "u_slow_gate_off": 0.0, "u_slow_limit": 50.0}
EQ48_ODIN = {"K_v": (200.0,) * 3 + (0.0,) * 3, "K_vd": (300.0,) * 3 + (0.0,) * 3}
THRUSTER_LAG = 0.2  # s: ODIN's thrusters (config/odin.yaml)
MANUAL_CONTROL_HZ = 25.0  # drivers.mavlink's default rate (config mavlink.manual_control_rate_hz)
AUTOPILOT_LAG = 0.05  # s: MANUAL_CONTROL to the ESCs through ArduSub's loop (an estimate)


def arm_ratio(plant: Any) -> float:
    """Arm mass over the system's translational inertia (vehicle mass + surge added mass +
    arm mass): the share of the system's momentum the arm can move."""
    arm = sum(link.mass for link in plant.manipulator.links)
    v = plant.vehicle
    return arm / (v.mass + float(v.added_mass[0, 0]) + arm)


def scaled_plant(plant: Any, s: float) -> Any:
    """ODIN's vehicle scaled by ``s``: mass, inertia, added mass and drag; the displaced
    volume loses as much as the mass (so the vehicle still carries the arm's weight in water
    and the system stays neutral); geometry, thrusters and arm unchanged."""
    v = plant.vehicle
    volume = v.volume - (1.0 - s) * v.mass / plant.environment.water_density
    vehicle = dataclasses.replace(
        v, mass=v.mass * s, inertia=v.inertia * s, volume=volume,
        added_mass=v.added_mass * s, linear_damping=v.linear_damping * s,
        quadratic_damping=v.quadratic_damping * s,
    )
    return dataclasses.replace(plant, vehicle=vehicle)


def plant_for_ratio(plant: Any, ratio: float) -> Any:
    """The scaled plant whose :func:`arm_ratio` is ``ratio``."""
    arm = sum(link.mass for link in plant.manipulator.links)
    v = plant.vehicle
    s = arm * (1.0 - ratio) / (ratio * (v.mass + float(v.added_mass[0, 0])))
    return scaled_plant(plant, s)


class ManualControlPath:
    """The hardware path of ``tau_v``: sampled at the MANUAL_CONTROL rate (``rate_hz``) and
    delivered ``lag`` seconds later (the autopilot's own loop), held in between; the thrusters'
    lag follows in the plant. ``__call__(t, command)`` returns what reaches the thrusters."""

    def __init__(self, rate_hz: float, lag: float):
        self.period = 1.0 / rate_hz
        self.lag = lag
        self._next = 0.0
        self._queue: deque[tuple[float, np.ndarray]] = deque()
        self._held: np.ndarray | None = None

    def __call__(self, t: float, command: Command) -> Command:
        if command.tau_v is None:
            return command
        if t >= self._next - 1e-9:
            self._queue.append((t + self.lag, command.tau_v.copy()))
            self._next += self.period
        while self._queue and self._queue[0][0] <= t + 1e-9:
            self._held = self._queue.popleft()[1]
        held = np.zeros(6) if self._held is None else self._held
        return Command(command.tau_m, held)


def authority(plant: Any, scenario: Any) -> float:
    """Eq. 57's margin of ``u_slow`` on ``u v w`` at the scenario's start (m/rad)."""
    model = build_model(plant)
    data = ModelData(model)
    q = np.array(scenario.initial.q, float)
    evaluate(model, data, configuration(np.zeros(6), q), np.zeros(model.nv))
    return coupling_margin(data.M11_inv_M12, (0, 1, 2)).sigma_min  # linear rows: unscaled


def _cases(k_mass: float, odin: bool) -> list[tuple[str, str, dict, Any]]:
    """(label, controller, settings changes, command path) of one plant; ``k_mass`` scales
    the wrench gains with the vehicle's translational inertia."""
    eq48 = {k: tuple(k_mass * g for g in v) for k, v in EQ48_ODIN.items()}
    ff = {"reaction_feedforward": True, "reaction_lead": THRUSTER_LAG, "wrench_lag": THRUSTER_LAG,
          "K_p": (1.0,) * 3 + (0.0,) * 3, "K_vd": (100.0 * k_mass,) * 3 + (0.0,) * 3}
    cases: list[tuple[str, str, dict, Any]] = [("passive", "no_damping", {}, None)]
    cases += [(f"u_slow K_d {K_d:g}", "two_time_scale", {**ALWAYS_ON, "K_d": (K_d,) * 6}, None)
              for K_d in K_DS]
    cases += [("Eq. 48", "no_damping", eq48, None), ("reaction ff", "no_damping", ff, None)]
    if odin:
        path_lag = AUTOPILOT_LAG + 0.5 / MANUAL_CONTROL_HZ
        ff_hw = {**ff, "reaction_lead": THRUSTER_LAG + path_lag,
                 "wrench_lag": THRUSTER_LAG + path_lag}
        cases += [
            ("Eq. 48 (MAVLink)", "no_damping", eq48, "path"),
            ("reaction ff (MAVLink)", "no_damping", ff_hw, "path"),
        ]
    return cases


def run(cfg: Any, duration: float | None = None, progress: bool = True) -> list[dict]:
    """Every plant x case; one summary per run with ``plant``, ``ratio``, ``authority``,
    ``case`` added."""
    scenario = load_scenario("arm-swing")
    plants = [("ODIN", cfg.plant)] + [(f"ratio {r:g}", plant_for_ratio(cfg.plant, r))
                                      for r in RATIOS]
    m0 = cfg.plant.vehicle.mass + float(cfg.plant.vehicle.added_mass[0, 0])
    rows = []
    for label, plant in plants:
        v = plant.vehicle
        k_mass = (v.mass + float(v.added_mass[0, 0])) / m0
        margin = authority(plant, scenario)
        plant_cfg = dataclasses.replace(cfg, vehicle=plant.vehicle)
        for case, controller, changes, path in _cases(k_mass, label == "ODIN"):
            if progress:
                print(f"{label} / {case}", file=sys.stderr, flush=True)
            command_path = None
            if path == "path":
                command_path = ManualControlPath(MANUAL_CONTROL_HZ, AUTOPILOT_LAG)
            summary, _ = run_scenario(plant_cfg, scenario, controller, duration,
                                      settings_changes=changes, command_path=command_path)
            summary.update(plant=label, ratio=arm_ratio(plant), authority=margin, case=case)
            rows.append(summary)
    return rows


def markdown(rows: list[dict]) -> str:
    """The map as a table: per plant and case, vehicle speed / drift / tool against passive."""
    lines = [
        "| plant | arm ratio | authority (m/rad) | case | vehicle speed RMS (mm/s) | "
        "speed vs passive | drift RMS (mm) | tool RMS (mm) | tool vs passive |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    passive = {r["plant"]: r for r in rows if r["case"] == "passive"}
    for r in rows:
        p = passive[r["plant"]]
        dv = r["vehicle_velocity_rms"] / p["vehicle_velocity_rms"] - 1.0
        tool = r["ee_rms_error_m"] / p["ee_rms_error_m"]
        lines.append(
            f"| {r['plant']} | {r['ratio']:.2f} | {r['authority']:.4f} | {r['case']} | "
            f"{1000 * r['vehicle_velocity_rms']:.1f} | {100 * dv:+.0f} % | "
            f"{1000 * r['vehicle_drift_rms_m']:.1f} | {1000 * r['ee_rms_error_m']:.1f} | "
            f"{tool:.2f}x |"
        )
    return "\n".join(lines)


def plot(rows: list[dict], path: Path) -> bool:
    """Speed reduction and tool cost against the arm ratio, one line per case (PNG)."""
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:  # plots are optional (the `plots` extra)
        return False
    passive = {r["plant"]: r for r in rows if r["case"] == "passive"}
    cases = [c for c in dict.fromkeys(r["case"] for r in rows)
             if c != "passive" and "MAVLink" not in c]
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.5))
    for case in cases:
        sel = sorted((r for r in rows if r["case"] == case), key=lambda r: r["ratio"])
        x = [r["ratio"] for r in sel]
        speed = [100 * (1 - r["vehicle_velocity_rms"] / passive[r["plant"]]["vehicle_velocity_rms"])
                 for r in sel]
        tool = [r["ee_rms_error_m"] / passive[r["plant"]]["ee_rms_error_m"] for r in sel]
        style = "--" if case.startswith("u_slow") else "-"
        axes[0].plot(x, speed, style, marker="o", label=case)
        axes[1].plot(x, tool, style, marker="o", label=case)
    axes[0].set_ylabel("vehicle speed reduction vs passive (%)")
    axes[1].set_ylabel("tool RMS / passive")
    axes[1].set_yscale("log")
    for ax in axes:
        ax.set_xlabel("arm / system translational inertia")
        ax.axvline(passive["ODIN"]["ratio"], color="grey", lw=0.8)
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8)
    fig.suptitle("arm-swing: active damping by the arm (u_slow) vs the thrusters")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return True


def add_arguments(parser: Any) -> None:
    parser.add_argument("--plot", default="results/damping-map.png", help="PNG of the map")
    parser.add_argument("--duration", type=float, help="seconds per run (default: scenario's)")


def main(args: Any, cfg: Any) -> int:
    """Run the map; print the table (or JSON) and write the plot."""
    rows = run(cfg, args.duration, progress=not args.json)
    plot(rows, Path(args.plot))
    print(json.dumps(rows) if args.json else markdown(rows))
    return 0
