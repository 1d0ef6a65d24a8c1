// Per-frame inverse solve: observed markers → muscle activations a and jaw
// parameters θ (DESIGN §3 "Inverse activation, per frame"; Sifakis et al. 2005).
//
// For each frame the markers are first brought into the model frame: the
// head pose is fitted to the model's rigid markers (markers/head_pose.h,
// reference = their rest positions m(X)); a model without ≥ 3 rigid markers
// takes frames as already in the model frame (identity pose). Then a Ceres
// problem over q = (a, θ), a ∈ [0, 1]^#muscles and θ ∈ [JawLimits.lower,
// JawLimits.upper] (parameter bounds, so they hold exactly), minimizes
// ½ Σ of the squared residual blocks (all in millimetres):
//
//   data      r = 1000 · wᵢ (mᵢ(x*(q)) − m̂ᵢ)   visible, non-rigid markers only
//   temporal  √α (a − a_prev),   √α_θ · L (θ − θ_prev)
//   small     √β a
//   jaw prior √γ · L (θ − θ_rest)
//
// with x*(q) the quasistatic equilibrium (inverse/equilibrium.h: the flesh's
// own, or with lip and teeth contact), wᵢ the per-marker
// weights (dimensionless, default 1) and L = diag(jaw_lever_mm, 1000, 1000)
// turning θ into millimetres of chin motion (mm/rad, mm/m). α, β, γ are in mm²
// per unit² (so α = 1 means: changing an activation by 0.1 costs as much as a
// 0.1 mm marker error). Missing markers (any NaN in the row) get no residual;
// no NaN ever reaches Ceres.
//
// Ceres bridge: an EvaluationCallback solves the equilibrium ONCE per
// evaluation point (warm-started from the equilibrium x_c at the last
// accepted LM iterate q_c, moved by the first-order prediction
// (dx/dq)(q − q_c)), and all blocks read it; a Jacobian evaluation computes
// dx/dq with one factorization + one blocked solve (ComputeSensitivities) and
// chains it through ∂m/∂x (markers/embedding.h) — or reuses earlier
// sensitivities, see JacobianPolicy. A failed equilibrium makes the data
// block's Evaluate return false, so Ceres shrinks its step. Jacobian columns
// w.r.t. θ include the jaw-driven nodes' own motion ∂x_J/∂θ. Levenberg–
// Marquardt with DENSE_QR (#muscles + 3 unknowns); Ceres' projected line
// search is off (it would cost a sensitivity solve per trial).
//
// Bounds as an active set: Ceres' LM computes its step ignoring the bounds
// and clips it afterwards, so coordinates held on a bound by the cost
// (activations at 0, jaw slides at a limit) made every step's predicted
// decrease partly fictitious and LM crept (13–20 iterations on such frames
// of the generated face). A frame is solved in rounds instead: each round
// is one Ceres solve with the coordinates the KKT conditions put on their
// bounds held constant (SubsetManifold); after the start point and every
// accepted step an IterationCallback recomputes that set from the gradient
// and ends the round when it changes (the next round restarts at the same
// point, whose equilibrium and Jacobian are reused, so a round costs no
// solve). The same callback ends the frame when the Gauss–Newton step on
// the free coordinates would lower the cost by less than
// model_decrease_tolerance of it — a test on the linear model that saves the
// trial point Ceres' own function-tolerance test needs. The trust-region
// radius carries over from round to round and frame to frame (×2, at most
// initial_trust_region_radius): starting every frame Gauss–Newton-like
// cost 2–4 rejected trial points wherever the problem needs damping; and
// every round of a frame starts at most at frame_trust_region_radius (10),
// which damps the first step of a round just enough that a stale model
// rarely overshoots.
//
// Cost per warm frame on the generated face (29.8k tets, 39 muscles, see
// physeme-bench-invert; 120 speech-like frames, 0.5 mm noise) with the
// defaults: 1.5 LM steps, 2.6 Newton iterations (each: exact K assembly ≈
// 0.3 factorizations, a few PCG iterations on the cached factorization ≈
// 0.05 each, force evaluations ≈ 0.08 each), a sensitivity solve every ~3.7
// frames (exact K with the unit-activation forces and K_FJ, factorization,
// 42-column solve ≈ 2 factorizations): a median frame of 2.2–3.0
// factorizations' worth on the shared 2-core machine (5.5 with the defaults
// before secant predictions and the frame radius; 14 earlier).
// Equilibria are solved to marker accuracy (DefaultNewton), not to
// round-off; trial equilibria start from first-order predictions whose
// dx/dq copy is secant-corrected along the steps solved (secant_updates).
// Chord steps on the cached factorization rarely contract here (the exact
// K of this face is close to singular), so Newton steps with K do the work.
//
// Frames warm-start from the previous good frame's (a, θ, x). A frame that
// fails (status other than kConverged) is reported and leaves the state
// untouched, so the next frame restarts from the last good state. Failures
// on user data are statuses, never exceptions; exceptions
// (std::invalid_argument) are for inputs of the wrong shape and invalid
// options or states.
//
// Not thread-safe: one ShardSolver per thread (it owns a QuasistaticSolver
// with a cached factorization). The FaceModel must outlive it.
#pragma once

#include <Eigen/Core>
#include <functional>
#include <memory>
#include <optional>
#include <string>
#include <vector>

#include "physeme/inverse/equilibrium.h"
#include "physeme/inverse/face_model.h"
#include "physeme/markers/embedding.h"
#include "physeme/markers/head_pose.h"
#include "physeme/solve/newton.h"

namespace physeme::inverse {

// How often the data block's Jacobian gets fresh sensitivities dx/dq.
enum class JacobianPolicy {
  // At every Jacobian evaluation (every accepted LM iterate): exact.
  kExact,
  // Once per frame, at its start point; later LM iterations of the frame
  // chain ∂m/∂x at the current x with those dx/dq. Saves one factorization
  // and one blocked solve per extra LM iteration; the LM model is then
  // approximate (steps are still accepted only on a true cost decrease).
  kOncePerFrame,
  // Like kOncePerFrame, but dx/dq carries over from earlier frames while it
  // is at most `max_jacobian_age_frames` frames old; it is refreshed at a
  // frame's start point when older, or when the previous frame did not
  // converge or needed more than `refresh_after_lm_iterations` LM iterations
  // (a sign the old Jacobian no longer fits). Most frames then cost only
  // equilibrium solves (PCG with the cached factorization).
  kReuseAcrossFrames,
};

struct InverseOptions {
  // Per-marker weights wᵢ (empty = all 1; else #markers values ≥ 0).
  std::vector<double> marker_weights;
  // α: temporal smoothness of activations, mm² per unit².
  double temporal_activation_weight = 1.0;
  // α_θ: temporal smoothness of the jaw (on L·Δθ, mm), dimensionless.
  double temporal_jaw_weight = 0.01;
  // β: small-activation penalty, mm² per unit².
  double small_activation_weight = 0.01;
  // γ: jaw prior toward JawLimits.rest (on L·(θ − θ_rest), mm), dimensionless.
  double jaw_prior_weight = 1e-4;
  // L's first entry: mm of chin motion per rad of opening.
  double jaw_lever_mm = 100.0;
  // Fit the rigid markers too (they normally only give the head pose).
  bool fit_rigid_markers = false;
  // Fewer visible fitted markers than this → kInsufficientMarkers.
  int min_visible_markers = 6;
  // A finished LM whose marker RMS exceeds this is kNotConverged (garbage
  // frame, unreachable targets), mm.
  double max_marker_rms_mm = 5.0;
  // Levenberg–Marquardt.
  int max_lm_iterations = 20;
  // Stop when an accepted step lowers the cost by less than this fraction
  // (1e-3 of a noise-level cost is far below the noise; costs one LM
  // iteration to detect, without a Jacobian evaluation).
  double function_tolerance = 1e-3;
  // Also stop when, at an accepted iterate, the Gauss-Newton step on the
  // coordinates not held on a bound would lower the cost by at most this
  // fraction (tested on the linear model, so it costs no trial point). The
  // cost is noise-level at the solution: 2e-2 of it bounds the change of the
  // marker RMS by ~1 % (measured on the generated face, 12 frames: +0.2 %
  // against 5e-3, the earlier default, at 1.4 instead of 1.9 LM steps per
  // warm frame). 5e-2 would save another ~25 % of a warm frame (29.8k tets,
  // 120 frames: 1.54 instead of 2.17 LM steps, marker RMS +0.45 %), but
  // single frames then end up to 4 % above the cost LM reaches (see
  // CoordinatesHeldOnTheirBoundsDoNotSlowLm).
  // 0 = only Ceres' tests.
  double model_decrease_tolerance = 2e-2;
  double gradient_tolerance = 1e-10;
  double parameter_tolerance = 1e-8;
  // LM radius after Reset, and the cap of the radius carried from round to
  // round and frame to frame. Large = start near Gauss–Newton.
  double initial_trust_region_radius = 1e4;
  // At most this radius starts every round of a frame (the carried radius
  // as above when it is smaller). A warm frame's data move by one frame of
  // speech plus noise: starting Gauss–Newton-like let the first step
  // overshoot where the model is off (a stale Jacobian, the curvature of
  // x*(q)), and Ceres then halved a 1e4 radius 4–5 times, one trial
  // equilibrium each, before the step shortened. Generated face (29.8k
  // tets, 120 frames): capping a frame's first round gave 1.6 instead of 2.2
  // LM steps and 3.2 instead of 4.3 Newton iterations per warm frame, marker
  // RMS 1.123 mm against 1.124; capping its later active-set rounds too
  // (they started from the radius the first round had grown) 1.48 and 2.57,
  // RMS 1.123. The ICT fit-shape (one far shape, exact Jacobians, 18k tets)
  // explained as much (jawOpen 0.866, mouthSmile_L 0.637 against 0.864,
  // 0.635) in fewer steps. +inf = the carried radius alone.
  double frame_trust_region_radius = 10.0;
  // Hold the coordinates the KKT conditions put on their bounds constant, in
  // rounds (see the opening comment). false = Ceres' clipped steps only.
  bool bound_active_set = true;
  // Default kReuseAcrossFrames: on a speech-like sequence of the generated
  // face (26.6k tets, 30 frames, physeme-bench-invert) it reaches the exact
  // policy's marker RMS (1.203 mm against 1.201) at ~3x fewer seconds per
  // frame (5.97 against 18.5 factorizations' worth). Its frames depend
  // on when dx/dq was last refreshed, so a shard resumed from a committed
  // state agrees with an uninterrupted one within LM's tolerance (~one
  // posterior std of an activation), not to the equilibrium tolerance as
  // with kExact. Single static shapes far from the start (model fit-shape)
  // want kExact: there the Jacobian changes along the way.
  JacobianPolicy jacobian_policy = JacobianPolicy::kReuseAcrossFrames;
  // Start each trial equilibrium at the first-order prediction
  // x_c + (dx/dq)(q − q_c) from the last accepted iterate c (the sensitivities
  // are at hand), instead of at x_c.
  bool predict_equilibrium = true;
  // Under kOncePerFrame and kReuseAcrossFrames (with predict_equilibrium):
  // after every converged trial equilibrium, a copy of the cached dx/dq that
  // only predicts trial equilibria is corrected along the step by Broyden's
  // update (BroydenUpdate below), so later predictions — in this frame and
  // the next ones, which move q in similar directions — account for how
  // x*(q) bent since dx/dq was computed. LM's model keeps the computed
  // dx/dq: across the large steps of a cold start a secant is no derivative
  // (correcting the model too moved fits by up to 0.045 in an activation).
  // On the generated face (29.8k tets, 120 frames, physeme-bench-invert)
  // trial equilibria then start closer (|f| 0.7–3.6 N after the prediction
  // instead of 2–5 N, traced on 40 frames with an earlier form that also
  // corrected LM's model); together with DefaultNewton's then
  // 0.1 N, a warm frame took 4.3 instead of 7.0 Newton iterations at the
  // same marker RMS (1.124 mm).
  bool secant_updates = true;
  // kReuseAcrossFrames only (see there).
  int max_jacobian_age_frames = 4;
  int refresh_after_lm_iterations = 2;  // LM steps (FrameResult::lm_iterations).
  // Newton for the equilibria. The default solves them to ‖f_F‖ ≤ 0.25 N or
  // 1e-4 of the start residual (marker accuracy, see DefaultNewton), uses
  // PCG preconditioned by the cached factorization (the sensitivity one at
  // the current iterate), and
  // does not count indefinite tets in the sensitivity solves
  // (count_indefinite_tets = false; the inverse never reads that count), and
  // takes chord steps with that factorization first (chord_contraction = 0.5).
  // Trial points of LM lie near the last accepted iterate.
  solve::NewtonOptions newton = DefaultNewton();
  markers::HeadPoseOptions head_pose;

  static solve::NewtonOptions DefaultNewton();
  bool IsValid(std::string* why) const;
};

enum class FrameStatus {
  kConverged,
  kNotConverged,        // LM hit its iteration limit, or the fit is too poor.
  kFailedEquilibrium,   // No equilibrium at the frame's start point.
  kInsufficientMarkers, // Too few visible markers (fitted or rigid).
  kInvalidInput,        // ±inf in the frame.
};

const char* FrameStatusName(FrameStatus status);

struct FrameResult {
  int frame = 0;                       // Index within the Run's sequence.
  FrameStatus status = FrameStatus::kInvalidInput;
  std::string message;
  Eigen::VectorXd activations;         // #muscles, in [0, 1] (the start point if failed).
  Eigen::Vector3d jaw = Eigen::Vector3d::Zero();  // θ: rad, m, m.
  Eigen::Matrix4d head_pose = Eigen::Matrix4d::Identity();  // capture_from_model.
  int visible_markers = 0;             // Fitted markers with a residual.
  double marker_rms_mm = 0.0;          // sqrt(mean over visible of |m − m̂|²) (3-D error).
  double marker_max_mm = 0.0;          // max over visible of |m − m̂|.
  double cost = 0.0;                   // Final ½ Σ r², mm².
  int lm_iterations = 0;               // Trust-region steps tried, over all active-set rounds.
  int newton_iterations = 0;           // Over every equilibrium solve of the frame.
  int equilibrium_solves = 0;
  int sensitivity_solves = 0;          // Factorization + blocked solve each.
  int factorizations = 0;              // Newton's + the sensitivities'.
  bool sensitivities_approximate = false;  // Some dx/dq used the projected K.
  double seconds = 0.0;                // Wall time of the frame.
  double equilibrium_seconds = 0.0;    // Of which Newton solves.
  double sensitivity_seconds = 0.0;    // Of which dx/dq (factorization + blocked solve).
  // The equilibrium at (activations, jaw) for a converged or not_converged
  // frame, #nodes × 3 (empty otherwise). A not_converged frame's does not
  // warm-start the next frame, but it is the state the fit reports.
  mesh::NodeMatrix x;
};

// What a shard carries from frame to frame: the last good frame's solution.
struct InverseState {
  Eigen::VectorXd activations;    // #muscles.
  Eigen::Vector3d jaw = Eigen::Vector3d::Zero();
  mesh::NodeMatrix x;             // Equilibrium positions for (a, θ), #nodes × 3.
};

// Observed markers of one frame: #markers × 3 in the capture frame, metres, NaN = missing.
using MarkerFrame = markers::MarkerMatrix;

// Equilibrium marker positions and their derivative w.r.t. q = (a, θ), as the
// data block uses them. Exposed for tests and tools.
struct MarkerResponse {
  bool ok = false;
  markers::MarkerMatrix positions;  // m(x*(q)), #markers × 3.
  Eigen::MatrixXd jacobian;         // #markers·3 × (#muscles + 3), m per unit / rad / m.
  bool approximate = false;
  solve::NewtonSummary newton;
};

// Broyden's ("good") rank-one correction of sensitivities along a step:
// dx/dq += error (M dq)ᵀ / (dqᵀ M dq), M = diag(metric), where `error` is
// x*(q_c + dq) − (x_c + (dx/dq) dq), the solved equilibrium minus its
// first-order prediction. Afterwards (dx/dq) dq reproduces the solved change
// exactly, and (dx/dq) v is unchanged for every v with vᵀ M dq = 0. Returns
// false (and leaves dx/dq) when dqᵀ M dq is not positive or `error` is not
// finite; throws std::invalid_argument on mismatched sizes.
bool BroydenUpdate(const Eigen::VectorXd& dq, const Eigen::VectorXd& error,
                   const Eigen::VectorXd& metric, Eigen::MatrixXd* dx_dq);

class ShardSolver {
 public:
  // `equilibrium`: x*(q) and its sensitivities (null = the flesh alone,
  // FleshEquilibrium with options.newton; a ContactEquilibrium adds contact).
  // Throws std::invalid_argument when !options.IsValid or the marker weights
  // do not match the model.
  ShardSolver(const FaceModel& model, InverseOptions options = {},
              std::unique_ptr<Equilibrium> equilibrium = nullptr);
  ~ShardSolver();
  ShardSolver(const ShardSolver&) = delete;
  ShardSolver& operator=(const ShardSolver&) = delete;

  // The neutral state: a = 0, θ = rest, x = equilibrium there.
  static InverseState RestState(const FaceModel& model);

  // Checks sizes and finiteness, clamps a and θ into the bounds; throws
  // std::invalid_argument.
  void Reset(const InverseState& state);
  const InverseState& state() const { return state_; }

  // Solves one frame from the current state; on kConverged the state becomes
  // this frame's solution. Under an approximate Jacobian policy a frame that
  // does not converge (contact engaging, a jump in the markers: an old
  // Jacobian misleads LM) is solved once more from the same start with
  // exact Jacobians; the result counts both attempts.
  // Throws std::invalid_argument if `observed` is not #markers × 3.
  FrameResult SolveFrame(const MarkerFrame& observed);

  // A shard: Reset(warm_start or RestState), then SolveFrame for every frame
  // in order, calling on_frame(result) after each (return false to stop
  // early, e.g. on cancel). Every frame is checked for shape before any is
  // solved. Returns the state after the last good frame — the resume point.
  InverseState Run(const std::vector<MarkerFrame>& frames,
                   const std::optional<InverseState>& warm_start,
                   const std::function<bool(const FrameResult&)>& on_frame);

  // m(x*(q)) and ∂m/∂q at q = (a, θ), equilibrium warm-started from *x (left
  // at the equilibrium). Throws std::invalid_argument on wrong sizes.
  MarkerResponse Respond(const Eigen::VectorXd& activations, const Eigen::Vector3d& jaw,
                         mesh::NodeMatrix* x);

  const InverseOptions& options() const { return options_; }
  const FaceModel& model() const { return model_; }

 private:
  // One attempt at a frame under `policy`.
  FrameResult SolveFrameOnce(const MarkerFrame& observed, JacobianPolicy policy);

  struct Impl;
  const FaceModel& model_;
  InverseOptions options_;
  InverseState state_;
  std::unique_ptr<Impl> impl_;
  markers::MarkerMatrix rigid_reference_;
  std::vector<int> fitted_;  // Markers with a data residual.
  int frame_counter_ = 0;
};

}  // namespace physeme::inverse
