// Argument checks shared by several ops' host functions; each message names the offending
// argument. Checks of a single op live in its host file (csrc/host/<op>.cpp).
#pragma once

#include <ATen/core/Tensor.h>
#include <c10/util/ArrayRef.h>

#include <cstdint>

#include "../grid.h"
#include "../stratified_norm.h"

namespace polarstream {

void check_dim(const at::Tensor& t, int64_t dim, const char* name);
void check_floating(const at::Tensor& t, const char* name);
void check_dtype(const at::Tensor& t, at::ScalarType dtype, const char* name);
// int64 or int32.
void check_integral(const at::Tensor& t, const char* name);
void check_same_device(const at::Tensor& a, const char* a_name, const at::Tensor& b,
                       const char* b_name);

// Shapes and dtypes of the CSR pillar segments (order [P], offsets [M + 1], int64).
void check_segments(const at::Tensor& order, const at::Tensor& offsets);

// Points [N, >= columns] (floating; `names` lists the leading columns for the message, e.g.
// "(x, y, z)") and their pillar index on the same device: inverse [N] and coords [M, 3], both
// int32 / int64.
void check_points_and_index(const at::Tensor& points, int64_t columns, const char* names,
                            const at::Tensor& inverse, const at::Tensor& coords);

// Values of the segments, checked on any device with one read-back: offsets start at 0, end at
// most at order.size(0) and never decrease; the order entries inside the segments (positions
// before offsets[M]) are point indices in [0, num_points), the entries after them are not read;
// inverse, when defined, holds -1 or pillar indices in [0, M).
void check_segment_values(const at::Tensor& order, const at::Tensor& offsets, int64_t num_points,
                          const at::Tensor& inverse = at::Tensor());

// Arguments of segment_max / segment_sum: feats [N, C] (floating) and the segments.
void check_segment_reduce_args(const at::Tensor& feats, const at::Tensor& order,
                               const at::Tensor& offsets);

// Arguments of the segment ops over rows already grouped by segment (no order): feats [N, C]
// (floating) and offsets [M + 1] (int64) on its device; pillar p owns rows [offsets[p],
// offsets[p + 1]).
void check_row_segment_args(const at::Tensor& feats, const at::Tensor& offsets);

// Values of such offsets, with one read-back: they start at 0, never decrease and end at most at
// num_rows.
void check_row_segment_values(const at::Tensor& offsets, int64_t num_rows);

// Box tensors [N, 5] (x, y, l, w, yaw) or [N, 7] (x, y, z, l, w, h, yaw) of a floating dtype.
void check_boxes(const at::Tensor& boxes, const char* name);
// Scores [N] of the dtype and device of their boxes.
void check_scores(const at::Tensor& scores, const char* name, const at::Tensor& boxes,
                  const char* boxes_name);
// Labels [N] (int32 / int64) on the device of their boxes.
void check_labels(const at::Tensor& labels, const char* name, const at::Tensor& boxes,
                  const char* boxes_name);

// Arguments of warped_rows (map = prev_map) and of its backward (map = grad): map [B, C, H, W],
// rows [R] (int32 / int64), ego [B, 3] and the (range, azimuth) bounds low < high.
void check_warped_rows_args(const at::Tensor& map, const char* map_name, const at::Tensor& rows,
                            const at::Tensor& ego, c10::ArrayRef<double> low,
                            c10::ArrayRef<double> high);
// The polar grid of warped_rows' map (height H rows, width W columns): finite bounds and offset,
// cells of positive size in float32 too, and azimuth cells large enough that every row coordinate
// H + pi / dtheta fits int64.
void check_warped_rows_grid(c10::ArrayRef<double> low, c10::ArrayRef<double> high,
                            double azimuth_offset, int64_t height, int64_t width);

// A sector index: one int64 value (any shape of one element) on the device of `like`.
void check_sector_index(const at::Tensor& sector, const at::Tensor& like);

// Statistics and accumulation dtype of the range-stratified norm ops: float64 for float64 inputs,
// float32 otherwise.
at::ScalarType stats_dtype(at::ScalarType input);
// Geometry of x [B, C, H, W] cut into num_strata bands with num_groups channel groups and
// stat_batches (1 or B) statistics per (band, group), checked.
StrataGeometry strata_geometry(const at::Tensor& x, int64_t num_strata, int64_t num_groups,
                               int64_t stat_batches);
// Geometry of the ops that receive statistics mean [Nb, S, G].
StrataGeometry strata_geometry_from_stats(const at::Tensor& x, const at::Tensor& mean,
                                          int64_t num_strata);
// Checks a tensor with the layout of the statistics ([Nb, S, G], or [Nb, S, C] when per_channel).
void check_stats_like(const at::Tensor& t, const char* name, const StrataGeometry& g,
                      bool per_channel, at::ScalarType dtype, const at::Tensor& x);

// The grid of the schema arguments (polar, low, high, shape, azimuth_offset), checked; its cell
// count rows * cols fits int64.
GridSpec make_grid_spec(bool polar, c10::ArrayRef<double> low, c10::ArrayRef<double> high,
                        c10::IntArrayRef shape, double azimuth_offset);

}  // namespace polarstream
