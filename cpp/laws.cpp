// The controllers' building blocks (control.hpp): vehicle kinematics (Eq. 1), the SO(3) error
// of Eq. 62, the damped inverse (Eqs. 10, 58), Eq. 62's reference with its integral, Eq. 51,
// the soft joint limits + torque clamp every controller ends with, the daemon's last clamp and
// the arm's smallest singular value (docs/motion.md's "arm clear"). Eigen only.
#include <Eigen/Eigenvalues>
#include <cmath>
#include <limits>

#include "control.hpp"

namespace uvms {

namespace {
constexpr double kPi = 3.14159265358979323846;
}  // namespace

Mat3 euler_rate(double roll, double pitch) {  // T(eta_2): eta_2_dot = T nu_2 (Fossen 2.28)
  const double cr = std::cos(roll), sr = std::sin(roll), cp = std::cos(pitch),
               tp = std::tan(pitch);
  Mat3 T;
  T << 1.0, sr * tp, cr * tp, 0.0, cr, -sr, 0.0, sr / cp, cr / cp;
  return T;
}

double wrap_angle(double a) {
  double r = std::fmod(a + kPi, 2.0 * kPi);
  if (r < 0.0) r += 2.0 * kPi;
  return r - kPi;
}

Mat3 rotation_rpy(double roll, double pitch, double yaw) {  // Rz(yaw) Ry(pitch) Rx(roll)
  const double cr = std::cos(roll), sr = std::sin(roll), cp = std::cos(pitch),
               sp = std::sin(pitch), cy = std::cos(yaw), sy = std::sin(yaw);
  Mat3 R;
  R << cy * cp, -sy * cr + cy * sp * sr, sy * sr + cy * cr * sp,  //
      sy * cp, cy * cr + sr * sp * sy, -cy * sr + sp * sy * cr,   //
      -sp, cp * sr, cp * cr;
  return R;
}

Matrix6 J_v(const Vector6 &eta) {  // Eq. 1: blockdiag(R, T)
  Matrix6 J = Matrix6::Zero();
  J.topLeftCorner<3, 3>() = rotation_rpy(eta[3], eta[4], eta[5]);
  J.bottomRightCorner<3, 3>() = euler_rate(eta[3], eta[4]);
  return J;
}

Matrix6 J_v_inv(const Vector6 &eta) {  // blockdiag(R^T, T^-1)
  const double cr = std::cos(eta[3]), sr = std::sin(eta[3]), cp = std::cos(eta[4]),
               sp = std::sin(eta[4]);
  Matrix6 J = Matrix6::Zero();
  J.topLeftCorner<3, 3>() = rotation_rpy(eta[3], eta[4], eta[5]).transpose();
  J.bottomRightCorner<3, 3>() << 1.0, 0.0, -sp, 0.0, cr, sr * cp, 0.0, -sr, cr * cp;
  return J;
}

Matrix6 J_v_dot(const Vector6 &eta, const Vector6 &nu) {  // d/dt R = R S(w), d/dt T by chain rule
  const double roll = eta[3], pitch = eta[4];
  const Vector3 rates = euler_rate(roll, pitch) * nu.tail<3>();
  const double cr = std::cos(roll), sr = std::sin(roll), cp = std::cos(pitch),
               tp = std::tan(pitch), sec2 = 1.0 / (cp * cp);
  Mat3 dT_droll, dT_dpitch, S;
  dT_droll << 0.0, cr * tp, -sr * tp, 0.0, -sr, -cr, 0.0, cr / cp, -sr / cp;
  dT_dpitch << 0.0, sr * sec2, cr * sec2, 0.0, 0.0, 0.0, 0.0, sr * tp / cp, cr * tp / cp;
  const Vector3 w = nu.tail<3>();
  S << 0.0, -w[2], w[1], w[2], 0.0, -w[0], -w[1], w[0], 0.0;
  Matrix6 Jd = Matrix6::Zero();
  Jd.topLeftCorner<3, 3>() = rotation_rpy(roll, pitch, eta[5]) * S;
  Jd.bottomRightCorner<3, 3>() = dT_droll * rates[0] + dT_dpitch * rates[1];
  return Jd;
}

Vector3 so3_log(const Mat3 &R) {  // exact near the identity and at theta = pi
  const double c = std::min(1.0, std::max(-1.0, 0.5 * (R.trace() - 1.0)));
  const double theta = std::acos(c);
  const Vector3 w(0.5 * (R(2, 1) - R(1, 2)), 0.5 * (R(0, 2) - R(2, 0)),
                  0.5 * (R(1, 0) - R(0, 1)));  // sin(theta) axis
  if (theta < 1e-6) return w;
  if (kPi - theta > 1e-4) return w * (theta / std::sin(theta));
  // near pi: the axis from the symmetric part (R + R^T)/2 = cos I + (1 - cos) a a^T
  const Mat3 B = 0.5 * (R + R.transpose()) - c * Mat3::Identity();
  int i;
  B.diagonal().maxCoeff(&i);
  Vector3 axis = B.col(i) / B.col(i).norm();
  if (axis.dot(w) < 0.0) axis = -axis;  // the sign from the (small) skew part
  return axis * theta;
}

void configuration(const Vector6 &eta, const VectorRef &q, VectorOut qpin) {
  const double cr = std::cos(0.5 * eta[3]), sr = std::sin(0.5 * eta[3]),
               cp = std::cos(0.5 * eta[4]), sp = std::sin(0.5 * eta[4]),
               cy = std::cos(0.5 * eta[5]), sy = std::sin(0.5 * eta[5]);
  qpin.head<3>() = eta.head<3>();
  qpin[3] = sr * cp * cy - cr * sp * sy;
  qpin[4] = cr * sp * cy + sr * cp * sy;
  qpin[5] = cr * cp * sy - sr * sp * cy;
  qpin[6] = cr * cp * cy + sr * sp * sy;
  qpin.tail(q.size()) = q;
}

// ------------------------------------------------------------------ Eqs. 10, 58

DampedInverse::DampedInverse(int rows, int cols, double threshold_, double damping_,
                             double floor_, bool svd_form_)
    : threshold(threshold_), damping(damping_), floor(floor_), lam2(damping_ * damping_),
      svd_form(svd_form_), svd(svd_form_ ? rows : 0, svd_form_ ? cols : 0),
      svd_uv(svd_form_ ? rows : 0, svd_form_ ? cols : 0,
             Eigen::ComputeThinU | Eigen::ComputeThinV),
      eig(rows), G(rows, rows), W(rows, cols), pinv(cols, rows), VS(cols, std::min(rows, cols)),
      s(std::min(rows, cols)),
      gain(std::min(rows, cols)), llt(rows) {}

double DampedInverse::update(const Eigen::Ref<const Matrix> &A) {
  if (!std::isfinite(A.sum())) {  // no decomposition then: the largest damping
    lam2 = std::max(damping * damping, floor);
    return s_min = std::numeric_limits<double>::quiet_NaN();
  }
  const Eigen::Index m = s.size();
  if (svd_form) {
    svd.compute(A);
    s = svd.singularValues();
  } else {  // s_i^2 = the eigenvalues of A A^T (ascending), the largest min(rows, cols) of them
    G.noalias() = A * A.transpose();
    eig.compute(G, Eigen::EigenvaluesOnly);
    const auto &ev = eig.eigenvalues();
    for (Eigen::Index i = 0; i < m; ++i) s[i] = std::sqrt(std::max(ev[ev.size() - 1 - i], 0.0));
  }
  s_min = s[m - 1];
  const double ratio = std::min(s_min / threshold, 1.0);
  lam2 = s_min < threshold ? std::max(damping * damping * (1.0 - ratio * ratio), floor) : floor;
  return s_min;
}

const Matrix &DampedInverse::apply_svd(const Eigen::Ref<const Matrix> &A) {
  svd_uv.compute(A);
  const auto &sv = svd_uv.singularValues();
  for (Eigen::Index i = 0; i < sv.size(); ++i) {
    const double denom = sv[i] * sv[i] + lam2;
    gain[i] = denom > 1e-300 ? sv[i] / denom : 0.0;
  }
  VS.noalias() = svd_uv.matrixV() * gain.asDiagonal();
  pinv.noalias() = VS * svd_uv.matrixU().transpose();
  return pinv;
}

const Matrix &DampedInverse::apply(const Eigen::Ref<const Matrix> &A) {
  G.noalias() = A * A.transpose();
  G.diagonal().array() += lam2;
  llt.compute(G);
  W = A;
  llt.solveInPlace(W);
  pinv = W.transpose();  // (G^-1 A)^T = A^T G^-1, G symmetric
  return pinv;
}

// ------------------------------------------------------------------ the end of every law

Output::Output(int n)
    : tau_m(Vector::Zero(n)), u_fast(Vector::Zero(n)), u_slow(Vector::Zero(n)),
      u(Vector::Zero(n)), tau_v(Vector6::Zero()) {}

void Output::safe() {
  tau_m.setZero();
  u_fast.setZero();
  u_slow.setZero();
  u.setZero();
  tau_v.setZero();
  saturated = torque_saturated = joint_limited = u_slow_saturated = u_slow_active = false;
  fault = true;
}

Finish::Finish(int n)
    : lo(n), hi(n), b_f(n), tau(n), llt(n) {}

bool Finish::operator()(const Limits &lim, const VectorRef &u_in, const VectorRef &q,
                        const VectorRef &qdot, const MatrixRef &M_in, const VectorRef &b,
                        Output &out) {
  // soft joint limits: the velocity band [-qdot_max, qdot_max], narrowed within `margin` of a
  // position limit to qdot_max * distance / margin towards it; q_ddot may bring qdot into the
  // band within `time`: hi = (qdot_hi - qdot) / time, likewise lo
  const double inv_t = 1.0 / lim.time, k_m = 1.0 / std::max(lim.margin, 1e-9);
  const auto n = u_in.size();
  bool limited = false;
  for (Eigen::Index i = 0; i < n; ++i) {
    const double vmax = lim.qdot_max[i], k = vmax * k_m;
    const double v_hi = std::max(std::min(vmax, k * (lim.q_max[i] - q[i])), -vmax);
    const double v_lo = std::min(std::max(-vmax, k * (lim.q_min[i] - q[i])), v_hi);
    lo[i] = (v_lo - qdot[i]) * inv_t;
    hi[i] = (v_hi - qdot[i]) * inv_t;
    const double u = std::min(std::max(u_in[i], lo[i]), hi[i]);
    limited |= u != u_in[i];
    out.u[i] = u;
    // joint friction feed-forward F_v v + F_c tanh(v / v_s) at the velocity the arm is about
    // to have (an extension of Eq. 54)
    const double v = qdot[i] + lim.friction_lookahead * u;
    b_f[i] = b[i] + lim.friction_viscous * v +
             lim.friction_coulomb * std::tanh(v / lim.friction_velocity);
  }
  tau.noalias() = M_in * out.u;
  tau += b_f;
  if (!std::isfinite(tau.squaredNorm() + u_in.squaredNorm())) return false;
  bool saturated = false;
  for (Eigen::Index i = 0; i < n; ++i) {
    const double c = std::min(std::max(tau[i], -lim.tau_max[i]), lim.tau_max[i]);
    saturated |= c != tau[i];
    out.tau_m[i] = c;
  }
  if (saturated) {  // the q_ddot the model predicts for the torque sent
    llt.compute(M_in);
    out.u = out.tau_m - b_f;
    llt.solveInPlace(out.u);
  }
  out.torque_saturated = saturated;
  out.joint_limited = limited;
  out.saturated = saturated || limited;
  out.fault = false;
  return true;
}

// ------------------------------------------------------------------ Eq. 62

void TaskIntegral::update(const Vector6 &e, double dt, Vector6 &a_ref) {
  // K_I int e dt within +-limit per row, the state clamped with the output (anti-windup); a
  // non-finite error (that tick's output is the safe one) is not integrated, so the next
  // finite tick recovers
  if (!std::isfinite(e.sum())) return;
  for (int i = 0; i < 6; ++i) {
    e_int[i] += e[i] * dt;
    if (!(K_I[i] > 0.0)) continue;
    const double out = std::min(std::max(K_I[i] * e_int[i], -limit), limit);
    e_int[i] = out / K_I[i];
    a_ref[i] += out;
  }
}

void tool_acceleration_ref(const ToolReference &ref, const Vector3 &p, const Mat3 &R,
                           const Vector6 &twist, const Vector6 &K_P, const Vector6 &K_D,
                           TaskIntegral *integral, double dt, Vector6 &a_ref) {
  Vector6 e, twist_d;
  e.head<3>() = ref.p - p;
  e.tail<3>() = so3_log(ref.R * R.transpose());  // R_d = exp([e_R]x) R, NED axes
  twist_d << ref.v, ref.w;
  a_ref << ref.a, ref.alpha;
  a_ref += K_D.cwiseProduct(twist_d - twist) + K_P.cwiseProduct(e);
  if (integral) integral->update(e, dt, a_ref);
}

// ------------------------------------------------------------------ Eq. 48

void vehicle_wrench(const Vector6 &eta, const Vector6 &eta_d, const Vector6 &nu,
                    const Vector6 &K_v, const Vector6 &K_vd, const Vector6 &K_p,
                    const Matrix6 *M11, Vector6 &tau_v) {
  Vector6 e = eta - eta_d;  // the three angle differences wrapped to [-pi, pi)
  for (int i = 3; i < 6; ++i) e[i] = wrap_angle(e[i]);
  const Matrix6 Jinv = J_v_inv(eta);
  const Vector6 damping = K_vd.cwiseProduct(J_v(eta) * nu);  // K_vd eta_dot (Eq. 1)
  if (!K_p.any()) {
    tau_v = -Jinv * (K_v.cwiseProduct(e) + damping);
  } else if (M11) {
    tau_v = -*M11 * (Jinv * K_p.cwiseProduct(e)) - Jinv * damping;
  } else {
    tau_v.setZero();
  }
}

// ------------------------------------------------------------------ Eq. 51

void nu_dot_eq51(const Data &data, const VectorRef &q_ddot, const Vector6 *tau_v,
                 Eigen::LLT<Matrix6> &llt, Vector6 &nu_dot) {
  const auto n = q_ddot.size();
  nu_dot.noalias() = -data.M11_inv.leftCols(n) * q_ddot;
  nu_dot -= data.M11_inv.col(n);
  if (tau_v) {
    llt.compute(data.Mh.topLeftCorner<6, 6>());
    nu_dot += llt.solve(*tau_v);
  }
}

// ------------------------------------------------------------------ the daemon's checks

bool clamp_torque(const VectorRef &tau, const VectorRef &tau_max, VectorOut out) {
  bool finite = true;
  for (Eigen::Index i = 0; i < out.size(); ++i) {
    double t = tau[i];
    if (!std::isfinite(t)) {
      finite = false;
      t = 0.0;
    }
    out[i] = std::min(std::max(t, -tau_max[i]), tau_max[i]);
  }
  return finite;
}

double sigma_min(const StridedRef &A) {
  using Small = Eigen::Matrix<double, Eigen::Dynamic, Eigen::Dynamic, 0, 6, 6>;
  const Eigen::Index k = std::min(A.rows(), A.cols());
  if (k < 1 || k > 6) return std::numeric_limits<double>::quiet_NaN();
  Small G;
  if (A.cols() <= A.rows())
    G.noalias() = A.transpose() * A;
  else
    G.noalias() = A * A.transpose();
  Eigen::SelfAdjointEigenSolver<Small> eig(G, Eigen::EigenvaluesOnly);
  return std::sqrt(std::max(eig.eigenvalues()[0], 0.0));
}

}  // namespace uvms
