#include "physeme/mesh/generators.h"

#include <Eigen/Geometry>
#include <Eigen/LU>
#include <algorithm>
#include <array>
#include <cmath>
#include <stdexcept>

namespace physeme::mesh {
namespace {

// The 6 tets of the Kuhn split of the unit cube: paths 000 → 111 along the
// axes in each order. Returned as corner bit masks (bit a = +1 along axis a).
std::vector<std::array<int, 4>> KuhnTets() {
  std::vector<std::array<int, 4>> out;
  std::array<int, 3> perm{0, 1, 2};
  do {
    std::array<int, 4> tet{};
    int corner = 0;
    tet[0] = corner;
    for (int s = 0; s < 3; ++s) {
      corner |= 1 << perm[s];
      tet[s + 1] = corner;
    }
    out.push_back(tet);
  } while (std::next_permutation(perm.begin(), perm.end()));
  return out;
}

// Splits a structured (n0+1)(n1+1)(n2+1) node grid into tets, positively
// oriented with respect to `positions`.
TetMatrix SplitGrid(int n0, int n1, int n2, const NodeMatrix& positions) {
  const auto kuhn = KuhnTets();
  auto index = [&](int i, int j, int k) { return i + (n0 + 1) * (j + (n1 + 1) * k); };
  TetMatrix tets(6 * n0 * n1 * n2, 4);
  int t = 0;
  for (int k = 0; k < n2; ++k)
    for (int j = 0; j < n1; ++j)
      for (int i = 0; i < n0; ++i)
        for (const auto& kt : kuhn) {
          for (int c = 0; c < 4; ++c) {
            const int b = kt[c];
            tets(t, c) = index(i + (b & 1), j + ((b >> 1) & 1), k + ((b >> 2) & 1));
          }
          Eigen::Matrix3d dm;
          for (int c = 0; c < 3; ++c)
            dm.col(c) = (positions.row(tets(t, c + 1)) - positions.row(tets(t, 0))).transpose();
          if (dm.determinant() < 0.0) std::swap(tets(t, 1), tets(t, 2));
          ++t;
        }
  return tets;
}

}  // namespace

bool BlockOptions::IsValid(std::string* why) const {
  auto fail = [&](const char* m) {
    if (why) *why = m;
    return false;
  };
  if (nx < 1 || ny < 1 || nz < 1) return fail("nx, ny, nz must be ≥ 1");
  if (!(size.array() > 0.0).all() || !size.allFinite()) return fail("size must be positive");
  if (!origin.allFinite()) return fail("origin must be finite");
  if (muscle_id < -1) return fail("muscle_id must be ≥ -1");
  if (muscle_id >= 0 && !(fiber.norm() > 0.0)) return fail("fiber must be non-zero");
  return true;
}

TetMeshInput MakeBlock(const BlockOptions& options) {
  std::string why;
  if (!options.IsValid(&why)) throw std::invalid_argument("MakeBlock: " + why);
  const int n0 = options.nx, n1 = options.ny, n2 = options.nz;
  TetMeshInput input;
  input.rest_positions.resize((n0 + 1) * (n1 + 1) * (n2 + 1), 3);
  int n = 0;
  for (int k = 0; k <= n2; ++k)
    for (int j = 0; j <= n1; ++j)
      for (int i = 0; i <= n0; ++i) {
        input.rest_positions.row(n++) =
            (options.origin + Eigen::Vector3d(options.size.x() * i / n0, options.size.y() * j / n1,
                                              options.size.z() * k / n2))
                .transpose();
      }
  input.tets = SplitGrid(n0, n1, n2, input.rest_positions);
  const int num_tets = static_cast<int>(input.tets.rows());
  input.material_ids.assign(num_tets, 0);
  input.muscle_ids.assign(num_tets, options.muscle_id);
  input.fibers = options.fiber.normalized().transpose().replicate(num_tets, 1);
  return input;
}

bool FaceShellOptions::IsValid(std::string* why) const {
  auto fail = [&](const char* m) {
    if (why) *why = m;
    return false;
  };
  if (target_tets < 48) return fail("target_tets must be ≥ 48");
  if (!(semi_axes.array() > 0.0).all()) return fail("semi_axes must be positive");
  if (!(thickness > 0.0 && thickness < semi_axes.minCoeff()))
    return fail("thickness must be in (0, smallest semi-axis)");
  if (!(azimuth_half_range > 0.0 && azimuth_half_range < 3.0))
    return fail("azimuth_half_range must be in (0, 3) rad");
  if (!(elevation_half_range > 0.0 && elevation_half_range < 1.5))
    return fail("elevation_half_range must be in (0, 1.5) rad");
  if (!(jaw_fraction >= 0.0 && jaw_fraction < 1.0)) return fail("jaw_fraction must be in [0, 1)");
  if (num_muscles < 0) return fail("num_muscles must be ≥ 0");
  if (!(muscle_band_fraction > 0.0 && muscle_band_fraction * num_muscles <= 1.0))
    return fail("muscle bands must fit: muscle_band_fraction × num_muscles ≤ 1");
  return true;
}

TetMeshInput MakeFaceShell(const FaceShellOptions& options) {
  std::string why;
  if (!options.IsValid(&why)) throw std::invalid_argument("MakeFaceShell: " + why);
  const Eigen::Vector3d& ax = options.semi_axes;
  const double lu = 2.0 * options.azimuth_half_range * 0.5 * (ax.x() + ax.z());
  const double lv = 2.0 * options.elevation_half_range * ax.y();
  const double lw = options.thickness;
  const double cells = options.target_tets / 6.0;
  const double h = std::cbrt(lu * lv * lw / cells);
  const int nw = std::max(2, static_cast<int>(std::lround(lw / h)));
  const double per_layer = cells / nw;
  const int nu = std::max(2, static_cast<int>(std::lround(std::sqrt(per_layer * lu / lv))));
  const int nv = std::max(2, static_cast<int>(std::lround(per_layer / nu)));

  // (u, v, w) → point: inner ellipsoid point plus w·thickness along its normal.
  auto inner = [&](double u, double v) {
    return Eigen::Vector3d(ax.x() * std::cos(v) * std::sin(u), ax.y() * std::sin(v),
                           ax.z() * std::cos(v) * std::cos(u));
  };
  auto point = [&](double u, double v, double w) {
    const Eigen::Vector3d p = inner(u, v);
    const Eigen::Vector3d normal =
        p.cwiseQuotient(ax.cwiseProduct(ax)).normalized();
    return Eigen::Vector3d(p + w * options.thickness * normal);
  };
  auto u_of = [&](double i) { return options.azimuth_half_range * (2.0 * i / nu - 1.0); };
  auto v_of = [&](double j) { return options.elevation_half_range * (2.0 * j / nv - 1.0); };

  TetMeshInput input;
  input.rest_positions.resize((nu + 1) * (nv + 1) * (nw + 1), 3);
  for (int k = 0, n = 0; k <= nw; ++k)
    for (int j = 0; j <= nv; ++j)
      for (int i = 0; i <= nu; ++i, ++n)
        input.rest_positions.row(n) = point(u_of(i), v_of(j), double(k) / nw).transpose();
  input.tets = SplitGrid(nu, nv, nw, input.rest_positions);
  const int num_tets = static_cast<int>(input.tets.rows());
  input.material_ids.assign(num_tets, 0);
  input.muscle_ids.assign(num_tets, -1);
  input.fibers = NodeMatrix::Zero(num_tets, 3);

  // Muscle bands: evenly spaced in elevation, in the outer two thirds of the shell.
  const int per_cell = 6;
  for (int k = 0, t = 0; k < nw; ++k)
    for (int j = 0; j < nv; ++j)
      for (int i = 0; i < nu; ++i)
        for (int s = 0; s < per_cell; ++s, ++t) {
          const double wc = (k + 0.5) / nw;
          if (wc < 1.0 / 3.0 || options.num_muscles == 0) continue;
          const double vc = (j + 0.5) / nv;  // 0..1 elevation fraction
          for (int m = 0; m < options.num_muscles; ++m) {
            const double center = (m + 0.5) / options.num_muscles;
            if (std::abs(vc - center) < 0.5 * options.muscle_band_fraction) {
              input.muscle_ids[t] = m;
              const double uc = u_of(i + 0.5), vcc = v_of(j + 0.5);
              const Eigen::Vector3d tangent =
                  point(uc + 1e-4, vcc, wc) - point(uc - 1e-4, vcc, wc);
              input.fibers.row(t) = tangent.normalized().transpose();
            }
          }
        }
  // Inner surface: lower part jaw-driven, the rest fixed to the skull.
  const int jaw_rows = static_cast<int>(std::lround(options.jaw_fraction * nv));
  for (int j = 0; j <= nv; ++j)
    for (int i = 0; i <= nu; ++i) {
      const int n = i + (nu + 1) * j;  // k = 0
      if (j < jaw_rows) {
        input.jaw_nodes.push_back(n);
      } else {
        input.fixed_nodes.push_back(n);
      }
    }
  return input;
}

std::vector<int> NodesWhere(const NodeMatrix& rest_positions,
                            const std::function<bool(const Eigen::Vector3d&)>& predicate) {
  std::vector<int> out;
  for (Eigen::Index n = 0; n < rest_positions.rows(); ++n)
    if (predicate(rest_positions.row(n).transpose())) out.push_back(static_cast<int>(n));
  return out;
}

}  // namespace physeme::mesh
