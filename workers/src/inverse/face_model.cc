#include "physeme/inverse/face_model.h"

#include <cmath>
#include <stdexcept>

#include "physeme/model/bundle.h"

namespace physeme::inverse {

bool JawLimits::IsValid(std::string* why) const {
  auto fail = [&](const char* m) {
    if (why) *why = m;
    return false;
  };
  if (!lower.allFinite() || !upper.allFinite() || !rest.allFinite())
    return fail("jaw limits must be finite");
  if ((lower.array() > upper.array()).any()) return fail("jaw limits need lower ≤ upper");
  if ((rest.array() < lower.array()).any() || (rest.array() > upper.array()).any())
    return fail("the jaw rest pose must lie within the limits");
  return true;
}

FaceModel::FaceModel(mesh::TetMesh mesh, fem::Materials materials, fem::JawFrame jaw,
                     JawLimits limits, std::vector<markers::EmbeddedMarker> marker_list,
                     fem::SlidingSupport sliding, fem::PressureLoads pressures,
                     Eigen::VectorXd rest_tones)
    : mesh_(std::make_unique<mesh::TetMesh>(std::move(mesh))), limits_(limits) {
  std::string why;
  if (!limits_.IsValid(&why)) throw std::invalid_argument("FaceModel: " + why);
  assembler_ = std::make_unique<fem::Assembler>(*mesh_, std::move(materials), jaw,
                                                std::move(sliding), std::move(pressures));
  const int actuators = assembler_->num_muscles();
  if (rest_tones.size() == 0) rest_tones = Eigen::VectorXd::Zero(actuators);
  if (rest_tones.size() != actuators)
    throw std::invalid_argument("FaceModel: " + std::to_string(rest_tones.size()) +
                                " resting tones for " + std::to_string(actuators) + " actuators");
  for (int m = 0; m < actuators; ++m)
    if (!(rest_tones(m) >= 0.0 && rest_tones(m) < 1.0))
      throw std::invalid_argument("FaceModel: actuator " + std::to_string(m) +
                                  "'s resting tone " + std::to_string(rest_tones(m)) +
                                  " is not in [0, 1)");
  activation_lower_ = Eigen::VectorXd::Zero(actuators) - rest_tones;  // +0, not −0, at no tone.
  activation_upper_ = Eigen::VectorXd::Ones(actuators) - rest_tones;
  markers_ = markers::MarkerSet::Create(std::move(marker_list), mesh_->num_nodes());
  if (markers_.size() == 0) throw std::invalid_argument("FaceModel: the model has no markers");
}

FaceModel FaceModel::FromBundle(const v1::ModelBundle& bundle) {
  mesh::TetMesh mesh = model::ToTetMesh(bundle);  // Validates the bundle.
  fem::Materials materials;
  for (const v1::Material& m : bundle.materials()) {
    material::MooneyRivlinParams p;
    p.mu10 = m.mu10_pa();
    p.mu01 = m.mu01_pa();
    p.kappa = m.kappa_pa();
    materials.regions.push_back(p);
  }
  fem::PressureLoads pressures;
  Eigen::VectorXd rest_tones(bundle.muscles_size());
  for (int i = 0; i < bundle.muscles_size(); ++i) {
    const v1::Muscle& m = bundle.muscles(i);
    rest_tones(i) = m.rest_tone();
    if (m.pressure_triangles_size() > 0) {
      fem::PressureLoad load;
      load.max_pressure_pa = m.sigma_max_pa();
      load.triangles = Eigen::Map<const Eigen::Matrix<int, Eigen::Dynamic, 3, Eigen::RowMajor>>(
          m.pressure_triangles().data(), m.pressure_triangles_size() / 3, 3);
      pressures.loads.push_back(std::move(load));
      continue;
    }
    material::FiberParams f;
    if (m.sigma_max_pa() > 0.0) f.sigma_max = m.sigma_max_pa();
    if (m.passive_stress_pa() > 0.0) f.p1 = m.passive_stress_pa() / f.sigma_max;
    materials.muscles.push_back(f);
  }
  // Activations follow the bundle's muscles: the mesh's (tet_muscle ids) and
  // then the pressure actuators, so no muscle of fibres may be without tets.
  if (mesh.num_muscles() + pressures.size() != bundle.muscles_size())
    throw std::invalid_argument("model.pb: " + std::to_string(bundle.muscles_size()) +
                                " muscles but the tets name only " +
                                std::to_string(mesh.num_muscles()) + " and " +
                                std::to_string(pressures.size()) + " are pressure actuators");
  const v1::JawFrame& j = bundle.jaw();
  auto vec = [](const google::protobuf::RepeatedField<double>& r) {
    return Eigen::Vector3d(r.Get(0), r.Get(1), r.Get(2));
  };
  fem::JawFrame jaw;
  jaw.tmj_point = vec(j.tmj_axis_point());
  jaw.tmj_axis = vec(j.tmj_axis_direction()).normalized();
  jaw.slide_direction = vec(j.slide_direction()).normalized();
  jaw.condyle_distance = (vec(j.condyle_left()) - vec(j.condyle_right())).norm();
  JawLimits limits;
  // proto3 cannot tell "unset" from 0: an all-zero range keeps the defaults.
  constexpr double kDeg = M_PI / 180.0;
  if (j.opening_min_deg() != 0.0 || j.opening_max_deg() != 0.0) {
    limits.lower(0) = j.opening_min_deg() * kDeg;
    limits.upper(0) = j.opening_max_deg() * kDeg;
  }
  if (j.slide_min_m() != 0.0 || j.slide_max_m() != 0.0) {
    limits.lower.tail<2>().setConstant(j.slide_min_m());
    limits.upper.tail<2>().setConstant(j.slide_max_m());
  }
  limits.rest = Eigen::Vector3d::Zero().cwiseMax(limits.lower).cwiseMin(limits.upper);
  std::vector<markers::EmbeddedMarker> list;
  for (const v1::Marker& m : bundle.markers()) {
    markers::EmbeddedMarker e;
    e.name = m.name();
    for (int k = 0; k < 3; ++k) e.nodes(k) = bundle.skin_triangles(3 * m.triangle() + k);
    e.barycentric = vec(m.barycentric());
    e.offset = m.offset_m();
    e.rigid = m.rigid();
    list.push_back(std::move(e));
  }
  fem::SlidingSupport sliding;
  const int num_slide = bundle.slide_nodes_size();
  sliding.nodes.assign(bundle.slide_nodes().begin(), bundle.slide_nodes().end());
  sliding.normals = Eigen::Map<const Eigen::Matrix<double, Eigen::Dynamic, 3, Eigen::RowMajor>>(
      bundle.slide_normals().data(), num_slide, 3);
  sliding.areas = Eigen::Map<const Eigen::VectorXd>(bundle.slide_areas_m2().data(), num_slide);
  sliding.on_jaw.assign(bundle.slide_on_jaw().begin(), bundle.slide_on_jaw().end());
  sliding.lift_off.assign(bundle.slide_lift_off().begin(), bundle.slide_lift_off().end());
  if (bundle.slide_curvatures_size() != 0)
    for (int i = 0; i < num_slide; ++i)
      sliding.curvatures.push_back(Eigen::Map<const Eigen::Matrix<double, 3, 3, Eigen::RowMajor>>(
          bundle.slide_curvatures().data() + 9 * i));
  return FaceModel(std::move(mesh), std::move(materials), jaw, limits, std::move(list),
                   std::move(sliding), std::move(pressures), std::move(rest_tones));
}

}  // namespace physeme::inverse
