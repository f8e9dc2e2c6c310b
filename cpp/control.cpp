// The paper's two-time-scale controller (uvmsd/control/two_time_scale.py documents the law):
// Eq. 48 (with Eq. 66's K_p), the partial feedback linearization tau_m = M* u + h* (Eqs. 52-56),
// u = u_fast + u_slow (Eq. 59), u_fast by Eqs. 61-62 (free-floating J* with Eq. 51, or the
// paper's literal J_e,m#), u_slow by Eqs. 64-65 on the damped DOF, gated by Eq. 57's margin,
// and the reaction feed-forward. The symbols are the paper's; row-major views of `Data`:
// Mh = [M | h], M11_inv = M11^-1 [M12 | h1], star = [M* | h*] (Eq. 53, passive vehicle).
#include <cmath>
#include <limits>

#include "control.hpp"

namespace uvms {

namespace {
constexpr double kNaN = std::numeric_limits<double>::quiet_NaN();

bool finite(const Estimate &e) {
  return std::isfinite(e.eta.squaredNorm() + e.nu.squaredNorm() + e.q.squaredNorm() +
                       e.qdot.squaredNorm());
}

}  // namespace

TwoTimeScale::TwoTimeScale(const Model &model_, const Settings &settings)
    : model(model_), s(settings), n(model_.n), k(settings.task_rows),
      q_0(Vector::Zero(n)), u_slow(Vector::Zero(n)), u_prev(Vector::Zero(n)),
      eta_d(settings.eta_d), tau_v(Vector6::Zero()), M11_inv_tau_v(Vector6::Zero()),
      static_change(Vector6::Zero()), t_fast(kNaN), reaction(Vector6::Zero()),
      reaction_rate(Vector6::Zero()), plan_prev(Vector6::Constant(kNaN)),
      h1_part(Vector6::Zero()), tau_v_arrived(Vector6::Zero()), fresh_since(kNaN), out(n),
      inverse(settings.task_rows, n, settings.singular_threshold, settings.inverse_damping),
      slow_inverse(int(settings.dofs.size()), n, settings.coupling_threshold,
                   settings.coupling_threshold, 0.0, true),
      finish(n), J_task(settings.task_rows, n), N(n, n), A0(settings.dofs.size(), n),
      A(settings.dofs.size(), n),
      u_null(Vector::Zero(n)), u_sum(n), rhs_k(settings.task_rows),
      work_n(n), plan(n) {
  integral.K_I = s.K_I;
  integral.limit = s.integral_limit;
}

void TwoTimeScale::reset(const Estimate &est) {
  q_0 = s.has_q_0 ? s.q_0 : est.q;
  if (s.eta_d_from_reset) eta_d = est.eta;
  u_slow.setZero();
  u_slow_saturated = false;
  integral.e_int.setZero();
  t_fast = kNaN;
  if (!s.passive) vehicle_wrench(est, nullptr, tau_v);
  ticks = saturation_count = joint_limit_count = u_slow_saturation_count = fault_count = 0;
  last_fault = kNone;
  u_prev.setZero();
  has_M11_inv_tau_v = has_coupling = controllable = gate_active = gate_changed = false;
  gate_events = 0;
  u_slow_active = false;
  reaction.setZero();
  reaction_rate.setZero();
  plan_prev.setConstant(kNaN);
  h1_part.setZero();
  vehicle_fresh = false;
  fresh_since = kNaN;
  tau_v_arrived = s.passive ? Vector6::Zero() : tau_v;
}

void TwoTimeScale::vehicle_wrench(const Estimate &est, const Data *data, Vector6 &w) {
  if (!s.vehicle_feedback) {
    w.setZero();
    return;
  }
  const Matrix6 M11 = data ? Matrix6(data->Mh.topLeftCorner<6, 6>()) : Matrix6::Zero();
  uvms::vehicle_wrench(est.eta, eta_d, est.nu, s.K_v, s.K_vd, s.K_p, data ? &M11 : nullptr, w);
}

// J* = J_e,m - J_e,v M11^-1 M12 (free-floating law, Eq. 61 with Eq. 51) or J_e,m (the paper's)
void TwoTimeScale::task_jacobian(const Data &data) {
  J_task = data.J_e.topRightCorner(k, n);
  if (s.free_floating) J_task.noalias() -= data.J_e.topLeftCorner(k, 6) * data.M11_inv.leftCols(n);
}

// The hull's own damping D_v(nu) nu (Eq. 38) at its centre of buoyancy, relative to the water
void TwoTimeScale::vehicle_drag(const Data &data, const Vector6 &nu, Vector6 &w) {
  w.setZero();
  for (std::size_t b = 0; b < model.bodies.size(); ++b) {
    const HydroBody &body = model.bodies[b];
    if (body.joint != 1) continue;
    const Matrix6 &X = body.twist;  // body-frame twist -> CB twist
    const Vector6 v = X * (model.has_current ? Vector6(nu - data.mu_c.head<6>()) : nu);
    const Vector6 d = body.linear_damping + body.quadratic_damping.cwiseProduct(v.cwiseAbs());
    w = X.transpose() * d.cwiseProduct(v);
  }
}

void TwoTimeScale::hold_safe(int why) {
  u_slow.setZero();
  tau_v.setZero();
  ++fault_count;
  last_fault = why;
}

const Output &TwoTimeScale::safe(int why) {
  ++fault_count;
  last_fault = why;
  out.safe();
  return out;
}

void TwoTimeScale::slow(double t, const Estimate &est, const Data &data) {
  if (!finite(est) || !data.ok) return hold_safe(kNonFiniteSlow);
  if (!s.passive) vehicle_wrench(est, &data, tau_v);
  task_jacobian(data);
  inverse.update(J_task);
  const auto M11 = data.Mh.topLeftCorner<6, 6>();
  has_M11_inv_tau_v = !s.passive;
  if (has_M11_inv_tau_v) {
    llt6.compute(M11);
    M11_inv_tau_v = llt6.solve(tau_v);
  }
  vehicle_fresh = est.vehicle_age <= s.max_prediction;
  if (vehicle_fresh && std::isnan(fresh_since)) fresh_since = t;
  if (s.reaction_feedforward && vehicle_fresh) {  // h1' = h1 - g1 - D_v nu + the static change
    vehicle_drag(data, est.nu, w6);
    h1_part = data.Mh.col(model.nv).head<6>() - data.g.head<6>() - w6 + static_change;
  }
  // A = S (M11^-1 M12)[dofs] N: how u_slow reaches the damped DOF (Eq. 57's matrix, made
  // exact; N the task null-space projector when the task leaves joint freedom); S scales the
  // angular rows by the lever to the tool so A is in m/rad throughout
  const double lever = std::max((data.p_e - est.eta.head<3>()).norm(), 0.1);
  const int l = int(s.dofs.size());
  for (int r = 0; r < l; ++r) {
    const int i = s.dofs[r];
    A0.row(r) = data.M11_inv.row(i).head(n) * (i < 3 ? 1.0 : lever);
  }
  if (k < n) {
    N.noalias() = -inverse.apply(J_task) * J_task;
    N.diagonal().array() += 1.0;
    A.noalias() = A0 * N;
  } else {
    A = A0;
  }
  // Eq. 57: rank and margin of A (m/rad)
  slow_inverse.update(A);
  const Vector &sv = slow_inverse.singular_values();
  sigma_max = sv.size() ? sv[0] : 0.0;
  coupling_rank = 0;
  for (Eigen::Index i = 0; i < sv.size(); ++i)
    coupling_rank += sv[i] > 1e-6 * std::max(sigma_max, 1e-300);
  sigma_min = sv.size() >= l ? sv[l - 1] : 0.0;
  has_coupling = true;
  controllable = coupling_rank == l && sigma_min >= s.gate_off;
  if (!s.damping) return;
  // the gate, with hysteresis: on at gate_on, off below gate_off
  const bool active = gate_active ? sigma_min >= s.gate_off : sigma_min >= s.gate_on;
  gate_changed = active != gate_active;
  if (gate_changed) {
    gate_active = active;
    ++gate_events;
  }
  u_slow_active = gate_active;
  if (!gate_active) {
    u_slow.setZero();
    u_slow_saturated = false;
  } else {
    // Eqs. 64-65: nu_dot_ref = J_v^-1 (eta_ddot_ref - J_v_dot nu), eta_ddot_ref = -K_d eta_dot
    const Vector6 eta_ddot_ref = -s.K_d.cwiseProduct(J_v(est.eta) * est.nu);
    nu_dot.noalias() = J_v_inv(est.eta) * (eta_ddot_ref - J_v_dot(est.eta, est.nu) * est.nu);
    // the part of h1 to cancel: g1 and the hull's drag only when asked (two_time_scale.py)
    Vector6 part = data.Mh.col(model.nv).head<6>();
    if (!s.u_slow_static) part -= data.g.head<6>();
    if (!s.u_slow_drag) {
      vehicle_drag(data, est.nu, w6);
      part -= w6;
    }
    llt6.compute(M11);
    const Vector6 b = nu_dot + llt6.solve(part);
    // A u_slow = -S (nu_dot_ref + M11^-1 h1')[dofs], Eq. 58's inverse damped on A's scale
    Eigen::Matrix<double, Eigen::Dynamic, 1, 0, 6, 1> rhs(l);
    for (int r = 0; r < l; ++r) rhs[r] = b[s.dofs[r]] * (s.dofs[r] < 3 ? 1.0 : lever);
    u_slow.noalias() = -slow_inverse.apply_svd(A) * rhs;
    const double norm = u_slow.norm();
    u_slow_saturated = norm > s.u_slow_limit;
    if (u_slow_saturated) {
      u_slow *= s.u_slow_limit / norm;
      ++u_slow_saturation_count;
    }
  }
  if (!std::isfinite(u_slow.squaredNorm() + tau_v.squaredNorm())) hold_safe(kNonFiniteSlow);
}

// The wrench the vehicle feels now by the first-order model of the wrench path (wrench_lag):
// the held Eq. 48 wrench plus the last tick's reaction feed-forward, lagged
void TwoTimeScale::arrived_wrench(Vector6 &w) {
  Vector6 sent = tau_v;
  if (s.reaction_feedforward) sent += reaction + s.reaction_lead * reaction_rate;
  if (s.wrench_lag <= 0.0)
    tau_v_arrived = sent;
  else
    tau_v_arrived += (1.0 - std::exp(-dt / s.wrench_lag)) * (sent - tau_v_arrived);
  w = tau_v_arrived;
}

const Output &TwoTimeScale::fast(double t, const Estimate &est, const ToolReference &ref,
                                 const Data &data) {
  ++ticks;
  dt = std::isnan(t_fast) ? 0.0 : std::min(std::max(t - t_fast, 0.0), 0.1);
  t_fast = t;
  if (!finite(est)) return safe(kNonFiniteState);
  // the tool twist J_e mu and Eq. 62's reference (fixed-size blocks and noalias products:
  // no temporaries on the heap)
  const auto J_ev = data.J_e.block<6, 6>(0, 0);
  Vector6 twist;
  twist.noalias() = J_ev * est.nu;
  twist.noalias() += data.J_e.rightCols(n) * est.qdot;
  tool_acceleration_ref(ref, data.p_e, data.R_e, twist, s.K_P, s.K_D, &integral, dt, a_ref);
  task_jacobian(data);
  // the vehicle wrench the fast law models: held, or arrived through the path's lag
  const bool has_tau_v = !s.passive;
  const bool fast_wrench = s.reaction_feedforward || s.wrench_lag > 0.0;
  bool has_inv = has_M11_inv_tau_v;
  tau_v_eff = tau_v;
  M11_inv_tau_v_eff = M11_inv_tau_v;
  if (fast_wrench && has_tau_v) {
    arrived_wrench(tau_v_eff);
    llt6.compute(data.Mh.topLeftCorner<6, 6>());
    M11_inv_tau_v_eff = llt6.solve(tau_v_eff);
    has_inv = true;
  }
  // the tool acceleration at q_ddot = 0
  const auto M11_inv_h1 = data.M11_inv.col(n);
  if (s.free_floating) {  // b = J_e_dot mu - J_e,v M11^-1 (h1 - tau_v) (Eq. 51 in Eq. 60)
    w6 = M11_inv_h1;
    if (has_inv) w6 -= M11_inv_tau_v_eff;
    bias = data.Jdot_mu_e;
    bias.noalias() -= J_ev * w6;
  } else {  // b = J_e_dot mu + J_e,v nu_dot, nu_dot measured, predicted or by Eq. 51
    if (est.has_nu_dot) {
      nu_dot = est.nu_dot;
    } else {
      nu_dot_eq51(data, u_prev, nullptr, llt6, nu_dot);
      if (has_inv) nu_dot += M11_inv_tau_v_eff;
    }
    bias = data.Jdot_mu_e;
    bias.noalias() += J_ev * nu_dot;
  }
  const Matrix &J_pinv = inverse.apply(J_task);
  // the posture task -K (q - q_0) - D qdot in the task's null space (when it leaves freedom)
  if (k < n) u_null = -s.posture_K * (est.q - q_0) - s.posture_D * est.qdot;
  // Eq. 61: u_fast = J# (a_ref - b - J u_null) + u_null
  rhs_k = a_ref.head(k) - bias.head(k);
  rhs_k.noalias() -= J_task * u_null;
  out.u_fast = u_null;
  out.u_fast.noalias() += J_pinv * rhs_k;
  out.u_slow = u_slow;
  if (k < n) {  // u_slow passes through the task's null space
    rhs_k.noalias() = J_task * u_slow;
    out.u_slow.noalias() -= J_pinv * rhs_k;
  }
  // Eq. 53: h* = h2 - M21 M11^-1 (h1 - tau_v)
  work_n = data.star.col(n);
  if (has_tau_v) work_n.noalias() += data.M11_inv.leftCols(n).transpose() * tau_v_eff;
  u_sum = out.u_fast + out.u_slow;
  if (!finish(s.limits, u_sum, est.q, est.qdot, data.star.leftCols(n), work_n, out))
    return safe(kNonFiniteTorque);
  saturation_count += out.torque_saturated;
  joint_limit_count += out.joint_limited;
  out.u_slow_saturated = u_slow_saturated;
  out.u_slow_active = u_slow_active;
  out.tau_v = tau_v;
  u_prev = out.u;
  if (s.reaction_feedforward && has_tau_v && vehicle_fresh && t - fresh_since >= s.reaction_delay) {
    // the arm's reaction w = M12 u + h1' (Eq. 46, vehicle rows) sent reaction_lead ahead:
    // w + lead w_dot_plan, the planned motion's reaction M12 u_plan (u_plan = J# (a_d - b):
    // the reference's own acceleration) differenced over the tick and low-passed
    const auto M12 = data.Mh.block(0, 6, 6, n);
    w6.noalias() = M12 * out.u;
    reaction = w6 + h1_part;
    Vector6 sent = reaction;
    if (s.reaction_lead > 0.0) {
      Vector6 a_d;
      a_d << ref.a, ref.alpha;
      rhs_k = a_d.head(k) - bias.head(k);
      rhs_k.noalias() -= J_task * u_null;
      plan = u_null;
      plan.noalias() += J_pinv * rhs_k;
      w6.noalias() = M12 * plan;
      if (dt > 0.0 && std::isfinite(plan_prev.sum())) {
        const double kf = dt / (s.reaction_filter + dt);
        reaction_rate += kf * ((w6 - plan_prev) / dt - reaction_rate);
      }
      plan_prev = w6;
      sent += s.reaction_lead * reaction_rate;
    }
    out.tau_v += sent;
  }
  return out;
}

}  // namespace uvms
