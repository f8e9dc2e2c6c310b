// The tool move's rotation (uvmsd/trajectory.py, ToolMove.sample): ruckig plans the rotation
// vector phi of R(t) = exp([phi]x) R_0 and its rates; this turns them into the pose and the
// inertial angular velocity and acceleration the controller's Eq. 62 takes. Eigen only.
#include <cmath>

#include "control.hpp"

namespace uvms {

namespace {
Mat3 skew(const Vector3 &v) {
  Mat3 K;
  K << 0.0, -v[2], v[1], v[2], 0.0, -v[0], -v[1], v[0], 0.0;
  return K;
}
}  // namespace

Mat3 so3_exp(const Vector3 &phi) {  // R = I + (sin t / t) K + ((1 - cos t) / t^2) K^2
  const double t2 = phi.squaredNorm();
  double s, c;
  if (t2 < 1e-8) {  // the series: the closed forms cancel near 0
    s = 1.0 - t2 / 6.0 + t2 * t2 / 120.0;
    c = 0.5 - t2 / 24.0 + t2 * t2 / 720.0;
  } else {
    const double t = std::sqrt(t2);
    s = std::sin(t) / t;
    c = (1.0 - std::cos(t)) / t2;
  }
  const Mat3 K = skew(phi);
  return Mat3::Identity() + s * K + c * (K * K);
}

// With J_l = I + a K + b K^2 (K = [phi]x, a = (1 - cos t) / t^2, b = (t - sin t) / t^3,
// t = |phi|) and [phi_dot]x phi_dot = 0: (dJ_l/dt) phi_dot = (phi . phi_dot) (a' K + b' K^2)
// phi_dot / t + b [phi_dot]x K phi_dot.
void angular_rates(const Vector3 &phi, const Vector3 &dphi, const Vector3 &ddphi, Vector3 &w,
                   Vector3 &alpha) {
  const double t2 = phi.squaredNorm();
  double a, b, a1, b1;  // a1 = a'(t) / t, b1 = b'(t) / t
  if (t2 < 1e-4) {      // the series below |phi| = 0.01
    a = 0.5 - t2 / 24.0 + t2 * t2 / 720.0;
    b = 1.0 / 6.0 - t2 / 120.0 + t2 * t2 / 5040.0;
    a1 = -1.0 / 12.0 + t2 / 180.0 - t2 * t2 / 6720.0;
    b1 = -1.0 / 60.0 + t2 / 1260.0 - t2 * t2 / 60480.0;
  } else {
    const double t = std::sqrt(t2), c = std::cos(t), s = std::sin(t);
    a = (1.0 - c) / t2;
    b = (t - s) / (t2 * t);
    a1 = (t * s - 2.0 * (1.0 - c)) / (t2 * t2);
    b1 = ((1.0 - c) * t - 3.0 * (t - s)) / (t2 * t2 * t);
  }
  const Vector3 Kd = phi.cross(dphi), KKd = phi.cross(Kd);
  const Vector3 Kdd = phi.cross(ddphi), KKdd = phi.cross(Kdd);
  w = dphi + a * Kd + b * KKd;
  alpha = ddphi + a * Kdd + b * KKdd + phi.dot(dphi) * (a1 * Kd + b1 * KKd) + b * dphi.cross(Kd);
}

}  // namespace uvms
