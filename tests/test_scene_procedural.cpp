// Procedural scenes: the planned counts, bit-identical across runs and thread counts,
// bounds equal to the triangles' bounds, generation straight into a cache file, and spec
// errors that list what exists.
#include <doctest/doctest.h>

#include <omp.h>

#include <string>

#include "scene_test_util.hpp"

using ooc_test::TempDir;

namespace {

std::string spec_error(const std::string& spec) {
  try {
    ooc::load_scene(spec);
  } catch (const std::exception& e) {
    return e.what();
  }
  return "";
}

ooc::Scene generate_with_threads(const ooc::ProceduralPlan& plan, int threads) {
  int before = omp_get_max_threads();
  omp_set_num_threads(threads);
  ooc::Scene s = ooc::Scene::allocate(ooc::SceneLayout::make(plan.vertices, plan.triangles));
  ooc::generate_procedural(plan, s);
  omp_set_num_threads(before);
  return s;
}

}  // namespace

TEST_CASE("procedural: every built-in scene is deterministic and bounded by its triangles") {
  const char* specs[] = {"builtin:shelves:copies=3:shelves=2:seed=3", "builtin:soup:triangles=5000:seed=9",
                         "builtin:identical:triangles=777", "builtin:coplanar:triangles=3001",
                         "builtin:far:triangles=2000:offset=1e7:size=1e-3", "builtin:soup:triangles=1"};
  for (const char* spec : specs) {
    CAPTURE(spec);
    ooc::ProceduralPlan plan = ooc::plan_procedural(spec);
    ooc::Scene a = generate_with_threads(plan, 1);
    ooc::Scene b = generate_with_threads(plan, 2);
    ooc::Scene c = generate_with_threads(ooc::plan_procedural(spec), 3);
    CHECK(a.triangle_count() == plan.triangles);
    CHECK(a.vertex_count() == plan.vertices);
    CHECK(ooc_test::scene_bytes(a) == ooc_test::scene_bytes(b));
    CHECK(ooc_test::scene_bytes(a) == ooc_test::scene_bytes(c));
    CHECK(a.bounds() == ooc_test::serial_bounds(a));
    CHECK(a.first_bad_triangle() == ooc::no_index);
    std::size_t non_finite = 0;
    for (float f : ooc_test::triangle_corners(a)) non_finite += std::isfinite(f) ? 0 : 1;
    CHECK(non_finite == 0);
  }
}

TEST_CASE("procedural: the seed changes the scene, and each scene has its shape") {
  CHECK(ooc_test::scene_bytes(ooc::make_procedural_scene("builtin:soup:triangles=100:seed=1")) !=
        ooc_test::scene_bytes(ooc::make_procedural_scene("builtin:soup:triangles=100:seed=2")));
  ooc::Scene soup = ooc::make_procedural_scene("builtin:soup:triangles=20000");
  CHECK(soup.bounds().lo.x >= -0.01f);
  CHECK(soup.bounds().hi.x <= 1.01f);
  CHECK(soup.bounds().hi.x - soup.bounds().lo.x > 0.95f);
  ooc::Scene flat = ooc::make_procedural_scene("builtin:coplanar:triangles=100");
  CHECK(flat.bounds().lo.z == 0.0f);
  CHECK(flat.bounds().hi.z == 0.0f);
  ooc::Scene same = ooc::make_procedural_scene("builtin:identical:triangles=50");
  CHECK(same.bounds() == ooc::Aabb{{0, 0, 0}, {1, 1, 0}});
  ooc::Scene far = ooc::make_procedural_scene("builtin:far:triangles=100");
  CHECK(far.bounds().lo.x >= 1e7f);
  CHECK(far.bounds().hi.x <= 1e7f + 2.0f);
}

TEST_CASE("procedural: shelves copy the model without instancing, any model file") {
  ooc::ProceduralPlan plan = ooc::plan_procedural("builtin:shelves:copies=4:shelves=2");
  CHECK(plan.triangles == 12 + 24 + 4 * 69451);
  ooc::Scene s = ooc::make_procedural_scene("builtin:shelves:copies=4:shelves=2");
  // Copies differ (each turned and scaled by its own random values) and lie inside the room.
  const std::uint64_t v0 = 8 + 16, mv = 35947;
  CHECK(std::memcmp(s.positions() + 3 * v0, s.positions() + 3 * (v0 + mv), std::size_t(mv) * 12) != 0);
  ooc::TriangleView view = s.view();
  ooc::Aabb room = view.triangle_bounds(0);
  for (int t = 1; t < 12; ++t) room.grow(view.triangle_bounds(std::uint64_t(t)));
  CHECK(room == s.bounds());
  // The suggested camera is inside the room, in front of the shelves, looking at them.
  CHECK(room.contains(plan.eye));
  CHECK(plan.eye.z > plan.target.z);
  CHECK(plan.target.z == 1.0f);
#ifdef OOC_MODELS_DIR
  ooc::Scene cows = ooc::make_procedural_scene("builtin:shelves:copies=3:model=" + std::string(OOC_MODELS_DIR) + "/cow.obj");
  CHECK(cows.triangle_count() == 12 + 36 + 3 * 5804);
#endif
  // The default scene of ooc_trace is about a million triangles.
  CHECK(ooc::plan_procedural(ooc::default_scene_spec).triangles == 1041813);
}

TEST_CASE("procedural: generation straight into a cache file gives the same bytes") {
  TempDir dir;
  ooc::SceneLoadOptions options;
  options.write_cache = dir.file("shelves.oocscene");
  const std::string spec = "builtin:shelves:copies=3:seed=7";
  ooc::LoadedScene direct = ooc::load_scene(spec, options);
  CHECK(direct.kind == "builtin");
  CHECK(direct.scene.storage()->kind() == std::string("mapped-file"));
  ooc::Scene memory = ooc::make_procedural_scene(spec);
  CHECK(ooc_test::scene_bytes(direct.scene) == ooc_test::scene_bytes(memory));
  ooc::Scene reopened = ooc::open_scene_cache(options.write_cache);
  CHECK(ooc_test::scene_bytes(reopened) == ooc_test::scene_bytes(memory));
  CHECK(reopened.bounds() == memory.bounds());
}

TEST_CASE("procedural: bad names, keys and values give errors that list what exists") {
  std::string e = spec_error("builtin:nope");
  CHECK(e.find("unknown built-in scene 'nope'") != std::string::npos);
  CHECK(e.find("shelves, soup, identical, coplanar, far") != std::string::npos);
  e = spec_error("builtin:soup:colour=red");
  CHECK(e.find("no parameter 'colour'") != std::string::npos);
  CHECK(e.find("triangles seed size") != std::string::npos);
  CHECK(spec_error("builtin:soup:triangles=abc").find("triangles=abc is not a count") != std::string::npos);
  CHECK(spec_error("builtin:soup:triangles=0").find("at least 1") != std::string::npos);
  CHECK(spec_error("builtin:soup:size=-1").find("size must be positive") != std::string::npos);
  CHECK(spec_error("builtin:soup:size=nan").find("not a finite number") != std::string::npos);
  CHECK(spec_error("builtin:soup:triangles").find("not KEY=VALUE") != std::string::npos);
  CHECK(spec_error("builtin:").find("missing scene name") != std::string::npos);
  CHECK(spec_error("builtin:shelves:model=dragon").find("built-in models: bunny") != std::string::npos);
  CHECK(spec_error("scene.ply").find("neither an .obj file") != std::string::npos);
  CHECK(ooc::plan_procedural("builtin:soup:triangles=2k").triangles == 2000);
  CHECK(ooc::plan_procedural("builtin:soup:triangles=3M").triangles == 3000000);
  ooc::ProceduralOptions nowhere;
  nowhere.data_dir = "/nonexistent/folder";
  CHECK_THROWS_AS(ooc::plan_procedural("builtin:shelves", nowhere), std::runtime_error);
}

TEST_CASE("procedural: a 64-bit index layout holds the same triangles") {
  for (const char* spec : {"builtin:shelves:copies=2", "builtin:soup:triangles=500", "builtin:identical:triangles=9"}) {
    CAPTURE(spec);
    ooc::ProceduralPlan plan = ooc::plan_procedural(spec);
    ooc::Scene narrow = ooc::Scene::allocate(ooc::SceneLayout::make(plan.vertices, plan.triangles));
    ooc::Scene wide = ooc::Scene::allocate(ooc::SceneLayout::make(plan.vertices, plan.triangles, 0, 0, 0, true));
    ooc::generate_procedural(plan, narrow);
    ooc::generate_procedural(plan, wide);
    CHECK(wide.index_bytes() == 8);
    CHECK(ooc_test::triangle_corners(wide) == ooc_test::triangle_corners(narrow));
    CHECK(wide.bounds() == narrow.bounds());
  }
  // A layout that does not match the plan is refused.
  ooc::Scene wrong = ooc::Scene::allocate(ooc::SceneLayout::make(3, 2));
  CHECK_THROWS_AS(ooc::generate_procedural(ooc::plan_procedural("builtin:identical:triangles=3"), wrong),
                  std::invalid_argument);
}
