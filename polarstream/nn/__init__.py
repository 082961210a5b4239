"""``nn.Module``s built on polarstream's native ops."""

from polarstream.nn.band_affine_conv import BandAffineConv2d
from polarstream.nn.fold import fold_batch_norm, fold_into_conv
from polarstream.nn.range_stratified_conv import (BandConv2d, RangeStratifiedConv2d, band_conv,
                                                  dense_band_conv)
from polarstream.nn.range_stratified_norm import RangeStratifiedBatchNorm2d, RangeStratifiedGroupNorm

__all__ = ["BandAffineConv2d", "BandConv2d", "RangeStratifiedBatchNorm2d", "RangeStratifiedConv2d",
           "RangeStratifiedGroupNorm", "band_conv", "dense_band_conv", "fold_batch_norm",
           "fold_into_conv"]
