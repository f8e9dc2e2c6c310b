// The compiled core of uvmsd: the per-tick numerics of the UVMS model (paper Eqs. 25, 36-47,
// 53; docs/conventions.md) and the plant's integrator on Pinocchio's C++ API.
//
// This header carries only Eigen: Pinocchio's types sit behind `Rigid` / `RigidData` (defined
// in model.cpp), so the bindings compile without Pinocchio's templates.
//
// Contract of every entry point: no heap allocation and no exception after construction;
// non-finite input (or a result that is not finite) gives `ok = false` with the outputs set to
// NaN, so a caller's finite check trips, never an exception.
#pragma once

#include <Eigen/Core>
#include <memory>
#include <vector>

namespace uvms {

using RowMatrix = Eigen::Matrix<double, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor>;
using Vector = Eigen::VectorXd;
using Matrix3 = Eigen::Matrix<double, 3, 3, Eigen::RowMajor>;
using Matrix4 = Eigen::Matrix<double, 4, 4, Eigen::RowMajor>;
using Matrix6 = Eigen::Matrix<double, 6, 6>;
using Vector6 = Eigen::Matrix<double, 6, 1>;
using Inertia13 = Eigen::Matrix<double, 13, 1>;
using VectorRef = Eigen::Ref<const Vector>;
using VectorOut = Eigen::Ref<Vector>;

struct Rigid;      // the rigid and the buoyancy Pinocchio models (model.cpp)
struct RigidData;  // their working data

// A body with hydrodynamics: its centre-of-buoyancy (CB) frame, fixed on a joint.
struct HydroBody {
  int joint;          // Pinocchio joint index (1 = the vehicle's free-flyer)
  Matrix4 placement;  // the CB frame in the joint frame
  Matrix6 added_mass; // M_A at the CB, body axes (symmetric PSD)
  Vector6 linear_damping;
  Vector6 quadratic_damping;
  Matrix6 twist;      // the joint frame's twist -> the CB frame's (set by Model)
};

// The immutable model: a chain, the vehicle's free-flyer then n revolute-z joints.
struct Model {
  // placements (n+1, 4x4): each joint in its parent; rigid and buoyancy inertias (n+1, 13):
  // [mass, centre (3), inertia about the centre (3x3, row-major)], in the joint frame.
  Model(double gravity, const std::vector<Matrix4> &placements,
        const std::vector<Inertia13> &rigid_inertias,
        const std::vector<Inertia13> &buoyancy_inertias,
        int tool_joint, const Matrix4 &tool_placement, std::vector<HydroBody> bodies,
        const Eigen::Vector3d &current);
  ~Model();

  int n, nv, nq;
  std::unique_ptr<Rigid> rigid;
  int tool_joint;
  Matrix4 tool_placement;
  std::vector<HydroBody> bodies;
  Eigen::Vector3d current;  // inertial NED, m/s
  bool has_current;
};

// Working memory of one thread; its arrays are the results (exposed to Python as views).
struct Data {
  explicit Data(const Model &model);
  ~Data();

  RowMatrix Mh;        // [M | h] (nv x (nv+1)): Eq. 25's M (symmetric) and h = C mu + D mu + g
  Vector g;            // g (nv): weight and buoyancy
  RowMatrix J_e;       // 6 x nv: mu -> [inertial tool-point velocity; inertial angular velocity]
  Vector Jdot_mu_e;    // 6: J_e_dot mu, the tool's classical acceleration at mu_dot = 0
  Vector p_e;          // 3: tool point, NED
  Matrix3 R_e;         // NED <- tool
  Vector p_B;          // 3: body origin, NED
  Matrix3 R_B;         // NED <- body
  RowMatrix M11_inv;   // 6 x (n+1): M11^-1 [M12 | h1]
  RowMatrix star;      // n x (n+1): [M* | h*] (Eq. 53, passive vehicle)
  RowMatrix J_hydro;   // 6N x nv: LOCAL Jacobians of the N CB frames (hydro_jacobians only)
  RowMatrix W_hydro;   // N x 6: the hydrodynamic reaction wrench of each body at mu_dot = 0
  Vector mu_c;         // nv: the water's generalized velocity [R_B^T v_c; 0; 0]
  Vector q;            // nq: the configuration of the last evaluation
  bool ok = false;        // the last evaluation had finite inputs and results
  bool factored = false;  // the factorization of M + diag(0, K) is current

  std::unique_ptr<RigidData> rigid;
  Eigen::Matrix<double, 6, Eigen::Dynamic> work6;  // 6 x nv scratch
  Vector work;                                     // nv scratch
};

// Eqs. 25, 36-47 (M, h, g), the tool kinematics (Eq. 8) and Eq. 53 into `data`.
bool evaluate(const Model &model, Data &data, const VectorRef &q, const VectorRef &mu);
// Only M, h and g (what a simulator needs): no tool terms, no Eq. 53.
bool dynamics(const Model &model, Data &data, const VectorRef &q, const VectorRef &mu);
// The CB frames' LOCAL Jacobians at the last evaluation into J_hydro (not needed per tick).
void hydro_jacobians(const Model &model, Data &data);
// Factor M + diag(0, K) of the last evaluation (K of size n, or size 0 for none).
bool factorize(const Model &model, Data &data, const VectorRef &K);
// out = (M + diag(0, K))^-1 rhs with the last factorization.
bool solve(const Model &model, Data &data, const VectorRef &rhs, VectorOut out);
// out = mu_dot = (M + diag(0, K))^-1 (tau - h) (Eq. 25 solved); leaves the factorization.
bool forward_dynamics(const Model &model, Data &data, const VectorRef &q, const VectorRef &mu,
                      const VectorRef &tau, const VectorRef &K, VectorOut out);
// q_out = q (+) v: exp on SE(3) x R^n (Pinocchio's integrate).
void integrate(const Model &model, const VectorRef &q, const VectorRef &v, VectorOut q_out);

// The plant's state and its velocity-Verlet integrator on the manifold (sim/plant.py).
struct Plant {
  Plant(const Model &model, double dt, const Vector &viscous, const Vector &coulomb,
        double smoothing_velocity, bool friction);

  // Advance by dt with the joint torques tau_m (n), the vehicle wrench tau_v and an external
  // wrench tau_ext (6 each, body axes) held over the step.
  bool step(const VectorRef &tau_m, const VectorRef &tau_v, const VectorRef &tau_ext);
  // The same with tau = [tau_v + tau_ext; tau_m] (nv).
  bool step(const VectorRef &tau);
  void reset();  // forget the accelerations (after the state was set)

  const Model &model;
  Data data;
  double dt;
  Vector q, mu;  // the state
  Vector a, a_prev, a_tau, f, K, work, mu_half, q_next, tanh_, tau_in;
  Vector viscous, coulomb;
  double smoothing_velocity;
  bool friction;
  bool started = false;

 private:
  // the generalized force with joint friction at `mu_at` into f, its implicit diagonal into K
  void forces(const VectorRef &mu_at, const VectorRef &tau);
};

}  // namespace uvms
