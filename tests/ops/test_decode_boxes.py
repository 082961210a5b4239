"""decode_boxes against an independent float64 NumPy decoding and against the torch-op sequence
it replaced (the plain-PyTorch baseline's decoding and Detections.rotated_by: equal bit for bit
on the CPU, and in float32 / float64 on a GPU), with non-contiguous maps, special values,
clamped candidates and bad arguments."""

import math
import os
import sys
from types import SimpleNamespace

import numpy as np
import pytest
import torch
from hypothesis import given, settings, strategies as st

from devices import DEVICES, requires_cuda
from polarstream import ops
from polarstream.models.postprocess import Detections

sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "..", "benchmarks"))
from plain_pytorch.decode import plain_decode_cells  # noqa: E402

MAP_CHANNELS = {"offset": 2, "height": 1, "size": 3, "rotation": 2, "velocity": 2}
REDUCED = (torch.float16, torch.bfloat16)


def random_maps(gen, batch, rows, cols, dtype, device, layout="contiguous"):
    """The five regression maps [batch, C, rows, cols]: separate tensors, channel slices of one
    merged map (what the inference head returns), or channels_last."""
    total = sum(MAP_CHANNELS.values())
    merged = torch.randn(batch, total, rows, cols, generator=gen, dtype=torch.float64)
    merged[:, 5:8] = merged[:, 5:8] * 0.5  # log sizes: a few metres
    merged = merged.to(device=device, dtype=dtype)
    if layout == "channels_last":
        merged = merged.contiguous(memory_format=torch.channels_last)
    maps, start = {}, 0
    for name, channels in MAP_CHANNELS.items():
        part = merged[:, start:start + channels]
        maps[name] = part if layout != "contiguous" else part.contiguous()
        start += channels
    return maps


def random_centres(gen, cells, device):
    return (torch.rand(cells, 2, generator=gen, dtype=torch.float64) * 100 - 50).to(device)


def random_flat(gen, count, classes, cells, device):
    return torch.randperm(classes * cells, generator=gen)[:count].to(device)


def random_frame(gen, device):
    angle = float(torch.rand((), generator=gen, dtype=torch.float64)) * 2 * math.pi - math.pi
    return torch.tensor([math.cos(angle), math.sin(angle), angle], dtype=torch.float64,
                        device=device)


def torch_sequence(flat, maps, centres, sample, rotation_invariant, frame=None):
    """The decoding as torch operations spell it (the plain-PyTorch baseline's, the code the op
    replaced), then ``Detections.rotated_by``'s turn into ``frame``."""
    boxes, velocity, labels = plain_decode_cells(SimpleNamespace(**maps), sample, flat, centres,
                                                 rotation_invariant)
    if frame is not None:
        cos, sin, angle = frame.to(boxes.dtype).unbind()
        turned = Detections(boxes, velocity, boxes[:, 0], labels).rotated_by(cos, sin, angle)
        boxes, velocity = turned.boxes, turned.velocities
    return boxes, velocity, labels


def numpy_decoding(flat, maps, centres, sample, rotation_invariant, frame=None):
    """An independent float64 decoding, cell by cell."""
    m = {name: t[sample].double().cpu().numpy() for name, t in maps.items()}
    c = centres.double().cpu().numpy()
    rows, cols = m["offset"].shape[1:]
    boxes, velocities, labels = [], [], []
    for q in flat.cpu().tolist():
        label, cell = divmod(q, rows * cols)
        r, k = divmod(cell, cols)
        x, y = c[cell, 0] + m["offset"][0, r, k], c[cell, 1] + m["offset"][1, r, k]
        yaw = math.atan2(m["rotation"][0, r, k], m["rotation"][1, r, k])
        vx, vy = m["velocity"][0, r, k], m["velocity"][1, r, k]
        if rotation_invariant:
            a = math.atan2(y, x)
            yaw += a
            vx, vy = math.cos(a) * vx - math.sin(a) * vy, math.sin(a) * vx + math.cos(a) * vy
        w, length, h = (math.exp(min(s, 6.0)) for s in m["size"][:, r, k])
        if frame is not None:
            cos, sin, angle = frame.tolist()
            x, y = cos * x - sin * y, sin * x + cos * y
            vx, vy = cos * vx - sin * vy, sin * vx + cos * vy
            yaw += angle
        yaw = (yaw + math.pi) % (2 * math.pi) - math.pi
        boxes.append([x, y, m["height"][0, r, k], length, w, h, yaw])
        velocities.append([vx, vy])
        labels.append(label)
    return (np.array(boxes).reshape(-1, 7), np.array(velocities).reshape(-1, 2),
            np.array(labels, dtype=np.int64))


def decode(flat, maps, centres, sample, rotation_invariant, frame=None, classes=None,
           check=True):
    if classes is None:
        classes = int(flat.max()) // maps["offset"][0, 0].numel() + 1
    return ops.decode_boxes(flat, *maps.values(), centres, num_classes=classes, sample=sample,
                            rotation_invariant=rotation_invariant, frame=frame, check=check)


def assert_same_bits(got, want):
    for g, w in zip(got, want):
        assert g.dtype == w.dtype and g.shape == w.shape
        torch.testing.assert_close(g, w, rtol=0, atol=0, equal_nan=True)


def yaw_difference(a, b):
    """|a - b| on the circle."""
    d = np.abs(a - b) % (2 * np.pi)
    return np.minimum(d, 2 * np.pi - d)


def assert_near_numpy(got, want, dtype):
    """Within a few roundings of the dtype: positions relative to their distance from the
    origin (a rotation mixes x and y), sizes and velocities relative to themselves, yaws on the
    circle."""
    boxes, velocities, labels = got
    ref_boxes, ref_velocities, ref_labels = want
    np.testing.assert_array_equal(labels.cpu().numpy(), ref_labels)
    eps = torch.finfo(dtype).eps
    b = boxes.double().cpu().numpy()
    distance = 1 + np.hypot(ref_boxes[:, 0], ref_boxes[:, 1])
    assert np.all(np.abs(b[:, :2] - ref_boxes[:, :2]) <= 8 * eps * distance[:, None])
    assert np.all(np.abs(b[:, 2:6] - ref_boxes[:, 2:6]) <= 8 * eps * np.abs(ref_boxes[:, 2:6]))
    assert np.all(yaw_difference(b[:, 6], ref_boxes[:, 6]) <= 32 * eps * 2 * np.pi)
    v = velocities.double().cpu().numpy()
    speed = 1 + np.hypot(ref_velocities[:, 0], ref_velocities[:, 1])
    assert np.all(np.abs(v - ref_velocities) <= 8 * eps * speed[:, None])


@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize("dtype", [torch.float32, torch.float64, torch.float16, torch.bfloat16])
@pytest.mark.parametrize("layout", ["contiguous", "slices", "channels_last"])
@pytest.mark.parametrize("rotation_invariant", [False, True])
@pytest.mark.parametrize("turned", [False, True])
def test_decoding_matches_numpy_and_the_torch_sequence(seed, device, dtype, layout,
                                                       rotation_invariant, turned):
    gen = torch.Generator().manual_seed(seed)
    batch, rows, cols, classes = 3, 5, 7, 4
    maps = random_maps(gen, batch, rows, cols, dtype, device, layout)
    centres = random_centres(gen, rows * cols, device)
    flat = random_flat(gen, 60, classes, rows * cols, device)
    frame = random_frame(gen, device) if turned else None
    sample = int(torch.randint(batch, (), generator=gen))
    got = decode(flat, maps, centres, sample, rotation_invariant, frame, classes)
    assert got.boxes.is_contiguous() and got.velocities.is_contiguous()
    assert got.boxes.device.type == device and got.labels.dtype == torch.int64
    want = torch_sequence(flat, maps, centres, sample, rotation_invariant, frame)
    if device == "cpu" or dtype not in REDUCED:
        assert_same_bits(got, want)
    else:  # half and bfloat16 on a GPU: the scalars of remainder round in the dtype there
        for g, w in zip(got, want):
            torch.testing.assert_close(g, w, equal_nan=True)
    assert_near_numpy(got, numpy_decoding(flat, maps, centres, sample, rotation_invariant, frame),
                      dtype)


@pytest.mark.parametrize("device", DEVICES)
def test_special_values_follow_the_torch_sequence(seed, device):
    gen = torch.Generator().manual_seed(seed)
    rows, cols = 4, 6
    maps = random_maps(gen, 1, rows, cols, torch.float32, device, "slices")
    specials = torch.tensor([float("nan"), float("inf"), -float("inf"), 0.0, -0.0, 1e30, -1e30,
                             1e-40])
    for name, t in maps.items():  # every channel takes some special values at random cells
        mask = torch.rand(t.shape, generator=gen) < 0.3
        values = specials[torch.randint(len(specials), t.shape, generator=gen)]
        t.copy_(torch.where(mask, values, t.cpu()).to(device))
    centres = random_centres(gen, rows * cols, device)
    centres[0] = 0.0  # the origin: atan2(0, 0) for a zero offset
    flat = torch.arange(2 * rows * cols, device=device)
    for rotation_invariant in (False, True):
        frame = random_frame(gen, device)
        got = decode(flat, maps, centres, 0, rotation_invariant, frame, 2)
        assert_same_bits(got, torch_sequence(flat, maps, centres, 0, rotation_invariant, frame))
        # a size's log above 6 is clamped: no box grows past e^6
        finite = torch.isfinite(got.boxes[:, 3:6])
        assert torch.all(got.boxes[:, 3:6][finite] <= math.exp(6.0) * (1 + 1e-6))


@pytest.mark.parametrize("device", DEVICES)
def test_no_candidate_gives_empty_outputs(device):
    maps = random_maps(torch.Generator().manual_seed(0), 1, 3, 3, torch.float32, device)
    flat = torch.empty(0, dtype=torch.long, device=device)
    out = ops.decode_boxes(flat, *maps.values(), random_centres(torch.Generator(), 9, device),
                           num_classes=2)
    assert out.boxes.shape == (0, 7) and out.velocities.shape == (0, 2)
    assert out.labels.shape == (0,) and out.labels.dtype == torch.int64


@pytest.mark.parametrize("device", DEVICES)
def test_the_frame_is_read_in_any_dtype_and_shape(seed, device):
    gen = torch.Generator().manual_seed(seed)
    maps = random_maps(gen, 1, 4, 4, torch.float32, device)
    centres, flat = random_centres(gen, 16, device), random_flat(gen, 10, 3, 16, device)
    frame = random_frame(gen, device)
    want = decode(flat, maps, centres, 0, True, frame, 3)
    assert_same_bits(decode(flat, maps, centres, 0, True, frame.reshape(3, 1), 3), want)
    # a float32 frame is the float64 one rounded: the same values in float32 maps
    assert_same_bits(decode(flat, maps, centres, 0, True, frame.float(), 3), want)


@pytest.mark.parametrize("device", DEVICES)
def test_unchecked_candidates_are_clamped_into_range(seed, device):
    gen = torch.Generator().manual_seed(seed)
    rows, cols, classes = 3, 4, 2
    maps = random_maps(gen, 1, rows, cols, torch.float32, device)
    centres = random_centres(gen, rows * cols, device)
    last = classes * rows * cols - 1
    flat = torch.tensor([-5, -1, 0, 7, last, last + 1, 10**12], device=device)
    got = decode(flat, maps, centres, 0, True, None, classes, check=False)
    want = torch_sequence(flat.clamp(0, last), maps, centres, 0, True)
    assert_same_bits(got, want)
    with pytest.raises(ValueError, match=r"flat must lie in \[0, 24\)"):
        decode(flat, maps, centres, 0, True, None, classes, check=True)


@pytest.mark.parametrize("device", DEVICES)
def test_bad_arguments_raise_clear_errors(device):
    gen = torch.Generator().manual_seed(0)
    maps = random_maps(gen, 2, 3, 4, torch.float32, device)
    centres, flat = random_centres(gen, 12, device), torch.tensor([0, 5], device=device)

    def call(**change):
        args = dict(maps, flat=flat, centres=centres)
        options = {k: change.pop(k) for k in ("sample", "frame", "num_classes") if k in change}
        args.update(change)
        return ops.decode_boxes(args["flat"], args["offset"], args["height"], args["size"],
                                args["rotation"], args["velocity"], args["centres"],
                                num_classes=options.get("num_classes", 2),
                                sample=options.get("sample", 0), frame=options.get("frame"))

    cases = [
        (dict(size=maps["size"][:, :2]), "size must have 3 channels"),
        (dict(height=maps["height"].double()), "every map has one dtype"),
        (dict(velocity=maps["velocity"][:, :, :2]), "share their batch and grid"),
        (dict(offset=maps["offset"][0]), "offset"),
        (dict(flat=flat.int()), "flat"),
        (dict(flat=flat[None]), "flat"),
        (dict(centres=centres[:5]), r"centres must be \[H \* W, 2\]"),
        (dict(centres=centres.float()), "centres"),
        (dict(sample=2), r"sample must lie in \[0, 2\)"),
        (dict(num_classes=0), "num_classes must be positive"),
        (dict(frame=torch.zeros(2, dtype=torch.float64, device=device)), "frame must hold 3"),
    ]
    for change, message in cases:
        with pytest.raises((ValueError, RuntimeError), match=message):
            call(**change)


@pytest.mark.parametrize("device", DEVICES)
def test_opcheck(seed, device):
    gen = torch.Generator().manual_seed(seed)
    maps = random_maps(gen, 2, 3, 5, torch.float32, device, "slices")
    centres, flat = random_centres(gen, 15, device), random_flat(gen, 8, 3, 15, device)
    for frame in (None, random_frame(gen, device)):
        torch.library.opcheck(torch.ops.polarstream.decode_boxes.default,
                              (flat, *maps.values(), centres, 1, 3, True, frame, True))


@requires_cuda
@settings(max_examples=40, deadline=None)
@given(rows=st.integers(1, 9), cols=st.integers(1, 9), classes=st.integers(1, 4),
       count=st.integers(0, 40), rotation_invariant=st.booleans(), turned=st.booleans(),
       dtype=st.sampled_from([torch.float32, torch.float64, torch.float16, torch.bfloat16]),
       seed=st.integers(0, 2**31 - 1))
def test_cuda_matches_cpu(rows, cols, classes, count, rotation_invariant, turned, dtype, seed):
    gen = torch.Generator().manual_seed(seed)
    maps = random_maps(gen, 2, rows, cols, dtype, "cpu", "slices")
    centres = random_centres(gen, rows * cols, "cpu")
    flat = random_flat(gen, min(count, classes * rows * cols), classes, rows * cols, "cpu")
    frame = random_frame(gen, "cpu") if turned else None
    cpu = ops.decode_boxes(flat, *maps.values(), centres, num_classes=classes, sample=1,
                           rotation_invariant=rotation_invariant, frame=frame)
    cuda = ops.decode_boxes(flat.cuda(), *(t.cuda() for t in maps.values()), centres.cuda(),
                            num_classes=classes, sample=1, rotation_invariant=rotation_invariant,
                            frame=None if frame is None else frame.cuda())
    torch.testing.assert_close(cuda.labels.cpu(), cpu.labels, rtol=0, atol=0)
    # libdevice's atan2, exp, sin and cos against the CPU's: a few roundings of the dtype,
    # positions up to ~60 m (a rotation mixes x and y), yaws on the circle
    eps = torch.finfo(dtype).eps
    boxes, reference = cuda.boxes.cpu().double(), cpu.boxes.double()
    torch.testing.assert_close(boxes[:, :2], reference[:, :2], rtol=0, atol=8 * eps * 64)
    torch.testing.assert_close(boxes[:, 2:6], reference[:, 2:6], rtol=8 * eps, atol=0)
    torch.testing.assert_close(cuda.velocities.cpu().double(), cpu.velocities.double(),
                               rtol=8 * eps, atol=8 * eps)
    yaw = yaw_difference(boxes[:, 6].numpy(), reference[:, 6].numpy())
    assert np.all(yaw <= 32 * eps * 2 * np.pi)


@settings(max_examples=40, deadline=None)
@given(rows=st.integers(1, 9), cols=st.integers(1, 9), classes=st.integers(1, 4),
       count=st.integers(0, 40), rotation_invariant=st.booleans(), turned=st.booleans(),
       dtype=st.sampled_from([torch.float32, torch.float64, torch.float16, torch.bfloat16]),
       layout=st.sampled_from(["contiguous", "slices", "channels_last"]),
       seed=st.integers(0, 2**31 - 1))
def test_any_shape_matches_numpy(rows, cols, classes, count, rotation_invariant, turned, dtype,
                                 layout, seed):
    """Random grids, classes, candidate counts, dtypes and layouts on every device against the
    independent NumPy decoding."""
    gen = torch.Generator().manual_seed(seed)
    for device in DEVICES:
        maps = random_maps(gen, 2, rows, cols, dtype, device, layout)
        centres = random_centres(gen, rows * cols, device)
        flat = random_flat(gen, min(count, classes * rows * cols), classes, rows * cols, device)
        frame = random_frame(gen, device) if turned else None
        got = ops.decode_boxes(flat, *maps.values(), centres, num_classes=classes, sample=1,
                               rotation_invariant=rotation_invariant, frame=frame)
        assert_near_numpy(got, numpy_decoding(flat, maps, centres, 1, rotation_invariant, frame),
                          dtype)
