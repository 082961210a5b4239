// CUDA kernel of polarstream::gather_nms_state: one block writes the whole next state, so one
// launch follows the NMS step and nothing is read back (the op can be captured in a CUDA graph).
// The block first counts the valid candidates tile by tile (warp ballots, then the warp totals)
// to give each its id, then copies the kept rows and maps the added and removed indices to ids.
#include <ATen/Dispatch.h>
#include <ATen/ops/empty.h>
#include <torch/library.h>

#include "../host/gather_nms_state.h"
#include "cuda_utils.cuh"

namespace polarstream {
namespace {

constexpr int kGatherThreads = 1024;
constexpr int kGatherWarps = kGatherThreads / 32;
constexpr unsigned kAllLanes = 0xffffffffu;

template <typename scalar_t>
struct RowPointers {
  const scalar_t* boxes;
  const scalar_t* extra;
  const scalar_t* scores;
  const int64_t* labels;
};

template <typename scalar_t>
struct GatherPointers {
  const int64_t *keep, *removed, *added, *counts, *state_ids, *num_candidates;
  RowPointers<scalar_t> from[2];  // the state, the candidates
  double score_threshold;  // rounded to the scores' dtype
  int64_t* new_ids;  // [K] workspace
  scalar_t *boxes, *extra, *scores;
  int64_t *labels, *ids, *next_count, *next_num_candidates, *added_ids, *removed_ids;
};

template <typename scalar_t>
RowPointers<scalar_t> row_pointers(const NmsRows& rows) {
  return {rows.boxes.data_ptr<scalar_t>(), rows.extra.data_ptr<scalar_t>(),
          rows.scores.data_ptr<scalar_t>(), rows.labels.data_ptr<int64_t>()};
}

template <typename scalar_t>
__global__ void __launch_bounds__(kGatherThreads)
    gather_nms_state_kernel(GatherPointers<scalar_t> p, int64_t s, int64_t k, int64_t d,
                            int64_t e) {
  __shared__ int64_t warp_totals[kGatherWarps];
  __shared__ int64_t next_id;
  const int lane = threadIdx.x & 31, warp = threadIdx.x >> 5;
  if (threadIdx.x == 0) next_id = *p.num_candidates;
  __syncthreads();
  // 1. A valid candidate's id: the sweep's count so far plus the valid candidates before it.
  for (int64_t base = 0; base < k; base += kGatherThreads) {
    const int64_t j = base + threadIdx.x;
    const bool is_valid =
        j < k && static_cast<double>(p.from[1].scores[j]) > p.score_threshold;
    const unsigned ballot = __ballot_sync(kAllLanes, is_valid);
    if (lane == 0) warp_totals[warp] = __popc(ballot);
    __syncthreads();
    int64_t id = next_id + __popc(ballot & ((1u << lane) - 1u));
    for (int w = 0; w < warp; ++w) id += warp_totals[w];
    if (j < k) p.new_ids[j] = is_valid ? id : -1;
    __syncthreads();
    if (threadIdx.x == kGatherThreads - 1) next_id = id + is_valid;
    __syncthreads();
  }
  // 2. Row r of the next state: state row keep[r] or candidate keep[r] - S, or padding.
  for (int64_t r = threadIdx.x; r < s; r += kGatherThreads) {
    const int64_t source = p.keep[r];
    scalar_t* box = p.boxes + r * d;
    scalar_t* payload = p.extra + r * e;
    if (source < 0 || source >= s + k) {
      for (int64_t c = 0; c < d; ++c) box[c] = scalar_t(0);
      for (int64_t c = 0; c < e; ++c) payload[c] = scalar_t(0);
      p.scores[r] = scalar_t(0);
      p.labels[r] = 0;
      p.ids[r] = -1;
      continue;
    }
    const int set = source < s ? 0 : 1;
    const int64_t row = set ? source - s : source;
    const RowPointers<scalar_t>& from = p.from[set];
    for (int64_t c = 0; c < d; ++c) box[c] = from.boxes[row * d + c];
    for (int64_t c = 0; c < e; ++c) payload[c] = from.extra[row * e + c];
    p.scores[r] = from.scores[row];
    p.labels[r] = from.labels[row];
    p.ids[r] = set ? p.new_ids[row] : p.state_ids[row];
  }
  // 3. The ids of the removed and added boxes, and the counts.
  for (int64_t r = threadIdx.x; r < s; r += kGatherThreads) {
    const int64_t i = p.removed[r];
    p.removed_ids[r] = i >= 0 && i < s ? p.state_ids[i] : -1;
  }
  for (int64_t j = threadIdx.x; j < k; j += kGatherThreads) {
    const int64_t i = p.added[j];
    p.added_ids[j] = i >= 0 && i < k ? p.new_ids[i] : -1;
  }
  if (threadIdx.x == 0) {
    *p.next_count = p.counts[0];
    *p.next_num_candidates = next_id;
  }
}

void gather_nms_state_cuda(const GatherNmsStateArgs& a) {
  const int64_t s = a.state.boxes.size(0), k = a.candidates.boxes.size(0);
  const at::Tensor new_ids = at::empty({k}, a.keep.options());
  AT_DISPATCH_FLOATING_TYPES_AND2(
      at::kHalf, at::kBFloat16, a.state.boxes.scalar_type(), "gather_nms_state", [&] {
        GatherPointers<scalar_t> p{};
        p.keep = a.keep.data_ptr<int64_t>();
        p.removed = a.removed.data_ptr<int64_t>();
        p.added = a.added.data_ptr<int64_t>();
        p.counts = a.counts.data_ptr<int64_t>();
        p.state_ids = a.state.ids.data_ptr<int64_t>();
        p.num_candidates = a.num_candidates.data_ptr<int64_t>();
        p.from[0] = row_pointers<scalar_t>(a.state);
        p.from[1] = row_pointers<scalar_t>(a.candidates);
        p.score_threshold = a.score_threshold;
        p.new_ids = new_ids.data_ptr<int64_t>();
        p.boxes = a.next.boxes.data_ptr<scalar_t>();
        p.extra = a.next.extra.data_ptr<scalar_t>();
        p.scores = a.next.scores.data_ptr<scalar_t>();
        p.labels = a.next.labels.data_ptr<int64_t>();
        p.ids = a.next.ids.data_ptr<int64_t>();
        p.next_count = a.next_count.data_ptr<int64_t>();
        p.next_num_candidates = a.next_num_candidates.data_ptr<int64_t>();
        p.added_ids = a.added_ids.data_ptr<int64_t>();
        p.removed_ids = a.removed_ids.data_ptr<int64_t>();
        gather_nms_state_kernel<scalar_t>
            <<<1, kGatherThreads, 0, c10::cuda::getCurrentCUDAStream()>>>(
                p, s, k, a.state.boxes.size(1), a.state.extra.size(1));
        C10_CUDA_KERNEL_LAUNCH_CHECK();
      });
}

}  // namespace

TORCH_LIBRARY_IMPL(polarstream, CUDA, m) {
  m.impl("gather_nms_state", with_kernel<gather_nms_state, gather_nms_state_cuda>);
}

}  // namespace polarstream
