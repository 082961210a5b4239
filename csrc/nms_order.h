// Candidate order of the NMS ops, shared by every backend.
//
// Both NMS ops run greedy NMS over one sequence made of two sets: the kept state (first, possibly
// empty) followed by the new candidates. Candidates are visited by descending score with ties
// broken by position in that sequence; NaN scores rank below every other score. In "fixed" mode
// the state ranks first (as if its scores were +inf) and is never suppressed.
#pragma once

#include <cstdint>
#include <cstring>

#include "box_layout.h"

namespace polarstream {

// Unsigned key whose ascending order is the ascending order of scores; NaN maps to 0, below the
// key of -inf, and -0 equals +0.
PS_BOX_INLINE uint64_t score_key(double score) {
  if (score != score) return 0;
  if (score == 0.0) score = 0.0;
  uint64_t bits;
  memcpy(&bits, &score, sizeof(bits));
  return (bits >> 63) ? ~bits : bits | (uint64_t(1) << 63);
}

// Key of the kept state in fixed mode: above every score key.
constexpr uint64_t kFixedKey = ~uint64_t(0);

}  // namespace polarstream
