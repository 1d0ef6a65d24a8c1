// Assembly of the flesh's total energy E(x, a), internal forces f = −∂E/∂x_F
// and stiffness K_FF = ∂²E/∂x_F² over the free degrees of freedom.
//
// E(x, a) = Σ_tets V_t [W_MR(F_t; region) + W_fiber(F_t; a_{muscle(t)})] + E_s + E_p
// (material/mooney_rivlin.h, material/fiber.h; E_s the sliding supports of
// fem/sliding.h, whose mandible-carried planes take their pose from the jaw
// nodes of x, so x must hold them as ApplyJaw placed them; E_p the pressure
// actuators of fem/pressure.h). Positions x are #nodes × 3
// (metres, mesh::NodeMatrix); fixed and jaw-driven nodes take whatever x
// holds (use ApplyJaw to place the jaw nodes for θ). Activations a: one per
// muscle of the mesh and then one per pressure load (num_muscles() counts
// both: every actuator the inverse solves for), dimensionless, normally in [0, 1].
//
// Free DOF numbering: node n (free) owns dofs 3·k + c where k is n's index in
// mesh.free_nodes() and c ∈ {x, y, z}. Forces are in N, stiffness in N/m.
//
// The stiffness pattern of K_FF is computed once at construction: an Eigen
// column-major sparse matrix holding the UPPER triangle (row ≤ col), as
// CHOLMOD's stype = 1 expects. MakeStiffness() returns a matrix with that
// pattern; Evaluate() refills its values in place through per-tet scatter
// indices (the pattern never changes, so a symbolic factorization can be
// reused). Tets are greedily colored so that tets of one color share no node;
// each color is assembled in parallel with TBB without locks, and the result
// is deterministic (bitwise independent of the thread count).
//
// Activations enter linearly: f = f₀(x) + Σᵢ aᵢ gᵢ(x) with gᵢ the force of
// muscle i at unit activation (UnitActivationForces).
//
// User errors (wrong sizes, non-finite x or a, bad parameters) throw
// std::invalid_argument. The Assembler keeps a reference to the mesh, which
// must outlive it. Const methods may be called from several threads at once
// on different output objects.
#pragma once

#include <Eigen/Core>
#include <Eigen/SparseCore>
#include <array>
#include <string>
#include <vector>

#include "physeme/fem/jaw.h"
#include "physeme/fem/pressure.h"
#include "physeme/fem/sliding.h"
#include "physeme/material/fiber.h"
#include "physeme/material/kernel.h"
#include "physeme/material/mooney_rivlin.h"
#include "physeme/mesh/tet_mesh.h"

namespace physeme::fem {

// Upper triangle of the free-DOF stiffness, column-major, compressed.
using StiffnessMatrix = Eigen::SparseMatrix<double, Eigen::ColMajor, int>;

struct Materials {
  // Tissue parameters per material region id; needs ≥ mesh.num_materials()
  // entries (one default region if left empty).
  std::vector<material::MooneyRivlinParams> regions;
  // Fiber parameters per muscle id; empty = defaults for every muscle, else
  // ≥ mesh.num_muscles() entries.
  std::vector<material::FiberParams> muscles;

  bool IsValid(std::string* why) const;
};

// What one assembly pass reports.
struct AssemblySummary {
  double energy = 0.0;        // E(x, a), J.
  double energy_magnitude = 0.0;  // Σ_tets |E_t|, J: the scale of E's round-off.
  int indefinite_tets = 0;    // Tets whose Hessian PSD projection changes (if computed).
  double seconds = 0.0;       // Wall time of the pass.
};

class Assembler {
 public:
  // Throws std::invalid_argument if materials, jaw or sliding are invalid, do
  // not cover the mesh's material/muscle ids, or a sliding node is not free
  // (or slides on a mandible with fewer than three non-collinear jaw nodes).
  Assembler(const mesh::TetMesh& mesh, Materials materials, JawFrame jaw = {},
            SlidingSupport sliding = {}, PressureLoads pressures = {});

  const mesh::TetMesh& mesh() const { return mesh_; }
  const JawFrame& jaw() const { return jaw_; }
  const Materials& materials() const { return materials_; }
  const SlidingSupport& sliding() const { return sliding_; }
  int num_free_dofs() const { return 3 * static_cast<int>(mesh_.free_nodes().size()); }
  // Actuators: the mesh's muscles, then the pressure loads.
  int num_muscles() const { return mesh_.num_muscles() + pressures_.size(); }
  const PressureLoads& pressures() const { return pressures_; }
  // Free index of each node (−1 for fixed and jaw nodes); dofs are 3·index + c.
  const std::vector<int>& free_index() const { return free_index_; }
  int num_colors() const { return static_cast<int>(colors_.size()); }

  // Empty K_FF with the fixed pattern (upper triangle), values zero.
  StiffnessMatrix MakeStiffness() const;

  // One pass over all tets. Always computes the energy. `forces` (resized to
  // #free dofs) receives f_F = −∂E/∂x_F if non-null; `stiffness` (from
  // MakeStiffness) receives K_FF of `kind` (kExact or kProjected) if non-null.
  // `count_indefinite` makes the summary count the tets whose PSD projection
  // changes their Hessian (costs one SVD per tet in kExact mode).
  AssemblySummary Evaluate(const mesh::NodeMatrix& x, const Eigen::VectorXd& activations,
                           material::HessianKind kind, Eigen::VectorXd* forces,
                           StiffnessMatrix* stiffness, bool count_indefinite = false) const;

  // Evaluate(x, a, kind, nullptr, stiffness, count_indefinite) plus, in the
  // same loop over tets, `unit_forces` = UnitActivationForces(x) and
  // `jaw_forces` = JawForceSensitivity(x, a, θ, kind) when non-null (the same
  // values; one pass instead of three). `stiffness` and kind ≠ kNone are
  // required. Used by the sensitivity solve.
  AssemblySummary EvaluateWithSensitivityTerms(const mesh::NodeMatrix& x,
                                               const Eigen::VectorXd& activations,
                                               const Eigen::Vector3d& theta,
                                               material::HessianKind kind,
                                               StiffnessMatrix* stiffness,
                                               Eigen::MatrixXd* unit_forces,
                                               Eigen::MatrixXd* jaw_forces,
                                               bool count_indefinite = false) const;

  // E(x, a) only.
  double Energy(const mesh::NodeMatrix& x, const Eigen::VectorXd& activations) const;

  // Internal forces −∂E/∂x on every node (#nodes × 3, N): at fixed and jaw
  // nodes this is minus the reaction the support must supply.
  mesh::NodeMatrix NodalForces(const mesh::NodeMatrix& x, const Eigen::VectorXd& activations) const;

  // gᵢ: free-DOF forces of each muscle at unit activation without passive
  // part (#free dofs × #muscles, dense). ∂f_F/∂aᵢ = gᵢ exactly.
  Eigen::MatrixXd UnitActivationForces(const mesh::NodeMatrix& x) const;

  // Sets the jaw nodes of x to their positions for θ (see jaw.h).
  void ApplyJaw(const Eigen::Vector3d& theta, mesh::NodeMatrix* x) const;

  // ∂x_J/∂θ for every node (#nodes·3 × 3; zero rows for non-jaw nodes).
  Eigen::MatrixXd JawMotion(const Eigen::Vector3d& theta) const;

  // ∂f_F/∂θ = −K_FJ ∂x_J/∂θ (#free dofs × 3, N per unit θ) at x, with the
  // element Hessians of `kind`.
  Eigen::MatrixXd JawForceSensitivity(const mesh::NodeMatrix& x, const Eigen::VectorXd& activations,
                                      const Eigen::Vector3d& theta,
                                      material::HessianKind kind) const;

  // Throws std::invalid_argument unless x is #nodes × 3 and finite and a has
  // #muscles finite entries.
  void CheckInputs(const mesh::NodeMatrix& x, const Eigen::VectorXd& activations) const;

 private:
  // Calls body(tet) for every tet, color by color, in parallel within a color.
  template <typename Body>
  void ForEachTetColored(const Body& body) const;
  // Evaluate, optionally with the sensitivity terms (theta needed for jaw_forces).
  AssemblySummary EvaluateImpl(const mesh::NodeMatrix& x, const Eigen::VectorXd& activations,
                               material::HessianKind kind, Eigen::VectorXd* forces,
                               StiffnessMatrix* stiffness, bool count_indefinite,
                               const Eigen::Vector3d* theta, Eigen::MatrixXd* unit_forces,
                               Eigen::MatrixXd* jaw_forces) const;

  // The mandible's pose read off the jaw nodes of x (identity without
  // mandible-carried sliding nodes): exact for x placed by ApplyJaw.
  Eigen::Isometry3d JawPoseOf(const mesh::NodeMatrix& x) const;
  // Adds the sliding supports' energy (returned; |energy| to *magnitude),
  // forces and stiffness (either may be null; kProjected: PSD blocks).
  double AddSliding(const mesh::NodeMatrix& x, Eigen::VectorXd* forces,
                    StiffnessMatrix* stiffness, double* magnitude,
                    material::HessianKind kind = material::HessianKind::kExact) const;
  // The pressure loads' energy at x (returned) and forces on the free dofs
  // (added to *forces if non-null), at `activations`; their unit forces into
  // the columns after the muscles' of *unit_forces if non-null.
  double AddPressures(const mesh::NodeMatrix& x, const Eigen::VectorXd& activations,
                      Eigen::VectorXd* forces, Eigen::MatrixXd* unit_forces) const;
  // Adds the sliding supports' ∂f/∂θ to *jaw_forces (#free dofs × 3).
  void AddSlidingJawForces(const mesh::NodeMatrix& x, const Eigen::Vector3d& theta,
                           Eigen::MatrixXd* jaw_forces) const;

  const mesh::TetMesh& mesh_;
  Materials materials_;
  JawFrame jaw_;
  SlidingSupport sliding_;
  PressureLoads pressures_;
  // Per pressure load, (node, force at unit activation) at rest.
  std::vector<std::vector<std::pair<int, Eigen::Vector3d>>> pressure_forces_;
  // Per sliding node: its free index, and the value indices of its diagonal
  // block's upper triangle in K_FF ((0,0) (0,1) (1,1) (0,2) (1,2) (2,2)).
  std::vector<int> slide_free_;
  std::vector<std::array<int, 6>> slide_block_;
  // Three jaw nodes spanning the mandible and the inverse of their rest frame
  // [b − a, c − a, (b − a) × (c − a)] (for JawPoseOf).
  std::array<int, 3> jaw_reference_{-1, -1, -1};
  Eigen::Matrix3d jaw_reference_frame_inverse_ = Eigen::Matrix3d::Identity();
  std::vector<int> free_index_;
  std::vector<std::vector<int>> colors_;  // Tets of each color.
  StiffnessMatrix pattern_;
  // Per tet, for the 78 local pairs (p ≤ q) of its 12 dofs: index into the
  // value array of K_FF, or −1 where a dof is not free.
  std::vector<int> scatter_;
};

}  // namespace physeme::fem
