// Thin nanobind bindings of the compiled core (core.hpp): the model, its working data (whose
// result arrays Python sees as numpy views, no copy), the entry points named for their
// equations, and the plant's integrator. Entry points return False on non-finite or missized
// input and never raise once the arguments have the right types.
#include "core.hpp"
#include "ndarray.hpp"

namespace nb = nanobind;
using namespace nb::literals;

namespace {

using uvms_nb::In;
using uvms_nb::vec;
using uvms_nb::view;
using Out = nb::ndarray<double, nb::ndim<1>, nb::c_contig, nb::device::cpu>;

Eigen::Map<uvms::Vector> vec(Out &a) { return {a.data(), Eigen::Index(a.size())}; }

template <int R, int C>
std::vector<Eigen::Matrix<double, R, C, R == 1 || C == 1 ? 0 : Eigen::RowMajor>> stack(
    const In &a, std::size_t count, const char *what) {
  using M = Eigen::Matrix<double, R, C, R == 1 || C == 1 ? 0 : Eigen::RowMajor>;
  if (a.size() != count * R * C)
    throw nb::value_error((std::string(what) + ": wrong number of entries").c_str());
  std::vector<M> out(count);
  for (std::size_t i = 0; i < count; ++i) out[i] = Eigen::Map<const M>(a.data() + i * R * C);
  return out;
}

uvms::Model *make_model(double gravity, const In &placements, const In &rigid_inertias,
                        const In &buoyancy_inertias, int tool_joint, const In &tool_placement,
                        const nb::ndarray<const int, nb::c_contig, nb::device::cpu> &hydro_joints,
                        const In &hydro_placements, const In &added_mass,
                        const In &linear_damping, const In &quadratic_damping,
                        const In &current) {
  const std::size_t bodies = placements.size() / 16, N = hydro_joints.size();
  if (bodies < 2 || current.size() != 3) throw nb::value_error("a vehicle and >= 1 link");
  auto X = stack<4, 4>(placements, bodies, "placements");
  auto rigid = stack<13, 1>(rigid_inertias, bodies, "rigid_inertias");
  auto buoy = stack<13, 1>(buoyancy_inertias, bodies, "buoyancy_inertias");
  auto tool = stack<4, 4>(tool_placement, 1, "tool_placement");
  auto cb = stack<4, 4>(hydro_placements, N, "hydro_placements");
  auto MA = stack<6, 6>(added_mass, N, "added_mass");
  auto lin = stack<6, 1>(linear_damping, N, "linear_damping");
  auto quad = stack<6, 1>(quadratic_damping, N, "quadratic_damping");
  std::vector<uvms::HydroBody> hydro(N);
  for (std::size_t k = 0; k < N; ++k) {
    const int j = hydro_joints.data()[k];
    if (j < 1 || j > int(bodies)) throw nb::value_error("hydro_joints: out of range");
    hydro[k] = {j, cb[k], MA[k], lin[k], quad[k]};
  }
  if (tool_joint < 1 || tool_joint > int(bodies)) throw nb::value_error("tool_joint: out of range");
  return new uvms::Model(gravity, X, rigid, buoy, tool_joint, tool[0], std::move(hydro),
                         Eigen::Map<const Eigen::Vector3d>(current.data()));
}

}  // namespace

void bind_control(nb::module_ &m);  // control_bindings.cpp
void bind_sim(nb::module_ &m);      // sim_bindings.cpp

NB_MODULE(_core, m) {
  m.doc() = "The compiled core of uvmsd: the UVMS model (Eqs. 25, 36-47, 53) and the plant's "
            "integrator on Pinocchio.";

  nb::class_<uvms::Model>(m, "Model", "The immutable model (a chain: free-flyer + n RZ joints).")
      .def(nb::new_(&make_model), "gravity"_a, "placements"_a, "rigid_inertias"_a,
           "buoyancy_inertias"_a, "tool_joint"_a, "tool_placement"_a, "hydro_joints"_a,
           "hydro_placements"_a, "added_mass"_a, "linear_damping"_a, "quadratic_damping"_a,
           "current"_a,
           "Build from the joint placements (n+1, 4, 4), rigid and buoyancy inertias (n+1, 13: "
           "mass, centre, 3x3 about the centre), the tool frame (joint, 4x4), the hydrodynamic "
           "bodies (joints (N,), CB placements (N, 4, 4), M_A (N, 6, 6), damping (N, 6) x2) "
           "and the current (3, NED).")
      .def_ro("n", &uvms::Model::n)
      .def_ro("nv", &uvms::Model::nv)
      .def_ro("nq", &uvms::Model::nq);

  nb::class_<uvms::Data>(m, "Data", "Working memory of one thread; its arrays are the results.")
      .def(nb::init<const uvms::Model &>(), "model"_a, nb::keep_alive<1, 2>())
      .def_prop_ro("Mh", [](uvms::Data &d) {
        return view(d.Mh.data(), d.Mh.rows(), d.Mh.cols(), nb::find(&d)); },
        "[M | h] ((6+n) x (7+n)).")
      .def_prop_ro("g", [](uvms::Data &d) { return view(d.g.data(), d.g.size(), nb::find(&d)); })
      .def_prop_ro("J_e", [](uvms::Data &d) { return view(d.J_e.data(), 6, d.J_e.cols(), nb::find(&d)); })
      .def_prop_ro("Jdot_mu_e", [](uvms::Data &d) { return view(d.Jdot_mu_e.data(), 6, nb::find(&d)); })
      .def_prop_ro("p_e", [](uvms::Data &d) { return view(d.p_e.data(), 3, nb::find(&d)); })
      .def_prop_ro("R_e", [](uvms::Data &d) { return view(d.R_e.data(), 3, 3, nb::find(&d)); })
      .def_prop_ro("p_B", [](uvms::Data &d) { return view(d.p_B.data(), 3, nb::find(&d)); })
      .def_prop_ro("R_B", [](uvms::Data &d) { return view(d.R_B.data(), 3, 3, nb::find(&d)); })
      .def_prop_ro("M11_inv", [](uvms::Data &d) {
        return view(d.M11_inv.data(), 6, d.M11_inv.cols(), nb::find(&d)); },
        "M11^-1 [M12 | h1] (6 x (n+1)).")
      .def_prop_ro("star", [](uvms::Data &d) {
        return view(d.star.data(), d.star.rows(), d.star.cols(), nb::find(&d)); },
        "[M* | h*] (n x (n+1), Eq. 53).")
      .def_prop_ro("J_hydro", [](uvms::Data &d) {
        return view(d.J_hydro.data(), d.J_hydro.rows(), d.J_hydro.cols(), nb::find(&d)); })
      .def_prop_ro("W_hydro", [](uvms::Data &d) {
        return view(d.W_hydro.data(), d.W_hydro.rows(), 6, nb::find(&d)); },
        "Per-body hydrodynamic reaction wrenches at the CBs (N x 6, body axes, mu_dot = 0).")
      .def_prop_ro("mu_c", [](uvms::Data &d) { return view(d.mu_c.data(), d.mu_c.size(), nb::find(&d)); })
      .def_prop_ro("q", [](uvms::Data &d) { return view(d.q.data(), d.q.size(), nb::find(&d)); })
      .def_ro("ok", &uvms::Data::ok)
      .def_ro("factored", &uvms::Data::factored);

  m.def("evaluate", [](const uvms::Model &model, uvms::Data &d, const In &q, const In &mu) {
    return uvms::evaluate(model, d, vec(q), vec(mu)); }, "model"_a, "data"_a, "q"_a, "mu"_a,
    "M, h, g, the partition, the tool kinematics and Eq. 53 into data; False (outputs NaN) on "
    "non-finite input or results.");
  m.def("dynamics", [](const uvms::Model &model, uvms::Data &d, const In &q, const In &mu) {
    return uvms::dynamics(model, d, vec(q), vec(mu)); }, "model"_a, "data"_a, "q"_a, "mu"_a,
    "Only M, h and g (Eq. 25): no tool terms, Eq. 53 or CB Jacobians.");
  m.def("hydro_jacobians", &uvms::hydro_jacobians, "model"_a, "data"_a,
    "The CB frames' LOCAL Jacobians at the last evaluation into data.J_hydro (NaN after a failed "
    "one).");
  m.def("factorize", [](const uvms::Model &model, uvms::Data &d, const In &K) {
    return uvms::factorize(model, d, vec(K)); }, "model"_a, "data"_a, "K"_a,
    "Factor M + diag(0, K) of the last evaluation (K: n entries, or none).");
  m.def("solve", [](const uvms::Model &model, uvms::Data &d, const In &rhs, Out out) {
    auto o = vec(out);
    return uvms::solve(model, d, vec(rhs), o); }, "model"_a, "data"_a, "rhs"_a,
    "out"_a.noconvert(), "out = (M + diag(0, K))^-1 rhs with the last factorization.");
  m.def("forward_dynamics", [](const uvms::Model &model, uvms::Data &d, const In &q,
                               const In &mu, const In &tau, const In &K, Out out) {
    auto o = vec(out);
    return uvms::forward_dynamics(model, d, vec(q), vec(mu), vec(tau), vec(K), o); },
    "model"_a, "data"_a, "q"_a, "mu"_a, "tau"_a, "K"_a, "out"_a.noconvert(),
    "out = mu_dot = (M + diag(0, K))^-1 (tau - h) (Eq. 25 solved).");
  m.def("integrate", [](const uvms::Model &model, const In &q, const In &v, Out out) {
    if (q.size() != std::size_t(model.nq) || v.size() != std::size_t(model.nv) ||
        out.size() != std::size_t(model.nq))
      return false;
    auto o = vec(out);
    uvms::integrate(model, vec(q), vec(v), o);
    return true; }, "model"_a, "q"_a, "v"_a, "out"_a.noconvert(),
    "out = q (+) v: exp on SE(3) x R^n.");

  nb::class_<uvms::Plant>(m, "Plant", "The plant state and its velocity-Verlet step.")
      .def("__init__", [](uvms::Plant *p, const uvms::Model &model, double dt, const In &viscous,
                          const In &coulomb, double smoothing_velocity, bool friction) {
        new (p) uvms::Plant(model, dt, vec(viscous), vec(coulomb), smoothing_velocity, friction);
      }, "model"_a, "dt"_a, "viscous"_a, "coulomb"_a, "smoothing_velocity"_a, "friction"_a,
      nb::keep_alive<1, 2>())
      .def_prop_ro("q", [](uvms::Plant &p) { return view(p.q.data(), p.q.size(), nb::find(&p)); },
                   "Pinocchio configuration [x y z qx qy qz qw q] (a view).")
      .def_prop_ro("mu", [](uvms::Plant &p) { return view(p.mu.data(), p.mu.size(), nb::find(&p)); },
                   "mu = [nu; qdot] (a view).")
      .def_prop_ro("data", [](uvms::Plant &p) -> uvms::Data & { return p.data; },
                   nb::rv_policy::reference_internal)
      .def("step", [](uvms::Plant &p, const In &tau_m, const In &tau_v, const In &tau_ext) {
        return p.step(vec(tau_m), vec(tau_v), vec(tau_ext)); }, "tau_m"_a, "tau_v"_a, "tau_ext"_a,
           "Advance by dt with the joint torques tau_m (n), the vehicle wrench tau_v and the "
           "external wrench tau_ext (6 each) held; False on non-finite or missized input (state "
           "kept) or non-finite dynamics.")
      .def("reset", &uvms::Plant::reset, "Forget the accelerations after the state was set.");

  bind_control(m);
  bind_sim(m);
}
