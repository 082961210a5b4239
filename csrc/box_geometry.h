// Exact overlap of rotated BEV rectangles, shared by the CPU and CUDA kernels.
//
// A box is (x, y, l, w, yaw): centre, length along the heading, width across it, heading
// counter-clockwise from +x in radians. The intersection of two boxes is computed in the frame of
// the second box (its centre at the origin, its axes as x / y), where it is the axis-aligned
// rectangle [-hl, hl] x [-hw, hw]: the first box's corners are clipped by its four sides
// (Sutherland-Hodgman) and the area of the clipped polygon is taken with the shoelace formula.
// Working relative to a box centre keeps full precision for large coordinates, and clipping
// against axis-aligned sides sets the clipped coordinate exactly, which keeps nearly parallel and
// coincident edges well conditioned (the area error stays proportional to the rounding error of
// the distances, never to the box size).
//
// The geometry is scale-invariant: when a half side of the pair lies outside [2^-32, 2^32]
// (fp32; [2^-256, 2^256] in fp64), where products of two lengths could overflow or lose precision
// as subnormals, the pair is first moved to b's centre and every length divided by 2^k, k the
// mean of the binary exponents of the pair's smallest and largest half sides. Dividing by a power
// of two is exact, and every later step is homogeneous in the lengths, so inside that window the
// result is bit for bit the one computed without it.
//
// Every backend compiles this header without floating-point contraction (-ffp-contract=off,
// nvcc --fmad=false; see setup.py and CMakeLists.txt), so each product and sum rounds as written
// on the CPU and on CUDA alike; tests/box_reference.py's overlap_as_kernels mirrors it.
#pragma once

// The geometry functions: inline on the host, force-inlined on the device.
#if defined(__CUDACC__)
#define PS_BOX_INLINE __host__ __device__ __forceinline__
#else
#define PS_BOX_INLINE inline
#endif

#include <math.h>

namespace polarstream {
namespace geometry {

template <typename T>
struct Box {
  T x, y, hl, hw, yaw;  // centre, half length, half width, yaw
};

PS_BOX_INLINE float cos_of(float v) { return cosf(v); }
PS_BOX_INLINE double cos_of(double v) { return cos(v); }
PS_BOX_INLINE float sin_of(float v) { return sinf(v); }
PS_BOX_INLINE double sin_of(double v) { return sin(v); }
PS_BOX_INLINE float sqrt_of(float v) { return sqrtf(v); }
PS_BOX_INLINE double sqrt_of(double v) { return sqrt(v); }
PS_BOX_INLINE float ldexp_of(float v, int e) { return ldexpf(v, e); }
PS_BOX_INLINE double ldexp_of(double v, int e) { return ldexp(v, e); }
PS_BOX_INLINE int exponent_of(float v) {
  int e;
  frexpf(v, &e);
  return e;
}
PS_BOX_INLINE int exponent_of(double v) {
  int e;
  frexp(v, &e);
  return e;
}
// Half sides in [1 / scale_window, scale_window] are used as they are (see rescale).
PS_BOX_INLINE float scale_window(float) { return 0x1p32f; }
PS_BOX_INLINE double scale_window(double) { return 0x1p256; }

// v - v is 0 for finite v and NaN for +-inf and NaN (valid without fast-math, which we never use).
template <typename T>
PS_BOX_INLINE bool is_finite(T v) {
  return v - v == T(0);
}

// A box takes part in overlaps only when every field is finite and both sizes are positive.
template <typename T>
PS_BOX_INLINE bool is_valid(const Box<T>& b) {
  return is_finite(b.x) && is_finite(b.y) && is_finite(b.yaw) && is_finite(b.hl) &&
         is_finite(b.hw) && b.hl > T(0) && b.hw > T(0);
}

// Capacity of the clipping buffers. In exact arithmetic a rectangle clipped by 4 half-planes has
// at most 8 vertices; rounding near coincident edges can add a few duplicates, and vertices
// beyond the capacity are dropped (they can only arise from such sub-ulp slivers).
constexpr int kMaxVertices = 16;

// Clips the convex polygon (ix, iy, n) by the half-plane sign * coord[axis] <= bound, writing the
// result to (ox, oy) and returning its vertex count. Points on the boundary are inside.
template <typename T>
PS_BOX_INLINE int clip_half_plane(const T* ix, const T* iy, int n, T* ox, T* oy, int axis, T sign,
                                   T bound) {
  int m = 0;
  if (n == 0) return 0;
  T px = ix[n - 1], py = iy[n - 1];
  T pd = sign * (axis == 0 ? px : py) - bound;
  for (int k = 0; k < n; ++k) {
    const T cx = ix[k], cy = iy[k];
    const T cd = sign * (axis == 0 ? cx : cy) - bound;
    const bool c_in = cd <= T(0), p_in = pd <= T(0);
    if (c_in != p_in && m < kMaxVertices) {
      // pd and cd have opposite signs (one strictly positive), so pd - cd != 0 and t is in [0, 1].
      const T t = pd / (pd - cd);
      const T on = sign * bound;  // the clipped coordinate, set exactly
      if (axis == 0) {
        ox[m] = on;
        oy[m] = py + t * (cy - py);
      } else {
        ox[m] = px + t * (cx - px);
        oy[m] = on;
      }
      ++m;
    }
    if (c_in && m < kMaxVertices) {
      ox[m] = cx;
      oy[m] = cy;
      ++m;
    }
    px = cx;
    py = cy;
    pd = cd;
  }
  return m;
}

// Area of the intersection of two valid boxes (0 when they are disjoint).
template <typename T>
PS_BOX_INLINE T intersection_area(const Box<T>& a, const Box<T>& b) {
  const T dx = a.x - b.x, dy = a.y - b.y;
  // Circumscribed circles apart: disjoint, no clipping needed.
  const T reach = sqrt_of(a.hl * a.hl + a.hw * a.hw) + sqrt_of(b.hl * b.hl + b.hw * b.hw);
  if (dx * dx + dy * dy > reach * reach) return T(0);
  // a's centre and axes in b's frame.
  const T cb = cos_of(b.yaw), sb = sin_of(b.yaw);
  const T cx = cb * dx + sb * dy, cy = cb * dy - sb * dx;
  const T rel = a.yaw - b.yaw;
  const T c = cos_of(rel), s = sin_of(rel);
  const T ux = c * a.hl, uy = s * a.hl;   // half length vector
  const T vx = -s * a.hw, vy = c * a.hw;  // half width vector
  T px[kMaxVertices], py[kMaxVertices], qx[kMaxVertices], qy[kMaxVertices];
  // Counter-clockwise corners of a.
  px[0] = cx + ux - vx; py[0] = cy + uy - vy;
  px[1] = cx + ux + vx; py[1] = cy + uy + vy;
  px[2] = cx - ux + vx; py[2] = cy - uy + vy;
  px[3] = cx - ux - vx; py[3] = cy - uy - vy;
  int n = clip_half_plane(px, py, 4, qx, qy, 0, T(1), b.hl);
  n = clip_half_plane(qx, qy, n, px, py, 0, T(-1), b.hl);
  n = clip_half_plane(px, py, n, qx, qy, 1, T(1), b.hw);
  n = clip_half_plane(qx, qy, n, px, py, 1, T(-1), b.hw);
  T twice = T(0);
  for (int k = 0; k < n; ++k) {
    const int j = k + 1 == n ? 0 : k + 1;
    twice += px[k] * py[j] - px[j] * py[k];
  }
  return twice > T(0) ? T(0.5) * twice : T(0);
}

// Rescales a valid pair whose half sides leave the window [1 / w, w]: b's centre becomes the
// origin and every length (a's offset from b, all half sides) is divided by 2^k, k the mean of the
// binary exponents of the smallest and largest half side. Overlaps are ratios of areas, so they
// are unchanged; inside the window nothing is done (and dividing would not change a bit).
template <typename T>
PS_BOX_INLINE void rescale(Box<T>& a, Box<T>& b) {
  const T lo_a = a.hl < a.hw ? a.hl : a.hw, hi_a = a.hl < a.hw ? a.hw : a.hl;
  const T lo_b = b.hl < b.hw ? b.hl : b.hw, hi_b = b.hl < b.hw ? b.hw : b.hl;
  const T lo = lo_a < lo_b ? lo_a : lo_b, hi = hi_a < hi_b ? hi_b : hi_a;
  const T window = scale_window(T(0));
  if (lo >= T(1) / window && hi <= window) return;
  const int k = (exponent_of(lo) + exponent_of(hi)) / 2;
  a.x = ldexp_of(a.x - b.x, -k);
  a.y = ldexp_of(a.y - b.y, -k);
  b.x = T(0);
  b.y = T(0);
  a.hl = ldexp_of(a.hl, -k);
  a.hw = ldexp_of(a.hw, -k);
  b.hl = ldexp_of(b.hl, -k);
  b.hw = ldexp_of(b.hw, -k);
}

// Overlap of a and b: intersection over union, or over the area of a when `over_first` (IoF).
// Always in [0, 1] and never NaN: invalid boxes (non-finite fields, non-positive sizes) and
// degenerate unions give 0.
template <typename T>
PS_BOX_INLINE T overlap(Box<T> a, Box<T> b, bool over_first) {
  if (!is_valid(a) || !is_valid(b)) return T(0);
  rescale(a, b);
  const T area_a = T(4) * a.hl * a.hw, area_b = T(4) * b.hl * b.hw;
  T inter = intersection_area(a, b);
  const T smaller = area_a < area_b ? area_a : area_b;
  if (inter > smaller) inter = smaller;
  const T denom = over_first ? area_a : area_a + area_b - inter;
  if (!(denom > T(0)) || !is_finite(denom)) return T(0);
  const T r = inter / denom;
  if (!(r >= T(0))) return T(0);
  return r < T(1) ? r : T(1);
}

}  // namespace geometry
}  // namespace polarstream
