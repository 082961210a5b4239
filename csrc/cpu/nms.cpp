// CPU kernel of polarstream::nms_bev and polarstream::stateful_nms, greedy rotated NMS: stable
// sort by score key, then one pass over the sorted boxes in blocks (greedy_keep).
#include <ATen/Dispatch.h>
#include <ATen/OpMathType.h>
#include <ATen/Parallel.h>
#include <ATen/ops/empty.h>
#include <torch/library.h>

#include <algorithm>
#include <numeric>
#include <vector>

#include "../host/nms.h"
#include "../nms_order.h"
#include "nms_cpu.h"

namespace polarstream {
namespace {

at::Tensor to_tensor(const std::vector<int64_t>& v, const at::TensorOptions& options) {
  at::Tensor t = at::empty({static_cast<int64_t>(v.size())}, options.dtype(at::kLong));
  std::copy(v.begin(), v.end(), t.data_ptr<int64_t>());
  return t;
}

constexpr int64_t kBlock = 64;                        // candidates resolved serially at a time
constexpr int64_t kParallelPairs = int64_t(1) << 16;  // overlaps that pay for a parallel region

// Greedy NMS over boxes in visiting order: the positions of the kept boxes, at most cap of them.
// Positions before `protect` are never suppressed; labels, unless empty, must match to suppress.
// Candidates go in blocks of kBlock: a block's survivors are found serially (earlier blocks have
// already suppressed what they overlap), then they suppress the later candidates in one pass,
// parallel when it holds enough pairs. So there is at most one parallel region per block, and the
// decisions are those of visiting the boxes one by one.
template <typename acc_t>
std::vector<int64_t> greedy_keep(const std::vector<geometry::Box<acc_t>>& boxes,
                                 const std::vector<int64_t>& labels, int64_t protect,
                                 acc_t threshold, int64_t cap) {
  const int64_t total = static_cast<int64_t>(boxes.size());
  const auto suppresses = [&](int64_t kept, int64_t t) {
    return (labels.empty() || labels[kept] == labels[t]) &&
           geometry::overlap(boxes[kept], boxes[t], false) > threshold;
  };
  std::vector<char> suppressed(total, 0);
  std::vector<int64_t> keep;
  for (int64_t start = 0; start < total && static_cast<int64_t>(keep.size()) < cap;
       start += kBlock) {
    const int64_t end = std::min(start + kBlock, total);
    const size_t block_first = keep.size();
    for (int64_t r = start; r < end && static_cast<int64_t>(keep.size()) < cap; ++r) {
      const bool lost = r >= protect && (suppressed[r] ||
                                         std::any_of(keep.begin() + block_first, keep.end(),
                                                     [&](int64_t k) { return suppresses(k, r); }));
      if (!lost) keep.push_back(r);
    }
    const std::vector<int64_t> block(keep.begin() + block_first, keep.end());
    if (block.empty() || static_cast<int64_t>(keep.size()) == cap) continue;
    const int64_t grain = std::max<int64_t>(1, kParallelPairs / static_cast<int64_t>(block.size()));
    at::parallel_for(std::max(end, protect), total, grain, [&](int64_t begin, int64_t stop) {
      for (int64_t t = begin; t < stop; ++t) {
        if (suppressed[t]) continue;
        suppressed[t] = std::any_of(block.begin(), block.end(),
                                    [&](int64_t k) { return suppresses(k, t); });
      }
    });
  }
  return keep;
}

template <typename scalar_t>
NmsOutputs run(const at::Tensor* box_sets[2], const at::Tensor* score_sets[2],
               const at::Tensor* label_sets[2], double iou_threshold, bool fixed, int64_t cap,
               bool split) {
  using acc_t = at::opmath_type<scalar_t>;
  const int64_t first = box_sets[0]->size(0);
  const int64_t total = first + box_sets[1]->size(0);
  const bool class_aware = label_sets[0] != nullptr;

  std::vector<geometry::Box<acc_t>> box(total);
  std::vector<uint64_t> key(total);
  std::vector<int64_t> label(class_aware ? total : 0);
  for (int s = 0; s < 2; ++s) {
    const int64_t base = s == 0 ? 0 : first;
    const at::Tensor& bt = *box_sets[s];
    const BoxLayout layout = box_layout(bt);
    const scalar_t* bp = bt.data_ptr<scalar_t>();
    const scalar_t* sp = score_sets[s]->data_ptr<scalar_t>();
    const int64_t ss = score_sets[s]->stride(0);
    at::Tensor lt;
    if (class_aware) lt = label_sets[s]->to(at::kLong);
    for (int64_t i = 0; i < bt.size(0); ++i) {
      box[base + i] = load_box<acc_t>(bp, layout, i);
      key[base + i] = (fixed && s == 0) ? kFixedKey : score_key(static_cast<double>(sp[i * ss]));
      if (class_aware) label[base + i] = lt.data_ptr<int64_t>()[i * lt.stride(0)];
    }
  }

  std::vector<int64_t> order(total);
  std::iota(order.begin(), order.end(), int64_t(0));
  std::stable_sort(order.begin(), order.end(),
                   [&](int64_t a, int64_t b) { return key[a] > key[b]; });
  std::vector<geometry::Box<acc_t>> sorted(total);
  std::vector<int64_t> sorted_label(class_aware ? total : 0);
  for (int64_t r = 0; r < total; ++r) {
    sorted[r] = box[order[r]];
    if (class_aware) sorted_label[r] = label[order[r]];
  }

  // In fixed mode the state occupies the first `first` sorted positions and is never suppressed.
  const std::vector<int64_t> kept = greedy_keep<acc_t>(
      sorted, sorted_label, fixed ? first : 0, static_cast<acc_t>(iou_threshold), cap);
  std::vector<int64_t> keep(kept.size());
  for (size_t i = 0; i < kept.size(); ++i) keep[i] = order[kept[i]];

  const at::TensorOptions options = box_sets[1]->options();
  NmsOutputs out{to_tensor(keep, options), at::Tensor(), at::Tensor()};
  if (split) {
    std::vector<char> in_keep(total, 0);
    for (int64_t i : keep) in_keep[i] = 1;
    std::vector<int64_t> removed, added;
    for (int64_t i = 0; i < first; ++i) {
      if (!in_keep[i]) removed.push_back(i);
    }
    for (int64_t i = first; i < total; ++i) {
      if (in_keep[i]) added.push_back(i - first);
    }
    out.removed = to_tensor(removed, options);
    out.added = to_tensor(added, options);
  }
  return out;
}

}  // namespace

NmsOutputs nms_cpu(const at::Tensor& kept_boxes, const at::Tensor& kept_scores,
                   const c10::optional<at::Tensor>& kept_labels, const at::Tensor& boxes,
                   const at::Tensor& scores, const c10::optional<at::Tensor>& labels,
                   double iou_threshold, bool fixed, int64_t cap, bool split) {
  const at::Tensor* box_sets[2] = {&kept_boxes, &boxes};
  const at::Tensor* score_sets[2] = {&kept_scores, &scores};
  const at::Tensor* label_sets[2] = {kept_labels.has_value() ? &*kept_labels : nullptr,
                                     labels.has_value() ? &*labels : nullptr};
  NmsOutputs out;
  AT_DISPATCH_FLOATING_TYPES_AND2(at::kHalf, at::kBFloat16, boxes.scalar_type(), "nms_bev", [&] {
    out = run<scalar_t>(box_sets, score_sets, label_sets, iou_threshold, fixed, cap, split);
  });
  return out;
}

TORCH_LIBRARY_IMPL(polarstream, CPU, m) {
  m.impl("nms_bev", with_kernel<nms_bev, nms_cpu>);
  m.impl("stateful_nms", with_kernel<stateful_nms, nms_cpu>);
}

}  // namespace polarstream
