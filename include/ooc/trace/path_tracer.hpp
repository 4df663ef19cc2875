/// \file
/// The path tracer of §7: diffuse surfaces, at most `bounces` scattering events a path,
/// Russian roulette, a sky, a sun and a camera light, progressive frames of one sample per
/// pixel accumulated into a linear image. Written as a wavefront integrator over any
/// closest-hit tracer, so that the same integrator renders through ooc's out-of-core
/// traversal (§6) and through Embree (the benchmarks' baseline):
///
///     struct Tracer { void trace(const Ray* rays, Hit* hits, std::uint64_t n); };
///
/// One frame, for each wavefront of at most `wavefront_paths` pixels:
///   1. a generate kernel makes one jittered camera ray per pixel;
///   2. the tracer finds the closest hits of the wavefront's rays;
///   3. a shade kernel adds the sky to paths that escaped, and at each surface hit makes
///      a shadow ray to each light that would light it (next-event estimation) and a
///      cosine-distributed continuation, with Russian roulette; surviving paths and
///      shadow rays are compacted (block scans plus one host scan of block totals:
///      stable, so deterministic);
///   4. the tracer traces the shadow rays; a kernel adds the light of unoccluded ones;
///   5. back to 2 with the surviving paths, until none is left;
///   6. an accumulate kernel adds every pixel's sample to the double-precision sum.
///
/// Where the data lives: the path state, rays and hits are host arrays that the kernels
/// read and write directly (on a GPU back end: mapped, pinned host memory), because the
/// tracer's entry point takes host arrays and stages rays through the arena itself (the
/// out-of-core traversal owns the device memory budget; the integrator adds nothing to it).
///
/// Every random number is counter-based (`random.hpp`) on (pixel, sample, bounce,
/// dimension, seed), every path's work is done by one thread in a fixed order, and the
/// compaction is stable, so the image is bit-identical for any thread count, wavefront
/// size, device mode, and for any tracer that returns the same hits.
#pragma once

#include <chrono>
#include <cmath>
#include <cstdint>
#include <stdexcept>
#include <string>
#include <vector>

#include "ooc/config.hpp"
#include "ooc/device/block_scan.hpp"
#include "ooc/device/kernel.hpp"
#include "ooc/device/operators.hpp"
#include "ooc/scene/aabb.hpp"
#include "ooc/trace/camera.hpp"
#include "ooc/trace/image.hpp"
#include "ooc/trace/random.hpp"
#include "ooc/trace/ray.hpp"

namespace ooc {

/// The sky dome: radiance seen along a direction that leaves the scene. Above the horizon
/// it goes linearly in the up-component c = dot(direction, up) from `horizon` (c = 0) to
/// `zenith` (c = 1); below it is the flat `ground` colour. Linear in c so that the light a
/// diffuse floor receives has a closed form (horizon + 2/3 (zenith - horizon)), which the
/// tests use.
struct SkyConfig {
  Vec3f up{0.0f, 1.0f, 0.0f};            ///< Zenith direction (any length but zero); +y, as OBJ files are up.
  Vec3f zenith{0.25f, 0.42f, 0.75f};     ///< Radiance straight up (linear RGB).
  Vec3f horizon{0.62f, 0.66f, 0.74f};    ///< Radiance at the horizon.
  Vec3f ground{0.24f, 0.22f, 0.20f};     ///< Radiance of every direction below the horizon.
};

/// The sun: a directional light reached only by shadow rays (next-event estimation), not
/// visible to camera or bounce rays (a delta light cannot be hit).
struct SunConfig {
  Vec3f direction{0.45f, 0.80f, 0.40f};  ///< Towards the sun (any length but zero).
  Vec3f irradiance{1.3f, 1.2f, 1.0f};    ///< Irradiance on a surface facing the sun; zero turns the sun off.
};

/// A point light at the eye that shines forward, like a camera's flash, so that a camera
/// inside a closed scene (the paper's scenes are inside boxes, §7), where neither sky nor
/// sun reach, still sees a lit image without setup. Its intensity is set as the irradiance
/// it gives at the camera's target distance, so the default suits any scene scale.
/// Emission has a cosine lobe around the view direction (full along it, none behind the
/// eye): a camera backed against a wall does not light that wall, whose bright patch would
/// otherwise fill the image with the noise of its reflections. Irradiance falls with the
/// squared distance, clamped at `radius` (a fraction of the target distance) so that it
/// stays finite.
struct CameraLightConfig {
  float irradiance = 1.0f;   ///< Irradiance at the target distance, facing the light; 0 turns it off.
  float radius = 1e-3f;      ///< Distance (fraction of the target distance) within which the falloff stops.
};

/// What the path tracer renders and how (§7). Defaults: the paper's 5 bounces with Russian
/// roulette, 0.7 grey diffuse surfaces.
struct PathTracerConfig {
  std::uint32_t width = 640;         ///< Image width, pixels.
  std::uint32_t height = 480;        ///< Image height, pixels.
  std::uint32_t spp = 16;            ///< Samples per pixel = frames `render` runs (one sample per pixel a frame).
  std::uint32_t bounces = 5;         ///< Most scattering events on a path (§7: at most 5); 0 renders only what the camera sees of the sky.
  std::uint32_t rr_start = 2;        ///< Russian roulette from this scattering event on (0-based: 2 = third surface hit).
  float rr_max_survival = 0.95f;     ///< Cap of the survival probability (max throughput component), so every path ends.
  std::uint64_t seed = 0x5EED0F0Cull;  ///< Seed of every random number.
  Vec3f albedo{0.7f, 0.7f, 0.7f};    ///< Diffuse reflectance of every surface (two-sided).
  SkyConfig sky;                     ///< The sky dome.
  SunConfig sun;                     ///< The sun.
  CameraLightConfig camera_light;    ///< The light at the eye.
  std::uint32_t wavefront_paths = 1u << 18;  ///< Most paths in flight (bounds the host arrays; does not change the image).
};

/// Figures of one frame (one sample per pixel).
struct FrameStats {
  std::uint32_t frame = 0;             ///< Frame index (= the sample index of its random numbers).
  std::uint64_t paths = 0;             ///< Paths started (= pixels).
  std::uint64_t primary_rays = 0;      ///< Camera rays traced.
  std::uint64_t bounce_rays = 0;       ///< Continuation rays traced.
  std::uint64_t shadow_rays = 0;       ///< Shadow rays traced (at most one per light and surface hit).
  std::uint64_t nonfinite_samples = 0; ///< Samples dropped as NaN or infinite (the guards keep this 0).
  double trace_seconds = 0.0;          ///< Time inside the tracer.
  double seconds = 0.0;                ///< Time of the whole frame.
  /// Every ray traced.
  std::uint64_t rays() const { return primary_rays + bounce_rays + shadow_rays; }
};

/// The origin of a ray that leaves the surface point `p` on the side of the unit normal
/// `n`: `p` moved along `n` by 2^-17 (64 float ulps) of `magnitude`, a bound on the size of
/// the numbers `p` was computed from. The idea is Wächter and Binder's ("A Fast and Robust
/// Method for Avoiding Self-Intersection", Ray Tracing Gems, 2019, ch. 6): the rounding
/// error of a computed hit point grows with its coordinates, so the offset must too. They
/// derive the point from barycentrics and offset each coordinate by ulps of itself; here
/// the point is origin + t * direction (the Hit carries no position), whose error grows
/// with |origin| + |t * direction|, hence `magnitude`, and the offset is one vector along
/// the normal. The smallest normal float as a floor keeps the offset nonzero at the origin
/// without mattering for any scene scale (a scene 2^-100 units wide still gets 2^-17 of it).
OOC_HD inline Vec3f offset_ray_origin(const Vec3f& p, const Vec3f& n, float magnitude) {
  const float delta = 7.62939453125e-6f * magnitude + 1.17549435e-38f;  // 2^-17, and FLT_MIN
  return {p.x + delta * n.x, p.y + delta * n.y, p.z + delta * n.z};
}

/// Radiance of the sky along the unit direction `d` (see `SkyConfig`); `up` is unit.
OOC_HD inline Vec3f sky_radiance(const SkyConfig& sky, const Vec3f& up, const Vec3f& d) {
  using namespace render_math;
  const float c = dot(d, up);
  if (!(c >= 0.0f)) return sky.ground;
  const float k = c < 1.0f ? c : 1.0f;
  return add(sky.horizon, scale(sub(sky.zenith, sky.horizon), k));
}

/// A unit direction around the unit normal `n`, cosine-distributed (pdf cos / pi) from two
/// uniforms in [0, 1) (Malley's method: a uniform disc point lifted to the hemisphere), in
/// the branchless orthonormal basis of Duff et al. ("Building an Orthonormal Basis,
/// Revisited", JCGT 2017).
OOC_HD inline Vec3f sample_cosine_hemisphere(const Vec3f& n, float u0, float u1) {
  const float sign = std::copysign(1.0f, n.z);
  const float a = -1.0f / (sign + n.z);
  const float b = n.x * n.y * a;
  const Vec3f t{1.0f + sign * n.x * n.x * a, sign * b, -sign * n.x};
  const Vec3f s{b, sign + n.y * n.y * a, -n.y};
  const float r = std::sqrt(u0), phi = 6.28318530717958648f * u1;
  const float x = r * std::cos(phi), y = r * std::sin(phi), z = std::sqrt(1.0f - u0 > 0.0f ? 1.0f - u0 : 0.0f);
  return {x * t.x + y * s.x + z * n.x, x * t.y + y * s.y + z * n.y, x * t.z + y * s.z + z * n.z};
}

namespace detail {

/// Throughput and radiance of one path in flight.
struct PathState {
  Vec3f throughput;  ///< Product of the weights so far.
  Vec3f radiance;    ///< Light gathered so far.
};

/// Rank value of an item a compaction drops.
inline constexpr std::uint32_t dropped_rank = 0xFFFFFFFFu;

/// Threads per block of the path tracer's kernels.
inline constexpr std::uint32_t path_block_threads = 128;

/// Everything the shade kernel needs to know about lights and materials (POD).
struct ShadeParams {
  Vec3f albedo;
  SkyConfig sky;
  Vec3f sky_up;            // unit
  Vec3f sun_direction;     // unit
  Vec3f sun_irradiance;
  std::uint32_t sun_on;            // irradiance not zero
  Vec3f camera_light_position;
  Vec3f camera_light_forward;      // unit view direction: the emission lobe's axis
  float camera_light_intensity;    // irradiance * distance^2
  float camera_light_min_d2;       // squared clamp radius
  std::uint32_t bounces;
  std::uint32_t rr_start;
  float rr_max_survival;
  std::uint32_t sample;
  std::uint64_t seed;
  std::uint64_t first_pixel;       // pixel id of path 0 of this wavefront
};

/// Step 1: one jittered camera ray per pixel of the wavefront [first, first + n).
struct GenerateKernel {
  static constexpr std::uint32_t block_threads = path_block_threads;
  CameraFrame camera;
  std::uint32_t width, height, sample;
  std::uint64_t seed, first_pixel, n;
  Ray* rays;
  std::uint32_t* queue;
  PathState* paths;

  template <class Block>
  OOC_HD void operator()(Block& block, NoShared&) const {
    block.phase([&](std::uint32_t t) {
      const std::uint64_t i = block.global_thread(t);
      if (i >= n) return;
      const std::uint64_t pixel = first_pixel + i;
      const std::uint32_t x = std::uint32_t(pixel % width), y = std::uint32_t(pixel / width);
      float u[4];
      random_group(pixel, sample, 0, 0, seed, u);  // bounce 0: the camera's numbers
      rays[i] = camera.ray((float(x) + u[0]) / float(width), (float(y) + u[1]) / float(height));
      queue[i] = std::uint32_t(i);
      paths[i] = PathState{{1.0f, 1.0f, 1.0f}, {0.0f, 0.0f, 0.0f}};
    });
  }
};

/// Step 3: shades the hits of the `n` queued paths at scattering event `depth`, writes
/// each survivor's continuation ray (item i) and shadow rays (slot 2i: the sun, 2i + 1:
/// the camera light) to scratch arrays with their ranks in the block, and the block's
/// counts to `block_counts` (survivors at 2b, shadow rays at 2b + 1).
struct ShadeKernel {
  static constexpr std::uint32_t block_threads = path_block_threads;
  // One scan of both counts: survivors in the low 16 bits, shadow rays in the high 16
  // (a block has at most 128 survivors and 256 shadow rays, so neither part overflows).
  struct Shared {
    BlockScanStorage<std::uint32_t, path_block_threads> counts;
  };
  ShadeParams params;
  std::uint32_t depth;
  std::uint64_t n;
  const std::uint32_t* queue;
  const Ray* rays;
  const Hit* hits;
  PathState* paths;
  Ray* next_rays;             // scratch: continuation ray of item i
  Ray* shadow_rays;           // scratch: shadow rays of item i at 2i, 2i + 1
  Vec3f* shadow_light;        // scratch: light each shadow ray carries when unoccluded
  std::uint32_t* keep_rank;   // rank in block, or dropped_rank
  std::uint32_t* shadow_rank; // rank in block of each shadow slot, or dropped_rank
  std::uint32_t* block_counts;

  template <class Block>
  OOC_HD void operator()(Block& block, Shared& shared) const {
    using namespace render_math;
    block.phase([&](std::uint32_t t) {
      const std::uint64_t i = block.global_thread(t);
      std::uint32_t keep = 0, sun = 0, lamp = 0;
      if (i < n) shade(i, keep, sun, lamp);
      shared.counts.items[t] = keep | (sun + lamp) << 16;
      // The flags also go to global memory: the scans overwrite the shared copies.
      if (i < n) {
        keep_rank[i] = keep;
        shadow_rank[2 * i] = sun;
        shadow_rank[2 * i + 1] = lamp;
      }
    });
    const std::uint32_t total = block_exclusive_scan(block, shared.counts, Plus{}, 0u);
    block.phase([&](std::uint32_t t) {
      const std::uint64_t i = block.global_thread(t);
      if (i < n) {
        const std::uint32_t prefix = shared.counts.items[t];
        keep_rank[i] = keep_rank[i] != 0 ? prefix & 0xFFFFu : dropped_rank;
        const std::uint32_t first = prefix >> 16, sun = shadow_rank[2 * i];
        shadow_rank[2 * i] = sun != 0 ? first : dropped_rank;
        shadow_rank[2 * i + 1] = shadow_rank[2 * i + 1] != 0 ? first + sun : dropped_rank;
      }
      if (t == 0) {
        block_counts[2 * std::uint64_t(block.index())] = total & 0xFFFFu;
        block_counts[2 * std::uint64_t(block.index()) + 1] = total >> 16;
      }
    });
  }

  // One path's event: sky on escape, else light sampling and continuation.
  OOC_HD void shade(std::uint64_t i, std::uint32_t& keep, std::uint32_t& sun, std::uint32_t& lamp) const {
    using namespace render_math;
    const std::uint32_t path = queue[i];
    const Ray ray = rays[i];
    const Hit hit = hits[i];
    PathState state = paths[path];
    const Vec3f dir = normalize_or_zero(ray.direction);
    if (!hit.hit()) {
      if (dir.x != 0.0f || dir.y != 0.0f || dir.z != 0.0f)
        state.radiance = add(state.radiance, mul(state.throughput, sky_radiance(params.sky, params.sky_up, dir)));
      paths[path] = state;
      return;
    }
    if (depth >= params.bounces) return;  // surfaces emit nothing: the path ends here
    // Two-sided: the normal faces the side the ray came from. A degenerate triangle (zero
    // or non-finite normal) or a non-finite hit point ends the path rather than make NaNs.
    Vec3f normal = normalize_or_zero(hit.normal);
    if (normal.x == 0.0f && normal.y == 0.0f && normal.z == 0.0f) return;
    if (dot(normal, dir) > 0.0f) normal = scale(normal, -1.0f);
    const Vec3f td = scale(ray.direction, hit.t);
    const Vec3f p = add(ray.origin, td);
    if (!is_finite(p)) return;
    const float magnitude = std::fmax(std::fabs(ray.origin.x) + std::fabs(td.x),
                                      std::fmax(std::fabs(ray.origin.y) + std::fabs(td.y),
                                                std::fabs(ray.origin.z) + std::fabs(td.z)));
    const Vec3f origin = offset_ray_origin(p, normal, magnitude);
    const std::uint64_t pixel = params.first_pixel + path;
    float u[4];
    random_group(pixel, params.sample, depth + 1, 0, params.seed, u);
    const Vec3f weight = mul(state.throughput, params.albedo);  // BRDF albedo/pi times pi/cos pdf
    const float inv_pi = 0.318309886183790672f;

    // Next-event estimation: a shadow ray to each light that would light this point
    // (the sun and the camera light, each with its own ray: choosing one of them would
    // add noise wherever the chosen one is occluded, e.g. the sun inside a closed room).
    const float cos_sun = dot(normal, params.sun_direction);
    if (params.sun_on != 0 && cos_sun > 0.0f) {
      shadow_light[2 * i] = scale(mul(weight, params.sun_irradiance), cos_sun * inv_pi);
      shadow_rays[2 * i] = Ray{origin, 0.0f, params.sun_direction, __builtin_huge_valf()};
      sun = 1;
    }
    const Vec3f to_light = sub(params.camera_light_position, origin);
    const float d2 = dot(to_light, to_light);
    const float inv_d = d2 > 0.0f ? 1.0f / std::sqrt(d2) : 0.0f;
    const float cos_cam = dot(normal, to_light) * inv_d;              // at the surface
    const float cos_emit = -dot(params.camera_light_forward, to_light) * inv_d;  // at the light
    if (params.camera_light_intensity > 0.0f && cos_cam > 0.0f && cos_emit > 0.0f && std::isfinite(d2)) {
      const float e = params.camera_light_intensity * cos_emit / std::fmax(d2, params.camera_light_min_d2);
      const Vec3f light = scale(weight, e * cos_cam * inv_pi);
      if (is_finite(light)) {  // a zero clamp radius and a point at the eye would overflow
        shadow_light[2 * i + 1] = light;
        shadow_rays[2 * i + 1] = Ray{origin, 0.0f, to_light, 1.0f};  // the light at t = 1
        lamp = 1;
      }
    }

    // Continuation: cosine-distributed, so the weight is the albedo; Russian roulette from
    // event `rr_start` on, surviving with the largest throughput component (capped).
    Vec3f throughput = weight;
    if (depth >= params.rr_start) {
      const float q = std::fmin(params.rr_max_survival,
                                std::fmax(throughput.x, std::fmax(throughput.y, throughput.z)));
      if (!(u[2] < q)) {
        paths[path] = state;
        return;
      }
      throughput = scale(throughput, 1.0f / q);
    }
    const Vec3f next = sample_cosine_hemisphere(normal, u[0], u[1]);
    if (!is_finite(next) || !is_finite(throughput)) return;
    state.throughput = throughput;
    paths[path] = state;
    next_rays[i] = Ray{origin, 0.0f, next, __builtin_huge_valf()};
    keep = 1;
  }
};

/// Step 3, second half: moves kept items to out[offset of the block + rank].
struct CompactKernel {
  static constexpr std::uint32_t block_threads = path_block_threads;
  std::uint64_t n;
  const std::uint32_t* block_offsets;  // 2 per block: survivors, shadow rays
  const std::uint32_t* queue;
  const std::uint32_t* keep_rank;
  const std::uint32_t* shadow_rank;
  const Ray* next_rays_scratch;
  const Ray* shadow_rays_scratch;
  std::uint32_t* next_queue;
  Ray* next_rays;
  Ray* shadow_rays;

  template <class Block>
  OOC_HD void operator()(Block& block, NoShared&) const {
    block.phase([&](std::uint32_t t) {
      const std::uint64_t i = block.global_thread(t);
      if (i >= n) return;
      const std::uint64_t b = block.index();
      if (keep_rank[i] != dropped_rank) {
        const std::uint64_t at = std::uint64_t(block_offsets[2 * b]) + keep_rank[i];
        next_queue[at] = queue[i];
        next_rays[at] = next_rays_scratch[i];
      }
      for (std::uint64_t k = 2 * i; k < 2 * i + 2; ++k)
        if (shadow_rank[k] != dropped_rank)
          shadow_rays[std::uint64_t(block_offsets[2 * b + 1]) + shadow_rank[k]] = shadow_rays_scratch[k];
    });
  }
};

/// Step 4: adds to each shaded path the light of its unoccluded shadow rays, sun first.
/// One thread a path (the same blocks as the shade kernel's, so the same block offsets),
/// so no two threads touch one path and the order of the additions is fixed.
struct ShadowKernel {
  static constexpr std::uint32_t block_threads = path_block_threads;
  std::uint64_t n;
  const std::uint32_t* block_offsets;
  const std::uint32_t* queue;
  const std::uint32_t* shadow_rank;
  const Hit* hits;
  const Vec3f* shadow_light;
  PathState* paths;

  template <class Block>
  OOC_HD void operator()(Block& block, NoShared&) const {
    block.phase([&](std::uint32_t t) {
      const std::uint64_t i = block.global_thread(t);
      if (i >= n) return;
      const std::uint64_t first = block_offsets[2 * std::uint64_t(block.index()) + 1];
      for (std::uint64_t k = 2 * i; k < 2 * i + 2; ++k) {
        if (shadow_rank[k] == dropped_rank || hits[first + shadow_rank[k]].hit()) continue;
        PathState& s = paths[queue[i]];
        s.radiance = render_math::add(s.radiance, shadow_light[k]);
      }
    });
  }
};

/// Step 6: adds each pixel's sample to the sum; a non-finite sample is dropped and counted.
struct AccumulateKernel {
  static constexpr std::uint32_t block_threads = path_block_threads;
  std::uint64_t n, first_pixel;
  const PathState* paths;
  double* sum;
  std::uint64_t* nonfinite;

  template <class Block>
  OOC_HD void operator()(Block& block, NoShared&) const {
    block.phase([&](std::uint32_t t) {
      const std::uint64_t i = block.global_thread(t);
      if (i >= n) return;
      const Vec3f l = paths[i].radiance;
      if (!render_math::is_finite(l)) {
        block.atomic_add(nonfinite, std::uint64_t(1));
        return;
      }
      double* px = sum + 3 * (first_pixel + i);
      px[0] += double(l.x);
      px[1] += double(l.y);
      px[2] += double(l.z);
    });
  }
};

}  // namespace detail

/// The progressive path tracer on the device `Device` (kernels run through
/// `device.launch`). Holds the accumulation buffer and the wavefront's host arrays.
template <class Device>
class PathTracer {
 public:
  /// A renderer of `camera`'s view with `config`; throws std::invalid_argument on a bad
  /// camera or config (zero size, more than 2^32 - 1 pixels, zero sky up or sun direction).
  PathTracer(Device& device, const Camera& camera, const PathTracerConfig& config)
      : device_(&device), config_(config) {
    if (config_.width == 0 || config_.height == 0)
      throw std::invalid_argument("ooc: path tracer: image size must be at least 1x1");
    if (std::uint64_t(config_.width) * config_.height > 0xFFFFFFFFull)
      throw std::invalid_argument("ooc: path tracer: more than 2^32 - 1 pixels");
    if (config_.wavefront_paths == 0) throw std::invalid_argument("ooc: path tracer: wavefront_paths must be at least 1");
    if (!(config_.rr_max_survival > 0.0f && config_.rr_max_survival <= 1.0f))
      throw std::invalid_argument("ooc: path tracer: rr_max_survival must be in (0, 1]");
    if (!(config_.camera_light.radius >= 0.0f) || !std::isfinite(config_.camera_light.irradiance) ||
        !(config_.camera_light.irradiance >= 0.0f))
      throw std::invalid_argument("ooc: path tracer: the camera light needs a finite irradiance >= 0 and radius >= 0");
    frame_ = make_camera_frame(camera, float(config_.width) / float(config_.height));
    using namespace render_math;
    const Vec3f up = normalize_or_zero(config_.sky.up);
    const Vec3f sun = normalize_or_zero(config_.sun.direction);
    if (length(up) == 0.0f) throw std::invalid_argument("ooc: path tracer: the sky's up direction is zero");
    const bool sun_on = config_.sun.irradiance.x != 0.0f || config_.sun.irradiance.y != 0.0f ||
                        config_.sun.irradiance.z != 0.0f;
    if (sun_on && length(sun) == 0.0f) throw std::invalid_argument("ooc: path tracer: the sun's direction is zero");
    const float focus = length(sub(camera.target, camera.eye));
    params_.albedo = config_.albedo;
    params_.sky = config_.sky;
    params_.sky_up = up;
    params_.sun_direction = sun;
    params_.sun_irradiance = sun_on ? config_.sun.irradiance : Vec3f{0.0f, 0.0f, 0.0f};
    params_.sun_on = sun_on ? 1u : 0u;
    params_.camera_light_position = camera.eye;
    params_.camera_light_forward = frame_.forward;
    params_.camera_light_intensity = config_.camera_light.irradiance * focus * focus;
    params_.camera_light_min_d2 = (config_.camera_light.radius * focus) * (config_.camera_light.radius * focus);
    params_.bounces = config_.bounces;
    params_.rr_start = config_.rr_start;
    params_.rr_max_survival = config_.rr_max_survival;
    params_.seed = config_.seed;
    sum_.assign(3 * pixels(), 0.0);
    const std::uint64_t w = wavefront();
    const std::uint64_t blocks = blocks_for(w, detail::path_block_threads);
    queue_.resize(w);
    next_queue_.resize(w);
    rays_.resize(w);
    scratch_rays_.resize(w);
    shadow_rays_.resize(2 * w);
    scratch_shadow_rays_.resize(2 * w);
    hits_.resize(2 * w);
    shadow_light_.resize(2 * w);
    keep_rank_.resize(w);
    shadow_rank_.resize(2 * w);
    paths_.resize(w);
    block_counts_.resize(2 * blocks);
    block_offsets_.resize(2 * blocks);
  }

  /// The configuration.
  const PathTracerConfig& config() const { return config_; }
  /// Pixels of the image.
  std::uint64_t pixels() const { return std::uint64_t(config_.width) * config_.height; }
  /// Frames accumulated so far.
  std::uint32_t frames() const { return frames_; }
  /// Figures of every frame so far.
  const std::vector<FrameStats>& frame_stats() const { return stats_; }

  /// Renders one more sample per pixel through `tracer` and adds it to the accumulation.
  template <class Tracer>
  FrameStats render_frame(Tracer& tracer) {
    using clock = std::chrono::steady_clock;
    const auto frame_start = clock::now();
    FrameStats fs;
    fs.frame = frames_;
    fs.paths = pixels();
    params_.sample = frames_;
    std::uint64_t nonfinite = 0;
    auto trace = [&](const Ray* rays, Hit* hits, std::uint64_t n) {
      const auto start = clock::now();
      tracer.trace(rays, hits, n);
      fs.trace_seconds += std::chrono::duration<double>(clock::now() - start).count();
    };
    for (std::uint64_t first = 0; first < pixels(); first += wavefront()) {
      const std::uint64_t n0 = pixels() - first < wavefront() ? pixels() - first : wavefront();
      params_.first_pixel = first;
      // 1. Camera rays.
      device_->launch("path.generate", blocks_for(n0, detail::path_block_threads),
                      detail::GenerateKernel{frame_, config_.width, config_.height, frames_, config_.seed, first, n0,
                                             rays_.data(), queue_.data(), paths_.data()});
      std::uint64_t n = n0;
      for (std::uint32_t depth = 0; n > 0; ++depth) {
        // 2. Closest hits.
        trace(rays_.data(), hits_.data(), n);
        (depth == 0 ? fs.primary_rays : fs.bounce_rays) += n;
        // 3. Shade, then compact survivors and shadow rays in order.
        const std::uint64_t blocks = blocks_for(n, detail::path_block_threads);
        device_->launch("path.shade", blocks,
                        detail::ShadeKernel{params_, depth, n, queue_.data(), rays_.data(), hits_.data(),
                                            paths_.data(), scratch_rays_.data(), scratch_shadow_rays_.data(),
                                            shadow_light_.data(), keep_rank_.data(), shadow_rank_.data(),
                                            block_counts_.data()});
        std::uint64_t kept = 0, shadowed = 0;
        for (std::uint64_t b = 0; b < blocks; ++b) {
          block_offsets_[2 * b] = std::uint32_t(kept);
          block_offsets_[2 * b + 1] = std::uint32_t(shadowed);
          kept += block_counts_[2 * b];
          shadowed += block_counts_[2 * b + 1];
        }
        device_->launch("path.compact", blocks,
                        detail::CompactKernel{n, block_offsets_.data(), queue_.data(), keep_rank_.data(),
                                              shadow_rank_.data(), scratch_rays_.data(), scratch_shadow_rays_.data(),
                                              next_queue_.data(), rays_.data(), shadow_rays_.data()});
        // 4. Shadow rays; the hits array is free again once shading has read it.
        if (shadowed > 0) {
          trace(shadow_rays_.data(), hits_.data(), shadowed);
          fs.shadow_rays += shadowed;
          device_->launch("path.shadow", blocks,
                          detail::ShadowKernel{n, block_offsets_.data(), queue_.data(), shadow_rank_.data(),
                                               hits_.data(), shadow_light_.data(), paths_.data()});
        }
        // 5. The survivors are the next queue.
        queue_.swap(next_queue_);
        n = kept;
      }
      // 6. Accumulate.
      device_->launch("path.accumulate", blocks_for(n0, detail::path_block_threads),
                      detail::AccumulateKernel{n0, first, paths_.data(), sum_.data(), &nonfinite});
    }
    fs.nonfinite_samples = nonfinite;
    frames_ += 1;
    fs.seconds = std::chrono::duration<double>(clock::now() - frame_start).count();
    stats_.push_back(fs);
    return fs;
  }

  /// Renders `config().spp` frames (more samples on top of those already accumulated).
  template <class Tracer>
  void render(Tracer& tracer) {
    for (std::uint32_t s = 0; s < config_.spp; ++s) render_frame(tracer);
  }

  /// The image so far: the mean of the accumulated samples (black before the first frame).
  Image image() const {
    Image out(config_.width, config_.height);
    const double inv = frames_ > 0 ? 1.0 / double(frames_) : 0.0;
    for (std::size_t i = 0; i < sum_.size(); ++i) out.rgb[i] = float(sum_[i] * inv);
    return out;
  }

  /// Forgets every accumulated frame (e.g. after the camera moved in a viewer).
  void reset() {
    sum_.assign(sum_.size(), 0.0);
    frames_ = 0;
    stats_.clear();
  }

 private:
  std::uint64_t wavefront() const { return pixels() < config_.wavefront_paths ? pixels() : config_.wavefront_paths; }

  Device* device_;
  PathTracerConfig config_;
  CameraFrame frame_{};
  detail::ShadeParams params_{};
  std::uint32_t frames_ = 0;
  std::vector<double> sum_;
  std::vector<FrameStats> stats_;
  std::vector<std::uint32_t> queue_, next_queue_;
  std::vector<Ray> rays_, scratch_rays_, shadow_rays_, scratch_shadow_rays_;
  std::vector<Hit> hits_;
  std::vector<Vec3f> shadow_light_;
  std::vector<std::uint32_t> keep_rank_, shadow_rank_;
  std::vector<detail::PathState> paths_;
  std::vector<std::uint32_t> block_counts_, block_offsets_;
};

}  // namespace ooc
