#include "simulation.h"

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstring>
#include <optional>
#include <stdexcept>
#include <string>
#include <vector>

#include "physeme/inverse/shard_solver.h"
#include "physeme/solve/newton.h"

namespace physeme::worker {
namespace {

using Clock = std::chrono::steady_clock;

v1::Envelope ReplyTo(const v1::Envelope& request) {
  v1::Envelope reply;
  reply.set_schema_version(v1::SCHEMA_VERSION_CURRENT);
  reply.set_request_id(request.request_id());
  return reply;
}

double SecondsSince(Clock::time_point start) {
  return std::chrono::duration<double>(Clock::now() - start).count();
}

template <typename T>
std::string PackLittleEndian(const T* values, size_t count) {
  static_assert(sizeof(T) == 4 || sizeof(T) == 8);
  std::string bytes(count * sizeof(T), '\0');
  std::memcpy(bytes.data(), values, bytes.size());  // x86-64 and aarch64 are little-endian
  return bytes;
}

Eigen::VectorXd Activations(const google::protobuf::RepeatedField<double>& values, int muscles,
                            const std::string& what) {
  if (values.size() != muscles)
    throw std::invalid_argument(what + " has " + std::to_string(values.size()) +
                                " activations; the model has " + std::to_string(muscles) +
                                " muscles");
  Eigen::VectorXd a(muscles);
  for (int i = 0; i < muscles; ++i) {
    if (!std::isfinite(values.Get(i)) || values.Get(i) < 0.0 || values.Get(i) > 1.0)
      throw std::invalid_argument(what + ".activations[" + std::to_string(i) + "] = " +
                                  std::to_string(values.Get(i)) + " is not in [0, 1]");
    a(i) = values.Get(i);
  }
  return a;
}

Eigen::Vector3d Jaw(const google::protobuf::RepeatedField<double>& values, const std::string& what) {
  if (values.size() != 3)
    throw std::invalid_argument(what + ".jaw needs 3 values (opening rad, left slide m, right "
                                "slide m), got " + std::to_string(values.size()));
  Eigen::Vector3d jaw(values.Get(0), values.Get(1), values.Get(2));
  if (!jaw.allFinite()) throw std::invalid_argument(what + ".jaw is not finite");
  return jaw;
}

void ApplyNewtonSettings(const v1::NewtonSettings& settings, solve::NewtonOptions* options) {
  if (settings.absolute_tolerance() > 0) options->absolute_tolerance = settings.absolute_tolerance();
  if (settings.relative_tolerance() > 0) options->relative_tolerance = settings.relative_tolerance();
  if (settings.max_iterations() > 0)
    options->max_iterations = static_cast<int>(settings.max_iterations());
  if (settings.linear_solver() == v1::NewtonSettings::CHOLESKY)
    options->linear_solver = solve::LinearSolverType::kCholesky;
  if (settings.linear_solver() == v1::NewtonSettings::PCG_PREVIOUS_FACTOR)
    options->linear_solver = solve::LinearSolverType::kPcgWithPreviousFactor;
  std::string why;
  if (!options->IsValid(&why)) throw std::invalid_argument("newton settings: " + why);
}

// Positions of a state: given, or the equilibrium of (a, θ) solved from rest.
mesh::NodeMatrix StatePositions(const inverse::FaceModel& model, const v1::SimulationState& state,
                                const Eigen::VectorXd& a, const Eigen::Vector3d& jaw,
                                solve::QuasistaticSolver* solver, const std::string& what) {
  const mesh::TetMesh& mesh = model.mesh();
  mesh::NodeMatrix x = mesh.rest_positions();
  if (!state.positions().empty()) {
    const size_t expected = static_cast<size_t>(mesh.num_nodes()) * 3 * sizeof(double);
    if (state.positions().size() != expected)
      throw std::invalid_argument(what + ".positions has " +
                                  std::to_string(state.positions().size()) + " bytes; " +
                                  std::to_string(expected) + " expected (#nodes × 3 float64)");
    std::memcpy(x.data(), state.positions().data(), expected);
    mesh::CheckPositions(mesh, x, (what + ".positions").c_str());
    return x;
  }
  solve::NewtonSummary summary = solver->Solve(a, jaw, &x);
  if (summary.status != solve::NewtonStatus::kConverged)
    throw std::invalid_argument(what + ": no equilibrium for its activations and jaw (" +
                                summary.message + ")");
  return x;
}

void FillState(const Eigen::VectorXd& a, const Eigen::Vector3d& jaw, const mesh::NodeMatrix& x,
               v1::SimulationState* state) {
  for (int i = 0; i < a.size(); ++i) state->add_activations(a(i));
  for (int k = 0; k < 3; ++k) state->add_jaw(jaw(k));
  state->set_positions(PackLittleEndian(x.data(), static_cast<size_t>(x.size())));
}

void FillSummary(const solve::NewtonSummary& s, v1::SolverSummary* out) {
  out->set_status(solve::NewtonStatusName(s.status));
  out->set_iterations(static_cast<uint32_t>(s.iterations));
  out->set_factorizations(static_cast<uint32_t>(s.factorizations));
  out->set_residual_norm(s.final_residual);
  out->set_energy(s.energy);
  out->set_seconds(s.seconds);
}


// Load steps for a change of (a, θ): the jaw nodes are moved as a rigid
// prescription, so a large jaw step distorts the tets next to them before the
// free nodes follow; steps of at most ~1.5° opening, 1 mm slide and 0.25
// activation keep every Newton solve in its basin.
int LoadSteps(const Eigen::VectorXd& da, const Eigen::Vector3d& djaw) {
  const double steps = std::max({std::abs(djaw(0)) / 0.026, std::abs(djaw(1)) / 1e-3,
                                 std::abs(djaw(2)) / 1e-3,
                                 da.size() ? da.cwiseAbs().maxCoeff() / 0.25 : 0.0, 1.0});
  return static_cast<int>(std::ceil(steps));
}

}  // namespace

solve::NewtonSummary SolveWithContinuation(solve::QuasistaticSolver* solver,
                                           const Eigen::VectorXd& from_a,
                                           const Eigen::Vector3d& from_jaw,
                                           const Eigen::VectorXd& to_a,
                                           const Eigen::Vector3d& to_jaw, mesh::NodeMatrix* x) {
  int steps = LoadSteps(to_a - from_a, to_jaw - from_jaw);
  solve::NewtonSummary total;
  const mesh::NodeMatrix start = *x;
  // On a failed step, restart from `start` with twice as many steps (3 tries).
  for (int attempt = 0; attempt < 3; ++attempt, steps *= 2) {
    *x = start;
    total = solve::NewtonSummary{};
    bool ok = true;
    for (int k = 1; k <= steps; ++k) {
      const double t = static_cast<double>(k) / steps;
      solve::NewtonSummary s = solver->Solve(from_a + t * (to_a - from_a),
                                             from_jaw + t * (to_jaw - from_jaw), x);
      total.iterations += s.iterations;
      total.factorizations += s.factorizations;
      total.seconds += s.seconds;
      total.status = s.status;
      total.message = s.message;
      total.final_residual = s.final_residual;
      total.energy = s.energy;
      if (s.status != solve::NewtonStatus::kConverged) {
        ok = false;
        break;
      }
    }
    if (ok) return total;
  }
  return total;
}

void RunForward(const inverse::FaceModel& model, const std::vector<int>& skin_nodes,
                const v1::Envelope& request, const Emit& emit) {
  const v1::Forward& forward = request.forward();
  const auto started = Clock::now();
  const int muscles = model.num_muscles();
  // Validate every frame before solving any.
  std::vector<Eigen::VectorXd> activations;
  std::vector<Eigen::Vector3d> jaws;
  for (int f = 0; f < forward.frames_size(); ++f) {
    const std::string what = "Forward.frames[" + std::to_string(f) + "]";
    activations.push_back(Activations(forward.frames(f).activations(), muscles, what));
    jaws.push_back(Jaw(forward.frames(f).jaw(), what));
  }
  // Plain Newton with a Cholesky per step by default: robust for the large
  // activation changes between arbitrary forward frames.
  solve::NewtonOptions options;
  ApplyNewtonSettings(forward.newton(), &options);
  solve::QuasistaticSolver solver(model.assembler(), options);

  mesh::NodeMatrix x = model.mesh().rest_positions();
  if (forward.has_warm_start()) {
    Eigen::VectorXd a0 = Activations(forward.warm_start().activations(), muscles,
                                     "Forward.warm_start");
    Eigen::Vector3d jaw0 = Jaw(forward.warm_start().jaw(), "Forward.warm_start");
    x = StatePositions(model, forward.warm_start(), a0, jaw0, &solver, "Forward.warm_start");
  }
  uint32_t failed = 0;
  std::vector<float> skin(skin_nodes.size() * 3);
  Eigen::VectorXd previous_a = Eigen::VectorXd::Zero(muscles);
  Eigen::Vector3d previous_jaw = Eigen::Vector3d::Zero();
  if (forward.has_warm_start()) {
    previous_a = Activations(forward.warm_start().activations(), muscles, "Forward.warm_start");
    previous_jaw = Jaw(forward.warm_start().jaw(), "Forward.warm_start");
  }
  for (size_t f = 0; f < activations.size(); ++f) {
    solve::NewtonSummary summary = SolveWithContinuation(
        &solver, previous_a, previous_jaw, activations[f], jaws[f], &x);
    previous_a = activations[f];
    previous_jaw = jaws[f];
    if (summary.status != solve::NewtonStatus::kConverged) ++failed;
    v1::Envelope reply = ReplyTo(request);
    v1::ForwardFrame* frame = reply.mutable_forward_frame();
    frame->set_frame(forward.first_frame() + static_cast<uint32_t>(f));
    markers::MarkerMatrix m = model.markers().Positions(x);
    frame->set_marker_positions(PackLittleEndian(m.data(), static_cast<size_t>(m.size())));
    for (size_t i = 0; i < skin_nodes.size(); ++i)
      for (int c = 0; c < 3; ++c) skin[3 * i + c] = static_cast<float>(x(skin_nodes[i], c));
    frame->set_skin_positions(PackLittleEndian(skin.data(), skin.size()));
    if (forward.include_nodes())
      frame->set_node_positions(PackLittleEndian(x.data(), static_cast<size_t>(x.size())));
    FillSummary(summary, frame->mutable_summary());
    emit(std::move(reply));
  }
  v1::Envelope done = ReplyTo(request);
  v1::ForwardDone* end = done.mutable_forward_done();
  end->set_frames(static_cast<uint32_t>(activations.size()));
  end->set_failed_frames(failed);
  const Eigen::VectorXd last_a =
      activations.empty() ? Eigen::VectorXd::Zero(muscles) : activations.back();
  const Eigen::Vector3d last_jaw = jaws.empty() ? Eigen::Vector3d::Zero() : jaws.back();
  FillState(last_a, last_jaw, x, end->mutable_final_state());
  for (int node : skin_nodes) end->add_skin_nodes(static_cast<uint32_t>(node));
  end->set_seconds(SecondsSince(started));
  emit(std::move(done));
}

void RunInvertShard(const inverse::FaceModel& model, const v1::Envelope& request,
                    const Emit& emit) {
  const v1::InvertShard& shard = request.invert_shard();
  const auto started = Clock::now();
  const int markers = model.num_markers();
  if (static_cast<int>(shard.marker_count()) != markers)
    throw std::invalid_argument("InvertShard.marker_count is " +
                                std::to_string(shard.marker_count()) + "; the model has " +
                                std::to_string(markers) + " markers");
  const size_t per_frame = static_cast<size_t>(markers) * 3;
  const size_t expected = static_cast<size_t>(shard.frame_count()) * per_frame * sizeof(double);
  if (shard.markers().size() != expected)
    throw std::invalid_argument("InvertShard.markers has " + std::to_string(shard.markers().size()) +
                                " bytes; frame_count × marker_count × 3 float64 = " +
                                std::to_string(expected));
  std::vector<inverse::MarkerFrame> frames(shard.frame_count(),
                                           inverse::MarkerFrame(markers, 3));
  for (uint32_t f = 0; f < shard.frame_count(); ++f)
    std::memcpy(frames[f].data(), shard.markers().data() + f * per_frame * sizeof(double),
                per_frame * sizeof(double));

  const v1::InverseSettings& s = shard.settings();
  inverse::InverseOptions options;
  if (s.temporal_activation_weight() > 0)
    options.temporal_activation_weight = s.temporal_activation_weight();
  if (s.temporal_jaw_weight() > 0) options.temporal_jaw_weight = s.temporal_jaw_weight();
  if (s.small_activation_weight() > 0)
    options.small_activation_weight = s.small_activation_weight();
  if (s.jaw_prior_weight() > 0) options.jaw_prior_weight = s.jaw_prior_weight();
  if (s.max_lm_iterations() > 0) options.max_lm_iterations = static_cast<int>(s.max_lm_iterations());
  if (s.max_marker_rms_mm() > 0) options.max_marker_rms_mm = s.max_marker_rms_mm();
  options.marker_weights.assign(s.marker_weights().begin(), s.marker_weights().end());
  options.fit_rigid_markers = s.fit_rigid_markers();
  ApplyNewtonSettings(s.newton(), &options.newton);
  std::string why;
  if (!options.IsValid(&why)) throw std::invalid_argument("InvertShard.settings: " + why);

  inverse::ShardSolver solver(model, options);
  std::optional<inverse::InverseState> warm;
  if (shard.has_warm_start()) {
    inverse::InverseState state;
    state.activations = Activations(shard.warm_start().activations(), model.num_muscles(),
                                    "InvertShard.warm_start");
    state.jaw = Jaw(shard.warm_start().jaw(), "InvertShard.warm_start");
    solve::QuasistaticSolver equilibrium(model.assembler(), options.newton);
    state.x = StatePositions(model, shard.warm_start(), state.activations, state.jaw,
                             &equilibrium, "InvertShard.warm_start");
    warm = std::move(state);
  }
  uint32_t failed = 0;
  uint32_t solved = 0;
  inverse::InverseState last = solver.Run(frames, warm, [&](const inverse::FrameResult& r) {
    v1::Envelope reply = ReplyTo(request);
    v1::InverseFrame* out = reply.mutable_inverse_frame();
    const uint32_t frame = shard.first_frame() + static_cast<uint32_t>(r.frame);
    out->set_frame(frame);
    out->set_status(inverse::FrameStatusName(r.status));
    out->set_message(r.message);
    for (int i = 0; i < r.activations.size(); ++i) out->add_activations(r.activations(i));
    for (int k = 0; k < 3; ++k) out->add_jaw(r.jaw(k));
    for (int i = 0; i < 4; ++i)
      for (int j = 0; j < 4; ++j) out->add_head_pose(r.head_pose(i, j));
    out->set_marker_rms_mm(r.marker_rms_mm);
    out->set_marker_max_mm(r.marker_max_mm);
    out->set_visible_markers(static_cast<uint32_t>(r.visible_markers));
    out->set_lm_iterations(static_cast<uint32_t>(r.lm_iterations));
    out->set_newton_iterations(static_cast<uint32_t>(r.newton_iterations));
    out->set_factorizations(static_cast<uint32_t>(r.factorizations));
    out->set_seconds(r.seconds);
    out->set_sensitivities_approximate(r.sensitivities_approximate);
    out->set_burn_in(frame < shard.commit_start());
    if (r.status != inverse::FrameStatus::kConverged) ++failed;
    ++solved;
    emit(std::move(reply));
    return true;
  });
  v1::Envelope done = ReplyTo(request);
  v1::ShardDone* end = done.mutable_shard_done();
  end->set_frames(solved);
  end->set_failed_frames(failed);
  FillState(last.activations, last.jaw, last.x, end->mutable_final_state());
  end->set_seconds(SecondsSince(started));
  end->set_stopped_early(solved < shard.frame_count());
  emit(std::move(done));
}

}  // namespace physeme::worker
