"""A recorded run (MCAP) as arrays, its summary numbers, PNG plots and a markdown summary.

Reads what survives of crashed files too (:func:`uvmsd.telemetry.recorder.read_messages`).
Plots need matplotlib (the ``plots`` extra); loading and summarizing do not.
"""

from __future__ import annotations

import json
import os
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .recorder import read_messages

_VECTORS = ("eta", "nu", "q", "qdot", "tau_m", "tau_v", "p_e", "p_d", "u_slow")
_SCALARS = ("t", "ee_error", "wake_us", "compute_us", "mode")


@dataclass
class Run:
    """The state records (arrays, one row per fast tick) and the other messages of a run."""

    files: list[str]
    state: dict[str, np.ndarray]
    events: list[dict[str, Any]] = field(default_factory=list)
    commands: list[dict[str, Any]] = field(default_factory=list)
    status: list[dict[str, Any]] = field(default_factory=list)
    timing: list[dict[str, Any]] = field(default_factory=list)
    seq: np.ndarray = field(default_factory=lambda: np.zeros(0, int))


def _column(rows: list[dict[str, Any]], key: str) -> np.ndarray:
    return np.array([np.nan if r[key] is None else r[key] for r in rows], float)


def _matrix(rows: list[dict[str, Any]], key: str) -> np.ndarray:
    return np.array([[np.nan if x is None else x for x in r[key]] for r in rows], float)


def load_run(paths: list[str | os.PathLike[str]]) -> Run:
    """Read MCAP ``paths`` (one run, e.g. its rotated files) in order of name."""
    files = sorted(os.fspath(p) for p in paths)
    rows: list[dict[str, Any]] = []
    run = Run(files, {})
    lists = {
        "/events": run.events,
        "/commands": run.commands,
        "/status": run.status,
        "/timing": run.timing,
    }
    for path in files:
        for m in read_messages(path):
            if m.topic == "/state":
                rows.append(json.loads(m.data))
            elif m.topic in lists:
                lists[m.topic].append(json.loads(m.data))
    rows.sort(key=lambda r: r["seq"])
    run.seq = np.array([r["seq"] for r in rows], int)
    if rows:
        run.state = {k: _column(rows, k) for k in _SCALARS}
        run.state.update({k: _matrix(rows, k) for k in _VECTORS})
    return run


def _pct(x: np.ndarray, p: float) -> float | None:
    x = x[np.isfinite(x)]
    return round(float(np.percentile(x, p)), 3) if len(x) else None


def _rms(x: np.ndarray) -> float | None:
    x = x[np.isfinite(x).all(axis=-1)] if x.ndim > 1 else x[np.isfinite(x)]
    if not len(x):
        return None
    return round(float(np.sqrt(np.mean(np.sum(x**2, axis=-1) if x.ndim > 1 else x**2))), 6)


def summarize(run: Run) -> dict[str, Any]:
    """The run's numbers (SI units; timing in us): duration, rates, tool error, vehicle motion,
    torque peaks, loop timing, gaps in the record sequence, events and commands."""
    s = run.state
    out: dict[str, Any] = {"files": run.files, "records": int(len(run.seq))}
    if len(run.seq):
        t = s["t"]
        duration = float(np.nanmax(t) - np.nanmin(t)) if np.isfinite(t).any() else 0.0
        gaps = int(run.seq[-1] - run.seq[0] + 1 - len(run.seq))
        ee = s["ee_error"]
        out.update(
            {
                "duration_s": round(duration, 3),
                "rate_hz": round((len(t) - 1) / duration, 1) if duration > 0 else None,
                "missing_records": gaps,
                "ee_error_rms_m": _rms(ee),
                "ee_error_max_m": round(float(np.nanmax(ee)), 6) if np.isfinite(ee).any() else None,
                "vehicle_linear_velocity_rms_m_s": _rms(s["nu"][:, :3]),
                "vehicle_angular_velocity_rms_rad_s": _rms(s["nu"][:, 3:]),
                "vehicle_displacement_m": round(
                    float(
                        np.linalg.norm(
                            np.nanmax(s["eta"][:, :3], 0) - np.nanmin(s["eta"][:, :3], 0)
                        )
                    ),
                    6,
                ),
                "joint_torque_peak_nm": [
                    round(float(v), 4) for v in np.nanmax(np.abs(s["tau_m"]), axis=0)
                ],
                "wake_p50_us": _pct(s["wake_us"], 50),
                "wake_p99_us": _pct(s["wake_us"], 99),
                "wake_max_us": _pct(s["wake_us"], 100),
                "compute_p50_us": _pct(s["compute_us"], 50),
                "compute_p99_us": _pct(s["compute_us"], 99),
            }
        )
    dropped = [st.get("dropped", 0) for st in run.status]
    out["dropped_records"] = int(max(dropped)) if dropped else 0
    out["events"] = dict(Counter(e.get("kind", "?") for e in run.events))
    out["commands_accepted"] = sum(1 for c in run.commands if c.get("accepted"))
    out["commands_rejected"] = sum(1 for c in run.commands if not c.get("accepted"))
    return out


def markdown(summary: dict[str, Any], images: list[str]) -> str:
    """The markdown summary: a table of the numbers, then the plots."""
    lines = ["# uvmsd run report", "", "| quantity | value |", "|---|---|"]
    for key, value in summary.items():
        if key == "files":
            value = ", ".join(Path(f).name for f in value)
        elif isinstance(value, dict):
            value = ", ".join(f"{k} {v}" for k, v in value.items()) or "none"
        elif isinstance(value, list):
            value = ", ".join(str(v) for v in value)
        lines.append(f"| {key} | {'n/a' if value is None else value} |")
    lines.append("")
    lines += [f"![{Path(i).stem}]({Path(i).name})" for i in images]
    return "\n".join(lines) + "\n"


def plot(run: Run, outdir: str | os.PathLike[str]) -> list[str]:
    """Write tool_error.png, vehicle.png, joint_torques.png and timing.png; return the paths."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = Path(outdir)
    out.mkdir(parents=True, exist_ok=True)
    s = run.state
    if not len(run.seq):
        return []
    t = s["t"] - np.nanmin(s["t"])
    written: list[str] = []

    def save(fig: Any, name: str) -> None:
        fig.tight_layout()
        path = out / name
        fig.savefig(path, dpi=100)
        plt.close(fig)
        written.append(str(path))

    fig, ax = plt.subplots(2, 1, figsize=(9, 6), sharex=True)
    ax[0].plot(t, s["ee_error"] * 1e3)
    ax[0].set_ylabel("tool error (mm)")
    for i, c in enumerate("xyz"):
        ax[1].plot(t, s["p_e"][:, i], label=f"p_e {c}")
        ax[1].plot(t, s["p_d"][:, i], "--", label=f"p_d {c}")
    ax[1].set_ylabel("tool point, NED (m)")
    ax[1].set_xlabel("t (s)")
    ax[1].legend(ncol=3, fontsize=8)
    save(fig, "tool_error.png")

    fig, ax = plt.subplots(2, 2, figsize=(11, 7), sharex=True)
    names = (("x", "y", "z"), ("roll", "pitch", "yaw"), ("u", "v", "w"), ("p", "q", "r"))
    data = (
        (s["eta"][:, :3], "position, NED (m)"),
        (s["eta"][:, 3:], "attitude (rad)"),
        (s["nu"][:, :3], "linear velocity, body (m/s)"),
        (s["nu"][:, 3:], "angular velocity, body (rad/s)"),
    )
    for a, (values, label), labels in zip(ax.ravel(), data, names, strict=True):
        for i, name in enumerate(labels):
            a.plot(t, values[:, i], label=name)
        a.set_ylabel(label)
        a.legend(fontsize=8)
    for a in ax[1]:
        a.set_xlabel("t (s)")
    save(fig, "vehicle.png")

    fig, ax = plt.subplots(figsize=(9, 4))
    for i in range(s["tau_m"].shape[1]):
        ax.plot(t, s["tau_m"][:, i], label=f"joint {i + 1}")
    ax.set_ylabel("joint torque (N m)")
    ax.set_xlabel("t (s)")
    ax.legend(ncol=3, fontsize=8)
    save(fig, "joint_torques.png")

    fig, ax = plt.subplots(1, 2, figsize=(11, 4))
    ax[0].plot(t, s["wake_us"], ".", ms=2, label="wake-up lateness")
    ax[0].plot(t, s["compute_us"], ".", ms=2, label="compute")
    ax[0].set_ylabel("us")
    ax[0].set_xlabel("t (s)")
    ax[0].legend(fontsize=8)
    for key in ("wake_us", "compute_us"):
        x = s[key][np.isfinite(s[key])]
        if len(x):
            ax[1].hist(x, bins=60, histtype="step", label=key)
    ax[1].set_yscale("log")
    ax[1].set_xlabel("us")
    ax[1].legend(fontsize=8)
    save(fig, "timing.png")
    return written
