// Pillar grid description shared by the CPU and CUDA kernels (built by make_grid_spec in
// csrc/host/checks.h).
//
// A grid has a column axis u (range r for polar grids, x for Cartesian ones), a row axis v
// (azimuth theta = atan2(y, x) - azimuth_offset for polar grids, y for Cartesian ones) and a
// z slab. A point is inside when low <= value < high on all three axes (NaN is outside).
#pragma once

#include <cmath>
#include <cstdint>

#if defined(__CUDACC__)
#define PS_HOST_DEVICE __host__ __device__
#else
#define PS_HOST_DEVICE
#endif

namespace polarstream {

struct GridSpec {
  bool polar;
  double low[3];   // (u, v, z) lower bounds
  double high[3];  // (u, v, z) upper bounds, exclusive
  double cell[2];  // (u, v) cell sizes = (high - low) / cells
  int64_t rows;    // cells along v
  int64_t cols;    // cells along u
  double azimuth_offset;

  // Polar or Cartesian coordinates of a point in the grid frame: (u, v).
  PS_HOST_DEVICE inline void to_grid(double x, double y, double* u, double* v) const {
    if (polar) {
      // Compiled without FMA contraction on every backend (setup.py), so both round alike.
      *u = sqrt(x * x + y * y);
      *v = atan2(y, x) - azimuth_offset;
    } else {
      *u = x;
      *v = y;
    }
  }

  // Row-major cell id (row * cols + col) of a point, or -1 when the point is outside the grid.
  PS_HOST_DEVICE inline int64_t cell_of(double x, double y, double z) const {
    double u, v;
    to_grid(x, y, &u, &v);
    if (!(u >= low[0] && u < high[0] && v >= low[1] && v < high[1] && z >= low[2] &&
          z < high[2])) {
      return -1;
    }
    int64_t col = static_cast<int64_t>(floor((u - low[0]) / cell[0]));
    int64_t row = static_cast<int64_t>(floor((v - low[1]) / cell[1]));
    col = col < cols ? col : cols - 1;  // rounding just below the upper bound
    row = row < rows ? row : rows - 1;
    return row * cols + col;
  }

  // Key of a point's pillar in a dense table of batch_size * rows * cols cells (batch-major,
  // then row-major), or -1 when the point is outside the grid or its batch index is outside
  // [0, batch_size).
  PS_HOST_DEVICE inline int64_t pillar_key(double x, double y, double z, int64_t batch,
                                           int64_t batch_size) const {
    const int64_t cell = cell_of(x, y, z);
    if (cell < 0 || batch < 0 || batch >= batch_size) return -1;
    return batch * rows * cols + cell;
  }

  // pillar_key of a point row (x, y, z at row[0], row[stride], row[2 * stride]), or -1 also when
  // drop_non_finite and any of its `columns` values is not finite.
  template <typename scalar_t>
  PS_HOST_DEVICE inline int64_t row_key(const scalar_t* row, int64_t stride, int64_t columns,
                                        bool drop_non_finite, int64_t batch,
                                        int64_t batch_size) const {
    if (drop_non_finite) {
      for (int64_t k = 3; k < columns; ++k) {
        const double value = static_cast<double>(row[k * stride]);
        if (!(value - value == 0.0)) return -1;  // NaN or +-inf (x, y, z: cell_of drops them)
      }
    }
    return pillar_key(static_cast<double>(row[0]), static_cast<double>(row[stride]),
                      static_cast<double>(row[2 * stride]), batch, batch_size);
  }

  // Centre of a cell in the grid's own coordinates (u, v).
  PS_HOST_DEVICE inline void cell_centre(int64_t row, int64_t col, double* u, double* v) const {
    *u = low[0] + (static_cast<double>(col) + 0.5) * cell[0];
    *v = low[1] + (static_cast<double>(row) + 0.5) * cell[1];
  }
};

}  // namespace polarstream
