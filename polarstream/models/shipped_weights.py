"""Shipped weights: a trained model in a compact float16 file, with its config and its record.

The file (``torch.save``; it loads with ``weights_only=True``)::

    {'format': 'polarstream-weights', 'version': 1,
     'config': ModelConfig.to_dict(),
     'model': the state dict, every floating tensor in float16 (integer buffers unchanged),
     'float32_keys': names of floating tensors kept in float32 (a value beyond float16's range),
     'metadata': plain data: how the weights were trained and what they score}

:func:`load_weights` restores float32 tensors, so the model computes exactly what a float32 model
whose weights were rounded to float16 once computes. :func:`load_any_model` reads either this
format or a training / model checkpoint (:mod:`polarstream.models.checkpoint`);
:func:`training_options` gives the training options either records.
"""

import json
import os
import pickle
from typing import Dict, List, NamedTuple, Optional, Tuple

import torch

from polarstream.models.config import ModelConfig
from polarstream.models.polarstream_model import PolarStreamModel

WEIGHTS_FORMAT = "polarstream-weights"
WEIGHTS_VERSION = 1
FLOAT16_MAX = torch.finfo(torch.float16).max


class ShippedWeights(NamedTuple):
    """A loaded weights file: the float32 model (eval mode) and its metadata (``{}`` if none)."""

    model: PolarStreamModel
    metadata: Dict


def half_state_dict(state: Dict[str, torch.Tensor]) -> Tuple[Dict[str, torch.Tensor], List[str]]:
    """float16 copy of ``state`` and the names kept in float32.

    A floating tensor is kept in float32 only when one of its values exceeds float16's largest
    finite value (it would become infinite); integer tensors are copied unchanged. Non-finite
    values raise ``ValueError`` (such weights must not ship).
    """
    half, kept = {}, []
    for name, tensor in state.items():
        tensor = tensor.detach().cpu()
        if not tensor.is_floating_point():
            half[name] = tensor.clone()
            continue
        if not torch.isfinite(tensor).all():
            raise ValueError(f"{name} has non-finite values; refusing to export")
        if tensor.numel() and tensor.abs().max() > FLOAT16_MAX:
            half[name] = tensor.float().clone()
            kept.append(name)
        else:
            half[name] = tensor.half()
    return half, kept


def plain_metadata(metadata: Optional[Dict]) -> Dict:
    """``metadata`` as JSON data (numpy scalars become Python numbers), so the file loads with
    ``weights_only=True``; anything else that JSON cannot hold raises ``TypeError``."""
    def scalar(value):
        if hasattr(value, "item") and getattr(value, "ndim", None) == 0:
            return value.item()
        raise TypeError(f"metadata value {value!r} of type {type(value).__name__} is not plain data")
    return json.loads(json.dumps(dict(metadata or {}), default=scalar))


def weights_contents(model: PolarStreamModel, metadata: Optional[Dict] = None) -> Dict:
    """The file contents of ``model`` (config + float16 state dict) and ``metadata``."""
    half, kept = half_state_dict(model.state_dict())
    return {"format": WEIGHTS_FORMAT, "version": WEIGHTS_VERSION, "config": model.config.to_dict(),
            "model": half, "float32_keys": kept, "metadata": plain_metadata(metadata)}


def write_weights(path: str, contents: Dict) -> None:
    """Writes :func:`weights_contents` to ``path`` atomically (creates the folder)."""
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    temporary = path + ".tmp"
    torch.save(contents, temporary)
    os.replace(temporary, path)


def save_weights(path: str, model: PolarStreamModel, metadata: Optional[Dict] = None) -> None:
    """Writes ``model`` and ``metadata`` in the shipped-weights format."""
    write_weights(path, weights_contents(model, metadata))


def is_weights_file(contents) -> bool:
    """Whether loaded file contents are in the shipped-weights format."""
    return isinstance(contents, dict) and contents.get("format") == WEIGHTS_FORMAT


def model_from_contents(contents, path: str) -> ShippedWeights:
    """The float32 model (eval mode) of loaded shipped weights or of a model / training
    checkpoint ``{'config', 'model', ...}`` (metadata ``{}``); ``path`` names it in errors."""
    if not isinstance(contents, dict) or "model" not in contents or "config" not in contents:
        raise ValueError(f"{path}: not polarstream weights or a polarstream checkpoint (needs "
                         "'config' and 'model')")
    metadata = {}
    if is_weights_file(contents):
        if contents.get("version") != WEIGHTS_VERSION:
            raise ValueError(f"{path}: weights format version {contents.get('version')!r}; this "
                             f"polarstream reads version {WEIGHTS_VERSION}")
        metadata = contents.get("metadata", {})
    model = PolarStreamModel(ModelConfig.from_dict(contents["config"]))
    model.load_state_dict({name: t.float() if t.is_floating_point() else t
                           for name, t in contents["model"].items()})
    return ShippedWeights(model.eval(), metadata)


def training_options(contents: Dict) -> Dict:
    """The training options loaded file contents record: a training checkpoint's ``options``,
    or the ``training.options`` of shipped weights' metadata (what ``polarstream export``
    records); ``{}`` when there are none (a model checkpoint)."""
    if is_weights_file(contents):
        training = (contents.get("metadata") or {}).get("training") or {}
        return dict(training.get("options") or {})
    return dict(contents.get("options") or {})


def read_model_file(path: str) -> Dict:
    """The contents of a weights file or checkpoint (CPU tensors, ``weights_only`` loading)."""
    if not os.path.isfile(path):
        raise FileNotFoundError(f"{path}: no such weights file or checkpoint")
    try:
        contents = torch.load(path, map_location="cpu", weights_only=True)
    except (pickle.UnpicklingError, RuntimeError, EOFError, ValueError):
        contents = None  # not a file torch wrote, or one holding more than plain data
    if not isinstance(contents, dict):
        raise ValueError(f"{path}: not a polarstream checkpoint or weights file")
    return contents


def load_weights(path: str) -> ShippedWeights:
    """Reads a file written by :func:`save_weights` (and nothing else)."""
    contents = read_model_file(path)
    if not is_weights_file(contents):
        raise ValueError(f"{path}: not a polarstream weights file (format {WEIGHTS_FORMAT!r})")
    return model_from_contents(contents, path)


def load_any_model(path: str) -> ShippedWeights:
    """Shipped weights, or a model / training checkpoint (then the metadata is ``{}``)."""
    return model_from_contents(read_model_file(path), path)
