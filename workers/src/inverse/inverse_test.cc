#include <gtest/gtest.h>

#include <Eigen/Cholesky>
#include <Eigen/Geometry>
#include <cmath>
#include <cstdio>
#include <functional>
#include <limits>
#include <map>
#include <random>

#include "../model/test_spec.h"  // The model module's small anatomy spec.
#include "physeme/inverse/face_model.h"
#include "physeme/model/anatomy_spec.h"
#include "physeme/model/builder.h"
#include "inverse/contact_equilibrium.h"
#include "physeme/fem/jaw.h"
#include "physeme/inverse/shard_solver.h"
#include "physeme/mesh/generators.h"
#include "physeme/solve/newton.h"

namespace physeme::inverse {
namespace {

constexpr double kNaN = std::numeric_limits<double>::quiet_NaN();
constexpr int kMuscles = 4;
constexpr double kNoiseMm = 0.5;  // Per-axis σ of the marker noise.

// The coarse shell (~2.5k tets, 2 layers through the thickness, 4 muscle bands
// tiling the outer layer). All its tets are muscle or passive exactly as in
// the generator.
mesh::TetMeshInput CoarseInput() {
  mesh::FaceShellOptions o;
  o.target_tets = 2500;
  o.num_muscles = kMuscles;
  o.muscle_band_fraction = 0.25;
  return mesh::MakeFaceShell(o);
}

// 1 → 8 red refinement (edge midpoints; the inner octahedron split along
// one diagonal): the same piecewise-linear geometry, the same muscle regions
// and fibers, 8× the tets. Midpoints of fixed–fixed (jaw–jaw) edges are fixed
// (jaw); every other new node is free.
mesh::TetMeshInput Refine(const mesh::TetMeshInput& in) {
  const int n0 = static_cast<int>(in.rest_positions.rows());
  std::vector<signed char> role(n0, 0);
  for (int v : in.fixed_nodes) role[v] = 1;
  for (int v : in.jaw_nodes) role[v] = 2;
  std::map<std::pair<int, int>, int> mid;
  std::vector<Eigen::RowVector3d> extra;
  mesh::TetMeshInput out;
  out.fixed_nodes = in.fixed_nodes;
  out.jaw_nodes = in.jaw_nodes;
  auto midpoint = [&](int a, int b) {
    const auto key = std::minmax(a, b);
    auto it = mid.find(key);
    if (it != mid.end()) return it->second;
    const int id = n0 + static_cast<int>(extra.size());
    extra.push_back(0.5 * (in.rest_positions.row(a) + in.rest_positions.row(b)));
    if (role[a] == role[b] && role[a] == 1) out.fixed_nodes.push_back(id);
    if (role[a] == role[b] && role[a] == 2) out.jaw_nodes.push_back(id);
    mid.emplace(key, id);
    return id;
  };
  const Eigen::Index nt = in.tets.rows();
  out.tets.resize(8 * nt, 4);
  out.muscle_ids.resize(8 * nt);
  out.material_ids.resize(8 * nt);
  out.fibers.resize(8 * nt, 3);
  for (Eigen::Index t = 0; t < nt; ++t) {
    const int v0 = in.tets(t, 0), v1 = in.tets(t, 1), v2 = in.tets(t, 2), v3 = in.tets(t, 3);
    const int m01 = midpoint(v0, v1), m02 = midpoint(v0, v2), m03 = midpoint(v0, v3),
              m12 = midpoint(v1, v2), m13 = midpoint(v1, v3), m23 = midpoint(v2, v3);
    const int children[8][4] = {{v0, m01, m02, m03},   {m01, v1, m12, m13},  {m02, m12, v2, m23},
                                {m03, m13, m23, v3},   {m02, m13, m01, m03}, {m02, m13, m03, m23},
                                {m02, m13, m23, m12}, {m02, m13, m12, m01}};
    for (int c = 0; c < 8; ++c) {
      const Eigen::Index r = 8 * t + c;
      for (int k = 0; k < 4; ++k) out.tets(r, k) = children[c][k];
      out.muscle_ids[r] = in.muscle_ids[t];
      out.material_ids[r] = in.material_ids.empty() ? 0 : in.material_ids[t];
      out.fibers.row(r) = in.fibers.row(t);
    }
  }
  out.rest_positions.resize(n0 + extra.size(), 3);
  out.rest_positions.topRows(n0) = in.rest_positions;
  for (size_t i = 0; i < extra.size(); ++i) out.rest_positions.row(n0 + i) = extra[i];
  std::sort(out.fixed_nodes.begin(), out.fixed_nodes.end());
  std::sort(out.jaw_nodes.begin(), out.jaw_nodes.end());
  return out;
}

fem::Materials TestMaterials() {
  fem::Materials m;
  m.muscles.resize(kMuscles);
  for (auto& f : m.muscles) f.sigma_max = 1.5e5;  // Millimetre-scale marker motion.
  return m;
}

fem::JawFrame TestJaw() {
  fem::JawFrame j;
  j.tmj_point = Eigen::Vector3d(0.0, 0.02, -0.03);
  j.tmj_axis = Eigen::Vector3d::UnitX();
  j.slide_direction = Eigen::Vector3d::UnitZ();
  j.condyle_distance = 0.1;
  return j;
}

JawLimits TestLimits() {
  JawLimits l;
  l.lower = Eigen::Vector3d(-0.02, -0.002, -0.002);
  l.upper = Eigen::Vector3d(0.15, 0.004, 0.004);
  return l;
}

// Marker points (model frame, m): a 10 × 7 grid over the coarse mesh's outer
// skin, 2 mm off it, plus 5 rigid markers on fixed (skull) triangles of the
// inner surface.
struct MarkerPoints {
  markers::MarkerMatrix points;
  std::vector<bool> rigid;
};

MarkerPoints MakeMarkerPoints(const mesh::TetMesh& coarse) {
  const mesh::NodeMatrix& x = coarse.rest_positions();
  const mesh::TriangleMatrix& tri = coarse.surface_triangles();
  const Eigen::Vector3d axes(0.07, 0.09, 0.08);
  auto rho = [&](int t) {
    double r = 0;
    for (int k = 0; k < 3; ++k) r += x.row(tri(t, k)).transpose().cwiseQuotient(axes).norm() / 3.0;
    return r;
  };
  std::vector<int> outer, inner_fixed;
  for (Eigen::Index t = 0; t < tri.rows(); ++t) {
    if (rho(t) > 1.11) outer.push_back(t);
    bool fixed = true;
    for (int k = 0; k < 3; ++k) fixed = fixed && coarse.role(tri(t, k)) == mesh::NodeRole::kFixed;
    if (fixed) inner_fixed.push_back(t);
  }
  mesh::TriangleMatrix outer_tri(outer.size(), 3);
  for (size_t i = 0; i < outer.size(); ++i) outer_tri.row(i) = tri.row(outer[i]);
  MarkerPoints mp;
  const int nu = 10, nv = 7;
  mp.points.resize(nu * nv + 5, 3);
  for (int j = 0, i = 0; j < nv; ++j)
    for (int k = 0; k < nu; ++k, ++i) {
      const double u = 1.0 * (2.0 * (k + 0.5) / nu - 1.0), v = 0.6 * (2.0 * (j + 0.5) / nv - 1.0);
      const Eigen::Vector3d guess(0.082 * std::cos(v) * std::sin(u), 0.102 * std::sin(v),
                                  0.092 * std::cos(v) * std::cos(u));
      // Foot on the coarse skin, then 2 mm along its normal.
      const markers::EmbeddedMarker e =
          markers::EmbedPoints(x, outer_tri, guess.transpose())[0];
      const Eigen::Vector3d a = x.row(e.nodes(0)).transpose(), b = x.row(e.nodes(1)).transpose(),
                            c = x.row(e.nodes(2)).transpose();
      const Eigen::Vector3d foot = e.barycentric(0) * a + e.barycentric(1) * b + e.barycentric(2) * c;
      mp.points.row(i) = (foot + 0.002 * (b - a).cross(c - a).normalized()).transpose();
    }
  for (int r = 0; r < 5; ++r) {
    const int t = inner_fixed[(r * 7919) % inner_fixed.size()];
    mp.points.row(nu * nv + r) =
        ((x.row(tri(t, 0)) + x.row(tri(t, 1)) + x.row(tri(t, 2))) / 3.0);
  }
  mp.rigid.assign(nu * nv + 5, false);
  for (int r = 0; r < 5; ++r) mp.rigid[nu * nv + r] = true;
  return mp;
}

FaceModel MakeModel(mesh::TetMeshInput input, const MarkerPoints& points,
                    Eigen::VectorXd rest_tones = {}) {
  mesh::TetMesh m = mesh::TetMesh::Create(std::move(input));
  auto embedded = markers::EmbedPoints(m.rest_positions(), m.surface_triangles(), points.points, points.rigid);
  return FaceModel(std::move(m), TestMaterials(), TestJaw(), TestLimits(), std::move(embedded), {},
                   {}, std::move(rest_tones));
}

// A smooth "speech-like" truth: activations in [0.05, 0.45], jaw opening
// 0–0.06 rad, slides ±0.6 mm.
struct Truth {
  std::vector<Eigen::VectorXd> a;
  std::vector<Eigen::Vector3d> theta;
};

Truth MakeTruth(int frames) {
  Truth t;
  for (int f = 0; f < frames; ++f) {
    const double s = static_cast<double>(f) / frames;
    Eigen::VectorXd a(kMuscles);
    for (int i = 0; i < kMuscles; ++i) a(i) = 0.25 + 0.2 * std::sin(2.0 * M_PI * (s + 0.23 * i));
    t.a.push_back(a);
    t.theta.push_back(Eigen::Vector3d(0.03 + 0.03 * std::sin(2.0 * M_PI * s + 1.0),
                                      0.0006 * std::sin(2.0 * M_PI * s),
                                      0.0004 * std::cos(2.0 * M_PI * s)));
  }
  return t;
}

// Forward-simulates the truth on `model`; returns the exact marker frames.
std::vector<MarkerFrame> Simulate(const FaceModel& model, const Truth& truth) {
  solve::QuasistaticSolver solver(model.assembler());
  mesh::NodeMatrix x = model.mesh().rest_positions();
  std::vector<MarkerFrame> frames;
  for (size_t f = 0; f < truth.a.size(); ++f) {
    const solve::NewtonSummary s = solver.Solve(truth.a[f], truth.theta[f], &x);
    EXPECT_EQ(s.status, solve::NewtonStatus::kConverged) << s.message;
    frames.push_back(model.markers().Positions(x));
  }
  return frames;
}

// Runs `frames` from the rest state; every frame's result, in order.
std::vector<FrameResult> SolveAll(ShardSolver* solver, const std::vector<MarkerFrame>& frames) {
  std::vector<FrameResult> out;
  solver->Run(frames, std::nullopt, [&](const FrameResult& r) {
    out.push_back(r);
    return true;
  });
  return out;
}

std::vector<MarkerFrame> AddNoise(std::vector<MarkerFrame> frames, double sigma_m, double missing,
                                  unsigned seed) {
  std::mt19937 rng(seed);
  std::normal_distribution<double> noise(0.0, sigma_m);
  std::uniform_real_distribution<double> uniform(0.0, 1.0);
  for (MarkerFrame& f : frames)
    for (Eigen::Index i = 0; i < f.rows(); ++i) {
      for (int c = 0; c < 3; ++c) f(i, c) += noise(rng);
      if (missing > 0.0 && uniform(rng) < missing) f.row(i).setConstant(kNaN);
    }
  return frames;
}

class InverseTest : public ::testing::Test {
 protected:
  InverseTest()
      : coarse_input_(CoarseInput()),
        points_(MakeMarkerPoints(mesh::TetMesh::Create(coarse_input_))),
        coarse_(MakeModel(coarse_input_, points_)) {}

  static solve::NewtonOptions Tight() {
    solve::NewtonOptions o;
    o.absolute_tolerance = 1e-11;
    o.relative_tolerance = 1e-13;
    return o;
  }

  // Posterior std of each activation from the marker noise alone,
  // σ sqrt(((JᵀJ)⁻¹)ᵢᵢ) with J in mm per unit over the non-rigid markers and
  // the jaw columns included: the activations the data can pin down.
  Eigen::VectorXd ActivationStd(const Eigen::VectorXd& a, const Eigen::Vector3d& theta) {
    ShardSolver solver(coarse_);
    mesh::NodeMatrix x = solver.state().x;
    const MarkerResponse r = solver.Respond(a, theta, &x);
    EXPECT_TRUE(r.ok);
    std::vector<int> rows;
    for (int i = 0; i < coarse_.num_markers(); ++i)
      if (!coarse_.markers().marker(i).rigid)
        for (int c = 0; c < 3; ++c) rows.push_back(3 * i + c);
    Eigen::MatrixXd j(rows.size(), r.jacobian.cols());
    for (size_t k = 0; k < rows.size(); ++k) j.row(k) = 1000.0 * r.jacobian.row(rows[k]);
    const Eigen::MatrixXd cov = (j.transpose() * j).inverse();
    return kNoiseMm * cov.diagonal().head(kMuscles).cwiseSqrt();
  }

  mesh::TetMeshInput coarse_input_;
  MarkerPoints points_;
  FaceModel coarse_;
};

// Central differences of the flattened markers m(a, θ) along every q = (a, θ)
// coordinate (steps 1e-4 per activation, 1e-5 rad, 1e-6 m): #markers·3 × (#muscles + 3).
Eigen::MatrixXd CentralDifferences(
    const std::function<Eigen::VectorXd(const Eigen::VectorXd&, const Eigen::Vector3d&)>& markers_at,
    const Eigen::VectorXd& a, const Eigen::Vector3d& theta) {
  const double steps[kMuscles + 3] = {1e-4, 1e-4, 1e-4, 1e-4, 1e-5, 1e-6, 1e-6};
  Eigen::MatrixXd out;
  for (int k = 0; k < kMuscles + 3; ++k) {
    Eigen::VectorXd ap = a, am = a;
    Eigen::Vector3d tp = theta, tm = theta;
    if (k < kMuscles) {
      ap(k) += steps[k];
      am(k) -= steps[k];
    } else {
      tp(k - kMuscles) += steps[k];
      tm(k - kMuscles) -= steps[k];
    }
    const Eigen::VectorXd column = (markers_at(ap, tp) - markers_at(am, tm)) / (2 * steps[k]);
    if (k == 0) out.resize(column.size(), kMuscles + 3);
    out.col(k) = column;
  }
  return out;
}

TEST_F(InverseTest, FrameJacobianMatchesFiniteDifferencesOfReSolvedEquilibria) {
  InverseOptions options;
  options.newton = Tight();
  ShardSolver solver(coarse_, options);
  Eigen::VectorXd a(kMuscles);
  a << 0.3, 0.45, 0.2, 0.35;
  const Eigen::Vector3d theta(0.05, 0.001, -0.0005);
  mesh::NodeMatrix x = solver.state().x;
  const MarkerResponse r = solver.Respond(a, theta, &x);
  ASSERT_TRUE(r.ok) << r.newton.message;
  EXPECT_FALSE(r.approximate);
  ASSERT_EQ(r.jacobian.rows(), 3 * coarse_.num_markers());
  ASSERT_EQ(r.jacobian.cols(), kMuscles + 3);

  solve::QuasistaticSolver fd_solver(coarse_.assembler(), Tight());
  auto markers_at = [&](const Eigen::VectorXd& aa, const Eigen::Vector3d& tt) {
    mesh::NodeMatrix xx = x;
    const solve::NewtonSummary s = fd_solver.Solve(aa, tt, &xx);
    EXPECT_EQ(s.status, solve::NewtonStatus::kConverged) << s.message;
    const markers::MarkerMatrix m = coarse_.markers().Positions(xx);
    return Eigen::VectorXd(Eigen::Map<const Eigen::VectorXd>(m.data(), m.size()));
  };
  const Eigen::MatrixXd fd = CentralDifferences(markers_at, a, theta);
  for (int k = 0; k < kMuscles + 3; ++k) {
    const double rel = (r.jacobian.col(k) - fd.col(k)).norm() / fd.col(k).norm();
    EXPECT_LE(rel, 1e-5) << "column " << k;
    std::printf("  d markers / d q[%d]: |J| = %.4g, rel. error vs central FD = %.2e\n", k,
                fd.col(k).norm(), rel);
  }
}

// A closed axis-aligned box (outward counter-clockwise faces).
contact::RigidMesh Box(const Eigen::Vector3d& lo, const Eigen::Vector3d& hi) {
  Eigen::Matrix<double, Eigen::Dynamic, 3> v(8, 3);
  for (int i = 0; i < 8; ++i)
    v.row(i) << (i & 1 ? hi : lo).x(), (i & 2 ? hi : lo).y(), (i & 4 ? hi : lo).z();
  Eigen::Matrix<int, Eigen::Dynamic, 3> f(12, 3);
  f << 0, 2, 1, 1, 2, 3, 4, 5, 6, 5, 7, 6,  // z = lo, z = hi
      0, 1, 4, 1, 5, 4, 2, 6, 3, 3, 6, 7,  // y = lo, y = hi
      0, 4, 2, 2, 4, 6, 1, 3, 5, 3, 7, 5;  // x = lo, x = hi
  return contact::RigidMesh("box", v, f);
}

// The frame Jacobian with contact: "lower teeth" (a 12 mm box moving with the
// jaw) pressed 0.6 mm into the lower front skin, against central differences
// of re-solved contact equilibria. Without the teeth's own motion in dx/dθ
// the jaw columns are far off (the test sees that term).
TEST_F(InverseTest, FrameJacobianWithMovingTeethContactMatchesFiniteDifferences) {
  Eigen::VectorXd a(kMuscles);
  a << 0.3, 0.45, 0.2, 0.35;
  const Eigen::Vector3d theta(0.02, 0.0005, -0.0005);
  const mesh::TetMesh& mesh = coarse_.mesh();
  const mesh::NodeMatrix& rest = mesh.rest_positions();
  // The free skin vertex farthest forward below the mouth height.
  int front = -1;
  for (int v : mesh.free_nodes())
    if (rest(v, 1) < -0.02 && rest(v, 1) > -0.06 && (front < 0 || rest(v, 2) > rest(front, 2))) front = v;
  ASSERT_GE(front, 0);
  // A box whose back face lies 0.6 mm behind where that vertex is at (a, θ)
  // without contact (placed in the jaw's rest frame so that the jaw's motion
  // brings it there).
  const Eigen::Isometry3d at_theta = fem::JawTransform(coarse_.assembler().jaw(), theta);
  mesh::NodeMatrix free_shape = rest;
  solve::QuasistaticSolver flesh(coarse_.assembler(), Tight());
  ASSERT_EQ(flesh.Solve(a, theta, &free_shape).status, solve::NewtonStatus::kConverged);
  const Eigen::Vector3d p = free_shape.row(front).transpose();
  const Eigen::Vector3d lo(p.x() - 0.006, p.y() - 0.006, p.z() - 0.0006);
  const contact::RigidMesh placed = Box(lo, lo + Eigen::Vector3d(0.012, 0.012, 0.012));
  Eigen::Matrix<double, Eigen::Dynamic, 3> v = placed.vertices();
  for (int i = 0; i < v.rows(); ++i) v.row(i) = (at_theta.inverse() * v.row(i).transpose()).transpose();
  auto make = [&](const solve::NewtonOptions& newton) {
    Teeth teeth;
    teeth.lower = std::make_unique<contact::RigidMesh>("lower teeth", v, placed.triangles());
    return std::make_unique<ContactEquilibrium>(coarse_, mesh.surface_triangles(),
                                                contact::ContactOptions{}, std::move(teeth), newton);
  };
  InverseOptions options;
  options.newton = Tight();
  auto equilibrium = make(Tight());
  ContactEquilibrium* contact_equilibrium = equilibrium.get();
  ShardSolver solver(coarse_, options, std::move(equilibrium));
  mesh::NodeMatrix x = solver.state().x;
  const MarkerResponse r = solver.Respond(a, theta, &x);
  ASSERT_TRUE(r.ok) << r.newton.message;
  EXPECT_FALSE(r.approximate);
  ASSERT_GT(contact_equilibrium->last_contact().active, 0);
  EXPECT_GT(contact_equilibrium->last_contact().max_penetration, 0.0);
  std::printf("  contact: %d active, max penetration %.3f mm\n",
              contact_equilibrium->last_contact().active,
              1e3 * contact_equilibrium->last_contact().max_penetration);
  const Eigen::MatrixXd moving = contact_equilibrium->MovingTeethForces(x, theta);
  ASSERT_GT(moving.norm(), 0.0);

  auto fd_equilibrium = make(Tight());
  auto markers_at = [&](const Eigen::VectorXd& aa, const Eigen::Vector3d& tt) {
    mesh::NodeMatrix xx = x;
    const solve::NewtonSummary s = fd_equilibrium->Solve(aa, tt, &xx);
    EXPECT_EQ(s.status, solve::NewtonStatus::kConverged) << s.message;
    const markers::MarkerMatrix m = coarse_.markers().Positions(xx);
    return Eigen::VectorXd(Eigen::Map<const Eigen::VectorXd>(m.data(), m.size()));
  };
  // The jaw columns without the teeth's own motion: the same sensitivities
  // with the box held where it is at θ.
  contact::SurfaceContact held(mesh, mesh.surface_triangles(), contact::ContactOptions{});
  held.SetObstacles({{&placed, Eigen::Isometry3d::Identity(), false, nullptr}});
  dynamics::DynamicsOptions static_options;
  static_options.integrator = dynamics::Integrator::kStatic;
  static_options.newton = Tight();
  dynamics::DynamicSolver held_solver(
      coarse_.assembler(), dynamics::LumpedMass(mesh, std::vector<double>(mesh.num_materials(), 1040.0)),
      static_options, &held);
  const solve::Sensitivities without = held_solver.ComputeStaticSensitivities(x, a, theta);
  ASSERT_TRUE(without.ok);
  const Eigen::MatrixXd without_jacobian = coarse_.markers().ChainRule(x, without.dx_dtheta);

  const Eigen::MatrixXd fds = CentralDifferences(markers_at, a, theta);
  for (int k = 0; k < kMuscles + 3; ++k) {
    const Eigen::VectorXd fd = fds.col(k);
    const double rel = (r.jacobian.col(k) - fd).norm() / fd.norm();
    EXPECT_LE(rel, 1e-5) << "column " << k;
    std::printf("  d markers / d q[%d]: |J| = %.4g, rel. error vs central FD = %.2e", k, fd.norm(), rel);
    if (k == kMuscles) {  // The opening moves the box most.
      const double held_rel = (without_jacobian.col(0) - fd).norm() / fd.norm();
      EXPECT_GT(held_rel, 1e-3) << "the teeth's motion should matter for the opening column";
      std::printf(" (teeth held still: %.2e)", held_rel);
    }
    std::printf("\n");
  }
}

struct Recovery {
  double marker_rms_mm = 0;   // RMS over frames and visible markers of the 3-D error.
  double activation_rms = 0;  // Over frames and observable muscles.
  double opening_rms_rad = 0;
  int converged = 0;
};

Recovery Invert(const FaceModel& coarse, const std::vector<MarkerFrame>& frames, const Truth& truth,
                const std::vector<int>& observable) {
  ShardSolver solver(coarse);
  Recovery out;
  double marker_sq = 0, act_sq = 0, open_sq = 0;
  int visible = 0, act_count = 0;
  solver.Run(frames, std::nullopt, [&](const FrameResult& r) {
    EXPECT_EQ(r.status, FrameStatus::kConverged) << r.frame << ": " << r.message;
    if (r.status == FrameStatus::kConverged) ++out.converged;
    marker_sq += r.marker_rms_mm * r.marker_rms_mm * r.visible_markers;
    visible += r.visible_markers;
    for (int i : observable) {
      act_sq += std::pow(r.activations(i) - truth.a[r.frame](i), 2);
      ++act_count;
    }
    open_sq += std::pow(r.jaw(0) - truth.theta[r.frame](0), 2);
    return true;
  });
  out.marker_rms_mm = std::sqrt(marker_sq / visible);
  out.activation_rms = std::sqrt(act_sq / std::max(1, act_count));
  out.opening_rms_rad = std::sqrt(open_sq / frames.size());
  return out;
}

// Without inverse crime: the truth is simulated on the 8× finer refinement,
// markers embedded on its own skin at the same physical points.
class RecoveryTest : public InverseTest {
 protected:
  RecoveryTest()
      : fine_(MakeModel(Refine(coarse_input_), points_)), truth_(MakeTruth(kFrames)),
        exact_(Simulate(fine_, truth_)) {
    const Eigen::VectorXd std = ActivationStd(truth_.a[kFrames / 2], truth_.theta[kFrames / 2]);
    for (int i = 0; i < kMuscles; ++i) {
      const bool ok = std(i) < 0.02;
      std::printf("  muscle %d: posterior std from %.1f mm noise = %.4f → %s\n", i, kNoiseMm, std(i),
                  ok ? "observable" : "NOT observable");
      if (ok) observable_.push_back(i);
    }
  }
  static constexpr int kFrames = 10;
  FaceModel fine_;
  Truth truth_;
  std::vector<MarkerFrame> exact_;
  std::vector<int> observable_;
};

TEST_F(RecoveryTest, RecoversActivationsFromAFinerMeshWithNoise) {
  ASSERT_GE(fine_.mesh().num_tets(), 8 * coarse_.mesh().num_tets());
  ASSERT_FALSE(observable_.empty());
  const Recovery r = Invert(coarse_, AddNoise(exact_, kNoiseMm * 1e-3, 0.0, 5), truth_, observable_);
  const double floor_mm = std::sqrt(3.0) * kNoiseMm;  // RMS of 3-D noise vectors.
  std::printf("  coarse %d tets, fine %d tets; marker RMS %.3f mm (noise floor %.3f mm), "
              "activation RMS error %.4f, opening RMS error %.4f rad\n",
              coarse_.mesh().num_tets(), fine_.mesh().num_tets(), r.marker_rms_mm, floor_mm,
              r.activation_rms, r.opening_rms_rad);
  EXPECT_EQ(r.converged, kFrames);
  EXPECT_LE(r.marker_rms_mm, 1.2 * floor_mm);
  EXPECT_LE(r.activation_rms, 0.05);
}

TEST_F(RecoveryTest, RecoversWithTwentyPercentOfMarkersMissing) {
  const Recovery r = Invert(coarse_, AddNoise(exact_, kNoiseMm * 1e-3, 0.2, 6), truth_, observable_);
  const double floor_mm = std::sqrt(3.0) * kNoiseMm;
  std::printf("  20%% missing: marker RMS %.3f mm (floor %.3f), activation RMS error %.4f, "
              "opening RMS error %.4f rad\n",
              r.marker_rms_mm, floor_mm, r.activation_rms, r.opening_rms_rad);
  EXPECT_EQ(r.converged, kFrames);
  EXPECT_LE(r.marker_rms_mm, 1.25 * floor_mm);
  EXPECT_LE(r.activation_rms, 0.06);
}

TEST_F(InverseTest, BoundsHoldExactlyAndGarbageFramesDoNotPoisonTheShard) {
  // Targets past what the muscles can do: 3× the motion of a = 0.6.
  const Truth truth = MakeTruth(1);
  Truth strong;
  strong.a = {Eigen::VectorXd::Constant(kMuscles, 0.6)};
  strong.theta = {Eigen::Vector3d(0.12, 0.003, -0.0015)};
  const MarkerFrame rest = coarse_.markers().Positions(ShardSolver::RestState(coarse_).x);
  const MarkerFrame far = rest + 3.0 * (Simulate(coarse_, strong)[0] - rest);
  const MarkerFrame good = Simulate(coarse_, truth)[0];
  MarkerFrame garbage = good;
  for (int i = 0; i < garbage.rows(); ++i)  // Every skin marker 1 m off (the rigid
    if (!coarse_.markers().marker(i).rigid) garbage(i, 2) += 1.0;  // ones would move the head).
  MarkerFrame blank = MarkerFrame::Constant(good.rows(), 3, kNaN);
  MarkerFrame infinite = good;
  infinite(3, 1) = std::numeric_limits<double>::infinity();

  InverseOptions options;
  options.small_activation_weight = 0.0;
  options.jaw_prior_weight = 0.0;
  options.temporal_activation_weight = 0.0;
  options.temporal_jaw_weight = 0.0;
  ShardSolver solver(coarse_, options);
  const FrameResult pushed = solver.SolveFrame(far);
  const JawLimits& l = coarse_.jaw_limits();
  EXPECT_TRUE((pushed.activations.array() >= 0.0).all() && (pushed.activations.array() <= 1.0).all());
  EXPECT_TRUE((pushed.jaw.array() >= l.lower.array()).all() && (pushed.jaw.array() <= l.upper.array()).all());
  int at_bound = (pushed.activations.array() == 1.0).count() + (pushed.jaw.array() == l.upper.array()).count();
  EXPECT_GT(at_bound, 0) << "the targets should push some parameter onto its bound";
  std::printf("  over-driven frame: a = [%s], θ = (%.4f, %.5f, %.5f), status %s, RMS %.2f mm\n",
              [&] {
                std::string s;
                for (int i = 0; i < kMuscles; ++i) s += std::to_string(pushed.activations(i)) + " ";
                return s;
              }().c_str(),
              pushed.jaw(0), pushed.jaw(1), pushed.jaw(2), FrameStatusName(pushed.status),
              pushed.marker_rms_mm);

  solver.Reset(ShardSolver::RestState(coarse_));
  const FrameResult first = solver.SolveFrame(good);
  ASSERT_EQ(first.status, FrameStatus::kConverged) << first.message;
  EXPECT_LT(first.marker_rms_mm, 0.01);
  const InverseState before = solver.state();
  const FrameResult bad = solver.SolveFrame(garbage);
  EXPECT_NE(bad.status, FrameStatus::kConverged);
  std::printf("  garbage frame: status %s (%s), %d LM iterations\n", FrameStatusName(bad.status),
              bad.message.c_str(), bad.lm_iterations);
  EXPECT_EQ(solver.state().activations, before.activations);  // Untouched by the bad frame.
  EXPECT_EQ(solver.SolveFrame(blank).status, FrameStatus::kInsufficientMarkers);
  EXPECT_EQ(solver.SolveFrame(infinite).status, FrameStatus::kInvalidInput);
  const FrameResult again = solver.SolveFrame(good);
  EXPECT_EQ(again.status, FrameStatus::kConverged) << again.message;
  EXPECT_LT(again.marker_rms_mm, 0.01);
  std::printf("  activation error: first %.2e, after the bad frames %.2e\n",
              (first.activations - truth.a[0]).cwiseAbs().maxCoeff(),
              (again.activations - truth.a[0]).cwiseAbs().maxCoeff());
  // Noise-free markers: what is left is the equilibria's tolerance
  // (DefaultNewton's 0.25 N: 7e-4 and 1.05e-3 on this small model; 0.1 N gave
  // 1e-4 and 1.2e-4), far below the 0.05 that 0.5 mm of noise costs.
  EXPECT_LT((again.activations - truth.a[0]).cwiseAbs().maxCoeff(), 2e-3);
}

// Targets that ask for a negative activation of muscles 0 and 1 and for a
// left slide past its limit (extrapolated linearly from forward solves): the
// fit must hold those coordinates exactly on their bounds and still converge
// in a few LM steps. With Ceres' clipped steps alone (bound_active_set =
// false) every step's predicted decrease includes the clipped part, the step
// ratio stays low at any radius and LM creeps.
TEST_F(InverseTest, CoordinatesHeldOnTheirBoundsDoNotSlowLm) {
  const JawLimits& l = coarse_.jaw_limits();
  const int frames = 6;
  Truth truth = MakeTruth(frames);
  for (int f = 0; f < frames; ++f) {
    truth.a[f](0) = truth.a[f](1) = 0.0;
    truth.theta[f](1) = l.lower(1);
  }
  Truth pushed = truth;  // +0.15 of muscles 0, 1 and +0.5 mm of slide, to negate.
  for (int f = 0; f < frames; ++f) {
    pushed.a[f](0) = pushed.a[f](1) = 0.15;
    pushed.theta[f](1) = l.lower(1) + 0.0005;
  }
  const std::vector<MarkerFrame> at = Simulate(coarse_, truth), in = Simulate(coarse_, pushed);
  std::vector<MarkerFrame> targets;
  for (int f = 0; f < frames; ++f) targets.push_back(at[f] - (in[f] - at[f]));
  targets = AddNoise(targets, kNoiseMm * 1e-3, 0.0, 11);

  auto run = [&](bool active_set, double* mean_steps) {
    InverseOptions options;
    options.bound_active_set = active_set;
    options.max_lm_iterations = 50;
    ShardSolver solver(coarse_, options);
    const std::vector<FrameResult> out = SolveAll(&solver, targets);
    double steps = 0;
    for (const FrameResult& r : out) steps += r.lm_iterations;
    *mean_steps = steps / out.size();
    return out;
  };
  double with = 0, without = 0;
  const std::vector<FrameResult> held = run(true, &with);
  const std::vector<FrameResult> clipped = run(false, &without);
  std::printf("  LM steps per frame: active set %.2f, clipped steps only %.2f\n", with, without);
  for (const FrameResult& r : held) {
    EXPECT_EQ(r.status, FrameStatus::kConverged) << r.frame << ": " << r.message;
    EXPECT_EQ(r.activations(0), 0.0) << r.frame;
    EXPECT_EQ(r.activations(1), 0.0) << r.frame;
    EXPECT_EQ(r.jaw(1), l.lower(1)) << r.frame;
  }
  for (size_t f = 0; f < held.size(); ++f)  // Not a worse fit for the fewer steps.
    EXPECT_LT(held[f].cost, 1.01 * clipped[f].cost) << f;
  EXPECT_LE(with, 4.0);
  EXPECT_LT(with, without);
}

// Trial equilibria started at the last accepted iterate instead of at the
// first-order prediction (InverseSettings.start_trials_at_last_iterate) reach
// the solutions, cold from rest and warm from frame to frame (noise-free
// markers: within 0.1 mm, where the predicted ones stop within 0.03 mm).
TEST_F(InverseTest, TrialsStartedAtTheLastIterateReachTheSameFit) {
  const Truth truth = MakeTruth(3);
  const std::vector<MarkerFrame> frames = Simulate(coarse_, truth);
  auto run = [&](bool predict) {
    InverseOptions options;
    options.max_lm_iterations = 60;
    options.jacobian_policy = JacobianPolicy::kExact;
    options.predict_equilibrium = predict;
    ShardSolver solver(coarse_, options);
    return SolveAll(&solver, frames);
  };
  const std::vector<FrameResult> unpredicted = run(false), predicted = run(true);
  ASSERT_EQ(unpredicted.size(), 3u);
  ASSERT_EQ(predicted.size(), 3u);
  for (size_t f = 0; f < unpredicted.size(); ++f) {
    const FrameResult& r = unpredicted[f];
    std::printf("  frame %zu: marker RMS %.4f mm unpredicted, %.4f predicted\n", f,
                r.marker_rms_mm, predicted[f].marker_rms_mm);
    EXPECT_EQ(r.status, FrameStatus::kConverged) << f << ": " << r.message;
    EXPECT_LT(r.marker_rms_mm, 0.1) << f;
    EXPECT_LT((r.activations - truth.a[f]).cwiseAbs().maxCoeff(), 0.02) << f;
  }
}

// Muscles 0 and 1 with a resting tone of 0.2: frames where muscle 0 relaxes
// below its tone (a < 0) are recovered exactly; a target that asks for more
// relaxation than the tone, or more contraction than 1 − tone, holds the
// activation on −0.2 and 0.8. The same frames on the model without tone fit
// worse: muscle 0 stays on 0.
TEST_F(InverseTest, RestingToneLetsAMuscleRelaxWithinItsRange) {
  Eigen::VectorXd tones = Eigen::VectorXd::Zero(kMuscles);
  tones(0) = tones(1) = 0.2;
  const FaceModel toned = MakeModel(coarse_input_, points_, tones);
  EXPECT_TRUE(toned.activation_lower().isApprox(-tones));
  EXPECT_TRUE(toned.activation_upper().isApprox(Eigen::VectorXd::Ones(kMuscles) - tones));
  EXPECT_EQ(ShardSolver::RestState(toned).activations, Eigen::VectorXd::Zero(kMuscles));
  EXPECT_TRUE((coarse_.activation_lower().array() == 0.0).all());

  const int frames = 4;
  Truth truth = MakeTruth(frames);
  for (int f = 0; f < frames; ++f) truth.a[f](0) = -0.04 - 0.015 * f;  // −0.04 … −0.085.
  const std::vector<MarkerFrame> targets = Simulate(toned, truth);
  InverseOptions options;
  options.small_activation_weight = 0.0;
  auto run = [&](const FaceModel& model, const std::vector<MarkerFrame>& t) {
    ShardSolver solver(model, options);
    return SolveAll(&solver, t);
  };
  const std::vector<FrameResult> fit = run(toned, targets);
  const std::vector<FrameResult> untoned = run(coarse_, targets);
  ASSERT_EQ(fit.size(), static_cast<size_t>(frames));
  for (int f = 0; f < frames; ++f) {
    EXPECT_EQ(fit[f].status, FrameStatus::kConverged) << f << ": " << fit[f].message;
    // The equilibria's tolerance: a relaxed fibre pushes, its projected
    // stiffness drops the push's part and Newton converges linearly.
    EXPECT_LT((fit[f].activations - truth.a[f]).cwiseAbs().maxCoeff(), 5e-3) << f;
    EXPECT_LT(fit[f].marker_rms_mm, 0.02) << f;
    EXPECT_EQ(untoned[f].activations(0), 0.0) << f;
    EXPECT_GT(untoned[f].marker_rms_mm, 10.0 * fit[f].marker_rms_mm) << f;
  }
  std::printf("  relaxed below tone: RMS %.4f mm with the tone, %.3f mm without\n",
              fit.back().marker_rms_mm, untoned.back().marker_rms_mm);

  // Past the range: muscle 0 at −0.36 and muscle 1 at 0.95, extrapolated
  // linearly from the frames at (a0, a1) = (−0.08, 0.6) and (0, 0.5).
  Truth near, nearer;
  near.a = {truth.a[0]};
  near.theta = {truth.theta[0]};
  near.a[0](0) = -0.08;
  near.a[0](1) = 0.6;
  nearer = near;
  nearer.a[0](0) = 0.0;
  nearer.a[0](1) = 0.5;
  const MarkerFrame at = Simulate(toned, near)[0], step = Simulate(toned, nearer)[0] - at;
  const FrameResult held = run(toned, {MarkerFrame(at - 3.5 * step)})[0];
  EXPECT_EQ(held.activations(0), -0.2);
  EXPECT_EQ(held.activations(1), 0.8);
}

TEST_F(InverseTest, HeadMotionIsRemovedBeforeTheFit) {
  const Truth truth = MakeTruth(3);
  const std::vector<MarkerFrame> model_frames = Simulate(coarse_, truth);
  std::vector<MarkerFrame> moved = model_frames;
  for (size_t f = 0; f < moved.size(); ++f) {
    markers::RigidTransform pose;
    pose.rotation = Eigen::AngleAxisd(0.2 + 0.1 * f, Eigen::Vector3d(0.3, 1.0, 0.2).normalized())
                        .toRotationMatrix();
    pose.translation = Eigen::Vector3d(0.1, 1.2 + 0.01 * f, -0.4);
    for (Eigen::Index i = 0; i < moved[f].rows(); ++i)
      moved[f].row(i) = pose.Apply(model_frames[f].row(i).transpose()).transpose();
  }
  moved[1](points_.points.rows() - 2, 0) = kNaN;  // A rigid marker missing.
  ShardSolver plain(coarse_), posed(coarse_);
  std::vector<FrameResult> a, b;
  plain.Run(model_frames, std::nullopt, [&](const FrameResult& r) { a.push_back(r); return true; });
  posed.Run(moved, std::nullopt, [&](const FrameResult& r) { b.push_back(r); return true; });
  ASSERT_EQ(b.size(), 3u);
  for (int f = 0; f < 3; ++f) {
    EXPECT_EQ(b[f].status, FrameStatus::kConverged) << b[f].message;
    EXPECT_LT((a[f].activations - b[f].activations).cwiseAbs().maxCoeff(), 1e-5);
    EXPECT_LT(b[f].marker_rms_mm, 0.1);  // Exact data; the regularization's bias only.
    EXPECT_FALSE(b[f].head_pose.isIdentity());
  }
  // Fewer than 3 rigid markers visible: a status, not a crash.
  MarkerFrame few = moved[0];
  for (Eigen::Index i = points_.points.rows() - 3; i < few.rows(); ++i) few.row(i).setConstant(kNaN);
  EXPECT_EQ(posed.SolveFrame(few).status, FrameStatus::kInsufficientMarkers);
}

TEST_F(InverseTest, ResumesFromAnyCommittedState) {
  const Truth truth = MakeTruth(4);
  const std::vector<MarkerFrame> frames = AddNoise(Simulate(coarse_, truth), 0.2e-3, 0.0, 9);
  // A shard resumed from the state committed after frame 2 repeats the
  // continuous run's frames 3 and 4 up to what the equilibrium tolerance
  // leaves open: the resumed solver starts without the continuous one's
  // carried LM radius, cached factorization and Hessian choice, so its
  // equilibria differ within the Newton tolerance. With tight equilibria
  // that is 1e-6 in the activations; with the default (inexact, marker-level)
  // equilibria 1e-3, a tenth of the smallest posterior std of an observable
  // activation here (~0.011 at 0.5 mm noise). Both with the exact Jacobian
  // policy. With the default kReuseAcrossFrames the resumed solver's dx/dq
  // are fresh where the continuous one's are up to 4 frames old, so LM stops
  // at a different point within its tolerance: 0.03 (as between the
  // policies, ApproximateJacobianPoliciesReachTheSameFit).
  enum class Variant { kTightExact, kExact, kDefault };
  for (const Variant variant : {Variant::kTightExact, Variant::kExact, Variant::kDefault}) {
    SCOPED_TRACE(variant == Variant::kTightExact ? "tight equilibria, exact Jacobians"
                 : variant == Variant::kExact    ? "default equilibria, exact Jacobians"
                                                 : "default options");
    InverseOptions options;
    if (variant != Variant::kDefault) options.jacobian_policy = JacobianPolicy::kExact;
    if (variant == Variant::kTightExact) options.newton.absolute_tolerance = 1e-7;
    const double tolerance =
        variant == Variant::kTightExact ? 1e-6 : variant == Variant::kExact ? 1e-3 : 0.03;
    ShardSolver whole(coarse_, options);
    std::vector<FrameResult> all;
    std::optional<InverseState> after_two;
    int count = 0;
    whole.Run(frames, std::nullopt, [&](const FrameResult& r) {
      all.push_back(r);
      if (++count == 2) after_two = whole.state();
      return true;
    });
    ShardSolver resumed(coarse_, options);
    std::vector<FrameResult> tail;
    const std::vector<MarkerFrame> rest(frames.begin() + 2, frames.end());
    const InverseState final_state =
        resumed.Run(rest, after_two, [&](const FrameResult& r) { tail.push_back(r); return true; });
    ASSERT_EQ(tail.size(), 2u);
    for (int f = 0; f < 2; ++f) {
      EXPECT_EQ(tail[f].status, FrameStatus::kConverged);
      EXPECT_LT((tail[f].activations - all[2 + f].activations).cwiseAbs().maxCoeff(), tolerance);
      EXPECT_NEAR(tail[f].marker_rms_mm, all[2 + f].marker_rms_mm, 1e-2 * all[2 + f].marker_rms_mm);
    }
    EXPECT_LT((final_state.activations - whole.state().activations).cwiseAbs().maxCoeff(),
              tolerance);
  }
  // Stop early from the callback.
  ShardSolver stopping(coarse_);
  int seen = 0;
  stopping.Run(frames, std::nullopt, [&](const FrameResult&) { return ++seen < 2; });
  EXPECT_EQ(seen, 2);
}

TEST_F(InverseTest, ApproximateJacobianPoliciesReachTheSameFit) {
  const Truth truth = MakeTruth(5);
  const std::vector<MarkerFrame> frames = AddNoise(Simulate(coarse_, truth), 0.5e-3, 0.0, 4);
  auto run = [&](JacobianPolicy policy, int* sensitivity_solves, bool secant = true) {
    InverseOptions options;
    options.jacobian_policy = policy;
    options.secant_updates = secant;
    ShardSolver solver(coarse_, options);
    std::vector<FrameResult> out;
    *sensitivity_solves = 0;
    solver.Run(frames, std::nullopt, [&](const FrameResult& r) {
      EXPECT_EQ(r.status, FrameStatus::kConverged) << r.message;
      *sensitivity_solves += r.sensitivity_solves;
      out.push_back(r);
      return true;
    });
    return out;
  };
  int exact_solves = 0, once_solves = 0, reuse_solves = 0;
  const auto exact = run(JacobianPolicy::kExact, &exact_solves);
  const auto once = run(JacobianPolicy::kOncePerFrame, &once_solves);
  const auto reuse = run(JacobianPolicy::kReuseAcrossFrames, &reuse_solves);
  int plain_solves = 0;
  const auto plain = run(JacobianPolicy::kReuseAcrossFrames, &plain_solves, /*secant=*/false);
  // LM stops at a relative cost change of 1e-3 (function_tolerance); along
  // the flattest direction that leaves differences of about one posterior
  // std of the activations (0.011–0.014 here, see RecoveryTest), not more.
  for (size_t f = 0; f < exact.size(); ++f) {
    EXPECT_LT((once[f].activations - exact[f].activations).cwiseAbs().maxCoeff(), 0.03) << f;
    EXPECT_LT((reuse[f].activations - exact[f].activations).cwiseAbs().maxCoeff(), 0.03) << f;
    EXPECT_LT(once[f].marker_rms_mm, 1.01 * exact[f].marker_rms_mm) << f;
    EXPECT_LT(reuse[f].marker_rms_mm, 1.01 * exact[f].marker_rms_mm) << f;
    EXPECT_LT((plain[f].activations - exact[f].activations).cwiseAbs().maxCoeff(), 0.03) << f;
    EXPECT_LT(plain[f].marker_rms_mm, 1.01 * exact[f].marker_rms_mm) << f;
  }
  EXPECT_LE(once_solves, static_cast<int>(frames.size()));
  EXPECT_LT(reuse_solves, once_solves + 1);
  std::printf("  sensitivity solves over %zu frames: exact %d, once per frame %d, reused %d\n",
              frames.size(), exact_solves, once_solves, reuse_solves);
}

TEST(BroydenUpdate, ReproducesTheSolvedStepAndKeepsMOrthogonalDirections) {
  std::mt19937 rng(3);
  std::normal_distribution<double> normal;
  auto random = [&](int rows, int cols) {
    Eigen::MatrixXd m(rows, cols);
    for (Eigen::Index i = 0; i < m.size(); ++i) m.data()[i] = normal(rng);
    return m;
  };
  const Eigen::MatrixXd before = random(30, 5);
  const Eigen::VectorXd dq = random(5, 1), error = 1e-2 * random(30, 1);
  Eigen::VectorXd metric(5);
  metric << 1.0, 1.0, 100.0, 1e4, 1e4;  // The inverse's kind: activations and jaw.
  Eigen::MatrixXd after = before;
  ASSERT_TRUE(BroydenUpdate(dq, error, metric, &after));
  // The step itself is reproduced...
  EXPECT_LT((after * dq - (before * dq + error)).norm(), 1e-12 * (before * dq).norm());
  // ... and no direction M-orthogonal to it moves.
  for (int k = 0; k < 4; ++k) {
    Eigen::VectorXd v = random(5, 1);
    const Eigen::VectorXd mdq = metric.cwiseProduct(dq);
    v -= (v.dot(mdq) / dq.dot(mdq)) * dq;
    ASSERT_LT(std::abs(v.dot(mdq)), 1e-12 * v.norm() * mdq.norm());
    EXPECT_LT((after * v - before * v).norm(), 1e-12 * (before * v).norm()) << k;
  }
  // A zero step or a non-finite error changes nothing.
  Eigen::MatrixXd same = before;
  EXPECT_FALSE(BroydenUpdate(Eigen::VectorXd::Zero(5), error, metric, &same));
  Eigen::VectorXd bad = error;
  bad(4) = std::numeric_limits<double>::quiet_NaN();
  EXPECT_FALSE(BroydenUpdate(dq, bad, metric, &same));
  EXPECT_EQ(same, before);
  EXPECT_THROW(BroydenUpdate(dq, random(29, 1), metric, &same), std::invalid_argument);
  EXPECT_THROW(BroydenUpdate(random(4, 1), error, metric, &same), std::invalid_argument);
}

TEST_F(InverseTest, BadInputThrows) {
  ShardSolver solver(coarse_);
  EXPECT_THROW(solver.SolveFrame(MarkerFrame::Zero(coarse_.num_markers() - 1, 3)), std::invalid_argument);
  EXPECT_THROW(solver.Run({MarkerFrame::Zero(3, 3)}, std::nullopt, nullptr), std::invalid_argument);
  InverseOptions nan_weight;
  nan_weight.temporal_activation_weight = kNaN;
  EXPECT_THROW(ShardSolver(coarse_, nan_weight), std::invalid_argument);
  InverseOptions nan_newton;
  nan_newton.newton.absolute_tolerance = kNaN;
  EXPECT_THROW(ShardSolver(coarse_, nan_newton), std::invalid_argument);
  InverseOptions age;
  age.max_jacobian_age_frames = 0;
  EXPECT_THROW(ShardSolver(coarse_, age), std::invalid_argument);
  InverseOptions radius;
  radius.frame_trust_region_radius = 0.0;
  EXPECT_THROW(ShardSolver(coarse_, radius), std::invalid_argument);
  radius.frame_trust_region_radius = std::numeric_limits<double>::quiet_NaN();
  EXPECT_THROW(ShardSolver(coarse_, radius), std::invalid_argument);
  InverseOptions weights;
  weights.marker_weights = {1.0, 2.0};
  EXPECT_THROW(ShardSolver(coarse_, weights), std::invalid_argument);
  InverseState state = solver.state();
  state.activations.resize(1);
  EXPECT_THROW(solver.Reset(state), std::invalid_argument);
  state = solver.state();
  state.x(0, 0) = kNaN;
  EXPECT_THROW(solver.Reset(state), std::invalid_argument);
  for (const Eigen::VectorXd& tones :
       {Eigen::VectorXd(Eigen::VectorXd::Constant(kMuscles - 1, 0.1)),
        Eigen::VectorXd(Eigen::VectorXd::Constant(kMuscles, 1.0)),
        Eigen::VectorXd(Eigen::VectorXd::Constant(kMuscles, -0.1))})
    EXPECT_THROW(MakeModel(CoarseInput(), points_, tones), std::invalid_argument);
  JawLimits bad_limits;
  bad_limits.rest(0) = 1.0;
  EXPECT_THROW(FaceModel(mesh::TetMesh::Create(CoarseInput()), TestMaterials(), TestJaw(),
                         bad_limits, {}),
               std::invalid_argument);
}

TEST(FaceModelFromBundle, ConvertsABuiltBundleAndInvertsItsMarkers) {
  namespace fs = std::filesystem;
  const fs::path dir = model::testing::TempDir("inverse-bundle");
  model::testing::WriteTestSpec(dir / "spec");
  model::BuildOptions build;
  build.target_tets = 1500;
  const v1::ModelBundle bundle =
      model::BuildModel(model::ReadAnatomySpec((dir / "spec").string()), build);
  fs::remove_all(dir);
  const FaceModel face = FaceModel::FromBundle(bundle);
  EXPECT_EQ(face.num_muscles(), bundle.muscles_size());
  ASSERT_EQ(face.num_markers(), bundle.markers_size());
  EXPECT_EQ(face.markers().rigid_indices().size(), 2u);
  EXPECT_NEAR(face.jaw_limits().lower(0), -2.0 * M_PI / 180.0, 1e-12);
  EXPECT_NEAR(face.jaw_limits().upper(0), 28.0 * M_PI / 180.0, 1e-12);
  EXPECT_NEAR(face.jaw_limits().lower(1), -0.001, 1e-12);
  EXPECT_NEAR(face.jaw_limits().upper(2), 0.006, 1e-12);
  EXPECT_NEAR(face.assembler().jaw().condyle_distance, 0.08, 1e-12);
  // The embedding reproduces the spec's marker positions (mm → m) at rest.
  const markers::MarkerMatrix rest = face.markers().Positions(face.mesh().rest_positions());
  EXPECT_NEAR(rest(0, 0), 0.040, 2e-4);
  EXPECT_NEAR(rest(0, 1), -0.0005, 2e-4);
  EXPECT_NEAR(rest(0, 2), 0.045, 2e-4);

  Eigen::VectorXd a = Eigen::VectorXd::Constant(face.num_muscles(), 0.03);
  const Eigen::Vector3d theta(0.04, 0.001, 0.0005);
  solve::QuasistaticSolver forward(face.assembler());
  mesh::NodeMatrix x = ShardSolver::RestState(face).x;
  ASSERT_EQ(forward.Solve(a, theta, &x).status, solve::NewtonStatus::kConverged);
  InverseOptions options;
  options.min_visible_markers = 3;  // The spec has five skin markers.
  options.temporal_activation_weight = 0.0;
  options.temporal_jaw_weight = 0.0;
  options.small_activation_weight = 0.0;
  options.jaw_prior_weight = 0.0;
  ShardSolver solver(face, options);
  const FrameResult r = solver.SolveFrame(face.markers().Positions(x));
  EXPECT_EQ(r.status, FrameStatus::kConverged) << r.message;
  EXPECT_LT(r.marker_rms_mm, 0.05);
  EXPECT_TRUE(r.head_pose.isIdentity());  // Two rigid markers: no head frame.
}

}  // namespace
}  // namespace physeme::inverse
