#include "physeme/worker/server.h"

#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <tuple>

#include "../model/test_spec.h"
#include "physeme/model/builder.h"
#include "physeme/model/bundle.h"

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

// One small bundle built from the model tests' spec.
class LoadModelTest : public ::testing::Test {
 protected:
  static void SetUpTestSuite() {
    dir_ = new std::filesystem::path(model::testing::TempDir("server"));
    model::testing::WriteTestSpec(*dir_ / "spec");
    model::BuildOptions options;
    options.target_tets = 1500;
    model::BuildModelDirectory((*dir_ / "spec").string(), (*dir_ / "bundle").string(), options);
  }
  static void TearDownTestSuite() {
    std::filesystem::remove_all(*dir_);
    delete dir_;
  }
  static std::filesystem::path* dir_;
};
std::filesystem::path* LoadModelTest::dir_ = nullptr;

v1::Envelope LoadPath(uint64_t id, const std::string& path) {
  v1::Envelope load = Request(id);
  load.mutable_load_model()->set_path(path);
  return load;
}

TEST_F(LoadModelTest, LoadsABuiltBundleByPathOrBytes) {
  const model::LoadedBundle expected = model::ReadBundle((*dir_ / "bundle").string());
  std::ifstream in(*dir_ / "bundle" / "model.pb", std::ios::binary);
  const std::string bytes(std::istreambuf_iterator<char>(in), {});
  v1::Envelope by_bytes = Request(2);
  by_bytes.mutable_load_model()->set_bundle(bytes);

  Server server(ServerOptions{});
  EXPECT_EQ(server.model(), nullptr);
  io::StringSource input(Frame(LoadPath(1, (*dir_ / "bundle").string())) + Frame(by_bytes));
  io::StringSink output;
  EXPECT_EQ(server.Serve(&input, &output), kExitOk);
  const std::vector<v1::Envelope> replies = ReadAll(output.bytes());
  ASSERT_EQ(replies.size(), 2u);
  for (const v1::Envelope& reply : replies) {
    ASSERT_TRUE(reply.has_model_loaded()) << reply.DebugString();
    const v1::ModelLoaded& loaded = reply.model_loaded();
    EXPECT_EQ(loaded.tets(), static_cast<uint32_t>(expected.bundle.tets_size() / 4));
    EXPECT_EQ(loaded.nodes(), static_cast<uint32_t>(expected.bundle.nodes_size() / 3));
    EXPECT_EQ(loaded.muscles(), 3u);
    EXPECT_EQ(loaded.markers(), 7u);
    EXPECT_EQ(loaded.fixed_nodes(), static_cast<uint32_t>(expected.bundle.fixed_nodes_size()));
    EXPECT_EQ(loaded.jaw_nodes(), static_cast<uint32_t>(expected.bundle.jaw_nodes_size()));
    EXPECT_EQ(loaded.fixed_nodes() + loaded.jaw_nodes() + loaded.free_nodes(), loaded.nodes());
    EXPECT_EQ(loaded.bundle_sha256(), expected.sha256);
    EXPECT_NEAR(loaded.volume_m3(), 93.6e-6, 1e-12);
  }
  EXPECT_EQ(replies[1].request_id(), 2u);
  ASSERT_NE(server.model(), nullptr);
  EXPECT_EQ(server.model()->mesh().num_tets(), expected.bundle.tets_size() / 4);
  EXPECT_EQ(server.model()->sha256, expected.sha256);
}

TEST_F(LoadModelTest, CorruptBundlesAreInvalidArgumentsAndKeepTheOldModel) {
  const std::filesystem::path corrupt = *dir_ / "corrupt.pb";
  std::ofstream(corrupt, std::ios::binary) << "\x0a\xff\xff\xff\x0f not a bundle";
  model::LoadedBundle good = model::ReadBundle((*dir_ / "bundle").string());
  v1::ModelBundle bad_index = good.bundle;
  bad_index.set_tets(5, 1 << 20);
  v1::Envelope bad_bytes = Request(4);
  bad_bytes.mutable_load_model()->set_bundle(model::SerializeBundle(bad_index));
  v1::Envelope no_source = Request(5);
  no_source.mutable_load_model();

  Server server(ServerOptions{});
  io::StringSource input(Frame(LoadPath(1, (*dir_ / "bundle").string())) +
                         Frame(LoadPath(2, corrupt.string())) +
                         Frame(LoadPath(3, (*dir_ / "missing").string())) + Frame(bad_bytes) +
                         Frame(no_source));
  io::StringSink output;
  EXPECT_EQ(server.Serve(&input, &output), kExitOk);
  const std::vector<v1::Envelope> replies = ReadAll(output.bytes());
  ASSERT_EQ(replies.size(), 5u);
  EXPECT_TRUE(replies[0].has_model_loaded());
  const char* expected_text[] = {"not a valid ModelBundle", "cannot open",
                                 "LoadModel.bundle: tets[5] = 1048576 is out of range",
                                 "set path"};
  for (int i = 1; i < 5; ++i) {
    ASSERT_TRUE(replies[i].has_error()) << i;
    EXPECT_EQ(replies[i].request_id(), static_cast<uint64_t>(i + 1));
    EXPECT_EQ(replies[i].error().code(), v1::Error::INVALID_ARGUMENT) << replies[i].error().message();
    EXPECT_FALSE(replies[i].error().fatal());
    EXPECT_NE(replies[i].error().message().find(expected_text[i - 1]), std::string::npos)
        << replies[i].error().message();
  }
  ASSERT_NE(server.model(), nullptr);
  EXPECT_EQ(server.model()->sha256, good.sha256);
}

// Each activation of a Forward frame lies in its muscle's range: [0, 1], or
// [−t, 1 − t] for a muscle with resting tone t; outside it the request is an
// INVALID_ARGUMENT naming the frame, the muscle and the range.
TEST_F(LoadModelTest, ForwardActivationsLieInEachMusclesRange) {
  model::LoadedBundle loaded = model::ReadBundle((*dir_ / "bundle").string());
  loaded.bundle.mutable_muscles(0)->set_rest_tone(0.2);
  v1::Envelope load = Request(1);
  load.mutable_load_model()->set_bundle(loaded.bundle.SerializeAsString());
  const int muscles = loaded.bundle.muscles_size();
  auto forward = [&](uint64_t id, int muscle, double value) {
    v1::Envelope e = Request(id);
    v1::ForwardInput* input = e.mutable_forward()->add_frames();
    for (int i = 0; i < muscles; ++i) input->add_activations(i == muscle ? value : 0.0);
    for (int k = 0; k < 3; ++k) input->add_jaw(0.0);
    return e;
  };
  Server server(ServerOptions{});
  io::StringSource input(Frame(load) + Frame(forward(2, 0, -0.1)) + Frame(forward(3, 1, -0.1)) +
                         Frame(forward(4, 0, -0.3)) + Frame(forward(5, 0, 0.9)));
  io::StringSink output;
  EXPECT_EQ(server.Serve(&input, &output), kExitOk);
  const std::vector<v1::Envelope> replies = ReadAll(output.bytes());
  ASSERT_EQ(replies.size(), 6u);  // ModelLoaded, ForwardFrame, ForwardDone, 3 Error
  ASSERT_TRUE(replies[1].has_forward_frame()) << replies[1].DebugString();
  EXPECT_EQ(replies[1].forward_frame().summary().status(), "converged");
  const char* expected[] = {"Forward.frames[0].activations[1] = -0.1 is not in [0, 1]",
                            "activations[0] = -0.3 is not in [-0.2, 0.8] (resting tone 0.2)",
                            "activations[0] = 0.9 is not in [-0.2, 0.8]"};
  for (int i = 0; i < 3; ++i) {
    const v1::Envelope& reply = replies[3 + i];
    ASSERT_TRUE(reply.has_error()) << reply.DebugString();
    EXPECT_EQ(reply.error().code(), v1::Error::INVALID_ARGUMENT);
    EXPECT_NE(reply.error().message().find(expected[i]), std::string::npos)
        << reply.error().message();
  }
}

// Forward then InvertShard on the forward markers: the streamed protocol of
// the simulation requests, end to end through Serve.
TEST_F(LoadModelTest, ForwardThenInvertShardStreamFramesAndAFinalReply) {
  const model::LoadedBundle loaded = model::ReadBundle((*dir_ / "bundle").string());
  const int muscles = loaded.bundle.muscles_size();
  const int markers = loaded.bundle.markers_size();
  int rigid = 0;
  for (const auto& m : loaded.bundle.markers()) rigid += m.rigid() ? 1 : 0;

  v1::Envelope forward = Request(2);
  for (int f = 0; f < 3; ++f) {
    v1::ForwardInput* input = forward.mutable_forward()->add_frames();
    for (int i = 0; i < muscles; ++i) input->add_activations(i == 0 ? 0.1 * f : 0.0);
    for (int k = 0; k < 3; ++k) input->add_jaw(0.0);
  }
  forward.mutable_forward()->set_first_frame(10);
  v1::Envelope no_model_forward = forward;
  {
    // Without a model: FAILED_PRECONDITION, and the worker keeps serving.
    Server fresh(ServerOptions{});
    io::StringSource input(Frame(no_model_forward));
    io::StringSink output;
    EXPECT_EQ(fresh.Serve(&input, &output), kExitOk);
    const auto replies = ReadAll(output.bytes());
    ASSERT_EQ(replies.size(), 1u);
    EXPECT_EQ(replies[0].error().code(), v1::Error::FAILED_PRECONDITION);
  }
  Server server(ServerOptions{});
  io::StringSource input(Frame(LoadPath(1, (*dir_ / "bundle").string())) + Frame(forward));
  io::StringSink output;
  EXPECT_EQ(server.Serve(&input, &output), kExitOk);
  auto replies = ReadAll(output.bytes());
  ASSERT_EQ(replies.size(), 5u);  // ModelLoaded, 3 ForwardFrame, ForwardDone
  std::string observed;
  for (int f = 0; f < 3; ++f) {
    const v1::Envelope& reply = replies[1 + f];
    ASSERT_TRUE(reply.has_forward_frame()) << reply.DebugString();
    EXPECT_EQ(reply.request_id(), 2u);
    EXPECT_EQ(reply.forward_frame().frame(), static_cast<uint32_t>(10 + f));
    EXPECT_EQ(reply.forward_frame().summary().status(), "converged");
    EXPECT_EQ(reply.forward_frame().marker_positions().size(),
              static_cast<size_t>(markers) * 3 * sizeof(double));
    observed += reply.forward_frame().marker_positions();
  }
  ASSERT_TRUE(replies[4].has_forward_done());
  EXPECT_EQ(replies[4].forward_done().frames(), 3u);
  EXPECT_EQ(replies[4].forward_done().failed_frames(), 0u);
  EXPECT_EQ(replies[4].forward_done().final_state().activations(0), 0.2);

  v1::Envelope invert = Request(3);
  v1::InvertShard* shard = invert.mutable_invert_shard();
  shard->set_first_frame(100);
  shard->set_frame_count(3);
  shard->set_marker_count(static_cast<uint32_t>(markers));
  shard->set_markers(observed);
  shard->set_commit_start(101);
  v1::Envelope bad = invert;
  bad.set_request_id(4);
  bad.mutable_invert_shard()->set_marker_count(static_cast<uint32_t>(markers + 1));
  // A tolerance the solver cannot use is refused, not replaced by the default.
  v1::Envelope bad_tolerance = invert;
  bad_tolerance.set_request_id(5);
  bad_tolerance.mutable_invert_shard()->mutable_settings()->set_function_tolerance(-1e-3);
  io::StringSource input2(Frame(LoadPath(1, (*dir_ / "bundle").string())) + Frame(invert) +
                          Frame(bad) + Frame(bad_tolerance));
  io::StringSink output2;
  EXPECT_EQ(server.Serve(&input2, &output2), kExitOk);
  replies = ReadAll(output2.bytes());
  ASSERT_EQ(replies.size(), 7u);  // ModelLoaded, 3 InverseFrame, ShardDone, 2 Errors
  for (int f = 0; f < 3; ++f) {
    const v1::InverseFrame& frame = replies[1 + f].inverse_frame();
    EXPECT_EQ(frame.frame(), static_cast<uint32_t>(100 + f));
    EXPECT_EQ(frame.burn_in(), f == 0);
    EXPECT_EQ(frame.activations_size(), muscles);
    EXPECT_EQ(frame.head_pose_size(), 16);
    if (markers - rigid >= 6) {
      EXPECT_EQ(frame.status(), "converged") << frame.message();
      EXPECT_LT(frame.marker_rms_mm(), 0.05);
    } else {
      EXPECT_EQ(frame.status(), "insufficient_markers") << frame.message();
    }
  }
  ASSERT_TRUE(replies[4].has_shard_done());
  EXPECT_EQ(replies[4].shard_done().frames(), 3u);
  EXPECT_FALSE(replies[4].shard_done().stopped_early());
  ASSERT_TRUE(replies[5].has_error());
  EXPECT_EQ(replies[5].error().code(), v1::Error::INVALID_ARGUMENT);
  EXPECT_NE(replies[5].error().message().find("marker_count"), std::string::npos);
  ASSERT_TRUE(replies[6].has_error());
  EXPECT_EQ(replies[6].request_id(), 5u);
  EXPECT_EQ(replies[6].error().code(), v1::Error::INVALID_ARGUMENT);
  EXPECT_NE(replies[6].error().message().find("LM tolerances"), std::string::npos)
      << replies[6].error().message();
}

// With include_states every solved frame carries its equilibrium, a frame that
// stopped at the LM cap too (not_converged: ShardDone.final_state stays the
// last converged state, here the rest state); without it no frame does.
TEST_F(LoadModelTest, InvertShardSendsEachFramesStateWhenAsked) {
  // The test face with four more skin markers: enough to fit.
  nlohmann::json anatomy = model::testing::TestAnatomyJson();
  for (const auto& [name, x, z] : {std::tuple{"m_a", 20, 38}, std::tuple{"m_b", 60, 38},
                                   std::tuple{"m_c", 50, 22}, std::tuple{"m_d", 25, 52}})
    anatomy["markers"].push_back({{"name", name}, {"position", {x, -0.5, z}}});
  const std::filesystem::path dir = *dir_ / "more-markers";
  model::testing::WriteTestSpec(dir / "spec", anatomy, model::testing::TestSurfaceObj());
  model::BuildOptions build;
  build.target_tets = 1500;
  model::BuildModelDirectory((dir / "spec").string(), (dir / "bundle").string(), build);
  const model::LoadedBundle loaded = model::ReadBundle((dir / "bundle").string());
  const int muscles = loaded.bundle.muscles_size();
  const int markers = loaded.bundle.markers_size();
  const size_t position_bytes = static_cast<size_t>(loaded.bundle.nodes_size()) * sizeof(double);

  v1::Envelope forward = Request(2);
  v1::ForwardInput* input = forward.mutable_forward()->add_frames();
  for (int i = 0; i < muscles; ++i) input->add_activations(i == 0 ? 0.3 : 0.0);
  for (int k = 0; k < 3; ++k) input->add_jaw(0.0);
  Server server(ServerOptions{});
  io::StringSource input1(Frame(LoadPath(1, (dir / "bundle").string())) + Frame(forward));
  io::StringSink output1;
  ASSERT_EQ(server.Serve(&input1, &output1), kExitOk);
  const auto forwarded = ReadAll(output1.bytes());
  ASSERT_TRUE(forwarded[1].has_forward_frame());

  v1::Envelope invert = Request(3);
  v1::InvertShard* shard = invert.mutable_invert_shard();
  shard->set_frame_count(1);
  shard->set_marker_count(static_cast<uint32_t>(markers));
  shard->set_markers(forwarded[1].forward_frame().marker_positions());
  shard->mutable_settings()->set_max_lm_iterations(1);  // Stops at the cap.
  shard->mutable_settings()->set_jacobian_policy(v1::InverseSettings::EXACT);
  v1::Envelope without = invert;
  without.set_request_id(4);
  shard->set_include_states(true);
  io::StringSource input2(Frame(LoadPath(1, (dir / "bundle").string())) + Frame(invert) +
                          Frame(without));
  io::StringSink output2;
  ASSERT_EQ(server.Serve(&input2, &output2), kExitOk);
  const auto replies = ReadAll(output2.bytes());
  ASSERT_EQ(replies.size(), 5u);  // ModelLoaded, (InverseFrame, ShardDone) × 2
  const v1::InverseFrame& frame = replies[1].inverse_frame();
  ASSERT_EQ(frame.status(), "not_converged") << frame.message();
  ASSERT_TRUE(frame.has_state());
  ASSERT_EQ(frame.state().positions().size(), position_bytes);
  ASSERT_EQ(frame.state().activations_size(), muscles);
  for (int i = 0; i < muscles; ++i)
    EXPECT_EQ(frame.state().activations(i), frame.activations(i));
  EXPECT_GT(frame.activations(0), 0.01);  // One LM step moved it off the rest state.
  // The frame's state is its solution, not the rest state ShardDone still holds.
  std::vector<double> x(position_bytes / sizeof(double));
  std::memcpy(x.data(), frame.state().positions().data(), position_bytes);
  double moved = 0.0;
  for (size_t k = 0; k < x.size(); ++k)
    moved = std::max(moved, std::abs(x[k] - loaded.bundle.nodes(static_cast<int>(k))));
  EXPECT_GT(moved, 1e-5);
  ASSERT_TRUE(replies[2].has_shard_done());
  EXPECT_EQ(replies[2].shard_done().final_state().activations(0), 0.0);
  ASSERT_TRUE(replies[3].has_inverse_frame());
  EXPECT_FALSE(replies[3].inverse_frame().has_state());
}

}  // namespace
}  // namespace physeme::worker
