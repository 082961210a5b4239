"""A new part of the network is one module plus one line of its table in the registry: a toy
backbone and a toy segmentation head, registered here, train, stream with context padding and fold
into the inference form."""

from dataclasses import replace

import numpy as np
import pytest
import torch
import torch.nn.functional as F
from torch import nn

from model_fixtures import lidar_points
from polarstream.data.sectors import slice_points
from polarstream.models import PolarStreamModel, small_config
from polarstream.models.choices import PRESET_SUMMARIES
from polarstream.models.inference import inference_model
from polarstream.models.registry import BACKBONES, NETWORKS, SEGMENTATION_HEADS
from polarstream.nn.fold_chain import fold_chain, parameter_dtype
from polarstream.streaming import StreamingRuntime
from polarstream.train.distributed import ProcessInfo
from polarstream.train.trainer import Trainer, TrainOptions

pytestmark = pytest.mark.usefixtures("one_thread")
SECTORS = 2
CPU = ProcessInfo(rank=0, local_rank=0, world_size=1, device=torch.device("cpu"))


class ToyBackbone(nn.Module):
    """Canvas ``[B, Cin, H, W]`` -> ``[B, C, H / 4, W / 4]``: two context-padded 3x3 convs of
    stride 2, each with batch norm and ReLU."""

    conv_strides = (1, 2)

    def __init__(self, in_channels: int, config):
        super().__init__()
        self.out_channels = channels = config.backbone.channels[0]
        self.convs = nn.ModuleList([nn.Conv2d(in_channels, channels, 3, stride=2, bias=False),
                                    nn.Conv2d(channels, channels, 3, stride=2, bias=False)])
        self.norms = nn.ModuleList(nn.BatchNorm2d(channels) for _ in self.convs)

    def forward(self, canvas, padding, state=None):
        x = canvas
        for layer, (conv, norm) in enumerate(zip(self.convs, self.norms)):
            x = torch.relu(norm(conv(padding(layer, x))))
        return x

    def inference_form(self, memory_format, output_dtype):
        return FoldedToyBackbone(self, memory_format)


class FoldedToyBackbone(nn.Module):
    """:class:`ToyBackbone` in eval mode with its batch norms folded into the convs."""

    def __init__(self, toy: ToyBackbone, memory_format):
        super().__init__()
        self.layers = nn.ModuleList(fold_chain((conv, norm, nn.ReLU()), f"toy[{i}]")
                                    for i, (conv, norm) in enumerate(zip(toy.convs, toy.norms)))
        self.out_channels, self.conv_strides = toy.out_channels, toy.conv_strides
        self.memory_format = memory_format

    def forward(self, canvas, padding, state=None):
        x = canvas.to(parameter_dtype(self), memory_format=self.memory_format)
        for layer, conv in enumerate(self.layers):
            x = conv(padding(layer, x))
        return x


class ToySegmentationHead(nn.Module):
    """Logits ``[B, K, H, W]``: a 1x1 conv + batch norm of the canvas plus the nearest-upsampled
    1x1 conv of the features."""

    def __init__(self, feature_channels: int, canvas_channels: int, config):
        super().__init__()
        classes = config.segmentation.num_classes
        self.from_canvas = nn.Sequential(nn.Conv2d(canvas_channels, classes, 1, bias=False),
                                         nn.BatchNorm2d(classes))
        self.from_features = nn.Conv2d(feature_channels, classes, 1)

    def forward(self, features, canvas):
        coarse = F.interpolate(self.from_features(features), size=canvas.shape[2:])
        return coarse + self.from_canvas(canvas)

    def inference_form(self, memory_format, output_dtype):
        return FoldedToySegmentationHead(self, output_dtype)


class FoldedToySegmentationHead(nn.Module):
    """:class:`ToySegmentationHead` with its batch norm folded, logits in ``output_dtype``."""

    def __init__(self, toy: ToySegmentationHead, output_dtype):
        super().__init__()
        self.from_canvas = fold_chain(toy.from_canvas, "toy_segmentation.from_canvas")
        self.from_features = toy.from_features
        self.output_dtype = output_dtype

    def forward(self, features, canvas):
        dtype = parameter_dtype(self)
        coarse = F.interpolate(self.from_features(features.to(dtype)), size=canvas.shape[2:])
        return (coarse + self.from_canvas(canvas.to(dtype))).to(self.output_dtype)


def stream(model, clouds):
    """The sweep results of ``clouds`` streamed one after the other in SECTORS sectors."""
    runtime = StreamingRuntime(model)
    sweeps = []
    for cloud in clouds:
        for part in slice_points(cloud, SECTORS):
            runtime.process_sector(cloud[part.indices], part.sector, np.eye(4),
                                   indices=part.indices)
        sweeps.append(runtime.end_sweep())
    return sweeps


def test_registered_parts_train_stream_and_fold(tiny_dataroot, cache_dir, tmp_path, rng,
                                                monkeypatch):
    monkeypatch.setitem(BACKBONES, "toy", ToyBackbone)
    monkeypatch.setitem(SEGMENTATION_HEADS, "toy", ToySegmentationHead)
    config = small_config(SECTORS)
    config = replace(config, backbone=replace(config.backbone, name="toy"),
                     segmentation=replace(config.segmentation, name="toy"))
    options = TrainOptions(dataroot=tiny_dataroot, out=str(tmp_path), preset="small",
                           sectors=SECTORS, epochs=1, batch_size=2, workers=0, eval_every=0,
                           max_steps=2, cache_dir=cache_dir)
    trainer = Trainer(options, CPU, config)
    assert isinstance(trainer.model.backbone, ToyBackbone)
    assert isinstance(trainer.model.segmentation_head, ToySegmentationHead)
    toys = [trainer.model.backbone, trainer.model.segmentation_head]
    before = [p.detach().clone() for toy in toys for p in toy.parameters()]
    summary = trainer.run()
    assert summary["step"] == 2
    after = [p for toy in toys for p in toy.parameters()]
    assert all(not torch.equal(b, p) for b, p in zip(before, after))

    model = trainer.model.double().eval()
    folded = inference_model(model, torch.float64)
    assert isinstance(folded.backbone, FoldedToyBackbone)
    assert isinstance(folded.segmentation_head, FoldedToySegmentationHead)
    clouds = [lidar_points(rng, 4000), lidar_points(rng, 4000)]  # the second reads the first
    for got, want in zip(stream(folded, clouds), stream(model, clouds)):
        assert torch.equal(got.labels, want.labels)
        for a, b in zip(got.detections, want.detections):
            torch.testing.assert_close(a, b, rtol=1e-9, atol=1e-9)


def test_an_unknown_part_name_is_refused_with_the_choices():
    config = small_config(SECTORS)
    with pytest.raises(ValueError, match=r"detection head must be one of \('centerpoint',\)"):
        PolarStreamModel(replace(config, detection=replace(config.detection, name="yolo")))


def test_a_part_without_an_inference_form_is_not_folded(monkeypatch):
    monkeypatch.setitem(BACKBONES, "toy", ToyBackbone)
    monkeypatch.delattr(ToyBackbone, "inference_form")
    config = small_config(SECTORS)
    model = PolarStreamModel(replace(config, backbone=replace(config.backbone, name="toy")))
    with pytest.raises(TypeError, match="backbone ToyBackbone declares no inference_form"):
        inference_model(model.eval())


def test_the_command_line_offers_exactly_the_registered_networks():
    assert list(PRESET_SUMMARIES) == list(NETWORKS)


def test_the_narrow_preset_is_the_paper_grid_with_narrow_layers():
    from polarstream.models import narrow_config, paper_config
    config = narrow_config(4, "bidirectional")
    assert config.grid == paper_config(4, "bidirectional").grid
    assert config.backbone.channels == (32, 32, 64) and config.detection.num_strata == 8
    assert sum(p.numel() for p in PolarStreamModel(config).parameters()) == 186738
