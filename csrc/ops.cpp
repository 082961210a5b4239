// Operator schemas of the polarstream library: the one place where every op is declared.
// Backends register implementations in csrc/cpu/ and csrc/cuda/; Python registers fake
// (meta) kernels and autograd formulas in polarstream/ops/.
#include <torch/library.h>

TORCH_LIBRARY(polarstream, m) {
  // Native ops I: polar dynamic scatter.
  m.def(
      "pillar_index(Tensor points, Tensor? batch, bool polar, float[] low, float[] high, "
      "int[] shape, float azimuth_offset) -> (Tensor coords, Tensor inverse, Tensor counts, "
      "Tensor order, Tensor offsets)");
  m.def("pillar_segments(Tensor inverse, SymInt num_pillars) -> (Tensor order, Tensor offsets)");
  m.def("segment_max(Tensor feats, Tensor order, Tensor offsets) -> (Tensor out, Tensor argmax)");
  m.def("segment_sum(Tensor feats, Tensor order, Tensor offsets) -> Tensor");
  m.def(
      "pillar_decorations(Tensor points, Tensor inverse, Tensor coords, Tensor order, "
      "Tensor offsets, bool polar, float[] low, float[] high, int[] shape, "
      "float azimuth_offset) -> Tensor");
  m.def(
      "scatter_to_canvas(Tensor pillar_feats, Tensor coords, SymInt batch_size, SymInt height, "
      "SymInt width, bool channels_last) -> Tensor");
}
