"""Inference form of a trained PolarStream network: folded norms, precomputed undistortion, one
dtype (float64, float32, bf16 or fp16) without autocast, channels_last (docs/model.md)."""

from polarstream.models.inference.model import PRECISIONS, InferencePolarStream, inference_model

__all__ = ["InferencePolarStream", "PRECISIONS", "inference_model"]
