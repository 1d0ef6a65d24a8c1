#include "physeme/fem/pressure.h"

#include <cmath>
#include <map>
#include <string>

namespace physeme::fem {

bool PressureLoads::IsValid(int num_nodes, std::string* why) const {
  for (size_t j = 0; j < loads.size(); ++j) {
    const PressureLoad& load = loads[j];
    const std::string which = "pressure load " + std::to_string(j);
    auto fail = [&](const std::string& m) {
      if (why) *why = which + ": " + m;
      return false;
    };
    if (load.triangles.rows() == 0) return fail("has no triangles");
    if (!(load.max_pressure_pa > 0.0) || !std::isfinite(load.max_pressure_pa))
      return fail("the peak pressure must be positive and finite");
    if (load.triangles.minCoeff() < 0 || load.triangles.maxCoeff() >= num_nodes)
      return fail("a triangle's node is out of range");
  }
  return true;
}

std::vector<std::vector<std::pair<int, Eigen::Vector3d>>> UnitPressureForces(
    const PressureLoads& loads, const Eigen::Matrix<double, Eigen::Dynamic, 3>& rest) {
  std::vector<std::vector<std::pair<int, Eigen::Vector3d>>> out;
  for (const PressureLoad& load : loads.loads) {
    std::map<int, Eigen::Vector3d> forces;
    for (Eigen::Index t = 0; t < load.triangles.rows(); ++t) {
      const Eigen::Vector3d a = rest.row(load.triangles(t, 0)).transpose();
      const Eigen::Vector3d b = rest.row(load.triangles(t, 1)).transpose();
      const Eigen::Vector3d c = rest.row(load.triangles(t, 2)).transpose();
      // The air pushes the flesh against the triangle's normal (into the flesh).
      const Eigen::Vector3d share = -load.max_pressure_pa * (b - a).cross(c - a) / 6.0;
      for (int k = 0; k < 3; ++k) {
        auto [it, inserted] = forces.try_emplace(load.triangles(t, k), Eigen::Vector3d::Zero());
        it->second += share;
      }
    }
    out.emplace_back(forces.begin(), forces.end());
  }
  return out;
}

}  // namespace physeme::fem
