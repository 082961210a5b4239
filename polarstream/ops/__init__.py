"""Native operators of polarstream (``torch.ops.polarstream``) with thin Python wrappers.

Every op has CPU and CUDA kernels, fake kernels for ``torch.compile`` / ``torch.export`` and,
where it has float outputs, an autograd formula.
"""

from polarstream.ops._library import cuda_kernels_built
from polarstream.ops.canvas import scatter_to_canvas
from polarstream.ops.decorations import RAW_CHANNELS, RELATIVE_CHANNELS, pillar_decorations
from polarstream.ops.dynamic_scatter import PillarSegments, dynamic_scatter, pillar_segments
from polarstream.ops.grids import (PAPER_CARTESIAN_GRID, PAPER_POLAR_GRID, CartesianGrid, Grid,
                                   PolarGrid)
from polarstream.ops.pillar_index import PillarIndex, pillar_index

__all__ = [
    "CartesianGrid", "Grid", "PAPER_CARTESIAN_GRID", "PAPER_POLAR_GRID", "PillarIndex",
    "PillarSegments", "PolarGrid", "RAW_CHANNELS", "RELATIVE_CHANNELS", "cuda_kernels_built",
    "dynamic_scatter", "pillar_decorations", "pillar_index", "pillar_segments",
    "scatter_to_canvas",
]
