// The simulated plant's integrator (sim/plant.py): velocity Verlet in the quasi-velocities on
// the manifold, one evaluation of the full dynamics (Eq. 25) per step, the end-of-step
// acceleration evaluated at mu_{k+1} predicted with a extrapolated linearly:
//
//   mu_{k+1/2} = mu_k + dt/2 a_k
//   q_{k+1}    = q_k (+) dt mu_{k+1/2}
//   a_{k+1}    = (M + dt K)^-1 (tau_k - tau_f - h(q_{k+1}, mu_{k+1/2} + dt/2 (2 a_k - a_{k-1})))
//   mu_{k+1}   = mu_{k+1/2} + dt/2 a_{k+1}
//
// Joint friction tau_f(qdot) = b qdot + F_c tanh(qdot / v_s) enters linearly implicitly through
// its slope K (backward Euler in the friction). When the input changes between steps, a_k is
// corrected with M(q_k)^-1 (tau_k - tau_{k-1}) so that each step's impulse is tau_k dt.
#include "core.hpp"

namespace uvms {

Plant::Plant(const Model &model_, double dt_, const Vector &viscous_, const Vector &coulomb_,
             double smoothing_velocity_, bool friction_)
    : model(model_),
      data(model_),
      dt(dt_),
      q(Vector::Zero(model_.nq)),
      mu(Vector::Zero(model_.nv)),
      a(Vector::Zero(model_.nv)),
      a_prev(Vector::Zero(model_.nv)),
      a_tau(Vector::Zero(model_.nv)),
      f(Vector::Zero(model_.nv)),
      K(Vector::Zero(friction_ ? model_.n : 0)),
      work(Vector::Zero(model_.nv)),
      mu_half(Vector::Zero(model_.nv)),
      q_next(Vector::Zero(model_.nq)),
      tanh_(Vector::Zero(model_.n)),
      tau_in(Vector::Zero(model_.nv)),
      viscous(viscous_),
      coulomb(coulomb_),
      smoothing_velocity(smoothing_velocity_),
      friction(friction_) {
  q[6] = 1.0;
}

void Plant::reset() { started = false; }

void Plant::forces(const VectorRef &mu_at, const VectorRef &tau) {
  f = tau;
  if (!friction) return;
  const int n = model.n;
  const auto qdot = mu_at.tail(n).array();
  auto th = tanh_.array();
  th = (qdot / smoothing_velocity).tanh();
  f.tail(n).array() -= viscous.array() * qdot + coulomb.array() * th;
  K = dt * (viscous.array() + coulomb.array() / smoothing_velocity * (1.0 - th * th)).matrix();
}

bool Plant::step(const VectorRef &tau_m, const VectorRef &tau_v, const VectorRef &tau_ext) {
  if (tau_m.size() != model.n || tau_v.size() != 6 || tau_ext.size() != 6) return false;
  tau_in.head<6>() = tau_v + tau_ext;
  tau_in.tail(model.n) = tau_m;
  return step(tau_in);
}

bool Plant::step(const VectorRef &tau) {
  if (tau.size() != model.nv || !tau.allFinite()) return false;  // the state is kept
  if (!started) {
    forces(mu, tau);
    if (!forward_dynamics(model, data, q, mu, f, K, a)) return false;
    a_prev = a;
    started = true;
  } else if ((tau.array() != a_tau.array()).any()) {
    work = tau - a_tau;
    if (!solve(model, data, work, mu_half)) return false;
    a += mu_half;
    a_prev += mu_half;
  }
  a_tau = tau;
  mu_half = mu + 0.5 * dt * a;
  work = dt * mu_half;
  integrate(model, q, work, q_next);
  q = q_next;
  forces(mu_half, tau);
  work = mu_half + dt * a - 0.5 * dt * a_prev;  // predicted mu_{k+1}
  a_prev = a;
  const bool ok = forward_dynamics(model, data, q, work, f, K, a);
  mu = mu_half + 0.5 * dt * a;
  return ok;
}

}  // namespace uvms
