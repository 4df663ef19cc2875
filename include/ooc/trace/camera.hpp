/// \file
/// The pinhole camera of the path tracer (§7): eye, target, up and vertical field of view;
/// a default that frames any scene's bounds; and the `EYE,TARGET,UP,FOV` text form of the
/// command line. Also the few vector operations the renderer needs (Vec3f is plain data).
#pragma once

#include <cerrno>
#include <cmath>
#include <cstdint>
#include <cstdlib>
#include <stdexcept>
#include <string>

#include "ooc/config.hpp"
#include "ooc/scene/aabb.hpp"
#include "ooc/trace/ray.hpp"

namespace ooc {

/// Vector operations on Vec3f for the renderer (a namespace of their own, so that other
/// trace headers may define theirs).
namespace render_math {
/// a + b.
OOC_HD inline Vec3f add(const Vec3f& a, const Vec3f& b) { return {a.x + b.x, a.y + b.y, a.z + b.z}; }
/// a - b.
OOC_HD inline Vec3f sub(const Vec3f& a, const Vec3f& b) { return {a.x - b.x, a.y - b.y, a.z - b.z}; }
/// s * a.
OOC_HD inline Vec3f scale(const Vec3f& a, float s) { return {s * a.x, s * a.y, s * a.z}; }
/// Component-wise product.
OOC_HD inline Vec3f mul(const Vec3f& a, const Vec3f& b) { return {a.x * b.x, a.y * b.y, a.z * b.z}; }
/// Dot product.
OOC_HD inline float dot(const Vec3f& a, const Vec3f& b) { return a.x * b.x + a.y * b.y + a.z * b.z; }
/// Cross product.
OOC_HD inline Vec3f cross(const Vec3f& a, const Vec3f& b) {
  return {a.y * b.z - a.z * b.y, a.z * b.x - a.x * b.z, a.x * b.y - a.y * b.x};
}
/// Euclidean length. When the squared length overflows (components beyond ~1e19) or
/// underflows toward subnormals, it is recomputed in double, where neither happens for
/// float components: a box at 1e30 still has a finite diagonal.
OOC_HD inline float length(const Vec3f& a) {
  const float d = dot(a, a);
  if (std::isfinite(d) && d >= 1e-30f) return std::sqrt(d);
  return float(std::sqrt(double(a.x) * a.x + double(a.y) * a.y + double(a.z) * a.z));
}
/// True when every component is finite.
OOC_HD inline bool is_finite(const Vec3f& a) { return std::isfinite(a.x) && std::isfinite(a.y) && std::isfinite(a.z); }
/// `a` scaled to unit length, or the zero vector when `a` is zero or not finite (callers
/// test for zero instead of dividing by it). Divided by its largest component first, so
/// that the squared length neither overflows (a triangle normal at 1e20) nor underflows
/// (one of subnormal size): every finite nonzero vector has a direction.
OOC_HD inline Vec3f normalize_or_zero(const Vec3f& a) {
  float m = std::fmax(std::fabs(a.x), std::fmax(std::fabs(a.y), std::fabs(a.z)));
  if (!(m > 0.0f) || !is_finite(a)) return {0.0f, 0.0f, 0.0f};
  Vec3f b = a;
  if (m < 1e-30f) {  // 1/m would overflow for subnormal m: scale up by 2^64 first (exact)
    b = scale(b, 18446744073709551616.0f);
    m *= 18446744073709551616.0f;
  }
  b = scale(b, 1.0f / m);
  return scale(b, 1.0f / length(b));  // length(b) is in [1, sqrt 3]
}
}  // namespace render_math

/// A pinhole camera: the eye looks at `target`, `up` gives the image's vertical, `fov_y`
/// is the vertical field of view in degrees (0 < fov_y < 180).
struct Camera {
  Vec3f eye{0.0f, 0.0f, 1.0f};     ///< Centre of projection.
  Vec3f target{0.0f, 0.0f, 0.0f};  ///< Point at the image centre.
  Vec3f up{0.0f, 1.0f, 0.0f};      ///< Up direction (need not be orthogonal to the view, never parallel).
  float fov_y = 40.0f;             ///< Vertical field of view, degrees.
};

/// A camera turned into the basis rays are made from: unit forward, and right/up vectors
/// scaled to half the image plane at distance 1. POD, passed to kernels by value.
struct CameraFrame {
  Vec3f eye;      ///< Ray origin.
  Vec3f forward;  ///< Unit view direction.
  Vec3f right;    ///< Half the image width at distance 1, to the right.
  Vec3f up;       ///< Half the image height at distance 1, upwards.

  /// The primary ray through image position (sx, sy) in [0, 1]^2, (0, 0) the top-left
  /// corner of the image, x to the right and y downwards (the rows of the written image).
  OOC_HD Ray ray(float sx, float sy) const {
    using namespace render_math;
    const float px = 2.0f * sx - 1.0f, py = 1.0f - 2.0f * sy;
    const Vec3f d = add(forward, add(scale(right, px), scale(up, py)));
    return Ray{eye, 0.0f, d, __builtin_huge_valf()};
  }
};

/// Checks `camera` (finite numbers, eye apart from target, up not parallel to the view,
/// 0 < fov < 180) and builds its frame for an image of width/height `aspect`; throws
/// std::invalid_argument naming what is wrong.
inline CameraFrame make_camera_frame(const Camera& camera, float aspect) {
  using namespace render_math;
  if (!is_finite(camera.eye) || !is_finite(camera.target) || !is_finite(camera.up) || !std::isfinite(camera.fov_y))
    throw std::invalid_argument("ooc: camera: every coordinate and the field of view must be finite numbers");
  if (!(camera.fov_y > 0.0f && camera.fov_y < 180.0f))
    throw std::invalid_argument("ooc: camera: field of view " + std::to_string(camera.fov_y) +
                                " is not between 0 and 180 degrees");
  if (!(aspect > 0.0f) || !std::isfinite(aspect))
    throw std::invalid_argument("ooc: camera: image aspect ratio must be positive");
  const Vec3f forward = normalize_or_zero(sub(camera.target, camera.eye));
  if (forward.x == 0.0f && forward.y == 0.0f && forward.z == 0.0f)
    throw std::invalid_argument("ooc: camera: eye and target are the same point");
  const Vec3f right_dir = normalize_or_zero(cross(forward, camera.up));
  // Parallel (or zero) up: the cross product is (nearly) zero relative to the inputs.
  if ((right_dir.x == 0.0f && right_dir.y == 0.0f && right_dir.z == 0.0f) ||
      length(cross(forward, normalize_or_zero(camera.up))) < 1e-6f)
    throw std::invalid_argument("ooc: camera: up direction is zero or parallel to the view direction");
  const Vec3f up_dir = cross(right_dir, forward);
  const float half_h = std::tan(0.5f * camera.fov_y * 3.14159265358979f / 180.0f);
  return CameraFrame{camera.eye, forward, scale(right_dir, half_h * aspect), scale(up_dir, half_h)};
}

/// The default camera for a scene with bounds `bounds`, for an image of width/height
/// `aspect`: it looks at the centre of the bounds from the diagonal direction (0.6, 0.45,
/// 0.8) (+y up, as OBJ files are), slightly above and to the right, from just far enough
/// that the bounding sphere of the box (radius: half its diagonal) fits inside both the
/// vertical and the horizontal field of view (40 degrees vertically), with 5% margin. So
/// every point of the bounds is in view. Empty or non-finite bounds frame the unit cube;
/// a single point is framed as a box of size 1 around it.
inline Camera frame_scene(const Aabb& bounds, float aspect, float fov_y = 40.0f) {
  using namespace render_math;
  Aabb box = bounds;
  if (box.is_empty() || !is_finite(box.lo) || !is_finite(box.hi)) box = Aabb{{0.0f, 0.0f, 0.0f}, {1.0f, 1.0f, 1.0f}};
  const Vec3f centre = box.center();
  // Half the diagonal, computed from halves so that it cannot overflow.
  const Vec3f half = {0.5f * box.hi.x - 0.5f * box.lo.x, 0.5f * box.hi.y - 0.5f * box.lo.y,
                      0.5f * box.hi.z - 0.5f * box.lo.z};
  float radius = length(half);
  // A flat or point-like scene still gets a view that is not infinitely close; relative to
  // the centre's magnitude so that a far-away tiny scene is not lost in rounding.
  const float magnitude = std::fmax(std::fabs(centre.x), std::fmax(std::fabs(centre.y), std::fabs(centre.z)));
  radius = std::fmax(radius, std::fmax(1e-6f * magnitude, radius > 0.0f ? 0.0f : 0.5f));
  const float a = aspect > 0.0f && std::isfinite(aspect) ? aspect : 1.0f;
  const float half_v = 0.5f * fov_y * 3.14159265358979f / 180.0f;
  const float half_x = std::atan(std::tan(half_v) * a);
  const float half_min = std::fmin(half_v, half_x);
  const float distance = 1.05f * radius / std::sin(half_min);
  const Vec3f dir = normalize_or_zero(Vec3f{0.6f, 0.45f, 0.8f});
  Camera c;
  c.eye = add(centre, scale(dir, distance));
  c.target = centre;
  c.up = {0.0f, 1.0f, 0.0f};
  c.fov_y = fov_y;
  return c;
}

/// Parses `EYE,TARGET,UP,FOV`: ten comma-separated numbers (eye x,y,z, target x,y,z, up
/// x,y,z, vertical fov in degrees), e.g. "0,1,5,0,0,0,0,1,0,45". Throws
/// std::invalid_argument with a message naming the text and what is wrong (count, a
/// non-number, or a camera `make_camera_frame` refuses).
inline Camera parse_camera(const std::string& text) {
  const std::string what = "ooc: --camera '" + text + "': ";
  float values[10];
  int count = 0;
  std::size_t at = 0;
  for (;;) {
    const std::size_t comma = text.find(',', at);
    const std::string item = text.substr(at, comma == std::string::npos ? std::string::npos : comma - at);
    if (count == 10) throw std::invalid_argument(what + "expected 10 comma-separated numbers (EYE,TARGET,UP,FOV), got more");
    const char* begin = item.c_str();
    char* end = nullptr;
    errno = 0;
    const float v = std::strtof(begin, &end);
    // The whole item (spaces around it allowed) must be one finite number.
    while (end != nullptr && (*end == ' ' || *end == '\t')) ++end;
    if (item.empty() || end == begin || *end != '\0' || errno == ERANGE || !std::isfinite(v))
      throw std::invalid_argument(what + "item " + std::to_string(count + 1) + " ('" + item +
                                  "') is not a finite number (expected EYE,TARGET,UP,FOV: 10 numbers)");
    values[count++] = v;
    if (comma == std::string::npos) break;
    at = comma + 1;
  }
  if (count != 10)
    throw std::invalid_argument(what + "expected 10 comma-separated numbers (EYE,TARGET,UP,FOV), got " +
                                std::to_string(count));
  Camera c;
  c.eye = {values[0], values[1], values[2]};
  c.target = {values[3], values[4], values[5]};
  c.up = {values[6], values[7], values[8]};
  c.fov_y = values[9];
  try {
    (void)make_camera_frame(c, 1.0f);
  } catch (const std::invalid_argument& e) {
    throw std::invalid_argument(what + std::string(e.what()).substr(std::string("ooc: camera: ").size()));
  }
  return c;
}

}  // namespace ooc
