// The worker's streamed simulation requests: Forward (quasistatic or dynamic
// forward simulation of an activation/jaw sequence, optionally with contact) and InvertShard (per-frame
// inverse solve of a range of marker frames).
//
// Both validate the whole request before solving anything (sizes against the
// loaded model, finiteness, ranges) and throw std::invalid_argument naming
// the field; the server turns that into an INVALID_ARGUMENT Error. Solver
// trouble on a frame is data (a status in that frame's reply), never an
// exception. Replies go through `emit` in order: one per frame, then the
// final one.
#pragma once

#include <functional>
#include <vector>

#include "physeme/inverse/face_model.h"
#include "physeme/solve/newton.h"
#include "physeme/v1/worker.pb.h"

namespace physeme::worker {

// Fills a reply envelope's body; the caller sets schema version and id.
using Emit = std::function<void(v1::Envelope)>;

// `skin_nodes`: the node of each row of ForwardFrame.skin_positions.
// Quasistatic without contact: each frame's equilibrium by load steps
// (SolveWithContinuation). A dynamic mode, contact or objects: time steps
// of dynamics::DynamicSolver (substeps per frame for the dynamic modes, the
// load steps for quasistatic with contact), the inputs interpolated within
// each frame, a failed step halved up to 3 times; the bundle gives the
// densities (0 → DynamicsSettings.default_density_kg_m3, else 1040 kg/m³)
// and the contact surface (skin + cavity triangles). Teeth (contact.teeth)
// are derived from the lips' back surface (see DeriveTeeth in the .cc), as
// the bundle carries no teeth surfaces: a closed 3 mm slab 0.3 mm behind it,
// touched by the flesh's vertices (not those inside it at rest); objects
// touch the flesh both ways (its vertices against them, theirs against the
// contact surface's triangles).
void RunForward(const inverse::FaceModel& model, const v1::ModelBundle& bundle,
                const std::vector<int>& skin_nodes, const v1::Envelope& request,
                const Emit& emit);

// Equilibrium for (to_a, to_jaw) starting from the equilibrium *x of
// (from_a, from_jaw), by load steps (continuation) small enough for Newton;
// on failure retried with twice and four times as many steps. *x ends at the
// last accepted iterate. The summary adds up every step's iterations and
// seconds and reports the last step's status and residual.
solve::NewtonSummary SolveWithContinuation(solve::QuasistaticSolver* solver,
                                           const Eigen::VectorXd& from_a,
                                           const Eigen::Vector3d& from_jaw,
                                           const Eigen::VectorXd& to_a,
                                           const Eigen::Vector3d& to_jaw, mesh::NodeMatrix* x);

// With settings.contact, the equilibrium includes contact
// (inverse::ContactEquilibrium: the bundle's skin + cavity surface, the
// derived teeth as in RunForward).
void RunInvertShard(const inverse::FaceModel& model, const v1::ModelBundle& bundle,
                    const v1::Envelope& request, const Emit& emit);

}  // namespace physeme::worker
