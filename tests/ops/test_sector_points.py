"""sector_points against the torch sequence it replaces in the static step (mask past the
count, the rotation by a device table's cos / sin) bit for bit, and against a float64 NumPy
reference: random counts and sectors, NaN / inf in every column, clamped count and sector, bad
arguments, opcheck, CUDA against CPU with nothing read back."""

import math

import numpy as np
import pytest
import torch
from hypothesis import given, settings, strategies as st

from devices import DEVICES, requires_cuda
from polarstream import ops
from polarstream.data.sectors import rotate_xy_by, sector_angle


def rotation_table(num_sectors):
    """[S, 5] float64 as the static mode keeps it: cos, sin into each canonical frame, back, angle."""
    angles = [sector_angle(s, num_sectors) for s in range(num_sectors)]
    return torch.tensor([[math.cos(-a), math.sin(-a), math.cos(a), math.sin(a), a]
                         for a in angles], dtype=torch.float64)


def torch_sequence(points, count, sector, rotations):
    """The operations the op replaced (streaming/static_sector.py)."""
    rows = torch.arange(points.shape[0], device=points.device).unsqueeze(1)
    masked = torch.where(rows < count, points, float("nan"))
    rotation = rotations.index_select(0, sector.reshape(1))[0]
    cos, sin = rotation[:2].to(points.dtype).unbind()
    canonical = torch.cat((rotate_xy_by(masked[:, :2], cos, sin), masked[:, 2:]), 1)
    return canonical, masked[:, :2]


def random_points(rng, n, columns, dtype, special):
    values = rng.uniform(-60, 60, (n, columns))
    if special:
        mask = rng.random((n, columns))
        values[mask < 0.05] = np.nan
        values[(mask >= 0.05) & (mask < 0.08)] = np.inf
        values[(mask >= 0.08) & (mask < 0.1)] = -np.inf
        values[(mask >= 0.1) & (mask < 0.12)] = 1e30
    return torch.from_numpy(values).to(dtype)


def run(points, count, sector, rotations, device):
    return ops.sector_points(points.to(device), torch.tensor(count, device=device),
                             torch.tensor(sector, device=device), rotations.to(device))


@pytest.mark.parametrize("device", DEVICES)
@settings(max_examples=40, deadline=None, database=None)
@given(n=st.integers(0, 300), columns=st.integers(2, 7), count=st.integers(-3, 320),
       sectors=st.sampled_from([1, 4, 32]), sector=st.integers(-2, 40), special=st.booleans(),
       dtype=st.sampled_from([torch.float32, torch.float64]), seed=st.integers(0, 2**32 - 1))
def test_equals_the_torch_sequence_bit_for_bit(device, n, columns, count, sectors, sector,
                                               special, dtype, seed):
    rng = np.random.default_rng(seed)
    points = random_points(rng, n, columns, dtype, special)
    rotations = rotation_table(sectors)
    got = run(points, count, sector, rotations, device)
    # the op clamps count and sector; the sequence is given them in range
    want = torch_sequence(points, torch.tensor(min(max(count, 0), n)),
                          torch.tensor(min(max(sector, 0), sectors - 1)), rotations)
    assert got.canonical.dtype == dtype and got.canonical.shape == (n, columns)
    assert got.xy.shape == (n, 2) and got.canonical.is_contiguous()
    torch.testing.assert_close(got.canonical.cpu(), want[0], rtol=0, atol=0, equal_nan=True)
    torch.testing.assert_close(got.xy.cpu(), want[1], rtol=0, atol=0, equal_nan=True)


def test_matches_a_float64_reference(rng):
    points = random_points(rng, 500, 5, torch.float64, special=True)
    rotations = rotation_table(8)
    got = ops.sector_points(points, torch.tensor(400), torch.tensor(3), rotations)
    c, s = rotations[3, 0].item(), rotations[3, 1].item()
    values = points.numpy()
    with np.errstate(invalid="ignore"):  # inf - inf
        rotated = np.column_stack((c * values[:, 0] - s * values[:, 1],
                                   s * values[:, 0] + c * values[:, 1], values[:, 2:]))
    want = np.where((np.arange(500) < 400)[:, None], rotated, np.nan)
    np.testing.assert_allclose(got.canonical.numpy(), want, rtol=1e-15, atol=1e-12)
    assert np.isnan(got.xy.numpy()[400:]).all()
    np.testing.assert_array_equal(got.xy.numpy()[:400], values[:400, :2])
    # a non-finite intensity keeps its row's finite coordinates (the point labels read them)
    row = np.flatnonzero(np.isfinite(values[:400, :2]).all(1) & ~np.isfinite(values[:400, 2:]).all(1))[0]
    assert np.isfinite(got.canonical.numpy()[row, :2]).all()


def test_non_contiguous_points(rng):
    points = random_points(rng, 200, 5, torch.float32, special=True)
    strided = torch.stack((points, points), -1)[..., 0]
    assert not strided.is_contiguous()
    rotations = rotation_table(4)
    got = ops.sector_points(strided, torch.tensor(150), torch.tensor(2), rotations)
    want = ops.sector_points(points, torch.tensor(150), torch.tensor(2), rotations)
    torch.testing.assert_close(got.canonical, want.canonical, rtol=0, atol=0, equal_nan=True)


def test_bad_arguments_raise_clear_errors():
    points, rotations = torch.zeros(10, 5), rotation_table(4)
    count, sector = torch.tensor(5), torch.tensor(1)
    for args, message in (
            ((points.half(), count, sector, rotations), "points must be float32 or float64"),
            ((points[:, :1], count, sector, rotations), "at least 2 columns"),
            ((points[0], count, sector, rotations), "points must have 2 dimensions"),
            ((points, count.int(), sector, rotations), "count must be one int64 value"),
            ((points, torch.tensor([1, 2]), sector, rotations), "count must be one int64 value"),
            ((points, count, sector.float(), rotations), "sector must be one int64 value"),
            ((points, count, sector, rotations.float()), "rotations must be Double"),
            ((points, count, sector, rotations[:, :1]), r"rotations must be \[S >= 1, >= 2\]"),
            ((points, count, sector, rotations[:0]), r"rotations must be \[S >= 1, >= 2\]")):
        with pytest.raises((ValueError, RuntimeError), match=message):
            ops.sector_points(*args)


@pytest.mark.parametrize("device", DEVICES)
def test_opcheck(rng, device):
    # every row counted and finite: opcheck compares outputs without equal_nan
    points = random_points(rng, 64, 5, torch.float32, special=False).to(device)
    torch.library.opcheck(torch.ops.polarstream.sector_points.default,
                          (points, torch.tensor(64, device=device), torch.tensor(3, device=device),
                           rotation_table(8).to(device)))


@requires_cuda
def test_cuda_reads_nothing_back(rng):
    points = random_points(rng, 60000, 5, torch.float32, special=True).cuda()
    args = (points, torch.tensor(50000, device="cuda"), torch.tensor(5, device="cuda"),
            rotation_table(8).cuda())
    want = ops.sector_points(*(t.cpu() for t in args))
    torch.cuda.synchronize()
    torch.cuda.set_sync_debug_mode("error")
    try:
        got = ops.sector_points(*args)
    finally:
        torch.cuda.set_sync_debug_mode("default")
    torch.testing.assert_close(got.canonical.cpu(), want.canonical, rtol=0, atol=0, equal_nan=True)
    torch.testing.assert_close(got.xy.cpu(), want.xy, rtol=0, atol=0, equal_nan=True)
