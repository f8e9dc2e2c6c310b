// nanobind bindings of the simulator's per-step parts (sim.hpp). Constructors copy their
// arrays in (not real-time); `advance`, `step`, `wrench` and `sample` never raise once the
// arguments have the right types, and the state arrays are numpy views of the C++ memory.
#include <nanobind/eigen/dense.h>

#include "ndarray.hpp"
#include "sim.hpp"

namespace nb = nanobind;
using namespace nb::literals;
using uvms_nb::In;
using uvms_nb::vec;
using uvms_nb::view;

namespace {

uvms::RowMatrix matrix(const In &a, std::size_t rows, const char *what) {
  if (a.ndim() != 2 || a.shape(0) != rows) throw nb::value_error(what);
  return Eigen::Map<const uvms::RowMatrix>(a.data(), rows, a.shape(1));
}

}  // namespace

void bind_sim(nb::module_ &m) {
  nb::class_<uvms::ThrusterLags>(m, "ThrusterLags", "The thrusters' first-order lags and wrench.")
      .def("__init__", [](uvms::ThrusterLags *t, const In &B, const In &B_pinv,
                          const In &max_thrust, const In &gain) {
        const auto Bm = matrix(B, 6, "B: 6 x m");
        const std::size_t m = Bm.cols();
        if (B_pinv.ndim() != 2 || B_pinv.shape(0) != m || B_pinv.shape(1) != 6)
          throw nb::value_error("B_pinv: m x 6");
        if (gain.size() != m || max_thrust.size() != m)
          throw nb::value_error("max_thrust, gain: m entries each");
        const uvms::RowMatrix P = Eigen::Map<const uvms::RowMatrix>(B_pinv.data(), m, 6);
        new (t) uvms::ThrusterLags(Bm, P, vec(max_thrust), vec(gain));
      }, "B"_a, "B_pinv"_a, "max_thrust"_a, "gain"_a,
      "B (6 x m, per N of thrust), its allocation matrix (m x 6), the thrust limits (N) and the "
      "per-step lag gains (m each).")
      .def("allocate", [](uvms::ThrusterLags &t, const In &tau_v) {
        return t.allocate(vec(tau_v)); }, "tau_v"_a,
        "Command the thrusts that give the body wrench tau_v (6), scaled into the limits; True "
        "when scaled; non-finite or missized: zero thrust.")
      .def_prop_ro("thrust", [](uvms::ThrusterLags &t) {
        return view(t.thrust.data(), t.thrust.size(), nb::find(&t)); }, "Actual thrusts (N), a view.")
      .def_prop_ro("command", [](uvms::ThrusterLags &t) {
        return view(t.command.data(), t.command.size(), nb::find(&t)); },
        "Commanded thrusts (N), a view.")
      .def_prop_ro("wrench", [](uvms::ThrusterLags &t) {
        return view(t.wrench.data(), 6, nb::find(&t)); }, "B T (N, N m, body axes), a view.")
      .def_rw("idle", &uvms::ThrusterLags::idle, "Nothing to do until the next command.")
      .def("step", [](uvms::ThrusterLags &t) { t.step(); },
           "Advance the lags by one plant step (the wrench is updated).");

  nb::class_<uvms::Disturbance>(m, "Disturbance", "The wave and random wrench (NED).")
      .def("__init__", [](uvms::Disturbance *d, double wave_force, double wave_period,
                          const In &direction, const In &omega, const In &phase,
                          const In &amplitude) {
        if (direction.size() != 3) throw nb::value_error("direction: 3 entries");
        const auto w = matrix(omega, 6, "omega: 6 x K"), p = matrix(phase, 6, "phase: 6 x K"),
                   a = matrix(amplitude, 6, "amplitude: 6 x K");
        if (p.cols() != w.cols() || a.cols() != w.cols()) throw nb::value_error("6 x K each");
        new (d) uvms::Disturbance(wave_force, wave_period,
                                  Eigen::Map<const Eigen::Vector3d>(direction.data()), w, p, a);
      }, "wave_force"_a, "wave_period"_a, "direction"_a, "omega"_a, "phase"_a, "amplitude"_a,
      "F_0 (N), T (s; 0: no wave), d (NED unit); the random part's w, phi, a (6 x K each).")
      .def_ro("active", &uvms::Disturbance::active)
      .def("wrench", [](const uvms::Disturbance &d, double t) {
        uvms::Vector6 out;
        d.wrench(t, out);
        return out; }, "t"_a, "[F; M] at time t (s): N, N m, NED axes at the body origin.");

  nb::class_<uvms::Encoders>(m, "Encoders", "The joint encoders: quantized q, filtered qdot.")
      .def(nb::init<int, int, double>(), "n"_a, "counts_per_rev"_a, "omega_c"_a)
      .def_prop_ro("q", [](uvms::Encoders &e) { return view(e.q.data(), e.q.size(), nb::find(&e)); })
      .def_prop_ro("qdot", [](uvms::Encoders &e) {
        return view(e.qdot.data(), e.qdot.size(), nb::find(&e)); })
      .def_ro("t", &uvms::Encoders::t)
      .def("reset", [](uvms::Encoders &e, const In &q, double t) {
        if (q.size() == std::size_t(e.q.size())) e.reset(vec(q), t); }, "q"_a, "t"_a,
        "Start at q (rad) and time t (s) with zero velocity (missized q: ignored).")
      .def("sample", [](uvms::Encoders &e, const In &q, double t) {
        if (q.size() == std::size_t(e.q.size())) e.sample(vec(q), t); }, "q"_a, "t"_a,
        "One sample of the true q (rad) at time t (s) (missized q: ignored).");

  m.def("advance", [](uvms::Plant &plant, uvms::ThrusterLags *thrusters,
                      const uvms::Disturbance &disturbance, double t, double t_end,
                      double t_sample, const In &tau_m) {
    if (tau_m.size() != std::size_t(plant.model.n)) return t;
    return uvms::advance(plant, thrusters, disturbance, t, t_end, t_sample, vec(tau_m)); },
    "plant"_a, "thrusters"_a.none(), "disturbance"_a, "t"_a, "t_end"_a, "t_sample"_a, "tau_m"_a,
    "Step the plant from t while t + dt/2 <= t_end, stopping after the step that reaches "
    "t_sample; the time reached (t when tau_m is missized).");
}
