"""Native operators of polarstream (``torch.ops.polarstream``) with thin Python wrappers.

Every op has CPU and CUDA kernels and fake kernels for ``torch.compile`` / ``torch.export``.
The differentiable ones (dynamic scatter, decorations, canvas, context padding, stratified norm)
have autograd formulas; box decoding, point labels, box IoU, the NMS ops and the inference-only
segment ops (segment_max_to_canvas, segment_max_concat) have no gradient.
"""

from polarstream.ops._library import cuda_kernels_built
from polarstream.ops.box_iou_bev import box_iou_bev
from polarstream.ops.context_pad import (context_pad, fill_context_halo_, padded_buffer,
                                         padded_interior, sector_context_rows,
                                         store_sector_rows_, warped_rows)
from polarstream.ops.decode_boxes import DecodedBoxes, decode_boxes
from polarstream.ops.dynamic_scatter import (PillarSegments, dynamic_scatter, pillar_segments,
                                             segment_max_concat)
from polarstream.ops.grids import (PAPER_CARTESIAN_GRID, PAPER_POLAR_GRID, CartesianGrid, Grid,
                                   PolarGrid)
from polarstream.ops.heatmap_top_k import TopCells, heatmap_top_k
from polarstream.ops.mmcv_compat import box_iou_rotated, nms_rotated
from polarstream.ops.nms_bev import nms_bev
from polarstream.ops.pillar_decorations import RAW_CHANNELS, RELATIVE_CHANNELS, pillar_decorations
from polarstream.ops.pillar_index import PillarIndex, pillar_index
from polarstream.ops.pillar_index_bounded import BoundedPillarIndex, pillar_index_bounded
from polarstream.ops.point_labels import point_labels
from polarstream.ops.range_stratified_norm import range_stratified_norm
from polarstream.ops.scatter_to_canvas import scatter_to_canvas, segment_max_to_canvas
from polarstream.ops.sector_points import SectorPoints, sector_points
from polarstream.ops.stateful_nms import (StatefulNMS, StatefulNMSResult, StatefulNMSStep,
                                         stateful_nms)
from polarstream.ops.stateful_nms_bounded import (BoundedNMSState, BoundedNMSStep,
                                                 BoundedStatefulNMS, BoundedUpdate,
                                                 gather_nms_state, stateful_nms_bounded)

__all__ = [
    # grids and polar dynamic scatter
    "BoundedPillarIndex", "CartesianGrid", "Grid", "PAPER_CARTESIAN_GRID", "PAPER_POLAR_GRID",
    "PillarIndex", "PillarSegments", "PolarGrid", "RAW_CHANNELS", "RELATIVE_CHANNELS",
    "dynamic_scatter", "pillar_decorations", "pillar_index", "pillar_index_bounded",
    "pillar_segments", "point_labels", "scatter_to_canvas", "segment_max_concat",
    "segment_max_to_canvas",
    # context padding and range-stratified normalisation
    "context_pad", "fill_context_halo_", "padded_buffer", "padded_interior",
    "range_stratified_norm", "sector_context_rows", "store_sector_rows_", "warped_rows",
    # the sector step's points
    "SectorPoints", "sector_points",
    # decoding, rotated IoU and NMS
    "DecodedBoxes", "TopCells", "decode_boxes", "heatmap_top_k",
    "BoundedNMSState", "BoundedNMSStep", "BoundedStatefulNMS", "BoundedUpdate", "StatefulNMS",
    "StatefulNMSResult", "StatefulNMSStep", "box_iou_bev", "box_iou_rotated", "gather_nms_state",
    "nms_bev", "nms_rotated", "stateful_nms", "stateful_nms_bounded",
    "cuda_kernels_built",
]
