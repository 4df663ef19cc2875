// Diffuse bounce rays for the traversal benchmarks (bench_trace, study_tradeoffs): written
// once so that both time the same rays.
#pragma once

#include <cstddef>
#include <vector>

#include <ooc/trace/camera.hpp>
#include <ooc/trace/path_tracer.hpp>
#include <ooc/trace/random.hpp>
#include <ooc/trace/ray.hpp>

namespace ooc_bench {

/// Diffuse bounce rays from the primary hits: origin nudged `offset` off the surface along
/// the face-forward normal, cosine-distributed directions (the path tracer's sampling) from
/// counter-based random numbers.
inline std::vector<ooc::Ray> bounce_rays(const std::vector<ooc::Ray>& primary, const std::vector<ooc::Hit>& hits,
                                         float offset) {
  using namespace ooc::render_math;
  std::vector<ooc::Ray> out;
  for (std::size_t i = 0; i < primary.size(); ++i) {
    const ooc::Hit& h = hits[i];
    if (!h.hit()) continue;
    const ooc::Ray& r = primary[i];
    ooc::Vec3f n = normalize_or_zero(h.normal);
    if (dot(n, r.direction) > 0) n = scale(n, -1.0f);
    const ooc::Vec3f p = add(add(r.origin, scale(r.direction, h.t)), scale(n, offset));
    const ooc::Vec3f d = ooc::sample_cosine_hemisphere(n, ooc::random_uniform(i, 0, 1, 0, 7),
                                                       ooc::random_uniform(i, 0, 1, 1, 7));
    out.push_back(ooc::Ray{p, 0.0f, d, __builtin_huge_valf()});
  }
  return out;
}

}  // namespace ooc_bench
