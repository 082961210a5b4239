// CPU kernel of polarstream::pillar_index: point -> pillar assignment with a stable counting sort.
#include <ATen/Dispatch.h>
#include <ATen/Parallel.h>
#include <ATen/ops/empty.h>
#include <torch/library.h>

#include <algorithm>
#include <numeric>
#include <vector>

#include "../host/pillar_index.h"

namespace polarstream {
namespace {

// Pillar key of every point: batch * rows * cols + row * cols + col, or -1 when dropped.
template <typename scalar_t>
std::vector<int64_t> point_keys(const at::Tensor& points, const at::Tensor& batch,
                                const GridSpec& g) {
  const int64_t n = points.size(0);
  const int64_t cells = g.rows * g.cols;
  std::vector<int64_t> keys(n);
  auto p = points.accessor<scalar_t, 2>();
  const int64_t* b = batch.defined() ? batch.data_ptr<int64_t>() : nullptr;
  at::parallel_for(0, n, 2048, [&](int64_t begin, int64_t end) {
    for (int64_t i = begin; i < end; ++i) {
      const int64_t cell = g.cell_of(static_cast<double>(p[i][0]), static_cast<double>(p[i][1]),
                                     static_cast<double>(p[i][2]));
      keys[i] = cell < 0 ? -1 : (b ? b[i] * cells : 0) + cell;
    }
  });
  return keys;
}

struct SortedPillars {
  std::vector<int64_t> pillar_keys;  // [M] ascending
  std::vector<int64_t> order;        // [N_valid] point indices grouped by pillar, ascending inside
  std::vector<int64_t> offsets;      // [M + 1]
};

// Stable counting sort over a dense table of cells: O(N + cells).
SortedPillars sort_dense(const std::vector<int64_t>& keys, int64_t num_cells) {
  std::vector<int64_t> cell_count(num_cells, 0);
  for (int64_t k : keys) {
    if (k >= 0) ++cell_count[k];
  }
  SortedPillars s;
  std::vector<int64_t>& cell_cursor = cell_count;  // reused: count -> first slot of the cell
  int64_t slot = 0;
  for (int64_t c = 0; c < num_cells; ++c) {
    const int64_t count = cell_count[c];
    if (count > 0) {
      s.pillar_keys.push_back(c);
      s.offsets.push_back(slot);
    }
    cell_cursor[c] = slot;
    slot += count;
  }
  s.offsets.push_back(slot);
  s.order.resize(slot);
  const int64_t n = static_cast<int64_t>(keys.size());
  for (int64_t i = 0; i < n; ++i) {
    if (keys[i] >= 0) s.order[cell_cursor[keys[i]]++] = i;
  }
  return s;
}

// Comparison sort for grids much larger than the point count: O(N log N).
SortedPillars sort_sparse(const std::vector<int64_t>& keys) {
  SortedPillars s;
  const int64_t n = static_cast<int64_t>(keys.size());
  for (int64_t i = 0; i < n; ++i) {
    if (keys[i] >= 0) s.order.push_back(i);
  }
  std::stable_sort(s.order.begin(), s.order.end(),
                   [&](int64_t a, int64_t b) { return keys[a] < keys[b]; });
  const int64_t valid = static_cast<int64_t>(s.order.size());
  for (int64_t j = 0; j < valid; ++j) {
    const int64_t k = keys[s.order[j]];
    if (j == 0 || k != s.pillar_keys.back()) {
      s.pillar_keys.push_back(k);
      s.offsets.push_back(j);
    }
  }
  s.offsets.push_back(valid);
  return s;
}

PillarIndexOutputs pillar_index_cpu(const at::Tensor& points, const at::Tensor& batch,
                                    const GridSpec& g, int64_t batch_size) {
  const int64_t n = points.size(0);
  const int64_t cells = g.rows * g.cols;
  std::vector<int64_t> keys;
  AT_DISPATCH_FLOATING_TYPES_AND2(at::kHalf, at::kBFloat16, points.scalar_type(), "pillar_index",
                                  [&] { keys = point_keys<scalar_t>(points, batch, g); });

  const int64_t num_cells = batch_size * cells;
  const SortedPillars s =
      num_cells <= 4 * n + (int64_t(1) << 20) ? sort_dense(keys, num_cells) : sort_sparse(keys);

  const int64_t m = static_cast<int64_t>(s.pillar_keys.size());
  const auto long_opts = points.options().dtype(at::kLong);
  at::Tensor coords = at::empty({m, 3}, points.options().dtype(at::kInt));
  at::Tensor counts = at::empty({m}, points.options().dtype(at::kInt));
  at::Tensor offsets = at::empty({m + 1}, long_opts);
  at::Tensor order = at::empty({static_cast<int64_t>(s.order.size())}, long_opts);
  at::Tensor inverse = at::empty({n}, long_opts);
  std::copy(s.offsets.begin(), s.offsets.end(), offsets.data_ptr<int64_t>());
  std::copy(s.order.begin(), s.order.end(), order.data_ptr<int64_t>());
  int32_t* c = coords.data_ptr<int32_t>();
  int32_t* cnt = counts.data_ptr<int32_t>();
  int64_t* inv = inverse.data_ptr<int64_t>();
  std::fill(inv, inv + n, -1);
  at::parallel_for(0, m, 1024, [&](int64_t begin, int64_t end) {
    for (int64_t pid = begin; pid < end; ++pid) {
      const int64_t key = s.pillar_keys[pid];
      c[3 * pid + 0] = static_cast<int32_t>(key / cells);
      c[3 * pid + 1] = static_cast<int32_t>((key % cells) / g.cols);
      c[3 * pid + 2] = static_cast<int32_t>(key % g.cols);
      cnt[pid] = static_cast<int32_t>(s.offsets[pid + 1] - s.offsets[pid]);
      for (int64_t j = s.offsets[pid]; j < s.offsets[pid + 1]; ++j) inv[s.order[j]] = pid;
    }
  });
  return {coords, inverse, counts, order, offsets};
}

}  // namespace

TORCH_LIBRARY_IMPL(polarstream, CPU, m) {
  m.impl("pillar_index", with_kernel<pillar_index, pillar_index_cpu>);
}

}  // namespace polarstream
