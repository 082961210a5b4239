"""The sector step's context-state ops, every conv in one call: ``sector_context_rows`` is
``warped_rows`` per layer bit for bit (and the float64 NumPy reference), ``store_sector_rows_``
is the slicing copies per layer; random layers, layouts, strides and sectors on every run."""

import numpy as np
import pytest
import torch

from polarstream import ops
from devices import DEVICES, requires_cuda
from test_warped_rows import reference as warped_reference

BASE = ops.PolarGrid(range_bounds=(0.3, 12.0), shape=(64, 32))


def layer_grids(rng, num_sectors, layers):
    """Grids of ``layers`` convs at strides 1, 2, 4, ... of a base grid whose rows divide into
    ``num_sectors`` sectors at every stride."""
    height = num_sectors * 4 * 2 ** (layers - 1) * int(rng.integers(1, 3))
    width = 2 ** (layers - 1) * int(rng.integers(3, 9))
    base = ops.PolarGrid(range_bounds=BASE.range_bounds, shape=(height, width),
                         azimuth_offset=float(rng.uniform(-0.5, 0.5)))
    return [base.downsampled(2 ** k) for k in range(layers)]


def random_map(rng, shape, dtype, device, layout):
    """A ``shape`` tensor in a random layout: contiguous, channels_last or a strided view."""
    if layout == "strided":  # every other channel of a larger tensor
        b, c, h, w = shape
        return torch.randn(b, 2 * c, h, w + 3, dtype=dtype, device=device)[:, ::2, :, 1:w + 1]
    x = torch.randn(shape, dtype=dtype, device=device)
    return x.contiguous(memory_format=torch.channels_last) if layout == "channels_last" else x


def random_ego(rng, batch, device, nonfinite=False):
    ego = torch.tensor(np.column_stack([rng.uniform(-1.5, 1.5, (batch, 2)),
                                        rng.uniform(-0.2, 0.2, batch)]), device=device)
    if nonfinite:
        ego[int(rng.integers(batch)), int(rng.integers(3))] = float("nan")
    return ego


@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize("dtype", [torch.float32, torch.float64, torch.bfloat16])
@pytest.mark.parametrize("layout", ["contiguous", "channels_last", "strided"])
@pytest.mark.parametrize("seam", [False, True])
def test_context_rows_are_warped_rows_bit_for_bit(rng, device, dtype, layout, seam):
    num_sectors = int(rng.choice([1, 2, 4, 8]))
    layers = int(rng.integers(1, 5))
    grids = layer_grids(rng, num_sectors, layers)
    batch = int(rng.integers(1, 3))
    # channel counts below, at and past the CUDA kernel's groups of 8 channels a thread
    maps = [random_map(rng, (batch, int(rng.choice([1, 3, 5, 8, 13, 24])), *g.shape), dtype,
                       device, layout) for g in grids]
    sector = int(rng.integers(num_sectors))
    ego = random_ego(rng, batch, device, nonfinite=rng.random() < 0.25)
    got = ops.sector_context_rows(maps, torch.tensor(sector, device=device), ego, grids,
                                  num_sectors, seam)
    assert len(got) == layers
    for out, prev, grid in zip(got, maps, grids):
        h = grid.shape[0] // num_sectors
        rows = [(sector + 1) * h, -1][:2 if seam else 1]
        want = ops.warped_rows(prev, rows, ego, grid)
        assert out.shape == want.shape and out.dtype == dtype
        assert out.stride() == want.stride()
        torch.testing.assert_close(out, want, rtol=0, atol=0, equal_nan=True)


@pytest.mark.parametrize("device", DEVICES)
def test_context_rows_match_the_float64_reference(rng, device):
    num_sectors = 4
    grids = layer_grids(rng, num_sectors, 3)
    maps = [torch.randn(2, 3, *g.shape, dtype=torch.float64, device=device) for g in grids]
    ego = random_ego(rng, 2, device)
    sector = int(rng.integers(num_sectors))
    got = ops.sector_context_rows(maps, torch.tensor([sector], device=device), ego, grids,
                                  num_sectors, seam=True)
    for out, prev, grid in zip(got, maps, grids):
        rows = [(sector + 1) * grid.shape[0] // num_sectors, -1]
        want = warped_reference(prev.cpu().numpy(), rows, ego.cpu().numpy(), grid)
        np.testing.assert_allclose(out.cpu().numpy(), want, rtol=1e-9, atol=1e-9)


@pytest.mark.parametrize("device", DEVICES)
def test_more_layers_than_one_launch_takes(rng, device):
    """Past 16 layers the CUDA kernel runs in chunks; every layer still gets its rows."""
    grid = ops.PolarGrid(range_bounds=(0.3, 5.0), shape=(8, 6))
    maps = [torch.randn(1, int(rng.integers(1, 4)), 8, 6, device=device) for _ in range(21)]
    ego = random_ego(rng, 1, device)
    sector = torch.tensor(int(rng.integers(4)), device=device)
    got = ops.sector_context_rows(maps, sector, ego, [grid] * 21, 4, seam=True)
    for out, prev in zip(got, maps):
        want = ops.warped_rows(prev, [(int(sector) + 1) * 2, -1], ego, grid)
        torch.testing.assert_close(out, want, rtol=0, atol=0)
    trailing = [torch.zeros(1, m.shape[1], 1, 6, device=device) for m in maps]
    full = [torch.zeros_like(m) for m in maps]
    inputs = [torch.randn(1, m.shape[1], 2, 6, device=device) for m in maps]
    ops.store_sector_rows_(trailing, full, inputs, sector)
    s = int(sector)
    for t, m, x in zip(trailing, full, inputs):
        assert torch.equal(t, x[:, :, 1:]) and torch.equal(m[:, :, 2 * s:2 * s + 2], x)


def assert_store_writes_the_rows(rng, trailing, maps, inputs, num_sectors, device):
    """Stores ``inputs`` at a random sector: every layer's last row goes to its trailing rows
    and, with maps, the input to the sector's rows of its map, nothing else."""
    before = [m.clone() for m in maps]
    sector = int(rng.integers(num_sectors))
    ops.store_sector_rows_(trailing, maps, inputs, torch.tensor(sector, device=device))
    for k, x in enumerate(inputs):
        h = x.shape[2]
        assert torch.equal(trailing[k], x[:, :, h - 1:])
        if maps:
            want = before[k].clone()
            want[:, :, sector * h:(sector + 1) * h] = x
            assert torch.equal(maps[k], want)


@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize("dtype", [torch.float32, torch.float16, torch.float64])
@pytest.mark.parametrize("with_maps", [False, True])
def test_store_writes_the_rows_and_nothing_else(rng, device, dtype, with_maps):
    num_sectors = int(rng.choice([1, 3, 4, 32]))
    layers = int(rng.integers(1, 6))
    batch = int(rng.integers(1, 3))
    layouts = rng.choice(["contiguous", "channels_last", "strided"], size=3 * layers)
    shapes = [(batch, int(rng.integers(1, 6)), int(rng.integers(1, 5)), int(rng.integers(1, 9)))
              for _ in range(layers)]
    inputs = [random_map(rng, s, dtype, device, layouts[3 * k]) for k, s in enumerate(shapes)]
    trailing = [random_map(rng, (b, c, 1, w), dtype, device, layouts[3 * k + 1])
                for k, (b, c, h, w) in enumerate(shapes)]
    maps = ([random_map(rng, (b, c, num_sectors * h, w), dtype, device, layouts[3 * k + 2])
             for k, (b, c, h, w) in enumerate(shapes)] if with_maps else [])
    assert_store_writes_the_rows(rng, trailing, maps, inputs, num_sectors, device)


def unit_layout(rng, shape, dtype, device, layout):
    """A ``shape`` tensor for the store's 16-byte units: channels_last or contiguous, or one of
    them starting one element into its allocation (no aligned vectors)."""
    x = torch.randn(shape, dtype=dtype, device=device)
    fmt = torch.channels_last if layout.startswith("channels_last") else torch.contiguous_format
    if not layout.endswith("offset"):
        return x.contiguous(memory_format=fmt)
    view = x.new_zeros(x.numel() + 1).as_strided(shape, x.contiguous(memory_format=fmt).stride(),
                                                 1)
    view.copy_(x)
    return view


@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize("dtype", [torch.bfloat16, torch.float32, torch.float64])
def test_store_in_vectors_and_elements_writes_the_rows(rng, device, dtype):
    """Layers whose channels (channels_last) or columns (contiguous) make whole 16-byte vectors,
    mixed in one launch with layers that do not (odd sizes, an offset tensor, another layout),
    with empty layers and more than 16 layers: every layer gets its rows."""
    num_sectors = int(rng.choice([1, 4, 32]))
    layers = int(rng.integers(1, 21))
    batch = int(rng.integers(1, 3))
    shapes, layouts = [], []
    for _ in range(layers):
        c = int(rng.choice([0, 3, 8, 16, 24, 64]))
        w = int(rng.choice([1, 5, 8, 16]))
        shapes.append((batch, c, int(rng.integers(1, 4)), w))
        base = str(rng.choice(["channels_last", "contiguous"]))
        layout = [base] * 3  # input, trailing, map
        if rng.random() < 0.3:  # one of them in another layout
            layout[int(rng.integers(3))] = str(rng.choice([base + "_offset", "channels_last",
                                                           "contiguous"]))
        layouts.append(layout)
    inputs = [unit_layout(rng, s, dtype, device, ls[0]) for s, ls in zip(shapes, layouts)]
    trailing = [unit_layout(rng, (b, c, 1, w), dtype, device, ls[1])
                for (b, c, h, w), ls in zip(shapes, layouts)]
    maps = [unit_layout(rng, (b, c, num_sectors * h, w), dtype, device, ls[2])
            for (b, c, h, w), ls in zip(shapes, layouts)]
    assert_store_writes_the_rows(rng, trailing, maps, inputs, num_sectors, device)


def test_store_counts_its_writes_and_refuses_gradients():
    x = [torch.randn(1, 2, 3, 4)]
    trailing, maps = [torch.zeros(1, 2, 1, 4)], [torch.zeros(1, 2, 6, 4)]
    versions = trailing[0]._version, maps[0]._version
    ops.store_sector_rows_(trailing, maps, x, torch.tensor(1))
    assert trailing[0]._version > versions[0] and maps[0]._version > versions[1]
    with pytest.raises(RuntimeError, match="no gradient"):
        ops.store_sector_rows_(trailing, maps, [x[0].requires_grad_()], torch.tensor(1))
    grid = ops.PolarGrid(range_bounds=(0.3, 5.0), shape=(8, 6))
    with pytest.raises(RuntimeError, match="no gradient"):
        ops.sector_context_rows([torch.randn(1, 2, 8, 6, requires_grad=True)], torch.tensor(0),
                                torch.zeros(1, 3, dtype=torch.float64), [grid], 2)
    with torch.no_grad():  # without autograd the same calls run
        ops.store_sector_rows_(trailing, maps, x, torch.tensor(0))
        ops.sector_context_rows([torch.randn(1, 2, 8, 6, requires_grad=True)], torch.tensor(0),
                                torch.zeros(1, 3, dtype=torch.float64), [grid], 2)


def test_bad_arguments_raise_a_clear_error():
    grid = ops.PolarGrid(range_bounds=(0.3, 5.0), shape=(8, 6))
    maps, ego = [torch.randn(1, 2, 8, 6)], torch.zeros(1, 3, dtype=torch.float64)
    rows = ops.sector_context_rows
    with pytest.raises(ValueError, match="at least one map"):
        rows([], torch.tensor(0), ego, [], 2)
    with pytest.raises(ValueError, match="one grid per map"):
        rows(maps, torch.tensor(0), ego, [grid, grid], 2)
    with pytest.raises(ValueError, match=r"sector must lie in \[0, 2\)"):
        rows(maps, torch.tensor(2), ego, [grid], 2)
    with pytest.raises(ValueError, match="one int64 value"):
        rows(maps, torch.tensor(0.0), ego, [grid], 2)
    with pytest.raises(ValueError, match="one int64 value"):
        rows(maps, torch.tensor([0, 1]), ego, [grid], 2)
    with pytest.raises(ValueError, match="whole number of rows per sector"):
        rows(maps, torch.tensor(0), ego, [grid], 3)
    other = ops.PolarGrid(range_bounds=(0.3, 6.0), shape=(4, 3))
    with pytest.raises(ValueError, match="another extent"):
        rows(maps + [torch.randn(1, 2, 4, 3)], torch.tensor(0), ego, [grid, other], 2)
    with pytest.raises(ValueError, match="one dtype"):
        rows(maps + [torch.randn(1, 2, 4, 3, dtype=torch.float64)], torch.tensor(0), ego,
             [grid, grid.downsampled(2)], 2)
    with pytest.raises(RuntimeError, match="ego must be"):
        rows(maps, torch.tensor(0), torch.zeros(2, 3, dtype=torch.float64), [grid], 2)

    store = ops.store_sector_rows_
    x, t, m = torch.randn(1, 2, 3, 4), torch.zeros(1, 2, 1, 4), torch.zeros(1, 2, 6, 4)
    with pytest.raises(ValueError, match="at least one tensor"):
        store([], [], [], torch.tensor(0))
    with pytest.raises(ValueError, match="one tensor per input"):
        store([t, t], [m], [x], torch.tensor(0))
    with pytest.raises(ValueError, match="empty or hold one tensor per input"):
        store([t], [m, m], [x], torch.tensor(0))
    with pytest.raises(ValueError, match=r"trailing\[0\] must be \[B, C, 1, W\]"):
        store([torch.zeros(1, 2, 2, 4)], [m], [x], torch.tensor(0))
    with pytest.raises(ValueError, match=r"maps\[0\] must be \[B, C, n \* h, W\]"):
        store([t], [torch.zeros(1, 2, 7, 4)], [x], torch.tensor(0))
    with pytest.raises(ValueError, match=r"maps\[0\] must be"):
        store([t], [m.double()], [x], torch.tensor(0))
    with pytest.raises(ValueError, match=r"sector must lie in \[0, 2\)"):
        store([t], [m], [x], torch.tensor(-1))
    with pytest.raises(ValueError, match=r"inputs\[1\] is"):
        store([t, t.double()], [], [x, x.double()], torch.tensor(0))
    with pytest.raises(ValueError, match=r"maps\[1\] holds 3 sectors"):
        store([t, t], [m, torch.zeros(1, 2, 9, 4)], [x, x], torch.tensor(0))
    with pytest.raises(ValueError, match=r"inputs\[0\] must be \[B, C, h >= 1, W\]"):
        store([t], [], [torch.randn(1, 2, 0, 4)], torch.tensor(0))


@pytest.mark.parametrize("device", DEVICES)
def test_store_refuses_outputs_that_overlap(device):
    """On both backends (the GPU kernel would race where the CPU's copy raises), as far as
    torch's overlap checks see it (dense tensors)."""
    x = torch.randn(1, 2, 3, 4, device=device)
    sector = torch.tensor(0, device=device)
    overlap = "refers? to a single memory location|overlap"
    expanded = torch.zeros(1, 2, 1, 1, device=device).expand(1, 2, 1, 4)
    with pytest.raises(RuntimeError, match=overlap):  # one element written by several threads
        ops.store_sector_rows_([expanded], [], [x], sector)
    maps = torch.zeros(1, 1, 6, 4, device=device)
    with pytest.raises(RuntimeError, match=overlap):  # rows 0-2 written from rows 1-3
        ops.store_sector_rows_([torch.zeros(1, 1, 1, 4, device=device)], [maps],
                               [maps[:, :, 1:4]], sector)
    with pytest.raises(RuntimeError, match=overlap):  # the trailing row is a row of the map
        ops.store_sector_rows_([maps[:, :, 5:]], [maps], [torch.randn(1, 1, 3, 4, device=device)],
                               sector)


def test_empty_layers_write_nothing():
    grid = ops.PolarGrid(range_bounds=(0.3, 5.0), shape=(8, 6))
    got = ops.sector_context_rows([torch.randn(1, 0, 8, 6)], torch.tensor(1),
                                  torch.zeros(1, 3, dtype=torch.float64), [grid], 4, seam=True)
    assert got[0].shape == (1, 0, 2, 6)
    ops.store_sector_rows_([torch.zeros(1, 0, 1, 4)], [torch.zeros(1, 0, 6, 4)],
                           [torch.randn(1, 0, 3, 4)], torch.tensor(1))


@pytest.mark.parametrize("device", DEVICES)
def test_opcheck(rng, device):
    grids = layer_grids(rng, 2, 2)
    maps = [torch.randn(1, 2, *g.shape, device=device) for g in grids]
    ego = random_ego(rng, 1, device)
    low = [float(grids[0].range_bounds[0]), float(grids[0].azimuth_bounds[0])]
    high = [float(grids[0].range_bounds[1]), float(grids[0].azimuth_bounds[1])]
    sector = torch.tensor(1, device=device)
    torch.library.opcheck(torch.ops.polarstream.sector_context_rows.default,
                          (maps, sector, ego, low, high, float(grids[0].azimuth_offset), 2, True))
    inputs = [torch.randn(1, 2, m.shape[2] // 2, m.shape[3], device=device) for m in maps]
    trailing = [torch.zeros(1, 2, 1, m.shape[3], device=device) for m in maps]
    torch.library.opcheck(torch.ops.polarstream.store_sector_rows_.default,
                          (trailing, [torch.zeros_like(m) for m in maps], inputs, sector))


@requires_cuda
def test_cuda_reads_the_sector_on_the_device_and_replays_in_a_graph(rng):
    """Captured once, replayed for every sector: the rows follow the sector's device value;
    out of range on the GPU, the store writes no map rows (the CPU raises instead)."""
    grids = layer_grids(rng, 4, 3)
    maps = [torch.randn(1, 3, *g.shape, device="cuda") for g in grids]
    ego = random_ego(rng, 1, "cuda")
    sector = torch.zeros((), dtype=torch.long, device="cuda")
    inputs = [torch.randn(1, 3, g.shape[0] // 4, g.shape[1], device="cuda") for g in grids]
    trailing = [torch.zeros(1, 3, 1, g.shape[1], device="cuda") for g in grids]
    full = [torch.zeros_like(m) for m in maps]
    ops.store_sector_rows_(trailing, full, inputs, sector)  # warm-up before the capture
    graph = torch.cuda.CUDAGraph()
    with torch.cuda.graph(graph):
        rows = ops.sector_context_rows(maps, sector, ego, grids, 4, seam=True)
        ops.store_sector_rows_(trailing, full, inputs, sector)
    for s in rng.permutation(4):
        for m in full:
            m.zero_()
        sector.fill_(int(s))
        graph.replay()
        for out, prev, grid, m, x in zip(rows, maps, grids, full, inputs):
            h = grid.shape[0] // 4
            want = ops.warped_rows(prev, [(int(s) + 1) * h, -1], ego, grid)
            torch.testing.assert_close(out, want, rtol=0, atol=0)
            want_map = torch.zeros_like(m)
            want_map[:, :, int(s) * h:(int(s) + 1) * h] = x
            assert torch.equal(m, want_map)  # the sector's rows and nothing else
    for m in full:
        m.zero_()
    sector.fill_(4)
    graph.replay()
    assert all(int(m.count_nonzero()) == 0 for m in full)
    assert all(torch.equal(t, x[:, :, -1:]) for t, x in zip(trailing, inputs))


@requires_cuda
@pytest.mark.parametrize("dtype", [torch.float32, torch.bfloat16])
def test_cuda_matches_cpu(rng, dtype):
    grids = layer_grids(rng, 4, 4)
    maps = [random_map(rng, (2, 4, *g.shape), dtype, "cpu", "channels_last") for g in grids]
    ego = random_ego(rng, 2, "cpu")
    sector = torch.tensor(int(rng.integers(4)))
    cpu = ops.sector_context_rows(maps, sector, ego, grids, 4, seam=True)
    cuda = ops.sector_context_rows([m.cuda() for m in maps], sector.cuda(), ego.cuda(), grids,
                                   4, seam=True)
    # the two backends' sin / cos / atan2 differ by an ulp or two, which moves a sample
    # position by an ulp of a coordinate of up to a few hundred cells (as in test_warped_rows)
    tolerance = 1e-4 if dtype == torch.float32 else 2e-2
    for a, b in zip(cpu, cuda):
        torch.testing.assert_close(b.cpu(), a, rtol=tolerance, atol=tolerance)
