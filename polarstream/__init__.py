"""polarstream: streaming lidar 3D detection and segmentation on polar pillars (PolarStream).

Subpackages: ``polarstream.ops`` (native kernels), ``polarstream.data`` (datasets),
``polarstream.eval`` (nuScenes-devkit scoring).
"""

__version__ = "0.1.0"
