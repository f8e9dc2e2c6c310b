// The simulated ODIN's per-step inputs (sim.hpp): thruster lags, the disturbance, the encoders
// and the loop over the plant steps of one backend read.
#include "sim.hpp"

#include <Eigen/Geometry>
#include <cmath>
#include <limits>

namespace uvms {

ThrusterLags::ThrusterLags(const RowMatrix &B_, const RowMatrix &B_pinv_,
                           const Vector &max_thrust_, const Vector &gain_)
    : B(B_),
      B_pinv(B_pinv_),
      max_thrust(max_thrust_),
      gain(gain_),
      thrust(Vector::Zero(B_.cols())),
      command(Vector::Zero(B_.cols())),
      wrench(Vector6::Zero()) {}

bool ThrusterLags::allocate(const VectorRef &tau_v) {
  idle = false;
  if (tau_v.size() != 6 || !tau_v.allFinite() || command.size() == 0) {
    command.setZero();
    return false;
  }
  command.noalias() = B_pinv * tau_v;
  const double ratio = (command.cwiseAbs().array() / max_thrust.array()).maxCoeff();
  if (!(ratio > 1.0)) return false;
  command /= ratio;
  return true;
}

const Vector6 &ThrusterLags::step() {
  if (idle) return wrench;
  thrust.array() += gain.array() * (command - thrust).array();
  wrench.noalias() = B * thrust;
  if ((command.array() == 0.0).all() && (thrust.size() == 0 || thrust.cwiseAbs().maxCoeff() < 1e-9)) {
    thrust.setZero();
    wrench.setZero();
    idle = true;
  }
  return wrench;
}

Disturbance::Disturbance(double wave_force_, double wave_period_,
                         const Eigen::Vector3d &direction_, const RowMatrix &omega_,
                         const RowMatrix &phase_, const RowMatrix &amplitude_)
    : wave_force(wave_force_),
      wave_period(wave_period_),
      direction(direction_),
      omega(omega_),
      phase(phase_),
      amplitude(amplitude_),
      active(wave_period_ > 0.0 || omega_.cols() > 0) {}

void Disturbance::wrench(double t, Vector6 &out) const {
  out.setZero();
  if (wave_period > 0.0)
    out.head<3>() = (wave_force * std::cos(2.0 * M_PI * t / wave_period)) * direction;
  for (Eigen::Index i = 0; i < 6; ++i)
    for (Eigen::Index k = 0; k < omega.cols(); ++k)
      out[i] += amplitude(i, k) * std::sin(omega(i, k) * t + phase(i, k));
}

namespace {

// out = the encoder reading of q: the nearest multiple of the resolution (nearbyint rounds half
// to even, as numpy's round)
void quantize(const VectorRef &q, double resolution, Vector &out) {
  out = (q.array() / resolution).unaryExpr([](double x) { return std::nearbyint(x); }) *
        resolution;
}

}  // namespace

Encoders::Encoders(int n, int counts_per_rev, double omega_c_)
    : resolution(2.0 * M_PI / counts_per_rev),
      omega_c(omega_c_),
      t(std::numeric_limits<double>::quiet_NaN()),
      q(Vector::Zero(n)),
      qdot(Vector::Zero(n)),
      q_new(Vector::Zero(n)) {}

void Encoders::reset(const VectorRef &q_true, double t_) {
  quantize(q_true, resolution, q);
  qdot.setZero();
  t = t_;
}

void Encoders::sample(const VectorRef &q_true, double t_) {
  const double dt = t_ - t;
  if (!(dt > 0.0)) {  // the first sample, or no time elapsed
    if (std::isnan(t)) reset(q_true, t_);
    return;
  }
  quantize(q_true, resolution, q_new);
  const double alpha = 1.0 - std::exp(-omega_c * dt);
  qdot.array() += alpha * ((q_new - q).array() / dt - qdot.array());
  q = q_new;
  t = t_;
}

double advance(Plant &plant, ThrusterLags *thrusters, const Disturbance &disturbance, double t,
               double t_end, double t_sample, const VectorRef &tau_m) {
  const double dt = plant.dt;
  Vector6 tau_v = Vector6::Zero(), w, tau_ext = Vector6::Zero();
  while (t + 0.5 * dt <= t_end) {
    if (thrusters) tau_v = thrusters->step();
    if (disturbance.active) {
      disturbance.wrench(t + 0.5 * dt, w);  // the midpoint of the step
      const auto &q = plant.q;
      const Eigen::Matrix3d Rt =
          Eigen::Quaterniond(q[6], q[3], q[4], q[5]).toRotationMatrix().transpose();
      tau_ext.head<3>().noalias() = Rt * w.head<3>();
      tau_ext.tail<3>().noalias() = Rt * w.tail<3>();
    }
    plant.step(tau_m, tau_v, tau_ext);
    t += dt;
    if (t + 1e-9 >= t_sample) break;
  }
  return t;
}

}  // namespace uvms
