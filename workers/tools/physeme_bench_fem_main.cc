// physeme-bench-fem: timings of the FEM core on face-like shells.
//
//   physeme-bench-fem [--tets N]... [--output table|json]
//
// For each size (default 10000 and 100000 tets; 1M only when asked): one
// stiffness assembly, one CHOLMOD factorization, a cold quasistatic solve
// (seconds per Newton iteration), and a warm-started frame (previous frame's
// equilibrium, small activation and jaw change) solved two ways — Cholesky at
// every Newton step, and PCG preconditioned by the previous frame's
// factorization. frame_s is the faster of the two; frame_over_factor =
// frame_s / factor_s. peak_mem_mb is the process's peak RSS so far
// (getrusage ru_maxrss). With --output json, stdout holds exactly one JSON
// object {"rows": [...]}; progress goes to stderr.
#include <sys/resource.h>

#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <exception>
#include <string>
#include <vector>

#include "physeme/fem/assembler.h"
#include "physeme/mesh/generators.h"
#include "physeme/solve/newton.h"
#include "physeme/solve/sparse_cholesky.h"

namespace {

using physeme::material::HessianKind;

double PeakMemoryMb() {
  rusage usage{};
  getrusage(RUSAGE_SELF, &usage);
  return usage.ru_maxrss / 1024.0;  // Linux reports KiB.
}

struct Row {
  int tets = 0;
  int dof = 0;
  int colors = 0;
  double assembly_s = 0.0;
  double analyze_s = 0.0;
  double factor_s = 0.0;
  int cold_iterations = 0;
  double newton_iter_s = 0.0;
  double frame_cholesky_s = 0.0;
  int frame_cholesky_iterations = 0;
  int frame_cholesky_factorizations = 0;
  double frame_pcg_s = 0.0;
  int frame_pcg_iterations = 0;
  int frame_pcg_cg_iterations = 0;
  int frame_pcg_factorizations = 0;
  double frame_s = 0.0;
  const char* frame_path = "";
  double frame_over_factor = 0.0;
  double peak_mem_mb = 0.0;
};

void RequireConverged(const physeme::solve::NewtonSummary& s, const char* what) {
  if (s.status != physeme::solve::NewtonStatus::kConverged) {
    std::fprintf(stderr, "warning: %s: %s\n", what, s.message.c_str());
  }
}

Row Measure(int target_tets) {
  namespace mesh = physeme::mesh;
  namespace fem = physeme::fem;
  namespace solve = physeme::solve;
  Row row;
  mesh::FaceShellOptions shell;
  shell.target_tets = target_tets;
  const mesh::TetMesh m = mesh::TetMesh::Create(mesh::MakeFaceShell(shell));
  fem::JawFrame jaw;
  jaw.tmj_point = Eigen::Vector3d(0.0, 0.0, -0.02);
  jaw.tmj_axis = Eigen::Vector3d::UnitX();
  jaw.slide_direction = Eigen::Vector3d::UnitZ();
  jaw.condyle_distance = 0.1;
  const fem::Assembler assembler(m, fem::Materials{}, jaw);
  row.tets = m.num_tets();
  row.dof = assembler.num_free_dofs();
  row.colors = assembler.num_colors();
  std::fprintf(stderr, "[%d tets, %d dof] assembling\n", row.tets, row.dof);

  const Eigen::VectorXd a0 = Eigen::VectorXd::Constant(m.num_muscles(), 0.05);
  const Eigen::Vector3d theta0(0.02, 0.0, 0.0);
  mesh::NodeMatrix x = m.rest_positions();
  assembler.ApplyJaw(theta0, &x);
  {
    fem::StiffnessMatrix k = assembler.MakeStiffness();
    Eigen::VectorXd f;
    row.assembly_s = assembler.Evaluate(x, a0, HessianKind::kProjected, &f, &k).seconds;
    solve::SparseCholesky chol;
    chol.Analyze(k);
    row.analyze_s = chol.analyze_seconds();
    if (!chol.Factorize(k)) std::fprintf(stderr, "warning: stiffness not SPD\n");
    row.factor_s = chol.factorize_seconds();
  }
  std::fprintf(stderr, "[%d tets] assembly %.3f s, factor %.3f s; cold solve\n", row.tets,
               row.assembly_s, row.factor_s);

  solve::NewtonOptions options;
  solve::QuasistaticSolver solver(assembler, options);
  const solve::NewtonSummary cold = solver.Solve(a0, theta0, &x);
  RequireConverged(cold, "cold solve");
  row.cold_iterations = cold.iterations;
  row.newton_iter_s = cold.seconds / std::max(1, cold.iterations);

  // The next frame: small activation and jaw change, warm start from x.
  const Eigen::VectorXd a1 = Eigen::VectorXd::Constant(m.num_muscles(), 0.055);
  const Eigen::Vector3d theta1(0.021, 0.0002, 0.0001);
  options.linear_solver = solve::LinearSolverType::kPcgWithPreviousFactor;
  solver.set_options(options);  // Keeps the cold solve's last factorization.
  mesh::NodeMatrix x_pcg = x;
  const solve::NewtonSummary pcg = solver.Solve(a1, theta1, &x_pcg);
  RequireConverged(pcg, "PCG frame");
  options.linear_solver = solve::LinearSolverType::kCholesky;
  solver.set_options(options);
  mesh::NodeMatrix x_chol = x;
  const solve::NewtonSummary chol = solver.Solve(a1, theta1, &x_chol);
  RequireConverged(chol, "Cholesky frame");
  row.frame_pcg_s = pcg.seconds;
  row.frame_pcg_iterations = pcg.iterations;
  row.frame_pcg_cg_iterations = pcg.pcg_iterations;
  row.frame_pcg_factorizations = pcg.factorizations;
  row.frame_cholesky_s = chol.seconds;
  row.frame_cholesky_iterations = chol.iterations;
  row.frame_cholesky_factorizations = chol.factorizations;
  const bool pcg_wins = pcg.seconds <= chol.seconds;
  row.frame_s = pcg_wins ? pcg.seconds : chol.seconds;
  row.frame_path = pcg_wins ? "pcg_previous_factor" : "cholesky";
  row.frame_over_factor = row.frame_s / row.factor_s;
  row.peak_mem_mb = PeakMemoryMb();
  return row;
}

void PrintTable(const std::vector<Row>& rows) {
  std::printf("%8s %8s %6s %10s %9s %9s %6s %13s %16s %20s %11s %9s\n", "tets", "dof", "colors",
              "assembly_s", "analyze_s", "factor_s", "iters", "newton_iter_s",
              "frame_chol_s(it/f)", "frame_pcg_s(it/cg/f)", "frame/factor", "peak_MB");
  for (const Row& r : rows) {
    char chol[64], pcg[64];
    std::snprintf(chol, sizeof(chol), "%.3f (%d/%d)", r.frame_cholesky_s, r.frame_cholesky_iterations,
                  r.frame_cholesky_factorizations);
    std::snprintf(pcg, sizeof(pcg), "%.3f (%d/%d/%d)", r.frame_pcg_s, r.frame_pcg_iterations,
                  r.frame_pcg_cg_iterations, r.frame_pcg_factorizations);
    std::printf("%8d %8d %6d %10.3f %9.3f %9.3f %6d %13.3f %16s %20s %11.2f %9.0f\n", r.tets, r.dof,
                r.colors, r.assembly_s, r.analyze_s, r.factor_s, r.cold_iterations, r.newton_iter_s,
                chol, pcg, r.frame_over_factor, r.peak_mem_mb);
  }
}

void PrintJson(const std::vector<Row>& rows) {
  std::printf("{\"rows\":[");
  for (size_t i = 0; i < rows.size(); ++i) {
    const Row& r = rows[i];
    std::printf(
        "%s{\"tets\":%d,\"dof\":%d,\"assembly_s\":%.6g,\"factor_s\":%.6g,\"newton_iter_s\":%.6g,"
        "\"frame_s\":%.6g,\"frame_over_factor\":%.6g,\"peak_mem_mb\":%.6g,"
        "\"frame_path\":\"%s\",\"frame_cholesky_s\":%.6g,\"frame_pcg_s\":%.6g,\"analyze_s\":%.6g}",
        i ? "," : "", r.tets, r.dof, r.assembly_s, r.factor_s, r.newton_iter_s, r.frame_s,
        r.frame_over_factor, r.peak_mem_mb, r.frame_path, r.frame_cholesky_s, r.frame_pcg_s,
        r.analyze_s);
  }
  std::printf("]}\n");
}

int Usage() {
  std::fprintf(stderr, "usage: physeme-bench-fem [--tets N]... [--output table|json]\n");
  return 2;
}

}  // namespace

int main(int argc, char** argv) {
  std::vector<int> sizes;
  bool json = false;
  for (int i = 1; i < argc; ++i) {
    const std::string arg = argv[i];
    if (arg == "--tets" && i + 1 < argc) {
      char* end = nullptr;
      const long n = std::strtol(argv[++i], &end, 10);
      if (*end != '\0' || n < 48 || n > 20000000) {
        std::fprintf(stderr, "error: --tets needs an integer in [48, 2e7], got '%s'\n", argv[i]);
        return 2;
      }
      sizes.push_back(static_cast<int>(n));
    } else if (arg == "--output" && i + 1 < argc) {
      const std::string v = argv[++i];
      if (v != "json" && v != "table") return Usage();
      json = v == "json";
    } else if (arg == "--help" || arg == "-h") {
      Usage();
      return 0;
    } else {
      return Usage();
    }
  }
  if (sizes.empty()) sizes = {10000, 100000};
  std::vector<Row> rows;
  try {
    for (int n : sizes) rows.push_back(Measure(n));
  } catch (const std::exception& e) {
    std::fprintf(stderr, "error: %s\n", e.what());
    return 1;
  }
  if (json) {
    PrintJson(rows);
  } else {
    PrintTable(rows);
  }
  return 0;
}
