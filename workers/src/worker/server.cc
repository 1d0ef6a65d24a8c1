#include "physeme/worker/server.h"

#include <unistd.h>

#include <exception>
#include <stdexcept>
#include <system_error>
#include <iostream>
#include <thread>

#include "physeme/base/versions.h"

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
