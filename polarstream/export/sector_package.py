"""``polarstream export --format aoti``: the sector network as an AOTInductor package.

The package holds :class:`~polarstream.models.inference.sector_step.SectorStep` of the inference
form, compiled by ``torch.export`` and AOTInductor for one device, with a symbolic point count
(one package serves every sector size), and the metadata a caller needs to stream with it
(:data:`METADATA_KEYS`). ``examples/cpp/stream_sectors.cpp`` loads it with libtorch's
``AOTIModelPackageLoader`` beside the polarstream ops library; docs/deployment.md gives the steps.

Inputs, flattened in this order: ``points [N, 5]`` (canonical frame of sector 0, ``point_dtype``),
``sector [] int64``, ``ego [1, 3] float64``, then ``trailing[l] [1, C_l, 1, W_l]`` for every conv
unless the context is ``none``, then ``previous[l] [1, C_l, H_l, W_l]`` for every conv when it is
``bidirectional`` (activations in ``activation_dtype``, contiguous). Outputs: ``boxes [K, 7]``,
``velocities [K, 2]``, ``scores [K]``, ``labels [K]``, ``point_labels [N]``, ``pillar_stats [4]``,
then (unless the context is ``none``) ``conv_inputs[l] [1, C_l, H_l / n, W_l]``.
"""

import json
import os
from typing import Dict, List

import torch

from polarstream.data.classes import DETECTION_CLASSES
from polarstream.data.sectors import THETA_MIN, THETA_RANGE
from polarstream.models.config import ContextMode
from polarstream.models.inference import inference_model
from polarstream.models.inference.sector_step import SectorStep
from polarstream.models.polarstream_model import PolarStreamModel

FORMAT_VERSION = "1"
METADATA_KEYS = ("polarstream_sector_package", "num_sectors", "context", "layer_shapes",
                 "point_dtype", "activation_dtype", "device", "theta_min", "theta_range",
                 "score_threshold", "top_k", "nms_iou", "per_class_nms", "nms_mode",
                 "max_boxes_per_sector", "classes")


def sector_step_inputs(step: SectorStep, points: torch.Tensor, sector: int = 0) -> tuple:
    """Example inputs of ``step`` for ``points``: sector ``sector``, no ego motion and zero
    context (the shapes and dtypes the package is compiled for)."""
    network = step.network
    device = points.device
    dtype = network.dtype
    shapes = step.layer_shapes()
    trailing = ([] if step.mode == ContextMode.NONE else
                [torch.zeros(1, c, 1, w, dtype=dtype, device=device) for c, _, w in shapes])
    previous = ([torch.zeros(1, c, h, w, dtype=dtype, device=device) for c, h, w in shapes]
                if step.mode == ContextMode.BIDIRECTIONAL else [])
    return (points, torch.tensor(sector, device=device),
            torch.zeros(1, 3, dtype=torch.float64, device=device), trailing, previous)


def package_metadata(step: SectorStep) -> Dict[str, str]:
    """The package's metadata (every value a string, as AOTInductor stores it)."""
    config = step.config
    post = config.postprocess
    network = step.network
    return {
        "polarstream_sector_package": FORMAT_VERSION,
        "num_sectors": str(config.num_sectors),
        "context": step.mode.value,
        "layer_shapes": ";".join(",".join(map(str, s)) for s in step.layer_shapes()),
        "point_dtype": str(network.point_dtype).replace("torch.", ""),
        "activation_dtype": str(network.dtype).replace("torch.", ""),
        "device": next(network.parameters()).device.type,
        "theta_min": repr(THETA_MIN),
        "theta_range": repr(THETA_RANGE),
        "score_threshold": repr(post.score_threshold),
        "top_k": str(post.top_k),
        "nms_iou": repr(post.nms_iou),
        "per_class_nms": str(int(post.per_class_nms)),
        "nms_mode": post.nms_mode.value,
        "max_boxes_per_sector": str(post.max_boxes_per_sector),
        "classes": ",".join(DETECTION_CLASSES),
    }


def export_sector_step(step: SectorStep, device: torch.device) -> torch.export.ExportedProgram:
    """``torch.export`` of ``step`` (on ``device``) with a symbolic point count."""
    uniform = torch.rand(4, 1000, generator=torch.Generator().manual_seed(0))
    radius, azimuth = uniform[0] * 40 + 1, uniform[1] * 0.5 - 3.0
    points = torch.stack((radius * azimuth.cos(), radius * azimuth.sin(), uniform[2] - 1,
                          uniform[3], torch.zeros(1000)), 1)
    inputs = sector_step_inputs(step, points.to(device, step.network.point_dtype))
    count_dim = torch.export.Dim("points", min=0, max=2 ** 31 - 1)
    dynamic = ({0: count_dim}, None, None, [None] * len(inputs[3]), [None] * len(inputs[4]))
    with torch.no_grad():
        return torch.export.export(step, inputs, dynamic_shapes=dynamic, strict=False)


def write_sector_package(model: PolarStreamModel, path: str, dtype: torch.dtype,
                         device: torch.device) -> Dict[str, str]:
    """Compiles ``model``'s inference form in ``dtype`` on ``device`` into the package ``path``
    (``.pt2``); returns its metadata, also written beside it as ``<path>.json``."""
    if not path.endswith(".pt2"):
        raise ValueError(f"an AOTInductor package is a .pt2 file, got {path}")
    network = inference_model(model.to(device).eval(), dtype)
    step = SectorStep(network).eval()
    metadata = package_metadata(step)
    program = export_sector_step(step, device)
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    torch._inductor.aoti_compile_and_package(
        program, package_path=path, inductor_configs={"aot_inductor.metadata": metadata})
    with open(path + ".json", "w") as f:
        json.dump(metadata, f, indent=1)
    return metadata


def layer_shapes(metadata: Dict[str, str]) -> List[tuple]:
    """``(C_l, H_l, W_l)`` of every conv from a package's metadata."""
    text = metadata["layer_shapes"]
    return [tuple(int(v) for v in s.split(",")) for s in text.split(";")] if text else []
