#include "simulation.h"

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstring>
#include <map>
#include <optional>
#include <stdexcept>
#include <sstream>
#include <string>
#include <vector>

#include <Eigen/Geometry>
#include <memory>

#include "contact/contact.h"
#include "inverse/contact_equilibrium.h"
#include "dynamics/dynamics.h"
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

// The activations of one frame, each within its muscle's range (the model's
// activation_lower/upper: [0, 1], or [−t, 1 − t] for a resting tone t).
Eigen::VectorXd Activations(const google::protobuf::RepeatedField<double>& values,
                            const inverse::FaceModel& model, const std::string& what) {
  const int muscles = model.num_muscles();
  if (values.size() != muscles)
    throw std::invalid_argument(what + " has " + std::to_string(values.size()) +
                                " activations; the model has " + std::to_string(muscles) +
                                " muscles");
  Eigen::VectorXd a(muscles);
  const Eigen::VectorXd& lower = model.activation_lower();
  const Eigen::VectorXd& upper = model.activation_upper();
  for (int i = 0; i < muscles; ++i) {
    const double v = values.Get(i);
    if (!std::isfinite(v) || v < lower(i) || v > upper(i)) {
      std::ostringstream s;
      s << what << ".activations[" << i << "] = " << v << " is not in [" << lower(i) << ", "
        << upper(i) << "]";
      if (lower(i) < 0.0) s << " (resting tone " << -lower(i) << ")";
      throw std::invalid_argument(s.str());
    }
    a(i) = v;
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


// --- dynamic and contact forward simulation ----------------------------------

constexpr double kDefaultDensity = 1040.0;  // kg/m³, soft tissue.

// Rest-shape teeth when the bundle has none: a copy of the lips' back surface
// (cavity triangles facing backward, against −slide_direction) set `gap`
// behind it, turned to face the lips, and closed into a solid slab
// kTeethThickness deep (a second copy further back, joined along the
// boundary), so that its signed distance is continuous everywhere: an open
// sheet drops its penalty where a lip vertex's closest point reaches the
// sheet's edge, which stalls the Newton line search when a lip is pushed
// back onto the teeth. Each triangle goes with the maxilla or the mandible,
// whichever interface node (fixed or jaw) is nearer its centre.
// Returns {upper (fixed), lower (moves with the jaw)}; either may be empty.
constexpr double kTeethThickness = 3e-3;  // m
std::vector<std::unique_ptr<contact::RigidMesh>> DeriveTeeth(const v1::ModelBundle& bundle,
                                                             const mesh::TetMesh& mesh,
                                                             const fem::JawFrame& jaw, double gap) {
  const mesh::NodeMatrix& rest = mesh.rest_positions();
  const Eigen::Vector3d forward = jaw.slide_direction.normalized();
  std::vector<std::vector<Eigen::Vector3i>> parts(2);
  for (int t = 0; 3 * t + 2 < bundle.cavity_triangles_size(); ++t) {
    const Eigen::Vector3i tri(bundle.cavity_triangles(3 * t), bundle.cavity_triangles(3 * t + 1),
                              bundle.cavity_triangles(3 * t + 2));
    const Eigen::Vector3d a = rest.row(tri(0)), b = rest.row(tri(1)), c = rest.row(tri(2));
    const Eigen::Vector3d n = (b - a).cross(c - a).normalized();
    if (n.dot(forward) > -0.5) continue;
    const Eigen::Vector3d centre = (a + b + c) / 3.0;
    double fixed = 1e300, moving = 1e300;
    for (int node : mesh.fixed_nodes()) fixed = std::min(fixed, (rest.row(node).transpose() - centre).squaredNorm());
    for (int node : mesh.jaw_nodes()) moving = std::min(moving, (rest.row(node).transpose() - centre).squaredNorm());
    parts[moving < fixed ? 1 : 0].push_back(tri);
  }
  std::vector<std::unique_ptr<contact::RigidMesh>> out(2);
  const char* names[2] = {"teeth_upper", "teeth_lower"};
  for (int p = 0; p < 2; ++p) {
    if (parts[p].empty()) continue;
    std::vector<int> index(mesh.num_nodes(), -1);
    std::vector<int> nodes;
    for (const auto& tri : parts[p])
      for (int k = 0; k < 3; ++k)
        if (index[tri(k)] < 0) {
          index[tri(k)] = static_cast<int>(nodes.size());
          nodes.push_back(tri(k));
        }
    const int n = static_cast<int>(nodes.size());
    // Front faces, reversed: facing the lips.
    std::vector<Eigen::Vector3i> faces;
    for (const auto& tri : parts[p]) faces.emplace_back(index[tri(0)], index[tri(2)], index[tri(1)]);
    // Boundary edges (used once), in the front faces' direction.
    std::map<std::pair<int, int>, int> uses;
    for (const auto& f : faces)
      for (int k = 0; k < 3; ++k) uses[{std::min(f(k), f((k + 1) % 3)), std::max(f(k), f((k + 1) % 3))}] += 1;
    std::vector<std::pair<int, int>> boundary;
    for (const auto& f : faces)
      for (int k = 0; k < 3; ++k) {
        const int i = f(k), j = f((k + 1) % 3);
        if (uses[{std::min(i, j), std::max(i, j)}] == 1) boundary.emplace_back(i, j);
      }
    const size_t front = faces.size();
    for (size_t t = 0; t < front; ++t)  // Back faces: facing away from the lips.
      faces.emplace_back(faces[t](0) + n, faces[t](2) + n, faces[t](1) + n);
    for (const auto& [i, j] : boundary) {  // Side walls.
      faces.emplace_back(j, i, i + n);
      faces.emplace_back(j, i + n, j + n);
    }
    Eigen::Matrix<double, Eigen::Dynamic, 3> v(2 * n, 3);
    for (int i = 0; i < n; ++i) {
      v.row(i) = rest.row(nodes[i]) - gap * forward.transpose();
      v.row(n + i) = rest.row(nodes[i]) - (gap + kTeethThickness) * forward.transpose();
    }
    Eigen::Matrix<int, Eigen::Dynamic, 3> f(faces.size(), 3);
    for (size_t i = 0; i < faces.size(); ++i) f.row(i) = faces[i].transpose();
    out[p] = std::make_unique<contact::RigidMesh>(names[p], std::move(v), std::move(f));
  }
  return out;
}

// Surface nodes inside a rigid mesh at rest (pose identity): they never touch it.
std::vector<int> InsideAtRest(const contact::RigidMesh& rigid, const mesh::TetMesh& mesh,
                              const std::vector<int>& surface_nodes) {
  std::vector<int> out;
  for (int v : surface_nodes) {
    const Eigen::Vector3d y = mesh.rest_positions().row(v).transpose();
    if (rigid.box().exteriorDistance(y) > 0.0) continue;
    const contact::RigidMesh::Distance d = rigid.SignedDistance(y);
    if (d.valid && d.phi < 0.0) out.push_back(v);
  }
  return out;
}

// The contact surface of a bundle: skin + cavity triangles.
mesh::TriangleMatrix ContactSurface(const v1::ModelBundle& bundle) {
  const int skin = bundle.skin_triangles_size() / 3, cavity = bundle.cavity_triangles_size() / 3;
  mesh::TriangleMatrix surface(skin + cavity, 3);
  for (int k = 0; k < 3 * skin; ++k) surface(k / 3, k % 3) = bundle.skin_triangles(k);
  for (int k = 0; k < 3 * cavity; ++k) surface(skin + k / 3, k % 3) = bundle.cavity_triangles(k);
  return surface;
}

// ContactSettings (0 = default) as options; `what` names the field in errors.
contact::ContactOptions ContactOptionsFrom(const v1::ContactSettings& cs, const std::string& what) {
  contact::ContactOptions co;
  if (cs.stiffness_pa_per_m2() > 0) co.stiffness = cs.stiffness_pa_per_m2();
  if (cs.max_depth_m() > 0) co.max_depth = cs.max_depth_m();
  co.self_contact = cs.self_contact();
  std::string why;
  if (!co.IsValid(&why)) throw std::invalid_argument(what + ": " + why);
  return co;
}

// The derived teeth (with cs.teeth, else none) and the surface nodes inside them at rest.
inverse::Teeth MakeTeeth(const v1::ModelBundle& bundle, const mesh::TetMesh& mesh,
                         const fem::JawFrame& jaw, const v1::ContactSettings& cs,
                         const mesh::TriangleMatrix& surface) {
  inverse::Teeth teeth;
  if (!cs.teeth()) return teeth;
  std::vector<std::unique_ptr<contact::RigidMesh>> derived =
      DeriveTeeth(bundle, mesh, jaw, cs.teeth_gap_m() > 0 ? cs.teeth_gap_m() : 3e-4);
  std::vector<int> nodes(surface.data(), surface.data() + surface.size());
  std::sort(nodes.begin(), nodes.end());
  nodes.erase(std::unique(nodes.begin(), nodes.end()), nodes.end());
  teeth.upper = std::move(derived[0]);
  teeth.lower = std::move(derived[1]);
  if (teeth.upper) teeth.upper_ignored = InsideAtRest(*teeth.upper, mesh, nodes);
  if (teeth.lower) teeth.lower_ignored = InsideAtRest(*teeth.lower, mesh, nodes);
  return teeth;
}

struct ObjectTrack {
  std::unique_ptr<contact::RigidMesh> mesh;
  std::vector<Eigen::Isometry3d> poses;  // One or one per frame.
  bool on_jaw = false;

  // Pose at frame position s ∈ [f − 1, f] (linear translation, slerp rotation).
  Eigen::Isometry3d At(double s) const {
    if (poses.size() == 1) return poses[0];
    const int last = static_cast<int>(poses.size()) - 1;
    s = std::clamp(s, 0.0, static_cast<double>(last));
    const int i = std::min(static_cast<int>(std::floor(s)), last - 1 < 0 ? 0 : last - 1);
    const double u = s - i;
    const Eigen::Isometry3d& p0 = poses[i];
    const Eigen::Isometry3d& p1 = poses[std::min(i + 1, last)];
    Eigen::Isometry3d out = Eigen::Isometry3d::Identity();
    const Eigen::Quaterniond q0(p0.linear()), q1(p1.linear());
    out.linear() = q0.slerp(u, q1).toRotationMatrix();
    out.translation() = (1 - u) * p0.translation() + u * p1.translation();
    return out;
  }
};

std::vector<ObjectTrack> ReadObjects(const v1::Forward& forward) {
  std::vector<ObjectTrack> out;
  for (int i = 0; i < forward.objects_size(); ++i) {
    const v1::RigidObject& o = forward.objects(i);
    const std::string what = "Forward.objects[" + std::to_string(i) + "]";
    if (o.vertices_size() % 3 != 0 || o.triangles_size() % 3 != 0)
      throw std::invalid_argument(what + ": vertices and triangles need 3 values each");
    Eigen::Matrix<double, Eigen::Dynamic, 3> v(o.vertices_size() / 3, 3);
    for (int k = 0; k < o.vertices_size(); ++k) v(k / 3, k % 3) = o.vertices(k);
    Eigen::Matrix<int, Eigen::Dynamic, 3> f(o.triangles_size() / 3, 3);
    for (int k = 0; k < o.triangles_size(); ++k) f(k / 3, k % 3) = o.triangles(k);
    ObjectTrack track;
    try {
      track.mesh = std::make_unique<contact::RigidMesh>(o.name().empty() ? what : o.name(),
                                                        std::move(v), std::move(f));
    } catch (const std::invalid_argument& e) {
      throw std::invalid_argument(what + ": " + e.what());
    }
    const int poses = o.poses_size() / 16;
    if (o.poses_size() % 16 != 0 || (poses != 1 && poses != forward.frames_size()))
      throw std::invalid_argument(what + ".poses has " + std::to_string(o.poses_size()) +
                                  " values; 16 (one pose) or 16 × #frames = " +
                                  std::to_string(16 * forward.frames_size()) + " expected");
    for (int p = 0; p < poses; ++p) {
      Eigen::Matrix4d m;
      for (int r = 0; r < 4; ++r)
        for (int c = 0; c < 4; ++c) m(r, c) = o.poses(16 * p + 4 * r + c);
      const Eigen::Matrix3d rot = m.topLeftCorner<3, 3>();
      if (!m.allFinite() || (rot.transpose() * rot - Eigen::Matrix3d::Identity()).norm() > 1e-6 ||
          rot.determinant() < 0.0 || m.row(3).transpose() != Eigen::Vector4d(0, 0, 0, 1))
        throw std::invalid_argument(what + ".poses[" + std::to_string(p) +
                                    "] is not a rigid transform (rotation, translation, last row 0 0 0 1)");
      Eigen::Isometry3d pose = Eigen::Isometry3d::Identity();
      pose.linear() = rot;
      pose.translation() = m.topRightCorner<3, 1>();
      track.poses.push_back(pose);
    }
    track.on_jaw = o.attached_to() == v1::RigidObject::JAW;
    out.push_back(std::move(track));
  }
  return out;
}

void RunDynamicForward(const inverse::FaceModel& model, const v1::ModelBundle& bundle,
                       const std::vector<int>& skin_nodes, const v1::Envelope& request,
                       const Emit& emit, const std::vector<Eigen::VectorXd>& activations,
                       const std::vector<Eigen::Vector3d>& jaws) {
  const v1::Forward& forward = request.forward();
  const auto started = Clock::now();
  const mesh::TetMesh& mesh = model.mesh();
  const int muscles = model.num_muscles();
  dynamics::DynamicsOptions options;
  switch (forward.mode()) {
    case v1::Forward::BACKWARD_EULER: options.integrator = dynamics::Integrator::kBackwardEuler; break;
    case v1::Forward::NEWMARK: options.integrator = dynamics::Integrator::kNewmark; break;
    case v1::Forward::QUASISTATIC: options.integrator = dynamics::Integrator::kStatic; break;
    default: throw std::invalid_argument("Forward.mode " + std::to_string(forward.mode()) + " is unknown");
  }
  const bool dynamic = options.integrator != dynamics::Integrator::kStatic;
  if (dynamic && !(forward.frame_interval_s() > 0.0 && std::isfinite(forward.frame_interval_s())))
    throw std::invalid_argument("Forward.frame_interval_s must be > 0 s for a dynamic mode");
  if (forward.substeps() > 1000) throw std::invalid_argument("Forward.substeps must be ≤ 1000");
  const int substeps = forward.substeps() ? static_cast<int>(forward.substeps()) : 4;
  const v1::DynamicsSettings& ds = forward.dynamics();
  if (ds.has_rayleigh_mass_per_s()) options.rayleigh_mass = ds.rayleigh_mass_per_s();
  if (ds.has_rayleigh_stiffness_s()) options.rayleigh_stiffness = ds.rayleigh_stiffness_s();
  ApplyNewtonSettings(forward.newton(), &options.newton);
  std::string why;
  if (!options.IsValid(&why)) throw std::invalid_argument("Forward.dynamics: " + why);
  const double default_density = ds.default_density_kg_m3() > 0 ? ds.default_density_kg_m3() : kDefaultDensity;
  std::vector<double> density;
  for (const v1::Material& m : bundle.materials())
    density.push_back(m.density_kg_m3() > 0 ? m.density_kg_m3() : default_density);
  while (static_cast<int>(density.size()) < mesh.num_materials()) density.push_back(default_density);

  // Contact.
  const bool with_contact = forward.has_contact() || forward.objects_size() > 0;
  const v1::ContactSettings& cs = forward.contact();
  std::vector<ObjectTrack> objects = ReadObjects(forward);
  inverse::Teeth teeth;
  std::unique_ptr<contact::SurfaceContact> contact;
  if (with_contact) {
    const mesh::TriangleMatrix surface = ContactSurface(bundle);
    contact = std::make_unique<contact::SurfaceContact>(
        mesh, surface, ContactOptionsFrom(cs, "Forward.contact"));
    teeth = MakeTeeth(bundle, mesh, model.assembler().jaw(), cs, surface);
  }
  // Obstacles at frame position s (frame index, fractional) and jaw θ.
  auto place = [&](double s, const Eigen::Vector3d& theta) {
    if (!contact) return;
    std::vector<contact::Obstacle> obstacles;
    const Eigen::Isometry3d jaw = fem::JawTransform(model.assembler().jaw(), theta);
    // The derived teeth copy the lips' back surface: only the lips' vertices touch them.
    if (teeth.upper)
      obstacles.push_back({teeth.upper.get(), Eigen::Isometry3d::Identity(), false, &teeth.upper_ignored});
    if (teeth.lower) obstacles.push_back({teeth.lower.get(), jaw, false, &teeth.lower_ignored});
    for (const ObjectTrack& o : objects)
      obstacles.push_back({o.mesh.get(), o.on_jaw ? jaw * o.At(s) : o.At(s)});
    contact->SetObstacles(std::move(obstacles));
  };

  dynamics::DynamicSolver solver(model.assembler(), dynamics::LumpedMass(mesh, density), options,
                                 contact.get());
  // Start: warm start (or rest), at rest velocity.
  Eigen::VectorXd previous_a = Eigen::VectorXd::Zero(muscles);
  Eigen::Vector3d previous_jaw = Eigen::Vector3d::Zero();
  mesh::NodeMatrix x = mesh.rest_positions();
  if (forward.has_warm_start()) {
    previous_a = Activations(forward.warm_start().activations(), model, "Forward.warm_start");
    previous_jaw = Jaw(forward.warm_start().jaw(), "Forward.warm_start");
    solve::QuasistaticSolver statics(model.assembler(), options.newton);
    x = StatePositions(model, forward.warm_start(), previous_a, previous_jaw, &statics,
                       "Forward.warm_start");
  }
  const mesh::NodeMatrix zero = mesh::NodeMatrix::Zero(mesh.num_nodes(), 3);
  solver.Reset(x, zero, previous_a);
  if (ds.start_at_first_frame_equilibrium() && !activations.empty()) {
    // Quasistatic load steps (with contact) to frames[0], then at rest there.
    solver.set_integrator(dynamics::Integrator::kStatic);
    const int steps = LoadSteps(activations[0] - previous_a, jaws[0] - previous_jaw);
    for (int k = 1; k <= steps; ++k) {
      const double u = static_cast<double>(k) / steps;
      const Eigen::Vector3d theta = previous_jaw + u * (jaws[0] - previous_jaw);
      place(0.0, theta);
      const dynamics::StepSummary s =
          solver.Step(previous_a + u * (activations[0] - previous_a), theta, 0.0);
      if (s.newton.status != solve::NewtonStatus::kConverged)
        throw std::invalid_argument("Forward.dynamics.start_at_first_frame_equilibrium: no "
                                    "equilibrium for frames[0] (" + s.newton.message + ")");
    }
    solver.set_integrator(options.integrator);
    previous_a = activations[0];
    previous_jaw = jaws[0];
    solver.Reset(solver.positions(), zero, previous_a);
  }

  // One time step from frame position s0 to s1 (the inputs interpolated
  // between frame f − 1 and f); halved up to 3 times when Newton fails.
  struct Totals {
    solve::NewtonSummary newton;
    dynamics::StepSummary last;
    int steps = 0;
    bool failed = false;
  };
  std::function<void(const Eigen::VectorXd&, const Eigen::Vector3d&, const Eigen::VectorXd&,
                     const Eigen::Vector3d&, double, double, double, int, Totals*)>
      advance = [&](const Eigen::VectorXd& a0, const Eigen::Vector3d& j0, const Eigen::VectorXd& a1,
                    const Eigen::Vector3d& j1, double u0, double u1, double frame, int depth,
                    Totals* totals) {
        const Eigen::VectorXd a = a0 + u1 * (a1 - a0);
        const Eigen::Vector3d theta = j0 + u1 * (j1 - j0);
        place(frame - 1.0 + u1, theta);
        const double h = (u1 - u0) * forward.frame_interval_s();
        dynamics::StepSummary step = solver.Step(a, theta, h);
        solve::NewtonSummary& t = totals->newton;
        t.iterations += step.newton.iterations;
        t.factorizations += step.newton.factorizations;
        t.seconds += step.newton.seconds;
        t.factor_seconds += step.newton.factor_seconds;
        t.final_residual = step.newton.final_residual;
        t.status = step.newton.status;
        t.message = step.newton.message;
        if (step.newton.status == solve::NewtonStatus::kConverged) {
          totals->steps += 1;
          totals->last = step;
          return;
        }
        if (depth >= 3) {
          totals->failed = true;
          totals->last = step;
          return;
        }
        const double mid = 0.5 * (u0 + u1);
        advance(a0, j0, a1, j1, u0, mid, frame, depth + 1, totals);
        if (!totals->failed) advance(a0, j0, a1, j1, mid, u1, frame, depth + 1, totals);
      };

  uint32_t failed = 0;
  std::vector<float> skin(skin_nodes.size() * 3);
  for (size_t f = 0; f < activations.size(); ++f) {
    Totals totals;
    const int steps = dynamic ? substeps : LoadSteps(activations[f] - previous_a, jaws[f] - previous_jaw);
    for (int k = 1; k <= steps && !totals.failed; ++k)
      advance(previous_a, previous_jaw, activations[f], jaws[f], static_cast<double>(k - 1) / steps,
              static_cast<double>(k) / steps, static_cast<double>(f), 0, &totals);
    previous_a = activations[f];
    previous_jaw = jaws[f];
    if (totals.failed) {
      ++failed;
      totals.newton.status = totals.last.newton.status;
    } else {
      totals.newton.status = solve::NewtonStatus::kConverged;
    }
    const mesh::NodeMatrix& xf = solver.positions();
    v1::Envelope reply = ReplyTo(request);
    v1::ForwardFrame* frame = reply.mutable_forward_frame();
    frame->set_frame(forward.first_frame() + static_cast<uint32_t>(f));
    markers::MarkerMatrix m = model.markers().Positions(xf);
    frame->set_marker_positions(PackLittleEndian(m.data(), static_cast<size_t>(m.size())));
    for (size_t i = 0; i < skin_nodes.size(); ++i)
      for (int c = 0; c < 3; ++c) skin[3 * i + c] = static_cast<float>(xf(skin_nodes[i], c));
    frame->set_skin_positions(PackLittleEndian(skin.data(), skin.size()));
    if (forward.include_nodes())
      frame->set_node_positions(PackLittleEndian(xf.data(), static_cast<size_t>(xf.size())));
    totals.newton.energy = totals.last.elastic_energy;
    FillSummary(totals.newton, frame->mutable_summary());
    if (totals.failed) frame->mutable_summary()->set_status(solve::NewtonStatusName(totals.newton.status));
    frame->set_kinetic_energy_j(solver.KineticEnergy());
    frame->set_max_penetration_m(totals.last.contact.max_penetration);
    frame->set_active_contacts(static_cast<uint32_t>(totals.last.contact.active));
    frame->set_time_steps(static_cast<uint32_t>(totals.steps));
    frame->set_factor_seconds(totals.newton.factor_seconds);
    emit(std::move(reply));
  }
  v1::Envelope done = ReplyTo(request);
  v1::ForwardDone* end = done.mutable_forward_done();
  end->set_frames(static_cast<uint32_t>(activations.size()));
  end->set_failed_frames(failed);
  FillState(previous_a, previous_jaw, solver.positions(), end->mutable_final_state());
  for (int node : skin_nodes) end->add_skin_nodes(static_cast<uint32_t>(node));
  end->set_seconds(SecondsSince(started));
  emit(std::move(done));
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
      total.factor_seconds += s.factor_seconds;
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

// Start of a frame of a smooth sequence: x + (x − x_before), the linear
// extrapolation of the last two solutions, if its energy under the new frame's
// load is lower than that of x itself (so a turning or jumping signal keeps
// the plain warm start). Halves the Newton iterations of a 60–120 Hz sequence.
static void PredictLinearly(const fem::Assembler& assembler, const mesh::NodeMatrix& x_before,
                     const Eigen::VectorXd& a, const Eigen::Vector3d& jaw, mesh::NodeMatrix* x) {
  mesh::NodeMatrix predicted = 2.0 * (*x) - x_before;
  mesh::NodeMatrix plain = *x;
  assembler.ApplyJaw(jaw, &predicted);
  assembler.ApplyJaw(jaw, &plain);
  const double e_predicted =
      assembler.Evaluate(predicted, a, material::HessianKind::kNone, nullptr, nullptr).energy;
  const double e_plain =
      assembler.Evaluate(plain, a, material::HessianKind::kNone, nullptr, nullptr).energy;
  if (std::isfinite(e_predicted) && e_predicted < e_plain) *x = std::move(predicted);
}

void RunForward(const inverse::FaceModel& model, const v1::ModelBundle& bundle,
                const std::vector<int>& skin_nodes, const v1::Envelope& request,
                const Emit& emit) {
  const v1::Forward& forward = request.forward();
  const auto started = Clock::now();
  const int muscles = model.num_muscles();
  // Validate every frame before solving any.
  std::vector<Eigen::VectorXd> activations;
  std::vector<Eigen::Vector3d> jaws;
  for (int f = 0; f < forward.frames_size(); ++f) {
    const std::string what = "Forward.frames[" + std::to_string(f) + "]";
    activations.push_back(Activations(forward.frames(f).activations(), model, what));
    jaws.push_back(Jaw(forward.frames(f).jaw(), what));
  }
  // Dynamics or contact: the time-stepping path (quasistatic results
  // without contact stay those of the load-step continuation below).
  if (forward.mode() != v1::Forward::QUASISTATIC || forward.has_contact() ||
      forward.objects_size() > 0) {
    RunDynamicForward(model, bundle, skin_nodes, request, emit, activations, jaws);
    return;
  }
  // Newton with a Cholesky per step by default: robust for the large
  // activation changes between arbitrary forward frames. Frames are usually a
  // time sequence, so steps first try the previous factorization (chord steps,
  // kept only when they contract the residual and lower the energy).
  solve::NewtonOptions options;
  options.chord_contraction = 0.5;
  ApplyNewtonSettings(forward.newton(), &options);
  solve::QuasistaticSolver solver(model.assembler(), options);

  mesh::NodeMatrix x = model.mesh().rest_positions();
  if (forward.has_warm_start()) {
    Eigen::VectorXd a0 = Activations(forward.warm_start().activations(), model,
                                     "Forward.warm_start");
    Eigen::Vector3d jaw0 = Jaw(forward.warm_start().jaw(), "Forward.warm_start");
    x = StatePositions(model, forward.warm_start(), a0, jaw0, &solver, "Forward.warm_start");
  }
  uint32_t failed = 0;
  std::vector<float> skin(skin_nodes.size() * 3);
  Eigen::VectorXd previous_a = Eigen::VectorXd::Zero(muscles);
  Eigen::Vector3d previous_jaw = Eigen::Vector3d::Zero();
  if (forward.has_warm_start()) {
    previous_a = Activations(forward.warm_start().activations(), model, "Forward.warm_start");
    previous_jaw = Jaw(forward.warm_start().jaw(), "Forward.warm_start");
  }
  mesh::NodeMatrix before_previous;  // The solution two frames back, once there is one.
  for (size_t f = 0; f < activations.size(); ++f) {
    const mesh::NodeMatrix previous_x = x;
    if (f >= 2 && LoadSteps(activations[f] - previous_a, jaws[f] - previous_jaw) == 1)
      PredictLinearly(model.assembler(), before_previous, activations[f], jaws[f], &x);
    solve::NewtonSummary summary = SolveWithContinuation(
        &solver, previous_a, previous_jaw, activations[f], jaws[f], &x);
    before_previous = previous_x;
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
    frame->set_factor_seconds(summary.factor_seconds);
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

void RunInvertShard(const inverse::FaceModel& model, const v1::ModelBundle& bundle,
                    const v1::Envelope& request, const Emit& emit) {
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
  // 0 = default; a negative or NaN one is refused by IsValid below.
  if (s.function_tolerance() != 0) options.function_tolerance = s.function_tolerance();
  if (s.start_trials_at_last_iterate()) options.predict_equilibrium = false;
  options.marker_weights.assign(s.marker_weights().begin(), s.marker_weights().end());
  options.fit_rigid_markers = s.fit_rigid_markers();
  switch (s.jacobian_policy()) {
    case v1::InverseSettings::EXACT:
      options.jacobian_policy = inverse::JacobianPolicy::kExact;
      break;
    case v1::InverseSettings::ONCE_PER_FRAME:
      options.jacobian_policy = inverse::JacobianPolicy::kOncePerFrame;
      break;
    case v1::InverseSettings::REUSE_ACROSS_FRAMES:
      options.jacobian_policy = inverse::JacobianPolicy::kReuseAcrossFrames;
      break;
    case v1::InverseSettings::JACOBIAN_POLICY_DEFAULT:
      break;
    default:
      throw std::invalid_argument("InvertShard.settings.jacobian_policy: unknown value " +
                                  std::to_string(s.jacobian_policy()));
  }
  ApplyNewtonSettings(s.newton(), &options.newton);
  std::string why;
  if (!options.IsValid(&why)) throw std::invalid_argument("InvertShard.settings: " + why);

  std::unique_ptr<inverse::Equilibrium> equilibrium;
  if (s.has_contact()) {
    const mesh::TriangleMatrix surface = ContactSurface(bundle);
    equilibrium = std::make_unique<inverse::ContactEquilibrium>(
        model, surface, ContactOptionsFrom(s.contact(), "InvertShard.settings.contact"),
        MakeTeeth(bundle, model.mesh(), model.assembler().jaw(), s.contact(), surface),
        options.newton);
  }
  inverse::ShardSolver solver(model, options, std::move(equilibrium));
  std::optional<inverse::InverseState> warm;
  if (shard.has_warm_start()) {
    inverse::InverseState state;
    state.activations = Activations(shard.warm_start().activations(), model,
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
    if (shard.include_states() && r.x.rows() > 0)
      FillState(r.activations, r.jaw, r.x, out->mutable_state());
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
