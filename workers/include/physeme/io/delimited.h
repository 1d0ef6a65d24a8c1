// Length-delimited framing for the worker protocol.
//
// A frame is a base-128 varint byte count followed by that many payload bytes
// (the protobuf "delimited" format, as written by Java's writeDelimitedTo and
// Python's `_VarintBytes(len(m)) + m.SerializeToString()`).
//
// FrameReader pulls frames from a ByteSource and never allocates more than
// `max_frame_bytes` for one frame: an oversize prefix is reported before any
// payload is read. After kTooLarge or kTruncated the stream cannot be
// resynchronized; the caller should report and stop reading.
//
// Not thread-safe: one reader per stream, one writer per stream.
#pragma once

#include <cstddef>
#include <cstdint>
#include <memory>
#include <string>

namespace physeme::io {

// A blocking byte stream. Read returns the number of bytes read (0 = end of
// stream) or throws std::system_error on an I/O error.
class ByteSource {
 public:
  virtual ~ByteSource() = default;
  virtual size_t Read(char* buffer, size_t capacity) = 0;
};

// A blocking byte sink; Write writes all bytes or throws std::system_error.
class ByteSink {
 public:
  virtual ~ByteSink() = default;
  virtual void Write(const char* data, size_t size) = 0;
};

// Reads from / writes to a POSIX file descriptor (not owned). EINTR is retried.
std::unique_ptr<ByteSource> MakeFdSource(int fd);
std::unique_ptr<ByteSink> MakeFdSink(int fd);

// Reads from an in-memory string (for tests and replay).
class StringSource final : public ByteSource {
 public:
  explicit StringSource(std::string bytes) : bytes_(std::move(bytes)) {}
  size_t Read(char* buffer, size_t capacity) override;

 private:
  std::string bytes_;
  size_t position_ = 0;
};

// Appends to an in-memory string.
class StringSink final : public ByteSink {
 public:
  void Write(const char* data, size_t size) override { bytes_.append(data, size); }
  const std::string& bytes() const { return bytes_; }

 private:
  std::string bytes_;
};

struct FrameReaderOptions {
  // Largest payload accepted, in bytes. Default 256 MiB: a 1M-tet model
  // bundle is ~100 MB; anything far above that is a corrupt prefix.
  uint64_t max_frame_bytes = 256ull << 20;
};

enum class FrameStatus {
  kOk,         // `payload` holds one frame
  kEndOfStream,  // the stream ended cleanly at a frame boundary
  kTruncated,  // the stream ended inside a length prefix or a payload
  kTooLarge,   // the prefix announces more than max_frame_bytes
  kBadVarint,  // the prefix is longer than 10 bytes (not a varint64)
};

const char* FrameStatusName(FrameStatus status);

class FrameReader {
 public:
  explicit FrameReader(ByteSource* source, FrameReaderOptions options = {});

  // Reads the next frame into `payload`. On kTruncated / kTooLarge /
  // kBadVarint, `detail` (if non-null) receives a human-readable reason.
  FrameStatus Next(std::string* payload, std::string* detail = nullptr);

  // Total bytes consumed from the source so far.
  uint64_t bytes_consumed() const { return consumed_; }

 private:
  bool Fill();  // refills the buffer; false at end of stream

  ByteSource* source_;
  FrameReaderOptions options_;
  std::string buffer_;
  size_t begin_ = 0;
  size_t end_ = 0;
  uint64_t consumed_ = 0;
};

// Writes one frame: varint(size) then the bytes.
void WriteFrame(ByteSink* sink, const std::string& payload);

// Encodes `value` as a base-128 varint (1 to 10 bytes).
std::string EncodeVarint(uint64_t value);

}  // namespace physeme::io
