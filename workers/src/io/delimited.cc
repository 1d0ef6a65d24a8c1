#include "physeme/io/delimited.h"

#include <unistd.h>

#include <algorithm>
#include <cerrno>
#include <system_error>

namespace physeme::io {
namespace {

constexpr size_t kChunk = 1 << 16;

class FdSource final : public ByteSource {
 public:
  explicit FdSource(int fd) : fd_(fd) {}
  size_t Read(char* buffer, size_t capacity) override {
    for (;;) {
      ssize_t n = ::read(fd_, buffer, capacity);
      if (n >= 0) return static_cast<size_t>(n);
      if (errno == EINTR) continue;
      throw std::system_error(errno, std::generic_category(), "read failed");
    }
  }

 private:
  int fd_;
};

class FdSink final : public ByteSink {
 public:
  explicit FdSink(int fd) : fd_(fd) {}
  void Write(const char* data, size_t size) override {
    while (size > 0) {
      ssize_t n = ::write(fd_, data, size);
      if (n < 0) {
        if (errno == EINTR) continue;
        throw std::system_error(errno, std::generic_category(), "write failed");
      }
      data += n;
      size -= static_cast<size_t>(n);
    }
  }

 private:
  int fd_;
};

}  // namespace

std::unique_ptr<ByteSource> MakeFdSource(int fd) { return std::make_unique<FdSource>(fd); }
std::unique_ptr<ByteSink> MakeFdSink(int fd) { return std::make_unique<FdSink>(fd); }

size_t StringSource::Read(char* buffer, size_t capacity) {
  size_t n = std::min(capacity, bytes_.size() - position_);
  std::copy_n(bytes_.data() + position_, n, buffer);
  position_ += n;
  return n;
}

const char* FrameStatusName(FrameStatus status) {
  switch (status) {
    case FrameStatus::kOk: return "ok";
    case FrameStatus::kEndOfStream: return "end of stream";
    case FrameStatus::kTruncated: return "truncated frame";
    case FrameStatus::kTooLarge: return "frame too large";
    case FrameStatus::kBadVarint: return "invalid length prefix";
  }
  return "unknown";
}

FrameReader::FrameReader(ByteSource* source, FrameReaderOptions options)
    : source_(source), options_(options), buffer_(kChunk, '\0') {}

bool FrameReader::Fill() {
  if (begin_ == end_) begin_ = end_ = 0;
  if (end_ == buffer_.size()) {
    // Compact: move unread bytes to the front.
    std::copy(buffer_.begin() + static_cast<std::ptrdiff_t>(begin_),
              buffer_.begin() + static_cast<std::ptrdiff_t>(end_), buffer_.begin());
    end_ -= begin_;
    begin_ = 0;
  }
  size_t n = source_->Read(buffer_.data() + end_, buffer_.size() - end_);
  end_ += n;
  return n > 0;
}

FrameStatus FrameReader::Next(std::string* payload, std::string* detail) {
  payload->clear();
  // Length prefix.
  uint64_t length = 0;
  int shift = 0;
  int prefix_bytes = 0;
  for (;;) {
    if (begin_ == end_ && !Fill()) {
      if (prefix_bytes == 0) return FrameStatus::kEndOfStream;
      if (detail) *detail = "stream ended inside a length prefix after " +
                            std::to_string(prefix_bytes) + " byte(s)";
      return FrameStatus::kTruncated;
    }
    auto byte = static_cast<unsigned char>(buffer_[begin_++]);
    ++consumed_;
    ++prefix_bytes;
    if (prefix_bytes > 10) {
      if (detail) *detail = "length prefix longer than 10 bytes";
      return FrameStatus::kBadVarint;
    }
    length |= static_cast<uint64_t>(byte & 0x7f) << shift;
    shift += 7;
    if ((byte & 0x80) == 0) break;
  }
  if (length > options_.max_frame_bytes) {
    if (detail) *detail = "frame announces " + std::to_string(length) +
                          " bytes; the limit is " + std::to_string(options_.max_frame_bytes);
    return FrameStatus::kTooLarge;
  }
  // Payload. Grow the payload as bytes arrive (never reserve `length` up front
  // from an unverified prefix beyond what the limit allows).
  payload->reserve(std::min<uint64_t>(length, kChunk));
  uint64_t remaining = length;
  while (remaining > 0) {
    if (begin_ == end_ && !Fill()) {
      if (detail) *detail = "stream ended after " + std::to_string(length - remaining) +
                            " of " + std::to_string(length) + " payload bytes";
      return FrameStatus::kTruncated;
    }
    size_t take = static_cast<size_t>(std::min<uint64_t>(remaining, end_ - begin_));
    payload->append(buffer_.data() + begin_, take);
    begin_ += take;
    consumed_ += take;
    remaining -= take;
  }
  return FrameStatus::kOk;
}

std::string EncodeVarint(uint64_t value) {
  std::string out;
  do {
    auto byte = static_cast<char>(value & 0x7f);
    value >>= 7;
    if (value != 0) byte = static_cast<char>(byte | 0x80);
    out.push_back(byte);
  } while (value != 0);
  return out;
}

void WriteFrame(ByteSink* sink, const std::string& payload) {
  std::string frame = EncodeVarint(payload.size());
  frame += payload;  // one write per frame: a reader never sees half a prefix
  sink->Write(frame.data(), frame.size());
}

}  // namespace physeme::io
