// The request loop of `physeme-worker`.
//
// Server reads Envelopes from a ByteSource, answers each request with one or
// more Envelopes on a ByteSink, and returns the process exit status when the
// stream ends or a Shutdown arrives. It never throws on input: a malformed
// frame, an unknown body or an invalid request becomes an Error envelope
// echoing the request_id. Framing errors that leave the stream unusable
// (truncation, oversize prefix) are answered with a fatal Error and end the
// loop with a non-zero status.
//
// Requests are handled one at a time, in order. Forward and InvertShard
// (worker/simulation.h) stream one reply per frame and a final one; they need
// a loaded model (FAILED_PRECONDITION otherwise).
//
// LoadModel reads a model bundle (model/bundle.h), validates it, builds its
// mesh::TetMesh and keeps both as the worker's model, replacing the previous
// one only when the new one is valid (an invalid bundle is answered with
// INVALID_ARGUMENT naming the field, and the old model stays).
#pragma once

#include <chrono>
#include <cstdint>
#include <functional>
#include <memory>
#include <stdexcept>
#include <vector>
#include <string>

#include "physeme/io/delimited.h"
#include "physeme/inverse/face_model.h"
#include "physeme/mesh/tet_mesh.h"
#include "physeme/v1/model.pb.h"
#include "physeme/v1/worker.pb.h"

namespace physeme::worker {

struct ServerOptions {
  // Largest request accepted, in bytes (see FrameReaderOptions).
  uint64_t max_message_bytes = 256ull << 20;
  // Threads the worker's parallel kernels may use (0 = all cores).
  unsigned threads = 0;
};

// Exit statuses of Serve.
enum ExitStatus : int {
  kExitOk = 0,              // clean end of stream or Shutdown
  kExitProtocolError = 3,   // truncated stream / unusable framing
  kExitIoError = 4,         // reading or writing the pipes failed
};

// A request that needs state the worker does not have (no model loaded):
// answered with FAILED_PRECONDITION.
class FailedPrecondition : public std::runtime_error {
 public:
  using std::runtime_error::runtime_error;
};

// The model a worker holds after LoadModel. Immutable.
struct LoadedModel {
  v1::ModelBundle bundle;
  std::unique_ptr<const inverse::FaceModel> face_model;  // Mesh, assembler, markers, jaw limits.
  std::vector<int> skin_nodes;  // Nodes of the skin triangles, first-use order.
  std::string sha256;           // Of the serialized bundle (hex).

  const inverse::FaceModel& face() const { return *face_model; }
  const mesh::TetMesh& mesh() const { return face_model->mesh(); }
};

class Server {
 public:
  explicit Server(ServerOptions options);

  // Runs until end of stream, Shutdown, or a fatal framing error.
  int Serve(io::ByteSource* in, io::ByteSink* out);

  // Handles one decoded request; `emit` receives each reply in order.
  // Returns false when the worker should stop after this request.
  // Throws std::invalid_argument for an invalid request (Serve turns it into
  // an INVALID_ARGUMENT Error).
  bool Handle(const v1::Envelope& request, const std::function<void(v1::Envelope)>& emit);

  // The loaded model, or null before the first successful LoadModel.
  const LoadedModel* model() const { return model_.get(); }

 private:
  v1::Envelope Reply(const v1::Envelope& request) const;
  v1::Envelope ErrorReply(uint64_t request_id, v1::Error::Code code, const std::string& message,
                          bool fatal) const;

  v1::Envelope LoadModel(const v1::Envelope& request);
  const LoadedModel& RequireModel(const char* request) const;

  ServerOptions options_;
  std::unique_ptr<const LoadedModel> model_;
  std::chrono::steady_clock::time_point started_;
};

}  // namespace physeme::worker
