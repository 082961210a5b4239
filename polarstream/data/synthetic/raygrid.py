"""The rays of one lidar revolution in the frame of the cast, indexed by beam and azimuth for culling.

A revolution is a grid of A firings x B beams. For every beam the azimuths of its rays (in the
cast's frame) are kept sorted, so the rays of one beam inside an azimuth interval are one
searchsorted range, and the elevation range of every beam is known, so a solid only meets the beams
that can reach its height range.
"""
import numpy as np

_KEY_STRIDE = 8.0     # > 2 pi: beam b's sorted azimuths are stored as keys in [8 b - pi, 8 b + pi]


class RayGrid:
    """The rays of one revolution.

    :param directions: (3, R) unit directions (z up), R = firings * beams in firing order (ray
      f * beams + b is beam b of firing f), beams in increasing elevation.
    d: the directions (3, R) float64; d32: the same as float32.
    """

    def __init__(self, directions: np.ndarray, beams: int):
        self.size = directions.shape[1]
        firings = self.size // beams
        self.d = directions
        self.d32 = directions.astype(np.float32)
        by_beam = (directions[:2].reshape(2, firings, beams)).transpose(0, 2, 1)  # (2, B, A) views
        azimuth = np.ascontiguousarray(np.arctan2(by_beam[1], by_beam[0]))
        order = np.argsort(azimuth, axis=1, kind='stable')   # each row is a rotated sorted run
        keys = np.take_along_axis(azimuth, order, 1) + _KEY_STRIDE * np.arange(beams)[:, None]
        self._keys = keys.ravel()
        self._ray = (order * beams + np.arange(beams)[:, None]).ravel().astype(np.int32)
        dz = directions[2].reshape(firings, beams)
        # Monotone envelopes, so that beam ranges are found by searchsorted even if beams overlap.
        self._beam_max = np.maximum.accumulate(np.arcsin(np.clip(dz.max(axis=0), -1.0, 1.0)))
        self._beam_min = np.minimum.accumulate(np.arcsin(np.clip(dz.min(axis=0), -1.0, 1.0))[::-1])[::-1]

    def pairs(self, owner, az_lo, az_hi, el_lo, el_hi):
        """Rays that may meet a solid, as (ray, owner) pairs.

        One row per azimuth interval of a solid (Q rows): the rays whose azimuth lies in
        [az_lo, az_hi] (within [-pi, pi]; [-pi, pi] gives all) on every beam whose elevation
        range meets [el_lo, el_hi].
        :param owner: (Q,) int32 solid index of each row; az_lo, az_hi, el_lo, el_hi: (Q,) rad.
        :return: (ray (N,) int32 flat ray index, owner (N,) int32).
        """
        first = np.searchsorted(self._beam_max, el_lo, 'left')
        beams = np.maximum(np.searchsorted(self._beam_min, el_hi, 'right') - first, 0)
        base = _ranges(first, beams) * _KEY_STRIDE
        lo, hi, owner = (np.repeat(a, beams) for a in (az_lo, az_hi, owner))
        start = np.searchsorted(self._keys, base + lo, 'left')
        count = np.maximum(np.searchsorted(self._keys, base + hi, 'right') - start, 0)
        return self._ray[_ranges(start, count)], np.repeat(owner, count)


def _ranges(start, count):
    """Concatenated int32 ranges [start, start + count)."""
    offset = np.repeat((start - (np.cumsum(count) - count)).astype(np.int32), count)
    return offset + np.arange(offset.size, dtype=np.int32)
