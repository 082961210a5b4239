"""The inference form of the network computes what the training form computes in eval mode.

float64: equal to 1e-9 (full sweep, streamed sectors with context padding, decoded boxes and
labels); float32: 1e-4; bf16 / fp16 against float32 within a bound from the rounding unit.
"""

from dataclasses import replace

import numpy as np
import pytest
import torch
import torch.nn.functional as F
from torch import nn

from model_fixtures import StageRecorder, lidar_points, pose, random_eval_model
from polarstream.data.sectors import slice_points
from polarstream.models import ContextMode, NormMode, PolarStreamModel, small_config
from polarstream.models.config import MemoryMode, small_cartesian_config
from polarstream.models.geometry import grid_at_stride
from polarstream.models.heads import SegmentationHead
from polarstream.models.heads.segmentation import point_cells, point_logits
from polarstream.models.inference import PRECISIONS, InferencePolarStream, inference_model
from polarstream.models.heads.segmentation_inference import InferenceSegmentationHead
from polarstream.models.postprocess import decode_detections
from polarstream.nn import RangeStratifiedGroupNorm, fold_batch_norm
from polarstream.nn.instance_norm import InferenceInstanceNorm2d
from polarstream.streaming import StreamingRuntime

pytestmark = pytest.mark.usefixtures("one_thread")

NORMS = (nn.BatchNorm1d, nn.BatchNorm2d)
LOW_PRECISION_UNITS = 16  # bf16 / fp16 error bound in rounding units u, see test_low_precision


def group_norm_config(num_sectors=1, context=ContextMode.BIDIRECTIONAL):
    config = small_config(num_sectors, context)
    return replace(config, detection=replace(config.detection, stratified_norm=NormMode.GROUP))


def outputs_of(out):
    """Name -> tensor of every output of a forward: canvas, features, head maps, seg logits."""
    named = {"canvas": out.pillars.canvas, "features": out.features,
             "segmentation": out.segmentation}
    named.update(zip(out.detection._fields, out.detection))
    return named


def assert_outputs_close(actual, expected, rtol, scaled_atol):
    """Per output: |a - e| <= rtol * |e| + scaled_atol * max|e|."""
    assert actual.keys() == expected.keys()
    for name, e in expected.items():
        a = actual[name]
        assert a.shape == e.shape, name
        atol = scaled_atol * float(e.abs().max())
        torch.testing.assert_close(a.to(e.dtype), e, rtol=rtol, atol=atol,
                                   msg=lambda m: f"{name}: {m}")


def stream(model, clouds, poses, num_sectors, after_sector=None):
    """Runs the clouds as consecutive sweeps through a StreamingRuntime; returns sweep results."""
    runtime = StreamingRuntime(model)
    results = []
    for cloud, sweep_pose in zip(clouds, poses):
        for part in slice_points(cloud, num_sectors):
            runtime.process_sector(cloud[part.indices], part.sector, sweep_pose,
                                   indices=part.indices)
            if after_sector is not None:
                after_sector()
        results.append(runtime.end_sweep())
    return results


@pytest.mark.parametrize("make_config", [small_config, group_norm_config, small_cartesian_config])
def test_float64_full_sweep_equals_eval_model(rng, make_config):
    model = random_eval_model(make_config())
    fast = inference_model(model, torch.float64)
    points = torch.from_numpy(lidar_points(rng, 5000)).double()
    with torch.no_grad():
        expected, actual = model(points), fast(points)
    assert torch.equal(actual.pillars.index.inverse, expected.pillars.index.inverse)
    assert_outputs_close(outputs_of(actual), outputs_of(expected), 1e-9, 1e-9)


@pytest.mark.parametrize("make_config", [small_config, small_cartesian_config])
def test_every_batch_norm_is_folded_and_undistortion_is_stored(make_config):
    model = random_eval_model(make_config())
    fast = inference_model(model, torch.float64)
    kinds = {type(m) for m in fast.modules()}
    assert not kinds & {nn.BatchNorm1d, nn.BatchNorm2d}
    assert "RangeStratifiedBatchNorm2d" not in {k.__name__ for k in kinds}
    assert InferenceInstanceNorm2d in kinds  # per-sample statistics: kept, as a batch for one
    if model.detection_head.undistortion is None:
        assert fast.detection_head.undistortion is None
        return
    undistortion = fast.detection_head.undistortion
    assert not list(undistortion.children())  # no nets left, only the gain and shift buffers
    with torch.no_grad():
        gain, shift = model.detection_head.undistortion.gain_and_shift()
    torch.testing.assert_close(undistortion.gain, gain, rtol=0, atol=0)
    torch.testing.assert_close(undistortion.shift, shift, rtol=0, atol=0)


def test_group_norm_config_keeps_its_norms_unfolded(rng):
    model = random_eval_model(group_norm_config())
    fast = inference_model(model, torch.float32)
    kept = [m for m in fast.modules() if isinstance(m, RangeStratifiedGroupNorm)]
    assert len(kept) == 2  # shared layer and offset branch
    points = torch.from_numpy(lidar_points(rng, 4000))
    with torch.no_grad():
        expected = model.float()(points)
        actual = fast(points)
    assert_outputs_close(outputs_of(actual), outputs_of(expected), 1e-4, 1e-4)


STREAMED_CONFIGS = {
    "trailing": lambda n: small_config(n, ContextMode.TRAILING),
    "bidirectional": lambda n: small_config(n, ContextMode.BIDIRECTIONAL),
    "group-norm-trailing": lambda n: group_norm_config(n, ContextMode.TRAILING),
    "group-norm-bidirectional": lambda n: group_norm_config(n, ContextMode.BIDIRECTIONAL),
    "cartesian-sectors": small_cartesian_config,
}


@pytest.mark.parametrize("name", list(STREAMED_CONFIGS))
def test_float64_stream_of_sectors_equals_eval_model(rng, name):
    """n = 4 with context padding over three moving sweeps (the 2nd and 3rd read the previous
    sweep in bidirectional mode): every sector's outputs, and the sweeps' boxes and labels."""
    num_sectors = 4
    model = random_eval_model(STREAMED_CONFIGS[name](num_sectors))
    fast = inference_model(model, torch.float64)
    clouds = [lidar_points(rng, 3000) for _ in range(3)]
    poses = [pose(0.0, 0.0, 0.0), pose(*rng.uniform(-1.5, 1.5, 2), rng.uniform(-0.1, 0.1)),
             pose(*rng.uniform(-3.0, 3.0, 2), rng.uniform(-0.2, 0.2))]
    slow_record, fast_record = StageRecorder(model), StageRecorder(fast)
    slow_sectors, fast_sectors = [], []
    slow = stream(model, clouds, poses, num_sectors,
                  lambda: slow_sectors.append(slow_record.named()))
    quick = stream(fast, clouds, poses, num_sectors,
                   lambda: fast_sectors.append(fast_record.named()))
    assert len(slow_sectors) == len(fast_sectors) == 3 * num_sectors
    for expected, actual in zip(slow_sectors, fast_sectors):
        assert_outputs_close(actual, expected, 1e-9, 1e-9)
    boxes_seen = 0
    for expected, actual in zip(slow, quick):
        assert torch.equal(actual.labels, expected.labels)
        assert torch.equal(actual.panoptic, expected.panoptic)
        assert actual.detections.labels.tolist() == expected.detections.labels.tolist()
        assert torch.equal(actual.box_ids, expected.box_ids)
        for a, e in zip(actual.detections, expected.detections):
            torch.testing.assert_close(a, e, rtol=1e-9, atol=1e-9)
        boxes_seen += expected.detections.boxes.shape[0]
    assert boxes_seen > 0


@pytest.mark.parametrize("make_config", [small_config, small_cartesian_config])
def test_float32_equals_eval_model(rng, make_config):
    model = random_eval_model(make_config(), torch.float32)
    fast = inference_model(model, torch.float32)
    points = torch.from_numpy(lidar_points(rng, 5000))
    with torch.no_grad():
        expected, actual = model(points), fast(points)
    for name, tensor in outputs_of(actual).items():
        assert tensor.dtype == torch.float32, name
    assert_outputs_close(outputs_of(actual), outputs_of(expected), 1e-4, 1e-4)


@pytest.mark.parametrize("precision", ["bf16", "fp16"])
def test_low_precision_against_float32(rng, precision):
    """Error bound: each layer rounds its input, weights and output to the format's unit
    u = eps / 2 (2^-8 for bf16, 2^-11 for fp16; accumulation is float32), the norms keep every
    activation O(1), and independent roundings add up like sqrt(depth): about 3u relative to each
    map's largest magnitude over the ~10 rounded layers of the longest path (measured: <= 4u over
    12 seeds). The bound 16u leaves a factor 4, and still holds at the paper network's depth
    (~24 layers, sqrt: ~5u)."""
    dtype = PRECISIONS[precision]
    unit = torch.finfo(dtype).eps / 2
    model = random_eval_model(small_config(), torch.float32)
    reference, fast = inference_model(model, torch.float32), inference_model(model, dtype)
    points = torch.from_numpy(lidar_points(rng, 5000))
    with torch.no_grad():
        expected, actual = reference(points), fast(points)
    assert actual.features.dtype == dtype and actual.pillars.canvas.dtype == dtype
    for name in ("segmentation",) + actual.detection._fields:
        assert outputs_of(actual)[name].dtype == torch.float32, name  # ready for decoding / NMS
    bound = LOW_PRECISION_UNITS * unit
    assert_outputs_close(outputs_of(actual), outputs_of(expected), 0.0, bound)

    # Point labels: random weights leave many near-tied logits (measured over 10 seeds: >= 98.8%
    # of the points keep their bf16 label, >= 99.7% in fp16); a trained net's margins are wider.
    cells = point_cells(points, expected.pillars.index, small_config().sector_grid)
    labels = point_logits(actual.segmentation, cells).argmax(1)
    agree = (labels == point_logits(expected.segmentation, cells).argmax(1)).double().mean()
    assert agree >= 0.97

    # Decoded candidates: every float32 candidate whose score is clear of the threshold by more
    # than the score's error bound (sigmoid slope <= 1/4) is found with the same class and a
    # centre within the offset's error bound; none appears that was clearly below it.
    config = small_config()
    head_grid = grid_at_stride(config.sector_grid, config.head_stride)
    post = replace(config.postprocess, top_k=10 * head_grid.shape[0] * head_grid.shape[1])
    want = decode_detections(expected.detection, head_grid, post, True)[0]
    got = decode_detections(actual.detection, head_grid, post, True)[0]
    score_error = 0.25 * bound * float(expected.detection.heatmap.abs().max())
    offset_error = bound * float(expected.detection.offset.abs().max())
    threshold = post.score_threshold
    clear = want.scores > threshold + score_error
    assert int(clear.sum()) > 0
    for box, label in zip(want.boxes[clear], want.labels[clear]):
        same = got.labels == label
        distance = (got.boxes[same, :2] - box[:2]).norm(dim=1)
        assert distance.numel() and float(distance.min()) <= 2 ** 0.5 * offset_error + 1e-6
    scores = torch.sigmoid(expected.detection.heatmap)
    assert int((scores > threshold + score_error).sum()) <= got.scores.shape[0]
    assert got.scores.shape[0] <= int((scores > threshold - score_error).sum())


def test_low_precision_model_runs_in_the_streaming_runtime(rng):
    model = random_eval_model(small_config(4, ContextMode.BIDIRECTIONAL), torch.float32)
    fast = inference_model(model, torch.bfloat16)
    # Points are pillarized from float32 coordinates, not from bf16-rounded ones.
    assert StreamingRuntime(fast).dtype == torch.float32
    clouds = [lidar_points(rng, 2000) for _ in range(2)]
    results = stream(fast, clouds, [pose(0.0, 0.0, 0.0), pose(0.5, 0.2, 0.02)], 4)
    for cloud, sweep in zip(clouds, results):
        assert torch.equal(sweep.point_indices, torch.arange(len(cloud)))
        assert sweep.labels.min() >= 1 and sweep.labels.max() <= 16
        assert sweep.detections.boxes.dtype == torch.float32
        assert torch.isfinite(sweep.detections.boxes).all()


def test_channels_last_layout_and_contiguous_option(rng):
    model = random_eval_model(small_config())
    points = torch.from_numpy(lidar_points(rng, 3000)).double()
    outputs = {}
    for channels_last in (True, False):
        fast = inference_model(model, torch.float64, channels_last=channels_last)
        format_ = torch.channels_last if channels_last else torch.contiguous_format
        for name, tensor in fast.named_parameters():
            if tensor.dim() == 4:
                assert tensor.is_contiguous(memory_format=format_), name
        with torch.no_grad():
            out = fast(points)
        assert out.features.is_contiguous(memory_format=format_)
        assert out.segmentation.is_contiguous() and out.detection.heatmap.is_contiguous()
        outputs[channels_last] = outputs_of(out)
    assert_outputs_close(outputs[True], outputs[False], 1e-12, 1e-12)


def test_input_model_is_unchanged(rng):
    model = random_eval_model(small_config()).train()
    state = {k: v.clone() for k, v in model.state_dict().items()}
    fast = inference_model(model, torch.float32)
    assert model.training and all(m.training for m in model.modules())
    assert next(model.parameters()).dtype == torch.float64
    for key, value in model.state_dict().items():
        assert torch.equal(value, state[key]), key
    tensors = list(model.parameters()) + list(model.buffers())
    storages = {t.untyped_storage().data_ptr() for t in tensors}
    assert not storages & {t.untyped_storage().data_ptr() for t in fast.parameters()}
    points = torch.from_numpy(lidar_points(rng, 3000)).double()
    model.eval()
    with torch.no_grad():
        before = outputs_of(model(points))
        fast_again = inference_model(model, torch.float64)
        with_fast = outputs_of(fast_again(points))
        after = outputs_of(model(points))
    assert_outputs_close(after, before, 0.0, 0.0)
    assert_outputs_close(with_fast, before, 1e-9, 1e-9)
    for key, value in model.state_dict().items():
        assert torch.equal(value, state[key]), key


def test_inference_form_refuses_training_and_needs_no_grad():
    fast = inference_model(random_eval_model(small_config()), torch.float32)
    assert isinstance(fast, InferencePolarStream) and not fast.training
    assert not any(p.requires_grad for p in fast.parameters())
    with pytest.raises(RuntimeError, match="cannot be trained"):
        fast.train()
    assert fast.eval() is fast


def bilinear_upsample(x, rows, cols, align_corners):
    """Independent bilinear upsampling of ``x [B, C, h, w]`` to ``[B, C, rows, cols]``."""
    def taps(n_in, n_out):
        i = np.arange(n_out, dtype=np.float64)
        if align_corners:
            src = i * ((n_in - 1) / (n_out - 1) if n_out > 1 else 0.0)
        else:
            src = np.maximum((i + 0.5) * n_in / n_out - 0.5, 0.0)  # half-pixel, clamped below
        low = np.minimum(np.floor(src).astype(np.int64), n_in - 1)
        high = np.minimum(low + 1, n_in - 1)  # clamped above: the last cell repeats
        frac = torch.from_numpy(src - low)
        return torch.from_numpy(low), torch.from_numpy(high), frac
    r0, r1, fr = taps(x.shape[2], rows)
    c0, c1, fc = taps(x.shape[3], cols)
    fr, fc = fr.view(-1, 1).to(x.dtype), fc.view(1, -1).to(x.dtype)
    top = x[:, :, r0][..., c0] * (1 - fc) + x[:, :, r0][..., c1] * fc
    bottom = x[:, :, r1][..., c0] * (1 - fc) + x[:, :, r1][..., c1] * fc
    return top * (1 - fr) + bottom * fr


@pytest.mark.parametrize("align_corners", [False, True])
def test_conv_commutes_with_bilinear_upsampling_including_borders(seed, align_corners):
    """1x1 conv (with bias) then upsampling = upsampling then conv, on every cell: bilinear
    weights sum to 1 everywhere, also where the source position is clamped at the borders."""
    conv = nn.Conv2d(6, 4, 1).double()
    x = torch.randn(2, 6, 5, 3, dtype=torch.float64)
    for rows, cols in ((20, 12), (13, 7), (5, 3)):
        ones = bilinear_upsample(torch.ones_like(x), rows, cols, align_corners)
        torch.testing.assert_close(ones, torch.ones_like(ones), rtol=0, atol=1e-15)
        mine = bilinear_upsample(x, rows, cols, align_corners)
        torch_up = F.interpolate(x, size=(rows, cols), mode="bilinear", align_corners=align_corners)
        torch.testing.assert_close(torch_up, mine, rtol=0, atol=1e-13)
        with torch.no_grad():
            first = F.interpolate(conv(x), size=(rows, cols), mode="bilinear",
                                  align_corners=align_corners)
            torch.testing.assert_close(first, conv(mine), rtol=0, atol=1e-13)


def test_segmentation_head_equals_upsample_then_conv_formula(seed):
    """Both heads equal the paper's formula conv1x1(cat(upsample(features), canvas)) in float64."""
    config = small_config()
    features_channels, canvas_channels, stride = 24, 16, 4
    head = SegmentationHead(features_channels, canvas_channels, stride, config.segmentation)
    head = head.double().eval()
    with torch.no_grad():
        for conv in (head.from_features, head.from_canvas):
            conv.weight.normal_()
        head.from_features.bias.normal_()
    fast = InferenceSegmentationHead(head, torch.float64, torch.channels_last).double()
    features = torch.randn(2, features_channels, 16, 8, dtype=torch.float64)
    canvas = torch.randn(2, canvas_channels, 64, 32, dtype=torch.float64)
    weight = torch.cat((head.from_features.weight, head.from_canvas.weight), dim=1)
    upsampled = bilinear_upsample(features, 64, 32, align_corners=False)
    expected = F.conv2d(torch.cat((upsampled, canvas), dim=1), weight, head.from_features.bias)
    with torch.no_grad():
        torch.testing.assert_close(head(features, canvas), expected, rtol=0, atol=1e-12)
        torch.testing.assert_close(fast(features, canvas), expected, rtol=0, atol=1e-12)


@pytest.mark.parametrize("make", [
    lambda: (nn.Linear(7, 5), nn.BatchNorm1d(5), torch.randn(9, 7)),
    lambda: (nn.Conv2d(4, 6, 3, stride=2, groups=2), nn.BatchNorm2d(6), torch.randn(2, 4, 9, 7)),
    lambda: (nn.Conv2d(4, 6, 2, stride=2, bias=False), nn.BatchNorm2d(6), torch.randn(2, 4, 8, 6)),
    lambda: (nn.ConvTranspose2d(4, 6, 2, stride=2), nn.BatchNorm2d(6), torch.randn(2, 4, 5, 3)),
])
def test_fold_batch_norm_is_exact(seed, make):
    layer, norm, x = make()
    layer, norm, x = layer.double(), norm.double().eval(), x.double()
    with torch.no_grad():
        norm.running_mean.normal_()
        norm.running_var.uniform_(0.2, 3.0)
        norm.weight.normal_()
        norm.bias.normal_()
    before = [t.clone() for t in list(layer.parameters()) + list(norm.state_dict().values())]
    folded = fold_batch_norm(layer, norm)
    assert type(folded) is type(layer) and folded.bias is not None
    with torch.no_grad():
        torch.testing.assert_close(folded(x), norm(layer(x)), rtol=1e-12, atol=1e-12)
    after = list(layer.parameters()) + list(norm.state_dict().values())
    assert all(torch.equal(a, b) for a, b in zip(before, after))


def test_fold_batch_norm_rejects_what_cannot_fold():
    with pytest.raises(TypeError, match="folds with BatchNorm1d"):
        fold_batch_norm(nn.Linear(3, 4), nn.BatchNorm2d(4))
    with pytest.raises(TypeError, match="layer must be"):
        fold_batch_norm(nn.Conv1d(3, 4, 1), nn.BatchNorm1d(4))
    with pytest.raises(ValueError, match="running statistics"):
        fold_batch_norm(nn.Conv2d(3, 4, 1), nn.BatchNorm2d(4, track_running_stats=False))
    with pytest.raises(ValueError, match="output channels"):
        fold_batch_norm(nn.Conv2d(3, 4, 1), nn.BatchNorm2d(5))
    with pytest.raises(ValueError, match="grouped"):
        fold_batch_norm(nn.ConvTranspose2d(4, 4, 2, groups=2), nn.BatchNorm2d(4))


def test_unknown_modules_raise_instead_of_being_skipped():
    class Subclass(PolarStreamModel):
        pass

    with pytest.raises(TypeError, match="model must be PolarStreamModel"):
        inference_model(Subclass(small_config()))
    model = PolarStreamModel(small_config())
    model.extra = nn.Linear(2, 2)
    with pytest.raises(TypeError, match=r"unknown \['extra'\]"):
        inference_model(model)
    model = PolarStreamModel(small_config())
    model.detection_head.height[2] = nn.SiLU()
    with pytest.raises(TypeError, match=r"detection_head.height: unsupported module SiLU"):
        inference_model(model)
    model = PolarStreamModel(small_config())
    model.backbone.deblocks[1] = nn.Sequential(nn.BatchNorm2d(16), nn.ReLU())
    with pytest.raises(ValueError, match="does not follow a conv"):
        inference_model(model)
    for memory in (MemoryMode.SECTOR_LSTM, MemoryMode.SWEEP_MEMORY):
        with pytest.raises(TypeError, match="memory fusion"):
            inference_model(PolarStreamModel(small_cartesian_config(2, memory)))
    with pytest.raises(ValueError, match="dtype must be one of"):
        inference_model(PolarStreamModel(small_config()), torch.int8)


class _CopyingPadding:
    """A padding without ``halo``: the backbone then pads every input with a copy."""

    def __init__(self, padding):
        self.padding = padding

    def __call__(self, layer, x):
        return self.padding(layer, x)


@pytest.mark.parametrize("channels_last", [True, False])
def test_relu_written_into_the_padded_input_equals_padding_a_copy(rng, channels_last):
    from polarstream.models.backbone.padding import CircularPadding, ConvInputs, ZeroPadding
    config = small_config(1)
    network = inference_model(random_eval_model(config), torch.float32, channels_last)
    canvas = torch.from_numpy(rng.normal(size=(1, network.pillar_net.out_channels, 256, 32)))
    canvas = canvas.float().relu()
    with torch.no_grad():
        for make in (ZeroPadding, lambda: CircularPadding(ConvInputs())):
            direct, copied = make(), make()
            want = network.backbone(canvas, _CopyingPadding(copied))
            got = network.backbone(canvas, direct)
            assert torch.equal(got, want)
            if isinstance(direct, CircularPadding):
                for a, b in zip(direct.record.maps, copied.record.maps):
                    assert torch.equal(a, b)


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
def test_the_bias_in_the_relu_pass_equals_the_conv_adding_it(rng, dtype):
    """The GPU's form of the backbone (each block conv and deblock without its bias, added in the
    ReLU pass that writes the next input or the concatenated features), run on the CPU: the
    same features as the convs adding their own bias, up to the rounding of where it is added."""
    from polarstream.models.backbone.padding import CircularPadding, ZeroPadding
    from polarstream.models.backbone.rpn_inference import _conv_relu
    network = inference_model(random_eval_model(small_config(1)), dtype)
    canvas = torch.from_numpy(rng.normal(size=(1, network.pillar_net.out_channels, 256, 32)))
    canvas = canvas.to(dtype).relu()
    backbone = network.backbone
    assert all(_conv_relu(deblock) for deblock in backbone.deblocks)  # the fused path is taken
    tolerance = {torch.float64: 1e-12, torch.float32: 1e-5}[dtype]
    with torch.no_grad():
        for padding in (ZeroPadding, CircularPadding):
            backbone.separate_bias = False
            want = backbone(canvas, padding())
            backbone.separate_bias = True
            got = backbone(canvas, padding())
            assert got.shape == want.shape and got.is_contiguous(memory_format=torch.channels_last)
            torch.testing.assert_close(got, want, rtol=tolerance, atol=tolerance)
    backbone.separate_bias = None


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
@pytest.mark.parametrize("make_config", [small_config, small_cartesian_config])
def test_the_heads_bias_in_the_output_pass_equals_the_conv_adding_it(rng, dtype, make_config):
    """The GPU's form of the heads (the heat map's last conv, the merged branches' second conv
    and both segmentation convs without their bias, added in the pass that writes the map in its
    output dtype and order), run on the CPU on the heads' inputs of a real cloud: the same maps
    and logits, contiguous, up to the rounding of where the bias is added."""
    network = inference_model(random_eval_model(make_config(), dtype), dtype)
    detection, segmentation = network.detection_head, network.segmentation_head
    inputs = {}
    hooks = [head.register_forward_pre_hook(lambda m, args, name=name: inputs.setdefault(name, args))
             for name, head in (("det", detection), ("seg", segmentation))]
    with torch.no_grad():
        network(torch.from_numpy(lidar_points(rng, 4000)).to(dtype))
    for hook in hooks:
        hook.remove()
    assert detection.merged is not None and type(detection.heatmap[-1]) is nn.Conv2d
    tolerance = {torch.float64: 1e-12, torch.float32: 1e-5}[dtype]
    results = []
    with torch.no_grad():
        for separate in (False, True):
            for module in (detection, segmentation, detection.merged):
                module.separate_bias = separate
            results.append((detection(*inputs["det"]), segmentation(*inputs["seg"])))
    for module in (detection, segmentation, detection.merged):
        module.separate_bias = None
    (maps_want, logits_want), (maps_got, logits_got) = results
    for name, got, want in zip(maps_want._fields, maps_got, maps_want):
        assert got.dtype == want.dtype == dtype and got.shape == want.shape, name
        assert got.is_contiguous(), name  # merged maps: channel slices of a batch of one
        torch.testing.assert_close(got, want, rtol=tolerance, atol=tolerance, msg=name)
    assert logits_got.is_contiguous() and logits_got.dtype == logits_want.dtype == dtype
    torch.testing.assert_close(logits_got, logits_want, rtol=tolerance, atol=tolerance)
