"""The sample index cache: exact JSON round trip, and files that are not our cache are never run."""

import glob
import os
import pickle

import numpy as np

from polarstream.data.index import build_index, load_index


def _assert_same(a, b):
    assert type(a) is type(b), (type(a), type(b))
    if isinstance(a, dict):
        assert a.keys() == b.keys()
        for key in a:
            _assert_same(a[key], b[key])
    elif isinstance(a, list):
        assert len(a) == len(b)
        for x, y in zip(a, b):
            _assert_same(x, y)
    elif isinstance(a, np.ndarray):
        assert a.dtype == b.dtype and a.shape == b.shape and np.array_equal(a, b)
    else:
        assert a == b


def test_cached_index_equals_the_built_one_exactly(tiny_dataroot, tiny_nusc, tmp_path):
    built = load_index(tiny_dataroot, 'v1.0-mini', 'mini_val', 3, str(tmp_path), tiny_nusc)
    cached = load_index(tiny_dataroot, 'v1.0-mini', 'mini_val', 3, str(tmp_path))
    _assert_same(built, cached)
    fresh = build_index(tiny_nusc, 'mini_val', 3)
    fresh['fingerprint'] = built['fingerprint']
    _assert_same(fresh, cached)


class _Payload:
    def __reduce__(self):
        return (os.system, ('touch ' + _Payload.marker,))


def test_a_crafted_cache_file_is_never_executed(tiny_dataroot, tiny_nusc, tmp_path):
    built = load_index(tiny_dataroot, 'v1.0-mini', 'mini_val', 2, str(tmp_path), tiny_nusc)
    (path,) = glob.glob(str(tmp_path / 'index' / '*'))
    _Payload.marker = str(tmp_path / 'executed')
    for crafted in (pickle.dumps({'fingerprint': built['fingerprint'], 'x': _Payload()}),
                    b'{"fingerprint": 1', b'[1, 2]', b'{"fingerprint": "other"}'):
        with open(path, 'wb') as f:
            f.write(crafted)
        again = load_index(tiny_dataroot, 'v1.0-mini', 'mini_val', 2, str(tmp_path), tiny_nusc)
        assert not os.path.exists(_Payload.marker)
        _assert_same(again, built)
