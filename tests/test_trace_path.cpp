// The path tracer (§7) with Embree as its closest-hit tracer: radiance against closed forms
// (a diffuse floor under a sky linear in the up-component, under a sun, with Russian
// roulette), shadows against Embree's own occlusion, ray counts, bit-identical images for
// every device mode and wavefront size, no NaN on degenerate triangles or with the camera
// inside geometry; Philox against Random123's known answers and a chi-square; camera
// framing inside the frustum and the EYE,TARGET,UP,FOV parser; PNG and PFM read back.
#include <doctest/doctest.h>

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <cstring>
#include <fstream>
#include <stdexcept>
#include <string>
#include <vector>

#include <ooc/scene.hpp>
#include <ooc/trace/camera.hpp>
#include <ooc/trace/image.hpp>
#include <ooc/trace/image_io.hpp>
#include <ooc/trace/path_tracer.hpp>
#include <ooc/trace/random.hpp>

#include "backends.hpp"
#include "embree_tracer.hpp"
#include "scene_test_util.hpp"

// The PNG reader for the read-back test: a private copy in this translation unit only.
#define STB_IMAGE_STATIC
#define STB_IMAGE_IMPLEMENTATION
#define STBI_ONLY_PNG
#if defined(__GNUC__)
#pragma GCC diagnostic push
#pragma GCC diagnostic ignored "-Wunused-function"
#pragma GCC diagnostic ignored "-Wsign-compare"
#pragma GCC diagnostic ignored "-Wmissing-field-initializers"
#endif
#include <stb/stb_image.h>
#if defined(__GNUC__)
#pragma GCC diagnostic pop
#endif

namespace {

using ooc::Vec3f;

/// A scene of the given triangles (three corners each, no shared vertices).
ooc::Scene triangle_scene(const std::vector<Vec3f>& corners) {
  const std::uint64_t tris = corners.size() / 3;
  ooc::Scene s = ooc::Scene::allocate(ooc::SceneLayout::make(corners.size(), tris));
  float* p = s.mutable_positions();
  for (std::size_t i = 0; i < corners.size(); ++i) {
    p[3 * i] = corners[i].x;
    p[3 * i + 1] = corners[i].y;
    p[3 * i + 2] = corners[i].z;
  }
  for (std::uint64_t i = 0; i < 3 * tris; ++i) s.set_index(ooc::SceneArray::indices, i, i);
  s.set_bounds(s.compute_bounds());
  return s;
}

/// Two triangles of the square [x0, x1] x [z0, z1] at height y.
void add_quad_y(std::vector<Vec3f>& c, float x0, float x1, float z0, float z1, float y) {
  c.insert(c.end(), {Vec3f{x0, y, z0}, Vec3f{x1, y, z0}, Vec3f{x1, y, z1}});
  c.insert(c.end(), {Vec3f{x0, y, z0}, Vec3f{x1, y, z1}, Vec3f{x0, y, z1}});
}

/// The 12 triangles of the closed box [lo, hi].
void add_box(std::vector<Vec3f>& c, Vec3f lo, Vec3f hi) {
  const Vec3f v[8] = {{lo.x, lo.y, lo.z}, {hi.x, lo.y, lo.z}, {hi.x, hi.y, lo.z}, {lo.x, hi.y, lo.z},
                      {lo.x, lo.y, hi.z}, {hi.x, lo.y, hi.z}, {hi.x, hi.y, hi.z}, {lo.x, hi.y, hi.z}};
  const int f[12][3] = {{0, 1, 2}, {0, 2, 3}, {4, 6, 5}, {4, 7, 6}, {0, 4, 5}, {0, 5, 1},
                        {3, 2, 6}, {3, 6, 7}, {0, 3, 7}, {0, 7, 4}, {1, 5, 6}, {1, 6, 2}};
  for (const auto& t : f) c.insert(c.end(), {v[t[0]], v[t[1]], v[t[2]]});
}

/// A config with every light off, small image, the given bounces.
ooc::PathTracerConfig dark_config(std::uint32_t w, std::uint32_t h, std::uint32_t bounces) {
  ooc::PathTracerConfig c;
  c.width = w;
  c.height = h;
  c.bounces = bounces;
  c.sky.zenith = c.sky.horizon = c.sky.ground = Vec3f{0.0f, 0.0f, 0.0f};
  c.sun.irradiance = Vec3f{0.0f, 0.0f, 0.0f};
  c.camera_light.irradiance = 0.0f;
  return c;
}

/// A floor 2000 units wide at y = 0 and a camera looking down at it at 45 degrees: every
/// pixel sees the floor.
ooc::Scene floor_scene(float y = 0.0f) {
  std::vector<Vec3f> c;
  add_quad_y(c, -1000.0f, 1000.0f, -1000.0f, 1000.0f, y);
  return triangle_scene(c);
}
ooc::Camera floor_camera(float y = 0.0f) {
  ooc::Camera cam;
  cam.eye = {0.0f, y + 3.0f, 3.0f};
  cam.target = {0.0f, y, 0.0f};
  cam.fov_y = 40.0f;
  return cam;
}

/// Mean of each channel over the image.
Vec3f image_mean(const ooc::Image& img) {
  double s[3] = {0, 0, 0};
  for (std::size_t i = 0; i < img.rgb.size(); ++i) s[i % 3] += img.rgb[i];
  const double n = double(img.pixel_count());
  return {float(s[0] / n), float(s[1] / n), float(s[2] / n)};
}

/// Renders `spp` frames and returns the image.
template <class Device>
ooc::Image render(Device& device, const ooc_test::EmbreeTracer& tracer, const ooc::Camera& cam,
                  const ooc::PathTracerConfig& config) {
  ooc::PathTracer<Device> pt(device, cam, config);
  pt.render(tracer);
  return pt.image();
}

}  // namespace

TEST_CASE("philox4x32_10 gives Random123's known answers") {
  struct Kat {
    std::uint32_t ctr[4], key[2], out[4];
  };
  const Kat kats[3] = {
      {{0, 0, 0, 0}, {0, 0}, {0x6627e8d5u, 0xe169c58du, 0xbc57ac4cu, 0x9b00dbd8u}},
      {{0xffffffffu, 0xffffffffu, 0xffffffffu, 0xffffffffu},
       {0xffffffffu, 0xffffffffu},
       {0x408f276du, 0x41c83b0eu, 0xa20bc7c6u, 0x6d5451fdu}},
      {{0x243f6a88u, 0x85a308d3u, 0x13198a2eu, 0x03707344u},
       {0xa4093822u, 0x299f31d0u},
       {0xd16cfe09u, 0x94fdccebu, 0x5001e420u, 0x24126ea1u}},
  };
  for (const Kat& k : kats) {
    const ooc::Philox4x32 r = ooc::philox4x32_10(k.ctr, k.key);
    for (int i = 0; i < 4; ++i) CHECK(r.v[i] == k.out[i]);
  }
  CHECK(ooc::uniform_float(0u) == 0.0f);
  CHECK(ooc::uniform_float(0xFFFFFFFFu) < 1.0f);
  CHECK(ooc::uniform_float(0xFFFFFFFFu) == 1.0f - 1.0f / 16777216.0f);
}

TEST_CASE("random numbers are uniform, distinct per counter, and independent of call order") {
  // Chi-square over 64 bins for several streams: varying pixel, sample, bounce or dimension
  // with the others fixed. 63 degrees of freedom: P(chi2 > 110) < 2e-4.
  constexpr int bins = 64, n = 64000;
  for (int stream = 0; stream < 4; ++stream) {
    std::vector<int> count(bins, 0);
    for (int i = 0; i < n; ++i) {
      const std::uint32_t u = std::uint32_t(i);
      float x = 0.0f;
      if (stream == 0) x = ooc::random_uniform(u, 3, 1, 2, 99);
      if (stream == 1) x = ooc::random_uniform(17, u, 1, 2, 99);
      if (stream == 2) x = ooc::random_uniform(17, 3, u % 65536, u / 65536 + 4 * (u % 7), 99);
      if (stream == 3) x = ooc::random_uniform(17, 3, 1, u, 99);
      REQUIRE(x >= 0.0f);
      REQUIRE(x < 1.0f);
      count[int(x * bins)] += 1;
    }
    double chi2 = 0.0;
    const double expected = double(n) / bins;
    for (int c : count) chi2 += (c - expected) * (c - expected) / expected;
    INFO("stream " << stream << " chi2 " << chi2);
    CHECK(chi2 < 110.0);
  }
  // Neighbouring dimensions and pixels are uncorrelated (|r| < 4 / sqrt(n)).
  double sxy = 0, sx = 0, sy = 0, sxx = 0, syy = 0, pxy = 0, py = 0, pyy = 0;
  for (int i = 0; i < n; ++i) {
    const double x = ooc::random_uniform(std::uint64_t(i), 0, 1, 0, 5);
    const double y = ooc::random_uniform(std::uint64_t(i), 0, 1, 1, 5);
    const double z = ooc::random_uniform(std::uint64_t(i) + 1, 0, 1, 0, 5);
    sx += x, sy += y, sxy += x * y, sxx += x * x, syy += y * y;
    py += z, pxy += x * z, pyy += z * z;
  }
  auto corr = [](double a, double b, double ab, double aa, double bb) {
    const double cov = ab / n - (a / n) * (b / n);
    return cov / std::sqrt((aa / n - (a / n) * (a / n)) * (bb / n - (b / n) * (b / n)));
  };
  CHECK(std::fabs(corr(sx, sy, sxy, sxx, syy)) < 4.0 / std::sqrt(double(n)));
  CHECK(std::fabs(corr(sx, py, pxy, sxx, pyy)) < 4.0 / std::sqrt(double(n)));
  // The same counter gives the same value whatever was drawn before, and `random_group`
  // gives the dimensions `random_uniform` gives; another seed gives other values.
  std::vector<float> forward, backward;
  for (std::uint32_t d = 0; d < 40; ++d) forward.push_back(ooc::random_uniform(1234567890123ull, 7, 3, d, 42));
  for (std::uint32_t d = 40; d-- > 0;) backward.push_back(ooc::random_uniform(1234567890123ull, 7, 3, d, 42));
  std::reverse(backward.begin(), backward.end());
  CHECK(forward == backward);
  float g[4];
  ooc::random_group(1234567890123ull, 7, 3, 5, 42, g);
  for (int i = 0; i < 4; ++i) CHECK(g[i] == forward[20 + i]);
  int same = 0;
  for (std::uint32_t d = 0; d < 40; ++d) same += ooc::random_uniform(1234567890123ull, 7, 3, d, 43) == forward[d];
  CHECK(same <= 1);
  // The pixel's high word matters.
  CHECK(ooc::random_uniform(5, 0, 0, 0, 1) != ooc::random_uniform(5 + (1ull << 32), 0, 0, 0, 1));
}

TEST_CASE("normalize_or_zero gives a unit vector for every finite nonzero input, zero otherwise") {
  using ooc::render_math::normalize_or_zero;
  const Vec3f cases[] = {{1e30f, 0.0f, 1e30f}, {3e38f, -3e38f, 0.0f}, {1e-40f, 1e-40f, 0.0f},
                         {1e-45f, 0.0f, 0.0f}, {0.0f, -2.0f, 0.0f}, {1e-20f, 1e-20f, 1e-20f}};
  for (const Vec3f& v : cases) {
    const Vec3f n = normalize_or_zero(v);
    INFO(v.x << ", " << v.y << ", " << v.z);
    CHECK(std::fabs(ooc::render_math::length(n) - 1.0f) < 1e-6f);
    // Same direction: n is parallel to v (cross product zero relative to |n|).
    CHECK(ooc::render_math::length(ooc::render_math::cross(n, normalize_or_zero(v))) < 1e-6f);
    CHECK((v.x > 0) == (n.x > 0));
    CHECK((v.y < 0) == (n.y < 0));
  }
  for (const Vec3f& v : {Vec3f{0, 0, 0}, Vec3f{NAN, 1, 0}, Vec3f{INFINITY, 0, 0}, Vec3f{-0.0f, 0.0f, -0.0f}}) {
    const Vec3f n = normalize_or_zero(v);
    CHECK((n.x == 0.0f && n.y == 0.0f && n.z == 0.0f));
  }
}

TEST_CASE("offset_ray_origin moves along the normal by a fixed fraction of the magnitude, at any scale") {
  for (float scale : {1.0f, 1e7f, 1e-20f, 7.9e-31f /* 2^-100 */, 1e30f}) {
    const Vec3f p{0.3f * scale, -0.2f * scale, 0.1f * scale};
    const Vec3f n{0.0f, 0.6f, -0.8f};
    const Vec3f o = ooc::offset_ray_origin(p, n, scale);
    const float moved = ooc::render_math::length(ooc::render_math::sub(o, p));
    INFO("scale " << scale);
    CHECK(moved > 0.5f * 7.62939453125e-6f * scale);  // enough to clear the hit point's error
    CHECK(moved < 2.0f * 7.62939453125e-6f * scale);  // and small against the scene
    CHECK(o.x == p.x);                                  // along the normal only
    CHECK(o.y > p.y);
    CHECK(o.z < p.z);
  }
  const Vec3f zero = ooc::offset_ray_origin({0, 0, 0}, {0, 0, 1}, 0.0f);
  CHECK(zero.z > 0.0f);  // nonzero even at the origin
}

TEST_CASE("frame_scene puts the whole bounds inside the view, and not far beyond") {
  const ooc::Aabb boxes[] = {
      {{0, 0, 0}, {1, 1, 1}},       {{-3, 2, 5}, {10, 2.5f, 6}},   {{0, 0, 0}, {100, 0, 1}},
      {{1e6f, 1e6f, 1e6f}, {1e6f + 1, 1e6f + 2, 1e6f + 0.5f}}, {{-0.01f, -0.02f, 0}, {0.01f, 0.02f, 0.001f}},
      {{2, 2, 2}, {2, 2, 2}}};
  for (const ooc::Aabb& box : boxes) {
    for (float aspect : {1.0f, 4.0f / 3.0f, 0.5f, 2.5f}) {
      const ooc::Camera cam = ooc::frame_scene(box, aspect);
      const ooc::CameraFrame f = ooc::make_camera_frame(cam, aspect);
      using namespace ooc::render_math;
      double widest = 0.0;
      for (int k = 0; k < 8; ++k) {
        const Vec3f q{k & 1 ? box.hi.x : box.lo.x, k & 2 ? box.hi.y : box.lo.y, k & 4 ? box.hi.z : box.lo.z};
        const Vec3f v = sub(q, f.eye);
        const double z = dot(v, f.forward);
        REQUIRE(z > 0.0);
        const double x = dot(v, f.right) / (z * dot(f.right, f.right));
        const double y = dot(v, f.up) / (z * dot(f.up, f.up));
        INFO("aspect " << aspect << " corner " << k << " at " << x << ", " << y);
        CHECK(std::fabs(x) <= 1.0);
        CHECK(std::fabs(y) <= 1.0);
        widest = std::max(widest, std::max(std::fabs(x), std::fabs(y)));
      }
      // Framed, not lost in the distance: some corner reaches a quarter of the frame
      // (the bounding sphere fits with 5% margin, and a box fills part of its sphere).
      if (box.lo.x != box.hi.x) CHECK(widest > 0.25);
    }
  }
  // Empty bounds still give a valid camera.
  CHECK_NOTHROW(ooc::make_camera_frame(ooc::frame_scene(ooc::Aabb::empty(), 1.0f), 1.0f));
}

TEST_CASE("parse_camera reads EYE,TARGET,UP,FOV and refuses anything else with a clear message") {
  const ooc::Camera c = ooc::parse_camera("1,2,3, 4,5,6 ,0,0,1,45.5");
  CHECK(c.eye.x == 1.0f);
  CHECK(c.eye.z == 3.0f);
  CHECK(c.target.y == 5.0f);
  CHECK(c.up.z == 1.0f);
  CHECK(c.fov_y == 45.5f);
  auto message = [](const std::string& text) {
    try {
      ooc::parse_camera(text);
    } catch (const std::invalid_argument& e) {
      return std::string(e.what());
    }
    return std::string("no error");
  };
  CHECK(message("1,2,3,4,5,6,0,1,0").find("got 9") != std::string::npos);
  CHECK(message("1,2,3,4,5,6,0,1,0,45,1").find("got more") != std::string::npos);
  CHECK(message("1,2,x,4,5,6,0,1,0,45").find("item 3") != std::string::npos);
  CHECK(message("1,2,3,4,5,6,0,1,0,").find("item 10") != std::string::npos);
  CHECK(message("1,2,3,4,5,6,0,1,0,nan").find("item 10") != std::string::npos);
  CHECK(message("1,2,3,4,5,6,0,1,0,180").find("field of view") != std::string::npos);
  CHECK(message("1,2,3,4,5,6,0,1,0,0").find("field of view") != std::string::npos);
  CHECK(message("1,2,3,1,2,3,0,1,0,45").find("same point") != std::string::npos);
  CHECK(message("0,0,0,0,0,1,0,0,2,45").find("parallel") != std::string::npos);
  CHECK(message("0,0,0,0,0,1,0,0,0,45").find("parallel") != std::string::npos);
  CHECK(message("0,0,0,0,0,1,0,0,2,45").find("--camera '0,0,0,0,0,1,0,0,2,45'") != std::string::npos);
}

TEST_CASE("a diffuse floor under a sky linear in the up-component has radiance albedo (H + 2/3 (Z - H))") {
  ooc::Scene scene = floor_scene();
  ooc_test::EmbreeTracer tracer(scene);
  auto device = ooc_test::make_device();
  const Vec3f H{0.2f, 0.5f, 0.9f}, Z{1.0f, 0.6f, 0.1f};
  for (std::uint32_t rr_start : {2u, 0u}) {
    for (std::uint32_t bounces : {1u, 5u}) {
      ooc::PathTracerConfig config = dark_config(48, 32, bounces);
      config.spp = 8;
      config.rr_start = rr_start;
      config.albedo = {0.5f, 0.7f, 0.9f};
      config.sky.horizon = H;
      config.sky.zenith = Z;
      config.sky.ground = {5.0f, 5.0f, 5.0f};  // never seen: bounce rays leave upwards
      ooc::PathTracer<ooc::CpuSimtDevice> pt(device, floor_camera(), config);
      pt.render(tracer);
      const Vec3f mean = image_mean(pt.image());
      const double n = double(config.spp) * config.width * config.height;
      const float a[3] = {config.albedo.x, config.albedo.y, config.albedo.z};
      const float h[3] = {H.x, H.y, H.z}, z[3] = {Z.x, Z.y, Z.z}, m[3] = {mean.x, mean.y, mean.z};
      for (int c = 0; c < 3; ++c) {
        const double expected = a[c] * (h[c] + (2.0 / 3.0) * (z[c] - h[c]));
        // The sky value S has variance |Z - H|^2 / 18 under cosine sampling; roulette at
        // the first hit keeps a path with q = 0.9 (the largest albedo) and weighs it 1/q,
        // so a sample's variance is a^2 (E[S^2] / q - E[S]^2). Five standard errors.
        const double es = expected / a[c], var_s = (z[c] - h[c]) * (z[c] - h[c]) / 18.0;
        const double q = rr_start == 0 ? 0.9 : 1.0;
        const double sd = a[c] * std::sqrt((var_s + es * es) / q - es * es);
        INFO("rr_start " << rr_start << " bounces " << bounces << " channel " << c << " mean " << m[c]
                         << " expected " << expected);
        CHECK(std::fabs(m[c] - expected) < 5.0 * sd / std::sqrt(n) + 1e-5);
      }
      // Every path continues once unless roulette ends it; nothing is lit by NEE.
      const ooc::FrameStats& fs = pt.frame_stats().back();
      CHECK(fs.primary_rays == fs.paths);
      CHECK(fs.shadow_rays == 0);
      if (rr_start > 0) CHECK(fs.bounce_rays == fs.paths);
      if (rr_start == 0) CHECK(fs.bounce_rays < fs.paths);
      CHECK(fs.nonfinite_samples == 0);
    }
  }
}

TEST_CASE("a floor under the sun has radiance albedo E cos / pi in every pixel, also far from the origin") {
  for (float y : {0.0f, 1000.0f, -30000.0f}) {
    ooc::Scene scene = floor_scene(y);
    ooc_test::EmbreeTracer tracer(scene);
    auto device = ooc_test::make_device();
    ooc::PathTracerConfig config = dark_config(40, 30, 5);
    config.spp = 2;
    config.albedo = {0.6f, 0.7f, 0.8f};
    config.sun.direction = {0.3f, 1.0f, 0.2f};
    config.sun.irradiance = {1.0f, 2.0f, 3.0f};
    ooc::PathTracer<ooc::CpuSimtDevice> pt(device, floor_camera(y), config);
    pt.render(tracer);
    const ooc::Image img = pt.image();
    const float cos_sun = 1.0f / std::sqrt(0.09f + 1.0f + 0.04f);
    const float e[3] = {0.6f * 1.0f, 0.7f * 2.0f, 0.8f * 3.0f};
    int wrong = 0;
    for (std::uint32_t py = 0; py < img.height; ++py)
      for (std::uint32_t px = 0; px < img.width; ++px)
        for (std::uint32_t c = 0; c < 3; ++c) {
          const float expected = e[c] * cos_sun / 3.14159265f;
          wrong += std::fabs(img.at(px, py, c) - expected) > 1e-5f * expected;
        }
    INFO("floor at y = " << y);
    CHECK(wrong == 0);  // a self-shadowed hit point would be black
    const ooc::FrameStats& fs = pt.frame_stats().back();
    CHECK(fs.shadow_rays == fs.paths);
    CHECK(fs.bounce_rays == fs.paths);
  }
}

TEST_CASE("the camera light gives irradiance E at the target, falling with the squared distance and off-axis") {
  ooc::Scene scene = floor_scene();
  ooc_test::EmbreeTracer tracer(scene);
  auto device = ooc_test::make_device();
  // Odd sizes: a pixel is centred on the target. Direct light only (one event, sky black).
  ooc::PathTracerConfig config = dark_config(41, 31, 1);
  config.spp = 16;
  config.albedo = {0.5f, 0.6f, 0.7f};
  config.camera_light.irradiance = 2.0f;
  const ooc::Camera cam = floor_camera();
  ooc::PathTracer<ooc::CpuSimtDevice> pt(device, cam, config);
  pt.render(tracer);
  const ooc::Image img = pt.image();
  const ooc::CameraFrame f = ooc::make_camera_frame(cam, 41.0f / 31.0f);
  const float focus2 = 18.0f;  // |eye - target|^2 with the eye at (0, 3, 3)
  for (std::uint32_t py = 4; py < 31; py += 5)  // from row 4: nearer the top a footprint spans too much
    for (std::uint32_t px = 1; px < 41; px += 8) {
      // The floor point at the pixel centre: radiance a/pi * E * focus^2 / d^2 * cos at the
      // surface * cos at the light (its lobe around the view direction).
      const ooc::Ray r = f.ray((float(px) + 0.5f) / 41.0f, (float(py) + 0.5f) / 31.0f);
      const float t = -r.origin.y / r.direction.y;
      const Vec3f p{r.origin.x + t * r.direction.x, 0.0f, r.origin.z + t * r.direction.z};
      const Vec3f l = ooc::render_math::sub(cam.eye, p);
      const float d2 = ooc::render_math::dot(l, l);
      const float cos_emit = -ooc::render_math::dot(f.forward, l) / std::sqrt(d2);
      const float expected = 0.6f / 3.14159265f * 2.0f * focus2 / d2 * (l.y / std::sqrt(d2)) * cos_emit;
      // The pixel's footprint averages a smooth function: 2% covers its curvature.
      INFO("pixel " << px << ", " << py);
      CHECK(std::fabs(img.at(px, py, 1) - expected) < 0.02f * expected);
    }
  const ooc::FrameStats& fs = pt.frame_stats().back();
  CHECK(fs.shadow_rays == fs.paths);
}

TEST_CASE("with no bounces the camera sees the sky and black surfaces, and traces camera rays only") {
  ooc::Scene scene = floor_scene();
  ooc_test::EmbreeTracer tracer(scene);
  auto device = ooc_test::make_device();
  ooc::PathTracerConfig config = dark_config(32, 32, 0);
  config.spp = 1;
  config.sky.horizon = {0.5f, 0.5f, 0.5f};
  config.sky.zenith = {0.5f, 0.5f, 0.5f};
  config.sun.irradiance = {1.0f, 1.0f, 1.0f};
  config.camera_light.irradiance = 1.0f;
  ooc::Camera cam;  // level with the floor, 1 above it: the top half sees the sky
  cam.eye = {0.0f, 1.0f, 0.0f};
  cam.target = {0.0f, 1.0f, -10.0f};
  ooc::PathTracer<ooc::CpuSimtDevice> pt(device, cam, config);
  pt.render(tracer);
  const ooc::Image img = pt.image();
  CHECK(img.at(16, 2, 0) == 0.5f);
  CHECK(img.at(16, 29, 0) == 0.0f);
  const ooc::FrameStats& fs = pt.frame_stats().back();
  CHECK(fs.primary_rays == fs.paths);
  CHECK(fs.bounce_rays == 0);
  CHECK(fs.shadow_rays == 0);
}

TEST_CASE("sun shadows agree with Embree's occlusion of the pixel footprint") {
  std::vector<Vec3f> corners;
  add_quad_y(corners, -1000.0f, 1000.0f, -1000.0f, 1000.0f, 0.0f);
  add_quad_y(corners, -0.5f, 0.3f, -0.6f, 0.4f, 0.5f);  // the occluder
  ooc::Scene scene = triangle_scene(corners);
  ooc_test::EmbreeTracer tracer(scene);
  auto device = ooc_test::make_device();
  ooc::PathTracerConfig config = dark_config(64, 48, 2);
  config.spp = 1;
  config.albedo = {0.5f, 0.5f, 0.5f};
  const Vec3f sun = ooc::render_math::normalize_or_zero({0.3f, 1.0f, 0.2f});
  config.sun.direction = sun;
  config.sun.irradiance = {3.0f, 3.0f, 3.0f};
  const ooc::Camera cam = floor_camera();
  ooc::PathTracer<ooc::CpuSimtDevice> pt(device, cam, config);
  pt.render(tracer);
  const ooc::Image img = pt.image();
  const float lit = 0.5f * 3.0f * sun.y / 3.14159265f;
  const ooc::CameraFrame f = ooc::make_camera_frame(cam, 64.0f / 48.0f);
  int shadowed = 0, lit_checked = 0, lit_wrong = 0;
  for (std::uint32_t py = 0; py < img.height; ++py)
    for (std::uint32_t px = 0; px < img.width; ++px) {
      // The four corners of the pixel's footprint: on the floor, and in shadow or not.
      int on_floor = 0, in_shadow = 0;
      for (int k = 0; k < 4; ++k) {
        const ooc::Ray r = f.ray((float(px) + float(k & 1)) / 64.0f, (float(py) + float(k >> 1)) / 48.0f);
        const ooc::Hit h = tracer.trace_one(r);
        if (!h.hit() || h.triangle > 1) continue;
        on_floor += 1;
        const Vec3f p = ooc::render_math::add(r.origin, ooc::render_math::scale(r.direction, h.t));
        const ooc::Hit s = tracer.trace_one(ooc::Ray{{p.x, 1e-3f, p.z}, 0.0f, sun, 1e30f});
        in_shadow += s.hit();
      }
      if (on_floor < 4) continue;
      if (in_shadow == 4) {
        shadowed += 1;
        CHECK(img.at(px, py, 0) == 0.0f);
      } else if (in_shadow == 0) {
        lit_checked += 1;
        lit_wrong += std::fabs(img.at(px, py, 1) - lit) > 1e-5f * lit;
      }
    }
  CHECK(shadowed > 40);
  CHECK(lit_checked > 1000);
  CHECK(lit_wrong <= 4);  // at most the shadow's corners inside a lit-cornered footprint
}

TEST_CASE("images are bit-identical for every device mode and wavefront size") {
  ooc::LoadedScene loaded = ooc::load_scene(std::string(OOC_SOURCE_DIR) + "/data/stanford-bunny.obj");
  ooc_test::EmbreeTracer tracer(loaded.scene);
  ooc::PathTracerConfig config;
  config.width = 40;
  config.height = 30;
  config.spp = 2;
  const ooc::Camera cam = ooc::frame_scene(loaded.scene.bounds(), 40.0f / 30.0f);
  std::uint64_t reference = 0;
  bool first = true;
  for (const ooc::CpuSimtOptions& options : ooc_test::equivalent_device_options()) {
    for (std::uint32_t wavefront : {1u << 18, 333u}) {
      ooc::CpuSimtDevice device(options);
      config.wavefront_paths = wavefront;
      ooc::PathTracer<ooc::CpuSimtDevice> pt(device, cam, config);
      pt.render(tracer);
      const ooc::Image img = pt.image();
      CHECK(ooc::nonfinite_pixel_count(img) == 0);
      const std::uint64_t sum = ooc::image_checksum(img);
      if (first) {
        reference = sum;
        first = false;
        // The bunny is in view and lit: some pixels differ from the sky.
        const ooc::FrameStats& fs = pt.frame_stats().back();
        CHECK(fs.shadow_rays > 0);
        CHECK(fs.bounce_rays > 0);
      }
      INFO("threads " << options.threads << " shuffle " << options.shuffle << " wavefront " << wavefront);
      CHECK(sum == reference);
    }
  }
  // Another seed is another image.
  ooc::CpuSimtDevice device = ooc_test::make_device();
  config.seed += 1;
  ooc::PathTracer<ooc::CpuSimtDevice> pt(device, cam, config);
  pt.render(tracer);
  CHECK(ooc::image_checksum(pt.image()) != reference);
}

TEST_CASE("no NaN or infinity with degenerate triangles and the camera inside geometry") {
  std::vector<Vec3f> c;
  add_box(c, {-1, -1, -1}, {1, 1, 1});
  // Degenerate triangles: a point, collinear corners, a needle, one through the eye.
  c.insert(c.end(), {Vec3f{0.2f, 0.2f, 0.2f}, Vec3f{0.2f, 0.2f, 0.2f}, Vec3f{0.2f, 0.2f, 0.2f}});
  c.insert(c.end(), {Vec3f{-0.5f, 0, 0}, Vec3f{0, 0, 0}, Vec3f{0.5f, 0, 0}});
  c.insert(c.end(), {Vec3f{0, -0.5f, -0.3f}, Vec3f{0, 0.5f, -0.3f}, Vec3f{0, 0.5f, -0.3f + 1e-7f}});
  c.insert(c.end(), {Vec3f{0, 0, 0.5f}, Vec3f{0, 0, 0.5f}, Vec3f{1e-30f, 0, 0.5f}});
  // A triangle the eye sits on, and tiny ones with subnormal-sized normals.
  c.insert(c.end(), {Vec3f{0.1f, 0.1f, 0.5f}, Vec3f{-0.5f, 0.1f, 0.8f}, Vec3f{0.5f, 0.1f, 0.8f}});
  c.insert(c.end(), {Vec3f{0.3f, -0.3f, 0}, Vec3f{0.3f + 1e-20f, -0.3f, 0}, Vec3f{0.3f, -0.3f + 1e-20f, 0}});
  ooc::Scene scene = triangle_scene(c);
  ooc_test::EmbreeTracer tracer(scene);
  auto device = ooc_test::make_device();
  ooc::PathTracerConfig config;  // default lights: only the camera light reaches inside
  config.width = 32;
  config.height = 24;
  config.spp = 2;
  for (const ooc::Camera& cam : {ooc::Camera{{0.1f, 0.1f, 0.5f}, {0, 0, -1}, {0, 1, 0}, 60.0f},
                                 ooc::Camera{{0, 0, 0}, {0.3f, -0.3f, 0}, {0, 0, 1}, 90.0f},
                                 ooc::Camera{{1, 1, 1}, {0, 0, 0}, {0, 1, 0}, 40.0f},  // on a box corner
                                 ooc::Camera{{0.2f, 0.2f, 0.2f}, {0, 0, 0}, {0, 1, 0}, 40.0f}}) {
    ooc::PathTracer<ooc::CpuSimtDevice> pt(device, cam, config);
    pt.render(tracer);
    const ooc::Image img = pt.image();
    CHECK(ooc::nonfinite_pixel_count(img) == 0);
    for (const ooc::FrameStats& fs : pt.frame_stats()) CHECK(fs.nonfinite_samples == 0);
    // Lit without setup: the camera light shows the inside of the closed box (not from
    // the box's corner, where every primary ray starts on the walls).
    INFO("eye " << cam.eye.x << "," << cam.eye.y << "," << cam.eye.z);
    if (cam.eye.x != 1.0f) CHECK(image_mean(img).x > 1e-3f);
  }
  // Far from the origin, tiny triangles (many degenerate in float), framed by default.
  ooc::LoadedScene far = ooc::load_scene("builtin:far:triangles=500");
  ooc_test::EmbreeTracer far_tracer(far.scene);
  ooc::PathTracer<ooc::CpuSimtDevice> pt(device, ooc::frame_scene(far.scene.bounds(), 32.0f / 24.0f), config);
  pt.render(far_tracer);
  CHECK(ooc::nonfinite_pixel_count(pt.image()) == 0);
}

TEST_CASE("the path tracer refuses bad configurations and cameras") {
  auto device = ooc_test::make_device();
  ooc::PathTracerConfig config;
  config.width = 0;
  CHECK_THROWS_AS(ooc::PathTracer<ooc::CpuSimtDevice>(device, ooc::Camera{}, config), std::invalid_argument);
  config.width = 8;
  config.sky.up = {0, 0, 0};
  CHECK_THROWS_AS(ooc::PathTracer<ooc::CpuSimtDevice>(device, ooc::Camera{}, config), std::invalid_argument);
  config.sky.up = {0, 1, 0};
  ooc::Camera bad;
  bad.target = bad.eye;
  CHECK_THROWS_AS(ooc::PathTracer<ooc::CpuSimtDevice>(device, bad, config), std::invalid_argument);
  for (float q : {0.0f, 1.5f, NAN}) {
    ooc::PathTracerConfig c = config;
    c.rr_max_survival = q;
    CHECK_THROWS_AS(ooc::PathTracer<ooc::CpuSimtDevice>(device, ooc::Camera{}, c), std::invalid_argument);
  }
  ooc::PathTracerConfig c = config;
  c.camera_light.irradiance = -1.0f;
  CHECK_THROWS_AS(ooc::PathTracer<ooc::CpuSimtDevice>(device, ooc::Camera{}, c), std::invalid_argument);
  c = config;
  c.wavefront_paths = 0;
  CHECK_THROWS_AS(ooc::PathTracer<ooc::CpuSimtDevice>(device, ooc::Camera{}, c), std::invalid_argument);
  CHECK_NOTHROW(ooc::PathTracer<ooc::CpuSimtDevice>(device, ooc::Camera{}, config));
}

TEST_CASE("images are written as PNG and PFM and read back; checksums and non-finite counts") {
  ooc::Image img(5, 3);
  for (std::uint32_t y = 0; y < 3; ++y)
    for (std::uint32_t x = 0; x < 5; ++x)
      for (std::uint32_t c = 0; c < 3; ++c) img.at(x, y, c) = 0.1f * float(x) + 0.3f * float(y) - 0.05f * float(c);
  img.at(4, 2, 0) = 7.5f;  // above 1: clamped in PNG, kept in PFM
  ooc_test::TempDir dir;

  // PFM: parsed here independently of the writer.
  const std::string pfm = dir.file("out.pfm");
  ooc::write_image(pfm, img);
  const std::string bytes = ooc_test::read_file(pfm);
  const std::string header = "PF\n5 3\n-1\n";
  REQUIRE(bytes.size() == header.size() + 4 * 45);
  CHECK(bytes.compare(0, header.size(), header) == 0);
  for (std::uint32_t row = 0; row < 3; ++row)  // file rows bottom to top
    for (std::uint32_t i = 0; i < 15; ++i) {
      const unsigned char* q = reinterpret_cast<const unsigned char*>(bytes.data()) + header.size() + 4 * (row * 15 + i);
      const std::uint32_t bits = std::uint32_t(q[0]) | std::uint32_t(q[1]) << 8 | std::uint32_t(q[2]) << 16 |
                                 std::uint32_t(q[3]) << 24;
      float v;
      std::memcpy(&v, &bits, 4);
      CHECK(v == img.at(i / 3, 2 - row, i % 3));
    }

  // PNG: decoded by stb_image.
  const std::string png = dir.file("out.PNG");
  ooc::write_image(png, img);
  int w = 0, h = 0, comp = 0;
  unsigned char* data = stbi_load(png.c_str(), &w, &h, &comp, 3);
  REQUIRE(data != nullptr);
  CHECK(w == 5);
  CHECK(h == 3);
  for (std::size_t i = 0; i < 45; ++i) CHECK(data[i] == ooc::linear_to_srgb8(img.rgb[i]));
  stbi_image_free(data);
  CHECK(ooc::linear_to_srgb8(0.0f) == 0);
  CHECK(ooc::linear_to_srgb8(-1.0f) == 0);
  CHECK(ooc::linear_to_srgb8(1.0f) == 255);
  CHECK(ooc::linear_to_srgb8(7.5f) == 255);
  CHECK(ooc::linear_to_srgb8(0.5f) == 188);
  CHECK(ooc::linear_to_srgb8(0.001f) == 3);  // the linear segment: 12.92 * 0.001 * 255 = 3.29
  CHECK(ooc::linear_to_srgb8(std::nanf("")) == 0);

  // Extensions and failures.
  CHECK_THROWS_AS(ooc::write_image(dir.file("out.jpg"), img), std::invalid_argument);
  CHECK_THROWS_AS(ooc::write_image(dir.file("out"), img), std::invalid_argument);
  CHECK_THROWS_AS(ooc::write_image(dir.file("a.png/out"), img), std::invalid_argument);
  CHECK_THROWS_AS(ooc::write_image(dir.file("no/such/dir/out.png"), img), std::runtime_error);
  CHECK_THROWS_AS(ooc::write_image(dir.file("e.pfm"), ooc::Image()), std::invalid_argument);

  // Checksums: equal for equal bits, different for one changed bit or another size.
  ooc::Image copy = img;
  CHECK(ooc::image_checksum(copy) == ooc::image_checksum(img));
  copy.rgb[17] = ooc::bits_float(ooc::float_bits(copy.rgb[17]) ^ 1u);
  CHECK(ooc::image_checksum(copy) != ooc::image_checksum(img));
  ooc::Image flat(15, 1);
  std::copy(img.rgb.begin(), img.rgb.end(), flat.rgb.begin());  // same 45 values, another shape
  CHECK(ooc::image_checksum(flat) != ooc::image_checksum(img));
  CHECK(ooc::nonfinite_pixel_count(img) == 0);
  copy.at(1, 1, 2) = std::nanf("");
  copy.at(2, 1, 0) = INFINITY;
  copy.at(2, 1, 1) = -INFINITY;
  CHECK(ooc::nonfinite_pixel_count(copy) == 2);
}
