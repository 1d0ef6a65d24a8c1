// SHA-256 (FIPS 180-4) of a byte string, as 64 lowercase hex digits.
//
// Used for the model bundle's content hash (manifest.json, ModelLoaded) and
// the spec hash in BuildInfo. Incremental: Update any number of times, then
// HexDigest once. Not thread-safe per object; pure otherwise.
#pragma once

#include <array>
#include <cstdint>
#include <string>
#include <string_view>

namespace physeme::model {

class Sha256 {
 public:
  Sha256();
  void Update(std::string_view bytes);
  // Finishes the hash; the object must not be updated afterwards.
  std::string HexDigest();

 private:
  void Block(const unsigned char* block);

  std::array<uint32_t, 8> state_;
  std::array<unsigned char, 64> buffer_{};
  size_t buffered_ = 0;
  uint64_t length_ = 0;
};

// One-shot convenience.
std::string Sha256Hex(std::string_view bytes);

}  // namespace physeme::model
