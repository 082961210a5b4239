"""``inference_model``: a trained :class:`PolarStreamModel` in the form it runs in at inference.

The result computes what the model computes in eval mode, with every batch norm folded into its
conv or linear, the feature undistortion's g(pe) and q(pe) stored, weights in one dtype (no
autocast), the conv stack in channels_last, and float32 head outputs for decoding and NMS.
"""

import copy

import torch
from torch import nn

from polarstream.models.choices import PRECISION_NAMES
from polarstream.models.config import ModelConfig
from polarstream.models.polarstream_model import PolarStreamModel, SectorNetwork
from polarstream.nn.fold_chain import parameter_dtype, require_children, require_type

STAGES = ("pillar_net", "backbone", "detection_head", "segmentation_head")
PRECISIONS = dict(zip(PRECISION_NAMES, (torch.float64, torch.float32, torch.bfloat16,
                                        torch.float16)))


class InferencePolarStream(SectorNetwork):
    """The inference form of a :class:`PolarStreamModel`, built by :func:`inference_model`.

    Same interface (:class:`~polarstream.models.polarstream_model.SectorNetwork`): ``config``,
    ``pillarize(points, batch_size, batch)``, ``backbone(canvas, padding)`` (with
    ``conv_strides``), ``heads(features, canvas)`` and ``forward(points, batch_size, batch,
    padding) -> SectorOutput`` (a streaming baseline's memory is not supported: ``memory`` is
    accepted and ignored). Points are read in ``point_dtype``, the network runs in ``dtype``;
    the canvas and the backbone features are in ``dtype``, the detection maps and segmentation
    logits in ``output_dtype`` (float32 for bf16 and fp16, else ``dtype``). Each stage is the
    inference form its part declared.
    """

    def __init__(self, config: ModelConfig, pillar_net: nn.Module, backbone: nn.Module,
                 detection_head: nn.Module, segmentation_head: nn.Module):
        super().__init__()
        self.config = config
        self.pillar_net = pillar_net
        self.backbone = backbone
        self.detection_head = detection_head
        self.segmentation_head = segmentation_head

    @property
    def dtype(self) -> torch.dtype:
        return parameter_dtype(self)

    @property
    def point_dtype(self) -> torch.dtype:
        return torch.promote_types(self.dtype, torch.float32)

    @property
    def output_dtype(self) -> torch.dtype:
        return torch.promote_types(self.dtype, torch.float32)

    def train(self, mode: bool = True) -> "InferencePolarStream":
        if mode:
            raise RuntimeError("the inference form cannot be trained (its norms are folded); "
                               "train the PolarStreamModel it was built from")
        return super().train(False)


@torch.no_grad()
def inference_model(model: PolarStreamModel, dtype: torch.dtype = torch.float32,
                    channels_last: bool = True) -> InferencePolarStream:
    """A new :class:`InferencePolarStream` computing ``model.eval()``'s outputs in ``dtype``.

    ``dtype``: float64, float32, bfloat16 or float16. Folding is done in float64 and the result
    rounded once to ``dtype``. ``channels_last`` lays out the conv weights and activations NHWC.
    ``model`` is not modified (not even its train / eval mode). Each of the four stages is
    replaced by its ``inference_form(memory_format, output_dtype)``; a stage that declares none,
    or a module inside a stage that its inference form does not know, raises ``TypeError``
    rather than being skipped. Norms with per-sample statistics (the heat-map branch's instance
    norm, range-stratified group norm) are kept unfolded.
    """
    if dtype not in PRECISIONS.values():
        raise ValueError(f"dtype must be one of {list(PRECISIONS.values())}, got {dtype}")
    require_type(model, PolarStreamModel, "model")
    require_children(model, set(STAGES), "model")
    device = next(model.parameters()).device
    source = copy.deepcopy(model).to(torch.float64).eval()
    memory_format = torch.channels_last if channels_last else torch.contiguous_format
    output_dtype = torch.promote_types(dtype, torch.float32)
    result = InferencePolarStream(model.config, *(
        stage_inference_form(getattr(source, name), name, memory_format, output_dtype)
        for name in STAGES))
    result = result.to(device=device, dtype=dtype).eval()
    for tensor in list(result.parameters()) + list(result.buffers()):
        if tensor.dim() == 4:
            tensor.data = tensor.data.contiguous(memory_format=memory_format)
    result.requires_grad_(False)
    return result


def stage_inference_form(stage: nn.Module, name: str, memory_format: torch.memory_format,
                         output_dtype: torch.dtype) -> nn.Module:
    """``stage.inference_form(memory_format, output_dtype)``: the module that computes what the
    stage computes in eval mode, with the stage's interface. A stage that declares none raises
    ``TypeError``."""
    if not callable(getattr(stage, "inference_form", None)):
        raise TypeError(f"{name} {type(stage).__name__} declares no inference_form; the "
                        "inference form folds only parts that do")
    return stage.inference_form(memory_format, output_dtype)
