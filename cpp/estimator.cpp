// The vehicle estimator's prediction and correction (uvmsd/control/estimator.py documents the
// scheme): between vehicle messages hold, advance eta with nu held (Eq. 1, eta_dot = J_v nu)
// or also advance nu with Eq. 51's nu_dot; each new message is predicted from its stamp to now
// and blended in with gain `blend`. Non-finite measurements are counted and ignored.
#include <cmath>
#include <limits>

#include "control.hpp"

namespace uvms {

namespace {
constexpr double kInf = std::numeric_limits<double>::infinity();
}

Estimator::Estimator(int mode_, double blend_, double max_prediction_)
    : mode(mode_), blend(blend_), max_prediction(max_prediction_) {
  reset();
}

void Estimator::reset() {
  eta.setZero();
  nu.setZero();
  nu_dot.setZero();
  t = std::numeric_limits<double>::quiet_NaN();
  attitude_stamp = position_stamp = -kInf;
  attitude_age = position_age = kInf;
  rejected = 0;
}

// semi-implicit Euler: nu first (model mode), then eta
void Estimator::predict(double dt) {
  if (mode == kHold || !(dt > 0.0)) return;
  if (mode == kModel) nu += nu_dot * dt;
  eta += (J_v(eta) * nu) * dt;
  for (int i = 3; i < 6; ++i) eta[i] = wrap_angle(eta[i]);
}

// how far to predict a measurement stamped `stamp` forward (s); 0 in hold
double Estimator::age(double t_now, double stamp) const {
  if (mode == kHold) return 0.0;
  return std::min(std::max(t_now - stamp, 0.0), max_prediction);
}

void Estimator::update(double t_now, const Vector6 &eta_m, const Vector6 &nu_m,
                       double att_stamp, double pos_stamp, const Data *data,
                       const VectorRef *q_ddot, const Vector6 *tau_v) {
  if (mode == kModel && data && q_ddot)
    nu_dot_eq51(*data, *q_ddot, tau_v, llt, nu_dot);
  else
    nu_dot.setZero();
  if (std::isnan(t)) t = t_now;
  const double newest = std::max(attitude_stamp, position_stamp);
  predict(std::min(t_now, newest + max_prediction) - t);
  t = std::max(t, t_now);
  const double k = blend;
  if (std::isfinite(att_stamp) && att_stamp > attitude_stamp) {
    const Vector3 angles = eta_m.tail<3>(), rates = nu_m.tail<3>();
    if (std::isfinite(angles.sum() + rates.sum())) {
      attitude_stamp = att_stamp;
      const double a = age(t_now, att_stamp);
      const Vector3 rates_now = rates + nu_dot.tail<3>() * a;
      // Eq. 1's Euler-rate matrix at the measured attitude
      const Vector3 angles_now =
          angles + euler_rate(angles[0], angles[1]) * (0.5 * (rates + rates_now) * a);
      for (int i = 0; i < 3; ++i)
        eta[3 + i] = wrap_angle(eta[3 + i] + k * wrap_angle(angles_now[i] - eta[3 + i]));
      nu.tail<3>() += k * (rates_now - nu.tail<3>());
    } else {
      ++rejected;
    }
  }
  if (std::isfinite(pos_stamp) && pos_stamp > position_stamp) {
    const Vector3 position = eta_m.head<3>(), velocity = nu_m.head<3>();
    if (std::isfinite(position.sum() + velocity.sum())) {
      position_stamp = pos_stamp;
      const double a = age(t_now, pos_stamp);
      const Vector3 velocity_now = velocity + nu_dot.head<3>() * a;
      const Vector3 position_now =
          position + rotation_rpy(eta[3], eta[4], eta[5]) * (0.5 * (velocity + velocity_now) * a);
      eta.head<3>() += k * (position_now - eta.head<3>());
      nu.head<3>() += k * (velocity_now - nu.head<3>());
    } else {
      ++rejected;
    }
  }
  attitude_age = t_now - attitude_stamp;
  position_age = t_now - position_stamp;
}

}  // namespace uvms
