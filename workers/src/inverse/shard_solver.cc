#include "physeme/inverse/shard_solver.h"

#include <ceres/ceres.h>
#include <ceres/normal_prior.h>

#include <Eigen/Cholesky>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <limits>
#include <stdexcept>

namespace physeme::inverse {
namespace {

using Clock = std::chrono::steady_clock;

double Since(Clock::time_point t0) {
  return std::chrono::duration<double>(Clock::now() - t0).count();
}

}  // namespace

solve::NewtonOptions InverseOptions::DefaultNewton() {
  solve::NewtonOptions o;
  // Equilibria only need to be as exact as the markers they are read at
  // (their noise is ~0.5 mm): ‖f_F‖₂ ≤ 0.25 N (over all free dofs) moves the
  // markers by 0.007 mm RMS from the tight equilibrium at the same (a, θ)
  // (generated face, 29.8k tets, 60 frames of physeme-bench-invert,
  // equilibrium_marker_rms_mm: 0.0034 mm at 0.1 N, 0.0071 at 0.25 N, 0.015 at
  // 0.5 N; marker RMS 1.130 mm and activation RMS error 0.147–0.148 at all
  // three). Trial points start 0.3–2.5 N out of balance and one Newton step
  // brings most to ~0.1 N, so 0.1 N asked for a second iteration about half
  // the time: 2.37 against 1.65 Newton iterations per warm frame (120
  // frames), a median frame of 0.166 against 0.115 s. 0.5 N saved little
  // more (1.54). A warm frame's start point costs one force evaluation. The
  // relative 1e-4 keeps cold starts (~10³ N start residuals) as tight as
  // before. A resumed shard then repeats a continuous one to ~1e-4 in the
  // activations instead of 1e-6 (see ResumesFromAnyCommittedState).
  o.absolute_tolerance = 0.25;
  o.relative_tolerance = 1e-4;
  o.linear_solver = solve::LinearSolverType::kPcgWithPreviousFactor;
  // The inverse never reads Sensitivities::indefinite_tets: skip its
  // per-tet projected kernel evaluation (dx/dq are unchanged).
  o.count_indefinite_tets = false;
  // Trial points are close to the last accepted iterate, whose exact
  // factorization the sensitivity solve leaves cached: chord steps reach
  // equilibrium there without assembling K.
  o.chord_contraction = 0.5;
  // CG beyond ~30 iterations costs more than the factorization it avoids
  // (~95k tets: one iteration 0.015–0.03 s, one factorization 0.4 s), and
  // the fresh factor preconditions the next systems better: on the 95.5k
  // generated face (60 frames, physeme-bench-invert) 30 gave 2.56 Newton
  // iterations and 0.44 factorizations per warm frame, against 3.97 and 1.19
  // with 60 (20: 2.68 and 0.53; 12: more factorizations again). ~30k trial
  // points need 2–8 iterations and never reach either cap.
  o.pcg_max_iterations = 30;
  return o;
}

bool InverseOptions::IsValid(std::string* why) const {
  auto fail = [&](const std::string& m) {
    if (why) *why = m;
    return false;
  };
  auto nonneg = [](double v) { return std::isfinite(v) && v >= 0.0; };
  for (size_t i = 0; i < marker_weights.size(); ++i)
    if (!nonneg(marker_weights[i]))
      return fail("marker_weights[" + std::to_string(i) + "] must be finite and ≥ 0");
  if (!nonneg(temporal_activation_weight)) return fail("temporal_activation_weight must be finite and ≥ 0");
  if (!nonneg(temporal_jaw_weight)) return fail("temporal_jaw_weight must be finite and ≥ 0");
  if (!nonneg(small_activation_weight)) return fail("small_activation_weight must be finite and ≥ 0");
  if (!nonneg(jaw_prior_weight)) return fail("jaw_prior_weight must be finite and ≥ 0");
  if (!(std::isfinite(jaw_lever_mm) && jaw_lever_mm > 0.0)) return fail("jaw_lever_mm must be > 0");
  if (min_visible_markers < 1) return fail("min_visible_markers must be ≥ 1");
  if (!(max_marker_rms_mm > 0.0)) return fail("max_marker_rms_mm must be > 0 (or +inf)");
  if (max_lm_iterations < 1) return fail("max_lm_iterations must be ≥ 1");
  if (max_jacobian_age_frames < 1) return fail("max_jacobian_age_frames must be ≥ 1");
  if (refresh_after_lm_iterations < 1) return fail("refresh_after_lm_iterations must be ≥ 1");
  if (!nonneg(function_tolerance) || !nonneg(gradient_tolerance) || !nonneg(parameter_tolerance) ||
      !nonneg(model_decrease_tolerance))
    return fail("LM tolerances must be finite and ≥ 0");
  if (!(std::isfinite(initial_trust_region_radius) && initial_trust_region_radius > 0.0))
    return fail("initial_trust_region_radius must be > 0");
  if (!(frame_trust_region_radius > 0.0)) return fail("frame_trust_region_radius must be > 0");
  std::string sub;
  if (!newton.IsValid(&sub)) return fail("newton: " + sub);
  if (!head_pose.IsValid(&sub)) return fail("head_pose: " + sub);
  return true;
}

const char* FrameStatusName(FrameStatus status) {
  switch (status) {
    case FrameStatus::kConverged: return "converged";
    case FrameStatus::kNotConverged: return "not_converged";
    case FrameStatus::kFailedEquilibrium: return "failed_equilibrium";
    case FrameStatus::kInsufficientMarkers: return "insufficient_markers";
    case FrameStatus::kInvalidInput: return "invalid_input";
  }
  return "unknown";
}

// ---------------------------------------------------------------------------
// The equilibrium shared by the residual blocks of one frame's problem.

struct ShardSolver::Impl {
  Impl(const FaceModel& model, std::unique_ptr<Equilibrium> equilibrium)
      : model(model), solver(std::move(equilibrium)) {}
  const FaceModel& model;
  std::unique_ptr<Equilibrium> solver;
  // dx/dq (#nodes·3 × (#muscles + 3)) kept for kOncePerFrame/kReuseAcrossFrames;
  // empty = compute at the next Jacobian evaluation.
  Eigen::MatrixXd dx_dq;
  // dx_dq corrected along the steps solved since (secant_updates): what
  // trial equilibria are predicted with; empty = predict with dx_dq (no
  // secant since it was computed). LM's model keeps dx_dq itself.
  Eigen::MatrixXd dx_dq_predict;
  int dx_dq_age = 0;  // Frames since it was computed.
  bool refresh = true;
  // LM trust-region radius to start the next round or frame with (0 = the
  // options' initial radius).
  double radius = 0.0;
};

namespace {

// Solves x*(q) once per new evaluation point, and dx/dq once per Jacobian
// evaluation; the data cost reads the results.
class FrameEvaluation final : public ceres::EvaluationCallback {
 public:
  // `dx_dq` caches the sensitivities between Jacobian evaluations (and
  // frames); kExact ignores it.
  FrameEvaluation(const FaceModel& model, Equilibrium* solver, JacobianPolicy policy,
                  bool predict, Eigen::MatrixXd* dx_dq, Eigen::MatrixXd* dx_dq_predict,
                  double* a, double* theta,
                  const mesh::NodeMatrix& x_start)
      : model_(model), solver_(solver), policy_(policy), predict_(predict), dx_dq_(dx_dq),
        dx_dq_predict_(dx_dq_predict), a_(a),
        theta_(theta), x_center_(x_start) {
    n_ = model.num_muscles();
    center_a_ = Eigen::Map<const Eigen::VectorXd>(a, n_);
    center_theta_ = Eigen::Map<const Eigen::Vector3d>(theta);
  }

  void PrepareForEvaluation(bool evaluate_jacobians, bool new_evaluation_point) override {
    if (new_evaluation_point || !solved_) SolveAt(a_, theta_);
    if (evaluate_jacobians && ok_ && !jacobian_ready_) ComputeJacobian();
  }

  // Whether (a, θ) is the point solved last; if not, solves it (a safety net:
  // Ceres normally announces every point through PrepareForEvaluation).
  void EnsureAt(const double* a, const double* theta, bool jacobian) {
    bool same = solved_;
    for (int i = 0; same && i < n_; ++i) same = a[i] == point_a_(i);
    for (int k = 0; same && k < 3; ++k) same = theta[k] == point_theta_(k);
    if (!same) SolveAt(a, theta);
    if (jacobian && ok_ && !jacobian_ready_) ComputeJacobian();
  }

  bool ok() const { return ok_; }
  const markers::MarkerMatrix& positions() const { return positions_; }
  const Eigen::MatrixXd& jacobian() const { return jacobian_; }  // #markers·3 × (n + 3).
  const mesh::NodeMatrix& x_center() const { return x_center_; }
  const Eigen::VectorXd& center_a() const { return center_a_; }
  const Eigen::Vector3d& center_theta() const { return center_theta_; }
  bool have_center() const { return have_center_; }
  // The equilibrium of the last solved point, if that point is (a, θ).
  const mesh::NodeMatrix* SolvedAt(const Eigen::VectorXd& a, const Eigen::Vector3d& theta) const {
    if (solved_ && ok_ && a == point_a_ && theta == point_theta_) return &x_;
    if (have_center_ && a == center_a_ && theta == center_theta_) return &x_center_;
    return nullptr;
  }
  bool first_ok() const { return first_ok_; }

  int newton_iterations = 0;
  int equilibrium_solves = 0;
  int sensitivity_solves = 0;
  int factorizations = 0;
  bool approximate = false;
  double equilibrium_seconds = 0.0;
  double sensitivity_seconds = 0.0;

 private:
  void SolveAt(const double* a, const double* theta) {
    point_a_ = Eigen::Map<const Eigen::VectorXd>(a, n_);
    point_theta_ = Eigen::Map<const Eigen::Vector3d>(theta);
    if (have_center_ && point_a_ == center_a_ && point_theta_ == center_theta_) {
      // Back at the last accepted iterate (after a rejected trial, or a new
      // Ceres solve of the same frame): its equilibrium, markers and
      // Jacobian are at hand.
      x_ = x_center_;
      positions_ = center_positions_;
      jacobian_ = center_jacobian_;
      ok_ = solved_ = jacobian_ready_ = true;
      return;
    }
    x_ = x_center_;
    Eigen::VectorXd dq(n_ + 3);
    dq << point_a_ - center_a_, point_theta_ - center_theta_;
    const bool predicted =
        predict_ && dx_dq_->rows() == x_.size() && dq.cwiseAbs().maxCoeff() > 0.0;
    if (predicted) {
      // First-order prediction x_c + (dx/dq) Δq: Newton starts at a residual
      // of second order in Δq instead of first.
      const Eigen::VectorXd dx =
          (dx_dq_predict_->size() ? *dx_dq_predict_ : *dx_dq_) * dq;
      x_ += Eigen::Map<const mesh::NodeMatrix>(dx.data(), x_.rows(), 3);
      x_predicted_ = x_;
    }
    const auto t0 = Clock::now();
    const solve::NewtonSummary s = solver_->Solve(point_a_, point_theta_, &x_);
    equilibrium_seconds += Since(t0);
    if (predicted && secant_metric_.size() == n_ + 3 &&
        s.status == solve::NewtonStatus::kConverged)
      SecantUpdate(dq);

    ++equilibrium_solves;
    newton_iterations += s.iterations;
    factorizations += s.factorizations;
    ok_ = s.status == solve::NewtonStatus::kConverged;
    if (!solved_) first_ok_ = ok_;
    solved_ = true;
    jacobian_ready_ = false;
    if (ok_) {
      positions_ = model_.markers().Positions(x_);
      ok_ = positions_.allFinite();
    }
  }

  void ComputeJacobian() {
    if (policy_ == JacobianPolicy::kExact || dx_dq_->size() == 0) {
      const auto t0 = Clock::now();
      const solve::Sensitivities s = solver_->ComputeSensitivities(x_, point_a_, point_theta_);
      sensitivity_seconds += Since(t0);
      ++sensitivity_solves;
      ++factorizations;
      if (!s.ok) {
        ok_ = false;
        return;
      }
      approximate = approximate || s.approximate;
      dx_dq_->resize(s.dx_da.rows(), n_ + 3);
      dx_dq_->leftCols(n_) = s.dx_da;
      dx_dq_->rightCols<3>() = s.dx_dtheta;
      dx_dq_predict_->resize(0, 0);  // Predict with the new dx/dq until the next secant.
    }
    jacobian_ = model_.markers().ChainRule(x_, *dx_dq_);
    jacobian_ready_ = true;
    // Jacobians are requested at accepted iterates: warm-start from here on.
    x_center_ = x_;
    center_positions_ = positions_;
    center_jacobian_ = jacobian_;
    center_a_ = point_a_;
    center_theta_ = point_theta_;
    have_center_ = true;
  }

  // Broyden's update (BroydenUpdate) of the prediction copy of dx/dq along
  // this step, made on first use from dx/dq: the prediction from the centre
  // becomes exact at this point and stays for steps M-orthogonal to it.
  // Consecutive frames of speech move q in similar directions, so the next
  // predictions inherit the correction for both the age of the
  // sensitivities and the curvature of x*(q). LM's model keeps dx/dq.
  void SecantUpdate(const Eigen::VectorXd& dq) {
    if (dx_dq_predict_->size() == 0) *dx_dq_predict_ = *dx_dq_;
    const Eigen::Map<const Eigen::VectorXd> solved(x_.data(), x_.size());
    const Eigen::Map<const Eigen::VectorXd> predicted(x_predicted_.data(), x_predicted_.size());
    BroydenUpdate(dq, solved - predicted, secant_metric_, dx_dq_predict_);
  }

 public:
  // Enables SecantUpdate after every converged predicted solve, with the
  // diagonal metric M on q (#muscles + 3 entries); empty = off.
  void set_secant_metric(Eigen::VectorXd metric) { secant_metric_ = std::move(metric); }

 private:
  Eigen::VectorXd secant_metric_;
  mesh::NodeMatrix x_predicted_;
  const FaceModel& model_;
  Equilibrium* solver_;
  JacobianPolicy policy_;
  bool predict_;
  Eigen::MatrixXd* dx_dq_;
  Eigen::MatrixXd* dx_dq_predict_;
  const double* a_;
  const double* theta_;
  int n_ = 0;
  mesh::NodeMatrix x_center_, x_;
  Eigen::VectorXd center_a_;
  Eigen::Vector3d center_theta_ = Eigen::Vector3d::Zero();
  bool have_center_ = false;
  Eigen::VectorXd point_a_;
  Eigen::Vector3d point_theta_ = Eigen::Vector3d::Zero();
  bool solved_ = false, ok_ = false, first_ok_ = false, jacobian_ready_ = false;
  markers::MarkerMatrix positions_, center_positions_;
  Eigen::MatrixXd jacobian_, center_jacobian_;
};

// r = 1000 wᵢ (mᵢ(x*(q)) − m̂ᵢ) over the visible fitted markers, mm.
class MarkerCost final : public ceres::CostFunction {
 public:
  MarkerCost(FrameEvaluation* evaluation, std::vector<int> markers, std::vector<double> weights,
             const markers::MarkerMatrix& targets, int num_muscles)
      : evaluation_(evaluation), markers_(std::move(markers)), weights_(std::move(weights)),
        targets_(targets) {
    set_num_residuals(3 * static_cast<int>(markers_.size()));
    mutable_parameter_block_sizes()->push_back(num_muscles);
    mutable_parameter_block_sizes()->push_back(3);
    n_ = num_muscles;
  }

  bool Evaluate(double const* const* parameters, double* residuals,
                double** jacobians) const override {
    const bool want_jacobian = jacobians != nullptr && (jacobians[0] || jacobians[1]);
    evaluation_->EnsureAt(parameters[0], parameters[1], want_jacobian);
    if (!evaluation_->ok()) return false;
    const markers::MarkerMatrix& m = evaluation_->positions();
    for (size_t r = 0; r < markers_.size(); ++r) {
      const int i = markers_[r];
      const double w = 1000.0 * weights_[r];
      for (int c = 0; c < 3; ++c) residuals[3 * r + c] = w * (m(i, c) - targets_(i, c));
    }
    if (!want_jacobian) return true;
    const Eigen::MatrixXd& j = evaluation_->jacobian();
    using RowMajor = Eigen::Matrix<double, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor>;
    const int rows = num_residuals();
    for (size_t r = 0; r < markers_.size(); ++r) {
      const int i = markers_[r];
      const double w = 1000.0 * weights_[r];
      if (jacobians[0])
        Eigen::Map<RowMajor>(jacobians[0], rows, n_).middleRows<3>(3 * r) =
            w * j.block(3 * i, 0, 3, n_);
      if (jacobians[1])
        Eigen::Map<RowMajor>(jacobians[1], rows, 3).middleRows<3>(3 * r) =
            w * j.block(3 * i, n_, 3, 3);
    }
    return true;
  }

 private:
  FrameEvaluation* evaluation_;
  std::vector<int> markers_;
  std::vector<double> weights_;
  markers::MarkerMatrix targets_;
  int n_ = 0;
};

void AddPrior(ceres::Problem* problem, std::vector<ceres::ResidualBlockId>* blocks, double* block,
              const Eigen::VectorXd& scale, const Eigen::VectorXd& center) {
  if (scale.isZero()) return;
  ceres::Matrix a = scale.asDiagonal();
  ceres::Vector b = center;
  blocks->push_back(problem->AddResidualBlock(new ceres::NormalPrior(a, b), nullptr, block));
}

// Holds the coordinates fixed[offset + i] of a parameter block constant.
void HoldFixed(ceres::Problem* problem, double* block, int size, int offset,
               const std::vector<bool>& fixed) {
  std::vector<int> held;
  for (int i = 0; i < size; ++i)
    if (fixed[offset + i]) held.push_back(i);
  if (held.empty()) return;
  if (static_cast<int>(held.size()) == size) {
    problem->SetParameterBlockConstant(block);
  } else {
    problem->SetManifold(block, new ceres::SubsetManifold(size, held));
  }
}

// The LM radius a round or frame starts with: the one the last round ended
// with, given room to grow (×2), at most the options' initial radius and at
// least 1 (LM is scale-invariant here: Ceres scales the Jacobian columns).
// Starting every frame at a Gauss-Newton-like radius (1e4) cost 2-4 rejected
// trial points (each an equilibrium solve) per frame where the problem needs
// damping.
double StartRadius(double carried, double initial) {
  if (!(carried > 0.0)) return initial;
  return std::clamp(2.0 * carried, std::min(1.0, initial), initial);
}

// Active-set rounds of one frame at most; the last round keeps its set.
constexpr int kMaxActiveSetRounds = 10;

// Ceres' LM ignores the bounds when it computes a step and clips the step
// afterwards; where coordinates sit on a bound with the cost pushing them
// outward (activations at 0, jaw slides at their limit), the clipped part of
// every step is predicted decrease that never comes, the step ratio stays
// small at any radius, and LM creeps (measured: 13-20 iterations for such
// frames instead of 2-3). This monitor runs after the start point and after
// every accepted step, when the Jacobian there is at hand, and
//  - computes the coordinates that the KKT conditions hold on their bounds
//    (on a bound, gradient pointing out of the box); if that set differs
//    from the one this round holds fixed, it ends the round (the caller
//    starts the next with that set, at the same point: no new solve);
//  - otherwise computes the Gauss-Newton decrease ½ g_Fᵀ (J_FᵀJ_F)⁻¹ g_F on
//    the free coordinates F and ends the frame as stationary when it is at
//    most `tolerance` × cost. That is Ceres' function tolerance, tested on
//    the model instead of on one more trial point, which would cost one
//    more equilibrium solve.
class ActiveSetMonitor final : public ceres::IterationCallback {
 public:
  enum class Outcome { kNone, kActiveSetChanged, kStationary };

  ActiveSetMonitor(const ceres::Problem* problem, std::vector<ceres::ResidualBlockId> blocks,
                   const double* a, const double* theta, int n, const Eigen::VectorXd& lower,
                   const Eigen::VectorXd& upper, std::vector<bool> fixed, bool may_change_set,
                   double tolerance)
      : problem_(problem), blocks_(std::move(blocks)), a_(a), theta_(theta), n_(n),
        lower_(lower), upper_(upper), fixed_(std::move(fixed)), wanted_(fixed_),
        may_change_set_(may_change_set), tolerance_(tolerance) {}

  ceres::CallbackReturnType operator()(const ceres::IterationSummary& s) override {
    if (s.iteration > 0 && !s.step_is_successful) return ceres::SOLVER_CONTINUE;
    Eigen::VectorXd r;
    Eigen::MatrixXd j;
    if (!Linearize(&r, &j)) return ceres::SOLVER_CONTINUE;
    const Eigen::VectorXd g = j.transpose() * r;
    const int size = n_ + 3;
    std::vector<int> free;
    for (int i = 0; i < size; ++i) {
      const double q = i < n_ ? a_[i] : theta_[i - n_];
      const double eps = 1e-12 * (upper_(i) - lower_(i));
      const bool at_lower = q <= lower_(i) + eps, at_upper = q >= upper_(i) - eps;
      wanted_[i] = (at_lower && g(i) >= 0.0) || (at_upper && g(i) <= 0.0);
      if (!wanted_[i]) free.push_back(i);
    }
    if (may_change_set_ && wanted_ != fixed_) {
      outcome_ = Outcome::kActiveSetChanged;
      return ceres::SOLVER_TERMINATE_SUCCESSFULLY;
    }
    double decrease = 0.0;
    if (!free.empty()) {
      Eigen::MatrixXd jf(j.rows(), free.size());
      Eigen::VectorXd gf(free.size());
      for (size_t k = 0; k < free.size(); ++k) {
        jf.col(k) = j.col(free[k]);
        gf(k) = g(free[k]);
      }
      const Eigen::MatrixXd h = jf.transpose() * jf;
      const Eigen::LDLT<Eigen::MatrixXd> ldlt(h);
      if (ldlt.info() != Eigen::Success) return ceres::SOLVER_CONTINUE;
      decrease = 0.5 * gf.dot(ldlt.solve(gf));
      if (!std::isfinite(decrease)) return ceres::SOLVER_CONTINUE;
    }
    if (decrease <= tolerance_ * s.cost) {
      outcome_ = Outcome::kStationary;
      return ceres::SOLVER_TERMINATE_SUCCESSFULLY;
    }
    return ceres::SOLVER_CONTINUE;
  }

  Outcome outcome() const { return outcome_; }
  // The coordinates the KKT conditions hold on their bounds at the last check.
  const std::vector<bool>& wanted() const { return wanted_; }

 private:
  // All residuals and their Jacobian w.r.t. the n + 3 coordinates (held ones
  // included) at the parameter blocks' values, from the cost functions
  // directly (the data block reads the equilibrium and Jacobian the
  // evaluation already holds for this point).
  bool Linearize(Eigen::VectorXd* r, Eigen::MatrixXd* j) const {
    using RowMajor = Eigen::Matrix<double, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor>;
    int rows = 0;
    for (ceres::ResidualBlockId id : blocks_)
      rows += problem_->GetCostFunctionForResidualBlock(id)->num_residuals();
    r->resize(rows);
    j->setZero(rows, n_ + 3);
    int row = 0;
    std::vector<double*> params;
    for (ceres::ResidualBlockId id : blocks_) {
      const ceres::CostFunction* cost = problem_->GetCostFunctionForResidualBlock(id);
      problem_->GetParameterBlocksForResidualBlock(id, &params);
      const int m = cost->num_residuals();
      std::vector<RowMajor> jac(params.size());
      std::vector<double*> jac_ptrs(params.size());
      for (size_t b = 0; b < params.size(); ++b) {
        jac[b].resize(m, cost->parameter_block_sizes()[b]);
        jac_ptrs[b] = jac[b].data();
      }
      if (!cost->Evaluate(params.data(), r->data() + row, jac_ptrs.data())) return false;
      for (size_t b = 0; b < params.size(); ++b) {
        const int offset = params[b] == a_ ? 0 : n_;
        j->block(row, offset, m, jac[b].cols()) = jac[b];
      }
      row += m;
    }
    return r->allFinite() && j->allFinite();
  }

  const ceres::Problem* problem_;
  std::vector<ceres::ResidualBlockId> blocks_;
  const double* a_;
  const double* theta_;
  int n_;
  Eigen::VectorXd lower_, upper_;
  std::vector<bool> fixed_, wanted_;
  bool may_change_set_;
  double tolerance_;
  Outcome outcome_ = Outcome::kNone;
};

}  // namespace

// ---------------------------------------------------------------------------

bool BroydenUpdate(const Eigen::VectorXd& dq, const Eigen::VectorXd& error,
                   const Eigen::VectorXd& metric, Eigen::MatrixXd* dx_dq) {
  if (dx_dq == nullptr || dq.size() != dx_dq->cols() || metric.size() != dq.size() ||
      error.size() != dx_dq->rows())
    throw std::invalid_argument("BroydenUpdate: sizes do not match dx/dq");
  const Eigen::VectorXd mdq = metric.cwiseProduct(dq);
  const double denominator = dq.dot(mdq);
  if (!(denominator > 0.0) || !error.allFinite()) return false;
  dx_dq->noalias() += error * (mdq.transpose() / denominator);
  return true;
}

ShardSolver::ShardSolver(const FaceModel& model, InverseOptions options,
                         std::unique_ptr<Equilibrium> equilibrium)
    : model_(model), options_(std::move(options)) {
  std::string why;
  if (!options_.IsValid(&why)) throw std::invalid_argument("InverseOptions: " + why);
  if (!options_.marker_weights.empty() &&
      options_.marker_weights.size() != static_cast<size_t>(model.num_markers()))
    throw std::invalid_argument("InverseOptions: marker_weights has " +
                                std::to_string(options_.marker_weights.size()) +
                                " entries, the model " + std::to_string(model.num_markers()) +
                                " markers");
  if (!equilibrium) equilibrium = std::make_unique<FleshEquilibrium>(model.assembler(), options_.newton);
  impl_ = std::make_unique<Impl>(model, std::move(equilibrium));
  const markers::MarkerSet& set = model.markers();
  const markers::MarkerMatrix rest = set.Positions(model.mesh().rest_positions());
  const bool head_frame = static_cast<int>(set.rigid_indices().size()) >= options_.head_pose.min_markers;
  if (head_frame) {
    rigid_reference_.resize(set.rigid_indices().size(), 3);
    for (size_t k = 0; k < set.rigid_indices().size(); ++k)
      rigid_reference_.row(k) = rest.row(set.rigid_indices()[k]);
  }
  for (int i = 0; i < set.size(); ++i) {
    const double w = options_.marker_weights.empty() ? 1.0 : options_.marker_weights[i];
    if (w > 0.0 && (options_.fit_rigid_markers || !set.marker(i).rigid)) fitted_.push_back(i);
  }
  state_ = RestState(model);
}

ShardSolver::~ShardSolver() = default;

InverseState ShardSolver::RestState(const FaceModel& model) {
  InverseState s;
  s.activations = Eigen::VectorXd::Zero(model.num_muscles());  // The rest state.
  s.jaw = model.jaw_limits().rest;
  s.x = model.mesh().rest_positions();
  solve::QuasistaticSolver solver(model.assembler());
  const solve::NewtonSummary summary = solver.Solve(s.activations, s.jaw, &s.x);
  if (summary.status != solve::NewtonStatus::kConverged)
    throw std::invalid_argument("RestState: no equilibrium at the rest pose: " + summary.message);
  return s;
}

void ShardSolver::Reset(const InverseState& state) {
  if (state.activations.size() != model_.num_muscles())
    throw std::invalid_argument("InverseState: " + std::to_string(state.activations.size()) +
                                " activations, the model has " +
                                std::to_string(model_.num_muscles()) + " muscles");
  if (!state.activations.allFinite() || !state.jaw.allFinite())
    throw std::invalid_argument("InverseState: activations and jaw must be finite");
  mesh::CheckPositions(model_.mesh(), state.x, "InverseState.x");
  impl_->refresh = true;
  impl_->radius = 0.0;
  state_.activations =
      state.activations.cwiseMax(model_.activation_lower()).cwiseMin(model_.activation_upper());
  state_.jaw = state.jaw.cwiseMax(model_.jaw_limits().lower).cwiseMin(model_.jaw_limits().upper);
  state_.x = state.x;
  impl_->solver->WarmStart(state_.activations, state_.jaw, state_.x);
}

MarkerResponse ShardSolver::Respond(const Eigen::VectorXd& activations, const Eigen::Vector3d& jaw,
                                    mesh::NodeMatrix* x) {
  model_.assembler().CheckInputs(*x, activations);
  MarkerResponse out;
  out.newton = impl_->solver->Solve(activations, jaw, x);
  if (out.newton.status != solve::NewtonStatus::kConverged) return out;
  const solve::Sensitivities s = impl_->solver->ComputeSensitivities(*x, activations, jaw);
  if (!s.ok) return out;
  const int n = model_.num_muscles();
  Eigen::MatrixXd dx_dq(s.dx_da.rows(), n + 3);
  dx_dq.leftCols(n) = s.dx_da;
  dx_dq.rightCols<3>() = s.dx_dtheta;
  out.positions = model_.markers().Positions(*x);
  out.jacobian = model_.markers().ChainRule(*x, dx_dq);
  out.approximate = s.approximate;
  out.ok = out.positions.allFinite();
  return out;
}

FrameResult ShardSolver::SolveFrame(const MarkerFrame& observed) {
  FrameResult first = SolveFrameOnce(observed, options_.jacobian_policy);
  const bool retry = options_.jacobian_policy != JacobianPolicy::kExact &&
                     (first.status == FrameStatus::kNotConverged ||
                      first.status == FrameStatus::kFailedEquilibrium);
  if (!retry) return first;
  // A failed frame left the state untouched (and asked for fresh dx/dq).
  --frame_counter_;
  FrameResult second = SolveFrameOnce(observed, JacobianPolicy::kExact);
  second.lm_iterations += first.lm_iterations;
  second.newton_iterations += first.newton_iterations;
  second.equilibrium_solves += first.equilibrium_solves;
  second.sensitivity_solves += first.sensitivity_solves;
  second.factorizations += first.factorizations;
  second.seconds += first.seconds;
  second.equilibrium_seconds += first.equilibrium_seconds;
  second.sensitivity_seconds += first.sensitivity_seconds;
  return second;
}

FrameResult ShardSolver::SolveFrameOnce(const MarkerFrame& observed, JacobianPolicy policy) {
  const auto t0 = Clock::now();
  const int num_markers = model_.num_markers();
  if (observed.rows() != num_markers)
    throw std::invalid_argument("frame has " + std::to_string(observed.rows()) +
                                " markers, the model " + std::to_string(num_markers));
  const int n = model_.num_muscles();
  const JawLimits& limits = model_.jaw_limits();
  FrameResult result;
  result.frame = frame_counter_++;
  result.activations = state_.activations;
  result.jaw = state_.jaw;
  auto finish = [&](FrameStatus status, std::string message) {
    if (status != FrameStatus::kConverged) impl_->refresh = true;
    result.status = status;
    result.message = std::move(message);
    result.seconds = Since(t0);
    return result;
  };
  if (observed.array().isInf().any())
    return finish(FrameStatus::kInvalidInput, "the frame holds an infinite coordinate");

  // Head frame.
  MarkerFrame targets = observed;
  if (rigid_reference_.rows() > 0) {
    const auto& rigid = model_.markers().rigid_indices();
    markers::MarkerMatrix seen(rigid.size(), 3);
    for (size_t k = 0; k < rigid.size(); ++k) seen.row(k) = observed.row(rigid[k]);
    const markers::HeadPose pose = markers::EstimateHeadPose(rigid_reference_, seen, options_.head_pose);
    if (pose.status != markers::HeadPoseStatus::kOk)
      return finish(FrameStatus::kInsufficientMarkers,
                    std::string("head pose: ") + markers::HeadPoseStatusName(pose.status) + " (" +
                        std::to_string(pose.markers_used) + " rigid markers visible)");
    result.head_pose = pose.capture_from_model.ToMatrix();
    targets = markers::ToModelFrame(pose.capture_from_model, observed);
  }
  std::vector<int> visible;
  std::vector<double> weights;
  for (int i : fitted_) {
    if (!targets.row(i).allFinite()) continue;
    visible.push_back(i);
    weights.push_back(options_.marker_weights.empty() ? 1.0 : options_.marker_weights[i]);
  }
  result.visible_markers = static_cast<int>(visible.size());
  if (result.visible_markers < options_.min_visible_markers)
    return finish(FrameStatus::kInsufficientMarkers,
                  std::to_string(visible.size()) + " visible markers, need " +
                      std::to_string(options_.min_visible_markers));

  // The problem over q = (a, θ), starting at the last good state.
  Eigen::VectorXd a = state_.activations;
  Eigen::Vector3d theta = state_.jaw;
  // Which sensitivities this frame may start from.
  switch (policy) {
    case JacobianPolicy::kExact:
    case JacobianPolicy::kOncePerFrame:
      impl_->refresh = true;
      break;
    case JacobianPolicy::kReuseAcrossFrames:
      if (impl_->dx_dq_age >= options_.max_jacobian_age_frames) impl_->refresh = true;
      break;
  }
  if (impl_->refresh) {
    impl_->dx_dq.resize(0, 0);
    impl_->dx_dq_predict.resize(0, 0);
    impl_->dx_dq_age = 0;
    impl_->refresh = false;
  }
  FrameEvaluation evaluation(model_, impl_->solver.get(), policy,
                             options_.predict_equilibrium, &impl_->dx_dq, &impl_->dx_dq_predict,
                             a.data(), theta.data(),
                             state_.x);
  if (policy != JacobianPolicy::kExact && options_.secant_updates) {
    // M: a unit activation ~ 10 mm of marker motion, an opening of 1 rad ~
    // jaw_lever_mm, a slide of 1 m ~ 1000 mm; squared, relative to the activations'.
    Eigen::VectorXd metric(n + 3);
    const double open = options_.jaw_lever_mm / 10.0, slide = 1000.0 / 10.0;
    metric << Eigen::VectorXd::Ones(n), open * open, slide * slide, slide * slide;
    evaluation.set_secant_metric(std::move(metric));
  }
  Eigen::VectorXd lower(n + 3), upper(n + 3);
  lower << model_.activation_lower(), limits.lower;
  upper << model_.activation_upper(), limits.upper;
  const Eigen::Vector3d lever(options_.jaw_lever_mm, 1000.0, 1000.0);

  ceres::Solver::Options so;
  so.minimizer_type = ceres::TRUST_REGION;
  so.trust_region_strategy_type = ceres::LEVENBERG_MARQUARDT;
  so.linear_solver_type = ceres::DENSE_QR;
  so.function_tolerance = options_.function_tolerance;
  so.gradient_tolerance = options_.gradient_tolerance;
  so.parameter_tolerance = options_.parameter_tolerance;
  so.initial_trust_region_radius = options_.initial_trust_region_radius;
  so.logging_type = ceres::SILENT;
  so.minimizer_progress_to_stdout = false;
  so.num_threads = 1;
  // Ceres' projected line search for bound-constrained problems evaluates
  // gradients (= sensitivity solves) along the step; the active set below
  // takes care of the bounds.
  so.max_num_line_search_step_size_iterations = 0;
  // The monitor reads the accepted iterate from the parameter blocks.
  so.update_state_every_iteration = true;

  // Active-set rounds (see ActiveSetMonitor): each round is one Ceres solve
  // with the coordinates of `fixed` held at their bounds; a round ends when
  // the set the KKT conditions ask for differs (the next round starts at the
  // same point, whose equilibrium and Jacobian are reused), or at a
  // stationary point of the free coordinates.
  std::vector<bool> fixed(n + 3, false);
  ceres::Solver::Summary summary;
  bool stationary = false;
  int rounds = 0;
  while (true) {
    ++rounds;
    ceres::Problem::Options problem_options;
    problem_options.evaluation_callback = &evaluation;
    ceres::Problem problem(problem_options);
    problem.AddParameterBlock(a.data(), n);
    problem.AddParameterBlock(theta.data(), 3);
    for (int i = 0; i < n; ++i) {
      problem.SetParameterLowerBound(a.data(), i, lower(i));
      problem.SetParameterUpperBound(a.data(), i, upper(i));
    }
    for (int k = 0; k < 3; ++k) {
      problem.SetParameterLowerBound(theta.data(), k, limits.lower(k));
      problem.SetParameterUpperBound(theta.data(), k, limits.upper(k));
    }
    HoldFixed(&problem, a.data(), n, 0, fixed);
    HoldFixed(&problem, theta.data(), 3, n, fixed);
    std::vector<ceres::ResidualBlockId> blocks;
    blocks.push_back(problem.AddResidualBlock(
        new MarkerCost(&evaluation, visible, weights, targets, n), nullptr, a.data(), theta.data()));
    AddPrior(&problem, &blocks, a.data(),
             Eigen::VectorXd::Constant(n, std::sqrt(options_.temporal_activation_weight)),
             state_.activations);
    AddPrior(&problem, &blocks, a.data(),
             Eigen::VectorXd::Constant(n, std::sqrt(options_.small_activation_weight)),
             Eigen::VectorXd::Zero(n));
    AddPrior(&problem, &blocks, theta.data(), std::sqrt(options_.temporal_jaw_weight) * lever,
             state_.jaw);
    AddPrior(&problem, &blocks, theta.data(), std::sqrt(options_.jaw_prior_weight) * lever,
             limits.rest);
    const int remaining = options_.max_lm_iterations - result.lm_iterations;
    ActiveSetMonitor monitor(&problem, blocks, a.data(), theta.data(), n, lower, upper, fixed,
                             /*may_change_set=*/options_.bound_active_set &&
                                 rounds < kMaxActiveSetRounds,
                             options_.model_decrease_tolerance);
    so.callbacks = {&monitor};
    so.max_num_iterations = remaining;
    // Every round of a frame starts damped (see frame_trust_region_radius).
    so.initial_trust_region_radius =
        std::min(StartRadius(impl_->radius, options_.initial_trust_region_radius),
                 options_.frame_trust_region_radius);
    ceres::Solve(so, &problem, &summary);
    // Trust-region steps tried (iteration 0, the start point, is no step).
    for (const ceres::IterationSummary& it : summary.iterations) result.lm_iterations += it.iteration > 0;
    if (!summary.iterations.empty()) impl_->radius = summary.iterations.back().trust_region_radius;
    if (monitor.outcome() == ActiveSetMonitor::Outcome::kActiveSetChanged &&
        result.lm_iterations < options_.max_lm_iterations) {
      fixed = monitor.wanted();
      continue;
    }
    stationary = monitor.outcome() == ActiveSetMonitor::Outcome::kStationary;
    break;
  }
  ++impl_->dx_dq_age;
  // A frame that struggled (or failed below) refreshes the sensitivities next time.
  if (result.lm_iterations > options_.refresh_after_lm_iterations) impl_->refresh = true;
  result.sensitivities_approximate = evaluation.approximate;
  auto copy_counts = [&]() {
    result.newton_iterations = evaluation.newton_iterations;
    result.equilibrium_solves = evaluation.equilibrium_solves;
    result.sensitivity_solves = evaluation.sensitivity_solves;
    result.factorizations = evaluation.factorizations;
    result.equilibrium_seconds = evaluation.equilibrium_seconds;
    result.sensitivity_seconds = evaluation.sensitivity_seconds;
  };
  if (!evaluation.first_ok() || !evaluation.have_center()) {
    copy_counts();
    return finish(FrameStatus::kFailedEquilibrium,
                  "no equilibrium at the frame's start point: " + summary.message);
  }
  // The final point is normally the last evaluated one or the last accepted
  // iterate; re-solve only if Ceres reports another one.
  const mesh::NodeMatrix* solved = evaluation.SolvedAt(a, theta);
  mesh::NodeMatrix x = solved ? *solved : evaluation.x_center();
  if (!solved) {
    const auto t1 = Clock::now();
    const solve::NewtonSummary s = impl_->solver->Solve(a, theta, &x);
    evaluation.equilibrium_seconds += Since(t1);
    ++evaluation.equilibrium_solves;
    evaluation.newton_iterations += s.iterations;
    evaluation.factorizations += s.factorizations;
    if (s.status != solve::NewtonStatus::kConverged) {
      copy_counts();
      return finish(FrameStatus::kFailedEquilibrium, "no equilibrium at the LM solution: " + s.message);
    }
  }
  copy_counts();
  result.activations = a;
  result.jaw = theta;
  result.cost = summary.final_cost;
  const markers::MarkerMatrix m = model_.markers().Positions(x);
  double sum = 0.0, worst = 0.0;
  for (int i : visible) {
    const double e = 1000.0 * (m.row(i) - targets.row(i)).norm();
    sum += e * e;
    worst = std::max(worst, e);
  }
  result.marker_rms_mm = std::sqrt(sum / visible.size());
  result.marker_max_mm = worst;
  result.x = x;
  const std::string how = stationary
                              ? "the Gauss-Newton decrease on the free coordinates is below " +
                                    std::to_string(options_.model_decrease_tolerance) +
                                    " of the cost"
                              : summary.message;
  if (!stationary && summary.termination_type != ceres::CONVERGENCE)
    return finish(FrameStatus::kNotConverged,
                  std::string(ceres::TerminationTypeToString(summary.termination_type)) + ": " +
                      how);
  if (!(result.marker_rms_mm <= options_.max_marker_rms_mm))
    return finish(FrameStatus::kNotConverged,
                  "marker RMS " + std::to_string(result.marker_rms_mm) + " mm exceeds " +
                      std::to_string(options_.max_marker_rms_mm) + " mm");
  state_.activations = a;
  state_.jaw = theta;
  state_.x = std::move(x);
  return finish(FrameStatus::kConverged, how);
}

InverseState ShardSolver::Run(const std::vector<MarkerFrame>& frames,
                              const std::optional<InverseState>& warm_start,
                              const std::function<bool(const FrameResult&)>& on_frame) {
  for (size_t f = 0; f < frames.size(); ++f)
    if (frames[f].rows() != model_.num_markers())
      throw std::invalid_argument("frame " + std::to_string(f) + " has " +
                                  std::to_string(frames[f].rows()) + " markers, the model " +
                                  std::to_string(model_.num_markers()));
  Reset(warm_start ? *warm_start : RestState(model_));
  frame_counter_ = 0;
  for (const MarkerFrame& frame : frames) {
    const FrameResult result = SolveFrame(frame);
    if (on_frame && !on_frame(result)) break;
  }
  return state_;
}

}  // namespace physeme::inverse
