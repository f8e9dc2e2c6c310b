// nanobind bindings of the controllers' per-tick math (control.hpp). The settings are copied in
// once (not real-time); the per-tick entry points take numpy arrays, return False (or the
// flagged safe output) on missized or non-finite input and never raise; the held terms and the
// outputs are numpy views of the C++ memory.
#include <nanobind/eigen/dense.h>
#include <nanobind/stl/array.h>
#include <nanobind/stl/tuple.h>

#include "control.hpp"
#include "ndarray.hpp"

namespace nb = nanobind;
using namespace nb::literals;

namespace {

using uvms_nb::In;
using uvms_nb::view;
using Out = nb::ndarray<double, nb::c_contig, nb::device::cpu>;
constexpr double kNaN = std::numeric_limits<double>::quiet_NaN();

bool sized(const In &a, std::size_t n) { return a.size() == n; }

// a 6-vector or NaN (a missized array is not finite input)
uvms::Vector6 six(const In &a) {
  if (!sized(a, 6)) return uvms::Vector6::Constant(kNaN);
  return Eigen::Map<const uvms::Vector6>(a.data());
}

uvms::Vector3 three(const In &a) {
  if (!sized(a, 3)) return uvms::Vector3::Constant(kNaN);
  return Eigen::Map<const uvms::Vector3>(a.data());
}

void copy(const In &a, uvms::Vector &out) {  // into a preallocated vector, NaN when missized
  if (a.size() == std::size_t(out.size()))
    out = Eigen::Map<const uvms::Vector>(a.data(), out.size());
  else
    out.setConstant(kNaN);
}

// The tool reference of Eq. 62 (p, R, v, w, a, alpha), NaN when missized.
void reference(uvms::ToolReference &ref, const In &p, const In &R, const In &v, const In &w,
               const In &a, const In &alpha) {
  ref.p = three(p);
  ref.v = three(v);
  ref.w = three(w);
  ref.a = three(a);
  ref.alpha = three(alpha);
  if (sized(R, 9))
    ref.R = Eigen::Map<const uvms::Matrix3>(R.data());
  else
    ref.R.setConstant(kNaN);
}

// The law with its per-call input memory (the estimate and the reference).
struct Law {
  Law(const uvms::Model &model, const uvms::Settings &settings)
      : law(model, settings), est(model.n) {}
  void estimate(const In &eta, const In &nu, const In &q, const In &qdot) {
    est.eta = six(eta);
    est.nu = six(nu);
    copy(q, est.q);
    copy(qdot, est.qdot);
  }
  uvms::TwoTimeScale law;
  uvms::Estimate est;
  uvms::ToolReference ref;
};

struct Tick {  // uvms::Step with its reference memory
  Tick(const uvms::Model &model, uvms::Data &data, uvms::Estimator &estimator, Law *law)
      : step(model, data, estimator, law ? &law->law : nullptr) {}
  uvms::Step step;
  uvms::ToolReference ref;
};

struct Inverse {  // uvms::DampedInverse with its input memory (numpy is row-major)
  Inverse(int rows, int cols, double threshold, double damping, double floor, bool svd_form)
      : inverse(rows, cols, threshold, damping, floor, svd_form), A(rows, cols) {}
  bool load(const In &a) {
    if (a.ndim() != 2 || a.shape(0) != std::size_t(A.rows()) || a.shape(1) != std::size_t(A.cols()))
      return false;
    A = Eigen::Map<const uvms::RowMatrix>(a.data(), A.rows(), A.cols());
    return true;
  }
  uvms::DampedInverse inverse;
  uvms::Matrix A;
};

struct Finisher {  // uvms::Finish with its output
  explicit Finisher(int n) : finish(n), out(n) {}
  uvms::Finish finish;
  uvms::Output out;
};

}  // namespace

void bind_control(nb::module_ &m) {
  nb::class_<uvms::Limits>(m, "Limits", "Joint limits, soft-limit shaping, friction feed-forward.")
      .def(nb::init<>())
      .def_rw("q_min", &uvms::Limits::q_min)
      .def_rw("q_max", &uvms::Limits::q_max)
      .def_rw("qdot_max", &uvms::Limits::qdot_max)
      .def_rw("tau_max", &uvms::Limits::tau_max)
      .def_rw("margin", &uvms::Limits::margin)
      .def_rw("time", &uvms::Limits::time)
      .def_rw("friction_viscous", &uvms::Limits::friction_viscous)
      .def_rw("friction_coulomb", &uvms::Limits::friction_coulomb)
      .def_rw("friction_velocity", &uvms::Limits::friction_velocity)
      .def_rw("friction_lookahead", &uvms::Limits::friction_lookahead);

  using S = uvms::Settings;
  nb::class_<S>(m, "LawSettings", "The two-time-scale law's settings (from ControlSettings).")
      .def(nb::init<>())
      .def_rw("K_P", &S::K_P).def_rw("K_D", &S::K_D).def_rw("K_I", &S::K_I)
      .def_rw("K_d", &S::K_d).def_rw("K_v", &S::K_v).def_rw("K_p", &S::K_p)
      .def_rw("K_vd", &S::K_vd)
      .def_rw("integral_limit", &S::integral_limit)
      .def_rw("task_rows", &S::task_rows)
      .def_rw("free_floating", &S::free_floating)
      .def_rw("damping", &S::damping)
      .def_rw("passive", &S::passive)
      .def_rw("vehicle_feedback", &S::vehicle_feedback)
      .def_rw("eta_d_from_reset", &S::eta_d_from_reset)
      .def_rw("dofs", &S::dofs)
      .def_rw("gate_on", &S::gate_on).def_rw("gate_off", &S::gate_off)
      .def_rw("coupling_threshold", &S::coupling_threshold)
      .def_rw("u_slow_limit", &S::u_slow_limit)
      .def_rw("u_slow_static", &S::u_slow_static).def_rw("u_slow_drag", &S::u_slow_drag)
      .def_rw("posture_K", &S::posture_K).def_rw("posture_D", &S::posture_D)
      .def_rw("inverse_damping", &S::inverse_damping)
      .def_rw("singular_threshold", &S::singular_threshold)
      .def_rw("reaction_feedforward", &S::reaction_feedforward)
      .def_rw("reaction_lead", &S::reaction_lead).def_rw("reaction_delay", &S::reaction_delay)
      .def_rw("reaction_filter", &S::reaction_filter).def_rw("wrench_lag", &S::wrench_lag)
      .def_rw("max_prediction", &S::max_prediction)
      .def_rw("has_q_0", &S::has_q_0)
      .def_rw("q_0", &S::q_0).def_rw("eta_d", &S::eta_d)
      .def_rw("limits", &S::limits);

  nb::class_<Law>(m, "TwoTimeScale",
                  "The two-time-scale law (Eqs. 48, 52-66); its held terms and the last output "
                  "are numpy views.")
      .def(nb::init<const uvms::Model &, const uvms::Settings &>(), "model"_a, "settings"_a,
           nb::keep_alive<1, 2>())
      .def("reset", [](Law &l, const In &eta, const In &nu, const In &q, const In &qdot) {
        l.estimate(eta, nu, q, qdot);
        l.law.reset(l.est); }, "eta"_a, "nu"_a, "q"_a, "qdot"_a,
        "Start a run at the estimate: q_0, eta_d, the held terms and the counters.")
      .def("slow", [](Law &l, double t, const In &eta, const In &nu, const In &q, const In &qdot,
                      double vehicle_age, const uvms::Data &data) {
        l.estimate(eta, nu, q, qdot);
        l.est.vehicle_age = vehicle_age;
        l.law.slow(t, l.est, data); }, "t"_a, "eta"_a, "nu"_a, "q"_a, "qdot"_a,
        "vehicle_age"_a, "data"_a,
        "Slow tick: tau_v (Eq. 48/66), the gate (Eq. 57) and u_slow (Eqs. 64-65), held.")
      .def("fast", [](Law &l, double t, const In &eta, const In &nu, const In &q, const In &qdot,
                      const In &nu_dot, const In &p, const In &R, const In &v, const In &w,
                      const In &a, const In &alpha, const uvms::Data &data) {
        l.estimate(eta, nu, q, qdot);
        l.est.has_nu_dot = sized(nu_dot, 6);
        if (l.est.has_nu_dot) l.est.nu_dot = six(nu_dot);
        reference(l.ref, p, R, v, w, a, alpha);
        return !l.law.fast(t, l.est, l.ref, data).fault; },
        "t"_a, "eta"_a, "nu"_a, "q"_a, "qdot"_a, "nu_dot"_a, "p"_a, "R"_a, "v"_a, "w"_a, "a"_a,
        "alpha"_a, "data"_a,
        "Fast tick (Eqs. 52-62, limits, clamp) into the output views; False: the safe output "
        "(nu_dot: 6 entries, or none for Eq. 51's prediction).")
      .def_prop_ro("q_0", [](Law &l) { return view(l.law.q_0.data(), l.law.n, nb::find(&l)); })
      .def_prop_ro("eta_d", [](Law &l) { return view(l.law.eta_d.data(), 6, nb::find(&l)); })
      .def_prop_ro("tau_v", [](Law &l) { return view(l.law.tau_v.data(), 6, nb::find(&l)); },
                   "The held vehicle wrench (Eq. 48; writable).")
      .def_prop_ro("u_slow", [](Law &l) { return view(l.law.u_slow.data(), l.law.n, nb::find(&l)); },
                   "The held u_slow (Eqs. 64-65; writable).")
      .def_prop_ro("static_change", [](Law &l) {
        return view(l.law.static_change.data(), 6, nb::find(&l)); },
        "The arm's static wrench change the reaction feed-forward adds to h1' (writable).")
      .def_prop_ro("e_int", [](Law &l) { return view(l.law.integral.e_int.data(), 6, nb::find(&l)); })
      .def_prop_ro("out_tau_m", [](Law &l) { return view(l.law.out.tau_m.data(), l.law.n, nb::find(&l)); })
      .def_prop_ro("out_tau_v", [](Law &l) { return view(l.law.out.tau_v.data(), 6, nb::find(&l)); })
      .def_prop_ro("out_u_fast", [](Law &l) { return view(l.law.out.u_fast.data(), l.law.n, nb::find(&l)); })
      .def_prop_ro("out_u_slow", [](Law &l) { return view(l.law.out.u_slow.data(), l.law.n, nb::find(&l)); })
      .def_prop_ro("out_u", [](Law &l) { return view(l.law.out.u.data(), l.law.n, nb::find(&l)); })
      .def_prop_ro("out_flags", [](Law &l) {
        const uvms::Output &o = l.law.out;
        return nb::make_tuple(o.saturated, o.u_slow_saturated, o.torque_saturated,
                              o.joint_limited, o.fault, o.u_slow_active); },
        "(saturated, u_slow_saturated, torque_saturated, joint_limited, fault, u_slow_active).")
      .def_prop_ro("dt", [](Law &l) { return l.law.dt; })
      .def_prop_ro("ticks", [](Law &l) { return l.law.ticks; })
      .def_prop_ro("saturation_count", [](Law &l) { return l.law.saturation_count; })
      .def_prop_ro("joint_limit_count", [](Law &l) { return l.law.joint_limit_count; })
      .def_prop_ro("u_slow_saturation_count", [](Law &l) { return l.law.u_slow_saturation_count; })
      .def_prop_ro("fault_count", [](Law &l) { return l.law.fault_count; })
      .def_prop_ro("last_fault", [](Law &l) { return l.law.last_fault; },
                   "0 none, 1 non-finite state, 2 non-finite torque, 3 non-finite slow terms.")
      .def_prop_ro("u_slow_saturated", [](Law &l) { return l.law.u_slow_saturated; })
      .def_prop_ro("u_slow_active", [](Law &l) { return l.law.u_slow_active; })
      .def_prop_ro("vehicle_fresh", [](Law &l) { return l.law.vehicle_fresh; })
      .def_prop_ro("coupling", [](Law &l) {
        const uvms::TwoTimeScale &c = l.law;
        return nb::make_tuple(c.has_coupling, c.coupling_rank, int(c.s.dofs.size()), c.sigma_min,
                              c.sigma_max); },
        "Eq. 57 on the authority matrix: (computed, rank, required, sigma_min, sigma_max).")
      .def_prop_ro("controllable", [](Law &l) { return l.law.controllable; })
      .def_prop_ro("gate_active", [](Law &l) { return l.law.gate_active; })
      .def_prop_ro("gate_events", [](Law &l) { return l.law.gate_events; })
      .def_prop_ro("gate_changed", [](Law &l) { return l.law.gate_changed; })
      .def_prop_ro("task_sigma_min", [](Law &l) { return l.law.task_sigma_min(); });

  nb::class_<Inverse>(m, "DampedInverse",
                      "A# = A^T (A A^T + lambda^2 I)^-1 (Eqs. 10, 58): lambda^2 chosen by update "
                      "from A's smallest singular value, or fixed.")
      .def(nb::init<int, int, double, double, double, bool>(), "rows"_a, "cols"_a,
           "threshold"_a, "damping"_a, "floor"_a = 1e-12, "svd_form"_a = false)
      .def("update", [](Inverse &i, const In &A) {
        return i.load(A) ? i.inverse.update(i.A) : kNaN; }, "A"_a,
        "Choose lambda^2 from A's smallest singular value (returned; NaN when missized).")
      .def("apply", [](Inverse &i, const In &A, Out out) {
        const auto &inv = i.inverse;
        if (!i.load(A) || out.size() != std::size_t(inv.pinv.size())) return false;
        Eigen::Map<uvms::RowMatrix>(out.data(), inv.pinv.rows(), inv.pinv.cols()) =
            i.inverse.apply(i.A);
        return true; }, "A"_a, "out"_a.noconvert(), "out (cols x rows) = A# with the last damping.")
      .def("apply_svd", [](Inverse &i, Out out) {
        const auto &inv = i.inverse;
        if (!inv.svd_form || out.size() != std::size_t(inv.pinv.size())) return false;
        Eigen::Map<uvms::RowMatrix>(out.data(), inv.pinv.rows(), inv.pinv.cols()) =
            i.inverse.apply_svd(i.A);
        return true; }, "out"_a.noconvert(),
        "out = V diag(s / (s^2 + lambda^2)) U^T of the last update (svd_form only).")
      .def("fix", [](Inverse &i, double lam2) { i.inverse.fixed(lam2); }, "lam2"_a,
           "A constant damping lambda^2 (Eq. 10).")
      .def_prop_ro("lam2", [](Inverse &i) { return i.inverse.lam2; })
      .def_prop_ro("s_min", [](Inverse &i) { return i.inverse.s_min; });

  nb::class_<Finisher>(m, "Finish",
                       "Soft joint limits, tau = M u + b + friction, the clamp to tau_max.")
      .def(nb::init<int>(), "n"_a)
      .def("__call__", [](Finisher &f, const uvms::Limits &lim, const In &u, const In &q,
                          const In &qdot, const In &M, const In &b) {
        const auto n = f.out.u.size();
        const std::size_t nn = std::size_t(n);
        if (!sized(u, nn) || !sized(q, nn) || !sized(qdot, nn) || !sized(M, nn * nn) ||
            !sized(b, nn) || lim.q_min.size() != n || lim.tau_max.size() != n ||
            lim.q_max.size() != n || lim.qdot_max.size() != n) {
          f.out.safe();
          return false;
        }
        using Map = Eigen::Map<const uvms::Vector>;
        const bool ok = f.finish(lim, Map(u.data(), n), Map(q.data(), n), Map(qdot.data(), n),
                                 Eigen::Map<const uvms::RowMatrix>(M.data(), n, n),
                                 Map(b.data(), n), f.out);
        if (!ok) f.out.safe();
        return ok; }, "limits"_a, "u"_a, "q"_a, "qdot"_a, "M"_a, "b"_a,
        "Into tau_m, u and the flags; False: non-finite torque (outputs zero, fault).")
      .def_prop_ro("tau_m", [](Finisher &f) { return view(f.out.tau_m.data(), f.out.tau_m.size(), nb::find(&f)); })
      .def_prop_ro("u", [](Finisher &f) { return view(f.out.u.data(), f.out.u.size(), nb::find(&f)); })
      .def_prop_ro("torque_saturated", [](Finisher &f) { return f.out.torque_saturated; })
      .def_prop_ro("joint_limited", [](Finisher &f) { return f.out.joint_limited; });

  m.def("tool_acceleration_ref", [](const In &p_d, const In &R_d, const In &v_d, const In &w_d,
                                    const In &a_d, const In &alpha_d, const In &p, const In &R,
                                    const In &twist, const In &K_P, const In &K_D,
                                    uvms::TaskIntegral *integral, double dt, Out out) {
    if (out.size() != 6) return false;
    uvms::ToolReference ref;
    reference(ref, p_d, R_d, v_d, w_d, a_d, alpha_d);
    uvms::Mat3 Rm = uvms::Mat3::Constant(kNaN);
    if (sized(R, 9)) Rm = Eigen::Map<const uvms::Matrix3>(R.data());
    uvms::Vector6 a_ref;
    uvms::tool_acceleration_ref(ref, three(p), Rm, six(twist), six(K_P), six(K_D), integral, dt,
                                a_ref);
    Eigen::Map<uvms::Vector6>(out.data()) = a_ref;
    return true; }, "p_d"_a, "R_d"_a, "v_d"_a, "w_d"_a, "a_d"_a, "alpha_d"_a, "p"_a, "R"_a,
    "twist"_a, "K_P"_a, "K_D"_a, "integral"_a.none(), "dt"_a, "out"_a.noconvert(),
    "Eq. 62 (with the integral advanced by dt, when given) into out.");

  m.def("vehicle_wrench", [](const In &eta, const In &eta_d, const In &nu, const In &K_v,
                             const In &K_vd, const In &K_p, const In &M11, Out out) {
    if (out.size() != 6) return false;
    uvms::Vector6 w;
    const bool has_M11 = sized(M11, 36);
    uvms::Matrix6 M;
    if (has_M11) M = Eigen::Map<const uvms::Matrix6>(M11.data());  // symmetric
    uvms::vehicle_wrench(six(eta), six(eta_d), six(nu), six(K_v), six(K_vd), six(K_p),
                         has_M11 ? &M : nullptr, w);
    Eigen::Map<uvms::Vector6>(out.data()) = w;
    return true; }, "eta"_a, "eta_d"_a, "nu"_a, "K_v"_a, "K_vd"_a, "K_p"_a, "M11"_a,
    "out"_a.noconvert(),
    "Eq. 48 with the damping K_vd and Eq. 66's K_p (M11: 6x6, or empty: zero) into out.");

  nb::class_<uvms::TaskIntegral>(m, "TaskIntegral",
                                 "K_I int e dt added to Eq. 62, bounded by limit per row.")
      .def("__init__", [](uvms::TaskIntegral *i, const In &K_I, double limit) {
        new (i) uvms::TaskIntegral();
        i->K_I = six(K_I);
        i->limit = limit; }, "K_I"_a, "limit"_a)
      .def("reset", [](uvms::TaskIntegral &i) { i.e_int.setZero(); }, "Forget the error.")
      .def("update", [](uvms::TaskIntegral &i, const In &e, double dt) {
        uvms::Vector6 out = uvms::Vector6::Zero();
        i.update(six(e), dt, out);
        return std::make_tuple(out[0], out[1], out[2], out[3], out[4], out[5]); }, "e"_a, "dt"_a,
        "Accumulate e over dt (s); K_I e_int within the limit.")
      .def_prop_ro("e_int", [](uvms::TaskIntegral &i) { return view(i.e_int.data(), 6, nb::find(&i)); })
      .def_prop_ro("limit", [](uvms::TaskIntegral &i) { return i.limit; });

  m.def("clamp_torque", [](const In &tau, const In &tau_max, Out out) {
    const auto n = Eigen::Index(out.size());
    Eigen::Map<uvms::Vector> o(out.data(), n);
    if (!sized(tau, out.size()) || !sized(tau_max, out.size())) {
      o.setZero();
      return false;
    }
    using Map = Eigen::Map<const uvms::Vector>;
    return uvms::clamp_torque(Map(tau.data(), n), Map(tau_max.data(), n), o); },
    "tau"_a, "tau_max"_a, "out"_a.noconvert(),
    "out = clip(tau, -tau_max, tau_max), non-finite entries 0 (missized: all 0); True when "
    "tau was entirely finite.");

  m.def("finite", [](const In &a) {
    double sum = 0.0;  // a sum that overflows (|x| ~ 1e308) counts as non-finite, as in numpy
    for (std::size_t i = 0; i < a.size(); ++i) sum += a.data()[i];
    return std::isfinite(sum); }, "a"_a, "True when every entry of a is finite.");

  m.def("sigma_min", [](const nb::ndarray<const double, nb::ndim<2>, nb::device::cpu> &A) {
    const Eigen::Map<const uvms::RowMatrix, 0, Eigen::Stride<Eigen::Dynamic, Eigen::Dynamic>>
        m(A.data(), Eigen::Index(A.shape(0)), Eigen::Index(A.shape(1)),
          Eigen::Stride<Eigen::Dynamic, Eigen::Dynamic>(A.stride(0), A.stride(1)));
    return uvms::sigma_min(m); }, "A"_a,
    "The smallest singular value of A (min(rows, cols) in 1..6, else NaN).");

  using Floats3 = std::array<double, 3>;
  using Floats6 = std::array<double, 6>;  // ruckig's [x y z phi] of a tool move
  m.def("so3_exp", [](const Floats3 &phi, Out out) {
    if (out.size() != 9) return false;
    Eigen::Map<uvms::Matrix3>(out.data()) = uvms::so3_exp(uvms::Vector3(phi[0], phi[1], phi[2]));
    return true; }, "phi"_a, "out"_a.noconvert(),
    "The rotation matrix exp([phi]x) (SO(3) exp, Rodrigues) into out (3x3).");

  m.def("angular_rates", [](const Floats3 &phi, const Floats3 &dphi, const Floats3 &ddphi) {
    uvms::Vector3 w, alpha;
    uvms::angular_rates(uvms::Vector3(phi[0], phi[1], phi[2]),
                        uvms::Vector3(dphi[0], dphi[1], dphi[2]),
                        uvms::Vector3(ddphi[0], ddphi[1], ddphi[2]), w, alpha);
    return std::make_tuple(std::make_tuple(w[0], w[1], w[2]),
                           std::make_tuple(alpha[0], alpha[1], alpha[2])); },
    "phi"_a, "dphi"_a, "ddphi"_a,
    "The angular velocity and acceleration (w, alpha) of R(t) = exp([phi(t)]x) R_0, NED axes.");

  m.def("tool_rotation", [](const Floats6 &x, const Floats6 &dx, const Floats6 &ddx,
                            const In &R0, Out R, Out w, Out alpha) {
    if (!sized(R0, 9) || R.size() != 9 || w.size() != 3 || alpha.size() != 3) return false;
    const uvms::Vector3 phi(x[3], x[4], x[5]);
    uvms::Vector3 wv, av;
    uvms::angular_rates(phi, uvms::Vector3(dx[3], dx[4], dx[5]),
                        uvms::Vector3(ddx[3], ddx[4], ddx[5]), wv, av);
    Eigen::Map<uvms::Matrix3>(R.data()) =
        uvms::so3_exp(phi) * Eigen::Map<const uvms::Matrix3>(R0.data());
    Eigen::Map<uvms::Vector3>(w.data()) = wv;
    Eigen::Map<uvms::Vector3>(alpha.data()) = av;
    return true; }, "x"_a, "dx"_a, "ddx"_a, "R0"_a, "R"_a.noconvert(), "w"_a.noconvert(),
    "alpha"_a.noconvert(),
    "A tool move's rotation from ruckig's state (DOF 3-5: phi and its rates): R = "
    "exp([phi]x) R0, w and alpha into the outputs; False when missized.");

  m.def("so3_log", [](const In &R) {
    uvms::Vector3 w = uvms::Vector3::Constant(kNaN);
    if (sized(R, 9)) w = uvms::so3_log(Eigen::Map<const uvms::Matrix3>(R.data()));
    return std::make_tuple(w[0], w[1], w[2]); }, "R"_a,
    "The rotation vector theta * axis of R (SO(3) log, theta in [0, pi]).");

  using E = uvms::Estimator;
  nb::class_<E>(m, "Estimator", "The vehicle estimator (hold / constant_velocity / model).")
      .def(nb::init<int, double, double>(), "mode"_a, "blend"_a, "max_prediction"_a)
      .def("reset", &E::reset)
      .def("update", [](E &e, double t, const In &eta_m, const In &nu_m, double att, double pos,
                        const uvms::Data *data, const In &q_ddot, const In &tau_v) {
        const Eigen::Map<const uvms::Vector> qdd(q_ddot.data(), Eigen::Index(q_ddot.size()));
        const uvms::VectorRef qdd_ref(qdd);
        const uvms::Vector6 tv = six(tau_v);
        const bool model = data && std::size_t(data->M11_inv.cols() - 1) == q_ddot.size();
        e.update(t, six(eta_m), six(nu_m), att, pos, model ? data : nullptr,
                 model ? &qdd_ref : nullptr, sized(tau_v, 6) ? &tv : nullptr); },
        "t"_a, "eta"_a, "nu"_a, "attitude_stamp"_a, "position_stamp"_a, "data"_a.none(),
        "q_ddot"_a, "tau_v"_a,
        "Advance to t and fold in the messages; data/q_ddot (n)/tau_v (6, or empty) for the "
        "model mode.")
      .def_prop_ro("eta", [](E &e) { return view(e.eta.data(), 6, nb::find(&e)); })
      .def_prop_ro("nu", [](E &e) { return view(e.nu.data(), 6, nb::find(&e)); })
      .def_prop_ro("nu_dot", [](E &e) { return view(e.nu_dot.data(), 6, nb::find(&e)); })
      .def_ro("t", &E::t)
      .def_ro("attitude_stamp", &E::attitude_stamp)
      .def_ro("position_stamp", &E::position_stamp)
      .def_ro("attitude_age", &E::attitude_age)
      .def_ro("position_age", &E::position_age)
      .def_ro("rejected", &E::rejected);

  nb::class_<Tick>(m, "Step", "One control tick: estimate, evaluate, slow and fast task.")
      .def(nb::init<const uvms::Model &, uvms::Data &, uvms::Estimator &, Law *>(), "model"_a,
           "data"_a, "estimator"_a, "law"_a.none(), nb::keep_alive<1, 2>(),
           nb::keep_alive<1, 3>(), nb::keep_alive<1, 4>(), nb::keep_alive<1, 5>())
      .def("estimate", [](Tick &k, double t, const In &eta_m, const In &nu_m, double att,
                          double pos, const In &q, const In &qdot) {
        uvms::Step &s = k.step;
        copy(q, s.est.q);  // missized joints give NaN, the law's safe output
        copy(qdot, s.est.qdot);
        s.estimate(t, six(eta_m), six(nu_m), att, pos, s.est.q, s.est.qdot); },
        "t"_a, "eta"_a, "nu"_a, "attitude_stamp"_a, "position_stamp"_a, "q"_a, "qdot"_a,
        "The tick's estimate into est_eta, est_nu, est_nu_dot, vehicle_age.")
      .def("record", [](Tick &k, const In &u, const In &tau_v) {
        if (!sized(u, std::size_t(k.step.q_ddot.size()))) return;
        const Eigen::Map<const uvms::Vector> um(u.data(), k.step.q_ddot.size());
        const uvms::Vector6 tv = six(tau_v);
        k.step.record(um, sized(tau_v, 6) ? &tv : nullptr); }, "u"_a, "tau_v"_a,
        "The q_ddot and vehicle wrench (6, or empty) this tick commanded (Eq. 51's inputs).")
      .def("tick", [](Tick &k, double t, const In &eta_m, const In &nu_m, double att, double pos,
                      const In &q, const In &qdot, const In &p, const In &R, const In &v,
                      const In &w, const In &a, const In &alpha, bool slow) {
        uvms::Step &s = k.step;
        if (!s.law) return false;
        reference(k.ref, p, R, v, w, a, alpha);
        copy(q, s.est.q);
        copy(qdot, s.est.qdot);
        return !s.tick(t, six(eta_m), six(nu_m), att, pos, s.est.q, s.est.qdot, k.ref, slow).fault; },
        "t"_a, "eta"_a, "nu"_a, "attitude_stamp"_a, "position_stamp"_a, "q"_a, "qdot"_a, "p"_a,
        "R"_a, "v"_a, "w"_a, "a"_a, "alpha"_a, "slow"_a,
        "The whole tick into the law's output views; False: the safe output.")
      .def_prop_ro("est_eta", [](Tick &k) { return view(k.step.est.eta.data(), 6, nb::find(&k)); })
      .def_prop_ro("est_nu", [](Tick &k) { return view(k.step.est.nu.data(), 6, nb::find(&k)); })
      .def_prop_ro("est_nu_dot", [](Tick &k) { return view(k.step.est.nu_dot.data(), 6, nb::find(&k)); })
      .def_prop_ro("vehicle_age", [](Tick &k) { return k.step.est.vehicle_age; })
      .def_prop_rw("started", [](Tick &k) { return k.step.started; },
                   [](Tick &k, bool v) { k.step.started = v; });
}
