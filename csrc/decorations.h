// Per-point pillar decorations shared by the CPU and CUDA kernels (DESIGN.md §2.5).
//
// Output row of a point with E extra columns (points = x, y, z, extra...), 14 + E channels:
//   [r, theta, z, x, y, extra..., x - mean_x, y - mean_y, z - mean_z, x - centre_x, y - centre_y,
//    r - mean_r, theta - mean_theta, r - centre_r, theta - centre_theta]
// theta is measured in the grid frame (atan2(y, x) - azimuth_offset); x, y stay in the points'
// frame and the Cartesian pillar centre is expressed there too. The nine pillar-relative channels
// are 0 for points outside the grid. The means of a pillar that lists no point are 0.
#pragma once

#include "grid.h"

namespace polarstream {

constexpr int kPillarStats = 5;  // pillar means of x, y, z, r, theta
constexpr int kRelativeChannels = 9;

PS_HOST_DEVICE inline void polar_of(const GridSpec& g, double x, double y, double* r,
                                    double* theta) {
  *r = sqrt(x * x + y * y);
  *theta = atan2(y, x) - g.azimuth_offset;
}

// Pillar centre in both coordinate systems: Cartesian (points' frame) and polar (grid frame).
PS_HOST_DEVICE inline void pillar_centre(const GridSpec& g, int64_t row, int64_t col, double* cx,
                                         double* cy, double* cr, double* ctheta) {
  double u, v;
  g.cell_centre(row, col, &u, &v);
  if (g.polar) {
    *cr = u;
    *ctheta = v;
    *cx = u * cos(v + g.azimuth_offset);
    *cy = u * sin(v + g.azimuth_offset);
  } else {
    *cx = u;
    *cy = v;
    polar_of(g, u, v, cr, ctheta);
  }
}

// Writes the 5 raw channels (r, theta, z, x, y) to `raw` and the 9 pillar-relative channels to
// `rel`. `mean` holds the pillar means (x, y, z, r, theta), or is null for a dropped point.
template <typename scalar_t>
PS_HOST_DEVICE inline void write_decorations(const GridSpec& g, double x, double y, double z,
                                             const double* mean, int64_t row, int64_t col,
                                             scalar_t* raw, scalar_t* rel) {
  double r, theta;
  polar_of(g, x, y, &r, &theta);
  raw[0] = static_cast<scalar_t>(r);
  raw[1] = static_cast<scalar_t>(theta);
  raw[2] = static_cast<scalar_t>(z);
  raw[3] = static_cast<scalar_t>(x);
  raw[4] = static_cast<scalar_t>(y);
  if (mean == nullptr) {
    for (int k = 0; k < kRelativeChannels; ++k) rel[k] = static_cast<scalar_t>(0);
    return;
  }
  double cx, cy, cr, ctheta;
  pillar_centre(g, row, col, &cx, &cy, &cr, &ctheta);
  rel[0] = static_cast<scalar_t>(x - mean[0]);
  rel[1] = static_cast<scalar_t>(y - mean[1]);
  rel[2] = static_cast<scalar_t>(z - mean[2]);
  rel[3] = static_cast<scalar_t>(x - cx);
  rel[4] = static_cast<scalar_t>(y - cy);
  rel[5] = static_cast<scalar_t>(r - mean[3]);
  rel[6] = static_cast<scalar_t>(theta - mean[4]);
  rel[7] = static_cast<scalar_t>(r - cr);
  rel[8] = static_cast<scalar_t>(theta - ctheta);
}

}  // namespace polarstream
