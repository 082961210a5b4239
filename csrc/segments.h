// In-bounds reads of CSR pillar segments, shared by every kernel that walks them.
//
// The checked ops validate the segments on the host first; the unchecked ones (check=False, no
// synchronisation) trust the caller. Either way a kernel reads segment p through these
// functions, so that no value of order or offsets makes it read or write out of bounds: a
// segment is clamped into [0, total) and made non-decreasing, an order entry is clamped into
// [0, num_points), and a segment is empty when there is no point at all.
#pragma once

#include <cstdint>

#include "grid.h"

namespace polarstream {

struct SegmentRange {
  int64_t begin, end;
};

PS_HOST_DEVICE inline int64_t clamp_to(int64_t v, int64_t lo, int64_t hi) {
  return v < lo ? lo : (v > hi ? hi : v);
}

// Positions [begin, end) of segment p in an order of `total` entries over num_points points.
PS_HOST_DEVICE inline SegmentRange segment_range(const int64_t* offsets, int64_t p, int64_t total,
                                                 int64_t num_points) {
  if (num_points <= 0) return {0, 0};
  const int64_t begin = clamp_to(offsets[p], 0, total);
  return {begin, clamp_to(offsets[p + 1], begin, total)};
}

// The point at position j of a segment; with no order (nullptr) the points are the positions
// themselves (rows already grouped by segment), which segment_range keeps inside the points.
PS_HOST_DEVICE inline int64_t segment_point(const int64_t* order, int64_t j, int64_t num_points) {
  return order == nullptr ? j : clamp_to(order[j], 0, num_points - 1);
}

// Whether a pillar index (an entry of inverse) names one of the m pillars.
PS_HOST_DEVICE inline bool is_pillar(int64_t q, int64_t m) { return q >= 0 && q < m; }

}  // namespace polarstream
