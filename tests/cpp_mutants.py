"""Hand-made mutants of the compiled core (``make mutate-cpp``; docs/mutation.md; not a test).

mutmut mutates Python only; the per-tick math is C++ (cpp/). Each mutant below is one edit of
a ``cpp/`` file (a sign, a dropped term, a removed limit: the errors the paper's law is prone
to); for each: apply it, rebuild the editable build (``ninja``), install the core next to the
package, run the compiled-path tests (``TESTS``, ``-x``: stops at the first failure), restore
the source. The last step rebuilds the original core. Prints one Markdown row per mutant:
killed (with the first failing test) or SURVIVED. ``python tests/cpp_mutants.py L5 C4`` runs
some. ~35 s per mutant of ``laws.cpp`` / ``control.cpp``, ~3 min per ``model.cpp`` one (it
includes Pinocchio), on 2 cores.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PYTHON = sys.executable
TESTS = ["tests/test_compiled_control.py", "tests/test_compiled_core.py", "tests/test_control.py",
         "tests/test_control_laws.py", "tests/test_control_paper.py",
         "tests/test_control_estimator.py", "tests/test_control_faults.py",
         "tests/test_control_counters.py", "tests/test_model.py", "tests/test_oracles.py",
         "tests/test_fixed_base.py", "tests/test_saturation.py", "tests/test_closedloop.py",
         "tests/test_sim.py", "tests/test_sim_core.py"]

MUTANTS = [  # (id, file under cpp/, the code, the mutant, what it breaks)
 ("L1", "laws.cpp", "  return r - kPi;\n}", "  return r + kPi;\n}", "wrap_angle off by 2 pi"),
 ("L2", "laws.cpp", "return w * (theta / std::sin(theta));", "return w;", "so3_log: sin(theta) axis as the rotation vector"),
 ("L3", "laws.cpp", "  if (axis.dot(w) < 0.0) axis = -axis;", "", "so3_log near pi: axis sign lost"),
 ("L4", "laws.cpp", "lam2 = s_min < threshold ? std::max(damping * damping * (1.0 - ratio * ratio), floor) : floor;", "lam2 = floor;", "damped inverse: no damping near a singularity (Eq. 58)"),
 ("L5", "laws.cpp", "const double v_hi = std::max(std::min(vmax, k * (lim.q_max[i] - q[i])), -vmax);", "const double v_hi = std::max(std::min(vmax, k * (lim.q_max[i] + q[i])), -vmax);", "soft limit: upper band sign"),
 ("L6", "laws.cpp", "b_f[i] = b[i] + lim.friction_viscous * v +", "b_f[i] = b[i] - lim.friction_viscous * v +", "friction feed-forward sign"),
 ("L7", "laws.cpp", "std::min(std::max(tau[i], -lim.tau_max[i]), lim.tau_max[i])", "std::min(std::max(tau[i], -1.5 * lim.tau_max[i]), 1.5 * lim.tau_max[i])", "torque clamp at 1.5 tau_max"),
 ("L8", "laws.cpp", "  if (!std::isfinite(tau.squaredNorm() + u_in.squaredNorm())) return false;\n", "", "non-finite torque not flagged"),
 ("L9", "laws.cpp", "    out.u = out.tau_m - b_f;", "    out.u = out.tau_m + b_f;", "saturated: predicted qddot sign"),
 ("L10", "laws.cpp", "    e_int[i] = out / K_I[i];\n", "", "integral anti-windup removed"),
 ("L11", "laws.cpp", "  e.head<3>() = ref.p - p;", "  e.head<3>() = p - ref.p;", "Eq. 62 position error sign"),
 ("L12", "laws.cpp", "  e.tail<3>() = so3_log(ref.R * R.transpose());", "  e.tail<3>() = so3_log(R * ref.R.transpose());", "Eq. 62 orientation error sign"),
 ("L13", "laws.cpp", "  a_ref << ref.a, ref.alpha;", "  a_ref << -ref.a, -ref.alpha;", "Eq. 62 feed-forward sign (issue 11)"),
 ("L14", "laws.cpp", "K_D.cwiseProduct(twist_d - twist)", "K_D.cwiseProduct(twist - twist_d)", "Eq. 62 damping sign"),
 ("L15", "laws.cpp", "    tau_v = -Jinv * (K_v.cwiseProduct(e) + damping);", "    tau_v = Jinv * (K_v.cwiseProduct(e) + damping);", "Eq. 48 sign"),
 ("L16", "laws.cpp", "dT_droll * rates[0] + dT_dpitch * rates[1]", "dT_droll * rates[1] + dT_dpitch * rates[0]", "J_v_dot chain rule swapped"),
 ("L17", "laws.cpp", "      -sp, cp * sr, cp * cr;", "      sp, cp * sr, cp * cr;", "rotation_rpy R31 sign"),
 ("L18", "laws.cpp", "  G.diagonal().array() += lam2;", "", "damped inverse (apply): damping dropped"),
 ("C1", "control.cpp", "const Vector6 eta_ddot_ref = -s.K_d.cwiseProduct(J_v(est.eta) * est.nu);", "const Vector6 eta_ddot_ref = s.K_d.cwiseProduct(J_v(est.eta) * est.nu);", "Eq. 64 damping sign (u_slow excites)"),
 ("C2", "control.cpp", "u_slow.noalias() = -slow_inverse.apply_svd(A) * rhs;", "u_slow.noalias() = slow_inverse.apply_svd(A) * rhs;", "Eq. 58 u_slow sign"),
 ("C3", "control.cpp", "      u_slow *= s.u_slow_limit / norm;\n", "", "u_slow limit removed"),
 ("C4", "control.cpp", "const bool active = gate_active ? sigma_min >= s.gate_off : sigma_min >= s.gate_on;", "const bool active = sigma_min >= s.gate_on;", "Eq. 57 gate hysteresis removed"),
 ("C5", "control.cpp", "    bias.noalias() -= J_ev * w6;", "    bias.noalias() += J_ev * w6;", "Eq. 51 in Eq. 60: vehicle bias sign"),
 ("C6", "control.cpp", "    if (has_inv) w6 -= M11_inv_tau_v_eff;", "    if (has_inv) w6 += M11_inv_tau_v_eff;", "free-floating bias: tau_v sign"),
 ("C7", "control.cpp", "  rhs_k = a_ref.head(k) - bias.head(k);\n  rhs_k.noalias() -= J_task * u_null;\n  out.u_fast", "  rhs_k = a_ref.head(k) - bias.head(k);\n  rhs_k.noalias() += J_task * u_null;\n  out.u_fast", "Eq. 61 null-space term sign"),
 ("C8", "control.cpp", "  rhs_k = a_ref.head(k) - bias.head(k);\n  rhs_k.noalias() -= J_task * u_null;\n  out.u_fast", "  rhs_k = a_ref.head(k) + bias.head(k);\n  rhs_k.noalias() -= J_task * u_null;\n  out.u_fast", "Eq. 61 bias sign"),
 ("C9", "control.cpp", "  if (has_tau_v) work_n.noalias() += data.M11_inv.leftCols(n).transpose() * tau_v_eff;", "  if (has_tau_v) work_n.noalias() -= data.M11_inv.leftCols(n).transpose() * tau_v_eff;", "Eq. 53 h* tau_v sign"),
 ("C10", "control.cpp", "    out.u_slow.noalias() -= J_pinv * rhs_k;\n", "", "u_slow not projected into the task null space"),
 ("C11", "control.cpp", "u_null = -s.posture_K * (est.q - q_0) - s.posture_D * est.qdot;", "u_null = -s.posture_K * (est.q - q_0) + s.posture_D * est.qdot;", "posture task damping sign"),
 ("C12", "control.cpp", "    reaction = w6 + h1_part;", "    reaction = w6 - h1_part;", "reaction feed-forward h1' sign"),
 ("C13", "control.cpp", "    out.tau_v += sent;", "    out.tau_v -= sent;", "reaction feed-forward sent with the wrong sign"),
 ("C14", "control.cpp", "A0.row(r) = data.M11_inv.row(i).head(n) * (i < 3 ? 1.0 : lever);", "A0.row(r) = data.M11_inv.row(i).head(n) * (i < 3 ? lever : 1.0);", "Eq. 57 A scaling rows swapped"),
 ("M1", "model.cpp", "  h = pd.nle + (d.g - pd.g);", "  h = pd.nle - (d.g - pd.g);", "buoyancy sign in h"),
 ("M2", "model.cpp", "    const Vector6 v_r = v - u;", "    const Vector6 v_r = v + u;", "current: relative twist sign"),
 ("M3", "model.cpp", "    a_r.head<3>() += v.tail<3>().cross(u.head<3>());", "    a_r.head<3>() -= v.tail<3>().cross(u.head<3>());", "current: crm(v) u sign"),
 ("M4", "model.cpp", "  out.tail<3>() = v.tail<3>().cross(f.tail<3>()) + v.head<3>().cross(f.head<3>());", "  out.tail<3>() = v.tail<3>().cross(f.tail<3>()) - v.head<3>().cross(f.head<3>());", "crf (Munk moment) sign"),
 ("M5", "model.cpp", "b.quadratic_damping.cwiseProduct(v_r.cwiseAbs())", "b.quadratic_damping.cwiseProduct(v_r)", "quadratic damping not |v| v"),
 ("M6", "model.cpp", "  d.star.noalias() -= d.Mh.block(0, 6, 6, n).transpose().lazyProduct(d.M11_inv);", "  d.star.noalias() += d.Mh.block(0, 6, 6, n).transpose().lazyProduct(d.M11_inv);", "Eq. 53 Schur complement sign"),
 ("M7", "model.cpp", "(a.linear() + v.angular().cross(v.linear()))", "(a.linear())", "tool J_dot mu: spatial not classical acceleration"),
 ("M8", "model.cpp", "      C[i].noalias() += X.transpose() * C[i + 1] * X;\n", "", "added-mass composite recursion cut"),
 ("M9", "model.cpp", "    h[rigid.idx_vs[i]] += F[i].angular()[2];", "    h[rigid.idx_vs[i]] -= F[i].angular()[2];", "hydrodynamic joint torques sign"),
 ("M10", "model.cpp", "    F[i - 1] += pd.liMi[i].act(F[i]);", "    F[i - 1] += F[i];", "a body's hydrodynamic wrench not moved into its parent's frame"),
 ("S1", "sim.cpp", "gain.array() * (command - thrust).array();", "gain.array() * (thrust - command).array();", "thruster lag sign"),
 ("S2", "sim.cpp", "disturbance.wrench(t + 0.5 * dt, w);", "disturbance.wrench(t, w);", "disturbance at the step's start, not its midpoint"),
 ("S3", "sim.cpp", "toRotationMatrix().transpose();", "toRotationMatrix();", "disturbance rotated by R, not R^T, into body axes"),
 ("S4", "sim.cpp", "    if (t + 1e-9 >= t_sample) break;\n", "", "no stop where a vehicle message is due"),
 ("S5", "sim.cpp", "amplitude(i, k) * std::sin(", "amplitude(i, k) * std::cos(", "random wrench: cos for sin"),
 ("S6", "sim.cpp", "const double alpha = 1.0 - std::exp(-omega_c * dt);", "const double alpha = std::exp(-omega_c * dt);", "encoder velocity filter gain"),
 ("S7", "sim.cpp", "  command /= ratio;\n", "", "thrust allocation not scaled into the limits"),
 ("E1", "estimator.cpp", "  eta += (J_v(eta) * nu) * dt;", "  eta += nu * dt;", "estimator prediction without J_v (Eq. 1)"),
 ("E2", "estimator.cpp", "      const Vector3 rates_now = rates + nu_dot.tail<3>() * a;", "      const Vector3 rates_now = rates - nu_dot.tail<3>() * a;", "estimator: rate prediction sign"),
 ("E3", "estimator.cpp", "position + rotation_rpy(eta[3], eta[4], eta[5]) * (0.5 * (velocity + velocity_now) * a);", "position + (0.5 * (velocity + velocity_now) * a);", "estimator: body velocity not rotated to NED"),
]


def _paths() -> tuple[Path, Path, Path]:
    """The editable build directory, the core it builds and the installed core (found by a
    child interpreter: this one must not load the library it overwrites)."""
    (ninja,) = (ROOT / "build" / "editable").glob("*/build.ninja")
    installed = subprocess.run(
        [PYTHON, "-c", "import importlib.util as u; "
         "print(u.find_spec('uvmsd.model._core').origin)"],
        cwd=ROOT, capture_output=True, text=True, check=True).stdout.strip()
    return ninja.parent, ninja.parent / Path(installed).name, Path(installed)


def _build(build: Path, built: Path, installed: Path) -> str:
    """Rebuild and install the core; '' or the build's last line."""
    r = subprocess.run(["ninja", "-C", str(build)], capture_output=True, text=True)
    if r.returncode != 0:
        return (r.stdout.strip().splitlines() or ["build failed"])[-1]
    tmp = installed.with_suffix(".new")
    shutil.copy2(built, tmp)
    os.replace(tmp, installed)  # a new inode: a process that has the old one mapped keeps it
    return ""


def run(ids: list[str]) -> int:
    build, built, installed = _paths()
    survived = 0
    print("| mutant | file | what | verdict | build / total (s) |\n|---|---|---|---|---|")
    try:
        for mid, name, old, new, what in MUTANTS:
            if ids and mid not in ids:
                continue
            path = ROOT / "cpp" / name
            source = path.read_text()
            if source.count(old) != 1:
                print(f"| {mid} | {name} | {what} | not applied: the code changed | |")
                continue
            t0 = time.monotonic()
            path.write_text(source.replace(old, new))
            try:
                error = _build(build, built, installed)
                t_build = time.monotonic() - t0
                if error:
                    verdict = f"build error: {error}"
                else:
                    r = subprocess.run([PYTHON, "-m", "pytest", "-x", "-q", "-p", "no:cacheprovider",
                                        "--hypothesis-seed=0", *TESTS], cwd=ROOT,
                                       capture_output=True, text=True)
                    failed = [ln.split(" - ")[0] for ln in r.stdout.splitlines()
                              if ln.startswith(("FAILED", "ERROR"))]
                    verdict = (f"killed (`{failed[0].split(' ', 1)[1]}`)" if failed else "killed") \
                        if r.returncode else "**SURVIVED**"
                    survived += r.returncode == 0
            finally:
                path.write_text(source)
            print(f"| {mid} | {name} | {what} | {verdict} | {t_build:.0f} / "
                  f"{time.monotonic() - t0:.0f} |", flush=True)
    finally:
        restored = _build(build, built, installed)
    if restored:
        print(f"the original core did not rebuild: {restored}", file=sys.stderr)
        return 2
    return 1 if survived else 0


if __name__ == "__main__":
    sys.exit(run(sys.argv[1:]))
