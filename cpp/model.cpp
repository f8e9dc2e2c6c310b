// The whole-system dynamics M(q) mu_dot + h(eta, q, mu) = tau (paper Eqs. 25, 36-47, 53) on
// Pinocchio, with hydrodynamics on every body (docs/conventions.md).
//
// Per body k with a 6x6 added mass M_A and damping at its centre of buoyancy (CB), J_k the LOCAL
// Jacobian of the CB frame (v_k = J_k mu, body axes) and v_r = v_k - u_k the twist relative to
// the water, u_k = [R_k^T v_c; 0] the uniform current seen by body k:
//
//   M = M_RB(q) + sum_k J_k^T M_A,k J_k
//   h = C_RB mu + g_RB + g_buoyancy
//       + sum_k J_k^T (M_A,k a_r,k + crf(v_r,k) M_A,k v_r,k + (D_lin + D_quad o |v_r,k|) o v_r,k)
//
// with a_r,k = J_dot_k mu + crm(v_k) u_k the acceleration relative to the water at mu_dot = 0
// (d/dt u_k = -omega_k x u_k). Buoyancy is the generalized gravity of a second model of the same
// tree whose bodies carry mass -rho V at their CBs (Eq. 39).
#include "core.hpp"

#include <limits>

#include <Eigen/Cholesky>

#include "pinocchio/multibody.hpp"
#include "pinocchio/algorithm/cholesky.hpp"
#include "pinocchio/algorithm/compute-all-terms.hpp"
#include "pinocchio/algorithm/frames.hpp"
#include "pinocchio/algorithm/rnea.hpp"

namespace uvms {

namespace pin = pinocchio;

struct Rigid {
  pin::Model rigid;
  pin::Model buoyancy;
  std::vector<pin::SE3> cb;  // the CB placement of each hydrodynamic body
  std::vector<Matrix6> added;  // per joint: sum of X_k^T M_A,k X_k of its bodies (joint frame)
  pin::SE3 tool;
};

struct RigidData {
  explicit RigidData(const Rigid &r)
      : rigid(r.rigid),
        buoyancy(r.buoyancy),
        composite(r.added.size(), Matrix6::Zero()),
        forces(r.added.size(), pin::Force::Zero()) {}
  pin::Data rigid;
  pin::Data buoyancy;
  std::vector<Matrix6> composite;  // per joint: the composite added mass of its subtree
  std::vector<pin::Force> forces;  // per joint: the hydrodynamic wrenches of its subtree
};

namespace {

constexpr double kNaN = std::numeric_limits<double>::quiet_NaN();

pin::SE3 se3(const Matrix4 &T) {
  return pin::SE3(Eigen::Matrix3d(T.topLeftCorner<3, 3>()), Eigen::Vector3d(T.topRightCorner<3, 1>()));
}

pin::Inertia inertia(const Inertia13 &x) {
  Eigen::Matrix3d I = Eigen::Map<const Matrix3>(x.data() + 4);
  return pin::Inertia(x[0], x.segment<3>(1), I);
}

pin::Model tree(double gravity, const std::vector<Matrix4> &placements,
                const std::vector<Inertia13> &inertias) {
  pin::Model model;
  model.gravity = pin::Motion(Eigen::Vector3d(0.0, 0.0, gravity), Eigen::Vector3d::Zero());
  pin::JointIndex parent = 0;
  for (std::size_t i = 0; i < placements.size(); ++i) {
    const std::string name = "joint" + std::to_string(i + 1);
    if (i == 0)
      parent = model.addJoint(parent, pin::JointModelFreeFlyer(), se3(placements[i]), name);
    else
      parent = model.addJoint(parent, pin::JointModelRZ(), se3(placements[i]), name);
    // one body per joint: set the inertia (appendBodyToJoint's merge divides by the total
    // mass and so breaks the negative buoyancy masses)
    model.inertias[parent] = inertia(inertias[i]);
  }
  return model;
}

// Kirchhoff / Newton-Euler velocity term crf(v) f = [w x f_lin; w x f_ang + v_lin x f_lin].
Vector6 crf(const Vector6 &v, const Vector6 &f) {
  Vector6 out;
  out.head<3>() = v.tail<3>().cross(f.head<3>());
  out.tail<3>() = v.tail<3>().cross(f.tail<3>()) + v.head<3>().cross(f.head<3>());
  return out;
}

void fill_nan(Data &d) {
  d.Mh.setConstant(kNaN);
  d.g.setConstant(kNaN);
  d.J_e.setConstant(kNaN);
  d.Jdot_mu_e.setConstant(kNaN);
  d.p_e.setConstant(kNaN);
  d.R_e.setConstant(kNaN);
  d.p_B.setConstant(kNaN);
  d.R_B.setConstant(kNaN);
  d.M11_inv.setConstant(kNaN);
  d.star.setConstant(kNaN);
  d.J_hydro.setConstant(kNaN);
  d.W_hydro.setConstant(kNaN);
  d.mu_c.setConstant(kNaN);
  d.ok = false;
  d.factored = false;
}

// M += sum_k J_k^T M_A,k J_k by the composite-inertia recursion (Featherstone's CRBA with the
// general symmetric 6x6 added masses, summed per joint frame at construction): C_i = A_i +
// X^T C_{i+1} X (X the motion transform from frame i to frame i+1), M[l, i] = S_l^T X_{i<-l}^T
// C_i S_i on the upper triangle. O(n) 6x6 products instead of one (6+n)^2 product per body.
void added_mass_matrix(const Model &model, Data &d) {
  const pin::Model &rigid = model.rigid->rigid;
  const pin::Data &pd = d.rigid->rigid;
  auto M = d.Mh.leftCols(model.nv);
  const int nj = rigid.njoints;  // the universe, the free-flyer, n revolute-z joints
  auto &C = d.rigid->composite;
  for (int i = nj - 1; i >= 1; --i) {
    C[i] = model.rigid->added[i];
    if (i + 1 < nj) {
      const Matrix6 X = pd.liMi[i + 1].toActionMatrixInverse();
      C[i].noalias() += X.transpose() * C[i + 1] * X;
    }
  }
  M.topLeftCorner<6, 6>() += C[1];  // S = I for the free-flyer (body axes)
  for (int i = nj - 1; i >= 2; --i) {
    const int c = rigid.idx_vs[i];
    pin::Force F(Vector6(C[i].col(5)));  // C_i S_i, S = rotation about z
    M(c, c) += F.angular()[2];
    for (int l = i; l >= 2; --l) {  // the same force in the parent's frame, read there
      F = pd.liMi[l].act(F);
      if (l - 1 >= 2)
        M(rigid.idx_vs[l - 1], c) += F.angular()[2];
      else
        M.block<6, 1>(0, c) += F.toVector();
    }
  }
}

// M, h and g (Eq. 25); leaves the rigid data's kinematics (oMi, v, a, J).
void assemble(const Model &model, Data &d, const VectorRef &q, const VectorRef &mu) {
  const pin::Model &rigid = model.rigid->rigid;
  pin::Data &pd = d.rigid->rigid;
  const int nv = model.nv;
  d.q = q;
  // one pass: forward kinematics (oMi), world joint Jacobians, the upper triangle of M_RB,
  // C_RB mu + g_RB (nle), g_RB, and per joint the twist v[i] and the acceleration a[i] at
  // mu_dot = 0 (the bias J_dot mu of the joint frame)
  pin::computeAllTerms(rigid, pd, q, mu);
  d.g = pd.g;
  d.g += pin::computeGeneralizedGravity(model.rigid->buoyancy, d.rigid->buoyancy, q);

  auto M = d.Mh.leftCols(nv);
  auto h = d.Mh.col(nv);
  M = pd.M;
  h = pd.nle + (d.g - pd.g);  // + g_buoyancy

  const pin::SE3 &oMb = pd.oMi[1];
  d.R_B = oMb.rotation();
  d.p_B = oMb.translation();
  d.mu_c.setZero();
  if (model.has_current) d.mu_c.head<3>() = oMb.rotation().transpose() * model.current;

  // each body's wrench, moved to its joint's frame, then h += J_k^T w_k for all bodies at once
  // by the backward pass of Newton-Euler: F_parent += liMi F_i, h_i = S_i^T F_i
  auto &F = d.rigid->forces;
  for (auto &f : F) f.setZero();
  for (std::size_t k = 0; k < model.bodies.size(); ++k) {
    const HydroBody &b = model.bodies[k];
    const pin::SE3 &X = model.rigid->cb[k];
    // the CB frame's twist and its bias acceleration J_dot mu
    const Vector6 v = X.actInv(pd.v[b.joint]).toVector();
    const Vector6 a = X.actInv(pd.a[b.joint]).toVector();
    Vector6 u = Vector6::Zero();
    if (model.has_current)
      u.head<3>() = (pd.oMi[b.joint].rotation() * X.rotation()).transpose() *
                    model.current;
    const Vector6 v_r = v - u;
    Vector6 a_r = a;
    a_r.head<3>() += v.tail<3>().cross(u.head<3>());  // + crm(v) u
    const Vector6 p = b.added_mass * v_r;
    const Vector6 w = b.added_mass * a_r + crf(v_r, p) +
                      (b.linear_damping + b.quadratic_damping.cwiseProduct(v_r.cwiseAbs()))
                          .cwiseProduct(v_r);
    d.W_hydro.row(k) = w.transpose();
    F[b.joint] += X.act(pin::Force(w));
  }
  for (int i = rigid.njoints - 1; i >= 2; --i) {  // revolute-z: S = e_6
    h[rigid.idx_vs[i]] += F[i].angular()[2];
    F[i - 1] += pd.liMi[i].act(F[i]);
  }
  h.head<6>() += F[1].toVector();  // the free-flyer: S = I (body axes)
  added_mass_matrix(model, d);
  // mirror the upper triangle last: exactly symmetric
  M.triangularView<Eigen::StrictlyLower>() = M.transpose();
  d.factored = false;
}

}  // namespace

// The LOCAL Jacobians of the CB frames at the last evaluation (only the named terms read them).
void hydro_jacobians(const Model &model, Data &d) {
  if (!d.ok) {  // the last evaluation failed: its kinematics are not of its state
    d.J_hydro.setConstant(kNaN);
    return;
  }
  const pin::Model &rigid = model.rigid->rigid;
  pin::Data &pd = d.rigid->rigid;
  for (std::size_t k = 0; k < model.bodies.size(); ++k) {
    d.work6.setZero();
    pin::getFrameJacobian(rigid, pd, model.bodies[k].joint, model.rigid->cb[k], pin::LOCAL,
                          d.work6);
    d.J_hydro.middleRows<6>(6 * k) = d.work6;
  }
}

namespace {

// Tool point, orientation, J_e (LOCAL_WORLD_ALIGNED) and J_e_dot mu (classical acceleration).
void tool(const Model &model, Data &d) {
  const pin::Model &rigid = model.rigid->rigid;
  pin::Data &pd = d.rigid->rigid;
  const pin::SE3 &X = model.rigid->tool;
  const int j = model.tool_joint;
  const pin::SE3 oMe = pd.oMi[j] * X;
  d.p_e = oMe.translation();
  d.R_e = oMe.rotation();
  d.work6.setZero();
  pin::getFrameJacobian(rigid, pd, j, X, pin::LOCAL_WORLD_ALIGNED, d.work6);
  d.J_e = d.work6;
  const pin::Motion v = X.actInv(pd.v[j]);
  const pin::Motion a = X.actInv(pd.a[j]);
  d.Jdot_mu_e.head<3>() = oMe.rotation() * (a.linear() + v.angular().cross(v.linear()));
  d.Jdot_mu_e.tail<3>() = oMe.rotation() * a.angular();
}

// M* = M22 - M12^T M11^-1 M12, h* = h2 - M12^T M11^-1 h1 (Eq. 53, K_v = 0). False if M11 is
// not positive definite.
bool partition(const Model &model, Data &d) {
  const int n = model.n;
  Eigen::LLT<Matrix6> llt(d.Mh.topLeftCorner<6, 6>());
  if (llt.info() != Eigen::Success) return false;
  const Matrix6 M11_inv = llt.solve(Matrix6::Identity());
  d.M11_inv.noalias() = M11_inv.lazyProduct(d.Mh.block(0, 6, 6, n + 1));  // M11^-1 [M12 | h1]
  d.star = d.Mh.block(6, 6, n, n + 1);
  d.star.noalias() -= d.Mh.block(0, 6, 6, n).transpose().lazyProduct(d.M11_inv);
  return true;
}

bool finite_state(const Model &model, const VectorRef &q, const VectorRef &mu) {
  return q.size() == model.nq && mu.size() == model.nv && q.allFinite() && mu.allFinite();
}

}  // namespace

Model::Model(double gravity, const std::vector<Matrix4> &placements,
             const std::vector<Inertia13> &rigid_inertias,
             const std::vector<Inertia13> &buoyancy_inertias, int tool_joint_,
             const Matrix4 &tool_placement_, std::vector<HydroBody> bodies_,
             const Eigen::Vector3d &current_)
    : n(int(placements.size()) - 1),
      nv(int(placements.size()) + 5),
      nq(int(placements.size()) + 6),
      rigid(new Rigid{tree(gravity, placements, rigid_inertias),
                      tree(gravity, placements, buoyancy_inertias), {}, {}, se3(tool_placement_)}),
      tool_joint(tool_joint_),
      tool_placement(tool_placement_),
      bodies(std::move(bodies_)),
      current(current_),
      has_current(!current_.isZero(0.0)) {
  rigid->added.assign(rigid->rigid.njoints, Matrix6::Zero());
  for (HydroBody &b : bodies) {
    const pin::SE3 X = se3(b.placement);
    rigid->cb.push_back(X);
    b.twist = X.toActionMatrixInverse();  // joint-frame twist -> CB-frame twist
    rigid->added[b.joint] += b.twist.transpose() * b.added_mass * b.twist;
  }
}

Model::~Model() = default;

Data::Data(const Model &model)
    : Mh(RowMatrix::Zero(model.nv, model.nv + 1)),
      g(Vector::Zero(model.nv)),
      J_e(RowMatrix::Zero(6, model.nv)),
      Jdot_mu_e(Vector::Zero(6)),
      p_e(Vector::Zero(3)),
      R_e(Matrix3::Identity()),
      p_B(Vector::Zero(3)),
      R_B(Matrix3::Identity()),
      M11_inv(RowMatrix::Zero(6, model.n + 1)),
      star(RowMatrix::Zero(model.n, model.n + 1)),
      J_hydro(RowMatrix::Zero(6 * model.bodies.size(), model.nv)),
      W_hydro(RowMatrix::Zero(model.bodies.size(), 6)),
      mu_c(Vector::Zero(model.nv)),
      q(Vector::Zero(model.nq)),
      rigid(new RigidData(*model.rigid)),
      work6(Eigen::Matrix<double, 6, Eigen::Dynamic>::Zero(6, model.nv)),
      work(Vector::Zero(model.nv)) {
  q[6] = 1.0;
}

Data::~Data() = default;

bool dynamics(const Model &model, Data &d, const VectorRef &q, const VectorRef &mu) {
  if (!finite_state(model, q, mu)) {
    fill_nan(d);
    return false;
  }
  assemble(model, d, q, mu);
  d.ok = d.Mh.allFinite() && d.g.allFinite();
  if (!d.ok) fill_nan(d);
  return d.ok;
}

bool evaluate(const Model &model, Data &d, const VectorRef &q, const VectorRef &mu) {
  if (!dynamics(model, d, q, mu)) return false;
  tool(model, d);
  d.ok = partition(model, d) && d.J_e.allFinite() && d.Jdot_mu_e.allFinite() &&
         d.star.allFinite();
  if (!d.ok) fill_nan(d);
  return d.ok;
}

bool factorize(const Model &model, Data &d, const VectorRef &K) {
  pin::Data &pd = d.rigid->rigid;
  if (!d.ok || (K.size() != 0 && (K.size() != model.n || !K.allFinite()))) {
    d.factored = false;
    return false;
  }
  pd.M = d.Mh.leftCols(model.nv);
  if (K.size() != 0) pd.M.diagonal().tail(model.n) += K;
  pin::cholesky::decompose(model.rigid->rigid, pd);
  d.factored = pd.D.allFinite() && (pd.D.array() > 0.0).all();
  return d.factored;
}

bool solve(const Model &model, Data &d, const VectorRef &rhs, VectorOut out) {
  if (!d.factored || rhs.size() != model.nv || out.size() != model.nv || !rhs.allFinite()) {
    out.setConstant(kNaN);
    return false;
  }
  out = rhs;
  pin::cholesky::solve(model.rigid->rigid, d.rigid->rigid, out);
  return true;
}

bool forward_dynamics(const Model &model, Data &d, const VectorRef &q, const VectorRef &mu,
                      const VectorRef &tau, const VectorRef &K, VectorOut out) {
  if (tau.size() != model.nv || !tau.allFinite() || !dynamics(model, d, q, mu) ||
      !factorize(model, d, K)) {
    out.setConstant(kNaN);
    return false;
  }
  d.work = tau - d.Mh.col(model.nv);
  return solve(model, d, d.work, out);
}

void integrate(const Model &model, const VectorRef &q, const VectorRef &v, VectorOut q_out) {
  pin::integrate(model.rigid->rigid, q, v, q_out);
}

}  // namespace uvms
