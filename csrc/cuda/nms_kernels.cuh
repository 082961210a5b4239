// The kernels of the CUDA NMS ops (csrc/cuda/nms.cu: nms_bev and stateful_nms;
// csrc/cuda/stateful_nms_bounded.cu), greedy rotated NMS over (state, new) box sets entirely on
// the device:
//   1. rank_gather_kernel: rank of every candidate in the visiting order (descending score key,
//                     ties by index) by counting, and the candidates in that order (boxes in the
//                     accumulation type, labels);
//   2. mask_kernel:   64-bit suppression masks, block (row tile, column tile) with the column tile
//                     in shared memory: bit t of mask[i][c] is set when the later candidate
//                     64 * c + t has i's label and overlaps i by more than the threshold;
//   3. scan_kernel:   one block walks the 64-candidate tiles in order. One warp resolves the
//                     greedy choice inside a tile from the diagonal mask words (register
//                     shuffles), then all threads OR the kept rows' masks into the later tiles'
//                     removed words (prefetched while the warp works). It then compacts the kept
//                     indices (capped), the removed state and the added new candidates, and writes
//                     their counts (nms.cu reads them back once; the bounded op leaves them on
//                     the device, and also reads its sizes from there: ScanBounds).
#pragma once

#include <ATen/Dispatch.h>
#include <ATen/OpMathType.h>
#include <ATen/ops/empty.h>

#include "../nms_order.h"
#include "cuda_utils.cuh"

namespace polarstream {
namespace {

constexpr int kMaskTile = 64;       // candidates per mask word
constexpr int kRankTile = 1024;     // keys per shared-memory tile of the rank
constexpr int kRankWarps = 16;      // candidates per rank block (one warp each)
constexpr int kMaskWarps = 8;       // warps per mask block (rows of its tile in turn)
constexpr int kScanThreads = 1024;  // threads of the single scan block
constexpr int kScanWarps = kScanThreads / 32;
constexpr int kPrefetch = 4;        // mask words each scan thread loads ahead of the greedy step
constexpr int64_t kMaxWords = 5632; // removed words in shared memory (44 KiB): 360448 candidates
constexpr unsigned kFullWarp = 0xffffffffu;

// A device-side count *count clamped into [0, hi] (the bounded op's counts and cap are not
// checked on the host, which would need a synchronisation).
__device__ __forceinline__ int64_t clamped_count(const int64_t* count, int64_t hi) {
  return min(max(*count, int64_t(0)), hi);
}

// The two candidate sets as one sequence: set 0 (the kept state) then set 1 (new candidates).
template <typename scalar_t>
struct Sources {
  const scalar_t* boxes[2];
  BoxLayout layout[2];
  const scalar_t* scores[2];
  int64_t score_stride[2];
  const int64_t* labels[2];
  int64_t label_stride[2];
  int64_t first, total;
  bool fixed, class_aware;
  // Bounded op: only the first *state_count rows of the state (clamped into [0, first]) and
  // the candidates whose score is above score_threshold (already rounded to the scores' dtype)
  // are valid; the others get key 0 and rank after every valid entry.
  const int64_t* state_count = nullptr;
  double score_threshold = 0.0;

  __device__ int set_of(int64_t i) const { return i >= first ? 1 : 0; }
  __device__ int64_t local(int64_t i, int s) const { return s ? i - first : i; }
  __device__ bool candidate_valid(int64_t j) const {  // j: a candidate's own index
    return static_cast<double>(scores[1][j * score_stride[1]]) > score_threshold;
  }
  __device__ bool valid(int64_t i) const {
    if (state_count == nullptr) return true;
    const int s = set_of(i);
    if (s == 0) return i < clamped_count(state_count, first);
    return candidate_valid(local(i, 1));
  }
  __device__ uint64_t key(int64_t i) const {
    if (!valid(i)) return 0;
    const int s = set_of(i);
    if (fixed && s == 0) return kFixedKey;
    return score_key(static_cast<double>(scores[s][local(i, s) * score_stride[s]]));
  }
};

// One warp per candidate: its rank in the visiting order (the number of keys before it; the
// lanes count a strided share of all keys, read a tile at a time through shared memory that the
// block's kRankWarps candidates share, and add their counts), then the candidate at that rank
// (boxes in the accumulation type, labels). No atomics and no zeroed workspace: every rank is
// complete when its lane 0 writes. (One thread per candidate left all but a few SMs idle: on an
// H200 it took 98 us for the 3656 entries of an n = 32 sector, benchmarks/RESULTS.md.)
template <typename scalar_t, typename acc_t>
__global__ void __launch_bounds__(kRankWarps * 32)
    rank_gather_kernel(Sources<scalar_t> src, int64_t* perm, geometry::Box<acc_t>* sorted,
                       int64_t* sorted_labels, int64_t* num_valid) {
  __shared__ uint64_t keys[kRankTile];
  const int lane = threadIdx.x & 31;
  if (num_valid != nullptr && blockIdx.x == 0) {  // the bounded op: its valid entries' count
    __shared__ int warp_counts[kRankWarps];
    int count = 0;
    for (int64_t j = threadIdx.x; j < src.total - src.first; j += blockDim.x) {
      count += src.candidate_valid(j) ? 1 : 0;
    }
    for (int offset = 16; offset > 0; offset >>= 1) count += __shfl_xor_sync(kFullWarp, count, offset);
    if (lane == 0) warp_counts[threadIdx.x >> 5] = count;
    __syncthreads();
    if (threadIdx.x == 0) {
      int64_t total = clamped_count(src.state_count, src.first);
      for (int w = 0; w < kRankWarps; ++w) total += warp_counts[w];
      *num_valid = total;
    }
  }
  const int64_t i = static_cast<int64_t>(blockIdx.x) * kRankWarps + (threadIdx.x >> 5);
  const uint64_t ki = i < src.total ? src.key(i) : 0;
  int before = 0;  // src.total < 2^31 (mask_words)
  for (int64_t j0 = 0; j0 < src.total; j0 += kRankTile) {
    const int jn = static_cast<int>(min(static_cast<int64_t>(kRankTile), src.total - j0));
    __syncthreads();  // the previous tile is no longer read
    for (int t = threadIdx.x; t < jn; t += blockDim.x) keys[t] = src.key(j0 + t);
    __syncthreads();
    if (i < src.total) {
      for (int t = lane; t < jn; t += 32) {
        const uint64_t kj = keys[t];
        before += (kj > ki) || (kj == ki && j0 + t < i);
      }
    }
  }
  for (int offset = 16; offset > 0; offset >>= 1) before += __shfl_xor_sync(kFullWarp, before, offset);
  if (i >= src.total || lane != 0) return;
  const int s = src.set_of(i);
  const int64_t li = src.local(i, s);
  perm[before] = i;
  sorted[before] = load_box<acc_t>(src.boxes[s], src.layout[s], li);
  if (src.class_aware) sorted_labels[before] = src.labels[s][li * src.label_stride[s]];
}

// Radius of a box's circumscribed circle, or +inf (no pre-test of the pair) when a half side
// lies outside the window of geometry::rescale: inside it the exact overlap works on these very
// values, and neither the squares nor the radius over- or underflow.
template <typename acc_t>
__device__ __forceinline__ acc_t circumradius(const geometry::Box<acc_t>& b) {
  const acc_t window = geometry::scale_window(acc_t(0)), low = acc_t(1) / window;
  const bool inside = b.hl >= low && b.hl <= window && b.hw >= low && b.hw <= window;
  return inside ? geometry::sqrt_of(b.hl * b.hl + b.hw * b.hw) : acc_t(INFINITY);
}

// Grid (column tiles, row tiles) of kMaskWarps warps; blocks below the diagonal exit at once. A
// warp takes rows of the row tile in turn; lane l tests columns l and l + 32 of the column tile
// and a ballot makes each half of the row's word. Pairs whose circumscribed circles lie apart by
// a margin (6 % of the squared reach) are disjoint without the exact overlap, which would give 0
// for them too: its own test of the circles, on the same values, says disjoint as well. With
// valid_on_device (the bounded op: its valid entries, which rank first), a block whose rows or
// columns all rank past them writes zero words without testing overlaps: the scan never keeps
// such a row, and its columns start removed. (One thread per row, 64 a block, kept too few
// threads busy: 51 us for an n = 32 sector on an H200.)
template <typename acc_t>
__global__ void __launch_bounds__(kMaskWarps * 32)
    mask_kernel(const geometry::Box<acc_t>* sorted, const int64_t* labels, int64_t n,
                int64_t words, int64_t protect, const int64_t* protect_on_device,
                const int64_t* valid_on_device, acc_t threshold, uint64_t* mask) {
  const int64_t col_tile = blockIdx.x, row_tile = blockIdx.y;
  if (col_tile < row_tile) return;
  if (valid_on_device != nullptr) {
    const int64_t valid = min(*valid_on_device, n);
    if (col_tile * kMaskTile >= valid) {  // so is row_tile * kMaskTile (row_tile <= col_tile)
      const int64_t i = row_tile * kMaskTile + threadIdx.x;
      if (threadIdx.x < kMaskTile && i < n) mask[i * words + col_tile] = 0;
      return;
    }
  }
  if (protect_on_device != nullptr) protect = clamped_count(protect_on_device, protect);
  __shared__ geometry::Box<acc_t> tile[kMaskTile];
  __shared__ acc_t tile_radius[kMaskTile];
  __shared__ int64_t tile_labels[kMaskTile];
  const int64_t j = col_tile * kMaskTile + threadIdx.x;
  if (threadIdx.x < kMaskTile && j < n) {
    tile[threadIdx.x] = sorted[j];
    tile_radius[threadIdx.x] = circumradius(tile[threadIdx.x]);
    tile_labels[threadIdx.x] = labels ? labels[j] : 0;
  }
  __syncthreads();
  const int lane = threadIdx.x & 31;
  const int count = static_cast<int>(min(static_cast<int64_t>(kMaskTile), n - col_tile * kMaskTile));
  // Fixed mode: candidates before `protect` (the state) are never suppressed.
  const int64_t protected_in_tile = protect - col_tile * kMaskTile;
  for (int r = threadIdx.x >> 5; r < kMaskTile; r += kMaskWarps) {
    const int64_t i = row_tile * kMaskTile + r;
    if (i >= n) return;  // the same for the whole warp, as every later row
    const geometry::Box<acc_t> box = sorted[i];
    const acc_t radius = circumradius(box);
    const int64_t label = labels ? labels[i] : 0;
    const int first = col_tile == row_tile ? r + 1 : 0;
    uint64_t word = 0;
    for (int half = 0; half < 2; ++half) {
      const int t = lane + 32 * half;
      bool suppress = false;
      if (t >= first && t < count && t >= protected_in_tile &&
          (labels == nullptr || tile_labels[t] == label)) {
        const acc_t dx = box.x - tile[t].x, dy = box.y - tile[t].y;
        const acc_t reach = radius + tile_radius[t];
        suppress = !(dx * dx + dy * dy > acc_t(1.0625) * (reach * reach)) &&
                   geometry::overlap(box, tile[t], false) > threshold;
      }
      word |= static_cast<uint64_t>(__ballot_sync(kFullWarp, suppress)) << (32 * half);
    }
    if (lane == 0) mask[i * words + col_tile] = word;
  }
}

__device__ __forceinline__ uint64_t warp_or(uint64_t v) {
  for (int offset = 16; offset > 0; offset >>= 1) v |= __shfl_xor_sync(kFullWarp, v, offset);
  return v;
}

// Exclusive prefix sum of v over the block; *total gets the block's sum. All threads must call.
__device__ int block_exclusive_scan(int v, int* warp_sums, int* total) {
  const int lane = threadIdx.x & 31, warp = threadIdx.x >> 5;
  int x = v;
  for (int offset = 1; offset < 32; offset <<= 1) {
    const int y = __shfl_up_sync(kFullWarp, x, offset);
    if (lane >= offset) x += y;
  }
  if (lane == 31) warp_sums[warp] = x;
  __syncthreads();
  if (warp == 0) {
    int w = lane < kScanWarps ? warp_sums[lane] : 0;
    for (int offset = 1; offset < 32; offset <<= 1) {
      const int y = __shfl_up_sync(kFullWarp, w, offset);
      if (lane >= offset) w += y;
    }
    if (lane < kScanWarps) warp_sums[lane] = w;
  }
  __syncthreads();
  const int result = x - v + (warp > 0 ? warp_sums[warp - 1] : 0);
  *total = warp_sums[kScanWarps - 1];
  __syncthreads();
  return result;
}

struct ScanOutputs {
  int64_t* keep;     // [min(n, cap)], or [first] when padded
  int64_t* removed;  // [first]
  int64_t* added;    // [n - first]
  uint8_t* in_keep;  // [n] scratch, by original index
  int64_t* counts;   // [3]: kept, removed, added
  bool padded;       // the bounded op: -1 past each count, so the host allocates no fill
};

// The bounded op's sizes on the device (all nullptr for the other ops): the number of valid
// entries (they come first in visiting order), the cap, and the valid state rows.
struct ScanBounds {
  const int64_t* num_valid = nullptr;
  const int64_t* cap = nullptr;
  const int64_t* state_count = nullptr;
};

// One block of kScanThreads; dynamic shared memory: `words` uint64 words.
__global__ void __launch_bounds__(kScanThreads)
    scan_kernel(const uint64_t* mask, int64_t n, int64_t words, const int64_t* perm, int64_t first,
                int64_t cap, bool split, ScanOutputs out, ScanBounds bounds) {
  extern __shared__ uint64_t removed[];  // becomes the keep word once a tile is resolved
  __shared__ uint64_t tile_keep;
  __shared__ int warp_sums[kScanWarps];
  int chunk_total = 0;
  const int tid = threadIdx.x, lane = tid & 31, warp = tid >> 5;
  // Visiting positions from `valid` on are removed from the start (past n, or invalid entries);
  // only the tiles that hold valid ones are walked (the others keep nothing).
  const int64_t valid = bounds.num_valid ? min(*bounds.num_valid, n) : n;
  const int64_t valid_words = (valid + kMaskTile - 1) / kMaskTile;
  if (bounds.cap) cap = clamped_count(bounds.cap, cap);
  const int64_t valid_state = bounds.state_count ? clamped_count(bounds.state_count, first) : first;
  for (int64_t w = tid; w < words; w += kScanThreads) {
    const int64_t bit = valid - w * kMaskTile;  // first removed bit of word w
    removed[w] = bit <= 0 ? ~uint64_t(0) : bit >= kMaskTile ? 0 : ~uint64_t(0) << bit;
  }
  if (split) {
    for (int64_t i = tid; i < n; i += kScanThreads) out.in_keep[i] = 0;
  }
  // Diagonal words of tile 0: row lane and row lane + 32.
  uint64_t diag_lo = 0, diag_hi = 0;
  if (warp == 0) {
    if (lane < n) diag_lo = mask[lane * words];
    if (lane + 32 < n) diag_hi = mask[(lane + 32) * words];
  }
  __syncthreads();

  for (int64_t c = 0; c < valid_words; ++c) {
    const int64_t pairs = (valid_words - c - 1) * kMaskTile;  // (row of tile c, later tile) pairs
    uint64_t ahead[kPrefetch];
#pragma unroll
    for (int k = 0; k < kPrefetch; ++k) {
      const int64_t p = tid + static_cast<int64_t>(k) * kScanThreads;
      const int64_t row = c * kMaskTile + (p & (kMaskTile - 1));
      ahead[k] = (p < pairs && row < n) ? mask[row * words + c + 1 + p / kMaskTile] : 0;
    }
    if (warp == 0) {
      uint64_t candidates = ~removed[c];
      uint64_t kept = 0;
      while (candidates) {
        const int j = __ffsll(static_cast<long long>(candidates)) - 1;
        kept |= uint64_t(1) << j;
        const uint64_t row_mask = __shfl_sync(kFullWarp, j < 32 ? diag_lo : diag_hi, j & 31);
        candidates &= ~row_mask & ~(uint64_t(1) << j);
      }
      if (lane == 0) tile_keep = kept;
      if (c + 1 < valid_words) {
        const int64_t row = (c + 1) * kMaskTile + lane;
        diag_lo = row < n ? mask[row * words + c + 1] : 0;
        diag_hi = row + 32 < n ? mask[(row + 32) * words + c + 1] : 0;
      }
    }
    __syncthreads();
    const uint64_t kept = tile_keep;
    if (tid == 0) removed[c] = kept;
    // pairs is a multiple of 64 and so is kScanThreads: each warp's lanes agree on p < pairs.
#pragma unroll
    for (int k = 0; k < kPrefetch; ++k) {
      const int64_t p = tid + static_cast<int64_t>(k) * kScanThreads;
      if (p < pairs) {
        const uint64_t bits = warp_or(((kept >> (p & (kMaskTile - 1))) & 1) ? ahead[k] : 0);
        if (lane == 0 && bits) atomicOr(reinterpret_cast<unsigned long long*>(&removed[c + 1 + p / kMaskTile]),
                                        static_cast<unsigned long long>(bits));
      }
    }
    for (int64_t p = tid + static_cast<int64_t>(kPrefetch) * kScanThreads; p < pairs;
         p += kScanThreads) {
      const int64_t row = c * kMaskTile + (p & (kMaskTile - 1));
      const uint64_t word =
          (((kept >> (p & (kMaskTile - 1))) & 1) && row < n) ? mask[row * words + c + 1 + p / kMaskTile] : 0;
      const uint64_t bits = warp_or(word);
      if (lane == 0 && bits) atomicOr(reinterpret_cast<unsigned long long*>(&removed[c + 1 + p / kMaskTile]),
                                      static_cast<unsigned long long>(bits));
    }
    __syncthreads();
  }
  for (int64_t w = valid_words + tid; w < words; w += kScanThreads) removed[w] = 0;  // none kept
  __syncthreads();

  // Kept candidates in visiting order, the first `cap` of them.
  int64_t running = 0;
  for (int64_t base = 0; base < words; base += kScanThreads) {
    const int64_t w = base + tid;
    const uint64_t word = w < words ? removed[w] : 0;
    int64_t pos = running + block_exclusive_scan(__popcll(word), warp_sums, &chunk_total);
    for (uint64_t rest = word; rest; rest &= rest - 1, ++pos) {
      if (pos >= cap) break;
      const int64_t original = perm[w * kMaskTile + __ffsll(static_cast<long long>(rest)) - 1];
      out.keep[pos] = original;
      if (split) out.in_keep[original] = 1;
    }
    running += chunk_total;
  }
  const int64_t num_kept = min(running, cap);
  int64_t num_removed = 0, num_added = 0;
  if (split) {
    __syncthreads();  // in_keep complete
    for (int64_t base = 0; base < n; base += kScanThreads) {
      const int64_t i = base + tid;
      const bool lost = i < valid_state && !out.in_keep[i];
      const bool gained = i >= first && i < n && out.in_keep[i];
      const int64_t r = num_removed + block_exclusive_scan(lost, warp_sums, &chunk_total);
      num_removed += chunk_total;
      const int64_t a = num_added + block_exclusive_scan(gained, warp_sums, &chunk_total);
      num_added += chunk_total;
      if (lost) out.removed[r] = i;
      if (gained) out.added[a] = i - first;
    }
  }
  if (out.padded) {
    for (int64_t i = num_kept + tid; i < first; i += kScanThreads) out.keep[i] = -1;
    for (int64_t i = num_removed + tid; i < first; i += kScanThreads) out.removed[i] = -1;
    for (int64_t i = num_added + tid; i < n - first; i += kScanThreads) out.added[i] = -1;
  }
  if (tid == 0) {
    out.counts[0] = num_kept;
    out.counts[1] = num_removed;
    out.counts[2] = num_kept - (valid_state - num_removed);
  }
}

template <typename scalar_t>
Sources<scalar_t> make_sources(const at::Tensor* boxes[2], const at::Tensor* scores[2],
                               const at::Tensor labels[2], bool fixed, bool class_aware) {
  Sources<scalar_t> src;
  for (int s = 0; s < 2; ++s) {
    src.boxes[s] = boxes[s]->data_ptr<scalar_t>();
    src.layout[s] = box_layout(*boxes[s]);
    src.scores[s] = scores[s]->data_ptr<scalar_t>();
    src.score_stride[s] = scores[s]->stride(0);
    src.labels[s] = class_aware ? labels[s].data_ptr<int64_t>() : nullptr;
    src.label_stride[s] = class_aware ? labels[s].stride(0) : 0;
  }
  src.first = boxes[0]->size(0);
  src.total = src.first + boxes[1]->size(0);
  src.fixed = fixed;
  src.class_aware = class_aware;
  return src;
}

// Mask words (64 candidates each) of n candidates; the scan keeps them in shared memory.
inline int64_t mask_words(int64_t n) {
  const int64_t words = (n + kMaskTile - 1) / kMaskTile;
  TORCH_CHECK(words <= kMaxWords, "CUDA NMS takes at most ", kMaxWords * kMaskTile,
              " boxes (state + new) at once, got ", n);
  return words;
}

// Steps 1-2 over the (state, new) sets: the visiting order perm [n] and the suppression words
// mask [n, words]. For the bounded op, state_count (on the device, clamped into [0, S] where it
// is read) marks the valid state rows (which fixed mode protects), the candidates above
// score_threshold (rounded to the scores' dtype: rounded_score_threshold) are the valid ones, and
// the rank kernel writes the count of both to num_valid [1] (the mask is computed only where they
// are); state_count and num_valid are nullptr otherwise.
struct SortedMasks {
  at::Tensor perm, mask;
};

inline SortedMasks sort_and_mask(const at::Tensor& kept_boxes, const at::Tensor& kept_scores,
                                 const c10::optional<at::Tensor>& kept_labels,
                                 const at::Tensor& boxes, const at::Tensor& scores,
                                 const c10::optional<at::Tensor>& labels, double iou_threshold,
                                 bool fixed, const int64_t* state_count,
                                 double score_threshold, int64_t* num_valid,
                                 cudaStream_t stream) {
  const int64_t first = kept_boxes.size(0);
  const int64_t n = first + boxes.size(0);
  const int64_t words = mask_words(n);
  const at::TensorOptions long_options = boxes.options().dtype(at::kLong);
  const bool class_aware = labels.has_value();
  const at::Tensor label_sets[2] = {class_aware ? kept_labels->to(at::kLong) : at::Tensor(),
                                    class_aware ? labels->to(at::kLong) : at::Tensor()};
  const at::Tensor* box_sets[2] = {&kept_boxes, &boxes};
  const at::Tensor* score_sets[2] = {&kept_scores, &scores};
  SortedMasks out{at::empty({n}, long_options), at::empty({n, words}, long_options)};
  at::Tensor sorted_labels = at::empty({class_aware ? n : 0}, long_options);

  AT_DISPATCH_FLOATING_TYPES_AND2(at::kHalf, at::kBFloat16, boxes.scalar_type(), "nms_bev", [&] {
    using acc_t = at::opmath_type<scalar_t>;
    Sources<scalar_t> src =
        make_sources<scalar_t>(box_sets, score_sets, label_sets, fixed, class_aware);
    src.state_count = state_count;
    src.score_threshold = score_threshold;
    at::Tensor sorted = at::empty({n * static_cast<int64_t>(sizeof(geometry::Box<acc_t>))},
                                  boxes.options().dtype(at::kByte));
    auto* sorted_ptr = reinterpret_cast<geometry::Box<acc_t>*>(sorted.data_ptr<uint8_t>());
    int64_t* labels_ptr = class_aware ? sorted_labels.data_ptr<int64_t>() : nullptr;

    rank_gather_kernel<scalar_t, acc_t><<<blocks_for(n, kRankWarps), kRankWarps * 32, 0, stream>>>(
        src, out.perm.data_ptr<int64_t>(), sorted_ptr, labels_ptr, num_valid);
    C10_CUDA_KERNEL_LAUNCH_CHECK();
    // Fixed mode: the (valid) state rows rank first and are never suppressed.
    const dim3 mask_grid(static_cast<unsigned>(words), static_cast<unsigned>(words));
    mask_kernel<acc_t><<<mask_grid, kMaskWarps * 32, 0, stream>>>(
        sorted_ptr, labels_ptr, n, words, fixed ? first : 0, fixed ? state_count : nullptr,
        num_valid, static_cast<acc_t>(iou_threshold), reinterpret_cast<uint64_t*>(out.mask.data_ptr<int64_t>()));
    C10_CUDA_KERNEL_LAUNCH_CHECK();
  });
  return out;
}

}  // namespace
}  // namespace polarstream
