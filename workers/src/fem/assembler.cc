#include "physeme/fem/assembler.h"

#include <tbb/blocked_range.h>
#include <tbb/parallel_for.h>

#include <algorithm>
#include <array>
#include <chrono>
#include <cmath>
#include <sstream>
#include <stdexcept>

#include "physeme/material/element.h"

namespace physeme::fem {
namespace {

using material::HessianKind;
using material::Matrix12d;
using material::Vector12d;

constexpr int kLocalPairs = 78;  // p ≤ q over 12 local dofs.
constexpr int kMaxColors = 256;

struct TetState {
  double energy = 0.0;
  Vector12d forces;
  Matrix12d stiffness;
  bool indefinite = false;
};

material::TetNodes Gather(const mesh::TetMesh& mesh, const mesh::NodeMatrix& x, int t) {
  material::TetNodes nodes;
  for (int c = 0; c < 4; ++c) nodes.row(c) = x.row(mesh.tets()(t, c));
  return nodes;
}

// Energy, forces and (optionally) stiffness of one tet; MR plus the fiber of
// its muscle at activation a, or only the fiber's unit-activation part.
void EvaluateTet(const mesh::TetMesh& mesh, const Materials& materials, int t,
                 const mesh::NodeMatrix& x, const Eigen::VectorXd& activations, HessianKind kind,
                 bool want_forces, bool count_indefinite, bool unit_activation_only,
                 TetState* state) {
  const Eigen::Matrix3d f = material::DeformationGradient(Gather(mesh, x, t), mesh.dm_inverse(t));
  const double volume = mesh.rest_volume(t);
  const int muscle = mesh.muscle_id(t);
  Eigen::Matrix3d stress = Eigen::Matrix3d::Zero();
  material::Matrix9d hessian = material::Matrix9d::Zero();
  state->energy = 0.0;
  state->indefinite = false;
  if (!unit_activation_only) {
    const material::KernelResult iso =
        material::EvaluateMooneyRivlin(materials.regions[mesh.material_id(t)], f, kind);
    state->energy += iso.energy;
    stress += iso.stress;
    hessian += iso.hessian;
    state->indefinite |= iso.projection_changed;
    if (count_indefinite && kind != HessianKind::kProjected) {
      state->indefinite |= material::EvaluateMooneyRivlin(materials.regions[mesh.material_id(t)], f,
                                                          HessianKind::kProjected)
                               .projection_changed;
    }
  }
  if (muscle >= 0) {
    const double active = unit_activation_only ? 1.0 : activations(muscle);
    const double passive = unit_activation_only ? 0.0 : 1.0;
    const material::FiberParams& params = materials.muscles[muscle];
    const material::KernelResult fib =
        material::EvaluateFiber(params, f, mesh.fiber(t), active, passive, kind);
    state->energy += fib.energy;
    stress += fib.stress;
    hessian += fib.hessian;
    state->indefinite |= fib.projection_changed;
    if (count_indefinite && kind != HessianKind::kProjected) {
      state->indefinite |= material::EvaluateFiber(params, f, mesh.fiber(t), active, passive,
                                                   HessianKind::kProjected)
                               .projection_changed;
    }
  }
  state->energy *= volume;
  if (want_forces) state->forces = material::ElementForces(stress, mesh.dm_inverse(t), volume);
  if (kind != HessianKind::kNone)
    state->stiffness = material::ElementStiffness(hessian, mesh.dm_inverse(t), volume);
}

[[noreturn]] void Fail(const std::string& m) { throw std::invalid_argument("Assembler: " + m); }

}  // namespace

bool Materials::IsValid(std::string* why) const {
  for (size_t r = 0; r < regions.size(); ++r) {
    std::string sub;
    if (!regions[r].IsValid(&sub)) {
      if (why) *why = "region " + std::to_string(r) + ": " + sub;
      return false;
    }
  }
  for (size_t m = 0; m < muscles.size(); ++m) {
    std::string sub;
    if (!muscles[m].IsValid(&sub)) {
      if (why) *why = "muscle " + std::to_string(m) + ": " + sub;
      return false;
    }
  }
  return true;
}

Assembler::Assembler(const mesh::TetMesh& mesh, Materials materials, JawFrame jaw,
                     SlidingSupport sliding, PressureLoads pressures)
    : mesh_(mesh),
      materials_(std::move(materials)),
      jaw_(jaw),
      sliding_(std::move(sliding)),
      pressures_(std::move(pressures)) {
  std::string why;
  if (!materials_.IsValid(&why)) Fail("invalid materials: " + why);
  if (!jaw_.IsValid(&why)) Fail("invalid jaw frame: " + why);
  if (!sliding_.IsValid(mesh.num_nodes(), &why)) Fail(why);
  if (!pressures_.IsValid(mesh.num_nodes(), &why)) Fail(why);
  pressure_forces_ = UnitPressureForces(pressures_, mesh.rest_positions());
  if (materials_.regions.empty()) materials_.regions.resize(1);
  if (materials_.muscles.empty()) materials_.muscles.resize(mesh.num_muscles());
  if (static_cast<int>(materials_.regions.size()) < mesh.num_materials()) {
    Fail("mesh uses material id " + std::to_string(mesh.num_materials() - 1) + " but only " +
         std::to_string(materials_.regions.size()) + " regions are given");
  }
  if (static_cast<int>(materials_.muscles.size()) < mesh.num_muscles()) {
    Fail("mesh uses muscle id " + std::to_string(mesh.num_muscles() - 1) + " but only " +
         std::to_string(materials_.muscles.size()) + " muscles are given");
  }

  const int num_nodes = mesh.num_nodes();
  const int num_tets = mesh.num_tets();
  const auto& tets = mesh.tets();
  free_index_.assign(num_nodes, -1);
  for (size_t k = 0; k < mesh.free_nodes().size(); ++k)
    free_index_[mesh.free_nodes()[k]] = static_cast<int>(k);

  // Greedy coloring: tets of one color share no node.
  std::vector<std::array<uint64_t, kMaxColors / 64>> used(num_nodes);
  for (auto& u : used) u.fill(0);
  std::vector<int> color_of(num_tets);
  int num_colors = 0;
  for (int t = 0; t < num_tets; ++t) {
    std::array<uint64_t, kMaxColors / 64> mask{};
    for (int c = 0; c < 4; ++c)
      for (int w = 0; w < kMaxColors / 64; ++w) mask[w] |= used[tets(t, c)][w];
    int color = kMaxColors;  // Overflow color: processed serially.
    for (int w = 0; w < kMaxColors / 64; ++w) {
      if (~mask[w] != 0) {
        color = 64 * w + __builtin_ctzll(~mask[w]);
        break;
      }
    }
    if (color < kMaxColors)
      for (int c = 0; c < 4; ++c) used[tets(t, c)][color / 64] |= uint64_t{1} << (color % 64);
    color_of[t] = color;
    num_colors = std::max(num_colors, color + 1);
  }
  colors_.assign(num_colors, {});
  for (int t = 0; t < num_tets; ++t) colors_[color_of[t]].push_back(t);
  colors_.erase(std::remove_if(colors_.begin(), colors_.end(),
                               [](const std::vector<int>& c) { return c.empty(); }),
                colors_.end());

  // Free-node adjacency → upper-triangular pattern of K_FF.
  const int num_free = static_cast<int>(mesh.free_nodes().size());
  std::vector<std::vector<int>> lower_neighbors(num_free);  // free indices ≤ self
  for (int t = 0; t < num_tets; ++t)
    for (int a = 0; a < 4; ++a)
      for (int b = 0; b < 4; ++b) {
        const int ka = free_index_[tets(t, a)], kb = free_index_[tets(t, b)];
        if (ka >= 0 && kb >= 0 && kb <= ka) lower_neighbors[ka].push_back(kb);
      }
  const int n = 3 * num_free;
  Eigen::VectorXi outer(n + 1);
  outer(0) = 0;
  for (int k = 0; k < num_free; ++k) {
    auto& list = lower_neighbors[k];
    std::sort(list.begin(), list.end());
    list.erase(std::unique(list.begin(), list.end()), list.end());
    for (int j = 0; j < 3; ++j) {
      const int col = 3 * k + j;
      outer(col + 1) = outer(col) + 3 * (static_cast<int>(list.size()) - 1) + (j + 1);
    }
  }
  pattern_.resize(n, n);
  pattern_.resizeNonZeros(outer(n));
  std::copy(outer.data(), outer.data() + n + 1, pattern_.outerIndexPtr());
  int* inner = pattern_.innerIndexPtr();
  for (int k = 0; k < num_free; ++k) {
    for (int j = 0; j < 3; ++j) {
      int pos = outer(3 * k + j);
      for (int kb : lower_neighbors[k]) {
        const int rows = kb < k ? 3 : j + 1;
        for (int i = 0; i < rows; ++i) inner[pos++] = 3 * kb + i;
      }
    }
  }
  std::fill(pattern_.valuePtr(), pattern_.valuePtr() + pattern_.nonZeros(), 0.0);
  // Sliding nodes: free, and their diagonal blocks' places in K_FF.
  bool any_on_jaw = false;
  for (size_t i = 0; i < sliding_.nodes.size(); ++i) {
    const int k = free_index_[sliding_.nodes[i]];
    if (k < 0)
      Fail("sliding node " + std::to_string(sliding_.nodes[i]) + " is fixed or jaw-driven");
    slide_free_.push_back(k);
    std::array<int, 6> block{};
    for (int j = 0, pair = 0; j < 3; ++j)
      for (int r = 0; r <= j; ++r, ++pair) {
        const int col = 3 * k + j;
        const int* it = std::lower_bound(inner + outer(col), inner + outer(col + 1), 3 * k + r);
        block[pair] = static_cast<int>(it - inner);
      }
    slide_block_.push_back(block);
    any_on_jaw |= sliding_.on_jaw[i] != 0;
  }
  if (any_on_jaw) {
    // a: any jaw node; b: the farthest from a; c: the farthest from the line ab.
    const auto& jaw_nodes = mesh.jaw_nodes();
    const mesh::NodeMatrix& rest = mesh.rest_positions();
    if (jaw_nodes.size() < 3) Fail("nodes slide on the mandible, which has fewer than 3 nodes");
    const int a = jaw_nodes.front();
    int b = a, c = a;
    for (int n : jaw_nodes)
      if ((rest.row(n) - rest.row(a)).squaredNorm() > (rest.row(b) - rest.row(a)).squaredNorm())
        b = n;
    const Eigen::Vector3d ab = (rest.row(b) - rest.row(a)).transpose();
    double best = 0.0;
    for (int n : jaw_nodes) {
      const double area = ab.cross((rest.row(n) - rest.row(a)).transpose()).norm();
      if (area > best) best = area, c = n;
    }
    const Eigen::Vector3d ac = (rest.row(c) - rest.row(a)).transpose();
    if (!(best > 1e-6 * ab.squaredNorm()) || ab.norm() == 0.0)
      Fail("nodes slide on the mandible, whose nodes are collinear");
    Eigen::Matrix3d frame;
    frame << ab, ac, ab.cross(ac);
    jaw_reference_ = {a, b, c};
    jaw_reference_frame_inverse_ = frame.inverse();
  }
  lower_neighbors.clear();
  lower_neighbors.shrink_to_fit();

  // Scatter indices.
  scatter_.assign(static_cast<size_t>(num_tets) * kLocalPairs, -1);
  tbb::parallel_for(tbb::blocked_range<int>(0, num_tets, 1024), [&](const tbb::blocked_range<int>& r) {
    for (int t = r.begin(); t != r.end(); ++t) {
      int dof[12];
      for (int a = 0; a < 4; ++a)
        for (int c = 0; c < 3; ++c) {
          const int k = free_index_[tets(t, a)];
          dof[3 * a + c] = k >= 0 ? 3 * k + c : -1;
        }
      int* out = &scatter_[static_cast<size_t>(t) * kLocalPairs];
      for (int p = 0, pair = 0; p < 12; ++p)
        for (int q = p; q < 12; ++q, ++pair) {
          if (dof[p] < 0 || dof[q] < 0) continue;
          const int row = std::min(dof[p], dof[q]), col = std::max(dof[p], dof[q]);
          const int* begin = inner + outer(col);
          const int* end = inner + outer(col + 1);
          const int* it = std::lower_bound(begin, end, row);
          out[pair] = static_cast<int>(it - inner);
        }
    }
  });
}

template <typename Body>
void Assembler::ForEachTetColored(const Body& body) const {
  for (const std::vector<int>& color : colors_) {
    tbb::parallel_for(tbb::blocked_range<size_t>(0, color.size(), 64),
                      [&](const tbb::blocked_range<size_t>& r) {
                        for (size_t i = r.begin(); i != r.end(); ++i) body(color[i]);
                      });
  }
}

void Assembler::CheckInputs(const mesh::NodeMatrix& x, const Eigen::VectorXd& activations) const {
  mesh::CheckPositions(mesh_, x, "Assembler: positions");
  if (activations.size() != num_muscles()) {
    std::ostringstream s;
    s << "Assembler: expected " << num_muscles() << " activations, got " << activations.size();
    throw std::invalid_argument(s.str());
  }
  for (Eigen::Index m = 0; m < activations.size(); ++m) {
    if (!std::isfinite(activations(m))) {
      throw std::invalid_argument("Assembler: activation of muscle " + std::to_string(m) +
                                  " is not finite");
    }
  }
}

StiffnessMatrix Assembler::MakeStiffness() const { return pattern_; }

AssemblySummary Assembler::Evaluate(const mesh::NodeMatrix& x, const Eigen::VectorXd& activations,
                                    HessianKind kind, Eigen::VectorXd* forces,
                                    StiffnessMatrix* stiffness, bool count_indefinite) const {
  return EvaluateImpl(x, activations, kind, forces, stiffness, count_indefinite, nullptr, nullptr,
                      nullptr);
}

AssemblySummary Assembler::EvaluateWithSensitivityTerms(
    const mesh::NodeMatrix& x, const Eigen::VectorXd& activations, const Eigen::Vector3d& theta,
    HessianKind kind, StiffnessMatrix* stiffness, Eigen::MatrixXd* unit_forces,
    Eigen::MatrixXd* jaw_forces, bool count_indefinite) const {
  if (stiffness == nullptr || kind == HessianKind::kNone)
    Fail("EvaluateWithSensitivityTerms needs a stiffness and kExact or kProjected");
  if (!theta.allFinite()) throw std::invalid_argument("Assembler: jaw parameters are not finite");
  return EvaluateImpl(x, activations, kind, nullptr, stiffness, count_indefinite, &theta,
                      unit_forces, jaw_forces);
}

AssemblySummary Assembler::EvaluateImpl(const mesh::NodeMatrix& x,
                                        const Eigen::VectorXd& activations, HessianKind kind,
                                        Eigen::VectorXd* forces, StiffnessMatrix* stiffness,
                                        bool count_indefinite, const Eigen::Vector3d* theta,
                                        Eigen::MatrixXd* unit_forces,
                                        Eigen::MatrixXd* jaw_forces) const {
  const auto start = std::chrono::steady_clock::now();
  CheckInputs(x, activations);
  if (unit_forces != nullptr) unit_forces->setZero(num_free_dofs(), num_muscles());
  if (jaw_forces != nullptr) jaw_forces->setZero(num_free_dofs(), 3);
  const Eigen::VectorXd unused;
  if (stiffness != nullptr) {
    if (kind == HessianKind::kNone) Fail("a stiffness was requested with HessianKind::kNone");
    if (stiffness->rows() != pattern_.rows() || stiffness->nonZeros() != pattern_.nonZeros() ||
        !stiffness->isCompressed()) {
      Fail("stiffness matrix does not have the assembler's pattern (use MakeStiffness)");
    }
    std::fill(stiffness->valuePtr(), stiffness->valuePtr() + stiffness->nonZeros(), 0.0);
  } else {
    kind = HessianKind::kNone;
  }
  if (forces != nullptr) forces->setZero(num_free_dofs());
  const int num_tets = mesh_.num_tets();
  std::vector<double> energy(num_tets);
  std::vector<char> indefinite(num_tets, 0);
  const auto& tets = mesh_.tets();
  ForEachTetColored([&](int t) {
    TetState s;
    EvaluateTet(mesh_, materials_, t, x, activations, kind, forces != nullptr, count_indefinite,
                false, &s);
    energy[t] = s.energy;
    indefinite[t] = s.indefinite;
    if (forces != nullptr) {
      for (int a = 0; a < 4; ++a) {
        const int k = free_index_[tets(t, a)];
        if (k >= 0) forces->segment<3>(3 * k) += s.forces.segment<3>(3 * a);
      }
    }
    if (stiffness != nullptr) {
      const int* index = &scatter_[static_cast<size_t>(t) * kLocalPairs];
      double* values = stiffness->valuePtr();
      for (int p = 0, pair = 0; p < 12; ++p)
        for (int q = p; q < 12; ++q, ++pair)
          if (index[pair] >= 0) values[index[pair]] += s.stiffness(p, q);
    }
    // As UnitActivationForces.
    const int muscle = mesh_.muscle_id(t);
    if (unit_forces != nullptr && muscle >= 0) {
      TetState u;
      EvaluateTet(mesh_, materials_, t, x, unused, HessianKind::kNone, true, false, true, &u);
      for (int a = 0; a < 4; ++a) {
        const int k = free_index_[tets(t, a)];
        if (k >= 0) unit_forces->block<3, 1>(3 * k, muscle) += u.forces.segment<3>(3 * a);
      }
    }
    // As JawForceSensitivity (s.stiffness is this tet's Hessian of `kind`).
    if (jaw_forces != nullptr && kind != HessianKind::kNone) {
      bool has_jaw = false, has_free = false;
      for (int a = 0; a < 4; ++a) {
        has_jaw |= mesh_.role(tets(t, a)) == mesh::NodeRole::kJaw;
        has_free |= free_index_[tets(t, a)] >= 0;
      }
      if (has_jaw && has_free) {
        Eigen::Matrix<double, 12, 3> motion = Eigen::Matrix<double, 12, 3>::Zero();
        for (int a = 0; a < 4; ++a)
          if (mesh_.role(tets(t, a)) == mesh::NodeRole::kJaw)
            motion.block<3, 3>(3 * a, 0) =
                JawJacobian(jaw_, *theta, mesh_.rest_positions().row(tets(t, a)).transpose());
        const Eigen::Matrix<double, 12, 3> df = -s.stiffness * motion;
        for (int a = 0; a < 4; ++a) {
          const int k = free_index_[tets(t, a)];
          if (k >= 0) jaw_forces->block<3, 3>(3 * k, 0) += df.block<3, 3>(3 * a, 0);
        }
      }
    }
  });
  AssemblySummary summary;
  for (int t = 0; t < num_tets; ++t) {
    summary.energy += energy[t];
    summary.energy_magnitude += std::abs(energy[t]);
    summary.indefinite_tets += indefinite[t];
  }
  summary.energy += AddSliding(x, forces, stiffness, &summary.energy_magnitude, kind);
  {
    const double pressure = AddPressures(x, activations, forces, unit_forces);
    summary.energy += pressure;
    summary.energy_magnitude += std::abs(pressure);
  }
  if (jaw_forces != nullptr && kind != HessianKind::kNone) AddSlidingJawForces(x, *theta, jaw_forces);
  summary.seconds =
      std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
  return summary;
}

double Assembler::Energy(const mesh::NodeMatrix& x, const Eigen::VectorXd& activations) const {
  CheckInputs(x, activations);
  const int num_tets = mesh_.num_tets();
  std::vector<double> energy(num_tets);
  tbb::parallel_for(tbb::blocked_range<int>(0, num_tets, 256), [&](const tbb::blocked_range<int>& r) {
    for (int t = r.begin(); t != r.end(); ++t) {
      TetState s;
      EvaluateTet(mesh_, materials_, t, x, activations, HessianKind::kNone, false, false, false, &s);
      energy[t] = s.energy;
    }
  });
  double sum = 0.0;
  for (double e : energy) sum += e;
  return sum + AddSliding(x, nullptr, nullptr, nullptr) + AddPressures(x, activations, nullptr, nullptr);
}

mesh::NodeMatrix Assembler::NodalForces(const mesh::NodeMatrix& x,
                                        const Eigen::VectorXd& activations) const {
  CheckInputs(x, activations);
  mesh::NodeMatrix out = mesh::NodeMatrix::Zero(mesh_.num_nodes(), 3);
  ForEachTetColored([&](int t) {
    TetState s;
    EvaluateTet(mesh_, materials_, t, x, activations, HessianKind::kNone, true, false, false, &s);
    for (int a = 0; a < 4; ++a) out.row(mesh_.tets()(t, a)) += s.forces.segment<3>(3 * a).transpose();
  });
  if (!sliding_.empty()) {
    const Eigen::Isometry3d pose = JawPoseOf(x);
    for (size_t i = 0; i < sliding_.nodes.size(); ++i) {
      const int n = sliding_.nodes[i];
      out.row(n) += SlidingTerm(sliding_, static_cast<int>(i), x.row(n).transpose(),
                                mesh_.rest_positions().row(n).transpose(), pose)
                        .force.transpose();
    }
  }
  for (size_t j = 0; j < pressure_forces_.size(); ++j) {
    const double a = activations(mesh_.num_muscles() + static_cast<Eigen::Index>(j));
    for (const auto& [n, force] : pressure_forces_[j]) out.row(n) += a * force.transpose();
  }
  return out;
}

Eigen::MatrixXd Assembler::UnitActivationForces(const mesh::NodeMatrix& x) const {
  CheckInputs(x, Eigen::VectorXd::Zero(num_muscles()));
  Eigen::MatrixXd g = Eigen::MatrixXd::Zero(num_free_dofs(), num_muscles());
  const Eigen::VectorXd unused;
  ForEachTetColored([&](int t) {
    const int muscle = mesh_.muscle_id(t);
    if (muscle < 0) return;
    TetState s;
    EvaluateTet(mesh_, materials_, t, x, unused, HessianKind::kNone, true, false, true, &s);
    for (int a = 0; a < 4; ++a) {
      const int k = free_index_[mesh_.tets()(t, a)];
      if (k >= 0) g.block<3, 1>(3 * k, muscle) += s.forces.segment<3>(3 * a);
    }
  });
  AddPressures(x, Eigen::VectorXd::Zero(num_muscles()), nullptr, &g);
  return g;
}

double Assembler::AddPressures(const mesh::NodeMatrix& x, const Eigen::VectorXd& activations,
                               Eigen::VectorXd* forces, Eigen::MatrixXd* unit_forces) const {
  double energy = 0.0;
  for (size_t j = 0; j < pressure_forces_.size(); ++j) {
    const Eigen::Index column = mesh_.num_muscles() + static_cast<Eigen::Index>(j);
    const double a = activations(column);
    for (const auto& [n, force] : pressure_forces_[j]) {
      energy -= a * force.dot((x.row(n) - mesh_.rest_positions().row(n)).transpose());
      const int k = free_index_[n];
      if (k < 0) continue;
      if (forces != nullptr) forces->segment<3>(3 * k) += a * force;
      if (unit_forces != nullptr) unit_forces->block<3, 1>(3 * k, column) += force;
    }
  }
  return energy;
}

void Assembler::ApplyJaw(const Eigen::Vector3d& theta, mesh::NodeMatrix* x) const {
  if (!theta.allFinite()) throw std::invalid_argument("Assembler: jaw parameters are not finite");
  if (x->rows() != mesh_.num_nodes()) Fail("ApplyJaw: positions have the wrong number of rows");
  for (int n : mesh_.jaw_nodes())
    x->row(n) = JawPosition(jaw_, theta, mesh_.rest_positions().row(n).transpose()).transpose();
}

Eigen::MatrixXd Assembler::JawMotion(const Eigen::Vector3d& theta) const {
  Eigen::MatrixXd out = Eigen::MatrixXd::Zero(3 * mesh_.num_nodes(), 3);
  for (int n : mesh_.jaw_nodes())
    out.block<3, 3>(3 * n, 0) = JawJacobian(jaw_, theta, mesh_.rest_positions().row(n).transpose());
  return out;
}

Eigen::MatrixXd Assembler::JawForceSensitivity(const mesh::NodeMatrix& x,
                                               const Eigen::VectorXd& activations,
                                               const Eigen::Vector3d& theta,
                                               HessianKind kind) const {
  CheckInputs(x, activations);
  if (kind == HessianKind::kNone) Fail("JawForceSensitivity needs kExact or kProjected");
  Eigen::MatrixXd out = Eigen::MatrixXd::Zero(num_free_dofs(), 3);
  const auto& tets = mesh_.tets();
  ForEachTetColored([&](int t) {
    bool has_jaw = false, has_free = false;
    for (int a = 0; a < 4; ++a) {
      has_jaw |= mesh_.role(tets(t, a)) == mesh::NodeRole::kJaw;
      has_free |= free_index_[tets(t, a)] >= 0;
    }
    if (!has_jaw || !has_free) return;
    TetState s;
    EvaluateTet(mesh_, materials_, t, x, activations, kind, false, false, false, &s);
    Eigen::Matrix<double, 12, 3> motion = Eigen::Matrix<double, 12, 3>::Zero();
    for (int a = 0; a < 4; ++a)
      if (mesh_.role(tets(t, a)) == mesh::NodeRole::kJaw)
        motion.block<3, 3>(3 * a, 0) =
            JawJacobian(jaw_, theta, mesh_.rest_positions().row(tets(t, a)).transpose());
    const Eigen::Matrix<double, 12, 3> df = -s.stiffness * motion;
    for (int a = 0; a < 4; ++a) {
      const int k = free_index_[tets(t, a)];
      if (k >= 0) out.block<3, 3>(3 * k, 0) += df.block<3, 3>(3 * a, 0);
    }
  });
  AddSlidingJawForces(x, theta, &out);
  return out;
}

Eigen::Isometry3d Assembler::JawPoseOf(const mesh::NodeMatrix& x) const {
  Eigen::Isometry3d pose = Eigen::Isometry3d::Identity();
  if (jaw_reference_[0] < 0) return pose;
  const auto [a, b, c] = jaw_reference_;
  const Eigen::Vector3d ab = (x.row(b) - x.row(a)).transpose();
  const Eigen::Vector3d ac = (x.row(c) - x.row(a)).transpose();
  Eigen::Matrix3d frame;
  frame << ab, ac, ab.cross(ac);
  pose.linear() = frame * jaw_reference_frame_inverse_;
  pose.translation() = x.row(a).transpose() - pose.linear() * mesh_.rest_positions().row(a).transpose();
  return pose;
}

double Assembler::AddSliding(const mesh::NodeMatrix& x, Eigen::VectorXd* forces,
                             StiffnessMatrix* stiffness, double* magnitude,
                             HessianKind kind) const {
  if (sliding_.empty()) return 0.0;
  const Eigen::Isometry3d pose = JawPoseOf(x);
  double energy = 0.0;
  for (size_t i = 0; i < sliding_.nodes.size(); ++i) {
    const int n = sliding_.nodes[i];
    const SlidingNodeTerm term =
        SlidingTerm(sliding_, static_cast<int>(i), x.row(n).transpose(),
                    mesh_.rest_positions().row(n).transpose(), pose, kind == HessianKind::kProjected);
    energy += term.energy;
    const int k = slide_free_[i];
    if (forces != nullptr) forces->segment<3>(3 * k) += term.force;
    if (stiffness != nullptr) {
      double* values = stiffness->valuePtr();
      for (int j = 0, pair = 0; j < 3; ++j)
        for (int r = 0; r <= j; ++r, ++pair) values[slide_block_[i][pair]] += term.hessian(r, j);
    }
  }
  if (magnitude != nullptr) *magnitude += energy;  // Each term is ≥ 0.
  return energy;
}

void Assembler::AddSlidingJawForces(const mesh::NodeMatrix& x, const Eigen::Vector3d& theta,
                                    Eigen::MatrixXd* jaw_forces) const {
  if (sliding_.empty()) return;
  const Eigen::Isometry3d pose = JawTransform(jaw_, theta);
  for (size_t i = 0; i < sliding_.nodes.size(); ++i) {
    if (sliding_.on_jaw[i] == 0) continue;
    const int n = sliding_.nodes[i];
    jaw_forces->block<3, 3>(3 * slide_free_[i], 0) += SlidingJawForceSensitivity(
        sliding_, static_cast<int>(i), x.row(n).transpose(),
        mesh_.rest_positions().row(n).transpose(), jaw_, theta, pose);
  }
}

}  // namespace physeme::fem
