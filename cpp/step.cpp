// One control tick (uvmsd/control/step.py's ControlStep): estimate the vehicle -> evaluate the
// model once at the estimate (core.hpp) -> the slow task when due (Eqs. 64-66, tau_v held) ->
// the fast task (Eqs. 52-62) -> the command, in one call for the two-time-scale law.
#include "control.hpp"

namespace uvms {

Step::Step(const Model &model_, Data &data_, Estimator &estimator_, TwoTimeScale *law_)
    : model(model_), data(data_), estimator(estimator_), law(law_), est(model_.n),
      qpin(Vector::Zero(model_.nq)), mu(Vector::Zero(model_.nv)), q_ddot(Vector::Zero(model_.n)),
      tau_v(Vector6::Zero()) {}

void Step::estimate(double t, const Vector6 &eta_m, const Vector6 &nu_m, double attitude_stamp,
                    double position_stamp, const VectorRef &q, const VectorRef &qdot) {
  const VectorRef q_ddot_ref(q_ddot);
  estimator.update(t, eta_m, nu_m, attitude_stamp, position_stamp, started ? &data : nullptr,
                   has_q_ddot ? &q_ddot_ref : nullptr, has_tau_v ? &tau_v : nullptr);
  est.eta = estimator.eta;
  est.nu = estimator.nu;
  est.q = q;
  est.qdot = qdot;
  est.vehicle_age = std::max(estimator.attitude_age, estimator.position_age);
  est.has_nu_dot = estimator.mode == Estimator::kModel;
  est.nu_dot = estimator.nu_dot;
}

void Step::record(const VectorRef &u, const Vector6 *tau_v_) {
  q_ddot = u;
  has_q_ddot = true;
  has_tau_v = tau_v_ != nullptr;
  if (has_tau_v) tau_v = *tau_v_;
}

const Output &Step::tick(double t, const Vector6 &eta_m, const Vector6 &nu_m,
                         double attitude_stamp, double position_stamp, const VectorRef &q,
                         const VectorRef &qdot, const ToolReference &ref, bool slow) {
  estimate(t, eta_m, nu_m, attitude_stamp, position_stamp, q, qdot);
  // the model at the estimate (Eqs. 25, 53); a non-finite one gives the law's safe output
  configuration(est.eta, est.q, qpin);
  mu << est.nu, est.qdot;
  evaluate(model, data, qpin, mu);
  if (!started) {
    law->reset(est);
    started = true;
  }
  if (slow) law->slow(t, est, data);
  const Output &out = law->fast(t, est, ref, data);
  record(out.u, law->s.passive ? nullptr : &out.tau_v);
  return out;
}

}  // namespace uvms
