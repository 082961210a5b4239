#include "checks.h"

#include <ATen/ops/aminmax.h>
#include <ATen/ops/arange.h>
#include <ATen/ops/full.h>
#include <ATen/ops/stack.h>
#include <ATen/ops/zeros.h>
#include <c10/util/Exception.h>
#include <c10/util/safe_numerics.h>

#include <cmath>
#include <limits>
#include <tuple>
#include <vector>

namespace polarstream {

void check_dim(const at::Tensor& t, int64_t dim, const char* name) {
  TORCH_CHECK(t.dim() == dim, name, " must have ", dim, " dimensions, got shape ", t.sizes());
}

void check_floating(const at::Tensor& t, const char* name) {
  // the kernels' floating types (isFloatingType also holds for the float8 types)
  const at::ScalarType s = t.scalar_type();
  TORCH_CHECK(s == at::kHalf || s == at::kBFloat16 || s == at::kFloat || s == at::kDouble, name,
              " must be a floating point tensor (float16, bfloat16, float32 or float64), got ", s);
}

void check_dtype(const at::Tensor& t, at::ScalarType dtype, const char* name) {
  TORCH_CHECK(t.scalar_type() == dtype, name, " must be ", dtype, ", got ", t.scalar_type());
}

void check_integral(const at::Tensor& t, const char* name) {
  TORCH_CHECK(t.scalar_type() == at::kLong || t.scalar_type() == at::kInt, name,
              " must be int64 or int32, got ", t.scalar_type());
}

void check_same_device(const at::Tensor& a, const char* a_name, const at::Tensor& b,
                       const char* b_name) {
  TORCH_CHECK(a.device() == b.device(), a_name, " and ", b_name,
              " must be on the same device, got ", a.device(), " and ", b.device());
}

void check_segments(const at::Tensor& order, const at::Tensor& offsets) {
  check_dim(order, 1, "order");
  check_dim(offsets, 1, "offsets");
  check_dtype(order, at::kLong, "order");
  check_dtype(offsets, at::kLong, "offsets");
  TORCH_CHECK(offsets.size(0) >= 1, "offsets must have num_pillars + 1 >= 1 entries");
  check_same_device(order, "order", offsets, "offsets");
}

void check_points_and_index(const at::Tensor& points, int64_t columns, const char* names,
                            const at::Tensor& inverse, const at::Tensor& coords) {
  check_dim(points, 2, "points");
  TORCH_CHECK(points.size(1) >= columns, "points must have at least ", columns, " columns ",
              names, ", got ", points.size(1));
  check_floating(points, "points");
  check_dim(inverse, 1, "inverse");
  check_integral(inverse, "inverse");
  check_dim(coords, 2, "coords");
  check_integral(coords, "coords");
  check_same_device(points, "points", inverse, "inverse");
  check_same_device(points, "points", coords, "coords");
  TORCH_CHECK(coords.size(1) == 3, "coords must be [M, 3] (batch, row, col), got ",
              coords.sizes());
  TORCH_CHECK(inverse.size(0) == points.size(0), "inverse must have one entry per point: ",
              inverse.size(0), " for ", points.size(0), " points");
}

void check_segment_values(const at::Tensor& order, const at::Tensor& offsets, int64_t num_points,
                          const at::Tensor& inverse) {
  const int64_t m = offsets.size(0) - 1, total = order.size(0);
  const at::TensorOptions long_options = offsets.options();
  const at::Tensor zero = at::zeros({}, long_options);
  const at::Tensor minus_one = at::full({}, -1, long_options);
  const at::Tensor largest = at::full({}, std::numeric_limits<int64_t>::max(), long_options);
  // 0: first offset, 1: last offset, 2: smallest step, 3-4: range of the order entries inside
  // the segments, 5-6: inverse range.
  std::vector<at::Tensor> values = {offsets[0], offsets[m],
                                    m > 0 ? offsets.slice(0, 1).sub(offsets.slice(0, 0, m)).min()
                                          : zero};
  if (total == 0) {
    values.push_back(largest);
    values.push_back(minus_one);
  } else {
    const at::Tensor outside = at::arange(total, long_options).ge(offsets[m]);
    values.push_back(order.masked_fill(outside, std::numeric_limits<int64_t>::max()).min());
    values.push_back(order.masked_fill(outside, -1).max());
  }
  if (!inverse.defined() || inverse.numel() == 0) {
    values.push_back(zero);
    values.push_back(minus_one);
  } else {
    const auto [lo, hi] = at::aminmax(inverse.to(at::kLong));
    values.push_back(lo);
    values.push_back(hi);
  }
  const at::Tensor host = at::stack(values).cpu();
  const int64_t* v = host.data_ptr<int64_t>();
  TORCH_CHECK(v[0] == 0 && v[1] <= total,
              "offsets must start at 0 and end at most at order.size(0) = ", total, ", got ", v[0],
              " and ", v[1]);
  TORCH_CHECK(v[2] >= 0, "offsets must be non-decreasing");
  TORCH_CHECK(v[3] >= 0 && v[4] < num_points,
              "the order entries of the segments must be point indices in [0, ", num_points,
              "), got ", v[3] < 0 ? v[3] : v[4]);
  TORCH_CHECK(v[5] >= -1 && v[6] < m, "inverse must be -1 or in [0, ", m, "), got ",
              v[5] < -1 ? v[5] : v[6]);
}

void check_segment_reduce_args(const at::Tensor& feats, const at::Tensor& order,
                               const at::Tensor& offsets) {
  check_dim(feats, 2, "feats");
  check_floating(feats, "feats");
  check_segments(order, offsets);
  check_same_device(feats, "feats", order, "order");
}

void check_row_segment_args(const at::Tensor& feats, const at::Tensor& offsets) {
  check_dim(feats, 2, "feats");
  check_floating(feats, "feats");
  check_dim(offsets, 1, "offsets");
  check_dtype(offsets, at::kLong, "offsets");
  TORCH_CHECK(offsets.size(0) >= 1, "offsets must have num_pillars + 1 >= 1 entries");
  check_same_device(feats, "feats", offsets, "offsets");
}

void check_row_segment_values(const at::Tensor& offsets, int64_t num_rows) {
  const int64_t m = offsets.size(0) - 1;
  const at::Tensor smallest_step =
      m > 0 ? offsets.slice(0, 1).sub(offsets.slice(0, 0, m)).min() : at::zeros({}, offsets.options());
  const at::Tensor host = at::stack({offsets[0], offsets[m], smallest_step}).cpu();
  const int64_t* v = host.data_ptr<int64_t>();
  TORCH_CHECK(v[0] == 0 && v[1] <= num_rows,
              "offsets must start at 0 and end at most at feats.size(0) = ", num_rows, ", got ",
              v[0], " and ", v[1]);
  TORCH_CHECK(v[2] >= 0, "offsets must be non-decreasing");
}

void check_boxes(const at::Tensor& boxes, const char* name) {
  check_dim(boxes, 2, name);
  TORCH_CHECK(boxes.size(1) == 5 || boxes.size(1) == 7, name,
              " must be [N, 5] (x, y, l, w, yaw) or [N, 7] (x, y, z, l, w, h, yaw), got shape ",
              boxes.sizes());
  check_floating(boxes, name);
}

void check_scores(const at::Tensor& scores, const char* name, const at::Tensor& boxes,
                  const char* boxes_name) {
  check_dim(scores, 1, name);
  check_same_device(scores, name, boxes, boxes_name);
  TORCH_CHECK(scores.scalar_type() == boxes.scalar_type(), name, " must have the dtype of ",
              boxes_name, " (", boxes.scalar_type(), "), got ", scores.scalar_type());
  TORCH_CHECK(scores.size(0) == boxes.size(0), name, " must have one entry per box: ",
              boxes_name, " has ", boxes.size(0), " rows, ", name, " has ", scores.size(0));
}

void check_labels(const at::Tensor& labels, const char* name, const at::Tensor& boxes,
                  const char* boxes_name) {
  check_dim(labels, 1, name);
  check_integral(labels, name);
  check_same_device(labels, name, boxes, boxes_name);
  TORCH_CHECK(labels.size(0) == boxes.size(0), name, " must have one entry per box: ",
              boxes_name, " has ", boxes.size(0), " rows, ", name, " has ", labels.size(0));
}

void check_warped_rows_args(const at::Tensor& map, const char* map_name, const at::Tensor& rows,
                            const at::Tensor& ego, c10::ArrayRef<double> low,
                            c10::ArrayRef<double> high) {
  check_dim(map, 4, map_name);
  check_floating(map, map_name);
  check_dim(rows, 1, "rows");
  check_integral(rows, "rows");
  check_dim(ego, 2, "ego");
  check_floating(ego, "ego");
  check_same_device(map, map_name, rows, "rows");
  check_same_device(map, map_name, ego, "ego");
  TORCH_CHECK(ego.size(0) == map.size(0) && ego.size(1) == 3,
              "ego must be [B, 3] (dx, dy, dyaw) with B = ", map.size(0), ", got ", ego.sizes());
  TORCH_CHECK(low.size() == 2 && high.size() == 2,
              "low and high must be (range, azimuth) bounds of length 2, got ", low.size(), " and ",
              high.size());
  TORCH_CHECK(high[0] > low[0] && high[1] > low[1],
              "the grid bounds must satisfy high > low, got low = ", low, ", high = ", high);
}

void check_warped_rows_grid(c10::ArrayRef<double> low, c10::ArrayRef<double> high,
                            double azimuth_offset, int64_t height, int64_t width) {
  TORCH_CHECK(std::isfinite(low[0]) && std::isfinite(low[1]) && std::isfinite(high[0]) &&
                  std::isfinite(high[1]),
              "the grid bounds must be finite, got low = ", low, ", high = ", high);
  TORCH_CHECK(std::isfinite(azimuth_offset), "azimuth_offset must be finite, got ", azimuth_offset);
  if (height <= 0 || width <= 0) return;
  const double dr = (high[0] - low[0]) / static_cast<double>(width);
  const double dth = (high[1] - low[1]) / static_cast<double>(height);
  TORCH_CHECK(static_cast<float>(dr) > 0.0f, "the range cell size (high - low) / W = ", dr,
              " must be positive in float32");
  // Row coordinates reach H + pi / dtheta in magnitude and are converted to int64.
  TORCH_CHECK(static_cast<double>(height) + 3.141592653589793 / dth < 0x1p62, "the azimuth cell size ",
              "(high - low) / H = ", dth, " is too small: row coordinates would overflow int64");
}

void check_sector_index(const at::Tensor& sector, const at::Tensor& like) {
  TORCH_CHECK_VALUE(sector.scalar_type() == at::kLong && sector.numel() == 1,
                    "sector must be one int64 value, got ", sector.scalar_type(), " of shape ",
                    sector.sizes());
  check_same_device(like, "the maps", sector, "sector");
}

at::ScalarType stats_dtype(at::ScalarType input) {
  return input == at::kDouble ? at::kDouble : at::kFloat;
}

StrataGeometry strata_geometry(const at::Tensor& x, int64_t num_strata, int64_t num_groups,
                               int64_t stat_batches) {
  check_dim(x, 4, "x");
  check_floating(x, "x");
  StrataGeometry g;
  g.batch = x.size(0);
  g.channels = x.size(1);
  g.height = x.size(2);
  g.width = x.size(3);
  TORCH_CHECK(num_strata >= 1 && g.width % num_strata == 0,
              "num_strata must be positive and divide the width W = ", g.width, " of x, got ",
              num_strata);
  TORCH_CHECK(num_groups >= 1 && g.channels % num_groups == 0,
              "num_groups must be positive and divide the channels C = ", g.channels,
              " of x, got ", num_groups);
  TORCH_CHECK(stat_batches == 1 || stat_batches == g.batch,
              "statistics must be shared by the batch (1) or per sample (", g.batch, "), got ",
              stat_batches);
  g.strata = num_strata;
  g.band = g.width / num_strata;
  g.groups = num_groups;
  g.group_size = g.channels / num_groups;
  g.stat_batches = stat_batches;
  g.batches_per_stat = stat_batches == 0 ? 0 : g.batch / stat_batches;
  return g;
}

StrataGeometry strata_geometry_from_stats(const at::Tensor& x, const at::Tensor& mean,
                                          int64_t num_strata) {
  check_dim(mean, 3, "mean");
  check_dtype(mean, stats_dtype(x.scalar_type()), "mean");
  check_same_device(x, "x", mean, "mean");
  TORCH_CHECK(mean.size(1) == num_strata, "mean must be [Nb, num_strata, G] with num_strata = ",
              num_strata, ", got ", mean.sizes());
  TORCH_CHECK(mean.size(0) == 1 || (x.dim() >= 1 && mean.size(0) == x.size(0)),
              "mean must be [1 or B, S, G], got ", mean.sizes());
  return strata_geometry(x, num_strata, mean.size(2), mean.size(0));
}

void check_stats_like(const at::Tensor& t, const char* name, const StrataGeometry& g,
                      bool per_channel, at::ScalarType dtype, const at::Tensor& x) {
  const int64_t last = per_channel ? g.channels : g.groups;
  check_dtype(t, dtype, name);
  check_same_device(x, "x", t, name);
  TORCH_CHECK(t.dim() == 3 && t.size(0) == g.stat_batches && t.size(1) == g.strata &&
                  t.size(2) == last,
              name, " must be [", g.stat_batches, ", ", g.strata, ", ", last, "], got ", t.sizes());
}

GridSpec make_grid_spec(bool polar, c10::ArrayRef<double> low, c10::ArrayRef<double> high,
                        c10::IntArrayRef shape, double azimuth_offset) {
  TORCH_CHECK(low.size() == 3, "low must have 3 entries (u, v, z), got ", low.size());
  TORCH_CHECK(high.size() == 3, "high must have 3 entries (u, v, z), got ", high.size());
  TORCH_CHECK(shape.size() == 2, "shape must have 2 entries (rows, cols), got ", shape.size());
  TORCH_CHECK(shape[0] > 0 && shape[1] > 0, "shape must be positive, got ", shape);
  // Cell ids row * cols + col are int64 in every kernel.
  int64_t cells = 0;
  TORCH_CHECK(!c10::mul_overflows(shape[0], shape[1], &cells), "grid too large: rows * cols = ",
              shape[0], " * ", shape[1], " overflows int64");
  TORCH_CHECK(std::isfinite(azimuth_offset), "azimuth_offset must be finite");
  GridSpec g{};
  g.polar = polar;
  for (int i = 0; i < 3; ++i) {
    TORCH_CHECK(std::isfinite(low[i]) && std::isfinite(high[i]) && low[i] < high[i],
                "grid bounds must be finite with low < high, got low=", low, " high=", high);
    g.low[i] = low[i];
    g.high[i] = high[i];
  }
  TORCH_CHECK(!polar || low[0] >= 0.0, "a polar grid needs a non-negative range lower bound");
  g.rows = shape[0];
  g.cols = shape[1];
  g.cell[0] = (high[0] - low[0]) / static_cast<double>(g.cols);
  g.cell[1] = (high[1] - low[1]) / static_cast<double>(g.rows);
  g.azimuth_offset = azimuth_offset;
  return g;
}

}  // namespace polarstream
