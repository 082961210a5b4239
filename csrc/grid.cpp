#include "grid.h"

#include <c10/util/Exception.h>

namespace polarstream {

GridSpec make_grid_spec(
    bool polar,
    c10::ArrayRef<double> low,
    c10::ArrayRef<double> high,
    c10::IntArrayRef shape,
    double azimuth_offset) {
  TORCH_CHECK(low.size() == 3, "low must have 3 entries (u, v, z), got ", low.size());
  TORCH_CHECK(high.size() == 3, "high must have 3 entries (u, v, z), got ", high.size());
  TORCH_CHECK(shape.size() == 2, "shape must have 2 entries (rows, cols), got ", shape.size());
  TORCH_CHECK(shape[0] > 0 && shape[1] > 0, "shape must be positive, got ", shape);
  TORCH_CHECK(std::isfinite(azimuth_offset), "azimuth_offset must be finite");
  GridSpec g{};
  g.polar = polar;
  for (int i = 0; i < 3; ++i) {
    TORCH_CHECK(
        std::isfinite(low[i]) && std::isfinite(high[i]) && low[i] < high[i],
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
