// physeme-bench-invert: seconds per frame of the per-frame inverse solve.
//
//   physeme-bench-invert [--tets N]... [--bundle PATH] [--frames F] [--muscles M]
//                        [--noise-mm S] [--jacobian exact|once|reuse|all] [--cold-frames C]
//                        [--no-predict] [--no-secant] [--max-jacobian-age A] [--frame-radius R] [--variant default|previous]...
//                        [--newton-abs-tol N] [--newton-rel-tol R] [--step-tol-mm S]
//                        [--pcg-rel-tol R] [--pcg-max-its N]
//                        [--chord C] [--model-decrease-tol T]
//                        [--profile] [--per-frame] [--output table|json]
//
// For each face-like shell (default 10000 tets; M muscle bands tiling its outer
// two thirds, 96 markers on a grid 2 mm off the skin) or the model bundle at
// PATH (its own markers): a speech-like sequence of F frames at 120 Hz
// (smooth random activation curves — sums of a few sinusoids at 1–6 Hz — and
// jaw opening/slides) is forward-simulated on the SAME mesh (this measures
// speed, not accuracy: see inverse_test for recovery without inverse crime),
// σ = S mm Gaussian noise is added per axis, and the sequence is inverted
// warm-started frame to frame, once per option set (--variant, repeatable:
// "default" = InverseOptions' defaults, "previous" = the defaults before the
// secant predictions: no secant_updates, equilibria to 3e-2 N, no cap on the
// LM radius a frame starts with, model_decrease_tolerance 2e-2; default: only
// "default") and Jacobian policy (inverse::JacobianPolicy: exact, once per
// frame, reused across frames), in this process, so rows compare on the same
// machine state. The --newton-*/--step-tol-mm/--pcg-*/--chord/
// --model-decrease-tol flags override the "default" set (to explore). Reported per row:
// marker_rms_mm (RMS over frames and markers of the 3-D error),
// activation_rms (RMS over warm frames and muscles of the recovered minus the
// simulated activations), equilibrium_marker_rms_mm (every 10th warm frame:
// markers at the inverse's equilibrium against a tight re-solve at the same
// activations and jaw, outside the timing), median and
// p90 seconds per frame, factor_s (one numeric CHOLMOD factorization of K
// at a mid-sequence state: the median of samples taken before and, every 10
// frames, during the runs), frame_over_factor = median / factor_s, mean LM
// steps and Newton iterations per frame, the same per warm frame (frame 0,
// from rest, left out), the median frame, factorization and their ratio in
// process CPU seconds (cpu_*: robust to other load on the machine),
// cold_median_frame_s (C frames each started
// from the rest state instead of the previous frame), peak_mem_mb (peak RSS).
// With --output json, stdout holds exactly {"rows": [...]}; progress on stderr.
// --profile (with --bundle): instead, wall time per call of a warm frame's
// building blocks (assemblies, factorization, solves, marker maps) and the
// contraction of chord steps from a first-order prediction, as a table.
#include <sys/resource.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <ctime>
#include <exception>
#include <functional>
#include <limits>
#include <random>
#include <string>
#include <vector>

#include "physeme/inverse/face_model.h"
#include "physeme/inverse/shard_solver.h"
#include "physeme/mesh/generators.h"
#include "physeme/model/bundle.h"
#include "physeme/solve/newton.h"
#include "physeme/solve/sparse_cholesky.h"

namespace {

namespace inverse = physeme::inverse;
namespace mesh = physeme::mesh;
namespace markers = physeme::markers;
namespace solve = physeme::solve;
namespace fem = physeme::fem;

double PeakMemoryMb() {
  rusage usage{};
  getrusage(RUSAGE_SELF, &usage);
  return usage.ru_maxrss / 1024.0;
}

struct Config {
  std::vector<int> sizes;
  std::string bundle;
  int frames = 120;
  int muscles = 8;
  double noise_mm = 0.5;
  std::string jacobian = "all";
  int cold_frames = 5;
  bool predict = true;
  bool secant = true;  // InverseOptions::secant_updates
  int max_jacobian_age = -1;  // < 0: the default's.
  double lm_radius = -1;      // InverseOptions::frame_trust_region_radius; < 0: the default's.
  bool json = false;
  bool profile = false;
  // Print every frame's counts and seconds (stderr), not every 10th frame's summary.
  bool per_frame = false;
  // Option sets to measure, each once per policy: "default" (InverseOptions
  // as they are) and/or "previous" (the defaults before secant predictions:
  // secant_updates off, ‖f‖ ≤ 3e-2 N, frame start radius uncapped,
  // model_decrease_tolerance 2e-2).
  std::vector<std::string> variants;
  double newton_relative_tolerance = -1;  // < 0: the default's.
  double newton_absolute_tolerance = -1;  // < 0: the default's.
  double step_tolerance_mm = -1;          // < 0: the default's.
  double pcg_relative_tolerance = -1;     // < 0: the default's.
  double model_decrease_tolerance = -1;   // < 0: the default's.
  double chord_contraction = -1;          // < 0: the default's.
  int pcg_max_iterations = -1;            // < 0: the default's.
};

struct Row {
  std::string model;
  std::string jacobian;
  std::string variant;
  int tets = 0;
  int frames = 0;
  int muscles = 0;
  int markers = 0;
  double noise_mm = 0;
  double marker_rms_mm = 0;
  // RMS over warm frames and muscles of the recovered minus the simulated
  // activation: the accuracy a faster setting must not lose (same mesh, so
  // noise and regularization set it, not the discretization).
  double activation_rms = 0;
  // RMS over every 10th warm frame and its markers of how far the inverse's
  // (loose) equilibrium puts the markers from the tight one (ForwardNewton)
  // at the same (a, θ): what the Newton tolerance costs in accuracy, mm.
  double equilibrium_marker_rms_mm = 0;
  double median_frame_s = 0;
  double p90_frame_s = 0;
  double factor_s = 0;
  double frame_over_factor = 0;
  double lm_iters = 0;
  double newton_iters = 0;
  double sensitivity_solves = 0;
  double factorizations = 0;
  int converged = 0;
  double cold_median_frame_s = 0;
  double peak_mem_mb = 0;
  double equilibrium_s = 0;   // Mean per warm frame: Newton solves.
  double sensitivity_s = 0;   // Mean per warm frame: dx/dq.
  double warm_lm_iters = 0;      // Mean per warm frame (frame 0, from rest, left out).
  double warm_newton_iters = 0;  // Mean per warm frame.
  double warm_factorizations = 0;  // Mean per warm frame.
  // The same median and factorization in process CPU seconds (all threads):
  // far less sensitive than wall time to other processes on a shared machine.
  double cpu_median_frame_s = 0;
  double cpu_factor_s = 0;
  double cpu_frame_over_factor = 0;
};

// CPU seconds of this process so far, all threads.
double CpuSeconds() { return static_cast<double>(std::clock()) / CLOCKS_PER_SEC; }

inverse::FaceModel ShellModel(int target_tets, int num_muscles) {
  mesh::FaceShellOptions shell;
  shell.target_tets = target_tets;
  shell.num_muscles = num_muscles;
  shell.muscle_band_fraction = 1.0 / num_muscles;
  mesh::TetMesh m = mesh::TetMesh::Create(mesh::MakeFaceShell(shell));
  // 12 × 8 markers 2 mm off the outer skin.
  const Eigen::Vector3d& ax = shell.semi_axes;
  const double t = shell.thickness;
  markers::MarkerMatrix points(96, 3);
  for (int j = 0, i = 0; j < 8; ++j)
    for (int k = 0; k < 12; ++k, ++i) {
      const double u = 1.0 * (2.0 * (k + 0.5) / 12 - 1.0), v = 0.6 * (2.0 * (j + 0.5) / 8 - 1.0);
      const Eigen::Vector3d p(ax.x() * std::cos(v) * std::sin(u), ax.y() * std::sin(v),
                              ax.z() * std::cos(v) * std::cos(u));
      const Eigen::Vector3d n = p.cwiseQuotient(ax.cwiseProduct(ax)).normalized();
      points.row(i) = (p + (t + 0.002) * n).transpose();
    }
  std::vector<markers::EmbeddedMarker> embedded =
      markers::EmbedPoints(m.rest_positions(), m.surface_triangles(), points);
  fem::Materials materials;
  materials.muscles.resize(num_muscles);
  for (auto& f : materials.muscles) f.sigma_max = 1.5e5;
  fem::JawFrame jaw;
  jaw.tmj_point = Eigen::Vector3d(0.0, 0.02, -0.03);
  jaw.tmj_axis = Eigen::Vector3d::UnitX();
  jaw.slide_direction = Eigen::Vector3d::UnitZ();
  jaw.condyle_distance = 0.1;
  inverse::JawLimits limits;
  limits.lower = Eigen::Vector3d(-0.02, -0.002, -0.002);
  limits.upper = Eigen::Vector3d(0.15, 0.004, 0.004);
  return inverse::FaceModel(std::move(m), materials, jaw, limits, std::move(embedded));
}

// Smooth random curves at 120 Hz: a(t) ∈ [0.02, 0.5], opening ∈ [0, 0.08] rad.
void MakeSequence(int frames, int muscles, const inverse::JawLimits& limits,
                  std::vector<Eigen::VectorXd>* a, std::vector<Eigen::Vector3d>* theta) {
  std::mt19937 rng(42);
  std::uniform_real_distribution<double> freq(1.0, 6.0), phase(0.0, 2 * M_PI);
  auto curve = [&]() {
    std::vector<std::pair<double, double>> terms;
    for (int k = 0; k < 3; ++k) terms.emplace_back(freq(rng), phase(rng));
    return terms;
  };
  std::vector<std::vector<std::pair<double, double>>> curves;
  for (int i = 0; i < muscles + 3; ++i) curves.push_back(curve());
  auto value = [&](int i, double t) {  // In [0, 1].
    double s = 0;
    for (const auto& [f, p] : curves[i]) s += std::sin(2 * M_PI * f * t + p);
    return 0.5 + s / 6.0;
  };
  for (int f = 0; f < frames; ++f) {
    const double t = f / 120.0;
    Eigen::VectorXd af(muscles);
    for (int i = 0; i < muscles; ++i) af(i) = 0.02 + 0.48 * value(i, t);
    a->push_back(af);
    Eigen::Vector3d th(0.08 * value(muscles, t), 0.001 * (2 * value(muscles + 1, t) - 1),
                       0.001 * (2 * value(muscles + 2, t) - 1));
    theta->push_back(th.cwiseMax(limits.lower).cwiseMin(limits.upper));
  }
}

double Percentile(std::vector<double> v, double q) {
  if (v.empty()) return 0;
  std::sort(v.begin(), v.end());
  const double pos = q * (v.size() - 1);
  const size_t lo = static_cast<size_t>(std::floor(pos)), hi = std::min(v.size() - 1, lo + 1);
  return v[lo] + (pos - lo) * (v[hi] - v[lo]);
}

// The forward simulation of the observed frames: DefaultNewton to 1e-7 N
// (the inverse's equilibria are looser, see DefaultNewton).
solve::NewtonOptions ForwardNewton() {
  solve::NewtonOptions o = inverse::InverseOptions::DefaultNewton();
  o.absolute_tolerance = 1e-7;
  o.relative_tolerance = 1e-4;
  o.step_tolerance = 0.0;
  return o;
}

std::vector<Row> Measure(const inverse::FaceModel& model, const std::string& name, const Config& cfg) {
  const int n = model.num_muscles();
  std::vector<Eigen::VectorXd> a;
  std::vector<Eigen::Vector3d> theta;
  MakeSequence(cfg.frames, n, model.jaw_limits(), &a, &theta);
  std::fprintf(stderr, "[%s: %d tets, %d muscles, %d markers] forward-simulating %d frames\n",
               name.c_str(), model.mesh().num_tets(), n, model.num_markers(), cfg.frames);
  std::vector<inverse::MarkerFrame> frames;
  mesh::NodeMatrix x = inverse::ShardSolver::RestState(model).x;
  mesh::NodeMatrix x_mid;
  {
    // Tight (the inverse's equilibria are looser, see DefaultNewton).
    solve::QuasistaticSolver forward(model.assembler(), ForwardNewton());
    std::mt19937 rng(7);
    std::normal_distribution<double> noise(0.0, cfg.noise_mm * 1e-3);
    for (int f = 0; f < cfg.frames; ++f) {
      const solve::NewtonSummary s = forward.Solve(a[f], theta[f], &x);
      if (s.status != solve::NewtonStatus::kConverged)
        std::fprintf(stderr, "warning: forward frame %d: %s\n", f, s.message.c_str());
      inverse::MarkerFrame m = model.markers().Positions(x);
      for (Eigen::Index i = 0; i < m.size(); ++i) m.data()[i] += noise(rng);
      frames.push_back(m);
      if (f == cfg.frames / 2) x_mid = x;
    }
  }
  // One factorization of K at a mid-sequence state: timed 3 times here and
  // once more every kFactorSampleFrames frames of every run (between frames,
  // outside their timing), and factor_s is the median of all samples, so a
  // machine whose load changes during the run skews frame_over_factor less.
  fem::StiffnessMatrix k = model.assembler().MakeStiffness();
  {
    Eigen::VectorXd forces;
    model.assembler().Evaluate(x_mid, a[cfg.frames / 2], physeme::material::HessianKind::kProjected,
                               &forces, &k);
  }
  solve::SparseCholesky chol;
  chol.Analyze(k);
  std::vector<double> factor_times, factor_cpu;
  auto sample_factor = [&]() {
    const double c0 = CpuSeconds();
    chol.Factorize(k);
    factor_cpu.push_back(CpuSeconds() - c0);
    factor_times.push_back(chol.factorize_seconds());
  };
  for (int r = 0; r < 3; ++r) sample_factor();
  constexpr int kFactorSampleFrames = 10;
  std::vector<inverse::JacobianPolicy> policies;
  if (cfg.jacobian == "exact" || cfg.jacobian == "all") policies.push_back(inverse::JacobianPolicy::kExact);
  if (cfg.jacobian == "once" || cfg.jacobian == "all") policies.push_back(inverse::JacobianPolicy::kOncePerFrame);
  if (cfg.jacobian == "reuse" || cfg.jacobian == "all")
    policies.push_back(inverse::JacobianPolicy::kReuseAcrossFrames);
  std::vector<Row> rows;
  for (const std::string& variant : cfg.variants)
  for (inverse::JacobianPolicy policy : policies) {
    const char* policy_name = policy == inverse::JacobianPolicy::kExact          ? "exact"
                              : policy == inverse::JacobianPolicy::kOncePerFrame ? "once_per_frame"
                                                                                 : "reuse_across_frames";
    inverse::InverseOptions options;
    options.jacobian_policy = policy;
    options.predict_equilibrium = cfg.predict;
    options.secant_updates = cfg.secant;
    if (cfg.max_jacobian_age >= 0) options.max_jacobian_age_frames = cfg.max_jacobian_age;
    if (cfg.lm_radius > 0) options.frame_trust_region_radius = cfg.lm_radius;
    if (variant == "previous") {
      options.secant_updates = false;
      options.frame_trust_region_radius = std::numeric_limits<double>::infinity();
      options.newton.absolute_tolerance = 3e-2;
      options.model_decrease_tolerance = 2e-2;
    } else {
      if (cfg.newton_relative_tolerance >= 0)
        options.newton.relative_tolerance = cfg.newton_relative_tolerance;
      if (cfg.newton_absolute_tolerance > 0)
        options.newton.absolute_tolerance = cfg.newton_absolute_tolerance;
      if (cfg.step_tolerance_mm >= 0) options.newton.step_tolerance = 1e-3 * cfg.step_tolerance_mm;
      if (cfg.pcg_relative_tolerance > 0)
        options.newton.pcg_relative_tolerance = cfg.pcg_relative_tolerance;
      if (cfg.chord_contraction >= 0) options.newton.chord_contraction = cfg.chord_contraction;
      if (cfg.pcg_max_iterations >= 0) options.newton.pcg_max_iterations = cfg.pcg_max_iterations;
      if (cfg.model_decrease_tolerance >= 0)
        options.model_decrease_tolerance = cfg.model_decrease_tolerance;
    }
    Row row;
    row.variant = variant;
    row.model = name;
    row.jacobian = policy_name;
    row.tets = model.mesh().num_tets();
    row.frames = cfg.frames;
    row.muscles = n;
    row.markers = model.num_markers();
    row.noise_mm = cfg.noise_mm;
    std::vector<double> seconds;
    double sq = 0;
    long visible = 0;
    long lm = 0, newton = 0, sens = 0, factors = 0;
    double activation_sq = 0;
    std::vector<inverse::InverseState> sampled;  // For equilibrium_marker_rms_mm.
    inverse::ShardSolver solver(model, options);
    std::vector<double> cpu_seconds;
    double cpu_mark = CpuSeconds();
    solver.Run(frames, std::nullopt, [&](const inverse::FrameResult& r) {
      const double cpu_frame = CpuSeconds() - cpu_mark;
      // Frame 0 starts from rest (a cold start): keep it out of the warm statistics.
      if (r.frame > 0) {
        seconds.push_back(r.seconds);
        cpu_seconds.push_back(cpu_frame);
        row.equilibrium_s += r.equilibrium_seconds / (cfg.frames - 1);
        row.sensitivity_s += r.sensitivity_seconds / (cfg.frames - 1);
        row.warm_lm_iters += static_cast<double>(r.lm_iterations) / (cfg.frames - 1);
        row.warm_newton_iters += static_cast<double>(r.newton_iterations) / (cfg.frames - 1);
        row.warm_factorizations += static_cast<double>(r.factorizations) / (cfg.frames - 1);
        activation_sq += (r.activations - a[r.frame]).squaredNorm();
      }
      if (r.status == inverse::FrameStatus::kConverged) ++row.converged;
      sq += r.marker_rms_mm * r.marker_rms_mm * r.visible_markers;
      visible += r.visible_markers;
      lm += r.lm_iterations;
      newton += r.newton_iterations;
      sens += r.sensitivity_solves;
      factors += r.factorizations;
      if (r.frame % kFactorSampleFrames == 0) {
        sample_factor();
        if (r.frame > 0 && r.status == inverse::FrameStatus::kConverged)
          sampled.push_back(solver.state());
      }
      if (cfg.per_frame)
        std::fprintf(stderr,
                     "  [%s] frame %3d: %s, %.3f s (%.2f factorizations: equilibria %.3f s, "
                     "sensitivities %.3f s), RMS %.3f mm, %d LM, %d equilibria, %d Newton, "
                     "%d sensitivity solves, %d factorizations\n",
                     policy_name, r.frame, inverse::FrameStatusName(r.status), r.seconds,
                     r.seconds / Percentile(factor_times, 0.5), r.equilibrium_seconds,
                     r.sensitivity_seconds, r.marker_rms_mm, r.lm_iterations,
                     r.equilibrium_solves, r.newton_iterations, r.sensitivity_solves,
                     r.factorizations);
      else if (r.frame % 10 == 0)
        std::fprintf(stderr, "  [%s] frame %d: %s, %.3f s, RMS %.3f mm, %d LM, %d Newton\n",
                     policy_name, r.frame, inverse::FrameStatusName(r.status), r.seconds,
                     r.marker_rms_mm, r.lm_iterations, r.newton_iterations);
      cpu_mark = CpuSeconds();  // The next frame's CPU time starts here.
      return true;
    });
    row.cpu_median_frame_s = Percentile(cpu_seconds, 0.5);
    row.cpu_factor_s = Percentile(factor_cpu, 0.5);
    row.cpu_frame_over_factor =
        row.cpu_factor_s > 0 ? row.cpu_median_frame_s / row.cpu_factor_s : 0.0;
    row.marker_rms_mm = std::sqrt(sq / std::max(1L, visible));
    row.activation_rms = std::sqrt(activation_sq / std::max(1, (cfg.frames - 1) * n));
    row.median_frame_s = Percentile(seconds, 0.5);
    row.p90_frame_s = Percentile(seconds, 0.9);
    row.factor_s = Percentile(factor_times, 0.5);
    row.frame_over_factor = row.median_frame_s / row.factor_s;
    row.lm_iters = static_cast<double>(lm) / cfg.frames;
    row.newton_iters = static_cast<double>(newton) / cfg.frames;
    row.sensitivity_solves = static_cast<double>(sens) / cfg.frames;
    row.factorizations = static_cast<double>(factors) / cfg.frames;
    // Cold: every frame from the rest state.
    std::vector<double> cold;
    const inverse::InverseState rest = inverse::ShardSolver::RestState(model);
    for (int c = 0; c < cfg.cold_frames && c < cfg.frames; ++c) {
      solver.Reset(rest);
      const int f = (c + 1) * cfg.frames / (cfg.cold_frames + 1);
      cold.push_back(solver.SolveFrame(frames[f]).seconds);
    }
    row.cold_median_frame_s = Percentile(cold, 0.5);
    row.peak_mem_mb = PeakMemoryMb();
    // After the peak is read: this solver holds a factorization of its own.
    solve::QuasistaticSolver tight(model.assembler(), ForwardNewton());
    double equilibrium_sq = 0;
    long equilibrium_markers = 0;
    for (const inverse::InverseState& state : sampled) {
      mesh::NodeMatrix exact = state.x;
      if (tight.Solve(state.activations, state.jaw, &exact).status != solve::NewtonStatus::kConverged)
        continue;
      const inverse::MarkerFrame d =
          model.markers().Positions(state.x) - model.markers().Positions(exact);
      equilibrium_sq += 1e6 * d.squaredNorm();
      equilibrium_markers += d.rows();
    }
    row.equilibrium_marker_rms_mm = std::sqrt(equilibrium_sq / std::max(1L, equilibrium_markers));
    rows.push_back(row);
  }
  return rows;
}

// --profile: wall time per call of the building blocks of a warm frame, on
// the model's equilibrium at a mid-sequence state (median of `reps` calls):
// what the per-frame counts (Newton/chord iterations, sensitivity solves)
// multiply. Printed as a table on stdout.
void Profile(const inverse::FaceModel& model, const Config& cfg) {
  const int n = model.num_muscles();
  std::vector<Eigen::VectorXd> a;
  std::vector<Eigen::Vector3d> theta;
  MakeSequence(std::max(cfg.frames, 2), n, model.jaw_limits(), &a, &theta);
  const int mid = std::max(cfg.frames, 2) / 2;
  mesh::NodeMatrix x = inverse::ShardSolver::RestState(model).x;
  solve::QuasistaticSolver solver(model.assembler(), ForwardNewton());  // Tight.
  solver.Solve(a[mid], theta[mid], &x);
  const fem::Assembler& as = model.assembler();
  fem::StiffnessMatrix k = as.MakeStiffness();
  Eigen::VectorXd f;
  solve::SparseCholesky chol;
  as.Evaluate(x, a[mid], physeme::material::HessianKind::kProjected, nullptr, &k);
  chol.Analyze(k);
  chol.Factorize(k);
  Eigen::MatrixXd unit, jawf;
  const solve::Sensitivities sens = solver.ComputeSensitivities(x, a[mid], theta[mid]);
  Eigen::MatrixXd dxdq(sens.dx_da.rows(), n + 3);
  dxdq << sens.dx_da, sens.dx_dtheta;
  Eigen::MatrixXd rhs = Eigen::MatrixXd::Random(as.num_free_dofs(), n + 3);
  Eigen::VectorXd rhs1 = rhs.col(0);
  Eigen::VectorXd dq = Eigen::VectorXd::Constant(n + 3, 1e-3);
  const int reps = 5;
  struct Item { const char* name; std::function<void()> call; };
  using physeme::material::HessianKind;
  const std::vector<Item> items = {
      {"energy+forces (kNone)", [&] { as.Evaluate(x, a[mid], HessianKind::kNone, &f, nullptr); }},
      {"energy only", [&] { as.Energy(x, a[mid]); }},
      {"forces+K projected", [&] { as.Evaluate(x, a[mid], HessianKind::kProjected, &f, &k); }},
      {"K exact", [&] { as.Evaluate(x, a[mid], HessianKind::kExact, nullptr, &k); }},
      {"K exact + sens terms", [&] { as.EvaluateWithSensitivityTerms(x, a[mid], theta[mid], HessianKind::kExact, &k, &unit, &jawf, false); }},
      {"factorize", [&] { chol.Factorize(k); }},
      {"solve 1 rhs", [&] { chol.Solve(rhs1); }},
      {"solve 42 rhs", [&] { chol.Solve(rhs); }},
      {"K*v (SpMV upper)", [&] { Eigen::VectorXd y = k.selfadjointView<Eigen::Upper>() * rhs1; (void)y; }},
      {"ComputeSensitivities", [&] { solver.ComputeSensitivities(x, a[mid], theta[mid]); }},
      {"marker Positions", [&] { model.markers().Positions(x); }},
      {"marker ChainRule", [&] { model.markers().ChainRule(x, dxdq); }},
      {"dx/dq * dq", [&] { Eigen::VectorXd d = dxdq * dq; (void)d; }},
  };
  // Chord contraction from a first-order prediction: at frame `mid`'s
  // equilibrium, K (exact or PSD-projected) is factored; frame mid + d is
  // predicted as x + (dx/dq) Δq and iterated with chord steps p = K⁻¹ f on
  // that factor. Printed: ‖f_F‖ and the largest marker error against a tight
  // equilibrium of frame mid + d, per chord step.
  const auto& free = model.mesh().free_nodes();
  for (int d : {1, 3, 6}) {
    if (mid + d >= static_cast<int>(a.size())) break;
    mesh::NodeMatrix exact = x;
    solve::QuasistaticSolver tight(model.assembler());
    tight.Solve(a[mid + d], theta[mid + d], &exact);
    const markers::MarkerMatrix m_exact = model.markers().Positions(exact);
    Eigen::VectorXd dqv(n + 3);
    dqv << a[mid + d] - a[mid], theta[mid + d] - theta[mid];
    const Eigen::VectorXd dx = dxdq * dqv;
    for (HessianKind kind : {HessianKind::kExact, HessianKind::kProjected}) {
      as.Evaluate(x, a[mid], kind, nullptr, &k);
      if (!chol.Factorize(k)) continue;
      mesh::NodeMatrix y = x + Eigen::Map<const mesh::NodeMatrix>(dx.data(), x.rows(), 3);
      as.ApplyJaw(theta[mid + d], &y);
      for (int it = 0; it < 8; ++it) {
        as.Evaluate(y, a[mid + d], HessianKind::kNone, &f, nullptr);
        const double err =
            1000 * (model.markers().Positions(y) - m_exact).rowwise().norm().maxCoeff();
        std::printf("chord %d frames ahead, %s K, step %d: |f| %.3e N, marker error %.5f mm\n", d,
                    kind == HessianKind::kExact ? "exact" : "projected", it, f.norm(), err);
        if (!std::isfinite(err) || err > 100) break;
        const Eigen::VectorXd step = chol.Solve(f);
        for (size_t j = 0; j < free.size(); ++j)
          y.row(free[j]) += step.segment<3>(3 * j).transpose();
      }
    }
  }
  std::printf("%-26s %10s   (%d tets, %d free dofs, %d muscles)\n", "call", "median_s",
              model.mesh().num_tets(), as.num_free_dofs(), n);
  for (const Item& it : items) {
    std::vector<double> t;
    for (int r = 0; r < reps; ++r) {
      const auto t0 = std::chrono::steady_clock::now();
      it.call();
      t.push_back(std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count());
    }
    std::printf("%-26s %10.4f\n", it.name, Percentile(t, 0.5));
  }
}

void PrintTable(const std::vector<Row>& rows) {
  std::printf("%-9s %-10s %-15s %7s %6s %4s %5s %8s %8s %7s %9s %9s %9s %8s %7s %7s %7s %7s %6s %9s %8s %7s %7s %6s %6s %6s %8s %8s %7s\n",
              "variant", "model", "jacobian", "tets", "frames", "mus", "noise", "rms_mm", "act_rms", "eq_mm", "median_s", "p90_s",
              "factor_s", "frm/fac", "lm", "newton", "sens", "factors", "conv", "cold_s", "peak_MB",
              "eq_s", "sens_s", "w_lm", "w_newt", "w_fac", "cpu_med", "cpu_fac", "cpu_f/f");
  for (const Row& r : rows)
    std::printf("%-9s %-10s %-15s %7d %6d %4d %5.2f %8.3f %8.4f %7.4f %9.4f %9.4f %9.4f %8.2f %7.2f %7.2f %7.2f %7.2f %6d %9.4f %8.0f %7.4f %7.4f %6.2f %6.2f %6.2f %8.4f %8.4f %7.2f\n",
                r.variant.c_str(), r.model.c_str(), r.jacobian.c_str(), r.tets, r.frames, r.muscles, r.noise_mm,
                r.marker_rms_mm, r.activation_rms, r.equilibrium_marker_rms_mm, r.median_frame_s, r.p90_frame_s, r.factor_s,
                r.frame_over_factor, r.lm_iters, r.newton_iters, r.sensitivity_solves, r.factorizations, r.converged,
                r.cold_median_frame_s, r.peak_mem_mb, r.equilibrium_s, r.sensitivity_s,
                r.warm_lm_iters, r.warm_newton_iters, r.warm_factorizations,
                r.cpu_median_frame_s, r.cpu_factor_s, r.cpu_frame_over_factor);
}

void PrintJson(const std::vector<Row>& rows) {
  std::printf("{\"rows\":[");
  for (size_t i = 0; i < rows.size(); ++i) {
    const Row& r = rows[i];
    std::printf(
        "%s{\"variant\":\"%s\",\"model\":\"%s\",\"jacobian\":\"%s\",\"tets\":%d,\"frames\":%d,\"muscles\":%d,"
        "\"markers\":%d,\"noise_mm\":%.6g,\"marker_rms_mm\":%.6g,\"activation_rms\":%.6g,"
        "\"equilibrium_marker_rms_mm\":%.6g,"
        "\"median_frame_s\":%.6g,"
        "\"p90_frame_s\":%.6g,\"factor_s\":%.6g,\"frame_over_factor\":%.6g,\"lm_iters\":%.6g,"
        "\"newton_iters\":%.6g,\"sensitivity_solves\":%.6g,\"factorizations\":%.6g,"
        "\"converged\":%d,\"cold_median_frame_s\":%.6g,\"peak_mem_mb\":%.6g,"
        "\"equilibrium_s\":%.6g,\"sensitivity_s\":%.6g,\"warm_lm_iters\":%.6g,"
        "\"warm_newton_iters\":%.6g,\"warm_factorizations\":%.6g,"
        "\"cpu_median_frame_s\":%.6g,\"cpu_factor_s\":%.6g,\"cpu_frame_over_factor\":%.6g}",
        i ? "," : "", r.variant.c_str(), r.model.c_str(), r.jacobian.c_str(), r.tets, r.frames, r.muscles, r.markers,
        r.noise_mm, r.marker_rms_mm, r.activation_rms, r.equilibrium_marker_rms_mm, r.median_frame_s, r.p90_frame_s, r.factor_s,
        r.frame_over_factor, r.lm_iters, r.newton_iters, r.sensitivity_solves, r.factorizations,
        r.converged, r.cold_median_frame_s, r.peak_mem_mb, r.equilibrium_s, r.sensitivity_s,
        r.warm_lm_iters, r.warm_newton_iters, r.warm_factorizations, r.cpu_median_frame_s,
        r.cpu_factor_s, r.cpu_frame_over_factor);
  }
  std::printf("]}\n");
}

int Usage() {
  std::fprintf(stderr,
               "usage: physeme-bench-invert [--tets N]... [--bundle PATH] [--frames F] "
               "[--muscles M] [--noise-mm S] [--jacobian exact|once|reuse|all] [--cold-frames C] "
               "[--no-predict] [--no-secant] [--max-jacobian-age A] [--frame-radius R] [--variant default|previous]... [--newton-abs-tol N] "
               "[--newton-rel-tol R] [--step-tol-mm S] [--pcg-rel-tol R] [--pcg-max-its N] "
               "[--chord C] [--model-decrease-tol T] [--profile] [--per-frame] [--output table|json]\n");
  return 2;
}

bool ParseInt(const char* s, long lo, long hi, long* out) {
  char* end = nullptr;
  const long v = std::strtol(s, &end, 10);
  if (*s == '\0' || *end != '\0' || v < lo || v > hi) return false;
  *out = v;
  return true;
}

}  // namespace

int main(int argc, char** argv) {
  Config cfg;
  for (int i = 1; i < argc; ++i) {
    const std::string arg = argv[i];
    const bool has_value = i + 1 < argc;
    long v = 0;
    if (arg == "--tets" && has_value) {
      if (!ParseInt(argv[++i], 48, 20000000, &v)) {
        std::fprintf(stderr, "error: --tets needs an integer in [48, 2e7], got '%s'\n", argv[i]);
        return 2;
      }
      cfg.sizes.push_back(static_cast<int>(v));
    } else if (arg == "--frames" && has_value) {
      if (!ParseInt(argv[++i], 2, 1000000, &v)) {
        std::fprintf(stderr, "error: --frames needs an integer ≥ 2, got '%s'\n", argv[i]);
        return 2;
      }
      cfg.frames = static_cast<int>(v);
    } else if (arg == "--muscles" && has_value) {
      if (!ParseInt(argv[++i], 1, 64, &v)) {
        std::fprintf(stderr, "error: --muscles needs an integer in [1, 64], got '%s'\n", argv[i]);
        return 2;
      }
      cfg.muscles = static_cast<int>(v);
    } else if (arg == "--cold-frames" && has_value) {
      if (!ParseInt(argv[++i], 0, 1000, &v)) {
        std::fprintf(stderr, "error: --cold-frames needs an integer in [0, 1000]\n");
        return 2;
      }
      cfg.cold_frames = static_cast<int>(v);
    } else if (arg == "--noise-mm" && has_value) {
      char* end = nullptr;
      cfg.noise_mm = std::strtod(argv[++i], &end);
      if (*end != '\0' || !(cfg.noise_mm >= 0.0 && cfg.noise_mm < 100.0)) {
        std::fprintf(stderr, "error: --noise-mm needs a number in [0, 100), got '%s'\n", argv[i]);
        return 2;
      }
    } else if (arg == "--variant" && has_value) {
      const std::string v = argv[++i];
      if (v != "default" && v != "previous") {
        std::fprintf(stderr, "error: --variant is default or previous, got '%s'\n", v.c_str());
        return 2;
      }
      cfg.variants.push_back(v);
    } else if ((arg == "--newton-rel-tol" || arg == "--newton-abs-tol" || arg == "--step-tol-mm" || arg == "--pcg-rel-tol" ||
                arg == "--model-decrease-tol" || arg == "--chord") &&
               has_value) {
      char* end = nullptr;
      const double v = std::strtod(argv[++i], &end);
      if (*end != '\0' || !(v >= 0.0 && v < 1.0)) {
        std::fprintf(stderr, "error: %s needs a number in [0, 1), got '%s'\n", arg.c_str(), argv[i]);
        return 2;
      }
      (arg == "--newton-rel-tol"   ? cfg.newton_relative_tolerance
       : arg == "--newton-abs-tol" ? cfg.newton_absolute_tolerance
       : arg == "--step-tol-mm"    ? cfg.step_tolerance_mm
       : arg == "--pcg-rel-tol"    ? cfg.pcg_relative_tolerance
       : arg == "--chord"          ? cfg.chord_contraction
                                   : cfg.model_decrease_tolerance) = v;
    } else if (arg == "--pcg-max-its" && has_value) {
      if (!ParseInt(argv[++i], 1, 10000, &v)) {
        std::fprintf(stderr, "error: --pcg-max-its needs an integer in [1, 10000], got '%s'\n", argv[i]);
        return 2;
      }
      cfg.pcg_max_iterations = static_cast<int>(v);
    } else if (arg == "--profile") {
      cfg.profile = true;
    } else if (arg == "--per-frame") {
      cfg.per_frame = true;
    } else if (arg == "--frame-radius" && i + 1 < argc) {
      cfg.lm_radius = std::atof(argv[++i]);
      if (!(cfg.lm_radius > 0.0)) {
        std::fprintf(stderr, "error: --frame-radius needs a positive number\n");
        return 2;
      }
    } else if (arg == "--max-jacobian-age" && i + 1 < argc) {
      cfg.max_jacobian_age = std::atoi(argv[++i]);
      if (cfg.max_jacobian_age < 1 || cfg.max_jacobian_age > 1000) {
        std::fprintf(stderr, "error: --max-jacobian-age needs an integer in [1, 1000]\n");
        return 2;
      }
    } else if (arg == "--no-secant") {
      cfg.secant = false;
    } else if (arg == "--no-predict") {
      cfg.predict = false;
    } else if (arg == "--bundle" && has_value) {
      cfg.bundle = argv[++i];
    } else if (arg == "--jacobian" && has_value) {
      cfg.jacobian = argv[++i];
      if (cfg.jacobian != "exact" && cfg.jacobian != "once" && cfg.jacobian != "reuse" &&
          cfg.jacobian != "all")
        return Usage();
    } else if (arg == "--output" && has_value) {
      const std::string o = argv[++i];
      if (o != "json" && o != "table") return Usage();
      cfg.json = o == "json";
    } else if (arg == "--help" || arg == "-h") {
      Usage();
      return 0;
    } else {
      return Usage();
    }
  }
  if (cfg.sizes.empty() && cfg.bundle.empty()) cfg.sizes = {10000};
  if (cfg.variants.empty()) cfg.variants = {"default"};
  if (cfg.profile && cfg.bundle.empty()) {
    std::fprintf(stderr, "error: --profile needs --bundle\n");
    return 2;
  }
  std::vector<Row> rows;
  try {
    if (!cfg.bundle.empty()) {
      const physeme::model::LoadedBundle loaded = physeme::model::ReadBundle(cfg.bundle);
      const inverse::FaceModel model = inverse::FaceModel::FromBundle(loaded.bundle);
      if (cfg.profile) {
        Profile(model, cfg);
        return 0;
      }
      for (Row& r : Measure(model, "bundle", cfg)) rows.push_back(r);
    }
    for (int n : cfg.sizes) {
      const inverse::FaceModel model = ShellModel(n, cfg.muscles);
      for (Row& r : Measure(model, "shell", cfg)) rows.push_back(r);
    }
  } catch (const std::exception& e) {
    std::fprintf(stderr, "error: %s\n", e.what());
    return 1;
  }
  if (cfg.json) {
    PrintJson(rows);
  } else {
    PrintTable(rows);
  }
  return 0;
}
