"""A new backbone is one module plus one line of ``BACKBONES``: a toy one, registered here, trains,
streams with context padding and folds into the inference form."""

from dataclasses import replace

import numpy as np
import pytest
import torch
from torch import nn

from model_fixtures import lidar_points
from polarstream.data.sectors import slice_points
from polarstream.models import small_config
from polarstream.models.choices import PRESET_SUMMARIES
from polarstream.models.inference import inference_model
from polarstream.models.registry import BACKBONES, NETWORKS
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

    def inference_form(self, memory_format):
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


def test_a_registered_backbone_trains_streams_and_folds(tiny_dataroot, cache_dir, tmp_path, rng,
                                                        monkeypatch):
    monkeypatch.setitem(BACKBONES, "toy", ToyBackbone)
    config = small_config(SECTORS)
    config = replace(config, backbone=replace(config.backbone, name="toy"))
    options = TrainOptions(dataroot=tiny_dataroot, out=str(tmp_path), preset="small",
                           sectors=SECTORS, epochs=1, batch_size=2, workers=0, eval_every=0,
                           max_steps=2, cache_dir=cache_dir)
    trainer = Trainer(options, CPU, config)
    assert isinstance(trainer.model.backbone, ToyBackbone)
    before = [p.detach().clone() for p in trainer.model.backbone.parameters()]
    summary = trainer.run()
    assert summary["step"] == 2
    assert all(not torch.equal(b, p) for b, p in zip(before, trainer.model.backbone.parameters()))

    model = trainer.model.double().eval()
    folded = inference_model(model, torch.float64)
    assert isinstance(folded.backbone, FoldedToyBackbone)
    clouds = [lidar_points(rng, 4000), lidar_points(rng, 4000)]  # the second reads the first
    for got, want in zip(stream(folded, clouds), stream(model, clouds)):
        assert torch.equal(got.labels, want.labels)
        for a, b in zip(got.detections, want.detections):
            torch.testing.assert_close(a, b, rtol=1e-9, atol=1e-9)


def test_the_command_line_offers_exactly_the_registered_networks():
    assert list(PRESET_SUMMARIES) == list(NETWORKS)
