"""Checkpoints: ``{'config': ModelConfig.to_dict(), 'model': state_dict}`` (loads with weights_only)."""

from typing import Optional

import torch

from polarstream.models.config import ModelConfig
from polarstream.models.polarstream_model import PolarStreamModel


def save_checkpoint(path: str, model: PolarStreamModel, **extra) -> None:
    """Writes the model's config and weights (plus any ``extra`` plain-data entries)."""
    torch.save({"config": model.config.to_dict(), "model": model.state_dict(), **extra}, path)


def load_model(path: Optional[str], default: ModelConfig,
               map_location: str = "cpu") -> PolarStreamModel:
    """The model of a checkpoint (its own config), or a randomly initialised ``default`` model."""
    if path is None:
        return PolarStreamModel(default)
    checkpoint = torch.load(path, map_location=map_location, weights_only=True)
    if not isinstance(checkpoint, dict) or "model" not in checkpoint or "config" not in checkpoint:
        raise ValueError(f"{path}: not a polarstream checkpoint (needs 'config' and 'model')")
    model = PolarStreamModel(ModelConfig.from_dict(checkpoint["config"]))
    model.load_state_dict(checkpoint["model"])
    return model
