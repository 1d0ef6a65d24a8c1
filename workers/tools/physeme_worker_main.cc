// physeme-worker: the long-lived C++ worker process.
//
// Speaks the length-delimited protobuf protocol of proto/physeme/v1 on stdin
// and stdout; logs go to stderr. Before serving, the process moves its
// protocol output to a private descriptor and points descriptor 1 at stderr,
// so a library that prints to stdout can never corrupt the protocol stream.
#include <unistd.h>

#include <oneapi/tbb/global_control.h>

#include <csignal>
#include <memory>

#include <cerrno>
#include <cstdlib>
#include <cstring>
#include <iostream>
#include <string>

#include "physeme/base/versions.h"
#include "physeme/worker/server.h"

namespace {

void PrintUsage() {
  std::cerr << "usage: physeme-worker [--max-message-bytes N] [--threads N] [--version]\n"
               "Serves length-delimited physeme.v1.Envelope messages on stdin/stdout.\n";
}

bool ParseUnsigned(const char* text, uint64_t* value) {
  char* end = nullptr;
  errno = 0;
  unsigned long long parsed = std::strtoull(text, &end, 10);
  if (errno != 0 || end == text || *end != '\0') return false;
  *value = parsed;
  return true;
}

}  // namespace

int main(int argc, char** argv) {
  physeme::worker::ServerOptions options;
  for (int i = 1; i < argc; ++i) {
    std::string arg = argv[i];
    uint64_t value = 0;
    if (arg == "--version") {
      std::cout << "physeme-worker " << physeme::PhysemeVersion() << "\n";
      for (const auto& [name, version] : physeme::LinkedLibraryVersions())
        std::cout << "  " << name << " " << version << "\n";
      return 0;
    } else if (arg == "--help" || arg == "-h") {
      PrintUsage();
      return 0;
    } else if (arg == "--max-message-bytes" && i + 1 < argc && ParseUnsigned(argv[i + 1], &value) &&
               value > 0) {
      options.max_message_bytes = value;
      ++i;
    } else if (arg == "--threads" && i + 1 < argc && ParseUnsigned(argv[i + 1], &value)) {
      options.threads = static_cast<unsigned>(value);
      ++i;
    } else {
      std::cerr << "physeme-worker: bad argument '" << arg << "'\n";
      PrintUsage();
      return 2;
    }
  }

  // A vanished reader must show up as a write error (logged, exit 4), not as
  // a silent death by SIGPIPE.
  std::signal(SIGPIPE, SIG_IGN);
  std::unique_ptr<tbb::global_control> thread_limit;
  if (options.threads > 0)
    thread_limit = std::make_unique<tbb::global_control>(
        tbb::global_control::max_allowed_parallelism, options.threads);

  int protocol_fd = ::dup(STDOUT_FILENO);
  if (protocol_fd < 0 || ::dup2(STDERR_FILENO, STDOUT_FILENO) < 0) {
    std::cerr << "physeme-worker: cannot set up descriptors: " << std::strerror(errno) << "\n";
    return 4;
  }
  std::cerr << "physeme-worker " << physeme::PhysemeVersion() << " ready (pid " << ::getpid()
            << ")\n";
  auto in = physeme::io::MakeFdSource(STDIN_FILENO);
  auto out = physeme::io::MakeFdSink(protocol_fd);
  physeme::worker::Server server(options);
  int status = server.Serve(in.get(), out.get());
  ::close(protocol_fd);
  return status;
}
