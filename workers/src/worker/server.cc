#include "physeme/worker/server.h"

#include <unistd.h>

#include <exception>
#include <stdexcept>
#include <system_error>
#include <iostream>
#include <thread>

#include "physeme/base/versions.h"
#include "physeme/inverse/face_model.h"
#include "simulation.h"
#include "physeme/model/bundle.h"
#include "physeme/model/sha256.h"

namespace physeme::worker {

Server::Server(ServerOptions options)
    : options_(options), started_(std::chrono::steady_clock::now()) {}

v1::Envelope Server::Reply(const v1::Envelope& request) const {
  v1::Envelope reply;
  reply.set_schema_version(v1::SCHEMA_VERSION_CURRENT);
  reply.set_request_id(request.request_id());
  return reply;
}

v1::Envelope Server::ErrorReply(uint64_t request_id, v1::Error::Code code,
                                const std::string& message, bool fatal) const {
  v1::Envelope reply;
  reply.set_schema_version(v1::SCHEMA_VERSION_CURRENT);
  reply.set_request_id(request_id);
  v1::Error* error = reply.mutable_error();
  error->set_code(code);
  error->set_message(message);
  error->set_fatal(fatal);
  return reply;
}

v1::Envelope Server::LoadModel(const v1::Envelope& request) {
  const v1::LoadModel& load = request.load_model();
  model::LoadedBundle loaded;
  switch (load.source_case()) {
    case v1::LoadModel::kPath:
      loaded = model::ReadBundle(load.path());
      break;
    case v1::LoadModel::kBundle:
      loaded.bundle = model::ParseBundle(load.bundle(), "LoadModel.bundle");
      loaded.sha256 = model::Sha256Hex(load.bundle());
      break;
    case v1::LoadModel::SOURCE_NOT_SET:
      throw std::invalid_argument("LoadModel: set path (a bundle directory or model.pb) or bundle");
  }
  auto face = std::make_unique<inverse::FaceModel>(inverse::FaceModel::FromBundle(loaded.bundle));
  // Skin nodes in first-use order over the skin triangles (Forward's skin rows).
  std::vector<int> skin_nodes;
  std::vector<char> seen(face->mesh().num_nodes(), 0);
  for (int node : loaded.bundle.skin_triangles())
    if (!seen[node]) {
      seen[node] = 1;
      skin_nodes.push_back(node);
    }
  auto next = std::make_unique<const LoadedModel>(LoadedModel{
      std::move(loaded.bundle), std::move(face), std::move(skin_nodes), std::move(loaded.sha256)});
  v1::Envelope reply = Reply(request);
  v1::ModelLoaded* done = reply.mutable_model_loaded();
  done->set_nodes(static_cast<uint32_t>(next->mesh().num_nodes()));
  done->set_tets(static_cast<uint32_t>(next->mesh().num_tets()));
  done->set_muscles(static_cast<uint32_t>(next->bundle.muscles_size()));
  done->set_markers(static_cast<uint32_t>(next->bundle.markers_size()));
  done->set_fixed_nodes(static_cast<uint32_t>(next->mesh().fixed_nodes().size()));
  done->set_jaw_nodes(static_cast<uint32_t>(next->mesh().jaw_nodes().size()));
  done->set_free_nodes(static_cast<uint32_t>(next->mesh().free_nodes().size()));
  done->set_bundle_sha256(next->sha256);
  done->set_volume_m3(next->mesh().total_volume());
  std::cerr << "physeme-worker: loaded model " << next->sha256.substr(0, 12) << " ("
            << next->mesh().num_tets() << " tets, " << next->mesh().num_nodes() << " nodes)\n";
  model_ = std::move(next);
  return reply;
}

const LoadedModel& Server::RequireModel(const char* request) const {
  if (!model_) throw FailedPrecondition(std::string(request) + " needs a model: send LoadModel first");
  return *model_;
}

bool Server::Handle(const v1::Envelope& request,
                    const std::function<void(v1::Envelope)>& emit) {
  if (request.schema_version() != v1::SCHEMA_VERSION_CURRENT) {
    emit(ErrorReply(request.request_id(), v1::Error::UNSUPPORTED_SCHEMA,
                    "schema_version " + std::to_string(request.schema_version()) +
                        " is not supported; this worker speaks " +
                        std::to_string(v1::SCHEMA_VERSION_CURRENT),
                    false));
    return true;
  }
  switch (request.body_case()) {
    case v1::Envelope::kHello: {
      v1::Envelope reply = Reply(request);
      v1::HelloReply* hello = reply.mutable_hello_reply();
      hello->set_worker_version(PhysemeVersion());
      hello->set_schema_version(v1::SCHEMA_VERSION_CURRENT);
      for (const auto& [name, version] : LinkedLibraryVersions()) {
        v1::LibraryVersion* library = hello->add_libraries();
        library->set_name(name);
        library->set_version(version);
      }
      unsigned threads = options_.threads ? options_.threads : std::thread::hardware_concurrency();
      hello->set_threads(threads);
      hello->set_pid(static_cast<uint32_t>(::getpid()));
      hello->set_max_message_bytes(options_.max_message_bytes);
      emit(std::move(reply));
      return true;
    }
    case v1::Envelope::kPing: {
      v1::Envelope reply = Reply(request);
      v1::Pong* pong = reply.mutable_pong();
      pong->set_nonce(request.ping().nonce());
      pong->set_payload(request.ping().payload());
      pong->set_uptime_s(
          std::chrono::duration<double>(std::chrono::steady_clock::now() - started_).count());
      emit(std::move(reply));
      return true;
    }
    case v1::Envelope::kLoadModel:
      emit(LoadModel(request));
      return true;
    case v1::Envelope::kForward:
      RunForward(RequireModel("Forward").face(), model_->bundle, model_->skin_nodes, request, emit);
      return true;
    case v1::Envelope::kInvertShard:
      RunInvertShard(RequireModel("InvertShard").face(), model_->bundle, request, emit);
      return true;
    case v1::Envelope::kShutdown: {
      v1::Envelope reply = Reply(request);
      reply.mutable_shutdown_reply();
      emit(std::move(reply));
      return false;
    }
    case v1::Envelope::BODY_NOT_SET:
      emit(ErrorReply(request.request_id(), v1::Error::UNKNOWN_REQUEST,
                      "envelope has no body (or a body this worker's schema does not know)",
                      false));
      return true;
    default:
      emit(ErrorReply(request.request_id(), v1::Error::UNKNOWN_REQUEST,
                      "body field " + std::to_string(request.body_case()) +
                          " is not a request this worker answers",
                      false));
      return true;
  }
}

int Server::Serve(io::ByteSource* in, io::ByteSink* out) {
  io::FrameReader reader(in, io::FrameReaderOptions{options_.max_message_bytes});
  auto emit = [out](const v1::Envelope& reply) {
    io::WriteFrame(out, reply.SerializeAsString());
  };
  std::string payload;
  std::string detail;
  try {
    for (;;) {
      io::FrameStatus status = reader.Next(&payload, &detail);
      switch (status) {
        case io::FrameStatus::kOk:
          break;
        case io::FrameStatus::kEndOfStream:
          return kExitOk;
        case io::FrameStatus::kTruncated:
          std::cerr << "physeme-worker: input ended mid-message: " << detail << "\n";
          emit(ErrorReply(0, v1::Error::TRUNCATED_MESSAGE, "truncated message: " + detail, true));
          return kExitProtocolError;
        case io::FrameStatus::kTooLarge:
        case io::FrameStatus::kBadVarint:
          std::cerr << "physeme-worker: unusable frame: " << detail << "\n";
          emit(ErrorReply(0, v1::Error::FRAME_TOO_LARGE,
                          std::string(io::FrameStatusName(status)) + ": " + detail, true));
          return kExitProtocolError;
      }
      v1::Envelope request;
      if (!request.ParseFromString(payload)) {
        emit(ErrorReply(0, v1::Error::MALFORMED_MESSAGE,
                        "a frame of " + std::to_string(payload.size()) +
                            " bytes is not a valid Envelope",
                        false));
        continue;
      }
      bool keep_going = true;
      try {
        keep_going = Handle(request, emit);
      } catch (const FailedPrecondition& e) {
        emit(ErrorReply(request.request_id(), v1::Error::FAILED_PRECONDITION, e.what(), false));
      } catch (const std::invalid_argument& e) {
        emit(ErrorReply(request.request_id(), v1::Error::INVALID_ARGUMENT, e.what(), false));
      } catch (const std::exception& e) {
        // A handler failing on user data must never take the worker down.
        emit(ErrorReply(request.request_id(), v1::Error::INTERNAL,
                        std::string("request failed: ") + e.what(), false));
      }
      if (!keep_going) return kExitOk;
    }
  } catch (const std::system_error& e) {
    std::cerr << "physeme-worker: I/O error: " << e.what() << "\n";
    return kExitIoError;
  }
}

}  // namespace physeme::worker
