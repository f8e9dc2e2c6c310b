// The simulated ODIN around the plant's integrator (sim/): what happens at every plant step
// between two control ticks, so that a backend read is one call however many steps it spans.
// Eigen only, like core.hpp. Same contract: no allocation and no exception after construction.
#pragma once

#include "core.hpp"

namespace uvms {

// The thrusters (sim/thrusters.py): allocation of a body wrench by the damped pseudo-inverse of
// B (Fossen's thrust configuration matrix, 6 x m), T_cmd = B# tau_v scaled uniformly into
// |T_i| <= T_max,i (the wrench's direction kept); then per plant step the exact first-order
// lags T += g (T_cmd - T), g = 1 - exp(-dt / tau_i), and the body wrench B T. Idle once the
// command is zero and every |T_i| < 1e-9: then T = 0, the wrench is zero and a step does nothing.
struct ThrusterLags {
  ThrusterLags(const RowMatrix &B, const RowMatrix &B_pinv, const Vector &max_thrust,
               const Vector &gain);
  bool allocate(const VectorRef &tau_v);  // true when saturated; non-finite: zero thrust
  const Vector6 &step();

  Eigen::Matrix<double, 6, Eigen::Dynamic> B;
  Eigen::Matrix<double, Eigen::Dynamic, 6> B_pinv;
  Vector max_thrust, gain, thrust, command;  // N: the limits, the actual and commanded thrusts
  Vector6 wrench;                            // N, N m: body axes at the body origin
  bool idle = true;
};

// The external disturbance on the vehicle (sim/disturbance.py), a function of time only, NED
// axes at the body origin: the wave F_0 cos(2 pi t / T) d (none when T = 0) plus, per axis, the
// band-limited sum of sinusoids sum_k a_k sin(w_k t + phi_k) (6 x K each; K = 0 for none).
struct Disturbance {
  Disturbance(double wave_force, double wave_period, const Eigen::Vector3d &direction,
              const RowMatrix &omega, const RowMatrix &phase, const RowMatrix &amplitude);
  void wrench(double t, Vector6 &out) const;

  double wave_force, wave_period;  // F_0 (N), T (s; 0: no wave)
  Eigen::Vector3d direction;       // d (unit, NED)
  RowMatrix omega, phase, amplitude;
  bool active;  // a wave or a random part
};

// The joint encoders (sim/actuators.py): q quantized to 2 pi / counts_per_rev, the velocity the
// first-order low-pass (cut-off omega_c, rad/s) of the backward difference between two samples,
// exact over the interval.
struct Encoders {
  Encoders(int n, int counts_per_rev, double omega_c);
  void reset(const VectorRef &q_true, double t);
  void sample(const VectorRef &q_true, double t);  // one sample per read

  double resolution, omega_c;
  double t;  // s; NaN before the first sample
  Vector q, qdot, q_new;
};

// Steps `plant` from time t while t + dt/2 <= t_end, each step holding the joint torques tau_m,
// the thrusters' wrench after one lag step (none: null) and the disturbance at the step's
// midpoint rotated into body axes (R^T, R of the configuration before the step); stops after
// the step at which t + 1e-9 >= t_sample (a vehicle message is due: the caller samples it and
// calls again). Returns the time reached; a step that fails keeps the plant state and the time
// still advances, as a real plant's clock does.
double advance(Plant &plant, ThrusterLags *thrusters, const Disturbance &disturbance, double t,
               double t_end, double t_sample, const VectorRef &tau_m);

}  // namespace uvms
