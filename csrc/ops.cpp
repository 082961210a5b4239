// Operator schemas of the polarstream library: the one place where every op is declared.
// Each op has one host function in csrc/host/ (argument checks and output allocation, shared by
// the backends); the backends in csrc/cpu/ and csrc/cuda/ register it bound to their kernels.
// Python registers fake (meta) kernels and autograd formulas in polarstream/ops/.
#include <torch/library.h>

TORCH_LIBRARY(polarstream, m) {
  // Native ops I: polar dynamic scatter.
  m.def(
      "pillar_index(Tensor points, Tensor? batch, bool polar, float[] low, float[] high, "
      "int[] shape, float azimuth_offset) -> (Tensor coords, Tensor inverse, Tensor counts, "
      "Tensor order, Tensor offsets)");
  m.def(
      "pillar_index_bounded(Tensor points, Tensor? batch, bool polar, float[] low, float[] high, "
      "int[] shape, float azimuth_offset, int batch_size, SymInt max_pillars, "
      "bool drop_non_finite=False) -> (Tensor coords, Tensor inverse, Tensor counts, "
      "Tensor order, Tensor offsets, Tensor stats)");
  m.def("pillar_segments(Tensor inverse, SymInt num_pillars) -> (Tensor order, Tensor offsets)");
  m.def(
      "segment_max(Tensor feats, Tensor order, Tensor offsets, bool check=True) -> (Tensor out, "
      "Tensor argmax)");
  m.def("segment_max_values(Tensor feats, Tensor order, Tensor offsets, bool check=True) -> Tensor");
  m.def(
      "segment_max_to_canvas(Tensor feats, Tensor? order, Tensor offsets, Tensor coords, "
      "SymInt batch_size, SymInt height, SymInt width, bool channels_last, bool check=True) -> "
      "Tensor");
  m.def("segment_sum(Tensor feats, Tensor order, Tensor offsets, bool check=True) -> Tensor");
  m.def("segment_max_concat(Tensor feats, Tensor offsets, bool check=True) -> Tensor");
  m.def(
      "pillar_decorations(Tensor points, Tensor inverse, Tensor coords, Tensor order, "
      "Tensor offsets, bool polar, float[] low, float[] high, int[] shape, "
      "float azimuth_offset, bool check=True, Tensor? rows=None) -> Tensor");
  m.def(
      "scatter_to_canvas(Tensor pillar_feats, Tensor coords, SymInt batch_size, SymInt height, "
      "SymInt width, bool channels_last, bool check=True) -> Tensor");

  // Native ops II: context-padded edge gather and range-stratified normalization.
  m.def("context_pad(Tensor x, Tensor? trailing, Tensor? leading, int pad_rows, int pad_cols) -> Tensor");
  m.def(
      "fill_context_halo_(Tensor(a!) padded, Tensor? trailing, Tensor? leading, int pad_rows, "
      "int pad_cols, Tensor? relu_input=None, Tensor? relu_bias=None) -> ()");
  m.def(
      "warped_rows(Tensor prev_map, Tensor rows, Tensor ego, float[] low, float[] high, "
      "float azimuth_offset) -> Tensor");
  m.def(
      "warped_rows_backward(Tensor grad, Tensor rows, Tensor ego, float[] low, float[] high, "
      "float azimuth_offset, SymInt height) -> Tensor");
  // The sector step's context state, every conv at once: the previous sweep's rows that pad a
  // sector (one launch per sector), and the store of its conv inputs (rows for the next sector
  // and the next sweep).
  m.def(
      "sector_context_rows(Tensor[] prev_maps, Tensor sector, Tensor ego, float[] low, "
      "float[] high, float azimuth_offset, int num_sectors, bool seam) -> Tensor[]");
  m.def(
      "store_sector_rows_(Tensor(a!)[] trailing, Tensor(b!)[] maps, Tensor[] inputs, "
      "Tensor sector) -> ()");
  // A sector's point buffer, staged for the step: its x, y in the sweep frame, and its points in
  // the sector's canonical frame, the rows past its count NaN.
  m.def(
      "sector_points(Tensor points, Tensor count, Tensor sector, Tensor rotations) -> "
      "(Tensor canonical, Tensor xy)");
  m.def(
      "range_stratified_norm_train(Tensor x, Tensor? weight, Tensor? bias, int num_strata, "
      "int num_groups, bool per_sample, float eps, bool relu) -> (Tensor out, Tensor mean, "
      "Tensor invstd, Tensor var)");
  m.def(
      "range_stratified_norm_apply(Tensor x, Tensor mean, Tensor invstd, Tensor? weight, "
      "Tensor? bias, int num_strata, bool relu) -> Tensor");
  m.def(
      "range_stratified_norm_backward_reduce(Tensor grad_out, Tensor x, Tensor mean, Tensor? out, "
      "int num_strata) -> (Tensor sum_dy, Tensor sum_dy_xmu)");
  m.def(
      "range_stratified_norm_backward_apply(Tensor grad_out, Tensor x, Tensor mean, Tensor? out, "
      "Tensor k_dy, Tensor k_x, Tensor k_c, int num_strata) -> Tensor");

  // Native ops III: rotated BEV IoU and NMS.
  m.def("box_iou_bev(Tensor boxes1, Tensor boxes2, bool aligned=False, bool iof=False) -> Tensor");
  m.def("nms_bev(Tensor boxes, Tensor scores, float iou_threshold, Tensor? labels=None) -> Tensor");
  m.def(
      "stateful_nms(Tensor kept_boxes, Tensor kept_scores, Tensor? kept_labels, Tensor boxes, "
      "Tensor scores, Tensor? labels, float iou_threshold, bool fixed, int? max_boxes=None) -> "
      "(Tensor keep, Tensor removed, Tensor added)");
  m.def(
      "stateful_nms_bounded(Tensor kept_boxes, Tensor kept_scores, Tensor? kept_labels, "
      "Tensor kept_count, Tensor boxes, Tensor scores, Tensor? labels, float score_threshold, "
      "float iou_threshold, bool fixed, Tensor cap) -> "
      "(Tensor keep, Tensor removed, Tensor added, Tensor counts)");
  m.def(
      "gather_nms_state(Tensor keep, Tensor removed, Tensor added, Tensor counts, "
      "Tensor kept_boxes, Tensor kept_extra, Tensor kept_scores, Tensor kept_labels, "
      "Tensor kept_ids, Tensor num_candidates, Tensor boxes, Tensor extra, Tensor scores, "
      "Tensor labels, float score_threshold, Tensor(a!) next_boxes, Tensor(b!) next_extra, "
      "Tensor(c!) next_scores, Tensor(d!) next_labels, Tensor(e!) next_ids, "
      "Tensor(f!) next_count, Tensor(g!) next_num_candidates) -> (Tensor added_ids, "
      "Tensor removed_ids)");

  // Native ops IV: the heads' outputs read out in one launch each: the heat map's best cells,
  // the detection candidates decoded into boxes, the segmentation labels of the points.
  m.def("heatmap_top_k(Tensor heatmap, int k) -> (Tensor scores, Tensor index)");
  m.def(
      "decode_boxes(Tensor flat, Tensor offset, Tensor height, Tensor size, Tensor rotation, "
      "Tensor velocity, Tensor centres, int sample, int num_classes, bool rotation_invariant, "
      "Tensor? frame=None, bool check=True) -> (Tensor boxes, Tensor velocities, "
      "Tensor labels)");
  m.def(
      "point_labels(Tensor points, Tensor inverse, Tensor coords, Tensor logits, Tensor? batch, "
      "bool polar, float[] low, float[] high, int[] shape, float azimuth_offset) -> Tensor");
}
