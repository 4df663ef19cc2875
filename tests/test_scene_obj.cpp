// Strict OBJ ingest: every corner case of the policy in docs/SCENES.md, written by the
// tests themselves, with exact skip counts; and the real models with their known counts.
#include <doctest/doctest.h>

#include <cmath>
#include <cstdlib>
#include <string>
#include <vector>

#include "scene_test_util.hpp"

using ooc_test::TempDir;

namespace {

ooc::ObjScene load_text(const TempDir& dir, const std::string& text, const ooc::ObjOptions& options = {}) {
  return ooc::load_obj(dir.write("t.obj", text), options);
}

std::string load_error(const TempDir& dir, const std::string& name, const std::string& bytes) {
  std::string path = dir.write(name, bytes);
  try {
    ooc::load_obj(path);
  } catch (const std::runtime_error& e) {
    return e.what();
  }
  return "";
}

// Twice the signed area of triangle (a, b, c) in the xy plane.
double area2(const ooc::Vec3f& a, const ooc::Vec3f& b, const ooc::Vec3f& c) {
  return (double(b.x) - a.x) * (double(c.y) - a.y) - (double(b.y) - a.y) * (double(c.x) - a.x);
}

// Polygon in the xy plane as an OBJ face; checks that its triangles tile it exactly:
// n - 2 of them, each with the polygon's orientation, areas summing to the polygon's.
void check_polygon_tiling(const std::vector<std::pair<double, double>>& poly) {
  TempDir dir;
  std::string text;
  char buf[128];
  for (auto& p : poly) {
    std::snprintf(buf, sizeof buf, "v %.9g %.9g 0\n", p.first, p.second);
    text += buf;
  }
  text += "f";
  for (std::size_t i = 1; i <= poly.size(); ++i) text += " " + std::to_string(i);
  text += "\n";
  ooc::ObjScene s = load_text(dir, text);
  REQUIRE(s.scene.triangle_count() == poly.size() - 2);
  CHECK(s.counts.polygons_split == 1);
  ooc::TriangleView v = s.scene.view();
  double polygon = 0;
  for (std::uint64_t i = 0; i < v.vertex_count; ++i) {
    ooc::Vec3f a = v.vertex(i), b = v.vertex((i + 1) % v.vertex_count);
    polygon += double(a.x) * b.y - double(b.x) * a.y;
  }
  double sum = 0;
  std::uint64_t folded = 0;  // triangles against the polygon's orientation
  for (std::uint64_t t = 0; t < v.triangle_count; ++t) {
    double a = area2(v.corner(t, 0), v.corner(t, 1), v.corner(t, 2));
    folded += a * polygon < 0 ? 1 : 0;
    sum += std::fabs(a);
  }
  CHECK(folded == 0);
  CHECK(sum == doctest::Approx(std::fabs(polygon)).epsilon(1e-9));
}

}  // namespace

TEST_CASE("obj: a triangle loads exactly, only positions and indices by default") {
  TempDir dir;
  ooc::ObjScene s = load_text(dir, "# comment\nv 0 0 0\nv 1 0 0\nv 0 1 0.5\nvn 0 0 1\nvt 0 0\nf 1/1/1 2/1/1 3/1/1\n");
  CHECK(s.scene.vertex_count() == 3);
  CHECK(s.scene.triangle_count() == 1);
  CHECK(s.scene.normal_count() == 0);
  CHECK(s.scene.uv_count() == 0);
  CHECK(s.scene.index_bytes() == 4);
  CHECK(s.scene.normals() == nullptr);
  CHECK(s.counts.skipped_vertices == 0);
  CHECK(s.counts.skipped_faces == 0);
  CHECK(s.counts.first_problem.empty());
  std::vector<float> c = ooc_test::triangle_corners(s.scene);
  CHECK(c == std::vector<float>{0, 0, 0, 1, 0, 0, 0, 1, 0.5f});
  CHECK(s.scene.storage()->kind() == std::string("memory"));
}

TEST_CASE("obj: normals and uvs only when asked, indexed per corner") {
  TempDir dir;
  const std::string text = "v 0 0 0\nv 1 0 0\nv 0 1 0\nv 1 1 0\nvn 0 0 1\nvn 0 0 -1\nvt 0 0\nvt 1 0\nvt 1 1\n"
                           "f 1/1/2 2/2/1 3/3/2\nf 2//1 4//2 3//1\nf 2 4 -2\n";
  ooc::ObjOptions options;
  options.load_normals = true;
  options.load_uvs = true;
  ooc::ObjScene s = load_text(dir, text, options);
  REQUIRE(s.scene.triangle_count() == 3);
  CHECK(s.scene.normal_count() == 2);
  CHECK(s.scene.uv_count() == 3);
  using A = ooc::SceneArray;
  CHECK(s.scene.index_of(A::normal_indices, 0) == 1);
  CHECK(s.scene.index_of(A::normal_indices, 1) == 0);
  CHECK(s.scene.index_of(A::normal_indices, 4) == 1);
  CHECK(s.scene.index_of(A::uv_indices, 2) == 2);
  CHECK(s.scene.index_of(A::uv_indices, 3) == ooc::no_index);  // 2//1 has no uv
  CHECK(s.scene.index_of(A::normal_indices, 6) == ooc::no_index);
  CHECK(s.scene.index_of(A::indices, 8) == 2);  // -2 after 4 vertices
  CHECK(s.scene.normals()[5] == -1.0f);
  CHECK(s.scene.uvs()[4] == 1.0f);
}

TEST_CASE("obj: non-finite and unreadable vertices are skipped, and so are faces using them") {
  TempDir dir;
  const std::string text =
      "v 0 0 0\n"        // 1 kept -> 0
      "v nan 0 0\n"      // 2 skipped (line 2)
      "v 1 0 0\n"        // 3 kept -> 1
      "v 0 inf 0\n"      // 4 skipped
      "v 0 1 0\n"        // 5 kept -> 2
      "v -INF 0 0\n"     // 6 skipped
      "v 1e39 0 0\n"     // 7 skipped: overflows float
      "v 0 0 NaN\n"      // 8 skipped
      "v 0x10 0 0\n"     // 9 skipped: tinyobjloader would read 0
      "v 1 2\n"          // 10 skipped: two coordinates
      "v 1 1 1\n"        // 11 kept -> 3
      "f 1 3 5\n"        // kept
      "f 1 2 3\n"        // skipped (uses 2)
      "f 3 5 11\n"       // kept
      "f 4 5 11 1\n"     // skipped polygon (uses 4)
      "f -1 -7 -9\n"     // 11 5 3: kept
      "f 9 1 3\n";       // skipped (uses 9)
  ooc::ObjScene s = load_text(dir, text);
  CHECK(s.counts.skipped_vertices == 7);
  CHECK(s.counts.skipped_faces == 3);
  CHECK(s.counts.faces == 6);
  CHECK(s.counts.first_problem.find("t.obj:2:") != std::string::npos);
  CHECK(s.counts.first_problem.find("non-finite") != std::string::npos);
  CHECK(ooc::describe_skips(s.counts).rfind("ooc: skipped 7 vertices and 3 faces (first: ", 0) == 0);
  CHECK(ooc::describe_skips(ooc::IngestCounts{}).empty());
  REQUIRE(s.scene.vertex_count() == 4);
  REQUIRE(s.scene.triangle_count() == 3);
  std::vector<std::uint64_t> idx;
  for (std::uint64_t i = 0; i < 9; ++i) idx.push_back(s.scene.index_of(ooc::SceneArray::indices, i));
  CHECK(idx == std::vector<std::uint64_t>{0, 1, 2, 1, 2, 3, 3, 2, 1});
  std::size_t non_finite = 0;
  for (float f : ooc_test::triangle_corners(s.scene)) non_finite += std::isfinite(f) ? 0 : 1;
  CHECK(non_finite == 0);
}

TEST_CASE("obj: zero, out-of-range and too-short faces are skipped and counted, with the line") {
  TempDir dir;
  const std::string text =
      "v 0 0 0\nv 1 0 0\nv 0 1 0\n"
      "f 1 2 3\n"    // kept
      "f 0 1 2\n"    // line 5: zero index
      "f 1 2 5\n"    // out of range (4 vertices in the file)
      "f -4 1 2\n"   // relative, before the first vertex
      "f 1 2\n"      // two vertices
      "f 3 2 1\n"    // kept
      "v 1 1 0\n"
      "f -1 1 2\n";  // kept: -1 is vertex 4 now
  ooc::ObjScene s = load_text(dir, text);
  CHECK(s.counts.skipped_vertices == 0);
  CHECK(s.counts.skipped_faces == 4);
  CHECK(s.counts.first_problem == dir.file("t.obj") + ":5: face skipped (zero vertex index)");
  REQUIRE(s.scene.triangle_count() == 3);
  CHECK(s.scene.index_of(ooc::SceneArray::indices, 6) == 3);
}

TEST_CASE("obj: degenerate but finite triangles are kept") {
  TempDir dir;
  ooc::ObjScene s = load_text(dir,
                              "v 0 0 0\nv 1 1 1\nv 2 2 2\nv 5 5 5\n"
                              "f 1 2 3\n"     // collinear
                              "f 4 4 4\n"     // one point repeated
                              "f 1 1 2\n");   // repeated index
  CHECK(s.scene.triangle_count() == 3);
  CHECK(s.counts.skipped_faces == 0);
}

TEST_CASE("obj: a file that cannot be read, is not text, or has no triangles is one error") {
  TempDir dir;
  std::string missing = dir.file("missing.obj");
  CHECK(load_error(dir, "ok.obj", "v 0 0 0\nf 1 1 1\n").empty());
  try {
    ooc::load_obj(missing);
    FAIL("no exception");
  } catch (const std::runtime_error& err) {
    CHECK(std::string(err.what()).find(missing + ": cannot open") != std::string::npos);
  }
  std::string binary("v 0 0 0\n\x7F" "ELF\x02\x01\x01\0\0\0garbage", 25);
  std::string e = load_error(dir, "bin.obj", binary);
  CHECK(e.find("bin.obj:2: not a text file") != std::string::npos);
  e = load_error(dir, "zeros.obj", std::string(4096, '\0'));
  CHECK(e.find("zeros.obj:1: not a text file (byte 0x00)") != std::string::npos);
  CHECK(load_error(dir, "empty.obj", "").find("empty.obj: no triangles") != std::string::npos);
  CHECK(load_error(dir, "points.obj", "v 0 0 0\nv 1 1 1\n").find("no triangles") != std::string::npos);
  e = load_error(dir, "allbad.obj", "v 0 0 0\nv 1 0 0\nv nan 0 0\nf 1 2 3\nf 1 2 9\n");
  CHECK(e.find("allbad.obj: no triangles") != std::string::npos);
  CHECK(e.find("2 skipped") != std::string::npos);
  CHECK(e.find("allbad.obj:3: vertex skipped") != std::string::npos);
  std::string folder = dir.file("");
  CHECK_THROWS_AS(ooc::load_obj(folder), std::runtime_error);
}

TEST_CASE("obj: line endings, tabs, a byte order mark and a missing .mtl change nothing") {
  TempDir dir;
  const std::string lf = "mtllib nowhere.mtl\nusemtl red\nv 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nf 1 2 3 4\n# end\nf 1 3 4\n";
  ooc::ObjScene ref = load_text(dir, lf);
  REQUIRE(ref.scene.triangle_count() == 3);
  auto replace_all = [](std::string s, const std::string& from, const std::string& to) {
    for (std::size_t at = 0; (at = s.find(from, at)) != std::string::npos; at += to.size()) s.replace(at, from.size(), to);
    return s;
  };
  const std::vector<std::string> variants = {
      replace_all(lf, "\n", "\r\n"),
      replace_all(lf, "\n", "\r"),
      replace_all(replace_all(lf, " ", "\t"), "\n", "\r\n"),
      "\xEF\xBB\xBF" + lf,
      "\xEF\xBB\xBF" + replace_all(lf, "\n", "\r"),
      replace_all(lf, "\n", "  \t\n"),
      lf.substr(0, lf.size() - 1),  // no final newline
  };
  for (const std::string& text : variants) {
    ooc::ObjScene s = load_text(dir, text);
    CHECK(ooc_test::scene_bytes(s.scene) == ooc_test::scene_bytes(ref.scene));
    CHECK(s.counts.skipped_faces == 0);
  }
}

TEST_CASE("obj: extreme but valid coordinates load without loss") {
  const std::vector<std::string> values = {"1e38",  "-1e38", "3.4028234e38", "-3.4028234e38", "1e-38", "-1e-38",
                                           "1.4e-45", "10000000", "10000001", "10000000.5", "-10000002", "0"};
  TempDir dir;
  std::string text;
  for (std::size_t i = 0; i < values.size(); ++i)
    text += "v " + values[i] + " " + values[(i + 1) % values.size()] + " " + values[(i + 2) % values.size()] + "\n";
  for (std::size_t i = 0; i + 2 < values.size(); ++i)
    text += "f " + std::to_string(i + 1) + " " + std::to_string(i + 2) + " " + std::to_string(i + 3) + "\n";
  ooc::ObjScene s = load_text(dir, text);
  CHECK(s.counts.skipped_vertices == 0);
  REQUIRE(s.scene.vertex_count() == values.size());
  for (std::size_t i = 0; i < values.size(); ++i)
    for (int a = 0; a < 3; ++a)
      CHECK(s.scene.positions()[3 * i + a] == std::strtof(values[(i + a) % values.size()].c_str(), nullptr));
  CHECK(s.scene.bounds() == ooc_test::serial_bounds(s.scene));
  CHECK(s.scene.bounds().hi.x == std::strtof("3.4028234e38", nullptr));
}

TEST_CASE("obj: all vertices equal, a flat scene, and a mesh far from the origin") {
  TempDir dir;
  ooc::ObjScene same = load_text(dir, "v 2 2 2\nv 2 2 2\nv 2 2 2\nf 1 2 3\nf 3 2 1\n");
  CHECK(same.scene.triangle_count() == 2);
  CHECK(same.scene.bounds() == ooc::Aabb{{2, 2, 2}, {2, 2, 2}});
  ooc::ObjScene flat = load_text(dir, "v 0 5 0\nv 1 5 0\nv 1 5 1\nv 0 5 1\nf 1 2 3 4\n");
  CHECK(flat.scene.triangle_count() == 2);
  CHECK(flat.scene.bounds().lo.y == 5.0f);
  CHECK(flat.scene.bounds().hi.y == 5.0f);
  ooc::ObjScene far = load_text(dir, "v 10000000 10000000 10000000\nv 10000001 10000000 10000000\nv 10000000 10000001 10000002\nf 1 2 3\n");
  CHECK(far.scene.positions()[8] == 10000002.0f);
}

TEST_CASE("obj: convex and concave polygons are triangulated into their own area") {
  check_polygon_tiling({{0, 0}, {1, 0}, {1, 1}, {0, 1}});                          // square
  check_polygon_tiling({{0, 0}, {2, 0}, {2, 2}, {1, 2}, {1, 1}, {0, 1}});          // L: fan from 0 fails
  check_polygon_tiling({{1, 1}, {0, 1}, {0, 0}, {2, 0}, {2, 2}, {1, 2}});          // L starting at the reflex corner
  check_polygon_tiling({{0, 0}, {4, 0}, {4, 3}, {3, 1}, {2, 3}, {1, 1}, {0, 3}});  // comb
  check_polygon_tiling({{0, 3}, {1, 1}, {2, 3}, {3, 1}, {4, 3}, {4, 0}, {0, 0}});  // same comb, clockwise
  // Arrow: the concave corner first.
  check_polygon_tiling({{2, 1}, {0, 2}, {4, 0}, {0, -2}});
}

TEST_CASE("obj: a 10,000-vertex convex polygon and a 2,000-vertex concave star") {
  // Ear clipping is quadratic in the reflex corners, so the concave star is smaller (the
  // suite also runs under sanitizers).
  std::vector<std::pair<double, double>> circle, star;
  for (int i = 0; i < 10000; ++i) {
    double a = 6.283185307179586 * i / 10000;
    circle.emplace_back(std::cos(a), std::sin(a));
  }
  for (int i = 0; i < 2000; ++i) {
    double a = 6.283185307179586 * i / 2000;
    double r = (i % 2 == 0) ? 1.0 : 0.6;
    star.emplace_back(r * std::cos(a), r * std::sin(a));
  }
  check_polygon_tiling(circle);
  check_polygon_tiling(star);
}

TEST_CASE("obj: 64-bit indices hold the same triangles") {
  TempDir dir;
  const std::string text = "v 0 0 0\nv 1 0 0\nv 0 1 0\nv 1 1 1\nf 1 2 3\nf 2 4 3 1\n";
  ooc::ObjOptions wide;
  wide.force_64bit_indices = true;
  ooc::ObjScene a = load_text(dir, text);
  ooc::ObjScene b = load_text(dir, text, wide);
  CHECK(a.scene.index_bytes() == 4);
  CHECK(b.scene.index_bytes() == 8);
  CHECK(ooc_test::triangle_corners(a.scene) == ooc_test::triangle_corners(b.scene));
  CHECK(a.scene.bounds() == b.scene.bounds());
}

#ifdef OOC_MODELS_DIR
TEST_CASE("obj: the real models load with their known triangle counts, bounds = kept triangles") {
  struct Model {
    const char* file;
    std::uint64_t triangles;
  };
  for (Model m : {Model{"stanford-bunny.obj", 69451}, Model{"teapot.obj", 6320}, Model{"spot.obj", 5856},
                  Model{"fandisk.obj", 12946}, Model{"cow.obj", 5804}, Model{"suzanne.obj", 968}}) {
    CAPTURE(m.file);
    ooc::ObjScene s = ooc::load_obj(std::string(OOC_MODELS_DIR) + "/" + m.file);
    CHECK(s.scene.triangle_count() == m.triangles);
    CHECK(s.counts.skipped_vertices == 0);
    CHECK(s.counts.skipped_faces == 0);
    CHECK(s.scene.bounds() == ooc_test::serial_bounds(s.scene));
  }
  // The bunny has 1113 unreferenced vertices: bounds count only what triangles use.
  ooc::ObjScene bunny = ooc::load_obj(std::string(OOC_SOURCE_DIR) + "/data/stanford-bunny.obj");
  CHECK(bunny.scene.vertex_count() == 35947);
}
#endif

TEST_CASE("obj: a face may name a vertex defined later in the file") {
  TempDir dir;
  ooc::ObjScene s = load_text(dir, "v 0 0 0\nv 1 0 0\nf 1 2 3\nf 1 2 3 4\nv 0 1 0\nv 1 1 0\n");
  CHECK(s.counts.skipped_faces == 0);
  CHECK(s.scene.triangle_count() == 3);
  CHECK(s.scene.index_of(ooc::SceneArray::indices, 8) == 3);
}
