// CUDA kernel of polarstream::pillar_index_bounded, with no sort and no host read-back:
//   1. every point's pillar key, counted into a dense table of the cells (atomics);
//   2. two scans over the cells: the pillar number of every occupied cell, and its first slot;
//   3. one thread per cell writes the kept pillars, one thread finishes the counts;
//   4. the points are placed into their pillar's slots (atomics, any order), then one warp per
//      pillar writes them back ranked by index, so each pillar's points ascend as on the CPU.
#include <ATen/Dispatch.h>
#include <ATen/ops/empty.h>
#include <ATen/ops/zeros.h>
#include <torch/library.h>

#include <cub/device/device_scan.cuh>
#include <thrust/iterator/transform_iterator.h>

#include "../host/pillar_index_bounded.h"
#include "cuda_utils.cuh"

namespace polarstream {
namespace {

template <typename scalar_t>
__global__ void count_kernel(const scalar_t* __restrict__ points, int64_t n, int64_t stride0,
                             int64_t stride1, int64_t columns, bool drop_non_finite,
                             const int64_t* __restrict__ batch, GridSpec g, int64_t batch_size,
                             int64_t* __restrict__ keys, int32_t* __restrict__ table) {
  PS_CUDA_LOOP(i, n) {
    const int64_t key = g.row_key(points + i * stride0, stride1, columns, drop_non_finite,
                                  batch ? batch[i] : 0, batch_size);
    keys[i] = key;
    if (key >= 0) atomicAdd(table + key, 1);
  }
}

struct Occupied {
  __host__ __device__ int32_t operator()(int32_t count) const { return count > 0 ? 1 : 0; }
};

struct Widen {
  __host__ __device__ int64_t operator()(int32_t count) const { return count; }
};

// One thread per cell: the kept pillars' coords, counts and offsets; the cell of the first
// dropped pillar records where the kept points end.
__global__ void pillars_kernel(const int32_t* __restrict__ table,
                               const int32_t* __restrict__ pillar_of_cell,
                               const int64_t* __restrict__ cell_start, int64_t num_cells,
                               int64_t rows, int64_t cols, int64_t capacity,
                               int32_t* __restrict__ coords, int32_t* __restrict__ counts,
                               int64_t* __restrict__ offsets, int64_t* __restrict__ stats) {
  const int64_t cells = rows * cols;
  PS_CUDA_LOOP(c, num_cells) {
    if (table[c] == 0) continue;
    const int64_t pid = pillar_of_cell[c];
    if (pid < capacity) {
      coords[3 * pid + 0] = static_cast<int32_t>(c / cells);
      coords[3 * pid + 1] = static_cast<int32_t>((c % cells) / cols);
      coords[3 * pid + 2] = static_cast<int32_t>(c % cols);
      counts[pid] = table[c];
      offsets[pid] = cell_start[c];
    } else if (pid == capacity) {
      stats[1] = cell_start[c];
    }
  }
}

// One thread: stats = (pillars kept, points kept, pillars dropped, points dropped).
__global__ void stats_kernel(const int32_t* __restrict__ table,
                             const int32_t* __restrict__ pillar_of_cell,
                             const int64_t* __restrict__ cell_start, int64_t num_cells,
                             int64_t capacity, int64_t* __restrict__ stats) {
  const int64_t last = num_cells - 1;
  const int64_t total = pillar_of_cell[last] + (table[last] > 0 ? 1 : 0);
  const int64_t inside = cell_start[last] + table[last];
  const int64_t kept = total < capacity ? total : capacity;
  const int64_t valid = total > capacity ? stats[1] : inside;
  stats[0] = kept;
  stats[1] = valid;
  stats[2] = total - kept;
  stats[3] = inside - valid;
}

// The unused pillar rows and order entries, from the device-side counts.
__global__ void unused_kernel(const int64_t* __restrict__ stats, int64_t capacity, int64_t n,
                              int32_t* __restrict__ coords, int32_t* __restrict__ counts,
                              int64_t* __restrict__ offsets, int64_t* __restrict__ order) {
  const int64_t kept = stats[0], valid = stats[1];
  PS_CUDA_LOOP(i, (capacity + 1 > n ? capacity + 1 : n)) {
    if (i >= kept && i < capacity) {
      coords[3 * i + 0] = coords[3 * i + 1] = coords[3 * i + 2] = -1;
      counts[i] = 0;
    }
    if (i >= kept && i <= capacity) offsets[i] = valid;
    if (i >= valid && i < n) order[i] = -1;
  }
}

// Every point into a slot of its pillar (in any order) and its inverse; cursor is zeroed.
__global__ void place_kernel(const int64_t* __restrict__ keys,
                             const int32_t* __restrict__ pillar_of_cell,
                             const int64_t* __restrict__ cell_start, int64_t n, int64_t capacity,
                             int32_t* __restrict__ cursor, int64_t* __restrict__ placed,
                             int64_t* __restrict__ inverse) {
  PS_CUDA_LOOP(i, n) {
    const int64_t key = keys[i];
    const int64_t pid = key >= 0 ? pillar_of_cell[key] : -1;
    if (pid < 0 || pid >= capacity) {
      inverse[i] = -1;
      continue;
    }
    inverse[i] = pid;
    placed[cell_start[key] + atomicAdd(cursor + key, 1)] = i;
  }
}

// One warp per pillar: each point goes to its rank (the number of smaller indices) in the pillar.
__global__ void rank_kernel(const int64_t* __restrict__ placed,
                            const int64_t* __restrict__ offsets,
                            const int32_t* __restrict__ counts, int64_t capacity,
                            int64_t* __restrict__ order) {
  const int64_t warps = static_cast<int64_t>(gridDim.x) * (blockDim.x / 32);
  const int lane = threadIdx.x % 32;
  for (int64_t p = static_cast<int64_t>(blockIdx.x) * (blockDim.x / 32) + threadIdx.x / 32;
       p < capacity; p += warps) {
    const int64_t begin = offsets[p];
    const int32_t count = counts[p];
    for (int32_t j = lane; j < count; j += 32) {
      const int64_t value = placed[begin + j];
      int32_t rank = 0;
      for (int32_t k = 0; k < count; ++k) rank += placed[begin + k] < value ? 1 : 0;
      order[begin + rank] = value;
    }
  }
}

template <typename Input, typename Output>
size_t scan_bytes(Input input, Output output, int64_t items, cudaStream_t stream) {
  size_t bytes = 0;
  C10_CUDA_CHECK(cub::DeviceScan::ExclusiveSum(nullptr, bytes, input, output,
                                               static_cast<int>(items), stream));
  return bytes;
}

void pillar_index_bounded_cuda(const at::Tensor& points, const at::Tensor& batch,
                               const GridSpec& g, int64_t batch_size, bool drop_non_finite,
                               const BoundedPillarIndexBuffers& out) {
  const int64_t n = points.size(0);
  const int64_t capacity = out.counts.size(0);
  const int64_t num_cells = batch_size * g.rows * g.cols;
  cudaStream_t stream = c10::cuda::getCurrentCUDAStream();
  const auto opts = points.options();
  at::Tensor keys = at::empty({n}, opts.dtype(at::kLong));
  at::Tensor table = at::zeros({num_cells}, opts.dtype(at::kInt));
  at::Tensor pillar_of_cell = at::empty({num_cells}, opts.dtype(at::kInt));
  at::Tensor cell_start = at::empty({num_cells}, opts.dtype(at::kLong));
  at::Tensor placed = at::empty({n}, opts.dtype(at::kLong));
  int32_t* t = table.data_ptr<int32_t>();
  int32_t* pc = pillar_of_cell.data_ptr<int32_t>();
  int64_t* cs = cell_start.data_ptr<int64_t>();
  AT_DISPATCH_FLOATING_TYPES_AND2(at::kHalf, at::kBFloat16, points.scalar_type(),
                                  "pillar_index_bounded", [&] {
    count_kernel<scalar_t><<<blocks_for(n), kThreads, 0, stream>>>(
        points.data_ptr<scalar_t>(), n, points.stride(0), points.stride(1), points.size(1),
        drop_non_finite, batch.defined() ? batch.data_ptr<int64_t>() : nullptr, g, batch_size,
        keys.data_ptr<int64_t>(), t);
    C10_CUDA_KERNEL_LAUNCH_CHECK();
  });

  const auto occupied = thrust::make_transform_iterator(static_cast<const int32_t*>(t), Occupied());
  const auto widened = thrust::make_transform_iterator(static_cast<const int32_t*>(t), Widen());
  const size_t bytes = std::max(scan_bytes(occupied, pc, num_cells, stream),
                                scan_bytes(widened, cs, num_cells, stream));
  at::Tensor temp = at::empty({static_cast<int64_t>(bytes)}, opts.dtype(at::kByte));
  size_t used = bytes;
  C10_CUDA_CHECK(cub::DeviceScan::ExclusiveSum(temp.data_ptr(), used, occupied, pc,
                                               static_cast<int>(num_cells), stream));
  used = bytes;
  C10_CUDA_CHECK(cub::DeviceScan::ExclusiveSum(temp.data_ptr(), used, widened, cs,
                                               static_cast<int>(num_cells), stream));

  int32_t* coords = out.coords.data_ptr<int32_t>();
  int32_t* counts = out.counts.data_ptr<int32_t>();
  int64_t* offsets = out.offsets.data_ptr<int64_t>();
  int64_t* stats = out.stats.data_ptr<int64_t>();
  pillars_kernel<<<blocks_for(num_cells), kThreads, 0, stream>>>(
      t, pc, cs, num_cells, g.rows, g.cols, capacity, coords, counts, offsets, stats);
  C10_CUDA_KERNEL_LAUNCH_CHECK();
  stats_kernel<<<1, 1, 0, stream>>>(t, pc, cs, num_cells, capacity, stats);
  C10_CUDA_KERNEL_LAUNCH_CHECK();
  int64_t* order = out.order.data_ptr<int64_t>();
  unused_kernel<<<blocks_for(std::max(capacity + 1, n)), kThreads, 0, stream>>>(
      stats, capacity, n, coords, counts, offsets, order);
  C10_CUDA_KERNEL_LAUNCH_CHECK();
  C10_CUDA_CHECK(cudaMemsetAsync(t, 0, num_cells * sizeof(int32_t), stream));  // the cursors
  place_kernel<<<blocks_for(n), kThreads, 0, stream>>>(keys.data_ptr<int64_t>(), pc, cs, n,
                                                       capacity, t, placed.data_ptr<int64_t>(),
                                                       out.inverse.data_ptr<int64_t>());
  C10_CUDA_KERNEL_LAUNCH_CHECK();
  rank_kernel<<<blocks_for(capacity * 32), kThreads, 0, stream>>>(
      placed.data_ptr<int64_t>(), offsets, counts, capacity, order);
  C10_CUDA_KERNEL_LAUNCH_CHECK();
}

}  // namespace

TORCH_LIBRARY_IMPL(polarstream, CUDA, m) {
  m.impl("pillar_index_bounded", with_kernel<pillar_index_bounded, pillar_index_bounded_cuda>);
}

}  // namespace polarstream
