// CPU kernel of polarstream::pillar_index_bounded: a dense count table over the cells, one pass
// over the cells that numbers the pillars up to the capacity, then the points placed in index
// order (so every pillar's points are ascending).
#include <ATen/Dispatch.h>
#include <ATen/Parallel.h>
#include <torch/library.h>

#include <algorithm>
#include <vector>

#include "../host/pillar_index_bounded.h"

namespace polarstream {
namespace {

template <typename scalar_t>
void pillar_keys(const at::Tensor& points, const at::Tensor& batch, const GridSpec& g,
                 int64_t batch_size, bool drop_non_finite, int64_t* keys) {
  const scalar_t* p = points.data_ptr<scalar_t>();
  const int64_t stride0 = points.stride(0), stride1 = points.stride(1), columns = points.size(1);
  const int64_t* b = batch.defined() ? batch.data_ptr<int64_t>() : nullptr;
  at::parallel_for(0, points.size(0), 2048, [&](int64_t begin, int64_t end) {
    for (int64_t i = begin; i < end; ++i) {
      keys[i] = g.row_key(p + i * stride0, stride1, columns, drop_non_finite, b ? b[i] : 0,
                          batch_size);
    }
  });
}

void pillar_index_bounded_cpu(const at::Tensor& points, const at::Tensor& batch,
                              const GridSpec& g, int64_t batch_size, bool drop_non_finite,
                              const BoundedPillarIndexBuffers& out) {
  const int64_t n = points.size(0);
  const int64_t capacity = out.counts.size(0);
  const int64_t cells = g.rows * g.cols;
  std::vector<int64_t> keys(n);
  AT_DISPATCH_FLOATING_TYPES_AND2(at::kHalf, at::kBFloat16, points.scalar_type(),
                                  "pillar_index_bounded", [&] {
                                    pillar_keys<scalar_t>(points, batch, g, batch_size, drop_non_finite,
                                                          keys.data());
                                  });
  // table[c]: the points of cell c, then the cell's pillar (-1: none, or beyond the capacity).
  std::vector<int32_t> table(batch_size * cells, 0);
  int64_t inside = 0;
  for (int64_t k : keys) {
    if (k >= 0) {
      ++table[k];
      ++inside;
    }
  }
  int32_t* coords = out.coords.data_ptr<int32_t>();
  int32_t* counts = out.counts.data_ptr<int32_t>();
  int64_t* offsets = out.offsets.data_ptr<int64_t>();
  std::vector<int64_t> cursor(capacity);
  int64_t num_pillars = 0, total_pillars = 0, slot = 0;
  for (int64_t c = 0; c < batch_size * cells; ++c) {
    const int32_t count = table[c];
    table[c] = -1;
    if (count == 0) continue;
    ++total_pillars;
    if (num_pillars == capacity) continue;
    table[c] = static_cast<int32_t>(num_pillars);
    coords[3 * num_pillars + 0] = static_cast<int32_t>(c / cells);
    coords[3 * num_pillars + 1] = static_cast<int32_t>((c % cells) / g.cols);
    coords[3 * num_pillars + 2] = static_cast<int32_t>(c % g.cols);
    counts[num_pillars] = count;
    offsets[num_pillars] = slot;
    cursor[num_pillars] = slot;
    slot += count;
    ++num_pillars;
  }
  const int64_t num_valid = slot;
  std::fill(coords + 3 * num_pillars, coords + 3 * capacity, -1);
  std::fill(counts + num_pillars, counts + capacity, 0);
  std::fill(offsets + num_pillars, offsets + capacity + 1, num_valid);
  int64_t* inverse = out.inverse.data_ptr<int64_t>();
  int64_t* order = out.order.data_ptr<int64_t>();
  for (int64_t i = 0; i < n; ++i) {
    const int32_t pid = keys[i] >= 0 ? table[keys[i]] : -1;
    inverse[i] = pid;
    if (pid >= 0) order[cursor[pid]++] = i;
  }
  std::fill(order + num_valid, order + n, -1);
  int64_t* stats = out.stats.data_ptr<int64_t>();
  stats[0] = num_pillars;
  stats[1] = num_valid;
  stats[2] = total_pillars - num_pillars;
  stats[3] = inside - num_valid;
}

}  // namespace

TORCH_LIBRARY_IMPL(polarstream, CPU, m) {
  m.impl("pillar_index_bounded", with_kernel<pillar_index_bounded, pillar_index_bounded_cpu>);
}

}  // namespace polarstream
