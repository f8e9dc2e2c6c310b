// The controllers' per-tick math (paper Eqs. 1, 48, 51-66) and the vehicle estimator's
// prediction, on the evaluated model of core.hpp (`Data`).
//
// Eigen only. Contract as in core.hpp: the working memory is allocated at construction; no heap
// allocation and no exception per tick; non-finite input gives the flagged safe output (zero
// torque, zero vehicle wrench unless passive, `fault` set), never an exception.
#pragma once

#include <Eigen/Cholesky>
#include <Eigen/Eigenvalues>
#include <Eigen/SVD>

#include "core.hpp"

namespace uvms {

using Vector3 = Eigen::Vector3d;
using Mat3 = Eigen::Matrix3d;
using Matrix = Eigen::MatrixXd;
using MatrixRef = Eigen::Ref<const RowMatrix>;

// ------------------------------------------------------------------ vehicle kinematics (Eq. 1)
double wrap_angle(double a);                            // to [-pi, pi)
Mat3 rotation_rpy(double roll, double pitch, double yaw);  // NED <- body, ZYX
Mat3 euler_rate(double roll, double pitch);  // T(eta_2): eta_2_dot = T nu_2 (Eq. 1)
Matrix6 J_v(const Vector6 &eta);                        // eta_dot = J_v(eta) nu
Matrix6 J_v_inv(const Vector6 &eta);
Matrix6 J_v_dot(const Vector6 &eta, const Vector6 &nu);  // along eta_dot = J_v nu
Vector3 so3_log(const Mat3 &R);                          // rotation vector, theta in [0, pi]
Mat3 so3_exp(const Vector3 &phi);                        // Rodrigues (motion.cpp)
// A tool move's rotation R(t) = exp([phi]x) R_0 (uvmsd/trajectory.py): its inertial angular
// velocity w = J_l phi_dot and acceleration alpha = J_l phi_ddot + (dJ_l/dt) phi_dot (motion.cpp)
void angular_rates(const Vector3 &phi, const Vector3 &dphi, const Vector3 &ddphi, Vector3 &w,
                   Vector3 &alpha);
// Pinocchio configuration [x y z qx qy qz qw q] of eta (NED, Euler ZYX) and q
void configuration(const Vector6 &eta, const VectorRef &q, VectorOut qpin);

// ------------------------------------------------------------------ Eqs. 10, 58: damped inverse
// A# = A^T (A A^T + lambda^2 I)^-1, lambda^2 = damping^2 (1 - (s_min / threshold)^2) while the
// smallest singular value s_min of A is below threshold (else `floor`): lambda^2 is chosen by
// `update` at the slow rate and applied by `apply` (one Cholesky solve, the fast rate; the
// floor keeps its factor positive definite). `update` takes s_min from the eigenvalues of
// A A^T (s^2; a third of an SVD's cost, exact to ~1e-8 s_max: enough to choose lambda). With
// `svd_form` it takes the singular values (exact near zero) and `apply_svd` gives the inverse
// from A's SVD, V diag(s / (s^2 + lambda^2)) U^T, exact at lambda = 0 (zero singular values
// dropped): for a matrix used once per update.
struct DampedInverse {
  DampedInverse(int rows, int cols, double threshold, double damping, double floor = 1e-12,
                bool svd_form = false);
  double update(const Eigen::Ref<const Matrix> &A);  // returns s_min
  const Matrix &apply(const Eigen::Ref<const Matrix> &A);  // into `pinv` (cols x rows)
  const Matrix &apply_svd(const Eigen::Ref<const Matrix> &A);  // svd_form, the updated A
  void fixed(double lam2_) { lam2 = lam2_; }             // a constant damping (Eq. 10)
  const Vector &singular_values() const { return s; }    // descending

  double threshold, damping, floor, lam2, s_min = 0.0;
  bool svd_form;
  Eigen::JacobiSVD<Matrix> svd, svd_uv;
  Eigen::SelfAdjointEigenSolver<Matrix> eig;
  Matrix G, W, pinv, VS;
  Vector s, gain;
  Eigen::LLT<Matrix> llt;
};

// ------------------------------------------------------------------ shared settings
// The joint limits, the soft-limit shaping and the friction feed-forward (base.py's _finish).
struct Limits {
  Vector q_min, q_max, qdot_max, tau_max;
  double margin = 0.2, time = 0.02;  // joint_position_margin (rad), joint_limit_time (s)
  double friction_viscous = 0.0, friction_coulomb = 0.0, friction_velocity = 0.01,
         friction_lookahead = 0.0;
};

// The result of a fast tick (ControlOutput).
struct Output {
  explicit Output(int n);
  void safe();  // zero torque, zero vehicle wrench, fault set
  Vector tau_m, u_fast, u_slow, u;
  Vector6 tau_v;
  bool saturated = false, torque_saturated = false, joint_limited = false, fault = false;
  bool u_slow_saturated = false, u_slow_active = false;
};

// The last line before the actuators (uvmsd/daemon/safety.py): out = clip(tau, +-tau_max)
// with every non-finite entry 0. True when tau was entirely finite.
bool clamp_torque(const VectorRef &tau, const VectorRef &tau_max, VectorOut out);
// The smallest singular value of A (min(rows, cols) in 1..6, else NaN), from the eigenvalues of
// the smaller of A^T A and A A^T (fixed-size memory: no allocation); A may be any strided view.
using StridedRef =
    Eigen::Ref<const RowMatrix, 0, Eigen::Stride<Eigen::Dynamic, Eigen::Dynamic>>;
double sigma_min(const StridedRef &A);

// Soft joint limits on u (lo <= q_ddot <= hi), the torque tau = M u + b + friction, the finite
// check, the clamp to tau_max and u = M^-1 (tau - b) when clamped. False: non-finite torque.
struct Finish {
  explicit Finish(int n);
  bool operator()(const Limits &lim, const VectorRef &u_in, const VectorRef &q,
                  const VectorRef &qdot, const MatrixRef &M, const VectorRef &b, Output &out);
  Vector lo, hi, b_f, tau;
  Eigen::LLT<Matrix> llt;
};

// Eq. 62 with the bounded integral of TaskIntegral: a_ref = ff + K_D (twist_d - twist) + K_P e
// + K_I int e (e = [p_d - p; log(R_d R^T)]).
struct ToolReference {
  Vector3 p, v, w, a, alpha;
  Mat3 R;
};
struct TaskIntegral {
  Vector6 K_I = Vector6::Zero(), e_int = Vector6::Zero();
  double limit = 0.0;
  void update(const Vector6 &e, double dt, Vector6 &a_ref);
};
void tool_acceleration_ref(const ToolReference &ref, const Vector3 &p, const Mat3 &R,
                           const Vector6 &twist, const Vector6 &K_P, const Vector6 &K_D,
                           TaskIntegral *integral, double dt, Vector6 &a_ref);

// Eq. 48, tau_v = -J_v^-1(eta) K_v (eta - eta_d), with the damping -J_v^-1 K_vd J_v nu; with
// Eq. 66's gain relation J_v^-1 K_v = M11 J_v^-1 K_p when K_p is set (then zero without M11)
void vehicle_wrench(const Vector6 &eta, const Vector6 &eta_d, const Vector6 &nu,
                    const Vector6 &K_v, const Vector6 &K_vd, const Vector6 &K_p,
                    const Matrix6 *M11, Vector6 &tau_v);

// Eq. 51: nu_dot = -M11^-1 (M12 q_ddot + h1 - tau_v) of an evaluated `data` (tau_v optional).
void nu_dot_eq51(const Data &data, const VectorRef &q_ddot, const Vector6 *tau_v,
                 Eigen::LLT<Matrix6> &llt, Vector6 &nu_dot);

// The state estimate a controller uses (types.StateEstimate).
struct Estimate {
  Estimate(int n) : q(Vector::Zero(n)), qdot(Vector::Zero(n)) {}
  Vector6 eta = Vector6::Zero(), nu = Vector6::Zero(), nu_dot = Vector6::Zero();
  Vector q, qdot;
  double vehicle_age = 0.0;
  bool has_nu_dot = false;
};

// ------------------------------------------------------------------ the two-time-scale law
// two_time_scale.py: Eqs. 48, 52-66, the authority gate (Eq. 57) and the reaction
// feed-forward; `damping = false` is the no_damping baseline.
struct Settings {
  Vector6 K_P, K_D, K_I, K_d, K_v, K_p, K_vd;
  double integral_limit = 5.0;
  int task_rows = 6;
  bool free_floating = true;  // u_fast_law
  bool damping = true;        // active damping (u_slow) on
  bool passive = false, vehicle_feedback = false, eta_d_from_reset = true;
  Eigen::VectorXi dofs;       // the damped vehicle DOF (indices into nu)
  double gate_on = 0.05, gate_off = 0.04, coupling_threshold = 0.01, u_slow_limit = 5.0;
  bool u_slow_static = false, u_slow_drag = false;
  double posture_K = 25.0, posture_D = 10.0, inverse_damping = 0.05, singular_threshold = 0.02;
  bool reaction_feedforward = false;
  double reaction_lead = 0.0, reaction_delay = 0.5, reaction_filter = 0.05, wrench_lag = 0.0;
  double max_prediction = 0.5;
  bool has_q_0 = false;
  Vector q_0, eta_d;
  Limits limits;
};

enum Fault : int { kNone = 0, kNonFiniteState = 1, kNonFiniteTorque = 2, kNonFiniteSlow = 3 };

struct TwoTimeScale {
  TwoTimeScale(const Model &model, const Settings &settings);
  void reset(const Estimate &est);
  void slow(double t, const Estimate &est, const Data &data);
  const Output &fast(double t, const Estimate &est, const ToolReference &ref, const Data &data);
  double task_sigma_min() const { return inverse.s_min; }

  const Model &model;
  Settings s;
  int n, k;
  // held terms and state
  Vector q_0, u_slow, u_prev;
  Vector6 eta_d, tau_v, M11_inv_tau_v, static_change;
  bool has_M11_inv_tau_v = false;
  TaskIntegral integral;
  double t_fast, dt = 0.0;
  bool u_slow_saturated = false, u_slow_active = false;
  // Eq. 57: the authority matrix's check and the gate
  int coupling_rank = 0;
  double sigma_min = 0.0, sigma_max = 0.0;
  bool has_coupling = false, controllable = false, gate_active = false, gate_changed = false;
  long gate_events = 0;
  // reaction feed-forward
  Vector6 reaction, reaction_rate, plan_prev, h1_part, tau_v_arrived;
  bool vehicle_fresh = false;
  double fresh_since;
  // counters since reset
  long ticks = 0, saturation_count = 0, joint_limit_count = 0, u_slow_saturation_count = 0,
       fault_count = 0;
  int last_fault = kNone;
  Output out;

 private:
  void vehicle_wrench(const Estimate &est, const Data *data, Vector6 &out);  // Eq. 48 / 66
  void task_jacobian(const Data &data);                                      // into J_task
  void vehicle_drag(const Data &data, const Vector6 &nu, Vector6 &out);       // D_v(nu) nu
  void arrived_wrench(Vector6 &out);
  void hold_safe(int why);
  const Output &safe(int why);

  DampedInverse inverse, slow_inverse;
  Finish finish;
  Eigen::LLT<Matrix6> llt6;
  Eigen::JacobiSVD<Matrix> svd_A;
  Matrix J_task, N, A0, A;
  Vector u_null, u_sum, rhs_k, work_n, plan;
  Vector6 a_ref, bias, tau_v_eff, M11_inv_tau_v_eff, nu_dot, w6;
};

// ------------------------------------------------------------------ the vehicle estimator
// estimator.py: hold / constant_velocity / model (Eq. 51) between vehicle messages, each
// message predicted from its stamp to now and blended in.
struct Estimator {
  enum Mode : int { kHold = 0, kConstantVelocity = 1, kModel = 2 };
  Estimator(int mode, double blend, double max_prediction);
  void reset();
  // Advance to t, fold in new messages; data/q_ddot/tau_v (optional) for the model mode.
  void update(double t, const Vector6 &eta_m, const Vector6 &nu_m, double attitude_stamp,
              double position_stamp, const Data *data, const VectorRef *q_ddot,
              const Vector6 *tau_v);

  int mode;
  double blend, max_prediction;
  Vector6 eta, nu, nu_dot;
  double t, attitude_stamp, position_stamp, attitude_age = 0.0, position_age = 0.0;
  long rejected = 0;

 private:
  void predict(double dt);
  double age(double t_now, double stamp) const;
  Eigen::LLT<Matrix6> llt;
};

// ------------------------------------------------------------------ one tick (ControlStep)
// estimate -> evaluate the model once at the estimate -> slow task when due -> fast task: the
// tick of uvmsd/control/step.py, in pieces (the daemon's modes act between them) or, for the
// two-time-scale law, in one call.
struct Step {
  Step(const Model &model, Data &data, Estimator &estimator, TwoTimeScale *law);
  // the estimate into `est`, with the previous tick's model, q_ddot and tau_v for Eq. 51
  void estimate(double t, const Vector6 &eta_m, const Vector6 &nu_m, double attitude_stamp,
                double position_stamp, const VectorRef &q, const VectorRef &qdot);
  void record(const VectorRef &u, const Vector6 *tau_v);  // the command sent this tick
  // the whole tick (needs the law); the output is the law's (its safe one when not finite)
  const Output &tick(double t, const Vector6 &eta_m, const Vector6 &nu_m, double attitude_stamp,
                     double position_stamp, const VectorRef &q, const VectorRef &qdot,
                     const ToolReference &ref, bool slow);

  const Model &model;
  Data &data;
  Estimator &estimator;
  TwoTimeScale *law;
  Estimate est;
  Vector qpin, mu, q_ddot;
  Vector6 tau_v;
  bool started = false, has_q_ddot = false, has_tau_v = false;
};

}  // namespace uvms
