#include "physeme/io/delimited.h"

#include <gtest/gtest.h>

#include <random>

#include "physeme/v1/worker.pb.h"

namespace physeme::io {
namespace {

// Byte source that hands out at most `chunk` bytes per Read, to exercise
// frames split across reads the way a pipe splits them.
class DribbleSource final : public ByteSource {
 public:
  DribbleSource(std::string bytes, size_t chunk) : bytes_(std::move(bytes)), chunk_(chunk) {}
  size_t Read(char* buffer, size_t capacity) override {
    size_t n = std::min({capacity, chunk_, bytes_.size() - position_});
    std::copy_n(bytes_.data() + position_, n, buffer);
    position_ += n;
    return n;
  }

 private:
  std::string bytes_;
  size_t chunk_;
  size_t position_ = 0;
};

v1::Envelope MakePing(uint64_t id, size_t payload_bytes) {
  v1::Envelope envelope;
  envelope.set_schema_version(v1::SCHEMA_VERSION_CURRENT);
  envelope.set_request_id(id);
  envelope.mutable_ping()->set_nonce(id * 7919);
  envelope.mutable_ping()->set_payload(std::string(payload_bytes, static_cast<char>('a' + id % 26)));
  return envelope;
}

TEST(Varint, EncodesKnownValues) {
  EXPECT_EQ(EncodeVarint(0), std::string("\x00", 1));
  EXPECT_EQ(EncodeVarint(1), "\x01");
  EXPECT_EQ(EncodeVarint(127), "\x7f");
  EXPECT_EQ(EncodeVarint(128), "\x80\x01");
  EXPECT_EQ(EncodeVarint(300), "\xac\x02");
  EXPECT_EQ(EncodeVarint(UINT64_MAX).size(), 10u);
}

TEST(FrameReader, RoundTripsEnvelopesAcrossSplitReads) {
  StringSink sink;
  std::vector<v1::Envelope> sent;
  for (uint64_t id = 1; id <= 50; ++id) {
    // Sizes straddle the one-byte/two-byte prefix boundary and the 64 KiB buffer.
    size_t size = (id * 2731) % 100000 + (id == 3 ? 0 : 100);
    sent.push_back(MakePing(id, size));
    WriteFrame(&sink, sent.back().SerializeAsString());
  }
  for (size_t chunk : {size_t{1}, size_t{7}, size_t{4096}, size_t{1} << 20}) {
    DribbleSource source(sink.bytes(), chunk);
    FrameReader reader(&source);
    std::string payload;
    for (const auto& expected : sent) {
      ASSERT_EQ(reader.Next(&payload), FrameStatus::kOk) << "chunk " << chunk;
      v1::Envelope got;
      ASSERT_TRUE(got.ParseFromString(payload));
      EXPECT_EQ(got.request_id(), expected.request_id());
      EXPECT_EQ(got.ping().nonce(), expected.ping().nonce());
      EXPECT_EQ(got.ping().payload(), expected.ping().payload());
    }
    EXPECT_EQ(reader.Next(&payload), FrameStatus::kEndOfStream);
    EXPECT_EQ(reader.bytes_consumed(), sink.bytes().size());
  }
}

TEST(FrameReader, EmptyFrameIsAValidEmptyEnvelope) {
  StringSink sink;
  WriteFrame(&sink, "");
  StringSource source(sink.bytes());
  FrameReader reader(&source);
  std::string payload = "junk";
  ASSERT_EQ(reader.Next(&payload), FrameStatus::kOk);
  EXPECT_TRUE(payload.empty());
  EXPECT_EQ(reader.Next(&payload), FrameStatus::kEndOfStream);
}

TEST(FrameReader, TruncatedPayloadIsReported) {
  StringSink sink;
  WriteFrame(&sink, MakePing(1, 1000).SerializeAsString());
  std::string bytes = sink.bytes();
  for (size_t cut : {bytes.size() - 1, size_t{10}, size_t{3}}) {
    StringSource source(bytes.substr(0, cut));
    FrameReader reader(&source);
    std::string payload, detail;
    EXPECT_EQ(reader.Next(&payload, &detail), FrameStatus::kTruncated) << "cut " << cut;
    EXPECT_NE(detail.find("payload bytes"), std::string::npos) << detail;
  }
}

TEST(FrameReader, TruncatedPrefixIsReported) {
  StringSource source(std::string("\x80\x80", 2));  // continuation bits, then EOF
  FrameReader reader(&source);
  std::string payload, detail;
  EXPECT_EQ(reader.Next(&payload, &detail), FrameStatus::kTruncated);
  EXPECT_NE(detail.find("length prefix"), std::string::npos) << detail;
}

TEST(FrameReader, OversizePrefixIsRejectedWithoutAllocating) {
  // Announces ~2^63 bytes; a reader that trusted the prefix would try to
  // allocate it. The limit check happens before any payload is read.
  std::string bytes = EncodeVarint(uint64_t{1} << 62) + "some bytes";
  StringSource source(bytes);
  FrameReader reader(&source, FrameReaderOptions{1 << 20});
  std::string payload, detail;
  EXPECT_EQ(reader.Next(&payload, &detail), FrameStatus::kTooLarge);
  EXPECT_LT(payload.capacity(), size_t{1} << 20);
  EXPECT_NE(detail.find("limit"), std::string::npos) << detail;

  // Just above / at the limit.
  StringSource over(EncodeVarint(1025) + std::string(1025, 'x'));
  FrameReader small_reader(&over, FrameReaderOptions{1024});
  EXPECT_EQ(small_reader.Next(&payload), FrameStatus::kTooLarge);
  StringSource at(EncodeVarint(1024) + std::string(1024, 'x'));
  FrameReader at_reader(&at, FrameReaderOptions{1024});
  EXPECT_EQ(at_reader.Next(&payload), FrameStatus::kOk);
  EXPECT_EQ(payload.size(), 1024u);
}

TEST(FrameReader, ElevenByteVarintIsRejected) {
  StringSource source(std::string(11, '\xff') + "x");
  FrameReader reader(&source);
  std::string payload;
  EXPECT_EQ(reader.Next(&payload), FrameStatus::kBadVarint);
}

TEST(FrameReader, RandomGarbageNeverCrashes) {
  std::mt19937 rng(1234);
  for (int trial = 0; trial < 200; ++trial) {
    std::string bytes(rng() % 300, '\0');
    for (char& c : bytes) c = static_cast<char>(rng());
    StringSource source(bytes);
    FrameReader reader(&source, FrameReaderOptions{4096});
    std::string payload;
    FrameStatus status;
    int frames = 0;
    while ((status = reader.Next(&payload)) == FrameStatus::kOk) {
      v1::Envelope envelope;
      (void)envelope.ParseFromString(payload);  // may fail; must not crash
      ASSERT_LE(++frames, 300);
    }
    EXPECT_NE(status, FrameStatus::kOk);
  }
}

}  // namespace
}  // namespace physeme::io
