#include "surface.h"

#include <gtest/gtest.h>

#include <filesystem>
#include <fstream>

#include "physeme/model/sha256.h"
#include "test_spec.h"

namespace physeme::model {
namespace {

TEST(ModelSha256, KnownVectors) {
  EXPECT_EQ(Sha256Hex(""), "e3b0c44298fc1c149afbf4c8996fb92427ae41e4649b934ca495991b7852b855");
  EXPECT_EQ(Sha256Hex("abc"), "ba7816bf8f01cfea414140de5dae2223b00361a396177a9cb410ff61f20015ad");
  EXPECT_EQ(Sha256Hex("abcdbcdecdefdefgefghfghighijhijkijkljklmklmnlmnomnopnopq"),
            "248d6a61d20638b8e5c026930c3e6039a33ce45964ff2167f6ecedd419db06c1");
  // Incremental updates across block boundaries give the same digest.
  std::string million(1000000, 'a');
  Sha256 hash;
  for (size_t i = 0; i < million.size(); i += 997) hash.Update(std::string_view(million).substr(i, 997));
  EXPECT_EQ(hash.HexDigest(), "cdc76e5c9914fb9281a1c7e284d73e67f1809a48a497200e046d39ccc7112cd0");
}

TriangleSurface ReadString(const std::string& obj, bool regions = true) {
  const auto dir = testing::TempDir("surface");
  std::ofstream(dir / "s.obj") << obj;
  try {
    TriangleSurface s = ReadObj((dir / "s.obj").string(), "s.obj", regions, 1.0);
    std::filesystem::remove_all(dir);
    return s;
  } catch (...) {
    std::filesystem::remove_all(dir);
    throw;
  }
}

TEST(ModelSurface, TestBoxIsClosedAndWindingNumberSeparatesInsideFromOutside) {
  TriangleSurface s = ReadString(testing::TestSurfaceObj());
  ASSERT_NO_THROW(CheckAndOrientClosedSurface(&s, "box"));
  EXPECT_NEAR(SignedVolume(s), 80.0 * 20 * 60 - 30.0 * 20 * 4, 1e-6);
  EXPECT_TRUE(Inside(s, {10, 10, 10}));
  EXPECT_FALSE(Inside(s, {40, 10, 30}));   // in the mouth slot
  EXPECT_FALSE(Inside(s, {40, -1, 10}));   // in front of the skin
  EXPECT_NEAR(WindingNumber(s, {10, 10, 10}), 1.0, 1e-9);
}

TEST(ModelSurface, InwardSurfaceIsFlipped) {
  TriangleSurface s = ReadString(testing::TestSurfaceObj());
  s.triangles.col(1).swap(s.triangles.col(2));
  CheckAndOrientClosedSurface(&s, "box");
  EXPECT_GT(SignedVolume(s), 0);
}

TEST(ModelSurface, ObjErrorsNameLineAndProblem) {
  EXPECT_THROW(ReadString("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n"), std::invalid_argument);
  try {
    ReadString("v 0 0 0\nv 1 0 0\nv 0 1 0\ng lips\nf 1 2 3\n");
    FAIL();
  } catch (const std::invalid_argument& e) {
    EXPECT_NE(std::string(e.what()).find("s.obj:4: unknown region group 'lips'"), std::string::npos)
        << e.what();
  }
  try {
    ReadString("v 0 0 0\ng skin\nf 1 2 7\n");
    FAIL();
  } catch (const std::invalid_argument& e) {
    EXPECT_NE(std::string(e.what()).find("s.obj:3"), std::string::npos) << e.what();
  }
}

TEST(ModelSurface, ClosestPointOnTriangleRegions) {
  const Eigen::Vector3d a(0, 0, 0), b(1, 0, 0), c(0, 1, 0);
  Eigen::Vector3d bary;
  EXPECT_TRUE(ClosestPointOnTriangle({0.2, 0.2, 1}, a, b, c, &bary).isApprox(Eigen::Vector3d(0.2, 0.2, 0)));
  EXPECT_TRUE(bary.isApprox(Eigen::Vector3d(0.6, 0.2, 0.2)));
  EXPECT_TRUE(ClosestPointOnTriangle({2, 2, 0}, a, b, c, &bary).isApprox(Eigen::Vector3d(0.5, 0.5, 0)));
  EXPECT_TRUE(ClosestPointOnTriangle({-1, -1, 0}, a, b, c, &bary).isApprox(a));
  EXPECT_DOUBLE_EQ(bary[0], 1.0);
}

}  // namespace
}  // namespace physeme::model
