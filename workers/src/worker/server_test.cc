#include "physeme/worker/server.h"

#include <gtest/gtest.h>

namespace physeme::worker {
namespace {

v1::Envelope Request(uint64_t id) {
  v1::Envelope envelope;
  envelope.set_schema_version(v1::SCHEMA_VERSION_CURRENT);
  envelope.set_request_id(id);
  return envelope;
}

std::vector<v1::Envelope> ReadAll(const std::string& bytes) {
  io::StringSource source(bytes);
  io::FrameReader reader(&source);
  std::vector<v1::Envelope> out;
  std::string payload;
  while (reader.Next(&payload) == io::FrameStatus::kOk) {
    v1::Envelope envelope;
    EXPECT_TRUE(envelope.ParseFromString(payload));
    out.push_back(envelope);
  }
  return out;
}

struct Session {
  int status = -1;
  std::vector<v1::Envelope> replies;
};

Session Serve(const std::string& input) {
  Server server(ServerOptions{});
  io::StringSource in(input);
  io::StringSink out;
  Session session;
  session.status = server.Serve(&in, &out);
  session.replies = ReadAll(out.bytes());
  return session;
}

std::string Frame(const v1::Envelope& envelope) {
  io::StringSink sink;
  io::WriteFrame(&sink, envelope.SerializeAsString());
  return sink.bytes();
}

TEST(Server, HelloReportsVersionsAndLibraries) {
  v1::Envelope hello = Request(1);
  hello.mutable_hello()->set_client_name("test");
  Session session = Serve(Frame(hello));
  EXPECT_EQ(session.status, kExitOk);
  ASSERT_EQ(session.replies.size(), 1u);
  const auto& reply = session.replies[0];
  EXPECT_EQ(reply.request_id(), 1u);
  ASSERT_TRUE(reply.has_hello_reply());
  EXPECT_FALSE(reply.hello_reply().worker_version().empty());
  EXPECT_EQ(reply.hello_reply().schema_version(), 1u);
  std::set<std::string> names;
  for (const auto& library : reply.hello_reply().libraries()) {
    names.insert(library.name());
    EXPECT_FALSE(library.version().empty()) << library.name();
  }
  for (const char* expected :
       {"eigen", "ceres", "cholmod", "tetgen", "openmesh", "pcl", "openexr", "protobuf", "tbb"})
    EXPECT_TRUE(names.count(expected)) << expected;
}

TEST(Server, PingEchoesNonceAndPayload) {
  v1::Envelope ping = Request(42);
  ping.mutable_ping()->set_nonce(99);
  ping.mutable_ping()->set_payload(std::string("\0\1binary", 8));
  Session session = Serve(Frame(ping) + Frame(ping));
  ASSERT_EQ(session.replies.size(), 2u);
  EXPECT_EQ(session.replies[1].request_id(), 42u);
  EXPECT_EQ(session.replies[1].pong().nonce(), 99u);
  EXPECT_EQ(session.replies[1].pong().payload(), std::string("\0\1binary", 8));
  EXPECT_GE(session.replies[1].pong().uptime_s(), 0.0);
}

TEST(Server, ShutdownStopsBeforeLaterRequests) {
  v1::Envelope shutdown = Request(5);
  shutdown.mutable_shutdown();
  v1::Envelope ping = Request(6);
  ping.mutable_ping();
  Session session = Serve(Frame(shutdown) + Frame(ping));
  EXPECT_EQ(session.status, kExitOk);
  ASSERT_EQ(session.replies.size(), 1u);
  EXPECT_TRUE(session.replies[0].has_shutdown_reply());
}

TEST(Server, MalformedFrameGetsErrorAndServingContinues) {
  io::StringSink garbage;
  io::WriteFrame(&garbage, "\xff\xff\xff\xff not protobuf");
  v1::Envelope ping = Request(7);
  ping.mutable_ping()->set_nonce(1);
  Session session = Serve(garbage.bytes() + Frame(ping));
  EXPECT_EQ(session.status, kExitOk);
  ASSERT_EQ(session.replies.size(), 2u);
  ASSERT_TRUE(session.replies[0].has_error());
  EXPECT_EQ(session.replies[0].error().code(), v1::Error::MALFORMED_MESSAGE);
  EXPECT_FALSE(session.replies[0].error().fatal());
  EXPECT_TRUE(session.replies[1].has_pong());
}

TEST(Server, TruncatedStreamGetsFatalErrorAndNonZeroExit) {
  v1::Envelope ping = Request(8);
  ping.mutable_ping()->set_payload(std::string(500, 'x'));
  std::string bytes = Frame(ping);
  Session session = Serve(bytes.substr(0, bytes.size() / 2));
  EXPECT_EQ(session.status, kExitProtocolError);
  ASSERT_EQ(session.replies.size(), 1u);
  EXPECT_EQ(session.replies[0].error().code(), v1::Error::TRUNCATED_MESSAGE);
  EXPECT_TRUE(session.replies[0].error().fatal());
}

TEST(Server, OversizePrefixGetsFatalError) {
  Session session = Serve(io::EncodeVarint(uint64_t{1} << 40) + "x");
  EXPECT_EQ(session.status, kExitProtocolError);
  ASSERT_EQ(session.replies.size(), 1u);
  EXPECT_EQ(session.replies[0].error().code(), v1::Error::FRAME_TOO_LARGE);
}

TEST(Server, WrongSchemaAndEmptyBodyAreRejected) {
  v1::Envelope old_schema = Request(9);
  old_schema.set_schema_version(77);
  old_schema.mutable_ping();
  v1::Envelope no_body = Request(10);
  v1::Envelope reply_as_request = Request(11);
  reply_as_request.mutable_pong();
  Session session = Serve(Frame(old_schema) + Frame(no_body) + Frame(reply_as_request));
  ASSERT_EQ(session.replies.size(), 3u);
  EXPECT_EQ(session.replies[0].error().code(), v1::Error::UNSUPPORTED_SCHEMA);
  EXPECT_EQ(session.replies[0].request_id(), 9u);
  EXPECT_EQ(session.replies[1].error().code(), v1::Error::UNKNOWN_REQUEST);
  EXPECT_EQ(session.replies[2].error().code(), v1::Error::UNKNOWN_REQUEST);
  EXPECT_EQ(session.replies[2].request_id(), 11u);
}

}  // namespace
}  // namespace physeme::worker
