// Everything the per-frame inverse solve needs about one face, in one object:
// the rest mesh, its Assembler (materials, jaw frame), the embedded markers,
// the anatomical ranges of the jaw parameters and the range of each actuator's
// activation.
//
// Activations are changes from the rest state, whose activations are all 0.
// A muscle with resting tone t (the neutral face is not a dead face: its
// muscles carry a resting drive, balanced at the rest shape by the tissue's
// prestress) may relax below it and contract up to its peak, so its
// activation lies in [−t, 1 − t]; without tone (the default) in [0, 1]. The
// mechanics are those of the change (fibre stress a σmax f(ε), the tone's
// stress and the prestress cancelling along the fibre).
//
// FaceModel owns the mesh on the heap, so the Assembler's reference to it
// stays valid when the FaceModel is moved. Build one from parts (tests,
// benchmarks) or from a validated model bundle (FromBundle; the worker's
// LoadModel). Immutable after construction; any number of ShardSolvers on
// any threads may share one.
//
// Units: metres, radians (the bundle's jaw opening range is in degrees and is
// converted), dimensionless activations.
#pragma once

#include <Eigen/Core>
#include <memory>
#include <string>
#include <vector>

#include "physeme/fem/assembler.h"
#include "physeme/fem/jaw.h"
#include "physeme/markers/embedding.h"
#include "physeme/mesh/tet_mesh.h"
#include "physeme/v1/model.pb.h"

namespace physeme::inverse {

// Box bounds on θ = (opening α rad, left slide m, right slide m), and the
// rest pose the jaw prior pulls toward.
struct JawLimits {
  Eigen::Vector3d lower{-0.05, -0.003, -0.003};  // rad, m, m.
  Eigen::Vector3d upper{0.40, 0.008, 0.008};     // rad, m, m.
  Eigen::Vector3d rest{0.0, 0.0, 0.0};           // Inside [lower, upper].

  bool IsValid(std::string* why) const;
};

class FaceModel {
 public:
  // `rest_tones`: one per actuator in [0, 1), empty for none. Throws
  // std::invalid_argument when materials, jaw, limits, sliding or tones are
  // invalid or a marker does not fit the mesh.
  FaceModel(mesh::TetMesh mesh, fem::Materials materials, fem::JawFrame jaw, JawLimits limits,
            std::vector<markers::EmbeddedMarker> markers, fem::SlidingSupport sliding = {},
            fem::PressureLoads pressures = {}, Eigen::VectorXd rest_tones = {});

  // From a model bundle (model/bundle.h; validated again here): materials and
  // muscle σmax, passive curve (p1 = passive_stress_pa / σmax) and resting
  // tone, jaw frame (condyle distance = |left − right condyle|), jaw
  // limits (opening_{min,max}_deg, slide_{min,max}_m for both condyles; rest
  // = 0 clamped into the box), skin markers with their rigid flags.
  // Throws std::invalid_argument.
  static FaceModel FromBundle(const v1::ModelBundle& bundle);

  FaceModel(FaceModel&&) = default;
  FaceModel& operator=(FaceModel&&) = default;

  const mesh::TetMesh& mesh() const { return *mesh_; }
  const fem::Assembler& assembler() const { return *assembler_; }
  const markers::MarkerSet& markers() const { return markers_; }
  const JawLimits& jaw_limits() const { return limits_; }
  // Actuators: the muscles of fibres, then the pressure actuators.
  int num_muscles() const { return assembler_->num_muscles(); }
  int num_markers() const { return markers_.size(); }
  // Per actuator: −(resting tone) and 1 − (resting tone), the bounds of its
  // activation (see the top of this file).
  const Eigen::VectorXd& activation_lower() const { return activation_lower_; }
  const Eigen::VectorXd& activation_upper() const { return activation_upper_; }

 private:
  std::unique_ptr<mesh::TetMesh> mesh_;
  std::unique_ptr<fem::Assembler> assembler_;
  markers::MarkerSet markers_;
  JawLimits limits_;
  Eigen::VectorXd activation_lower_, activation_upper_;
};

}  // namespace physeme::inverse
