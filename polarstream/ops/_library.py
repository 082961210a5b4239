"""Loads the native extension, which registers the ``torch.ops.polarstream`` operators."""

import torch

try:
    from polarstream import _C  # noqa: F401  (registers the ops on import)
except ImportError as error:  # pragma: no cover - only without a build
    raise ImportError(
        "polarstream's native extension is not built; run "
        "`pip install --no-build-isolation -e .` in the repository root"
    ) from error

ops = torch.ops.polarstream


def cuda_kernels_built() -> bool:
    """True when the extension was compiled with its CUDA kernels."""
    return torch._C._dispatch_has_kernel_for_dispatch_key("polarstream::pillar_index", "CUDA")
