// Pressure actuators: surfaces of the flesh pushed by a pressure the speaker
// controls (the air in the mouth puffing the cheeks out), each an actuator
// like a muscle, whose activation a ∈ [0, 1] scales its peak pressure:
//
//   E_p(x, a) = −Σ_j a_j Σ_n F_jn · (x_n − X_n),
//   F_jn = −p_j Σ_{triangles t ∋ n} (b_t − a_t) × (c_t − a_t) / 6,
//
// the triangles' rest area vectors (out of the flesh, into the air) shared by
// their corners: a dead load, pushing along the rest normal however the
// surface turns. That keeps the load conservative (a pressure that follows an
// open surface is not) with zero stiffness; it is exact to first order in the
// surface's rotation (a cheek that bulges 10 mm over 40 mm turns by ~15°, and
// the load's direction by as much).
//
// PressureLoads validates the triangles; UnitPressureForces gives each load's
// per-node force at unit activation (N), which the Assembler adds to the
// flesh's forces with the load's activation. Pure functions; thread-safe.
#pragma once

#include <Eigen/Core>
#include <string>
#include <utility>
#include <vector>

namespace physeme::fem {

struct PressureLoad {
  // #triangles × 3 node ids, counter-clockwise seen from the air (the
  // triangle's normal points out of the flesh).
  Eigen::Matrix<int, Eigen::Dynamic, 3, Eigen::RowMajor> triangles;
  double max_pressure_pa = 0.0;  // Pressure at activation 1, Pa (> 0).
};

struct PressureLoads {
  std::vector<PressureLoad> loads;

  bool empty() const { return loads.empty(); }
  int size() const { return static_cast<int>(loads.size()); }
  bool IsValid(int num_nodes, std::string* why) const;
};

// Per load, (node, force at unit activation in N) for every node the load's
// triangles touch at `rest` (#nodes × 3, metres), nodes ascending.
std::vector<std::vector<std::pair<int, Eigen::Vector3d>>> UnitPressureForces(
    const PressureLoads& loads, const Eigen::Matrix<double, Eigen::Dynamic, 3>& rest);

}  // namespace physeme::fem
