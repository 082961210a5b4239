// CPU kernel of polarstream::gather_nms_state: the candidates' ids by a running count, then the
// next state row by row and the ids of the added and removed boxes.
#include <ATen/Dispatch.h>
#include <torch/library.h>

#include <algorithm>
#include <vector>

#include "../host/gather_nms_state.h"

namespace polarstream {
namespace {

template <typename scalar_t>
void gather_kernel(const GatherNmsStateArgs& a) {
  const int64_t s = a.state.boxes.size(0), k = a.candidates.boxes.size(0);
  const int64_t d = a.state.boxes.size(1), e = a.state.extra.size(1);
  const scalar_t* candidate_scores = a.candidates.scores.data_ptr<scalar_t>();
  const int64_t first_id = a.num_candidates.item<int64_t>();
  std::vector<int64_t> new_ids(k);
  int64_t valid_so_far = 0;
  for (int64_t j = 0; j < k; ++j) {
    const bool valid = static_cast<double>(candidate_scores[j]) > a.score_threshold;
    new_ids[j] = valid ? first_id + valid_so_far++ : -1;
  }

  const int64_t* keep = a.keep.data_ptr<int64_t>();
  const NmsRows* sets[2] = {&a.state, &a.candidates};
  scalar_t* boxes = a.next.boxes.data_ptr<scalar_t>();
  scalar_t* extra = a.next.extra.data_ptr<scalar_t>();
  scalar_t* scores = a.next.scores.data_ptr<scalar_t>();
  int64_t* labels = a.next.labels.data_ptr<int64_t>();
  int64_t* ids = a.next.ids.data_ptr<int64_t>();
  const int64_t* state_ids = a.state.ids.data_ptr<int64_t>();
  for (int64_t r = 0; r < s; ++r) {
    const int64_t source = keep[r];
    if (source < 0 || source >= s + k) {
      std::fill(boxes + r * d, boxes + (r + 1) * d, scalar_t(0));
      std::fill(extra + r * e, extra + (r + 1) * e, scalar_t(0));
      scores[r] = scalar_t(0);
      labels[r] = 0;
      ids[r] = -1;
      continue;
    }
    const int set = source < s ? 0 : 1;
    const int64_t row = set ? source - s : source;
    const NmsRows& from = *sets[set];
    const scalar_t* box = from.boxes.data_ptr<scalar_t>() + row * d;
    const scalar_t* payload = from.extra.data_ptr<scalar_t>() + row * e;
    std::copy(box, box + d, boxes + r * d);
    std::copy(payload, payload + e, extra + r * e);
    scores[r] = from.scores.data_ptr<scalar_t>()[row];
    labels[r] = from.labels.data_ptr<int64_t>()[row];
    ids[r] = set ? new_ids[row] : state_ids[row];
  }

  const int64_t* removed = a.removed.data_ptr<int64_t>();
  const int64_t* added = a.added.data_ptr<int64_t>();
  int64_t* removed_ids = a.removed_ids.data_ptr<int64_t>();
  int64_t* added_ids = a.added_ids.data_ptr<int64_t>();
  for (int64_t r = 0; r < s; ++r) {
    removed_ids[r] = removed[r] >= 0 && removed[r] < s ? state_ids[removed[r]] : -1;
  }
  for (int64_t j = 0; j < k; ++j) {
    added_ids[j] = added[j] >= 0 && added[j] < k ? new_ids[added[j]] : -1;
  }
  a.next_count.fill_(a.counts.data_ptr<int64_t>()[0]);
  a.next_num_candidates.fill_(first_id + valid_so_far);
}

void gather_nms_state_cpu(const GatherNmsStateArgs& args) {
  AT_DISPATCH_FLOATING_TYPES_AND2(at::kHalf, at::kBFloat16, args.state.boxes.scalar_type(),
                                  "gather_nms_state", [&] { gather_kernel<scalar_t>(args); });
}

}  // namespace

TORCH_LIBRARY_IMPL(polarstream, CPU, m) {
  m.impl("gather_nms_state", with_kernel<gather_nms_state, gather_nms_state_cpu>);
}

}  // namespace polarstream
